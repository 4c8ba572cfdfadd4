//! Stroke fields: each fast kernel against its plain reference (EDT vs brute force, sliding
//! entropy / box variance vs a per-pixel recount, separable Gaussian vs the 2D sum, Sobel, Lab,
//! fast atan2 / exp), and bad input (constant, 1x1, empty, huge flat, wrong channels, bad options)
//! giving empty but valid results or typed errors, never a panic.

use brushflow::frame::{GrayF32, RgbF32};
use brushflow::strokes::{
    self, analyze, analyze_with_report, edt, fast_atan2, fast_exp, gaussian_blur, lab_l,
    local_entropy, local_variance, reference, sobel, StrokeOptions,
};
use ndarray::{Array2, Array3};

/// xorshift64*: deterministic test data without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn max_abs_diff(a: &GrayF32, b: &GrayF32) -> f32 {
    assert_eq!(a.dim(), b.dim());
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// A plane with flat patches, steps, smooth ramps and noise.
fn test_plane(w: usize, h: usize, seed: u64) -> GrayF32 {
    let mut rng = Rng(seed);
    Array2::from_shape_fn((h, w), |(y, x)| {
        let base = if (x / 7 + y / 5) % 3 == 0 {
            0.2
        } else {
            0.3 + 0.5 * (x as f32 / w as f32)
        };
        let noise = if (x * 31 + y * 17) % 4 == 0 {
            0.0
        } else {
            0.15 * (rng.unit() - 0.5)
        };
        (base + noise).clamp(0.0, 1.0)
    })
}

#[test]
fn edt_equals_brute_force_on_random_masks() {
    let mut rng = Rng(7);
    for &(w, h) in &[(1, 1), (1, 9), (13, 1), (17, 11), (64, 48), (33, 70)] {
        for density in [0.0f32, 0.02, 0.2, 0.7, 1.0] {
            // mask 0 = feature (distance 0) with probability `density`.
            let mask = Array2::from_shape_fn((h, w), |_| (rng.unit() >= density) as u8);
            let fast = edt(&mask);
            let slow = reference::edt(&mask);
            for (a, b) in fast.iter().zip(slow.iter()) {
                if b.is_infinite() {
                    assert!(a.is_infinite(), "{w}x{h} d={density}: {a} vs inf");
                } else {
                    assert!(
                        (a - b).abs() <= 1e-5 * b.max(1.0),
                        "{w}x{h} d={density}: {a} vs {b}"
                    );
                }
            }
        }
    }
    // Features only at the left: near blocks take the windowed path, far ones the envelope.
    let mask = Array2::from_shape_fn((40, 200), |(y, x)| {
        !(x < 25 && (x * 7 + y * 13) % 17 == 0) as u8
    });
    let (fast, slow) = (edt(&mask), reference::edt(&mask));
    assert!(slow.iter().any(|&d| d > 60.0) && slow.iter().any(|&d| d > 0.0 && d < 5.0));
    for (a, b) in fast.iter().zip(slow.iter()) {
        assert!((a - b).abs() <= 1e-5 * b.max(1.0), "{a} vs {b}");
    }
    assert_eq!(edt(&Array2::zeros((0, 5))).dim(), (0, 5));
}

#[test]
fn variance_and_entropy_equal_the_per_pixel_recount() {
    for &(w, h, seed) in &[
        (1, 1, 1u64),
        (5, 3, 2),
        (37, 23, 3),
        (80, 41, 4),
        (9, 60, 5),
    ] {
        let l = test_plane(w, h, seed);
        for win in [1usize, 3, 9, 15] {
            let v = local_variance(&l, win).unwrap();
            let rv = reference::local_variance(&l, win);
            let dv = max_abs_diff(&v, &rv);
            assert!(dv < 1e-6, "{w}x{h} window {win}: variance differs by {dv}");
            for bins in [2usize, 16, 32, 256] {
                let e = local_entropy(&l, win, bins).unwrap();
                let re = reference::local_entropy(&l, win, bins);
                let de = max_abs_diff(&e, &re);
                assert!(
                    de < 1e-3,
                    "{w}x{h} window {win} bins {bins}: entropy differs by {de}"
                );
            }
        }
    }
    let l = test_plane(10, 10, 9);
    assert!(local_variance(&l, 4).is_err());
    assert!(local_entropy(&l, 5, 1).is_err());
    assert!(local_entropy(&l, 5, 300).is_err());
}

