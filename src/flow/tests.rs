//! Unit tests of the flow kernels against their plain references, on a deterministic textured
//! image (no data files needed).

use super::patch::{
    densify, densify_reference, fast_search_patch, positions, search_patch_reference, Grid,
    LevelImages,
};
use super::plane::{sobel, Padded, Plane};
use super::variational::{refine, refine_reference, VarParams};
use crate::cpu::CpuLevel;

/// A smooth, richly textured image in [0, 255] (sum of a few sinusoids and a hashed noise
/// blurred by averaging), and the same texture displaced by (du, dv).
fn texture(w: usize, h: usize, du: f32, dv: f32) -> Plane {
    let mut p = Plane::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32 - du, y as f32 - dv);
            let v = 0.5
                + 0.18 * (0.21 * xf + 0.05 * yf).sin()
                + 0.14 * (0.09 * xf - 0.23 * yf).cos()
                + 0.1 * (0.37 * xf + 0.31 * yf).sin() * (0.11 * yf).cos();
            p.data[y * w + x] = 255.0 * v;
        }
    }
    p
}

#[test]
fn patch_positions_cover_every_pixel() {
    for (n, p, s) in [(100, 8, 3), (8, 8, 3), (9, 8, 4), (57, 12, 5), (7, 8, 3)] {
        let v = positions(n, p, s);
        if n < p {
            assert!(v.is_empty());
            continue;
        }
        let mut covered = vec![false; n];
        for &x in &v {
            covered[x..x + p].iter_mut().for_each(|c| *c = true);
        }
        assert!(covered.iter().all(|&c| c), "n {n} p {p} s {s}: {v:?}");
        assert_eq!(*v.last().unwrap(), n - p);
    }
}

#[test]
fn fast_patch_search_matches_reference() {
    let (w, h) = (96, 80);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 2.3, -1.6);
    let (gx, gy) = sobel(&a);
    for p in [4usize, 8, 12, 16] {
        let pad = p + 2;
        let bp = Padded::new(&b, pad);
        let lv = LevelImages {
            i0: &a,
            gx: &gx,
            gy: &gy,
            i1: &bp,
        };
        let mut worst = 0.0f32;
        for &(x0, y0) in &[
            (10usize, 12usize),
            (40, 30),
            (0, 0),
            (w - p, h - p),
            (60, 50),
        ] {
            for init in [[0.0f32, 0.0], [3.0, -1.0], [-200.0, 300.0]] {
                let r = search_patch_reference(&a, &b, pad, p, x0, y0, init, 20);
                for fma in [false, true] {
                    let f = fast_search_patch(&lv, p, x0, y0, init, 20, fma);
                    let d = ((f[0] - r[0]).powi(2) + (f[1] - r[1]).powi(2)).sqrt();
                    worst = worst.max(d);
                }
            }
        }
        // Tolerance: f32 sums vs f64, compounded over 20 Gauss-Newton steps.
        assert!(
            worst < 2e-3,
            "patch {p}: fast vs reference differ by {worst} px"
        );
        // And the search finds the displacement on an interior patch (4x4 patches of this smooth
        // texture are too ambiguous to ask that of).
        for fma in [false, true] {
            let f = fast_search_patch(&lv, p, 40, 30, [0.0, 0.0], 20, fma);
            assert!(
                p == 4 || (f[0] - 2.3).abs() < 0.05 && (f[1] + 1.6).abs() < 0.05,
                "patch {p}: found {f:?}"
            );
        }
    }
}

