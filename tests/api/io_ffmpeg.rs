//! Containers through ffmpeg: source and sink on real clips, ffmpeg missing, ffmpeg failing.
//!
//! Tests that need ffmpeg skip with a printed reason when it is not on PATH, and fail under
//! `CI=true` (CI installs it).

use crate::support::have_ffmpeg;

use std::path::{Path, PathBuf};
use std::process::Command;

use brushflow::frame::{Frame, Rational};
use brushflow::io::ffmpeg::{FfmpegSink, FfmpegSource};
use brushflow::io::{open_sink, SinkOptions, Source, SourceOptions};

fn demo_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/demo")
}

fn ffmpeg(args: &[&str]) {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-y"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn count_frames(path: &Path) -> u64 {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_frames", "-of", "csv=p=0"])
        .arg(path)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
}

fn quiet() -> SourceOptions {
    SourceOptions {
        warnings: false,
        ..SourceOptions::default()
    }
}

fn read_all(src: FfmpegSource) -> Vec<Frame> {
    src.map(|f| f.expect("frame decodes")).collect()
}

fn no_temporaries(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".partial"), "temporary file left: {name}");
    }
}

#[test]
fn ffmpeg_source_decodes_a_lossless_clip_exactly() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("demo.mkv");
    let pattern = demo_dir().join("%04d.png");
    ffmpeg(&[
        "-framerate",
        "12",
        "-i",
        pattern.to_str().unwrap(),
        "-c:v",
        "ffv1",
        clip.to_str().unwrap(),
    ]);
    let src = FfmpegSource::open(&clip, &quiet()).unwrap();
    assert_eq!((src.info().width, src.info().height), (320, 320));
    assert_eq!(src.info().rate, Rational::from_int(12));
    let frames = read_all(src);
    assert_eq!(frames.len(), 12);
    for (i, f) in frames.iter().enumerate() {
        let png = image::open(demo_dir().join(format!("{:04}.png", i + 1)))
            .unwrap()
            .to_rgb8();
        assert_eq!(f.rgb.as_raw(), png.as_raw(), "frame {i} differs");
        assert_eq!(f.pts, Rational::new(i as u64, 12).unwrap());
    }
}

#[test]
fn ffmpeg_source_reads_an_mp4_of_a_dev_sequence() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("clip.mp4");
    let pattern = dev.join("sequences/stylized_fox_udnie/%04d.png");
    ffmpeg(&["-i", pattern.to_str().unwrap(), clip.to_str().unwrap()]);
    let src = FfmpegSource::open(&clip, &quiet()).unwrap();
    assert_eq!((src.info().width, src.info().height), (400, 400));
    assert_eq!(src.info().rate, Rational::from_int(25));
    let frames = read_all(src);
    assert_eq!(frames.len(), 20);
    // Lossy, but the same pictures: compare with the PNGs.
    let png = image::open(dev.join("sequences/stylized_fox_udnie/0005.png"))
        .unwrap()
        .to_rgb8();
    let mse: f64 = frames[4]
        .rgb
        .as_raw()
        .iter()
        .zip(png.as_raw())
        .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
        .sum::<f64>()
        / png.as_raw().len() as f64;
    let psnr = 10.0 * (255.0f64.powi(2) / mse).log10();
    assert!(psnr > 30.0, "PSNR {psnr:.1} dB");
}

#[test]
fn ffmpeg_sink_writes_videos_then_renames() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for (name, w, h) in [("a.mkv", 64, 48), ("odd.mp4", 33, 17), ("b.gif", 20, 10)] {
        let out = dir.path().join(name);
        let opts = SinkOptions {
            rate: Rational::new(30000, 1001).unwrap(),
            ..SinkOptions::default()
        };
        let mut sink = open_sink(&out, w, h, None, &opts).unwrap();
        for i in 0..10u64 {
            let img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                image::Rgb([(x * 4) as u8, (y * 4) as u8, (i * 20) as u8])
            });
            sink.write(&Frame::new(i, Rational::from_int(i), img))
                .unwrap();
            assert!(
                !out.exists(),
                "{name}: final name appears only when complete"
            );
        }
        assert_eq!(sink.finish().unwrap(), 10);
        assert!(out.exists(), "{name}");
        assert_eq!(count_frames(&out), 10, "{name}");
    }
    no_temporaries(dir.path());
}

#[test]
fn ffmpeg_missing_says_to_install_it() {
    let opts = SourceOptions {
        ffmpeg: PathBuf::from("/nonexistent/bin/ffmpeg"),
        ..quiet()
    };
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("clip.mp4");
    std::fs::write(&clip, b"whatever").unwrap();
    let e = FfmpegSource::open(&clip, &opts).err().unwrap().to_string();
    assert!(
        e.contains("install ffmpeg") && e.contains("clip.mp4"),
        "{e}"
    );
    let sopts = SinkOptions {
        ffmpeg: PathBuf::from("/nonexistent/bin/ffmpeg"),
        ..SinkOptions::default()
    };
    let out = dir.path().join("out.mkv");
    let e = FfmpegSink::create(&out, 8, 8, &sopts)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("install ffmpeg"), "{e}");
    assert!(!out.exists());
    no_temporaries(dir.path());
}

