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
    let std = |a: &Array2<f32>| {
        a.as_standard_layout()
            .into_owned()
            .into_raw_vec_and_offset()
            .0
    };
    let (vu, vv, wu, wv) = (std(&v.u), std(&v.v), std(&w.u), std(&w.v));
    let sample = |f: &[f32], xs: f32, ys: f32| -> f32 {
        let xc = xs.clamp(0.0, (wd - 1) as f32);
        let yc = ys.clamp(0.0, (h - 1) as f32);
        // Non-negative after the clamp: truncation is floor.
        let (x0, y0) = (xc as usize, yc as usize);
        let (x1, y1) = ((x0 + 1).min(wd - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
        let top = f[y0 * wd + x0] + fx * (f[y0 * wd + x1] - f[y0 * wd + x0]);
        let bot = f[y1 * wd + x0] + fx * (f[y1 * wd + x1] - f[y1 * wd + x0]);
        top + fy * (bot - top)
    };
    let n = wd * h;
    let mut occ = vec![false; n];
    let mut conf = vec![0.0f32; n];
    let mut fb = vec![0.0f32; n];
    let mut edge = vec![0.0f32; n];
    let mut high = vec![0.0f32; n];
    let mut mag = vec![0.0f32; n];
    occ.par_chunks_mut(wd)
        .zip(conf.par_chunks_mut(wd))
        .zip(fb.par_chunks_mut(wd))
        .zip(edge.par_chunks_mut(wd))
        .zip(high.par_chunks_mut(wd))
        .zip(mag.par_chunks_mut(wd))
        .enumerate()
        .for_each(|(y, (((((ro, rc), rf), re), rh), rm))| {
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let sy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
            for x in 0..wd {
                let k = y * wd + x;
                let (u, vy) = (vu[k], vv[k]);
                let (xs, ys) = (x as f32 + u, y as f32 + vy);
                let inside =
                    xs >= 0.0 && xs <= (wd - 1) as f32 && ys >= 0.0 && ys <= (h - 1) as f32;
                let eu = u + sample(&wu, xs, ys);
                let ev = vy + sample(&wv, xs, ys);
                let e = (eu * eu + ev * ev).sqrt();
                rf[x] = e;
                // A NaN error counts as occluded.
                ro[x] = !inside || e.is_nan() || e > o.occlusion_threshold;
                rc[x] = if inside {
                    (-(e / o.occlusion_sigma).powi(2)).exp()
                } else {
                    0.0
                };
                // Jacobian by central differences (one-sided at borders).
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(wd - 1));
                let sx = if xr > xl { 1.0 / (xr - xl) as f32 } else { 0.0 };
                let ux = (vu[y * wd + xr] - vu[y * wd + xl]) * sx;
                let vx = (vv[y * wd + xr] - vv[y * wd + xl]) * sx;
                let uy = (vu[yd * wd + x] - vu[yu * wd + x]) * sy;
                let vyy = (vv[yd * wd + x] - vv[yu * wd + x]) * sy;
                let g = (ux * ux + vx * vx + uy * uy + vyy * vyy).sqrt();
                re[x] = (-g / o.sigma_v).exp();
                let m = (u * u + vy * vy).sqrt();
                rh[x] = 1.0 / (1.0 + (-o.k * (m - o.tau)).exp());
                rm[x] = m;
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
