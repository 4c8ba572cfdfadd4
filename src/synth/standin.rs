//! Helpers for synthesis callers that have bare flows instead of the flow stage's `FlowPair`
//! (unit tests, benches, the dev harness): [`pair_masks`] runs the flow stage's own mask code
//! (paper II.C: fb error behind M_occ, M_edge = exp(-|grad V| / sigma_v)), and [`sobel_edges`]
//! is the thresholded-Sobel edge map the stroke-target bias falls back to when a caller gives no
//! `StrokeFields` (the `composite` method always passes the real Canny edges when stroke targets
//! are on). The bilinear sampler is shared by the synthesis.

use super::PairMasks;
use crate::flow::FlowField;
use crate::Result;
use ndarray::Array2;
use rayon::prelude::*;

/// Bilinear sample of a scalar field at (x, y), coordinates clamped to the image.
#[inline]
pub(crate) fn sample_clamped(a: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    // x, y >= 0 after the clamp: truncation is the floor.
    let x0 = x as usize;
    let y0 = y as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = x - x0 as f32;
    let fy = y - y0 as f32;
    let top = a[y0 * w + x0] * (1.0 - fx) + a[y0 * w + x1] * fx;
    let bot = a[y1 * w + x0] * (1.0 - fx) + a[y1 * w + x1] * fx;
    top * (1.0 - fy) + bot * fy
}

/// The masks of one pair from the two flows, computed by the flow stage's own
/// [`crate::flow::compute_masks`] (default [`crate::flow::MaskOptions`]: occlusion above 2 px,
/// sigma_v = 1), for callers that have flows but no [`crate::flow::FlowPair`].
pub fn pair_masks(v01: &FlowField, v10: &FlowField) -> Result<PairMasks> {
    let mo = crate::flow::MaskOptions::default();
    let (m0, m1) = rayon::join(
        || crate::flow::compute_masks(v01, v10, &mo),
        || crate::flow::compute_masks(v10, v01, &mo),
    );
    let (m0, m1) = (m0?, m1?);
    Ok(PairMasks {
        fb_err0: m0.fb_error,
        fb_err1: m1.fb_error,
        m_edge0: m0.edge,
        m_edge1: m1.edge,
    })
}

/// Binary Sobel edge map of a grey image: 1 where the gradient magnitude exceeds `threshold`
/// (stand-in for the adaptive Canny of `crate::strokes`).
pub fn sobel_edges(gray: &[f32], w: usize, h: usize, threshold: f32) -> Array2<u8> {
    if w == 0 || h == 0 || gray.len() != w * h {
        return Array2::zeros((h, w));
    }
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for (x, o) in row.iter_mut().enumerate() {
            let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let p = |yy: usize, xx: usize| gray[yy * w + xx];
            let gx =
                (p(ym, xp) + 2.0 * p(y, xp) + p(yp, xp)) - (p(ym, xm) + 2.0 * p(y, xm) + p(yp, xm));
            let gy =
                (p(yp, xm) + 2.0 * p(yp, x) + p(yp, xp)) - (p(ym, xm) + 2.0 * p(ym, x) + p(ym, xp));
            *o = ((gx * gx + gy * gy).sqrt() > threshold) as u8;
        }
    });
    Array2::from_shape_vec((h, w), out).unwrap()
}
