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

/// Masks of flow `v` given the opposite flow `w` (same size). Errors on size mismatch or bad
/// options.
pub fn compute_masks(v: &FlowField, w: &FlowField, o: &MaskOptions) -> Result<FlowMasks> {
    o.validate()?;
    if v.u.dim() != w.u.dim() || v.v.dim() != v.u.dim() || w.v.dim() != w.u.dim() {
        return Err(Error::invalid(format!(
            "flow masks: flow is {}x{} but the opposite flow is {}x{}",
            v.width(),
            v.height(),
            w.width(),
            w.height()
        )));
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
    // Round to nearest with the 1.5 * 2^23 trick (no SSE4.1 rounding needed).
    let n = (t + 12_582_912.0) - 12_582_912.0;
    let y = (t - n) * std::f32::consts::LN_2;
    let p = 1.0
        + y * (1.0
            + y * (0.5
                + y * (1.0 / 6.0 + y * (1.0 / 24.0 + y * (1.0 / 120.0 + y * (1.0 / 720.0))))));
    f32::from_bits(((n as i32 + 127) as u32) << 23) * p
}

pub(crate) fn compute_masks_unchecked(v: &FlowField, w: &FlowField, o: &MaskOptions) -> FlowMasks {
    use rayon::prelude::*;
    let (h, wd) = v.u.dim();
    if h == 0 || wd == 0 {
        return FlowMasks {
            occlusion: Array2::from_elem((h, wd), false),
            occlusion_confidence: Array2::zeros((h, wd)),
            fb_error: Array2::zeros((h, wd)),
            edge: Array2::zeros((h, wd)),
            high_motion: Array2::zeros((h, wd)),
            static_region: Array2::zeros((h, wd)),
        };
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
    let (xm, ym) = ((wd - 1) as f32, (h - 1) as f32);
    let n = wd * h;
    let mut occ = vec![false; n];
    let mut conf = vec![0.0f32; n];
    let mut fb = vec![0.0f32; n];
    let mut edge = vec![0.0f32; n];
    let mut high = vec![0.0f32; n];
    let mut mag = vec![0.0f32; n];
    let inv_sig = 1.0 / o.occlusion_sigma;
    let inv_sv = 1.0 / o.sigma_v;
    occ.par_chunks_mut(wd)
        .zip(conf.par_chunks_mut(wd))
        .zip(fb.par_chunks_mut(wd))
        .zip(edge.par_chunks_mut(wd))
        .zip(high.par_chunks_mut(wd))
        .zip(mag.par_chunks_mut(wd))
        .enumerate()
        .for_each(|(y, (((((ro, rc), rf), re), rh), rm))| {
            let r = y * wd;
            // Forward-backward error: a gather, scalar.
            for x in 0..wd {
                let (u, vy) = (vu[r + x], vv[r + x]);
                let (xs, ys) = (x as f32 + u, y as f32 + vy);
                let inside = xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym;
                // Clamped bilinear sample of the opposite flow (non-negative: truncation).
                let xc = xs.clamp(0.0, xm);
                let yc = ys.clamp(0.0, ym);
                let (x0, y0) = (xc as usize, yc as usize);
                let (x1, y1) = ((x0 + 1).min(wd - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
                let (k00, k01, k10, k11) = (y0 * wd + x0, y0 * wd + x1, y1 * wd + x0, y1 * wd + x1);
                let bil = |f: &[f32]| {
                    let top = f[k00] + fx * (f[k01] - f[k00]);
                    let bot = f[k10] + fx * (f[k11] - f[k10]);
                    top + fy * (bot - top)
                };
                let eu = u + bil(wu);
                let ev = vy + bil(wv);
                let e = (eu * eu + ev * ev).sqrt();
                rf[x] = e;
                // A NaN error counts as occluded.
                ro[x] = !inside || e.is_nan() || e > o.occlusion_threshold;
                rc[x] = if inside { 1.0 } else { 0.0 };
            }
            // Confidence, motion boundary, heatmap: element-wise, vectorizable.
            for x in 0..wd {
                let q = rf[x] * inv_sig;
                rc[x] *= exp_fast(-(q * q));
            }
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let sy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
            let (ru, rd) = (yu * wd, yd * wd);
            let (cu, cv) = (&vu[r..r + wd], &vv[r..r + wd]);
            let (uu, uv) = (&vu[ru..ru + wd], &vv[ru..ru + wd]);
            let (du, dv) = (&vu[rd..rd + wd], &vv[rd..rd + wd]);
            let edge_at = |ux: f32, vx: f32, uy: f32, vy: f32| {
                exp_fast(-(ux * ux + vx * vx + uy * uy + vy * vy).sqrt() * inv_sv)
            };
            // Jacobian by central differences, one-sided at the left and right borders.
            let border = |x: usize| {
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(wd - 1));
                let sx = if xr > xl { 1.0 / (xr - xl) as f32 } else { 0.0 };
                edge_at(
                    (cu[xr] - cu[xl]) * sx,
                    (cv[xr] - cv[xl]) * sx,
                    (du[x] - uu[x]) * sy,
                    (dv[x] - uv[x]) * sy,
                )
            };
            let re = &mut re[..wd];
            re[0] = border(0);
            re[wd - 1] = border(wd - 1);
            // Interior columns: fixed offsets, vectorizable.
            for x in 1..wd.saturating_sub(1) {
                re[x] = edge_at(
                    (cu[x + 1] - cu[x - 1]) * 0.5,
                    (cv[x + 1] - cv[x - 1]) * 0.5,
                    (du[x] - uu[x]) * sy,
                    (dv[x] - uv[x]) * sy,
                );
            }
            for ((rh, rm), (&u, &vy)) in rh.iter_mut().zip(rm.iter_mut()).zip(cu.iter().zip(cv)) {
                let m = (u * u + vy * vy).sqrt();
                *rh = 1.0 / (1.0 + exp_fast(-o.k * (m - o.tau)));
                *rm = m;
            }
        });
    let maxmag = mag
        .iter()
        .copied()
        .filter(|m| m.is_finite())
        .fold(0.0f32, f32::max);
    mag.par_iter_mut().for_each(|m| {
        *m = if maxmag > 0.0 {
            (1.0 - *m / maxmag).clamp(0.0, 1.0)
        } else {
            1.0
        };
    });
    let arr = |d: Vec<f32>| Array2::from_shape_vec((h, wd), d).expect("size");
    FlowMasks {
        occlusion: Array2::from_shape_vec((h, wd), occ).expect("size"),
        occlusion_confidence: arr(conf),
        fb_error: arr(fb),
        edge: arr(edge),
        high_motion: arr(high),
        static_region: arr(mag),
    }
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
}