#[test]
fn fast_filters_match_their_references() {
    let img = test_plane(73, 41, 11);
    for sigma in [0.5f32, 1.4, 2.0, 3.3, 25.0] {
        let d = max_abs_diff(
            &gaussian_blur(&img, sigma),
            &reference::gaussian_blur(&img, sigma),
        );
        assert!(d < 1e-5, "gaussian sigma {sigma}: {d}");
        let d = max_abs_diff(
            &gaussian_blur(&img, sigma),
            &brushflow::strokes::gaussian_blur_at(&img, sigma, brushflow::cpu::CpuLevel::Reference),
        );
        assert!(
            d < 1e-6,
            "gaussian fast vs reference kernels, sigma {sigma}: {d}"
        );
    }
    let (gx, gy) = sobel(&img);
    let (rx, ry) = reference::sobel(&img);
    assert!(max_abs_diff(&gx, &rx) < 1e-5 && max_abs_diff(&gy, &ry) < 1e-5);
    // Lab L*: 8-bit codes (exact table) and arbitrary values (65536-entry table).
    let mut rng = Rng(3);
    let rgb8 = Array3::from_shape_fn((20, 30, 3), |_| (rng.next() % 256) as f32 / 255.0);
    let rgbf = Array3::from_shape_fn((20, 30, 3), |_| rng.unit());
    for rgb in [&rgb8, &rgbf] {
        let d = max_abs_diff(&lab_l(rgb), &reference::lab_l(rgb));
        assert!(d < 0.03, "L* differs by {d}");
    }
    let odd = Array3::from_shape_fn((2, 2, 3), |(y, x, c)| {
        [f32::NAN, -1.0, 2.0, 0.5][(y * 2 + x + c) % 4]
    });
    assert!(lab_l(&odd)
        .iter()
        .all(|v| v.is_finite() && (0.0..=100.0).contains(v)));
    // fast atan2 and exp.
    let mut worst = 0.0f32;
    for i in 0..20000 {
        let a = (i as f32 / 10000.0 - 1.0) * std::f32::consts::PI;
        for r in [1e-6f32, 0.3, 1.0, 1e4] {
            let (y, x) = (r * a.sin(), r * a.cos());
            worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
        }
    }
    assert!(worst < 2e-5, "fast_atan2 error {worst}");
    assert_eq!(fast_atan2(0.0, 0.0), 0.0);
    for i in -870..=880 {
        let x = i as f32 * 0.1;
        let rel = (fast_exp(x) as f64 - (x as f64).exp()).abs() / (x as f64).exp();
        assert!(rel < 2e-6, "fast_exp({x}) relative error {rel}");
    }
    assert!(
        fast_exp(-1000.0) > 0.0 && fast_exp(1000.0).is_finite() && fast_exp(f32::NAN).is_finite()
    );
}

fn flat(w: usize, h: usize, v: f32) -> RgbF32 {
    Array3::from_elem((h, w, 3), v)
}

fn assert_empty_valid(f: &strokes::StrokeFields, w: usize, h: usize) {
    assert_eq!((f.width, f.height), (w, h));
    for a in [
        &f.direction,
        &f.coherence,
        &f.thickness,
        &f.variance,
        &f.entropy,
        &f.alpha,
        &f.density,
    ] {
        assert_eq!(a.dim(), (h, w));
        assert!(
            a.iter().all(|v| v.is_finite()),
            "non-finite value in a field"
        );
    }
    assert_eq!(f.edges.dim(), (h, w));
    assert!(f.edges.iter().all(|&e| e == 0), "edges in a flat image");
    assert!(f.contours.is_empty());
    assert!(f.coherence.iter().all(|&c| c == 0.0));
    assert!(f.entropy.iter().all(|&e| e == 0.0));
    assert!(
        f.variance.iter().all(|&v| (0.0..1e-9).contains(&v)),
        "variance of a flat image"
    );
    let diag = ((w * w + h * h) as f32).sqrt();
    assert!(f.thickness.iter().all(|&t| t == diag));
}

