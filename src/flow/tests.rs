//! Unit tests of the flow kernels against their plain references, on a deterministic textured
//! image (no data files needed).

use super::patch::{
    densify, fast_search_patch, positions, reference_densify, reference_search_patch, Grid,
    LevelImages,
};
use super::plane::{sobel, Padded, Plane};
use super::variational::{reference_refine, refine, VarParams};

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
                let f = fast_search_patch(&lv, p, x0, y0, init, 20);
                let r = reference_search_patch(&a, &b, pad, p, x0, y0, init, 20);
                let d = ((f[0] - r[0]).powi(2) + (f[1] - r[1]).powi(2)).sqrt();
                worst = worst.max(d);
            }
        }
        // Tolerance: f32 sums vs f64, compounded over 20 Gauss-Newton steps.
        assert!(
            worst < 2e-3,
            "patch {p}: fast vs reference differ by {worst} px"
        );
        // And the search finds the displacement on an interior patch (4x4 patches of this smooth
        // texture are too ambiguous to ask that of).
        let f = fast_search_patch(&lv, p, 40, 30, [0.0, 0.0], 20);
        assert!(
            p == 4 || (f[0] - 2.3).abs() < 0.05 && (f[1] + 1.6).abs() < 0.05,
            "patch {p}: found {f:?}"
        );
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
    let mut u = Plane::zeros(w, h);
    let mut v = Plane::zeros(w, h);
    densify(&a, &bp, &grid, &flows, &mut u, &mut v);
    let (ru, rv) = reference_densify(&a, &b, &grid, &flows);
    let worst = u
        .data
        .iter()
        .zip(&ru.data)
        .chain(v.data.iter().zip(&rv.data))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    // f32 vs f64 weighted averages of flows up to 90 px: 1e-5 relative.
    assert!(worst < 1e-3, "densify fast vs reference: {worst}");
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
        };
        let (mut fu, mut fv) = (u0.clone(), v0.clone());
        refine(&a, &b, &mut fu, &mut fv, &prm);
        let (mut ru, mut rv) = (u0.clone(), v0.clone());
        reference_refine(&a, &b, &mut ru, &mut rv, &prm);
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