#[test]
fn ffmpeg_failing_reports_its_stderr() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // A corrupt container.
    let clip = dir.path().join("broken.mp4");
    std::fs::write(&clip, vec![0x42u8; 5000]).unwrap();
    let e = FfmpegSource::open(&clip, &quiet())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("broken.mp4") && e.contains("ffmpeg said:"),
        "{e}"
    );
    assert!(
        e.contains("Invalid data") || e.contains("moov"),
        "stderr tail missing: {e}"
    );
    // An encoder that fails: no container for this extension. The error carries ffmpeg's
    // words, and neither the output nor a temporary is left.
    let out = dir.path().join("out.notaformat");
    let mut sink = open_sink(&out, 8, 8, None, &SinkOptions::default()).unwrap();
    let img = image::RgbImage::new(8, 8);
    let mut err = None;
    for i in 0..200u64 {
        if let Err(e) = sink.write(&Frame::new(i, Rational::from_int(i), img.clone())) {
            err = Some(e);
            break;
        }
    }
    let e = match err {
        Some(e) => e,
        None => sink
            .finish()
            .expect_err("encoding to an unknown format succeeded"),
    }
    .to_string();
    assert!(e.contains("ffmpeg said:") && e.contains("format"), "{e}");
    assert!(!out.exists());
    no_temporaries(dir.path());
}

#[test]
fn ffmpeg_source_keeps_alpha_aside() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for i in 0..3u32 {
        image::RgbaImage::from_fn(16, 8, |x, y| {
            image::Rgba([
                (x * 15) as u8,
                (y * 30) as u8,
                (i * 80) as u8,
                (x * 16) as u8,
            ])
        })
        .save(dir.path().join(format!("{i:02}.png")))
        .unwrap();
    }
    let clip = dir.path().join("alpha.mkv");
    let pattern = dir.path().join("%02d.png");
    ffmpeg(&[
        "-i",
        pattern.to_str().unwrap(),
        "-c:v",
        "png",
        clip.to_str().unwrap(),
    ]);
    let frames = read_all(FfmpegSource::open(&clip, &quiet()).unwrap());
    assert_eq!(frames.len(), 3);
    for (i, f) in frames.iter().enumerate() {
        let a = f.alpha.as_ref().expect("alpha kept");
        assert_eq!(a.get_pixel(5, 2)[0], 80);
        assert_eq!(f.rgb.get_pixel(5, 2).0, [75, 60, (i * 80) as u8]);
    }
}

#[test]
fn pixel_format_depths_are_read_from_their_names() {
    use brushflow::io::ffmpeg::pix_fmt_depth;
    for (name, depth) in [
        ("yuv420p", 8),
        ("yuvj420p", 8),
        ("nv12", 8),
        ("nv21", 8),
        ("rgb24", 8),
        ("rgba", 8),
        ("yuyv422", 8),
        ("gray", 8),
        ("pal8", 8),
        ("yuv420p10le", 10),
        ("yuv422p10be", 10),
        ("p010le", 10),
        ("nv20le", 10),
        ("yuv444p12le", 12),
        ("gbrap12le", 12),
        ("gray16le", 16),
        ("rgb48le", 16),
        ("rgba64be", 16),
        ("p016le", 16),
        ("yuv420p9le", 9),
        ("yuva444p16le", 16),
    ] {
        assert_eq!(pix_fmt_depth(name), depth, "{name}");
    }
}

/// A 16-bit PNG inside mkv is decoded at 16 bits (not rounded to 8).
#[test]
fn ffmpeg_source_reads_sixteen_bit_frames() {
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for i in 0..2u16 {
        image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(16, 8, |x, y| {
            image::Rgb([x as u16 * 4001 + 3, y as u16 * 7001 + i, 12345])
        })
        .save(dir.path().join(format!("{i:02}.png")))
        .unwrap();
    }
    let clip = dir.path().join("deep.mkv");
    let pattern = dir.path().join("%02d.png");
    ffmpeg(&[
        "-i",
        pattern.to_str().unwrap(),
        "-c:v",
        "png",
        clip.to_str().unwrap(),
    ]);
    let src = FfmpegSource::open(&clip, &quiet()).unwrap();
    assert_eq!(src.depth(), 16);
    let frames = read_all(src);
    assert_eq!(frames.len(), 2);
    for (i, f) in frames.iter().enumerate() {
        let d = f.rgb16.as_ref().expect("16-bit pixels");
        assert_eq!(
            d.get_pixel(3, 2).0,
            [3 * 4001 + 3, 2 * 7001 + i as u16, 12345]
        );
    }
}