/// The whole scale's search (both propagation sweeps, as the presets run it) with the AVX2 +
/// FMA patch kernels against the bit-exact AVX2 copy of the portable form: the same flows up
/// to rounding (f32 sums in another order), on a texture moved by a smooth non-uniform field.
#[test]
fn fma_patch_search_matches_portable() {
    if !CpuLevel::detect().fma() {
        eprintln!("skipped: this CPU has no AVX2 + FMA");
        return;
    }
    let (w, h) = (160, 96);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 3.4, -2.2);
    let (gx, gy) = sobel(&a);
    let bp = Padded::new(&b, 10);
    let lv = LevelImages {
        i0: &a,
        gx: &gx,
        gy: &gy,
        i1: &bp,
    };
    for (p, s) in [(8usize, 3usize), (8, 4), (12, 4)] {
        let grid = Grid::new(w, h, p, s);
        let init: Vec<[f32; 2]> = (0..grid.len())
            .map(|k| [(k % 7) as f32 * 0.5, -((k % 5) as f32) * 0.4])
            .collect();
        for iters in [2usize, 16] {
            let port = super::patch::search_level(&lv, &grid, &init, iters, true, CpuLevel::Avx2);
            let fma = super::patch::search_level(&lv, &grid, &init, iters, true, CpuLevel::Avx2Fma);
            let worst = port
                .iter()
                .zip(&fma)
                .map(|(q, f)| ((q[0] - f[0]).powi(2) + (q[1] - f[1]).powi(2)).sqrt())
                .fold(0.0f32, f32::max);
            let mean = port
                .iter()
                .zip(&fma)
                .map(|(q, f)| ((q[0] - f[0]).powi(2) + (q[1] - f[1]).powi(2)).sqrt())
                .sum::<f32>()
                / port.len() as f32;
            eprintln!("p {p} s {s} iters {iters}: mean {mean} worst {worst} px");
            // The Gauss-Newton step subtracts sums of order 1e7 (`sum gx W` against `m sum gx`
            // and `sum gx T`), so the order of the f32 additions moves an unconverged
            // (2-iteration) result by about 1e-3 px either way, and may flip a propagation
            // choice between two near-equal candidates on a few patches.
            assert!(
                mean < 5e-3 && worst < 0.5,
                "p {p} s {s} iters {iters}: mean {mean} worst {worst} px"
            );
            let moved = fma
                .iter()
                .filter(|f| (f[0] - 3.4).abs() < 0.1 && (f[1] + 2.2).abs() < 0.1)
                .count();
            assert!(
                moved * 10 >= fma.len() * 9,
                "p {p} s {s}: {moved} of {}",
                fma.len()
            );
        }
    }
}

#[test]
fn fast_densify_matches_reference() {
    let (w, h) = (70, 45);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 1.5, 0.5);
    let grid = Grid::new(w, h, 8, 3);
    // Varied patch flows, some pointing far outside the frame.
    let flows: Vec<[f32; 2]> = (0..grid.len())
        .map(|k| {
            let t = k as f32;
            [
                1.5 + (t * 0.37).sin() * 2.0,
                0.5 + (t * 0.11).cos() * 1.5 + if k % 17 == 0 { 90.0 } else { 0.0 },
            ]
        })
        .collect();
    let bp = Padded::new(&b, 10);
    let (ru, rv) = densify_reference(&a, &b, &grid, &flows);
    // The AVX2 copy of the portable form, and the AVX2 + FMA kernel of 8 x 8 patches.
    for cpu in [CpuLevel::Reference, CpuLevel::Avx2, CpuLevel::Avx2Fma] {
        let mut u = Plane::zeros(w, h);
        let mut v = Plane::zeros(w, h);
        densify(&a, &bp, &grid, &flows, &mut u, &mut v, cpu);
        let worst = u
            .data
            .iter()
            .zip(&ru.data)
            .chain(v.data.iter().zip(&rv.data))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        // f32 vs f64 weighted averages of flows up to 90 px: 1e-5 relative.
        assert!(worst < 1e-3, "densify {cpu:?} vs reference: {worst}");
    }
}

