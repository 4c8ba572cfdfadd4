//! Masks of a flow direction (paper sec. II.C and eq. 21), from the flow V of that direction and
//! the flow W of the opposite one:
//! - forward-backward error `e(x) = |V(x) + W(x + V(x))|`; `occlusion = e > 2 px` or the match
//!   leaves the frame; soft `occlusion_confidence = exp(-(e / sigma)^2)` (0 out of frame);
//! - `edge = M_edge = exp(-|grad V| / sigma_v)`, `|grad V|` the Frobenius norm of the Jacobian
//!   (central differences);
//! - `high_motion = M_high_motion = 1 / (1 + exp(-k (|V| - tau)))` (eq. 21);
//! - `static_region = M_static = 1 - |V| / max|V|` (1 everywhere for a zero field).

use super::field::FlowField;
use super::options::MaskOptions;
use super::simd::dispatch;
use crate::error::{Error, Result};
use ndarray::Array2;

/// Per-pixel masks of one flow direction, all of the flow's size.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowMasks {
    /// Hard occlusion: forward-backward error above the threshold (2 px) or the match falls
    /// outside the other frame.
    pub occlusion: Array2<bool>,
    /// Soft confidence that the pixel is visible in the other frame, in [0, 1]
    /// (1 = consistent; multiply other masks by it).
    pub occlusion_confidence: Array2<f32>,
    /// Forward-backward error in px.
    pub fb_error: Array2<f32>,
    /// Motion-boundary confidence `M_edge` in (0, 1] (small at flow discontinuities).
    pub edge: Array2<f32>,
    /// Motion heatmap `M_high_motion` of eq. 21, in (0, 1).
    pub high_motion: Array2<f32>,
    /// Static-region mask `M_static` in [0, 1].
    pub static_region: Array2<f32>,
}

/// From the squared forward-backward error `rf` and the in-frame flag `rc` (1 or 0) of a row:
/// the error in px into `rf`, the hard occlusion into `ro`, the soft confidence
/// `rc exp(-(e / sigma)^2)` into `rc` (`inv_sig = 1 / sigma`). Element-wise, vectorizable.
#[inline(always)]
pub(super) fn occlusion_row(
    rf: &mut [f32],
    ro: &mut [bool],
    rc: &mut [f32],
    thr: f32,
    inv_sig: f32,
) {
    let n = rf.len();
    let (ro, rc) = (&mut ro[..n], &mut rc[..n]);
    for x in 0..n {
        let e = rf[x].sqrt();
        rf[x] = e;
        // A NaN error counts as occluded (`<=` is false for NaN).
        ro[x] = !(rc[x] > 0.0 && e <= thr);
        let q = e * inv_sig;
        rc[x] *= exp_fast(-(q * q));
    }
}

/// Masks of flow `v` given the opposite flow `w` (same size). Errors on size mismatch or bad
/// options.
pub fn compute_masks(v: &FlowField, w: &FlowField, o: &MaskOptions) -> Result<FlowMasks> {
    o.validate()?;
    if v.u.dim() != w.u.dim() || v.v.dim() != v.u.dim() || w.v.dim() != w.u.dim() {
        return Err(Error::mismatch(
            "flow masks",
            format!(
                "flow is {}x{} but the opposite flow is {}x{}",
                v.width(),
                v.height(),
                w.width(),
                w.height()
            ),
        ));
    }
    Ok(compute_masks_unchecked(v, w, o))
}

