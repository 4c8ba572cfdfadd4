//! Backward bilinear warping: `out(x) = img(x + V(x))` with replicate border, for gray and RGB
//! working images. Used by the masks here and reusable by the synthesis stage. The fast forms are
//! row-parallel (rayon) over slices; `reference_*` are the plain forms the tests compare with.

use super::field::FlowField;
use crate::error::{Error, Result};
use crate::frame::{GrayF32, RgbF32};
use ndarray::{Array2, Array3};
use rayon::prelude::*;

fn check(what: &str, w: usize, h: usize, flow: &FlowField) -> Result<()> {
    if flow.u.dim() != flow.v.dim() {
        return Err(Error::mismatch(
            "backward warp",
            format!(
                "flow components differ in size ({:?} vs {:?})",
                flow.u.dim(),
                flow.v.dim()
            ),
        ));
    }
    if flow.width() != w || flow.height() != h {
        return Err(Error::mismatch(
            "backward warp",
            format!(
                "{what} is {w}x{h} but the flow is {}x{}",
                flow.width(),
                flow.height()
            ),
        ));
    }
    Ok(())
}

/// Bilinear coordinates of a sample at (xs, ys) in a `w x h` image with replicate border:
/// (x0, x1, fx, y0, y1, fy). Non-finite coordinates sample pixel (0, 0).
#[inline(always)]
fn coords(xs: f32, ys: f32, w: usize, h: usize) -> (usize, usize, f32, usize, usize, f32) {
    let xs = if xs.is_finite() { xs } else { 0.0 };
    let ys = if ys.is_finite() { ys } else { 0.0 };
    let xc = xs.clamp(0.0, (w - 1) as f32);
    let yc = ys.clamp(0.0, (h - 1) as f32);
    // Non-negative after the clamp: truncation is floor.
    let x0 = xc as usize;
    let y0 = yc as usize;
    (
        x0,
        (x0 + 1).min(w - 1),
        xc - x0 as f32,
        y0,
        (y0 + 1).min(h - 1),
        yc - y0 as f32,
    )
}

/// `out(x, y) = img(x + u, y + v)`, bilinear, coordinates clamped to the image.
///
/// Errors when the image and flow sizes differ. An empty image gives an empty result.
pub fn backward_warp_bilinear(img: &GrayF32, flow: &FlowField) -> Result<GrayF32> {
    let (h, w) = img.dim();
    check("image", w, h, flow)?;
    if w == 0 || h == 0 {
        return Ok(Array2::zeros((h, w)));
    }
    let src = img.as_standard_layout();
    let src = src.as_slice().expect("standard layout");
    let fu = flow.u.as_standard_layout();
    let fv = flow.v.as_standard_layout();
    let (fu, fv) = (fu.as_slice().unwrap(), fv.as_slice().unwrap());
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let k = y * w + x;
            let (x0, x1, fx, y0, y1, fy) = coords(x as f32 + fu[k], y as f32 + fv[k], w, h);
            let top = src[y0 * w + x0] + fx * (src[y0 * w + x1] - src[y0 * w + x0]);
            let bot = src[y1 * w + x0] + fx * (src[y1 * w + x1] - src[y1 * w + x0]);
            *o = top + fy * (bot - top);
        }
    });
    Ok(Array2::from_shape_vec((h, w), out).expect("size"))
}

/// RGB form of [`backward_warp_bilinear`] (shape (h, w, 3)).
pub fn backward_warp_bilinear_rgb(img: &RgbF32, flow: &FlowField) -> Result<RgbF32> {
    let (h, w, c) = img.dim();
    if c != 3 {
        return Err(Error::mismatch(
            "backward warp",
            format!("RGB image has {c} channels (expected 3)"),
        ));
    }
    check("image", w, h, flow)?;
    if w == 0 || h == 0 {
        return Ok(Array3::zeros((h, w, 3)));
    }
    let src = img.as_standard_layout();
    let src = src.as_slice().expect("standard layout");
    let fu = flow.u.as_standard_layout();
    let fv = flow.v.as_standard_layout();
    let (fu, fv) = (fu.as_slice().unwrap(), fv.as_slice().unwrap());
    let mut out = vec![0.0f32; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let k = y * w + x;
            let (x0, x1, fx, y0, y1, fy) = coords(x as f32 + fu[k], y as f32 + fv[k], w, h);
            let (p00, p01) = ((y0 * w + x0) * 3, (y0 * w + x1) * 3);
            let (p10, p11) = ((y1 * w + x0) * 3, (y1 * w + x1) * 3);
            for ch in 0..3 {
                let top = src[p00 + ch] + fx * (src[p01 + ch] - src[p00 + ch]);
                let bot = src[p10 + ch] + fx * (src[p11 + ch] - src[p10 + ch]);
                row[x * 3 + ch] = top + fy * (bot - top);
            }
        }
    });
    Ok(Array3::from_shape_vec((h, w, 3), out).expect("size"))
}

/// Plain reference of [`backward_warp_bilinear`] (2-D indexing, f64 weights).
pub fn backward_warp_reference(img: &GrayF32, flow: &FlowField) -> Result<GrayF32> {
    let (h, w) = img.dim();
    check("image", w, h, flow)?;
    let mut out = Array2::zeros((h, w));
    for y in 0..h {
        for x in 0..w {
            let xs = (x as f64 + flow.u[[y, x]] as f64).clamp(0.0, (w - 1) as f64);
            let ys = (y as f64 + flow.v[[y, x]] as f64).clamp(0.0, (h - 1) as f64);
            let (x0, y0) = (xs.floor() as usize, ys.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (xs - x0 as f64, ys - y0 as f64);
            let p = |yy: usize, xx: usize| img[[yy, xx]] as f64;
            out[[y, x]] = ((1.0 - fy) * ((1.0 - fx) * p(y0, x0) + fx * p(y0, x1))
                + fy * ((1.0 - fx) * p(y1, x0) + fx * p(y1, x1))) as f32;
        }
    }
    Ok(out)
}
