//! Each GPU kernel against its CPU reference on real dev images (crops, so the tests stay fast
//! on the lavapipe software driver) and at odd sizes (1x1, 641x359, widths that are not a
//! multiple of the 16-wide workgroup). Tolerance: max 1 grey level, mean below 0.1.

use crate::support::gpu::{assert_close, crop, load};
use brushflow::gpu::{antialias_image, box_smooth_values, histogram_match_image, warp_image};
use brushflow::post::{antialias, histogram_match, PostOptions};
use brushflow::synth::{warp, Kernel};
use ndarray::Array2;

/// A smooth, non-trivial flow field (rotation + ripple, up to ~6 px), pointing partly outside.
fn flow(w: usize, h: usize) -> (Array2<f32>, Array2<f32>) {
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let u = Array2::from_shape_fn((h, w), |(y, x)| {
        -0.03 * (y as f32 - cy) + 2.5 * (0.11 * x as f32 + 0.05 * y as f32).sin() + 0.37
    });
    let v = Array2::from_shape_fn((h, w), |(y, x)| {
        0.03 * (x as f32 - cx) + 1.7 * (0.07 * y as f32 - 0.09 * x as f32).cos() - 0.21
    });
    (u, v)
}

fn dev_frames(dev: &std::path::Path) -> Vec<brushflow::frame::RgbF32> {
    [
        "paint_scream_pan",
        "anim_sintel_market5_final_f0001",
        "anim_bbb_hd_f0033",
    ]
    .iter()
    .map(|n| load(&dev.join("triplets").join(n).join("frame1.png")))
    .collect()
}

#[test]
fn warp_matches_cpu_on_dev_crops_and_odd_sizes() {
    let dev = require_dev!();
    let gpu = require_gpu!();
    let frames = dev_frames(&dev);
    let mut cases = vec![
        crop(&frames[0], 100, 50, 1, 1),
        crop(&frames[1], 200, 100, 37, 23),
        crop(&frames[2], 0, 0, 641, 359),
    ];
    cases.push(crop(&frames[0], 30, 40, 130, 70));
    for (k, img) in cases.iter().enumerate() {
        let (h, w, _) = img.dim();
        let (u, v) = flow(w, h);
        for kernel in [Kernel::Bilinear, Kernel::Bicubic] {
            let cpu = warp(img, &u, &v, kernel, -0.5).unwrap();
            let g = warp_image(&gpu, img, &u, &v, kernel, -0.5).unwrap();
            assert_close(&format!("warp case {k} {w}x{h} {kernel:?}"), &g, &cpu);
        }
    }
    // Mismatched sizes are an error, not a panic.
    let (u, v) = flow(5, 5);
    assert!(warp_image(&gpu, &cases[1], &u, &v, Kernel::Bilinear, -0.5).is_err());
}

#[test]
fn box_mean_matches_a_direct_sum() {
    let gpu = require_gpu!();
    for (w, h, r) in [(17, 9, 2), (1, 1, 2), (3, 5, 4), (40, 3, 1), (33, 31, 8)] {
        let v: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 97) as f32 / 97.0)
            .collect();
        let g = box_smooth_values(&gpu, &v, w, h, r).unwrap();
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut c) = (0f64, 0usize);
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                        s += v[yy * w + xx] as f64;
                        c += 1;
                    }
                }
                let want = (s / c as f64) as f32;
                assert!(
                    (g[y * w + x] - want).abs() < 1e-5,
                    "{w}x{h} r={r} at ({x},{y})"
                );
            }
        }
    }
    assert!(box_smooth_values(&gpu, &[0.0; 3], 2, 2, 1).is_err());
}

#[test]
fn antialias_matches_cpu_on_dev_crops_and_odd_sizes() {
    let dev = require_dev!();
    let gpu = require_gpu!();
    let frames = dev_frames(&dev);
    let opts = PostOptions::default();
    let long = PostOptions {
        aa_max_len: 6,
        aa_threshold: 0.05,
        ..PostOptions::default()
    };
    for (k, img) in [
        crop(&frames[0], 10, 10, 1, 1),
        crop(&frames[1], 50, 60, 129, 65),
        crop(&frames[2], 0, 0, 641, 359),
    ]
    .iter()
    .enumerate()
    {
        for (name, o) in [("default", &opts), ("long", &long)] {
            let cpu = antialias(img, o).unwrap();
            let g = antialias_image(&gpu, img, o).unwrap();
            let (h, w, _) = img.dim();
            assert_close(&format!("antialias {name} case {k} {w}x{h}"), &g, &cpu);
        }
    }
}

#[test]
fn histogram_matching_matches_cpu_on_a_dev_triplet() {
    let dev = require_dev!();
    let gpu = require_gpu!();
    let t = dev.join("triplets/stylized_fox_udnie_f0004");
    let (a, b, m) = (
        load(&t.join("frame1.png")),
        load(&t.join("frame3.png")),
        load(&t.join("frame2.png")),
    );
    let opts = PostOptions::with_histmatch();
    for (x0, y0, w, h) in [
        (0, 0, 640, 360),
        (33, 17, 161, 97),
        (5, 5, 1, 1),
        (100, 100, 70, 9),
    ] {
        let (ca, cb, cm) = (
            crop(&a, x0, y0, w, h),
            crop(&b, x0, y0, w, h),
            crop(&m, x0, y0, w, h),
        );
        // A tonal drift to correct, so the mapping is not the identity.
        let drift = cm.mapv(|v| (v * 0.9 + 0.05).powf(1.1));
        for tt in [0.5f32, 0.3] {
            let cpu = histogram_match(&drift, &ca, &cb, tt, &opts).unwrap();
            let g = histogram_match_image(&gpu, &drift, &ca, &cb, tt, &opts).unwrap();
            assert_close(&format!("histmatch {w}x{h} t={tt}"), &g, &cpu);
        }
    }
    let small = crop(&a, 0, 0, 8, 8);
    assert!(histogram_match_image(&gpu, &small, &ca_of(&a), &small, 0.5, &opts).is_err());
}

fn ca_of(a: &brushflow::frame::RgbF32) -> brushflow::frame::RgbF32 {
    crop(a, 0, 0, 9, 8)
}
