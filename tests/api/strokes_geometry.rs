//! Stroke geometry: adaptive Canny on a drawn disk, the threshold formula, contour tracing on
//! known shapes, Bezier fitting of known cubics, rasterization, and the direction field on an
//! oriented sinusoidal grating.

use crate::support as common;

use brushflow::frame::GrayF32;
use brushflow::strokes::{
    self, canny, direction_coherence, fit_bezier, fit_bezier_stats, rasterize_contours, reference,
    sobel, structure_tensor, trace_contours, CannyThresholds, Contour, CubicBezier, StrokeOptions,
};
use ndarray::{Array2, Array3};

/// Anti-aliased disk (coverage from 8x8 supersampling): `inside` within radius r of (cx, cy).
fn disk(w: usize, h: usize, cx: f32, cy: f32, r: f32, inside: f32, outside: f32) -> GrayF32 {
    Array2::from_shape_fn((h, w), |(y, x)| {
        let mut cov = 0.0;
        for sy in 0..8 {
            for sx in 0..8 {
                let px = x as f32 + (sx as f32 + 0.5) / 8.0 - 0.5;
                let py = y as f32 + (sy as f32 + 0.5) / 8.0 - 0.5;
                if (px - cx).powi(2) + (py - cy).powi(2) <= r * r {
                    cov += 1.0 / 64.0;
                }
            }
        }
        outside + (inside - outside) * cov
    })
}

#[test]
fn canny_finds_disk_boundary_within_one_pixel() {
    let (cx, cy, r) = (101.3f32, 79.6f32, 41.0f32);
    let img = disk(200, 160, cx, cy, r, 0.8, 0.2);
    let (edges, th) = canny(&img, &StrokeOptions::default()).unwrap();
    let mut n = 0;
    for ((y, x), &e) in edges.indexed_iter() {
        if e != 0 {
            n += 1;
            let d = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
            assert!(
                (d - r).abs() <= 1.0,
                "edge pixel ({x}, {y}) is {:.2} px off the circle",
                d - r
            );
        }
    }
    // The whole boundary is found: every point of the circle has an edge pixel within 1 px.
    for k in 0..720 {
        let a = k as f32 * std::f32::consts::PI / 360.0;
        let (px, py) = (cx + r * a.cos(), cy + r * a.sin());
        let near = edges.indexed_iter().any(|((y, x), &e)| {
            e != 0 && ((x as f32 - px).powi(2) + (y as f32 - py).powi(2)).sqrt() <= 1.0
        });
        assert!(
            near,
            "no edge pixel within 1 px of circle point ({px:.1}, {py:.1})"
        );
    }
    assert!(
        n > 200 && n < 400,
        "{n} edge pixels for a circle of length 258"
    );
    assert!(th.high > th.low && th.low > 0.0);
}

/// Gradient magnitude statistics by the reference kernels, in f64.
fn reference_stats(img: &GrayF32, sigma: f32) -> (f64, f64) {
    let s = reference::gaussian_blur(img, sigma);
    let (gx, gy) = reference::sobel(&s);
    let m: Vec<f64> = gx
        .iter()
        .zip(gy.iter())
        .map(|(&a, &b)| ((a as f64).powi(2) + (b as f64).powi(2)).sqrt())
        .collect();
    let mean = m.iter().sum::<f64>() / m.len() as f64;
    let var = m.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / m.len() as f64;
    (mean, var.sqrt())
}

#[test]
fn adaptive_threshold_follows_the_formula() {
    let img = disk(120, 90, 60.2, 44.9, 25.0, 0.9, 0.1);
    for (k, ratio) in [(1.0f32, 0.4f32), (0.3, 0.5), (2.5, 0.3)] {
        let opts = StrokeOptions {
            canny_k: k,
            low_ratio: ratio,
            min_high_threshold: 0.0,
            ..StrokeOptions::default()
        };
        let (_, th) = canny(&img, &opts).unwrap();
        let (mean, std) = reference_stats(&img, opts.gaussian_sigma);
        let high = mean + k as f64 * std;
        assert!(
            (th.mean as f64 - mean).abs() < 1e-4 * mean,
            "mean {} vs {mean}",
            th.mean
        );
        assert!(
            (th.std as f64 - std).abs() < 1e-4 * std,
            "std {} vs {std}",
            th.std
        );
        assert!(
            (th.high as f64 - high).abs() < 1e-4 * high,
            "T_high {} vs {high}",
            th.high
        );
        assert!(
            (th.low - ratio * th.high).abs() < 1e-6,
            "T_low {} vs {}",
            th.low,
            ratio * th.high
        );
        assert_eq!(th, CannyThresholds::from_stats(th.mean, th.std, &opts));
    }
    // The floor applies when mu + k sigma is below it.
    let opts = StrokeOptions {
        min_high_threshold: 100.0,
        ..StrokeOptions::default()
    };
    let (edges, th) = canny(&img, &opts).unwrap();
    assert_eq!(th.high, 100.0);
    assert!(
        edges.iter().all(|&e| e == 0),
        "nothing passes a threshold above every gradient"
    );
}

