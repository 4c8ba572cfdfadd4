//! Synthesis with exact synthetic flows (independent of the flow estimator): pans and rotations
//! of a real painting, a textured layer over a textured background, identical keyframes, scene
//! cuts, fast paths against their references, bad input.

use brushflow::flow::FlowField;
use brushflow::frame::{rgb8_to_f32, RgbF32};
use brushflow::synth::{
    synthesize, warp, warp_reference, Ablate, Kernel, PairContext, SynthOptions,
};
use ndarray::Array2;

/// An affine camera: source position = c + s R(theta) (p - o), p an output pixel centre.
#[derive(Clone, Copy)]
struct Cam {
    c: [f64; 2],
    s: f64,
    theta: f64,
}

impl Cam {
    fn fwd(&self, o: [f64; 2], p: [f64; 2]) -> [f64; 2] {
        let (cs, sn) = (self.theta.cos(), self.theta.sin());
        let (dx, dy) = (p[0] - o[0], p[1] - o[1]);
        [
            self.c[0] + self.s * (cs * dx - sn * dy),
            self.c[1] + self.s * (sn * dx + cs * dy),
        ]
    }
    fn inv(&self, o: [f64; 2], q: [f64; 2]) -> [f64; 2] {
        let (cs, sn) = (self.theta.cos(), self.theta.sin());
        let (dx, dy) = ((q[0] - self.c[0]) / self.s, (q[1] - self.c[1]) / self.s);
        [o[0] + cs * dx + sn * dy, o[1] - sn * dx + cs * dy]
    }
    fn lerp(a: Cam, b: Cam, t: f64) -> Cam {
        Cam {
            c: [
                a.c[0] + t * (b.c[0] - a.c[0]),
                a.c[1] + t * (b.c[1] - a.c[1]),
            ],
            s: a.s + t * (b.s - a.s),
            theta: a.theta + t * (b.theta - a.theta),
        }
    }
}

/// Renders the camera's view (w x h) of `src`: each pixel the mean of 4x4 bilinear sub-samples.
fn render(src: &RgbF32, cam: Cam, w: usize, h: usize) -> RgbF32 {
    let (sh, sw, _) = src.dim();
    let o = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let mut acc = 0.0;
        for j in 0..4 {
            for i in 0..4 {
                let p = [
                    x as f64 + (i as f64 - 1.5) / 4.0,
                    y as f64 + (j as f64 - 1.5) / 4.0,
                ];
                let q = cam.fwd(o, p);
                let (qx, qy) = (
                    q[0].clamp(0.0, sw as f64 - 1.001),
                    q[1].clamp(0.0, sh as f64 - 1.001),
                );
                let (x0, y0) = (qx.floor() as usize, qy.floor() as usize);
                let (fx, fy) = ((qx - x0 as f64) as f32, (qy - y0 as f64) as f32);
                acc += (1.0 - fy) * ((1.0 - fx) * src[[y0, x0, c]] + fx * src[[y0, x0 + 1, c]])
                    + fy * ((1.0 - fx) * src[[y0 + 1, x0, c]] + fx * src[[y0 + 1, x0 + 1, c]]);
            }
        }
        acc / 16.0
    })
}

/// Exact flow from the view of camera a to that of camera b.
fn cam_flow(a: Cam, b: Cam, w: usize, h: usize) -> FlowField {
    let o = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let mut f = FlowField::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let q = b.inv(o, a.fwd(o, [x as f64, y as f64]));
            f.u[[y, x]] = (q[0] - x as f64) as f32;
            f.v[[y, x]] = (q[1] - y as f64) as f32;
        }
    }
    f
}

fn psnr_inner(a: &RgbF32, b: &RgbF32, border: usize) -> f64 {
    let (h, w, _) = a.dim();
    let mut se = 0f64;
    let mut n = 0usize;
    for y in border..h - border {
        for x in border..w - border {
            for c in 0..3 {
                let d = (a[[y, x, c]].clamp(0.0, 1.0) - b[[y, x, c]]) as f64 * 255.0;
                se += d * d;
                n += 1;
            }
        }
    }
    10.0 * (255f64.powi(2) / (se / n as f64).max(1e-12)).log10()
}

