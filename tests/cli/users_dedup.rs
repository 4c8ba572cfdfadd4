//! Held frames (`--dedup auto`): a dev animation with every drawing held for two frames comes
//! out moving on every frame and equal to the undoubled clip at twice the factor; the same clip
//! through x264 is still found held; slow pans (1/8 to 1/2 pixel per frame lossless, 1/4 and
//! 1/2 through x264) are never held.

use std::path::{Path, PathBuf};

use crate::support::cli::*;
use crate::support::have_ffmpeg;

fn held_count(stderr: &[u8]) -> u64 {
    let s = String::from_utf8_lossy(stderr);
    let i = s
        .find(" held")
        .unwrap_or_else(|| panic!("no summary in {s}"));
    let head = &s[..i];
    head[head.rfind('(').unwrap() + 1..].parse().unwrap()
}

#[test]
fn drawings_on_twos_move_on_every_frame_and_match_the_undoubled_clip() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("dedup_twos");
    let src = dir.join("src");
    scaled_frames(&dev, "anim2d_synfig_eye", 1, 9, 160, 90, &src);
    let frames = pngs(&src);
    // Every drawing twice, the last once: 0 0 1 1 ... 7 7 8.
    let mut doubled: Vec<PathBuf> = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        doubled.push(f.clone());
        if i + 1 < frames.len() {
            doubled.push(f.clone());
        }
    }
    let (seq2, out2, out4) = (dir.join("doubled"), dir.join("out2"), dir.join("out4"));
    assemble(&doubled, &seq2);
    let o = brushflow(
        &[
            "interp",
            "-i",
            seq2.to_str().unwrap(),
            "-o",
            out2.to_str().unwrap(),
            "--factor",
            "2",
            "--dedup",
            "auto",
        ],
        &[],
    );
    assert_eq!(held_count(&o.stderr), 8, "every repeat is found");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            src.to_str().unwrap(),
            "-o",
            out4.to_str().unwrap(),
            "--factor",
            "4",
            "--dedup",
            "off",
        ],
        &[],
    );
    let (a, b) = (pngs(&out2), pngs(&out4));
    assert_eq!(a.len(), 33);
    assert_eq!(a.len(), b.len());
    let imgs: Vec<_> = a.iter().map(|p| rgb(p)).collect();
    for (k, (x, y)) in imgs.iter().zip(b.iter().map(|p| rgb(p))).enumerate() {
        assert!(
            *x == y,
            "output {k} differs from the undoubled clip at --factor 4"
        );
    }
    for k in 1..imgs.len() {
        assert!(
            imgs[k] != imgs[k - 1],
            "outputs {} and {k} are equal",
            k - 1
        );
    }
    // The first frame of each run passes through bit-exact.
    for (i, f) in frames.iter().enumerate() {
        assert!(imgs[4 * i] == rgb(f), "drawing {i} is not passed through");
    }
    // --dedup off keeps the stutter: the repeat of drawing 0 comes out unchanged.
    let off = dir.join("off");
    let o = brushflow(
        &[
            "interp",
            "-i",
            seq2.to_str().unwrap(),
            "-o",
            off.to_str().unwrap(),
            "--factor",
            "2",
            "--dedup",
            "off",
        ],
        &[],
    );
    assert_eq!(held_count(&o.stderr), 0);
    assert!(rgb(&pngs(&off)[2]) == rgb(&frames[0]));

    // Through x264 (crf 28) the repeats differ by coding noise and are still found.
    let mp4 = dir.join("doubled.mp4");
    ffmpeg(&[
        "-framerate",
        "25",
        "-i",
        seq2.join("%04d.png").to_str().unwrap(),
        "-c:v",
        "libx264",
        "-crf",
        "28",
        "-pix_fmt",
        "yuv420p",
        mp4.to_str().unwrap(),
    ]);
    let o = brushflow(
        &[
            "interp",
            "-i",
            mp4.to_str().unwrap(),
            "-o",
            dir.join("out_mp4").to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(held_count(&o.stderr), 8, "x264 repeats");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A pan over a dev painting at `px` pixels per frame: the painting scaled to 1600x1600, a
/// 1280x720 window moving `8 px` per frame, scaled down 8x to 160x90.
fn slow_pan(dev: &Path, px8: u32, out: &Path) {
    std::fs::create_dir_all(out).unwrap();
    let img = dev.join("sources/paintings/the_scream.jpg");
    ffmpeg(&[
        "-loop", "1", "-i", img.to_str().unwrap(), "-frames:v", "8", "-vf",
        &format!(
            "format=rgb24,scale=1600:1600:flags=bicubic,crop=1280:720:x='{px8}*n':y='trunc({px8}*n/2)',scale=160:90:flags=area"
        ),
        out.join("%04d.png").to_str().unwrap(),
    ]);
}

#[test]
fn slow_pans_are_never_held() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("dedup_pan");
    for px8 in [1u32, 2, 4] {
        let seq = dir.join(format!("pan{px8}"));
        slow_pan(&dev, px8, &seq);
        let o = brushflow(
            &[
                "interp",
                "-i",
                seq.to_str().unwrap(),
                "-o",
                dir.join(format!("o{px8}")).to_str().unwrap(),
            ],
            &[],
        );
        assert_eq!(held_count(&o.stderr), 0, "pan of {px8}/8 px per frame held");
        if px8 < 2 {
            // x264 at crf 28 codes a 1/8-pixel step at 160x90 as a near-repeat itself
            // (decoded mean change < 0.06/255): only the lossless pan is asked about.
            continue;
        }
        let mp4 = dir.join(format!("pan{px8}.mp4"));
        ffmpeg(&[
            "-framerate",
            "25",
            "-i",
            seq.join("%04d.png").to_str().unwrap(),
            "-c:v",
            "libx264",
            "-crf",
            "28",
            "-pix_fmt",
            "yuv420p",
            mp4.to_str().unwrap(),
        ]);
        let o = brushflow(
            &[
                "interp",
                "-i",
                mp4.to_str().unwrap(),
                "-o",
                dir.join(format!("m{px8}")).to_str().unwrap(),
            ],
            &[],
        );
        assert_eq!(
            held_count(&o.stderr),
            0,
            "x264 pan of {px8}/8 px per frame held"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