fn map(w: usize, h: usize, pts: &[(usize, usize)]) -> Array2<u8> {
    let mut m = Array2::zeros((h, w));
    for &(x, y) in pts {
        m[[y, x]] = 1;
    }
    m
}

#[test]
fn tracing_handles_lines_loops_junctions_and_specks() {
    // An open diagonal-and-straight line: one chain from end to end, in order.
    let line: Vec<(usize, usize)> = (2..12).map(|x| (x, if x < 7 { x } else { 7 })).collect();
    let chains = trace_contours(&map(20, 20, &line));
    assert_eq!(chains.len(), 1);
    let c = &chains[0];
    assert_eq!(c.len(), line.len());
    let ends = [c[0], *c.last().unwrap()];
    assert!(
        ends.contains(&[2.0, 2.0]) && ends.contains(&[11.0, 7.0]),
        "{ends:?}"
    );
    for p in c.windows(2) {
        assert!((p[0][0] - p[1][0]).abs() <= 1.0 && (p[0][1] - p[1][1]).abs() <= 1.0);
    }
    // A square ring: one closed chain, first point repeated at the end (thinning cuts the four
    // corner pixels, whose two neighbours touch each other).
    let mut ring = Vec::new();
    for i in 3..=12 {
        ring.extend([(i, 3), (i, 12), (3, i), (12, i)]);
    }
    ring.sort();
    ring.dedup();
    let chains = trace_contours(&map(16, 16, &ring));
    assert_eq!(chains.len(), 1);
    assert_eq!(chains[0].first(), chains[0].last());
    assert_eq!(chains[0].len(), ring.len() - 4 + 1);
    // A T junction: three chains that meet at one point.
    let mut t: Vec<(usize, usize)> = (2..=18).map(|x| (x, 5)).collect();
    t.extend((6..=15).map(|y| (10, y)));
    let chains = trace_contours(&map(21, 17, &t));
    assert_eq!(chains.len(), 3, "{chains:?}");
    let meet: Vec<[f32; 2]> = chains
        .iter()
        .map(|c| {
            if c[0][1] < 6.5 && (c[0][0] - 10.0).abs() < 1.5 {
                c[0]
            } else {
                *c.last().unwrap()
            }
        })
        .collect();
    assert!(
        meet.windows(2).all(|p| p[0] == p[1]),
        "branches meet at one point: {meet:?}"
    );
    let covered: usize = chains.iter().map(|c| c.len()).sum();
    assert!(
        covered >= t.len() - 3,
        "chains cover the T ({covered} of {})",
        t.len()
    );
    // An isolated pixel and an empty map give nothing.
    assert!(trace_contours(&map(5, 5, &[(2, 2)])).is_empty());
    assert!(trace_contours(&Array2::zeros((0, 0))).is_empty());
}

/// Points along a cubic at (roughly) equal arc-length steps of `step` px.
fn sample_cubic(b: &CubicBezier, step: f32) -> Vec<[f32; 2]> {
    let dense: Vec<[f32; 2]> = (0..=4000).map(|i| b.eval(i as f32 / 4000.0)).collect();
    let mut out = vec![dense[0]];
    let mut acc = 0.0;
    for p in dense.windows(2) {
        acc += ((p[1][0] - p[0][0]).powi(2) + (p[1][1] - p[0][1]).powi(2)).sqrt();
        if acc >= step {
            out.push(p[1]);
            acc = 0.0;
        }
    }
    if out.last() != dense.last() {
        out.push(*dense.last().unwrap());
    }
    out
}

