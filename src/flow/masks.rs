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
    let (h, wd) = v.u.dim();
    let mut m = FlowMasks {
        occlusion: Array2::from_elem((h, wd), false),
        occlusion_confidence: Array2::zeros((h, wd)),
        fb_error: Array2::zeros((h, wd)),
        edge: Array2::zeros((h, wd)),
        high_motion: Array2::zeros((h, wd)),
        static_region: Array2::zeros((h, wd)),
    };
    if h == 0 || wd == 0 {
        return m;
    }
    let sample = |f: &Array2<f32>, xs: f32, ys: f32| -> f32 {
        let xc = xs.clamp(0.0, (wd - 1) as f32);
        let yc = ys.clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (xc.floor() as usize, yc.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(wd - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (xc - x0 as f32, yc - y0 as f32);
        let top = f[[y0, x0]] + fx * (f[[y0, x1]] - f[[y0, x0]]);
        let bot = f[[y1, x0]] + fx * (f[[y1, x1]] - f[[y1, x0]]);
        top + fy * (bot - top)
    };
    let mut maxmag = 0.0f32;
    for y in 0..h {
        for x in 0..wd {
            let (u, vv) = (v.u[[y, x]], v.v[[y, x]]);
            let (xs, ys) = (x as f32 + u, y as f32 + vv);
            let inside = xs >= 0.0 && xs <= (wd - 1) as f32 && ys >= 0.0 && ys <= (h - 1) as f32;
            let eu = u + sample(&w.u, xs, ys);
            let ev = vv + sample(&w.v, xs, ys);
            let e = (eu * eu + ev * ev).sqrt();
            m.fb_error[[y, x]] = e;
            m.occlusion[[y, x]] = !inside || !(e <= o.occlusion_threshold);
            m.occlusion_confidence[[y, x]] = if inside {
                (-(e / o.occlusion_sigma).powi(2)).exp()
            } else {
                0.0
            };
            // Jacobian by central differences (one-sided at borders).
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(wd - 1));
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let sx = if xr > xl { 1.0 / (xr - xl) as f32 } else { 0.0 };
            let sy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
            let ux = (v.u[[y, xr]] - v.u[[y, xl]]) * sx;
            let vx = (v.v[[y, xr]] - v.v[[y, xl]]) * sx;
            let uy = (v.u[[yd, x]] - v.u[[yu, x]]) * sy;
            let vy = (v.v[[yd, x]] - v.v[[yu, x]]) * sy;
            let g = (ux * ux + vx * vx + uy * uy + vy * vy).sqrt();
            m.edge[[y, x]] = (-g / o.sigma_v).exp();
            let mag = (u * u + vv * vv).sqrt();
            m.high_motion[[y, x]] = 1.0 / (1.0 + (-o.k * (mag - o.tau)).exp());
            m.static_region[[y, x]] = mag;
            if mag.is_finite() {
                maxmag = maxmag.max(mag);
            }
        }
    }
    m.static_region.mapv_inplace(|mag| {
        if maxmag > 0.0 {
            (1.0 - mag / maxmag).clamp(0.0, 1.0)
        } else {
            1.0
        }
    });
    m
}