fn painting(dev: &std::path::Path) -> RgbF32 {
    let p = dev.join("sources/paintings/the_scream.jpg");
    let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    // A 1.5x-downscaled crop keeps the test small.
    let img = img
        .crop_imm(300, 400, 600, 480)
        .resize_exact(400, 320, image::imageops::Lanczos3);
    rgb8_to_f32(&img.to_rgb8())
}

fn check_camera_motion(dev: &std::path::Path, c0: Cam, c1: Cam, what: &str) {
    let src = painting(dev);
    let (w, h) = (192, 144);
    let t = 0.5;
    let (i0, i1) = (render(&src, c0, w, h), render(&src, c1, w, h));
    let truth = render(&src, Cam::lerp(c0, c1, t), w, h);
    let (v01, v10) = (cam_flow(c0, c1, w, h), cam_flow(c1, c0, w, h));
    let opts = SynthOptions::default();
    let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &opts).unwrap();
    let out = synthesize(&ctx, t as f32, &opts).unwrap();
    let p = psnr_inner(&out, &truth, 12);
    let blend = (&i0 * 0.5) + (&i1 * 0.5);
    eprintln!(
        "{what}: PSNR {p:.2} dB (linear blend {:.2})",
        psnr_inner(&blend, &truth, 12)
    );
    assert!(
        p >= 40.0,
        "{what}: PSNR {p:.2} dB away from the borders, expected >= 40"
    );
}

#[test]
fn pan_of_a_real_painting_is_reproduced() {
    let dev = require_dev!();
    let c0 = Cam {
        c: [200.0, 160.0],
        s: 1.2,
        theta: 0.0,
    };
    let c1 = Cam {
        c: [206.3, 157.9],
        s: 1.2,
        theta: 0.0,
    };
    check_camera_motion(&dev, c0, c1, "pan");
}

#[test]
fn rotation_of_a_real_painting_is_reproduced() {
    let dev = require_dev!();
    let c0 = Cam {
        c: [200.0, 160.0],
        s: 1.2,
        theta: 0.0,
    };
    let c1 = Cam {
        c: [201.0, 160.5],
        s: 1.2,
        theta: 3f64.to_radians(),
    };
    check_camera_motion(&dev, c0, c1, "rotation");
}

/// Deterministic noise-like texture in [0, 1].
fn texture(w: usize, h: usize, seed: u32, scale: f32) -> RgbF32 {
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(12345);
    let mut noise = || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        (s % 1000) as f32 / 1000.0
    };
    let n: Vec<f32> = (0..w * h * 3).map(|_| noise()).collect();
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let smooth = 0.5
            + 0.25 * ((x as f32 * scale + c as f32 * 2.0).sin() * (y as f32 * scale * 0.7).cos());
        (0.7 * smooth + 0.3 * n[(y * w + x) * 3 + c]).clamp(0.0, 1.0)
    })
}