/// Distance from `p` to a chain of segments (dense sampling).
fn dist_to_curve(p: [f32; 2], segs: &[CubicBezier]) -> f32 {
    let mut best = f32::INFINITY;
    for s in segs {
        for i in 0..=400 {
            let q = s.eval(i as f32 / 400.0);
            best = best.min(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
        }
    }
    best
}

#[test]
fn bezier_fit_reproduces_known_cubics_with_few_segments() {
    let cubics = [
        CubicBezier {
            p: [[10.0, 10.0], [60.0, 0.0], [90.0, 80.0], [150.0, 60.0]],
        }, // S-ish
        CubicBezier {
            p: [[0.0, 0.0], [0.0, 50.0], [50.0, 100.0], [100.0, 100.0]],
        }, // arc
        CubicBezier {
            p: [[5.0, 5.0], [40.0, 6.0], [80.0, 4.0], [120.0, 5.0]],
        }, // near line
        CubicBezier {
            p: [[20.0, 80.0], [140.0, 0.0], [-40.0, 0.0], [80.0, 80.0]],
        }, // tight loop-ish
    ];
    for (i, b) in cubics.iter().enumerate() {
        for step in [0.5f32, 1.0, 2.0] {
            let pts = sample_cubic(b, step);
            let tol = 1.0;
            let (segs, stats) = fit_bezier_stats(&pts, tol);
            assert!(!segs.is_empty());
            let worst = pts
                .iter()
                .map(|&p| dist_to_curve(p, &segs))
                .fold(0.0f32, f32::max);
            assert!(worst < tol, "cubic {i} step {step}: max error {worst}");
            assert!(stats.error_max < tol);
            let max_segs = if i == 3 { 4 } else { 2 };
            assert!(
                segs.len() <= max_segs,
                "cubic {i} step {step}: {} segments",
                segs.len()
            );
            // Chain: starts and ends at the data, each segment starts where the last ended.
            assert_eq!(segs[0].p[0], pts[0]);
            assert_eq!(segs.last().unwrap().p[3], *pts.last().unwrap());
            for s in segs.windows(2) {
                assert_eq!(s[0].p[3], s[1].p[0]);
            }
        }
    }
}

#[test]
fn bezier_fit_meets_the_tolerance_on_noisy_and_odd_input() {
    // A circle of radius 30 with +-0.3 px deterministic jitter, closed.
    let mut pts: Vec<[f32; 2]> = (0..190)
        .map(|k| {
            let a = k as f32 * std::f32::consts::TAU / 190.0;
            let j = 0.3 * ((k * 7919 % 13) as f32 / 6.0 - 1.0);
            [50.0 + (30.0 + j) * a.cos(), 50.0 + (30.0 + j) * a.sin()]
        })
        .collect();
    pts.push(pts[0]);
    for tol in [0.5f32, 1.0, 2.0] {
        let segs = fit_bezier(&pts, tol);
        let worst = pts
            .iter()
            .map(|&p| dist_to_curve(p, &segs))
            .fold(0.0f32, f32::max);
        assert!(worst < tol, "tol {tol}: {worst}");
        if tol >= 1.0 {
            assert!(
                segs.len() <= 12,
                "tol {tol}: {} segments for a circle",
                segs.len()
            );
        }
        assert_eq!(segs.last().unwrap().p[3], segs[0].p[0], "closed");
    }
    // Degenerate input never panics.
    assert!(fit_bezier(&[], 1.0).is_empty());
    assert!(fit_bezier(&[[1.0, 1.0]], 1.0).is_empty());
    assert!(fit_bezier(&[[1.0, 1.0], [1.0, 1.0]], 1.0).is_empty());
    assert_eq!(fit_bezier(&[[1.0, 1.0], [4.0, 5.0]], 1.0).len(), 1);
    assert!(!fit_bezier(&[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]], 1.0).is_empty());
    assert!(!fit_bezier(&[[0.0, 0.0], [f32::NAN, 1.0], [3.0, 0.0]], 1.0).is_empty());
}

#[test]
fn rasterized_contours_follow_the_edges() {
    let img = disk(160, 120, 80.4, 60.2, 35.0, 0.75, 0.25);
    let rgb = Array3::from_shape_fn((120, 160, 3), |(y, x, _)| img[[y, x]]);
    let ec = strokes::edges_and_contours(&rgb, &StrokeOptions::default()).unwrap();
    assert!(!ec.contours.is_empty());
    let raster = rasterize_contours(&ec.contours, 160, 120);
    let edge_px: Vec<(f32, f32)> = ec
        .edges
        .indexed_iter()
        .filter(|(_, &e)| e != 0)
        .map(|((y, x), _)| (x as f32, y as f32))
        .collect();
    let raster_px: Vec<(f32, f32)> = raster
        .indexed_iter()
        .filter(|(_, &e)| e != 0)
        .map(|((y, x), _)| (x as f32, y as f32))
        .collect();
    let near = |p: (f32, f32), set: &[(f32, f32)]| {
        set.iter()
            .map(|q| ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt())
            .fold(f32::INFINITY, f32::min)
    };
    for &p in &raster_px {
        assert!(
            near(p, &edge_px) <= 1.5,
            "raster pixel {p:?} far from the edges"
        );
    }
    for &p in &edge_px {
        assert!(
            near(p, &raster_px) <= 1.5,
            "edge pixel {p:?} not covered by the raster"
        );
    }
    // Out-of-image and non-finite control points are skipped, not a panic.
    let wild = Contour {
        segments: vec![
            CubicBezier {
                p: [[-50.0, -50.0], [1e9, 3.0], [5.0, -1e9], [500.0, 500.0]],
            },
            CubicBezier {
                p: [[f32::NAN, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]],
            },
        ],
        closed: false,
    };
    let r = rasterize_contours(&[wild], 10, 10);
    assert_eq!(r.dim(), (10, 10));
    assert_eq!(rasterize_contours(&[], 0, 0).dim(), (0, 0));
}

