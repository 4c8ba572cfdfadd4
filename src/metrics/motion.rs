//! Motion metrics and the warping the temporal metrics use.
//!
//! - [`aee`]: average endpoint error, the paper's eq. 26: mean over the valid pixels Omega of
//!   sqrt((u_p - u_g)^2 + (v_p - v_g)^2), in pixels.
//! - [`angular_error_deg`]: the paper's eq. 27, mean over Omega of
//!   arccos(f_p . f_g / (|f_p| |f_g| + eps)) with eps = [`ANGLE_EPS`], in degrees (the 2-D
//!   angle between the vectors; a zero vector on either side gives 90 degrees, as the formula
//!   says). The cosine is clamped to [-1, 1].
//!   Omega = pixels where both fields are finite and below 1e9 in magnitude (Middlebury's
//!   "unknown" marker) and, when given, inside a mask.
//! - [`warp_back`]: backward bilinear warp, out(x) = img(x + F(x)), with the mask of samples
//!   that land inside the image.
//! - [`non_occluded`]: forward-backward consistency (Sundaram et al. 2010, as Lai et al. 2018
//!   use it for their warping error): x is occluded when
//!   |F_ab(x) + F_ba(x + F_ab(x))|^2 > 0.01 (|F_ab(x)|^2 + |F_ba(x + F_ab(x))|^2) + 0.5,
//!   or when x + F_ab(x) leaves the image.

use crate::error::{Error, Result};
use crate::flow::FlowField;
use crate::frame::RgbF32;
use ndarray::{Array2, Array3};

/// The eps of eq. 27.
pub const ANGLE_EPS: f64 = 1e-9;

fn same_dims(a: &FlowField, b: &FlowField) -> Result<()> {
    if a.u.dim() != b.u.dim() || a.v.dim() != a.u.dim() || b.v.dim() != b.u.dim() {
        return Err(Error::mismatch(
            "flow metric",
            format!(
                "flow sizes differ ({}x{} vs {}x{})",
                a.width(),
                a.height(),
                b.width(),
                b.height()
            ),
        ));
    }
    Ok(())
}

#[inline]
fn known(u: f32, v: f32) -> bool {
    u.is_finite() && v.is_finite() && u.abs() < 1e9 && v.abs() < 1e9
}

fn mean_over<F: Fn(f64, f64, f64, f64) -> f64>(
    pred: &FlowField,
    gt: &FlowField,
    mask: Option<&Array2<bool>>,
    f: F,
) -> Result<Option<f64>> {
    same_dims(pred, gt)?;
    if let Some(m) = mask {
        if m.dim() != pred.u.dim() {
            return Err(Error::mismatch(
                "flow metric",
                "mask size differs from the flow",
            ));
        }
    }
    let (mut sum, mut n) = (0.0f64, 0usize);
    for ((y, x), &up) in pred.u.indexed_iter() {
        let (vp, ug, vg) = (pred.v[[y, x]], gt.u[[y, x]], gt.v[[y, x]]);
        if !known(up, vp) || !known(ug, vg) || mask.is_some_and(|m| !m[[y, x]]) {
            continue;
        }
        sum += f(up as f64, vp as f64, ug as f64, vg as f64);
        n += 1;
    }
    Ok((n > 0).then(|| sum / n as f64))
}

/// Average endpoint error (eq. 26) over the valid pixels; `None` when there are none.
pub fn aee(pred: &FlowField, gt: &FlowField, mask: Option<&Array2<bool>>) -> Result<Option<f64>> {
    mean_over(pred, gt, mask, |up, vp, ug, vg| {
        ((up - ug).powi(2) + (vp - vg).powi(2)).sqrt()
    })
}

/// Mean angular error in degrees (eq. 27) over the valid pixels; `None` when there are none.
pub fn angular_error_deg(
    pred: &FlowField,
    gt: &FlowField,
    mask: Option<&Array2<bool>>,
) -> Result<Option<f64>> {
    mean_over(pred, gt, mask, |up, vp, ug, vg| {
        let c = (up * ug + vp * vg)
            / ((up * up + vp * vp).sqrt() * (ug * ug + vg * vg).sqrt() + ANGLE_EPS);
        c.clamp(-1.0, 1.0).acos().to_degrees()
    })
}

/// Bilinear sample of channel `c` of an (h, w, ch) image at (x, y), inside [0, w-1] x [0, h-1].
#[inline]
fn sample(img: &Array3<f32>, x: f32, y: f32, c: usize) -> f32 {
    let (h, w, _) = img.dim();
    let x0 = (x.floor() as usize).min(w - 1);
    let y0 = (y.floor() as usize).min(h - 1);
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let top = img[[y0, x0, c]] * (1.0 - fx) + img[[y0, x1, c]] * fx;
    let bot = img[[y1, x0, c]] * (1.0 - fx) + img[[y1, x1, c]] * fx;
    top * (1.0 - fy) + bot * fy
}

