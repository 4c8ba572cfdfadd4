//! Audio and colour tags: a dev clip muxed with a sine track (`-f lavfi -i sine`) and tagged
//! BT.709 keeps its audio (duration within one frame of the input's) and its colour tags
//! through `interp` to a container; `--no-audio` drops the audio.

use crate::support::cli::*;
use crate::support::have_ffmpeg;

fn duration(path: &std::path::Path, stream: &str) -> f64 {
    ffprobe(&[
        "-select_streams",
        stream,
        "-show_entries",
        "stream=duration",
        "-of",
        "csv=p=0",
        path.to_str().unwrap(),
    ])
    .trim()
    .parse()
    .unwrap_or_else(|_| panic!("no {stream} duration in {}", path.display()))
}

#[test]
fn audio_and_colour_tags_survive_and_no_audio_drops_them() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("audio");
    let src = dir.join("src");
    scaled_frames(&dev, "anim2d_synfig_eye", 1, 10, 160, 90, &src);
    let clip = dir.join("in.mp4");
    ffmpeg(&[
        "-framerate",
        "25",
        "-i",
        src.join("%04d.png").to_str().unwrap(),
        "-f",
        "lavfi",
        "-i",
        "sine=frequency=440:duration=0.4",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-colorspace",
        "bt709",
        "-color_primaries",
        "bt709",
        "-color_trc",
        "bt709",
        "-color_range",
        "tv",
        "-c:a",
        "aac",
        "-shortest",
        clip.to_str().unwrap(),
    ]);
    let out = dir.join("out.mp4");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            clip.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--factor",
            "2",
        ],
        &[],
    );
    let streams = ffprobe(&[
        "-show_entries",
        "stream=codec_type",
        "-of",
        "csv=p=0",
        out.to_str().unwrap(),
    ]);
    assert!(streams.contains("audio"), "no audio stream: {streams}");
    let (ain, aout) = (duration(&clip, "a:0"), duration(&out, "a:0"));
    assert!(
        (ain - aout).abs() <= 1.0 / 25.0,
        "audio {ain} s in, {aout} s out"
    );
    let (vin, vout) = (duration(&clip, "v:0"), duration(&out, "v:0"));
    assert!(
        (vin - vout).abs() <= 1.0 / 25.0,
        "video {vin} s in, {vout} s out"
    );
    let tags = ffprobe(&[
        "-select_streams",
        "v:0",
        "-show_entries",
        "stream=color_space,color_primaries,color_transfer,color_range",
        "-of",
        "default=noprint_wrappers=1",
        out.to_str().unwrap(),
    ]);
    for want in [
        "color_space=bt709",
        "color_primaries=bt709",
        "color_transfer=bt709",
        "color_range=tv",
    ] {
        assert!(tags.contains(want), "{want} missing in {tags}");
    }
    let silent = dir.join("silent.mp4");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            clip.to_str().unwrap(),
            "-o",
            silent.to_str().unwrap(),
            "--no-audio",
        ],
        &[],
    );
    let streams = ffprobe(&[
        "-show_entries",
        "stream=codec_type",
        "-of",
        "csv=p=0",
        silent.to_str().unwrap(),
    ]);
    assert!(
        !streams.contains("audio"),
        "--no-audio kept audio: {streams}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