#[test]
fn flat_tiny_and_empty_images_give_empty_valid_results() {
    let opts = StrokeOptions::default();
    for &(w, h, v) in &[
        (1, 1, 0.5f32),
        (1, 7, 0.0),
        (9, 1, 1.0),
        (64, 48, 0.37),
        (3, 3, 0.99),
    ] {
        let f = analyze(&flat(w, h, v), &opts).unwrap();
        assert_empty_valid(&f, w, h);
    }
    for &(w, h) in &[(0, 0), (0, 5), (6, 0)] {
        let f = analyze(&flat(w, h, 0.5), &opts).unwrap();
        assert_eq!((f.width, f.height), (w, h));
        assert!(f.contours.is_empty() && f.edges.is_empty());
    }
    // A 1x1 and a 2x2 image with content do not panic either.
    let mut tiny = flat(2, 2, 0.0);
    tiny[[0, 0, 0]] = 1.0;
    analyze(&tiny, &opts).unwrap();
    let noise = Array3::from_shape_fn((1, 1, 3), |(_, _, c)| c as f32 * 0.4);
    analyze(&noise, &opts).unwrap();
}

#[test]
fn huge_flat_image_gives_an_empty_valid_result() {
    let (w, h) = (2048, 2048);
    let f = analyze(&flat(w, h, 0.62), &StrokeOptions::default()).unwrap();
    assert_empty_valid(&f, w, h);
}

#[test]
fn bad_input_and_options_are_typed_errors() {
    let img = flat(8, 8, 0.5);
    let bad = [
        StrokeOptions {
            gaussian_sigma: 0.0,
            ..Default::default()
        },
        StrokeOptions {
            gaussian_sigma: f32::NAN,
            ..Default::default()
        },
        StrokeOptions {
            canny_k: f32::INFINITY,
            ..Default::default()
        },
        StrokeOptions {
            low_ratio: 1.5,
            ..Default::default()
        },
        StrokeOptions {
            min_high_threshold: -1.0,
            ..Default::default()
        },
        StrokeOptions {
            min_chain_points: 1,
            ..Default::default()
        },
        StrokeOptions {
            bezier_tolerance: 0.0,
            ..Default::default()
        },
        StrokeOptions {
            tensor_sigma: -1.0,
            ..Default::default()
        },
        StrokeOptions {
            window: 8,
            ..Default::default()
        },
        StrokeOptions {
            window: 65,
            ..Default::default()
        },
        StrokeOptions {
            kappa1: 0.0,
            ..Default::default()
        },
        StrokeOptions {
            tau1: f32::NAN,
            ..Default::default()
        },
        StrokeOptions {
            entropy_bins: 1,
            ..Default::default()
        },
        StrokeOptions {
            max_pixels: 0,
            ..Default::default()
        },
    ];
    for o in &bad {
        let e = analyze(&img, o).unwrap_err();
        assert!(matches!(e, brushflow::Error::BadOption { .. }), "{e}");
        assert!(e.to_string().contains("expected"), "{e}");
    }
    for o in [
        StrokeOptions::default(),
        StrokeOptions::fine(),
        StrokeOptions::coarse(),
    ] {
        o.validate().unwrap();
    }
    let four = Array3::<f32>::zeros((4, 4, 4));
    assert!(analyze(&four, &StrokeOptions::default())
        .unwrap_err()
        .to_string()
        .contains("channels"));
    let small_limit = StrokeOptions {
        max_pixels: 63,
        ..Default::default()
    };
    assert!(analyze(&img, &small_limit)
        .unwrap_err()
        .to_string()
        .contains("limit"));
}

/// A frame with strokes: a few anti-aliased discs and stripes.
fn strokes_frame(w: usize, h: usize) -> RgbF32 {
    Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
        let (fx, fy) = (x as f32, y as f32);
        let r = ((fx - 0.4 * w as f32).powi(2) + (fy - 0.5 * h as f32).powi(2)).sqrt();
        let disc = if r < 0.3 * h as f32 { 0.7 } else { 0.2 };
        let stripes = 0.1 * ((fx * 0.4 + fy * 0.15).sin() > 0.5) as u8 as f32;
        (disc + stripes + 0.05 * c as f32).clamp(0.0, 1.0)
    })
}