#[inline]
fn inside(x: f32, y: f32, w: usize, h: usize) -> bool {
    x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32
}

/// Backward warp: out(x) = img(x + flow(x)) (bilinear); where the sample leaves the image the
/// output keeps `fill(x)` and the returned mask is false.
pub fn warp_back(img: &RgbF32, flow: &FlowField, fill: &RgbF32) -> Result<(RgbF32, Array2<bool>)> {
    let (h, w, c) = img.dim();
    if flow.u.dim() != (h, w) || flow.v.dim() != (h, w) || fill.dim() != (h, w, c) {
        return Err(Error::mismatch(
            "warp",
            format!(
                "image {w}x{h}, flow {}x{} and fill {}x{} must have one size",
                flow.width(),
                flow.height(),
                fill.dim().1,
                fill.dim().0
            ),
        ));
    }
    let mut out = fill.clone();
    let mut valid = Array2::from_elem((h, w), false);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (flow.u[[y, x]], flow.v[[y, x]]);
            if !known(u, v) {
                continue;
            }
            let (sx, sy) = (x as f32 + u, y as f32 + v);
            if !inside(sx, sy, w, h) {
                continue;
            }
            for ch in 0..c {
                out[[y, x, ch]] = sample(img, sx, sy, ch);
            }
            valid[[y, x]] = true;
        }
    }
    Ok((out, valid))
}

/// Non-occlusion mask of frame a from the flows a -> b and b -> a (see the module docs).
pub fn non_occluded(f_ab: &FlowField, f_ba: &FlowField) -> Result<Array2<bool>> {
    same_dims(f_ab, f_ba)?;
    let (h, w) = f_ab.u.dim();
    let back = Array3::from_shape_fn((h, w, 2), |(y, x, c)| {
        if c == 0 {
            f_ba.u[[y, x]]
        } else {
            f_ba.v[[y, x]]
        }
    });
    Ok(Array2::from_shape_fn((h, w), |(y, x)| {
        let (u, v) = (f_ab.u[[y, x]], f_ab.v[[y, x]]);
        if !known(u, v) {
            return false;
        }
        let (sx, sy) = (x as f32 + u, y as f32 + v);
        if !inside(sx, sy, w, h) {
            return false;
        }
        let (bu, bv) = (sample(&back, sx, sy, 0), sample(&back, sx, sy, 1));
        let d = (u + bu).powi(2) + (v + bv).powi(2);
        d <= 0.01 * (u * u + v * v + bu * bu + bv * bv) + 0.5
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn constant(w: usize, h: usize, u: f32, v: f32) -> FlowField {
        FlowField {
            u: Array2::from_elem((h, w), u),
            v: Array2::from_elem((h, w), v),
        }
    }

    #[test]
    fn aee_and_angle_known_values() {
        let a = constant(4, 3, 3.0, 0.0);
        let b = constant(4, 3, 0.0, 4.0);
        assert!((aee(&a, &b, None).unwrap().unwrap() - 5.0).abs() < 1e-12);
        assert!((angular_error_deg(&a, &b, None).unwrap().unwrap() - 90.0).abs() < 1e-6);
        assert!(angular_error_deg(&a, &a, None).unwrap().unwrap() < 1e-3);
        let mut unknown = a.clone();
        unknown.u.fill(1e10);
        assert_eq!(aee(&unknown, &b, None).unwrap(), None);
        assert!(aee(&a, &constant(3, 3, 0.0, 0.0), None).is_err());
    }

    #[test]
    fn integer_shift_warp_is_exact_inside() {
        let img = Array3::from_shape_fn((6, 8, 3), |(y, x, c)| (y * 8 + x + c) as f32);
        let f = constant(8, 6, 2.0, -1.0);
        let (out, valid) = warp_back(&img, &f, &img).unwrap();
        for y in 0..6 {
            for x in 0..8 {
                let ok = x + 2 < 8 && y >= 1;
                assert_eq!(valid[[y, x]], ok);
                if ok {
                    assert_eq!(out[[y, x, 1]], img[[y - 1, x + 2, 1]]);
                }
            }
        }
    }

    #[test]
    fn consistent_flows_are_not_occluded() {
        let f = constant(10, 10, 1.0, 0.0);
        let b = constant(10, 10, -1.0, 0.0);
        let m = non_occluded(&f, &b).unwrap();
        assert_eq!(m.iter().filter(|&&v| v).count(), 90); // last column leaves the image
        let bad = constant(10, 10, 3.0, 0.0);
        assert!(!non_occluded(&f, &bad).unwrap().iter().any(|&v| v));
    }
}