/// Smallest angle between two orientations (mod pi), degrees.
fn orient_diff_deg(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(std::f32::consts::PI);
    d.min(std::f32::consts::PI - d).to_degrees()
}

#[test]
fn direction_on_oriented_grating_is_within_two_degrees() {
    let (w, h) = (160usize, 120usize);
    let opts = StrokeOptions::default();
    for deg in [0.0f32, 17.0, 30.0, 45.0, 63.0, 90.0, 112.0, 135.0, 158.0] {
        let th = deg.to_radians();
        let lambda = 12.0f32;
        let img = Array3::from_shape_fn((h, w, 3), |(y, x, _)| {
            let u = x as f32 * th.cos() + y as f32 * th.sin();
            0.5 + 0.35 * (std::f32::consts::TAU * u / lambda).sin()
        });
        let f = strokes::analyze(&img, &opts).unwrap();
        let mut worst = 0.0f32;
        for y in 15..h - 15 {
            for x in 15..w - 15 {
                worst = worst.max(orient_diff_deg(f.direction[[y, x]], th));
                assert!(
                    f.coherence[[y, x]] > 0.9,
                    "coherence {} at ({x}, {y})",
                    f.coherence[[y, x]]
                );
            }
        }
        assert!(
            worst <= 2.0,
            "grating at {deg} deg: worst direction error {worst:.3} deg"
        );
        assert!(f
            .direction
            .iter()
            .all(|d| d.abs() <= std::f32::consts::FRAC_PI_2 + 1e-6));
    }
}

#[test]
fn direction_field_matches_the_exact_reference() {
    let img = disk(90, 70, 40.0, 33.0, 20.0, 0.9, 0.2)
        + Array2::from_shape_fn((70, 90), |(y, x)| {
            0.05 * ((x as f32 * 0.7).sin() * (y as f32 * 0.3).cos())
        });
    let (gx, gy) = sobel(&img);
    let st = structure_tensor(&gx, &gy, 2.0).unwrap();
    let (d, c) = direction_coherence(&st);
    let (rd, rc) = reference::direction_coherence(&st);
    for i in 0..d.len() {
        let (y, x) = (i / 90, i % 90);
        assert!(
            (c[[y, x]] - rc[[y, x]]).abs() < 1e-4,
            "coherence at ({x},{y})"
        );
        if rc[[y, x]] > 1e-3 {
            assert!(
                orient_diff_deg(d[[y, x]], rd[[y, x]]) < 5e-3,
                "direction at ({x},{y})"
            );
        }
    }
    assert!(structure_tensor(&gx, &Array2::zeros((3, 3)), 1.0).is_err());
}

#[test]
fn fast_canny_matches_the_plain_reference() {
    // Discs, a ramp and a deterministic texture: many edge directions and some plateaus.
    let img = disk(150, 110, 70.3, 52.1, 33.0, 0.85, 0.15)
        + Array2::from_shape_fn((110, 150), |(y, x)| {
            0.25 * ((x as f32 * 0.31).sin() * (y as f32 * 0.23).cos()) + 0.001 * x as f32
        });
    let mut images = vec![img];
    if let Some(dev) = common::dev_dir() {
        for name in ["paint_scream_pan", "anim_bbb_f0011"] {
            let p = dev.join("triplets").join(name).join("frame1.png");
            let rgb = brushflow::frame::rgb8_to_f32(&image::open(p).unwrap().to_rgb8());
            images.push(strokes::gray(&rgb));
        }
    }
    for (img, opts) in images.iter().flat_map(|i| {
        [
            StrokeOptions::default(),
            StrokeOptions::fine(),
            StrokeOptions::coarse(),
        ]
        .map(|o| (i, o))
    }) {
        let (fast, th) = canny(img, &opts).unwrap();
        let (slow, rth) = reference::canny(img, &opts);
        assert!((th.high - rth.high).abs() < 1e-4 * rth.high);
        let differ = fast.iter().zip(slow.iter()).filter(|(a, b)| a != b).count();
        let edges = slow.iter().filter(|&&e| e != 0).count();
        // Float rounding between the separable and the 2D blur can flip a near-tie pixel.
        eprintln!(
            "canny sigma {}: {differ} of {edges} edge pixels differ",
            opts.gaussian_sigma
        );
        assert!(edges > 100, "reference found {edges} edge pixels");
        assert!(
            differ * 1000 <= edges,
            "{differ} of {edges} edge pixels differ"
        );
    }
}