#[test]
fn fast_refinement_matches_reference() {
    // Odd sizes exercise the red-black split layout's partial rows.
    for (w, h) in [(41usize, 33usize), (40, 30), (1, 9), (9, 1), (2, 2)] {
        let a = texture(w, h, 0.0, 0.0);
        let b = texture(w, h, 0.8, -0.6);
        let mut u0 = Plane::zeros(w, h);
        let mut v0 = Plane::zeros(w, h);
        for k in 0..w * h {
            u0.data[k] = 0.5 + 0.2 * ((k % 7) as f32 - 3.0) / 3.0;
            v0.data[k] = -0.4 + if k % 13 == 0 { 30.0 } else { 0.0 };
        }
        let prm = VarParams {
            alpha: 20.0,
            delta: 5.0,
            gamma: 10.0,
            outer: 3,
            inner: 4,
            omega: 1.6,
            cpu: CpuLevel::detect(),
        };
        let (mut fu, mut fv) = (u0.clone(), v0.clone());
        refine(&a, &b, &mut fu, &mut fv, &prm);
        let (mut ru, mut rv) = (u0.clone(), v0.clone());
        refine_reference(&a, &b, &mut ru, &mut rv, &prm);
        let worst = fu
            .data
            .iter()
            .zip(&ru.data)
            .chain(fv.data.iter().zip(&rv.data))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 2e-3,
            "{w}x{h}: refine fast vs reference differ by {worst}"
        );
        assert!(fu.data.iter().chain(&fv.data).all(|x| x.is_finite()));
    }
}

/// The AVX2 copies of the refinement row kernels compute the same values as the portable ones
/// (same scalar code, no FMA, no reordering): tolerance 0. Other tests running meanwhile see
/// either form, which is harmless for the same reason.
#[test]
fn avx2_refinement_equals_portable() {
    for (w, h) in [(67usize, 45usize), (40, 31), (3, 17)] {
        let a = texture(w, h, 0.0, 0.0);
        let b = texture(w, h, 1.3, 0.7);
        let u0 = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|k| 0.3 * ((k % 11) as f32 - 5.0) / 5.0)
                .collect(),
        };
        let v0 = Plane {
            w,
            h,
            data: (0..w * h).map(|k| 0.2 * ((k % 5) as f32 - 2.0)).collect(),
        };
        let prm = VarParams {
            alpha: 20.0,
            delta: 5.0,
            gamma: 10.0,
            outer: 3,
            inner: 4,
            omega: 1.6,
            cpu: CpuLevel::detect(),
        };
        let run = |cpu: CpuLevel| {
            let (mut fu, mut fv) = (u0.clone(), v0.clone());
            refine(&a, &b, &mut fu, &mut fv, &VarParams { cpu, ..prm });
            (fu, fv)
        };
        let (pu, pv) = run(CpuLevel::Reference);
        let (su, sv) = run(CpuLevel::detect());
        assert_eq!(
            pu.data, su.data,
            "{w}x{h}: u differs between AVX2 and portable"
        );
        assert_eq!(
            pv.data, sv.data,
            "{w}x{h}: v differs between AVX2 and portable"
        );
    }
}

#[test]
fn refinement_moves_towards_the_true_flow() {
    let (w, h) = (64, 48);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 0.7, 0.4);
    let mut u = Plane::zeros(w, h);
    let mut v = Plane::zeros(w, h);
    u.data.fill(0.5);
    v.data.fill(0.2);
    let prm = VarParams {
        alpha: 20.0,
        delta: 5.0,
        gamma: 10.0,
        outer: 5,
        inner: 5,
        omega: 1.6,
        cpu: CpuLevel::detect(),
    };
    // Three linearizations (as three pyramid levels would do).
    for _ in 0..3 {
        refine(&a, &b, &mut u, &mut v, &prm);
    }
    let k = 24 * w + 32;
    let before = ((0.5f32 - 0.7).powi(2) + (0.2f32 - 0.4).powi(2)).sqrt();
    let after = ((u.data[k] - 0.7).powi(2) + (v.data[k] - 0.4).powi(2)).sqrt();
    assert!(after < 0.3 * before, "error {before} -> {after}");
}

/// Process CPU time (user + system) in ms, from /proc/self/stat (Linux only).
fn cpu_ms() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit_once(')')
        .map(|r| r.1)
        .unwrap_or("")
        .split_whitespace()
        .collect();
    if f.len() < 13 {
        return 0.0;
    }
    (f[11].parse::<f64>().unwrap_or(0.0) + f[12].parse::<f64>().unwrap_or(0.0)) * 10.0
}