/// `e^x` without a libm call, so loops using it vectorize: `2^n * 2^f` with `n` the nearest
/// integer to `x log2 e` and a degree-6 Taylor series of `2^f`, `|f| <= 1/2`. Relative error
/// below 5e-6 for x in [-87, 88] (limited by the f32 product `x log2 e`; tested against f64
/// `exp`), about 0 below, finite above.
#[inline(always)]
pub(crate) fn exp_fast(x: f32) -> f32 {
    let t = (x * std::f32::consts::LOG2_E).clamp(-126.0, 127.0);
    // Round to nearest with the 1.5 * 2^23 trick (no SSE4.1 rounding needed): `r` is
    // 1.5 * 2^23 + n exactly, so its bits are those of 1.5 * 2^23 plus the integer n (no
    // float-to-int conversion, whose saturating form does not vectorize).
    let r = t + 12_582_912.0;
    let n = r - 12_582_912.0;
    let ni = r.to_bits().wrapping_sub(0x4B40_0000) as i32;
    let y = (t - n) * std::f32::consts::LN_2;
    let p = 1.0
        + y * (1.0
            + y * (0.5
                + y * (1.0 / 6.0 + y * (1.0 / 24.0 + y * (1.0 / 120.0 + y * (1.0 / 720.0))))));
    f32::from_bits(((ni + 127) as u32) << 23) * p
}

/// Read-only inputs of one [`mask_row`] call.
struct MaskCtx<'a> {
    w: usize,
    h: usize,
    /// The flow V (u, v) and the opposite flow W (u, v), row-major.
    vu: &'a [f32],
    vv: &'a [f32],
    wu: &'a [f32],
    wv: &'a [f32],
    o: &'a MaskOptions,
    /// `1 / max|V|`, or 0 for a zero field (then `M_static` = 1).
    inv_max: f32,
}

/// One row of the motion-boundary confidence M_edge = exp(-|J_V| / sigma_v) into `re` (its
/// length is the row width): the flow's Jacobian by central differences, one-sided at the left
/// and right borders; `cur`, `up`, `dn` are the flow rows y, max(y - 1, 0) and min(y + 1, h - 1)
/// as (u, v), `sdy` the vertical difference scale, `inv_sv` 1 / sigma_v. Shared by
/// [`compute_masks`] and the fused pass of `finish`; inlined into each kernel's AVX2 copy.
#[inline(always)]
pub(super) fn edge_row(
    re: &mut [f32],
    cur: (&[f32], &[f32]),
    up: (&[f32], &[f32]),
    dn: (&[f32], &[f32]),
    sdy: f32,
    inv_sv: f32,
) {
    let wd = re.len();
    let (cu, cv) = cur;
    let ((uu, uv), (du, dv)) = (up, dn);
    let edge_at = |ux: f32, vx: f32, uy: f32, vy: f32| {
        exp_fast(-(ux * ux + vx * vx + uy * uy + vy * vy).sqrt() * inv_sv)
    };
    let border = |x: usize| {
        let (xl, xr) = (x.saturating_sub(1), (x + 1).min(wd - 1));
        let sx = if xr > xl { 1.0 / (xr - xl) as f32 } else { 0.0 };
        edge_at(
            (cu[xr] - cu[xl]) * sx,
            (cv[xr] - cv[xl]) * sx,
            (du[x] - uu[x]) * sdy,
            (dv[x] - uv[x]) * sdy,
        )
    };
    re[0] = border(0);
    re[wd - 1] = border(wd - 1);
    // Interior columns: fixed offsets, vectorizable.
    if wd > 2 {
        let n = wd - 2;
        let (cl, cr) = (&cu[..n], &cu[2..2 + n]);
        let (dl, dr) = (&cv[..n], &cv[2..2 + n]);
        let (uu, uv, du, dv) = (&uu[1..1 + n], &uv[1..1 + n], &du[1..1 + n], &dv[1..1 + n]);
        let rei = &mut re[1..1 + n];
        for x in 0..n {
            rei[x] = edge_at(
                (cr[x] - cl[x]) * 0.5,
                (dr[x] - dl[x]) * 0.5,
                (du[x] - uu[x]) * sdy,
                (dv[x] - uv[x]) * sdy,
            );
        }
    }
}