#[test]
fn textured_layer_over_textured_background_leaves_no_ghost() {
    let (w, h) = (160, 100);
    let bg = texture(w, h, 1, 0.21);
    let layer = texture(40, 40, 2, 0.5).mapv(|v| 0.2 + 0.6 * v);
    let (lx0, ly, dx) = (30usize, 30usize, 24usize);
    let t = 0.5f32;
    let at = |x0: usize| {
        let mut img = bg.clone();
        for y in 0..40 {
            for x in 0..40 {
                for c in 0..3 {
                    img[[ly + y, x0 + x, c]] = layer[[y, x, c]];
                }
            }
        }
        img
    };
    let (i0, i1) = (at(lx0), at(lx0 + dx));
    let xt = lx0 + dx / 2;
    let truth = at(xt);
    let mut v01 = FlowField::zeros(w, h);
    let mut v10 = FlowField::zeros(w, h);
    for y in ly..ly + 40 {
        for x in 0..40 {
            v01.u[[y, lx0 + x]] = dx as f32;
            v10.u[[y, lx0 + dx + x]] = -(dx as f32);
        }
    }
    // The flows here are exact, with one-pixel steps at the layer's edges: the full-size
    // splat keeps the whole layer; the half-size one (`splat_scale` 1, the presets' choice for
    // the estimator's flows, which carry no detail finer than their 2- or 4-pixel search
    // scale) blends the flows at t over the two pixels at each edge, so there only the layer's
    // interior is held to the bar. Neither leaves a ghost where the layer was. (The
    // quarter-size splat, `splat_scale` 2, does here: uncovered MAE 21.5, docs/TUNING.md.)
    for splat_scale in [0, 1] {
        let opts = SynthOptions {
            splat_scale,
            ..SynthOptions::default()
        };
        let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &opts).unwrap();
        let out = synthesize(&ctx, t, &opts).unwrap();
        // Uncovered: where the layer was in I0 but no longer is at t (visible in I1 only).
        let mut sad = 0f64;
        let mut n = 0;
        for y in ly + 1..ly + 39 {
            for x in lx0 + 1..xt - 1 {
                for c in 0..3 {
                    sad += ((out[[y, x, c]] - truth[[y, x, c]]).abs() * 255.0) as f64;
                    n += 1;
                }
            }
        }
        let mae = sad / n as f64;
        let edge = [0, 2][splat_scale];
        let mut se = 0f64;
        let mut m = 0;
        for y in ly + edge..ly + 40 - edge {
            for x in xt + edge..xt + 40 - edge {
                for c in 0..3 {
                    se += (((out[[y, x, c]] - truth[[y, x, c]]) * 255.0) as f64).powi(2);
                    m += 1;
                }
            }
        }
        let layer_psnr = 10.0 * (255f64.powi(2) / (se / m as f64).max(1e-12)).log10();
        eprintln!(
            "splat_scale {splat_scale}: uncovered MAE {mae:.3} grey levels, layer PSNR {layer_psnr:.2} dB"
        );
        assert!(
            mae <= 2.0,
            "splat_scale {splat_scale}: uncovered region MAE {mae:.3} grey levels (ghost), expected <= 2"
        );
        assert!(
            layer_psnr >= 35.0,
            "splat_scale {splat_scale}: layer PSNR {layer_psnr:.2} dB, expected >= 35"
        );
    }
}

#[test]
fn identical_keyframes_give_the_keyframe_back() {
    let img = texture(64, 48, 5, 0.3);
    // Even with nonsense flows.
    let mut v = FlowField::zeros(64, 48);
    v.u.iter_mut()
        .enumerate()
        .for_each(|(i, x)| *x = (i % 7) as f32 - 3.0);
    for ab in [
        Ablate::default(),
        Ablate::parse("select,rigidity,stroke-targets").unwrap(),
    ] {
        let opts = SynthOptions {
            ablate: ab,
            ..SynthOptions::default()
        };
        let ctx = PairContext::new(&img, &img, &v, &v, None, &opts).unwrap();
        for t in [0.0, 0.25, 0.5, 0.9, 1.0] {
            assert_eq!(synthesize(&ctx, t, &opts).unwrap(), img, "t = {t}");
        }
    }
}