/// Diagnostic (ignored): CPU time per stage on the Sintel pair, `cargo test --release --lib
/// stage_cpu -- --ignored --nocapture`. Prints, asserts nothing.
#[test]
#[ignore]
fn stage_cpu() {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/dev/triplets/anim_sintel_alley1_final_f0001");
    let ld = |n: &str| {
        let img = image::open(p.join(n)).unwrap().to_rgb8();
        Plane::from_array(&crate::frame::luma(&crate::frame::rgb8_to_f32(&img)), 255.0)
    };
    let (a, b) = (ld("frame2.png"), ld("frame3.png"));
    let n = 20;
    let time = |name: &str, f: &mut dyn FnMut()| {
        f();
        let c = cpu_ms();
        for _ in 0..n {
            f();
        }
        eprintln!("{name}: {:.2} ms CPU", (cpu_ms() - c) / n as f64);
    };
    let pa = super::plane::pyramid(a.clone(), 4);
    let pb = super::plane::pyramid(b.clone(), 4);
    time("pyramid+sobel+pad one image", &mut || {
        let q = super::plane::pyramid(a.clone(), 4);
        for l in &q[1..] {
            let _ = sobel(l);
            let _ = Padded::new(l, 10);
        }
    });
    let (i0, i1) = (&pa[1], &pb[1]);
    let (gx, gy) = sobel(i0);
    let pad = Padded::new(i1, 10);
    let grid = Grid::new(i0.w, i0.h, 8, 3);
    let init = vec![[0.0f32; 2]; grid.len()];
    let lv = LevelImages {
        i0,
        gx: &gx,
        gy: &gy,
        i1: &pad,
    };
    let mut found = Vec::new();
    time("scale 1 search", &mut || {
        found = super::patch::search_level(&lv, &grid, &init, 16, true, CpuLevel::detect())
    });
    let mut u = Plane::zeros(i0.w, i0.h);
    let mut v = Plane::zeros(i0.w, i0.h);
    time("scale 1 densify", &mut || {
        densify(i0, &pad, &grid, &found, &mut u, &mut v, CpuLevel::detect())
    });
    let prm = VarParams {
        alpha: 20.0,
        delta: 5.0,
        gamma: 10.0,
        outer: 5,
        inner: 5,
        omega: 1.6,
        cpu: CpuLevel::detect(),
    };
    time("scale 1 refine 5x5", &mut || {
        let (mut uu, mut vv) = (u.clone(), v.clone());
        refine(i0, i1, &mut uu, &mut vv, &prm)
    });
    let uf = super::plane::upsample_flow(&u, a.w, a.h, 2.0);
    let vf = super::plane::upsample_flow(&v, a.w, a.h, 2.0);
    for outer in [1, 2] {
        let prm = VarParams { outer, ..prm };
        time(&format!("full refine {outer}x5"), &mut || {
            let (mut uu, mut vv) = (uf.clone(), vf.clone());
            refine(&a, &b, &mut uu, &mut vv, &prm)
        });
    }
    let lay = super::variational::Layout::new(a.w, a.h);
    time("full data terms", &mut || {
        let _ = super::variational::data_terms(&lay, &a, &b, &uf, &vf, CpuLevel::detect());
    });
    time("zeros 20 planes", &mut || {
        let v: Vec<Vec<f32>> = (0..20).map(|_| vec![0.0f32; a.w * a.h]).collect();
        assert!(v[3][5] == 0.0);
    });
    let ff = super::FlowField {
        u: uf.to_array(),
        v: vf.to_array(),
    };
    time("masks", &mut || {
        super::compute_masks(&ff, &ff, &Default::default()).unwrap();
    });
    time("upsample x2 to full", &mut || {
        let _ = super::plane::upsample_flow(&u, a.w, a.h, 2.0);
    });
}

/// Luma of frames 2 and 3 of the dev Sintel triplet (for the ignored timing diagnostics).
fn sintel_luma_pair() -> (crate::frame::GrayF32, crate::frame::GrayF32) {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/dev/triplets/anim_sintel_alley1_final_f0001");
    let ld = |n: &str| {
        let img = image::open(p.join(n)).unwrap().to_rgb8();
        crate::frame::luma(&crate::frame::rgb8_to_f32(&img))
    };
    (ld("frame2.png"), ld("frame3.png"))
}

