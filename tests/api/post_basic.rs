//! Post-processing (eq. 23-25): flat regions untouched, fast paths equal their references,
//! histogram matching moves a shifted histogram back.

use brushflow::frame::RgbF32;
use brushflow::post::{antialias, antialias_reference, histogram_match, postprocess, PostOptions};

/// Deterministic textured test image: smooth gradients, a hard diagonal edge and noise-like
/// texture, values in [0, 1].
fn texture(w: usize, h: usize, seed: u32) -> RgbF32 {
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        let noise = (s % 1000) as f32 / 1000.0;
        let base = 0.2 + 0.3 * ((x as f32 * 0.11 + c as f32).sin() * (y as f32 * 0.07).cos());
        let edge = if x + y / 2 > w / 2 { 0.35 } else { 0.0 };
        (base + edge + 0.15 * noise).clamp(0.0, 1.0)
    })
}

#[test]
fn antialias_leaves_flat_regions_unchanged() {
    // Flat image with one square: every pixel further than 2 px from the square's border is
    // bit-identical after anti-aliasing.
    let (w, h) = (64, 48);
    let img = RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        if (20..40).contains(&x) && (10..30).contains(&y) {
            0.9 - 0.1 * c as f32
        } else {
            0.25 + 0.05 * c as f32
        }
    });
    let out = antialias(&img, &PostOptions::default()).unwrap();
    let mut changed_far = 0;
    let mut changed_near = 0;
    for y in 0..h {
        for x in 0..w {
            let near = (18..42).contains(&x)
                && (8..32).contains(&y)
                && !((22..38).contains(&x) && (12..28).contains(&y));
            for c in 0..3 {
                if out[[y, x, c]] != img[[y, x, c]] {
                    if near {
                        changed_near += 1;
                    } else {
                        changed_far += 1;
                    }
                }
            }
        }
    }
    assert_eq!(changed_far, 0, "flat pixels were modified");
    assert!(
        changed_near > 0,
        "the square's edge was not filtered at all"
    );
}

#[test]
fn postprocess_leaves_flat_image_unchanged() {
    let img = RgbF32::from_elem((40, 50, 3), 0.4);
    let out = postprocess(&img, &img, &img, 0.5, &PostOptions::default()).unwrap();
    let err = out
        .iter()
        .zip(img.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(err < 0.5 / 255.0, "flat image changed by {err}");
}

#[test]
fn antialias_matches_reference() {
    let img = texture(53, 37, 7);
    let o = PostOptions::default();
    let a = antialias(&img, &o).unwrap();
    let b = antialias_reference(&img, &o).unwrap();
    let err = a
        .iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(
        err < 1e-4,
        "fast and reference anti-aliasing differ by {err}"
    );
}

#[test]
fn histogram_match_is_identity_against_itself() {
    let img = texture(130, 90, 3);
    let out = histogram_match(&img, &img, &img, 0.3, &PostOptions::default()).unwrap();
    let err: f32 = out
        .iter()
        .zip(img.iter())
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / img.len() as f32;
    assert!(err < 1.0 / 255.0, "mean change {} grey levels", err * 255.0);
}

#[test]
fn histogram_match_moves_shifted_histogram_back() {
    let img = texture(130, 90, 11);
    // A tonal shift (brighter and lower contrast) of the reference.
    let shifted = img.mapv(|v| 0.25 + 0.7 * v);
    let out = histogram_match(&shifted, &img, &img, 0.5, &PostOptions::default()).unwrap();
    let mae = |a: &RgbF32, b: &RgbF32| {
        a.iter()
            .zip(b.iter())
            .map(|(x, y)| (x - y).abs())
            .sum::<f32>()
            / a.len() as f32
            * 255.0
    };
    let before = mae(&shifted, &img);
    let after = mae(&out, &img);
    assert!(before > 15.0, "test shift too small ({before})");
    assert!(
        after < 2.0,
        "histogram matching left {after} grey levels MAE (was {before})"
    );
}

#[test]
fn post_rejects_bad_input() {
    let img = texture(20, 10, 1);
    let small = texture(10, 10, 1);
    assert!(histogram_match(&img, &small, &img, 0.5, &PostOptions::default()).is_err());
    assert!(histogram_match(&img, &img, &img, 1.5, &PostOptions::default()).is_err());
    let empty = RgbF32::zeros((0, 0, 3));
    assert!(antialias(&empty, &PostOptions::default()).is_err());
    let bad = PostOptions {
        sigma_c: 0.0,
        ..PostOptions::default()
    };
    assert!(antialias(&img, &bad).is_err());
    // One-pixel images work.
    let one = RgbF32::from_elem((1, 1, 3), 0.5);
    assert!(postprocess(&one, &one, &one, 0.5, &PostOptions::default()).is_ok());
}
