//! Structure-tensor direction field D and coherence (paper section II.A.2, eq. 5).
//!
//! Takes the Sobel gradients (Ix, Iy), gives the Gaussian-weighted tensor
//! J = sum w (Ix^2, IxIy; IxIy, Iy^2) (separable Gaussian of `tensor_sigma`), the angle of the
//! eigenvector of its largest eigenvalue, theta = atan2(2 Jxy, Jxx - Jyy) / 2 in (-pi/2, pi/2]
//! (radians, x right, y down: the dominant gradient, i.e. stroke-crossing, direction; a stroke
//! runs at theta + pi/2), and the coherence (l1 - l2) / (l1 + l2) in [0, 1], 0 where the tensor
//! vanishes (flat regions have no direction). The angle uses a polynomial atan2 (max error
//! below 2e-5 rad); `reference::direction_coherence` is the exact form it is tested against.

use ndarray::Array2;
use rayon::prelude::*;

use super::filter::{convolve_separable, gaussian_kernel, plane_slice};
use crate::cpu::CpuLevel;
use crate::frame::GrayF32;
use crate::scratch::F1;

/// Components of the smoothed structure tensor, each (height, width).
#[derive(Clone, Debug)]
pub struct StructureTensor {
    pub jxx: GrayF32,
    pub jxy: GrayF32,
    pub jyy: GrayF32,
}

/// Gaussian-weighted structure tensor (eq. 5) of gradients `gx`, `gy` (same shape), window
/// weight `w` = Gaussian of `sigma` (radius `ceil(3 sigma)`). `sigma <= 0` gives the pointwise
/// tensor.
pub fn structure_tensor(gx: &GrayF32, gy: &GrayF32, sigma: f32) -> crate::Result<StructureTensor> {
    if gx.dim() != gy.dim() {
        return Err(crate::Error::mismatch(
            "structure_tensor",
            format!("gradient shapes differ ({:?} vs {:?})", gx.dim(), gy.dim()),
        ));
    }
    let (h, w) = gx.dim();
    let (jxx, jxy, jyy) = tensor_slices(
        &plane_slice(gx),
        &plane_slice(gy),
        w,
        h,
        sigma,
        CpuLevel::detect(),
    );
    let mk = |v| Array2::from_shape_vec((h, w), v).expect("shape matches");
    Ok(StructureTensor {
        jxx: mk(jxx),
        jxy: mk(jxy),
        jyy: mk(jyy),
    })
}

pub(crate) fn tensor_slices(
    gx: &[f32],
    gy: &[f32],
    w: usize,
    h: usize,
    sigma: f32,
    cpu: CpuLevel,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let n = w * h;
    let mut xx = F1.take(n);
    let mut xy = F1.take(n);
    let mut yy = F1.take(n);
    const CH: usize = 4096;
    xx.par_chunks_mut(CH)
        .zip(xy.par_chunks_mut(CH))
        .zip(yy.par_chunks_mut(CH))
        .zip(gx.par_chunks(CH).zip(gy.par_chunks(CH)))
        .for_each(|(((a, b), c), (x, y))| {
            for i in 0..a.len() {
                a[i] = x[i] * x[i];
                b[i] = x[i] * y[i];
                c[i] = y[i] * y[i];
            }
        });
    if sigma > 0.0 && sigma.is_finite() && n > 0 {
        let taps = gaussian_kernel(sigma);
        let smooth = |p: Vec<f32>| {
            let out = convolve_separable(&p, w, h, &taps, cpu);
            F1.give(p);
            out
        };
        xx = smooth(xx);
        xy = smooth(xy);
        yy = smooth(yy);
    }
    (xx, xy, yy)
}

/// Direction field (radians) and coherence of a structure tensor.
pub fn direction_coherence(t: &StructureTensor) -> (GrayF32, GrayF32) {
    let (h, w) = t.jxx.dim();
    let (d, c) = direction_slices(
        &plane_slice(&t.jxx),
        &plane_slice(&t.jxy),
        &plane_slice(&t.jyy),
        CpuLevel::detect(),
    );
    (
        Array2::from_shape_vec((h, w), d).expect("shape matches"),
        Array2::from_shape_vec((h, w), c).expect("shape matches"),
    )
}

/// Below this trace the tensor counts as zero (flat): no direction, coherence 0.
pub(crate) const FLAT_TRACE: f32 = 1e-10;

pub(crate) fn direction_slices(
    xx: &[f32],
    xy: &[f32],
    yy: &[f32],
    cpu: CpuLevel,
) -> (Vec<f32>, Vec<f32>) {
    let n = xx.len();
    let mut dir = vec![0.0f32; n];
    let mut coh = vec![0.0f32; n];
    const CH: usize = 4096;
    let avx2 = cpu.fma();
    dir.par_chunks_mut(CH)
        .zip(coh.par_chunks_mut(CH))
        .zip(
            xx.par_chunks(CH)
                .zip(xy.par_chunks(CH))
                .zip(yy.par_chunks(CH)),
        )
        .for_each(|((d, c), ((a, b), e))| direction_chunk(d, c, a, b, e, avx2));
    (dir, coh)
}

#[inline(always)]
fn direction_body(d: &mut [f32], c: &mut [f32], a: &[f32], b: &[f32], e: &[f32]) {
    let n = d.len().min(c.len()).min(a.len()).min(b.len()).min(e.len());
    let (d, c, a, b, e) = (&mut d[..n], &mut c[..n], &a[..n], &b[..n], &e[..n]);
    for i in 0..n {
        let (jxx, jxy, jyy) = (a[i], b[i], e[i]);
        let tr = jxx + jyy;
        let dx = jxx - jyy;
        let dy = 2.0 * jxy;
        let r = (dx * dx + dy * dy).sqrt();
        let flat = tr <= FLAT_TRACE;
        let cv = (r / tr.max(FLAT_TRACE)).min(1.0);
        let dv = 0.5 * fast_atan2(dy, dx);
        c[i] = if flat { 0.0 } else { cv };
        d[i] = if flat { 0.0 } else { dv };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn direction_avx2(d: &mut [f32], c: &mut [f32], a: &[f32], b: &[f32], e: &[f32]) {
    direction_body(d, c, a, b, e)
}

fn direction_chunk(d: &mut [f32], c: &mut [f32], a: &[f32], b: &[f32], e: &[f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when AVX2 and FMA were detected on this CPU.
        return unsafe { direction_avx2(d, c, a, b, e) };
    }
    let _ = avx2;
    direction_body(d, c, a, b, e)
}

/// atan2 with a degree-11 odd minimax polynomial for atan on [-1, 1] (max error ~1e-5 rad).
/// atan2(0, 0) = 0; the result is in [-pi, pi]. Branch-free, so loops over it vectorize.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let mx = ax.max(ay).max(f32::MIN_POSITIVE);
    let a = ax.min(ay) / mx;
    let s = a * a;
    let p = a
        * (0.999_977_26
            + s * (-0.332_623_47
                + s * (0.193_543_46
                    + s * (-0.116_432_87 + s * (0.052_653_32 + s * -0.011_721_2)))));
    let r = if ay > ax { FRAC_PI_2 - p } else { p };
    let r = if x < 0.0 { PI - r } else { r };
    if y < 0.0 {
        -r
    } else {
        r
    }
}
