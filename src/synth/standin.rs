//! TEMPORARY stand-ins for stage [A]/[B] outputs the synthesis needs before `crate::flow` and
//! `crate::strokes` land: forward-backward flow consistency error (the occlusion measure behind
//! M_occ, paper II.C: occluded where the error exceeds 2 px), the motion-boundary confidence
//! M_edge = exp(-|grad V| / sigma_v) (II.C) and a Sobel/threshold edge map.
//!
//! **The lead replaces this file at merge** with the real `crate::flow::bidirectional` masks and
//! `crate::strokes::analyze` edges: [`pair_masks`] becomes a field-by-field copy of
//! `crate::flow::FlowPair` into [`PairMasks`](super::PairMasks), [`sobel_edges`] becomes
//! `StrokeFields::edges`. Nothing else in `synth` depends on how these are computed.

use super::PairMasks;
use crate::flow::FlowField;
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

/// Forward-backward consistency error |V_ab(x) + V_ba(x + V_ab(x))| in pixels, for every x of
/// image a (all zeros, of a's size, when the sizes differ or are empty).
pub fn fb_error(vab: &FlowField, vba: &FlowField) -> Array2<f32> {
    let (w, h) = (vab.width(), vab.height());
    if w == 0 || h == 0 || (vba.width(), vba.height()) != (w, h) {
        return Array2::zeros((h, w));
    }
    let (ua, va) = (vab.u.as_standard_layout(), vab.v.as_standard_layout());
    let (ub, vb) = (vba.u.as_standard_layout(), vba.v.as_standard_layout());
    let (ua, va) = (
        ua.as_slice().expect("standard"),
        va.as_slice().expect("standard"),
    );
    let (ub, vb) = (
        ub.as_slice().expect("standard"),
        vb.as_slice().expect("standard"),
    );
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let i = y * w + x;
            let (px, py) = (x as f32 + ua[i], y as f32 + va[i]);
            let du = ua[i] + sample_clamped(ub, w, h, px, py);
            let dv = va[i] + sample_clamped(vb, w, h, px, py);
            *o = (du * du + dv * dv).sqrt();
        }
    });
    Array2::from_shape_vec((h, w), out).unwrap()
}

/// Motion-boundary confidence M_edge(x) = exp(-|grad V(x)|_2 / sigma_v) (paper II.C), central
/// differences, one-sided at the border.
pub fn m_edge(v: &FlowField, sigma_v: f32) -> Array2<f32> {
    let (w, h) = (v.width(), v.height());
    if w == 0 || h == 0 {
        return Array2::zeros((h, w));
    }
    let (u, vv) = (v.u.as_standard_layout(), v.v.as_standard_layout());
    let (u, vv) = (
        u.as_slice().expect("standard"),
        vv.as_slice().expect("standard"),
    );
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for (x, o) in row.iter_mut().enumerate() {
            let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let sx = 1.0 / ((xp - xm).max(1) as f32);
            let sy = 1.0 / ((yp - ym).max(1) as f32);
            let ux = (u[y * w + xp] - u[y * w + xm]) * sx;
            let uy = (u[yp * w + x] - u[ym * w + x]) * sy;
            let vx = (vv[y * w + xp] - vv[y * w + xm]) * sx;
            let vy = (vv[yp * w + x] - vv[ym * w + x]) * sy;
            let g = (ux * ux + uy * uy + vx * vx + vy * vy).sqrt();
            *o = (-g / sigma_v).exp();
        }
    });
    Array2::from_shape_vec((h, w), out).unwrap()
}

/// The masks of one pair computed from the two flows alone (stand-in for `crate::flow`).
pub fn pair_masks(v01: &FlowField, v10: &FlowField) -> PairMasks {
    let ((e0, e1), (g0, g1)) = rayon::join(
        || (fb_error(v01, v10), fb_error(v10, v01)),
        || (m_edge(v01, 1.0), m_edge(v10, 1.0)),
    );
    PairMasks {
        fb_err0: e0,
        fb_err1: e1,
        m_edge0: g0,
        m_edge1: g1,
    }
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