/// Diagnostic (ignored): wall vs CPU time of `bidirectional` and of two `estimate_flow` calls.
#[test]
#[ignore]
fn bidir_wall_vs_cpu() {
    let (a, b) = sintel_luma_pair();
    let n = 20;
    for (q, name) in ["fast", "balanced"]
        .into_iter()
        .flat_map(|q| ["bidirectional", "two estimates", "masks only"].map(|n| (q, n)))
    {
        let o = super::FlowOptions::from_name(q).unwrap();
        let f = super::estimate_flow(&a, &b, &o, None).unwrap();
        let (c, t) = (cpu_ms(), std::time::Instant::now());
        for _ in 0..n {
            match name {
                "bidirectional" => {
                    super::bidirectional(&a, &b, &o).unwrap();
                }
                "two estimates" => {
                    super::estimate_flow(&a, &b, &o, None).unwrap();
                    super::estimate_flow(&b, &a, &o, None).unwrap();
                }
                _ => {
                    super::compute_masks(&f, &f, &Default::default()).unwrap();
                }
            }
        }
        eprintln!(
            "{q} {name}: wall {:.1} ms, CPU {:.1} ms per call",
            t.elapsed().as_secs_f64() * 1000.0 / n as f64,
            (cpu_ms() - c) / n as f64
        );
    }
}

/// A smooth coarse flow component `cw x ch` with a step (a moving layer's edge) at column
/// `cw / 2` when `step` is non-zero.
fn coarse_flow(cw: usize, ch: usize, a: f32, k: f32, step: f32) -> Plane {
    Plane {
        w: cw,
        h: ch,
        data: (0..cw * ch)
            .map(|i| {
                let (x, y) = ((i % cw) as f32, (i / cw) as f32);
                a * (0.3 * x + k).sin() * (0.2 * y - k).cos()
                    + if 2 * (i % cw) >= cw { step } else { 0.0 }
            })
            .collect(),
    }
}

/// The flow upsampling (rows, fixed phases at ratios 2 and 4) equals the plain f64 bilinear
/// reference within f32 rounding: 1e-5 relative to the flow's size.
#[test]
fn upsampling_matches_reference() {
    for (cw, ch, wf, hf) in [
        (9usize, 5usize, 36usize, 20usize),
        (9, 5, 37, 23),
        (10, 6, 20, 12),
        (4, 3, 17, 9),
        (1, 1, 5, 3),
        (2, 7, 8, 28),
        (13, 11, 13, 11),
    ] {
        let c = coarse_flow(cw, ch, 3.0, 0.4, 2.0);
        let f = 4.0;
        let fast = super::plane::upsample_flow(&c, wf, hf, f);
        let slow = super::plane::upsample_reference(&c, wf, hf, f);
        let worst = fast
            .data
            .iter()
            .zip(&slow.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-4, "{cw}x{ch} -> {wf}x{hf}: {worst}");
    }
}

