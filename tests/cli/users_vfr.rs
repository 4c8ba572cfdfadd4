//! Timestamps: a variable-frame-rate clip (a dev animation re-timed by ffmpeg `setpts`, with a
//! double-length step in the middle) is timed by its presentation timestamps, so `--fps 50`
//! places every output at the right time: the source frames land on their own times and the
//! in-betweens of the long step are synthesized between its two frames.

use crate::support::cli::*;
use crate::support::have_ffmpeg;

#[test]
fn vfr_in_betweens_land_at_the_right_times() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("vfr");
    let src = dir.join("src");
    scaled_frames(&dev, "anim2d_synfig_eye", 1, 8, 160, 90, &src);
    let mkv = dir.join("vfr.mkv");
    // Times 0, 1, 2, 3, 4, 6, 8, 10 (in 1/25 s).
    ffmpeg(&[
        "-framerate",
        "25",
        "-i",
        src.join("%04d.png").to_str().unwrap(),
        "-vf",
        "setpts='if(lt(N,5),N,N*2-4)/25/TB'",
        "-c:v",
        "ffv1",
        "-fps_mode",
        "vfr",
        mkv.to_str().unwrap(),
    ]);
    let dec = dir.join("dec");
    std::fs::create_dir_all(&dec).unwrap();
    ffmpeg(&[
        "-i",
        mkv.to_str().unwrap(),
        "-fps_mode",
        "passthrough",
        dec.join("%04d.png").to_str().unwrap(),
    ]);
    let source = pngs(&dec);
    assert_eq!(source.len(), 8);
    let out = dir.join("out");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--fps",
            "50",
        ],
        &[],
    );
    let got = pngs(&out);
    // 0 .. 10/25 s at 50 fps: 21 outputs (a frame-count timing would give 15).
    assert_eq!(got.len(), 21);
    for (k, t2) in [(0usize, 0usize), (4, 8), (5, 12), (6, 16), (7, 20)] {
        assert!(
            rgb(&got[t2]) == rgb(&source[k]),
            "source frame {k} is not at output {t2}"
        );
    }
    // Outputs 9, 10, 11 lie between source frames 4 (output 8) and 5 (output 12), at t = 1/4,
    // 1/2, 3/4: each is a new image, nearer the keyframe it is nearer in time.
    let (a, b) = (rgb(&source[4]), rgb(&source[5]));
    let dist = |x: &image::RgbImage, y: &image::RgbImage| -> f64 {
        x.as_raw()
            .iter()
            .zip(y.as_raw())
            .map(|(&p, &q)| (p as f64 - q as f64).abs())
            .sum::<f64>()
    };
    let d: Vec<(f64, f64)> = (9..12)
        .map(|i| {
            let m = rgb(&got[i]);
            (dist(&m, &a), dist(&m, &b))
        })
        .collect();
    assert!(d.iter().all(|&(x, y)| x > 0.0 && y > 0.0), "{d:?}");
    assert!(
        d[0].0 < d[0].1 && d[2].0 > d[2].1,
        "in-betweens not ordered in time: {d:?}"
    );
    assert!(d[0].0 < d[1].0 && d[1].0 < d[2].0, "{d:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
