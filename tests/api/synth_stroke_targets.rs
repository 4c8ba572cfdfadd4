//! Stroke targets (eq. 11-13) on drawn strokes moved by known motions with exact flows: E_target
//! at t lands on the stroke drawn at t, the affine guide recovers a rotation and a scale, a TPS
//! explains a bend the affine map cannot, unmatched strokes weigh less, t = 0 and t = 1 give
//! the keyframes' contours, the parallel form equals its reference bit for bit, bad input.

use brushflow::flow::FlowField;
use brushflow::frame::{GrayF32, RgbF32};
use brushflow::strokes::{self, StrokeFields, StrokeOptions};
use brushflow::synth::{
    stroke_targets, stroke_targets_reference, Guide, StrokeTargetOptions, StrokeTargets,
};
use ndarray::Array2;

const W: usize = 200;
const H: usize = 160;
const CX: f32 = 100.0;
const CY: f32 = 80.0;

type P = [f32; 2];

/// A stroke's centre line as a polyline.
fn polyline(f: impl Fn(f32) -> P, n: usize) -> Vec<P> {
    (0..=n).map(|k| f(k as f32 / n as f32)).collect()
}

fn seg_dist(p: P, a: P, b: P) -> f32 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let l2 = d[0] * d[0] + d[1] * d[1];
    let s = if l2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((p[0] - a[0] - s * d[0]).powi(2) + (p[1] - a[1] - s * d[1]).powi(2)).sqrt()
}

/// Dark strokes (width `width` px, anti-aliased) along the polylines on a light ground.
fn draw(lines: &[Vec<P>], width: f32) -> RgbF32 {
    let mut cov = Array2::<f32>::zeros((H, W));
    for line in lines {
        for s in line.windows(2) {
            let (a, b) = (s[0], s[1]);
            let r = width / 2.0 + 1.0;
            let x0 = (a[0].min(b[0]) - r).floor().max(0.0) as usize;
            let x1 = ((a[0].max(b[0]) + r).ceil() as usize).min(W - 1);
            let y0 = (a[1].min(b[1]) - r).floor().max(0.0) as usize;
            let y1 = ((a[1].max(b[1]) + r).ceil() as usize).min(H - 1);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let d = seg_dist([x as f32, y as f32], a, b);
                    let c = (width / 2.0 + 0.5 - d).clamp(0.0, 1.0);
                    cov[[y, x]] = cov[[y, x]].max(c);
                }
            }
        }
    }
    RgbF32::from_shape_fn((H, W, 3), |(y, x, _)| 0.9 - 0.75 * cov[[y, x]])
}

fn analyze(img: &RgbF32) -> StrokeFields {
    strokes::analyze(img, &StrokeOptions::default()).unwrap()
}

fn flow_of(f: impl Fn(P) -> P) -> FlowField {
    let mut fl = FlowField::zeros(W, H);
    for y in 0..H {
        for x in 0..W {
            let p = [x as f32, y as f32];
            let q = f(p);
            fl.u[[y, x]] = q[0] - p[0];
            fl.v[[y, x]] = q[1] - p[1];
        }
    }
    fl
}

/// A straight line and an S-shaped curve.
fn scene(map: &impl Fn(P) -> P) -> Vec<Vec<P>> {
    let line = polyline(|s| map([40.0 + 60.0 * s, 40.0 + 20.0 * s]), 200);
    let curve = polyline(
        |s| {
            let x = 60.0 + 90.0 * s;
            map([x, 105.0 + 14.0 * (s * std::f32::consts::TAU).sin()])
        },
        400,
    );
    vec![line, curve]
}

/// Rotation by `deg` and scale `s` about the image centre, blended to time `t`.
fn similarity(deg: f32, s: f32, t: f32) -> impl Fn(P) -> P {
    let th = (deg * t).to_radians();
    let sc = 1.0 + (s - 1.0) * t;
    move |p: P| {
        let (dx, dy) = (p[0] - CX, p[1] - CY);
        [
            CX + sc * (th.cos() * dx - th.sin() * dy),
            CY + sc * (th.sin() * dx + th.cos() * dy),
        ]
    }
}

fn similarity_inv(deg: f32, s: f32) -> impl Fn(P) -> P {
    let th = (-deg).to_radians();
    move |p: P| {
        let (dx, dy) = ((p[0] - CX) / s, (p[1] - CY) / s);
        [
            CX + th.cos() * dx - th.sin() * dy,
            CY + th.sin() * dx + th.cos() * dy,
        ]
    }
}