/// The fused last pass (`finish`) equals upsampling followed by `compute_masks` against the
/// upsampled opposite flow: the flow, motion boundary, heatmap and static masks within f32
/// rounding; the forward-backward error (the opposite flow sampled at the coarse scale, see
/// `finish`'s module note) within 0.05 px on smooth flow at factors 2 and 4 and within f32
/// rounding at factor 1; hard occlusion equal wherever the error is not within 0.05 px of the
/// threshold. With a moving layer's edge, the error differs only near the edge. The AVX2 + FMA
/// form equals the portable one within 1e-5 (the flow exactly).
#[test]
fn finish_matches_upsample_then_masks() {
    use super::field::FlowField;
    use super::finish::{finish_direction, CoarseFlow};
    use super::masks::{compute_masks, FlowMasks};
    use super::options::MaskOptions;
    let mo = MaskOptions::default();
    for (cw, ch, w, h, f, step) in [
        (40usize, 23usize, 160usize, 92usize, 4.0f32, 0.0f32),
        (40, 23, 160, 92, 4.0, 6.0),
        (21, 13, 42, 26, 2.0, 0.0),
        (9, 5, 37, 23, 4.0, 0.0),
        (30, 17, 30, 17, 1.0, 3.0),
        (1, 1, 4, 4, 4.0, 0.0),
    ] {
        // Flows (in coarse pixels) of about +-1.5 px, opposite flow about minus them.
        let (vu, vv) = (
            coarse_flow(cw, ch, 0.4, 0.3, step / f),
            coarse_flow(cw, ch, 0.3, 1.1, 0.0),
        );
        let (wu, wv) = (
            coarse_flow(cw, ch, -0.35, 0.35, -step / f),
            coarse_flow(cw, ch, -0.3, 1.0, 0.0),
        );
        let run = |simd: bool| {
            let cpu = if simd {
                CpuLevel::detect()
            } else {
                CpuLevel::Reference
            };
            let mo = MaskOptions { cpu, ..mo.clone() };
            let (mut fl, mut m) = (FlowField::zeros(0, 0), FlowMasks::empty());
            finish_direction(
                &CoarseFlow { u: &vu, v: &vv },
                &CoarseFlow { u: &wu, v: &wv },
                w,
                h,
                f,
                &mo,
                &mut fl,
                &mut m,
            );
            (fl, m)
        };
        let (fl, m) = run(true);
        let (fl0, m0) = run(false);
        assert_eq!(fl.u, fl0.u);
        assert_eq!(fl.v, fl0.v);
        // The AVX2 + FMA kernel rounds differently: every mask within 1e-5 of the portable
        // form's (they lie in [0, 1]; the fb error is a few px), the hard occlusion equal
        // wherever the error is not within 1e-4 px of the threshold.
        let close = |a: &ndarray::Array2<f32>, b: &ndarray::Array2<f32>, what: &str| {
            for (p, q) in a.iter().zip(b) {
                assert!(
                    (p - q).abs() <= 1e-5,
                    "{cw}x{ch} -> {w}x{h} {what}: {p} vs {q}"
                );
            }
        };
        close(
            &m.occlusion_confidence,
            &m0.occlusion_confidence,
            "confidence",
        );
        close(&m.fb_error, &m0.fb_error, "fb error");
        close(&m.edge, &m0.edge, "edge");
        close(&m.high_motion, &m0.high_motion, "heatmap");
        close(&m.static_region, &m0.static_region, "static");
        for ((o, o0), e) in m.occlusion.iter().zip(&m0.occlusion).zip(&m0.fb_error) {
            if (e - mo.occlusion_threshold).abs() > 1e-4 {
                assert_eq!(o, o0, "{cw}x{ch} -> {w}x{h} occlusion");
            }
        }
        let full = |p: &Plane| super::plane::upsample_reference(p, w, h, f).to_array();
        let (ru, rv) = (full(&vu), full(&vv));
        let worst = |a: &ndarray::Array2<f32>, b: &ndarray::Array2<f32>| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(
            worst(&fl.u, &ru) < 1e-4 && worst(&fl.v, &rv) < 1e-4,
            "{w}x{h} flow"
        );
        let opp = FlowField {
            u: full(&wu),
            v: full(&wv),
        };
        let r = compute_masks(&fl, &opp, &mo).unwrap();
        assert!(worst(&m.edge, &r.edge) < 1e-4, "{w}x{h} edge");
        assert!(
            worst(&m.high_motion, &r.high_motion) < 1e-4,
            "{w}x{h} heatmap"
        );
        assert!(
            worst(&m.static_region, &r.static_region) < 1e-4,
            "{w}x{h} static"
        );
        // Forward-backward error away from the layer's edge (4 coarse pixels either side).
        let near_edge =
            |x: usize| step != 0.0 && ((x as f32 + 0.5) / f - cw as f32 / 2.0).abs() < 4.0;
        let tol = if f == 1.0 { 1e-4 } else { 0.05 };
        for ((y, x), &e) in m.fb_error.indexed_iter() {
            if near_edge(x) {
                continue;
            }
            let er = r.fb_error[[y, x]];
            assert!(
                (e - er).abs() < tol,
                "{w}x{h} f {f}: fb error at ({x}, {y}) {e} vs {er}"
            );
            if (er - mo.occlusion_threshold).abs() > tol {
                assert_eq!(
                    m.occlusion[[y, x]],
                    r.occlusion[[y, x]],
                    "{w}x{h} occlusion at ({x}, {y})"
                );
            }
            assert!((m.occlusion_confidence[[y, x]] - r.occlusion_confidence[[y, x]]).abs() < 0.05);
        }
    }
}