#[test]
fn analyze_overlapped_equals_sequential_and_fields_are_in_range() {
    let img = strokes_frame(150, 100);
    let opts = StrokeOptions::default();
    let a = analyze(&img, &opts).unwrap();
    let (b, report) = analyze_with_report(&img, &opts).unwrap();
    assert_eq!(a.edges, b.edges);
    assert_eq!(a.contours, b.contours);
    for (x, y) in [
        (&a.direction, &b.direction),
        (&a.coherence, &b.coherence),
        (&a.thickness, &b.thickness),
        (&a.variance, &b.variance),
        (&a.entropy, &b.entropy),
        (&a.alpha, &b.alpha),
        (&a.density, &b.density),
    ] {
        assert_eq!(x, y);
    }
    assert!(!a.contours.is_empty());
    assert_eq!(report.contour_count, a.contours.len());
    assert_eq!(
        report.segment_count,
        a.contours.iter().map(|c| c.segments.len()).sum::<usize>()
    );
    assert!(report.mean_fit_error > 0.0 && report.max_fit_error < opts.bezier_tolerance);
    assert_eq!(report.timings.len(), 12);
    let hmax = (opts.entropy_bins as f32).log2();
    assert!(a.alpha.iter().all(|&v| (0.0..=1.0).contains(&v)));
    assert!(a.density.iter().all(|&v| (0.0..=1.0).contains(&v)));
    assert!(a.entropy.iter().all(|&v| (0.0..=hmax + 1e-5).contains(&v)));
    assert!(a.coherence.iter().all(|&v| (0.0..=1.0).contains(&v)));
    // Thickness is the exact distance to the nearest edge pixel.
    let t = edt(&a.edges.mapv(|e| (e == 0) as u8));
    assert_eq!(t, a.thickness);
    // density = H / H_max * alpha, alpha = sigmoid(kappa1 (sigma - tau1)).
    for ((&al, &de), (&va, &en)) in a
        .alpha
        .iter()
        .zip(a.density.iter())
        .zip(a.variance.iter().zip(a.entropy.iter()))
    {
        let want =
            1.0 / (1.0 + (-(opts.kappa1 as f64) * ((va as f64).sqrt() - opts.tau1 as f64)).exp());
        assert!((al as f64 - want).abs() < 1e-5);
        assert!((de - (en / hmax).min(1.0) * al).abs() < 1e-5);
    }
    // E and C alone equal the full analysis.
    let ec = strokes::edges_and_contours(&img, &opts).unwrap();
    assert_eq!(ec.edges, a.edges);
    assert_eq!(ec.contours, a.contours);
}

#[test]
fn analysis_with_the_fast_kernels_matches_the_reference_kernels() {
    // The same call at the detected CPU level and at `CpuLevel::Reference` (options, not a
    // process-wide switch): the AVX2 + FMA forms agree with the plain-Rust twins.
    let img = strokes_frame(157, 103);
    let fast = analyze(&img, &StrokeOptions::default()).unwrap();
    let reference_opts = StrokeOptions {
        cpu: brushflow::cpu::CpuLevel::Reference,
        ..StrokeOptions::default()
    };
    let slow = analyze(&img, &reference_opts).unwrap();
    let differing = fast
        .edges
        .iter()
        .zip(slow.edges.iter())
        .filter(|(a, b)| a != b)
        .count();
    // Non-maximum suppression compares FMA-rounded magnitudes: a tie may fall the other way.
    assert!(differing <= 2, "{differing} edge pixels differ");
    for (name, a, b, tol) in [
        ("direction", &fast.direction, &slow.direction, 1e-4),
        ("coherence", &fast.coherence, &slow.coherence, 1e-4),
        ("variance", &fast.variance, &slow.variance, 1e-5),
        ("entropy", &fast.entropy, &slow.entropy, 1e-5),
        ("alpha", &fast.alpha, &slow.alpha, 1e-4),
        ("density", &fast.density, &slow.density, 1e-4),
    ] {
        let d = max_abs_diff(a, b);
        assert!(d <= tol, "{name}: fast vs reference kernels differ by {d}");
    }
    if differing == 0 {
        assert!(max_abs_diff(&fast.thickness, &slow.thickness) <= 1e-4);
    }
}