/// Fraction of the edge pixels of `edges` that have an E_target >= 0.5 pixel within `r` px, and
/// fraction of the E_target >= 0.5 pixels that have an edge pixel within `r` px.
fn agreement(e: &GrayF32, edges: &Array2<u8>, r: f32) -> (f32, f32) {
    let near = |a: &dyn Fn(usize, usize) -> bool, b: &dyn Fn(usize, usize) -> bool| {
        let (mut n, mut ok) = (0usize, 0usize);
        let ri = r.ceil() as i64;
        for y in 0..H {
            for x in 0..W {
                if !a(x, y) {
                    continue;
                }
                n += 1;
                let mut found = false;
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                        if xx < 0 || yy < 0 || xx >= W as i64 || yy >= H as i64 {
                            continue;
                        }
                        if ((dx * dx + dy * dy) as f32).sqrt() <= r && b(xx as usize, yy as usize) {
                            found = true;
                        }
                    }
                }
                ok += found as usize;
            }
        }
        assert!(n > 0, "nothing to compare");
        ok as f32 / n as f32
    };
    let is_edge = |x: usize, y: usize| edges[[y, x]] != 0;
    let is_target = |x: usize, y: usize| e[[y, x]] >= 0.5;
    (near(&is_edge, &is_target), near(&is_target, &is_edge))
}

/// The edge map of the contours only (Canny pixels that were vectorized).
fn contour_edges(s: &StrokeFields) -> Array2<u8> {
    strokes::rasterize_contours(&s.contours, s.width, s.height)
}

struct Case {
    s0: StrokeFields,
    s1: StrokeFields,
    f01: FlowField,
    f10: FlowField,
}

impl Case {
    fn targets(&self, t: f32) -> StrokeTargets {
        stroke_targets(
            &self.s0,
            &self.s1,
            &self.f01,
            &self.f10,
            t,
            &StrokeTargetOptions::default(),
        )
        .unwrap()
    }
}

fn similarity_case(deg: f32, s: f32) -> Case {
    let id = |p: P| p;
    let i0 = draw(&scene(&id), 4.0);
    let i1 = draw(&scene(&similarity(deg, s, 1.0)), 4.0 * s);
    Case {
        s0: analyze(&i0),
        s1: analyze(&i1),
        f01: flow_of(similarity(deg, s, 1.0)),
        f10: flow_of(similarity_inv(deg, s)),
    }
}

fn translation_case(d: P) -> (Case, impl Fn(f32) -> RgbF32) {
    let shift = move |t: f32| move |p: P| [p[0] + t * d[0], p[1] + t * d[1]];
    let i0 = draw(&scene(&shift(0.0)), 4.0);
    let i1 = draw(&scene(&shift(1.0)), 4.0);
    let case = Case {
        s0: analyze(&i0),
        s1: analyze(&i1),
        f01: flow_of(shift(1.0)),
        f10: flow_of(shift(-1.0)),
    };
    (case, move |t: f32| draw(&scene(&shift(t)), 4.0))
}

#[test]
fn e_target_lands_on_the_translated_stroke_at_t() {
    let (case, at) = translation_case([5.0, 11.0]);
    for t in [0.25f32, 0.5, 0.75] {
        let tg = case.targets(t);
        let truth = contour_edges(&analyze(&at(t)));
        let (recall, precision) = agreement(&tg.edges, &truth, 1.0);
        assert!(
            recall >= 0.95 && precision >= 0.95,
            "t = {t}: {:.1}% of the true outline has E_target within 1 px, {:.1}% of E_target \
             is within 1 px of it",
            recall * 100.0,
            precision * 100.0
        );
        // The same E_target is far from the strokes' t = 0 place (the test can tell).
        let (r0, _) = agreement(&tg.edges, &contour_edges(&case.s0), 1.0);
        assert!(
            t < 0.5 || r0 < 0.5,
            "t = {t}: E_target also covers I0's outline ({r0})"
        );
        // A rigid translation is matched and needs no TPS.
        let matched = tg.strokes.iter().filter(|s| s.matched()).count();
        // Each drawn stroke's outline is one closed contour: two strokes, both matched.
        assert!(matched >= 2, "only {matched} matched strokes");
        for s in tg.strokes.iter().filter(|s| s.matched()) {
            assert_eq!(
                s.guide,
                Guide::Affine,
                "translation called non-rigid: {s:?}"
            );
            let (a, c) = (s.affine, [5.0f32, 11.0]);
            assert!(
                (a[0][2] - c[0]).abs() < 0.3 && (a[1][2] - c[1]).abs() < 0.3,
                "{a:?}"
            );
        }
    }
}