/// Diagnostic (ignored): CPU time of `bidirectional` at each preset with the AVX2 copies of
/// the portable kernels against the AVX2 + FMA kernels, interleaved in one process so machine
/// noise hits both alike: `cargo test --release --lib fma_vs_avx2_cpu -- --ignored --nocapture`.
#[test]
#[ignore]
fn fma_vs_avx2_cpu() {
    let (a, b) = sintel_luma_pair();
    for q in ["fast", "balanced"] {
        let mut tot = [0.0f64; 2];
        for _round in 0..10 {
            for (i, cpu) in [CpuLevel::Avx2, CpuLevel::Avx2Fma].into_iter().enumerate() {
                let o = super::FlowOptions {
                    cpu,
                    ..super::FlowOptions::from_name(q).unwrap()
                };
                let c = cpu_ms();
                for _ in 0..4 {
                    super::bidirectional(&a, &b, &o).unwrap();
                }
                tot[i] += (cpu_ms() - c) / 4.0;
            }
        }
        eprintln!(
            "{q}: avx2 {:.1} ms, avx2+fma {:.1} ms CPU per bidirectional call",
            tot[0] / 10.0,
            tot[1] / 10.0
        );
    }
}

/// `MaskSet::FbAndEdge` (what `composite` asks for) gives the same flows, forward-backward
/// error and M_edge as `MaskSet::All`, bit for bit, at every kernel level, leaves the other
/// masks 0 x 0, and a `FlowPair` reused across both sets is filled right each time.
#[test]
fn fb_and_edge_set_equals_the_full_set() {
    use super::options::{MaskOptions, MaskSet};
    let (w, h) = (150, 94);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 2.6, -1.3);
    let ga = a.to_array().mapv(|v| v / 255.0);
    let gb = b.to_array().mapv(|v| v / 255.0);
    for cpu in [CpuLevel::Reference, CpuLevel::Avx2, CpuLevel::Avx2Fma] {
        let fo = super::FlowOptions {
            cpu,
            ..super::FlowOptions::default()
        };
        let all = MaskOptions {
            cpu,
            ..MaskOptions::default()
        };
        let some = MaskOptions {
            set: MaskSet::FbAndEdge,
            ..all.clone()
        };
        let full = super::bidirectional_with(&ga, &gb, &fo, &all).unwrap();
        let mut reused = super::FlowPair::empty();
        for (mo, again) in [(&some, false), (&all, false), (&some, true)] {
            super::bidirectional_into(&ga, &gb, &fo, mo, &mut reused).unwrap();
            assert_eq!(reused.forward, full.forward, "{cpu:?} again {again}");
            assert_eq!(reused.backward, full.backward);
            for (m, f) in [
                (&reused.forward_masks, &full.forward_masks),
                (&reused.backward_masks, &full.backward_masks),
            ] {
                assert_eq!(m.fb_error, f.fb_error);
                assert_eq!(m.edge, f.edge);
                if mo.set == MaskSet::All {
                    assert_eq!(m, f);
                } else {
                    assert_eq!(m.occlusion.dim(), (0, 0));
                    assert_eq!(m.occlusion_confidence.dim(), (0, 0));
                    assert_eq!(m.high_motion.dim(), (0, 0));
                    assert_eq!(m.static_region.dim(), (0, 0));
                }
            }
        }
    }
}