/// The six masks of row `y` (one output row each).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn mask_row(
    c: &MaskCtx,
    y: usize,
    ro: &mut [bool],
    rc: &mut [f32],
    rf: &mut [f32],
    re: &mut [f32],
    rh: &mut [f32],
    rs: &mut [f32],
) {
    let (wd, h, o) = (c.w, c.h, c.o);
    let (xm, ym) = ((wd - 1) as f32, (h - 1) as f32);
    let r = y * wd;
    let (cu, cv) = (&c.vu[r..r + wd], &c.vv[r..r + wd]);
    let (ro, rc, rf) = (&mut ro[..wd], &mut rc[..wd], &mut rf[..wd]);
    let (re, rh, rs) = (&mut re[..wd], &mut rh[..wd], &mut rs[..wd]);
    // Forward-backward error: a gather, scalar; leaves the squared error in `rf` and the
    // in-frame flag in `rc`.
    for x in 0..wd {
        let (u, vy) = (cu[x], cv[x]);
        let (xs, ys) = (x as f32 + u, y as f32 + vy);
        let inside = xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym;
        // Clamped bilinear sample of the opposite flow; a NaN coordinate maps to 0.
        let xc = if xs >= 0.0 { xs.min(xm) } else { 0.0 };
        let yc = if ys >= 0.0 { ys.min(ym) } else { 0.0 };
        // SAFETY: xc and yc are finite and in [0, w - 1] and [0, h - 1] (clamped above, NaN
        // mapped to 0), so the truncating conversion is in range (and is floor).
        let (x0, y0) = unsafe {
            (
                xc.to_int_unchecked::<i32>() as usize,
                yc.to_int_unchecked::<i32>() as usize,
            )
        };
        let (x1, y1) = ((x0 + 1).min(wd - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
        let (r0, r1) = (y0 * wd, y1 * wd);
        let (k00, k01, k10, k11) = (r0 + x0, r0 + x1, r1 + x0, r1 + x1);
        // x0, x1 < w and y0, y1 < h (clamped above), so every index is below w h = the length
        // of both opposite-flow planes (checked by the caller).
        debug_assert!(k11 < c.wu.len() && k11 < c.wv.len());
        let bil = |f: &[f32]| {
            // SAFETY: see above; `f` is `c.wu` or `c.wv`, each `w h` long.
            let (p00, p01, p10, p11) = unsafe {
                (
                    *f.get_unchecked(k00),
                    *f.get_unchecked(k01),
                    *f.get_unchecked(k10),
                    *f.get_unchecked(k11),
                )
            };
            let top = p00 + fx * (p01 - p00);
            let bot = p10 + fx * (p11 - p10);
            top + fy * (bot - top)
        };
        let eu = u + bil(c.wu);
        let ev = vy + bil(c.wv);
        rf[x] = eu * eu + ev * ev;
        rc[x] = if inside { 1.0 } else { 0.0 };
    }
    // Error, occlusion, confidence, motion boundary, heatmap, static: element-wise, vectorizable.
    let inv_sig = 1.0 / o.occlusion_sigma;
    let inv_sv = 1.0 / o.sigma_v;
    let thr = o.occlusion_threshold;
    occlusion_row(rf, ro, rc, thr, inv_sig);
    let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
    let sy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
    let (ru, rd) = (yu * wd, yd * wd);
    let (uu, uv) = (&c.vu[ru..ru + wd], &c.vv[ru..ru + wd]);
    let (du, dv) = (&c.vu[rd..rd + wd], &c.vv[rd..rd + wd]);
    edge_row(re, (cu, cv), (uu, uv), (du, dv), sy, inv_sv);
    let (k, tau, inv_max) = (o.k, o.tau, c.inv_max);
    for x in 0..wd {
        let (u, vy) = (cu[x], cv[x]);
        let m = (u * u + vy * vy).sqrt();
        rh[x] = 1.0 / (1.0 + exp_fast(-k * (m - tau)));
        rs[x] = if inv_max > 0.0 {
            (1.0 - m * inv_max).clamp(0.0, 1.0)
        } else {
            1.0
        };
    }
}

/// [`mask_row`] compiled with AVX2 enabled (same values; see [`super::simd`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn mask_row_avx2(
    c: &MaskCtx,
    y: usize,
    ro: &mut [bool],
    rc: &mut [f32],
    rf: &mut [f32],
    re: &mut [f32],
    rh: &mut [f32],
    rs: &mut [f32],
) {
    mask_row(c, y, ro, rc, rf, re, rh, rs)
}

/// `max |V|` over the finite magnitudes (0 if none).
#[inline(always)]
fn max_mag(u: &[f32], v: &[f32]) -> f32 {
    let mut m = [0.0f32; 8];
    let (cu, cv) = (u.chunks_exact(8), v.chunks_exact(8));
    let (tu, tv) = (cu.remainder(), cv.remainder());
    for (a, b) in cu.zip(cv) {
        for j in 0..8 {
            let q = a[j] * a[j] + b[j] * b[j];
            // `q` is NaN or infinite for non-finite flow: skipped (`<` is false for NaN).
            if q < f32::INFINITY && q > m[j] {
                m[j] = q;
            }
        }
    }
    let mut best = m.iter().copied().fold(0.0f32, f32::max);
    for (a, b) in tu.iter().zip(tv) {
        let q = a * a + b * b;
        if q < f32::INFINITY && q > best {
            best = q;
        }
    }
    best.sqrt()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn max_mag_avx2(u: &[f32], v: &[f32]) -> f32 {
    max_mag(u, v)
}

pub(crate) fn compute_masks_unchecked(v: &FlowField, w: &FlowField, o: &MaskOptions) -> FlowMasks {
    let mut m = FlowMasks::empty();
    compute_masks_into(v, w, o, &mut m);
    m
}

/// Makes `a` a standard-layout `h x w` array, reusing its storage when it already is one.
pub(crate) fn fit<T: Clone + Default>(a: &mut Array2<T>, h: usize, w: usize) {
    if a.dim() != (h, w) || !a.is_standard_layout() {
        *a = Array2::from_elem((h, w), T::default());
    }
}

impl FlowMasks {
    /// Masks of a 0 x 0 flow (a buffer for [`compute_masks_into`] to fill).
    pub fn empty() -> FlowMasks {
        FlowMasks {
            occlusion: Array2::from_elem((0, 0), false),
            occlusion_confidence: Array2::zeros((0, 0)),
            fb_error: Array2::zeros((0, 0)),
            edge: Array2::zeros((0, 0)),
            high_motion: Array2::zeros((0, 0)),
            static_region: Array2::zeros((0, 0)),
        }
    }
}

/// [`compute_masks_unchecked`] into `m`, reusing its arrays where they already have the size
/// (no allocation or page faults for a stream of equally sized frames); every element is
/// written.
pub(crate) fn compute_masks_into(v: &FlowField, w: &FlowField, o: &MaskOptions, m: &mut FlowMasks) {
    use rayon::prelude::*;
    let (h, wd) = v.u.dim();
    fit(&mut m.occlusion, h, wd);
    fit(&mut m.occlusion_confidence, h, wd);
    fit(&mut m.fb_error, h, wd);
    fit(&mut m.edge, h, wd);
    fit(&mut m.high_motion, h, wd);
    fit(&mut m.static_region, h, wd);
    if h == 0 || wd == 0 {
        return;
    }
    let (vu, vv, wu, wv) = (
        v.u.as_standard_layout(),
        v.v.as_standard_layout(),
        w.u.as_standard_layout(),
        w.v.as_standard_layout(),
    );
    let (vu, vv, wu, wv) = (
        vu.as_slice().expect("standard layout"),
        vv.as_slice().expect("standard layout"),
        wu.as_slice().expect("standard layout"),
        wv.as_slice().expect("standard layout"),
    );
    // |V| with finite values only; a NaN/inf flow gives the largest finite magnitude.
    let maxmag = dispatch!(o.cpu, max_mag, max_mag_avx2, (vu, vv));
    // The unchecked gathers of `mask_row` rely on these lengths.
    assert!(wu.len() == wd * h && wv.len() == wd * h && vu.len() == wd * h && vv.len() == wd * h);
    let c = MaskCtx {
        w: wd,
        h,
        vu,
        vv,
        wu,
        wv,
        o,
        inv_max: if maxmag > 0.0 { 1.0 / maxmag } else { 0.0 },
    };
    // Disjoint field borrows of `m`.
    let FlowMasks {
        occlusion,
        occlusion_confidence,
        fb_error,
        edge,
        high_motion,
        static_region,
    } = m;
    fn sl(a: &mut Array2<f32>) -> &mut [f32] {
        // `fit` made every array standard layout.
        a.as_slice_mut().expect("standard layout")
    }
    let occ = occlusion.as_slice_mut().expect("standard layout");
    let (conf, fb, edge, high, stat) = (
        sl(occlusion_confidence),
        sl(fb_error),
        sl(edge),
        sl(high_motion),
        sl(static_region),
    );
    occ.par_chunks_mut(wd)
        .zip(conf.par_chunks_mut(wd))
        .zip(fb.par_chunks_mut(wd))
        .zip(edge.par_chunks_mut(wd))
        .zip(high.par_chunks_mut(wd))
        .zip(stat.par_chunks_mut(wd))
        .enumerate()
        .with_min_len(super::plane::rows_per_task(wd))
        .for_each(|(y, (((((ro, rc), rf), re), rh), rs))| {
            dispatch!(
                o.cpu,
                mask_row,
                mask_row_avx2,
                (&c, y, ro, rc, rf, re, rh, rs)
            );
        });
}

/// Plain reference of [`compute_masks_unchecked`]: the definitions above written pixel by pixel
/// in f64 with libm `exp`.
#[cfg(test)]
pub(crate) fn masks_reference(v: &FlowField, w: &FlowField, o: &MaskOptions) -> FlowMasks {
    let (h, wd) = v.u.dim();
    let mut m = FlowMasks {
        occlusion: Array2::from_elem((h, wd), false),
        occlusion_confidence: Array2::zeros((h, wd)),
        fb_error: Array2::zeros((h, wd)),
        edge: Array2::zeros((h, wd)),
        high_motion: Array2::zeros((h, wd)),
        static_region: Array2::zeros((h, wd)),
    };
    let at = |f: &Array2<f32>, x: usize, y: usize| f[[y, x]] as f64;
    let bil = |f: &Array2<f32>, x: f64, y: f64| {
        let x = x.clamp(0.0, (wd - 1) as f64);
        let y = y.clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(wd - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        (1.0 - fy) * ((1.0 - fx) * at(f, x0, y0) + fx * at(f, x1, y0))
            + fy * ((1.0 - fx) * at(f, x0, y1) + fx * at(f, x1, y1))
    };
    let mut maxm = 0.0f64;
    for y in 0..h {
        for x in 0..wd {
            let mg = at(&v.u, x, y).hypot(at(&v.v, x, y));
            if mg.is_finite() {
                maxm = maxm.max(mg);
            }
        }
    }
    for y in 0..h {
        for x in 0..wd {
            let (u, vy) = (at(&v.u, x, y), at(&v.v, x, y));
            let (xs, ys) = (x as f64 + u, y as f64 + vy);
            let inside = xs >= 0.0 && xs <= (wd - 1) as f64 && ys >= 0.0 && ys <= (h - 1) as f64;
            let e = (u + bil(&w.u, xs, ys)).hypot(vy + bil(&w.v, xs, ys));
            m.fb_error[[y, x]] = e as f32;
            m.occlusion[[y, x]] = !inside || e.is_nan() || e > o.occlusion_threshold as f64;
            m.occlusion_confidence[[y, x]] = if inside {
                (-(e / o.occlusion_sigma as f64).powi(2)).exp() as f32
            } else {
                0.0
            };
            let d = |f: &Array2<f32>, horizontal: bool| {
                let (lo, hi, n) = if horizontal {
                    (x.saturating_sub(1), (x + 1).min(wd - 1), (x, y))
                } else {
                    (y.saturating_sub(1), (y + 1).min(h - 1), (x, y))
                };
                if hi == lo {
                    return 0.0;
                }
                let (a, b) = if horizontal {
                    (at(f, hi, n.1), at(f, lo, n.1))
                } else {
                    (at(f, n.0, hi), at(f, n.0, lo))
                };
                (a - b) / (hi - lo) as f64
            };
            let g2 = d(&v.u, true).powi(2)
                + d(&v.v, true).powi(2)
                + d(&v.u, false).powi(2)
                + d(&v.v, false).powi(2);
            m.edge[[y, x]] = (-g2.sqrt() / o.sigma_v as f64).exp() as f32;
            let mg = u.hypot(vy);
            m.high_motion[[y, x]] =
                (1.0 / (1.0 + (-(o.k as f64) * (mg - o.tau as f64)).exp())) as f32;
            m.static_region[[y, x]] = if maxm > 0.0 {
                (1.0 - mg / maxm).clamp(0.0, 1.0) as f32
            } else {
                1.0
            };
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::exp_fast;

    #[test]
    fn exp_fast_matches_libm() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let (a, b) = (exp_fast(x) as f64, (x as f64).exp());
            worst = worst.max(((a - b) / b).abs());
            x += 0.0137;
        }
        // The f32 product x * log2(e) limits accuracy for large |x|: 5e-6 relative.
        assert!(worst < 5e-6, "relative error {worst}");
        assert!(exp_fast(-1000.0) < 1e-37 && exp_fast(-1000.0) >= 0.0);
        assert!(exp_fast(1000.0).is_finite());
    }

    #[test]
    fn fast_masks_match_reference() {
        use super::super::FlowField;
        use super::{compute_masks_unchecked, masks_reference};
        use ndarray::Array2;
        for (w, h) in [(37usize, 23usize), (1, 5), (6, 1), (2, 2)] {
            let f = |s: f32, k: f32| {
                Array2::from_shape_fn((h, w), |(y, x)| {
                    s * ((x as f32 * 0.3 + k).sin() + (y as f32 * 0.2 - k).cos())
                        + if (x + 2 * y) % 11 == 0 { 9.0 } else { 0.0 }
                })
            };
            let v = FlowField {
                u: f(3.0, 0.1),
                v: f(2.0, 0.7),
            };
            let b = FlowField {
                u: f(-2.5, 0.3),
                v: f(-1.5, 0.9),
            };
            for cpu in [
                crate::cpu::CpuLevel::detect(),
                crate::cpu::CpuLevel::Reference,
            ] {
                let o = crate::flow::MaskOptions {
                    cpu,
                    ..Default::default()
                };
                let a = compute_masks_unchecked(&v, &b, &o);
                let r = masks_reference(&v, &b, &o);
                let worst = |p: &Array2<f32>, q: &Array2<f32>| {
                    p.iter()
                        .zip(q)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max)
                };
                // f32 with exp_fast vs f64 libm: 1e-4 absolute on values in [0, 1]; fb error in
                // px up to ~20: 1e-3.
                assert!(worst(&a.fb_error, &r.fb_error) < 1e-3, "{w}x{h} fb");
                assert!(worst(&a.occlusion_confidence, &r.occlusion_confidence) < 1e-4);
                assert!(worst(&a.edge, &r.edge) < 1e-4, "{w}x{h} edge");
                assert!(worst(&a.high_motion, &r.high_motion) < 1e-4);
                assert!(worst(&a.static_region, &r.static_region) < 1e-4);
                // Hard occlusion may differ only where the error sits at the threshold.
                for ((p, q), e) in a.occlusion.iter().zip(&r.occlusion).zip(&r.fb_error) {
                    assert!(p == q || (e - 2.0).abs() < 1e-3, "{w}x{h} occlusion");
                }
            }
        }
    }
}