#[test]
fn affine_guide_recovers_rotation_and_scale() {
    let (deg, s) = (10.0f32, 1.1f32);
    let case = similarity_case(deg, s);
    let (t0, th, t1) = (case.targets(0.0), case.targets(0.5), case.targets(1.0));
    let long: Vec<usize> = (0..th.strokes.len())
        .filter(|&k| th.strokes[k].matched() && th.strokes[k].curve.len() >= 3)
        .collect();
    assert!(long.len() >= 2, "{} long matched strokes", long.len());
    let wrap = |a: f32| {
        let pi = std::f32::consts::PI;
        (a + pi / 2.0).rem_euclid(pi) - pi / 2.0
    };
    for &k in &long {
        let st = &th.strokes[k];
        assert!(
            (st.rotation.to_degrees() - deg).abs() < 0.75,
            "stroke {k}: rotation {:.2} deg, expected {deg}",
            st.rotation.to_degrees()
        );
        assert!(
            (st.scale[0] - s).abs() < 0.03 && (st.scale[1] - s).abs() < 0.03,
            "stroke {k}: scale {:?}, expected {s}",
            st.scale
        );
        // D* turns with the motion: half the rotation at t = 0.5, all of it at t = 1.
        let half = wrap(st.direction - t0.strokes[k].direction).to_degrees();
        let full = wrap(t1.strokes[k].direction - t0.strokes[k].direction).to_degrees();
        assert!(
            (half - deg / 2.0).abs() < 2.0 && (full - deg).abs() < 2.5,
            "stroke {k}: D* turned {half:.2} deg by t = 0.5 and {full:.2} by t = 1"
        );
        // T* grows with the scale: between the keyframes' widths at t = 0.5, above I0's.
        let (w0, wh, w1) = (
            t0.strokes[k].thickness,
            st.thickness,
            t1.strokes[k].thickness,
        );
        assert!(
            w1 > w0 && wh >= w0 && wh <= w1 + 0.25,
            "stroke {k}: widths {w0} {wh} {w1}"
        );
    }
}

#[test]
fn keyframe_times_reproduce_the_keyframe_contours() {
    let case = similarity_case(10.0, 1.1);
    for (t, s) in [(0.0f32, &case.s0), (1.0, &case.s1)] {
        let tg = case.targets(t);
        let (recall, precision) = agreement(&tg.edges, &contour_edges(s), 1.0);
        assert!(
            recall >= 0.97 && precision >= 0.97,
            "t = {t}: recall {recall}, precision {precision} against the keyframe's contours"
        );
    }
    // And the other keyframe's contours are not reproduced (the comparison can fail).
    let (recall, _) = agreement(&case.targets(0.0).edges, &contour_edges(&case.s1), 1.0);
    assert!(recall < 0.6, "t = 0 also covers I1 ({recall})");
}

#[test]
fn tps_explains_a_bend_that_the_affine_map_cannot() {
    let k = 0.004f32;
    let bend = move |t: f32| move |p: P| [p[0], p[1] + t * k * (p[0] - CX).powi(2)];
    let lines = |t: f32| vec![polyline(|s| bend(t)([40.0 + 120.0 * s, 60.0]), 400)];
    let (i0, i1) = (draw(&lines(0.0), 4.0), draw(&lines(1.0), 4.0));
    let case = Case {
        s0: analyze(&i0),
        s1: analyze(&i1),
        f01: flow_of(bend(1.0)),
        f10: flow_of(bend(-1.0)),
    };
    let tg = case.targets(0.5);
    let matched: Vec<_> = tg.strokes.iter().filter(|s| s.matched()).collect();
    assert!(!matched.is_empty(), "the bent line was not matched");
    for s in &matched {
        let tps = s.tps_residual.expect("a bend must trigger the TPS");
        assert_eq!(s.guide, Guide::Tps);
        assert!(
            s.affine_residual > 1.0 && tps < 0.5 * s.affine_residual,
            "affine residual {:.3} px, TPS residual {tps:.3} px",
            s.affine_residual
        );
    }
    // D* follows the local slope of the bend: at t = 0.5 the outline's normal at x turns by
    // atan(0.5 * 2k (x - cx)); compare at pixels near both ends.
    let truth_edges = contour_edges(&analyze(&draw(&lines(0.5), 4.0)));
    let (recall, precision) = agreement(&tg.edges, &truth_edges, 1.0);
    assert!(recall >= 0.93 && precision >= 0.93, "{recall} {precision}");
    let mut worst = 0.0f32;
    for x in [55usize, 60, 140, 145] {
        for y in 0..H {
            if tg.edges[[y, x]] < 0.9 {
                continue;
            }
            let th = 0.5 * tg.direction[1][[y, x]].atan2(tg.direction[0][[y, x]]);
            let slope = (k * (x as f32 - CX)).atan(); // at t = 0.5: 0.5 * 2k (x - cx)
            let expect = std::f32::consts::FRAC_PI_2 + slope;
            let pi = std::f32::consts::PI;
            let err = ((th - expect + pi / 2.0).rem_euclid(pi) - pi / 2.0).abs();
            worst = worst.max(err);
        }
    }
    assert!(
        worst.to_degrees() < 5.0,
        "D* is {:.1} deg off the bend's local normal",
        worst.to_degrees()
    );
}