/// The seeded candidate search: the AVX2 copy equals the portable code bit for bit, the FMA
/// kernels stay within the patch search's tolerance, and seeds at the true displacement (too far
/// for Gauss-Newton from zero) are taken where the patches fit badly, stray single seeds are not.
#[test]
fn seeded_candidate_search_levels_agree_and_find_the_jump() {
    let (w, h) = (160, 96);
    let (du, dv) = (13.0f32, -9.0f32);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, du, dv);
    let (gx, gy) = sobel(&a);
    let bp = Padded::new(&b, 10);
    let lv = LevelImages {
        i0: &a,
        gx: &gx,
        gy: &gy,
        i1: &bp,
    };
    let grid = Grid::new(w, h, 8, 4);
    let found = vec![[0.0f32, 0.0]; grid.len()];
    // Pairs of agreeing seeds near the truth on a lattice, and single stray ones elsewhere.
    let mut pts = Vec::new();
    let mut k = 0.0;
    for y in (8..h - 8).step_by(12) {
        for x in (8..w - 8).step_by(12) {
            let (x, y) = (x as f32, y as f32);
            pts.push([x, y, du + 0.3, dv - 0.2]);
            pts.push([x + 2.0, y + 1.0, du - 0.2, dv + 0.4]);
            // No two strays agree (12 px apart in u or more: beyond the support tolerance
            // `1 + SEED_SLOPE d` of any two seeds within reach of one patch).
            pts.push([x + 5.0, y + 5.0, -25.0 + 12.0 * (k % 5.0), 17.0]);
            k += 1.0;
        }
    }
    let seeds = super::patch::Seeds::new(&pts, w, h, 8);
    let mut runs = Vec::new();
    for cpu in [CpuLevel::Reference, CpuLevel::Avx2, CpuLevel::Avx2Fma] {
        let poor = super::patch::poor_patches(&lv, &grid, &found, cpu);
        let mut f = found.clone();
        let changed = super::patch::candidate_search(&lv, &grid, &mut f, &poor, &seeds, 4, cpu);
        runs.push((poor, changed, f));
    }
    let (poor, changed, f) = &runs[0];
    assert!(
        poor.len() * 2 > grid.len(),
        "{} of {} poor",
        poor.len(),
        grid.len()
    );
    assert!(
        *changed * 10 >= poor.len() * 8,
        "{changed} of {} changed",
        poor.len()
    );
    // Patches whose true match lies inside the frame (at the borders the truth is clamped).
    let nc = grid.xs.len();
    let inside = |k: usize| {
        let (x0, y0) = (grid.xs[k % nc] as f32, grid.ys[k / nc] as f32);
        x0 + du >= 0.0 && x0 + du + 8.0 <= w as f32 && y0 + dv >= 0.0 && y0 + dv + 8.0 <= h as f32
    };
    let taken: Vec<usize> = (0..f.len())
        .filter(|&k| inside(k) && f[k] != [0.0, 0.0])
        .collect();
    let near = taken
        .iter()
        .filter(|&&k| (f[k][0] - du).hypot(f[k][1] - dv) < 0.5)
        .count();
    assert!(
        taken.len() * 2 > grid.len(),
        "{} interior patches changed",
        taken.len()
    );
    // Every interior patch that changed took the (supported) truth: no stray seed was taken.
    assert_eq!(near, taken.len(), "{near} of {} at the truth", taken.len());
    if CpuLevel::detect().avx2() {
        assert_eq!(runs[0], runs[1], "AVX2 copy differs from the portable code");
    }
    if CpuLevel::detect().fma() {
        assert_eq!(runs[0].0, runs[2].0, "poor patches differ with FMA");
        // Away from the clamped borders the two agree to rounding, except where two seeds
        // end nearly equally good and rounding picks the other one (both at the truth).
        let d: Vec<f32> = (0..f.len())
            .filter(|&k| inside(k))
            .map(|k| (runs[0].2[k][0] - runs[2].2[k][0]).hypot(runs[0].2[k][1] - runs[2].2[k][1]))
            .collect();
        let worst = d.iter().copied().fold(0.0f32, f32::max);
        let same = d.iter().filter(|&&e| e < 2e-3).count();
        assert!(worst < 1.0, "FMA vs portable differ by {worst} px");
        assert!(
            same * 100 >= d.len() * 95,
            "FMA equals portable on {same} of {}",
            d.len()
        );
    }
}