#[test]
fn scene_cut_repeats_the_nearer_keyframe() {
    let (w, h) = (80, 60);
    let a = texture(w, h, 7, 0.3).mapv(|v| 0.05 + 0.3 * v);
    let b = texture(w, h, 8, 0.17).mapv(|v| 0.6 + 0.4 * v);
    // A flow estimator's answer on a cut: large, inconsistent vectors.
    let mut v01 = FlowField::zeros(w, h);
    let mut v10 = FlowField::zeros(w, h);
    for (i, (u, v)) in v01.u.iter_mut().zip(v01.v.iter_mut()).enumerate() {
        *u = ((i * 37) % 23) as f32 - 11.0;
        *v = ((i * 11) % 17) as f32 - 8.0;
    }
    for (i, u) in v10.u.iter_mut().enumerate() {
        *u = ((i * 13) % 19) as f32 - 9.0;
    }
    let opts = SynthOptions::default();
    let ctx = PairContext::new(&a, &b, &v01, &v10, None, &opts).unwrap();
    assert!(
        ctx.scene_cut().is_some(),
        "not detected as a cut: {:?}",
        ctx.cut_stats()
    );
    assert_eq!(synthesize(&ctx, 0.3, &opts).unwrap(), a);
    assert_eq!(synthesize(&ctx, 0.7, &opts).unwrap(), b);
    // The same content under a real motion is not a cut.
    let zero = FlowField::zeros(w, h);
    let ctx = PairContext::new(&a, &a.mapv(|v| v * 0.97), &zero, &zero, None, &opts).unwrap();
    assert!(
        ctx.scene_cut().is_none(),
        "false cut: {:?}",
        ctx.cut_stats()
    );
}

#[test]
fn fast_warp_matches_reference() {
    let img = texture(57, 41, 9, 0.4);
    let fu = Array2::from_shape_fn((41, 57), |(y, x)| {
        3.0 * ((x + 2 * y) as f32 * 0.13).sin() - 0.4
    });
    let fv = Array2::from_shape_fn((41, 57), |(y, x)| 2.5 * ((x * y) as f32 * 0.01).cos() + 0.3);
    for k in [Kernel::Bilinear, Kernel::Bicubic] {
        let a = warp(&img, &fu, &fv, k, -0.5).unwrap();
        let b = warp_reference(&img, &fu, &fv, k, -0.5);
        let err = a
            .iter()
            .zip(b.iter())
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(err < 1e-5, "{k:?}: fast and reference warp differ by {err}");
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let img = texture(20, 10, 1, 0.3);
    let other = texture(21, 10, 1, 0.3);
    let f = FlowField::zeros(20, 10);
    let o = SynthOptions::default();
    assert!(PairContext::new(&img, &other, &f, &f, None, &o).is_err());
    assert!(PairContext::new(&img, &img, &FlowField::zeros(5, 5), &f, None, &o).is_err());
    let mut nan = f.clone();
    nan.u[[3, 4]] = f32::NAN;
    let e = PairContext::new(&img, &img, &nan, &f, None, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("x=4, y=3"), "{e}");
    let ctx = PairContext::new(&img, &texture(20, 10, 2, 0.3), &f, &f, None, &o).unwrap();
    assert!(synthesize(&ctx, 1.5, &o).is_err());
    assert!(synthesize(&ctx, f32::NAN, &o).is_err());
    let bad = SynthOptions {
        select_power: 0.0,
        ..SynthOptions::default()
    };
    assert!(synthesize(&ctx, 0.5, &bad).is_err());
    let wide = SynthOptions {
        splat_fill: 5,
        ..SynthOptions::default()
    };
    let e = synthesize(&ctx, 0.5, &wide).unwrap_err().to_string();
    assert!(e.contains("splat_fill"), "{e}");
    assert!(Ablate::parse("aa,bogus").is_err());
    let empty = RgbF32::zeros((0, 0, 3));
    assert!(PairContext::new(
        &empty,
        &empty,
        &FlowField::zeros(0, 0),
        &FlowField::zeros(0, 0),
        None,
        &o
    )
    .is_err());
    // One-pixel and one-row frames work.
    for (w, h) in [(1, 1), (7, 1), (1, 5)] {
        let a = texture(w, h, 3, 0.3);
        let b = texture(w, h, 4, 0.3);
        let z = FlowField::zeros(w, h);
        let ctx = PairContext::new(&a, &b, &z, &z, None, &o).unwrap();
        assert_eq!(synthesize(&ctx, 0.5, &o).unwrap().dim(), (h, w, 3));
    }
}