#[test]
fn unmatched_strokes_weigh_less() {
    // I0 has two lines; in I1 the second is gone (painted over). The flow is the translation.
    let d = [6.0f32, 2.0];
    let shift = move |t: f32| move |p: P| [p[0] + t * d[0], p[1] + t * d[1]];
    let a = |t: f32| polyline(|s| shift(t)([40.0 + 100.0 * s, 40.0]), 200);
    let b = polyline(|s| [40.0 + 100.0 * s, 110.0], 200);
    let (i0, i1) = (draw(&[a(0.0), b], 4.0), draw(&[a(1.0)], 4.0));
    let case = Case {
        s0: analyze(&i0),
        s1: analyze(&i1),
        f01: flow_of(shift(1.0)),
        f10: flow_of(shift(-1.0)),
    };
    let tg = case.targets(0.5);
    let opts = StrokeTargetOptions::default();
    let (mut kept, mut gone) = (Vec::new(), Vec::new());
    for s in &tg.strokes {
        let y = s.curve[0].p[0][1];
        if y < 75.0 {
            kept.push(s)
        } else {
            gone.push(s)
        }
    }
    assert!(kept.iter().any(|s| s.matched()), "line A not matched");
    assert!(!gone.is_empty(), "line B has no stroke at t");
    for s in &gone {
        assert!(!s.matched(), "line B matched to {:?}", s.from1);
        assert_eq!(s.weight, opts.unmatched_weight);
    }
    let min_matched = kept
        .iter()
        .filter(|s| s.matched())
        .map(|s| s.weight)
        .fold(f32::INFINITY, f32::min);
    assert!(min_matched > opts.unmatched_weight);
    // The weight map: over line A's place at t higher than over line B's.
    let mean_w = |y0: usize, y1: usize| {
        let (mut s, mut n) = (0.0, 0);
        for y in y0..y1 {
            for x in 0..W {
                if tg.edges[[y, x]] > 0.0 {
                    s += tg.weight[[y, x]];
                    n += 1;
                }
            }
        }
        assert!(n > 0);
        s / n as f32
    };
    assert!(mean_w(30, 50) > mean_w(100, 125) + 0.2);
}

#[test]
fn parallel_form_equals_reference_bit_for_bit() {
    let case = similarity_case(-7.0, 0.95);
    let opts = StrokeTargetOptions::default();
    let reference =
        stroke_targets_reference(&case.s0, &case.s1, &case.f01, &case.f10, 0.4, &opts).unwrap();
    assert!(!reference.strokes.is_empty());
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let fast = pool
            .install(|| stroke_targets(&case.s0, &case.s1, &case.f01, &case.f10, 0.4, &opts))
            .unwrap();
        assert!(
            fast == reference,
            "{threads} threads differ from the reference"
        );
    }
}

#[test]
fn svg_has_one_path_per_stroke() {
    let (case, _) = translation_case([4.0, -3.0]);
    let tg = case.targets(0.5);
    let svg = tg.to_svg(W, H);
    assert_eq!(svg.matches("<path ").count(), tg.strokes.len());
    assert_eq!(
        svg.matches(r#"class="matched""#).count(),
        tg.matched_count()
    );
    assert!(tg.matched_count() > 0);
    assert!(svg.contains(" C ") && svg.contains("data-direction="));
}

#[test]
fn bad_inputs_are_refused() {
    let (case, _) = translation_case([1.0, 0.0]);
    let opts = StrokeTargetOptions::default();
    let small = FlowField::zeros(W - 1, H);
    let e = stroke_targets(&case.s0, &case.s1, &small, &case.f10, 0.5, &opts).unwrap_err();
    assert!(e.to_string().contains("V01"), "{e}");
    let e = stroke_targets(&case.s0, &case.s1, &case.f01, &case.f10, 1.5, &opts).unwrap_err();
    assert!(e.to_string().contains("t 1.5"), "{e}");
    let bad = StrokeTargetOptions {
        unmatched_weight: 0.6,
        ..opts.clone()
    };
    let e = bad.validate().unwrap_err();
    assert!(e.to_string().contains("unmatched_weight"), "{e}");
    assert!(opts.validate().is_ok());
    // Frames without strokes give empty targets.
    let flat = analyze(&RgbF32::from_elem((H, W, 3), 0.5));
    let z = FlowField::zeros(W, H);
    let tg = stroke_targets(&flat, &flat, &z, &z, 0.5, &opts).unwrap();
    assert!(tg.strokes.is_empty() && tg.edges.iter().all(|&v| v == 0.0));
}
