//! The network's inputs and the recombination of its outputs (one source of truth for inference
//! and for `brushflow dataset`).
//!
//! Takes a pair's flows and masks ([`PairContext`]), the two keyframes, the model-free composite
//! C at t and t itself; gives [`Inputs`]: the full-resolution candidates (C, W0, W1), the guide
//! luma, and the [`IN_CHANNELS`]-channel network tensor at half resolution, padded to a multiple
//! of [`PAD_MULTIPLE`] by edge replication. After the network, [`compose`] upsamples its
//! selection weights and bounded residual to full resolution with a joint bilateral (edge-aware)
//! filter guided by the composite's luma and forms `I_t = sum_k w_k cand_k + r`, so
//! full-resolution texture always comes from the warped keyframes.
//!
//! Candidates W0, W1 are the keyframes backward-warped (bicubic, Keys a = -0.5) by the
//! linear-motion time flows F_t0 = -(1-t) t V01 + t^2 V10 and F_t1 = (1-t)^2 V01 - t (1-t) V10
//! (both flows sampled at x, the usual approximation of intermediate flow). Mask channels:
//! occlusion confidence exp(-fb_err / 2 px) (paper II.C: > 2 px is occluded) and M_edge carried
//! to t with the same flows, the motion heatmap M_high_motion of eq. 21 (tau = 5 px, k = 2) of
//! the carried flow magnitude, a soft edge map of C (Sobel magnitude of its luma, the stand-in
//! for E_target when no stroke fields are computed), and t.

use ndarray::{Array2, Array3, Array4};
use rayon::prelude::*;

use crate::flow::FlowField;
use crate::frame::{luma, GrayF32, RgbF32};
use crate::synth::{self, Kernel, PairMasks};
use crate::{Error, Result};

/// Channels of the network input, in order: C (3), W0 (3), W1 (3), mean |W0 - W1|, occlusion
/// confidence of W0 and W1, M_edge of W0 and W1, M_high_motion, soft edges of C, t.
pub const IN_CHANNELS: usize = 17;
/// Channels of the network output: 3 selection weights (softmax over C, W0, W1) then a 3-channel
/// residual bounded to +-[`RESIDUAL_BOUND`] (tanh inside the graph).
pub const OUT_CHANNELS: usize = 6;
/// Bound of the residual, in [0, 1] intensity units.
pub const RESIDUAL_BOUND: f32 = 0.1;
/// The network runs at 1 / `NET_SCALE` of the frame size.
pub const NET_SCALE: usize = 2;
/// The network's input size is padded to a multiple of this (three stride-2 levels).
pub const PAD_MULTIPLE: usize = 8;
/// Range sigma of the joint bilateral upsampling, in luma units.
pub const GUIDE_SIGMA: f32 = 0.1;
/// Motion heatmap threshold tau of eq. 21, pixels.
pub const MOTION_TAU: f32 = 5.0;
/// Motion heatmap steepness k of eq. 21, per pixel.
pub const MOTION_K: f32 = 2.0;

/// Everything the network and the recombination need for one in-between.
pub struct Inputs {
    /// Frame size (height, width).
    pub size: (usize, usize),
    /// Unpadded network size (ceil(h / 2), ceil(w / 2)).
    pub net_size: (usize, usize),
    /// Network input, shape (1, IN_CHANNELS, Hp, Wp).
    pub x: Array4<f32>,
    /// Full-resolution candidates, shape (3, h, w, 3): C, W0, W1.
    pub cand: Array4<f32>,
    /// Full-resolution guide (luma of C), shape (h, w).
    pub guide: GrayF32,
    /// Full-resolution masks, shape (4, h, w): occlusion confidence of W0, of W1,
    /// M_high_motion, carried flow magnitude (px).
    pub masks: Array3<f32>,
}

/// The padded network size of a frame of `h` x `w`.
pub fn padded_net_size(h: usize, w: usize) -> (usize, usize) {
    let (hn, wn) = (h.div_ceil(NET_SCALE), w.div_ceil(NET_SCALE));
    (
        hn.div_ceil(PAD_MULTIPLE).max(1) * PAD_MULTIPLE,
        wn.div_ceil(PAD_MULTIPLE).max(1) * PAD_MULTIPLE,
    )
}

/// Linear-motion time flows (F_t0, F_t1) as (u, v) arrays, from V01 and V10 sampled at x.
pub fn time_flows(v01: &FlowField, v10: &FlowField, t: f32) -> [(GrayF32, GrayF32); 2] {
    let s = 1.0 - t;
    let comb = |a: f32, b: f32| {
        let u = &v01.u * a + &v10.u * b;
        let v = &v01.v * a + &v10.v * b;
        (u, v)
    };
    [comb(-s * t, t * t), comb(s * s, -t * s)]
}

/// Bilinear backward warp of a scalar map, borders replicated (plain per-pixel code).
pub fn warp_scalar(m: &GrayF32, fu: &GrayF32, fv: &GrayF32) -> GrayF32 {
    let (h, w) = m.dim();
    let rows: Vec<f32> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).map(move |x| {
                let sx = (x as f32 + fu[[y, x]]).clamp(0.0, (w - 1) as f32);
                let sy = (y as f32 + fv[[y, x]]).clamp(0.0, (h - 1) as f32);
                let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
                (1.0 - fy) * ((1.0 - fx) * m[[y0, x0]] + fx * m[[y0, x1]])
                    + fy * ((1.0 - fx) * m[[y1, x0]] + fx * m[[y1, x1]])
            })
        })
        .collect();
    Array2::from_shape_vec((h, w), rows).expect("shape")
}

/// Sobel gradient magnitude of a grey image, clamped to [0, 1] (soft edge map).
pub fn soft_edges(g: &GrayF32) -> GrayF32 {
    let (h, w) = g.dim();
    let px = |y: isize, x: isize| {
        g[[
            y.clamp(0, h as isize - 1) as usize,
            x.clamp(0, w as isize - 1) as usize,
        ]]
    };
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (y, x) = (y as isize, x as isize);
        let gx = px(y - 1, x + 1) + 2.0 * px(y, x + 1) + px(y + 1, x + 1)
            - px(y - 1, x - 1)
            - 2.0 * px(y, x - 1)
            - px(y + 1, x - 1);
        let gy = px(y + 1, x - 1) + 2.0 * px(y + 1, x) + px(y + 1, x + 1)
            - px(y - 1, x - 1)
            - 2.0 * px(y - 1, x)
            - px(y - 1, x + 1);
        ((gx * gx + gy * gy).sqrt() * 0.25).min(1.0)
    })
}

/// 2x2 box downsample of a (h, w) map to (ceil(h/2), ceil(w/2)), averaging the pixels present.
pub fn downsample2(m: &GrayF32) -> GrayF32 {
    let (h, w) = m.dim();
    let (hn, wn) = (h.div_ceil(2), w.div_ceil(2));
    Array2::from_shape_fn((hn, wn), |(y, x)| {
        let (mut s, mut n) = (0.0, 0.0);
        for yy in 2 * y..(2 * y + 2).min(h) {
            for xx in 2 * x..(2 * x + 2).min(w) {
                s += m[[yy, xx]];
                n += 1.0;
            }
        }
        s / n
    })
}

fn channel(img: &RgbF32, c: usize) -> GrayF32 {
    img.index_axis(ndarray::Axis(2), c).to_owned()
}

/// Assembles the network inputs of one in-between.
pub fn assemble(
    i0: &RgbF32,
    i1: &RgbF32,
    flows: (&FlowField, &FlowField),
    masks: &PairMasks,
    composite: &RgbF32,
    t: f32,
) -> Result<Inputs> {
    let (h, w, c) = i0.dim();
    if c != 3 || h == 0 || w == 0 || i1.dim() != i0.dim() || composite.dim() != i0.dim() {
        return Err(Error::invalid(format!(
            "learned: keyframes {}x{}, {}x{} and composite {}x{}; expected three non-empty RGB \
             frames of one size",
            w,
            h,
            i1.dim().1,
            i1.dim().0,
            composite.dim().1,
            composite.dim().0
        )));
    }
    let (v01, v10) = flows;
    if v01.u.dim() != (h, w) || v10.u.dim() != (h, w) || masks.fb_err0.dim() != (h, w) {
        return Err(Error::invalid(format!(
            "learned: flows or masks are not {w}x{h} like the frames"
        )));
    }
    let [(u0, w0), (u1, w1)] = time_flows(v01, v10, t);
    let (c0, c1) = rayon::join(
        || synth::warp(i0, &u0, &w0, Kernel::Bicubic, -0.5),
        || synth::warp(i1, &u1, &w1, Kernel::Bicubic, -0.5),
    );
    let (c0, c1) = (c0?, c1?);
    let conf = |e: &GrayF32| e.mapv(|x| (-x.max(0.0) / 2.0).exp());
    let occ0 = warp_scalar(&conf(&masks.fb_err0), &u0, &w0);
    let occ1 = warp_scalar(&conf(&masks.fb_err1), &u1, &w1);
    let me0 = warp_scalar(&masks.m_edge0, &u0, &w0);
    let me1 = warp_scalar(&masks.m_edge1, &u1, &w1);
    let mag01 = Array2::from_shape_fn((h, w), |(y, x)| {
        (v01.u[[y, x]].powi(2) + v01.v[[y, x]].powi(2)).sqrt()
    });
    let vmag = warp_scalar(&mag01, &u0, &w0);
    let mhm = vmag.mapv(|m| 1.0 / (1.0 + (-MOTION_K * (m - MOTION_TAU)).exp()));
    let guide = luma(composite);
    let edges = soft_edges(&guide);
    let diff = Array2::from_shape_fn((h, w), |(y, x)| {
        (0..3)
            .map(|k| (c0[[y, x, k]] - c1[[y, x, k]]).abs())
            .sum::<f32>()
            / 3.0
    });
    let full: Vec<GrayF32> = vec![
        channel(composite, 0),
        channel(composite, 1),
        channel(composite, 2),
        channel(&c0, 0),
        channel(&c0, 1),
        channel(&c0, 2),
        channel(&c1, 0),
        channel(&c1, 1),
        channel(&c1, 2),
        diff,
        occ0.clone(),
        occ1.clone(),
        me0,
        me1,
        mhm.clone(),
        edges,
    ];
    let (hn, wn) = (h.div_ceil(NET_SCALE), w.div_ceil(NET_SCALE));
    let (hp, wp) = padded_net_size(h, w);
    let mut x = Array4::<f32>::zeros((1, IN_CHANNELS, hp, wp));
    let low: Vec<GrayF32> = full.par_iter().map(downsample2).collect();
    for (k, m) in low.iter().enumerate() {
        let mut dst = x.slice_mut(ndarray::s![0, k, .., ..]);
        for y in 0..hp {
            for xx in 0..wp {
                dst[[y, xx]] = m[[y.min(hn - 1), xx.min(wn - 1)]];
            }
        }
    }
    x.slice_mut(ndarray::s![0, IN_CHANNELS - 1, .., ..]).fill(t);
    let mut cand = Array4::<f32>::zeros((3, h, w, 3));
    cand.index_axis_mut(ndarray::Axis(0), 0).assign(composite);
    cand.index_axis_mut(ndarray::Axis(0), 1).assign(&c0);
    cand.index_axis_mut(ndarray::Axis(0), 2).assign(&c1);
    let mut mk = Array3::<f32>::zeros((4, h, w));
    mk.index_axis_mut(ndarray::Axis(0), 0).assign(&occ0);
    mk.index_axis_mut(ndarray::Axis(0), 1).assign(&occ1);
    mk.index_axis_mut(ndarray::Axis(0), 2).assign(&mhm);
    mk.index_axis_mut(ndarray::Axis(0), 3).assign(&vmag);
    Ok(Inputs {
        size: (h, w),
        net_size: (hn, wn),
        x,
        cand,
        guide,
        masks: mk,
    })
}

/// Source rows (or columns) and bilinear weights of a 2x upsampling: full index `i` sits at low
/// coordinate (i + 0.5) / 2 - 0.5 between `lo` and `hi` (clamped to `n - 1`), weight of `hi` = f.
#[inline]
fn up_taps(i: usize, n: usize) -> (usize, usize, f32) {
    let p = (i as f32 + 0.5) / NET_SCALE as f32 - 0.5;
    let p = p.max(0.0);
    let lo = (p.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    (lo, hi, p - lo as f32)
}

/// Joint bilateral 2x upsampling of `maps` (shape (K, Hp, Wp), only the first `net_size` rows
/// and columns are used) to `guide`'s size: each full-resolution pixel averages its four
/// low-resolution neighbours with bilinear weights times exp(-(g - g_low)^2 / (2 sigma^2)), with
/// g_low the 2x2 box-downsampled guide; where every range weight vanishes, plain bilinear.
pub fn upsample_guided(
    maps: &Array3<f32>,
    net_size: (usize, usize),
    guide: &GrayF32,
    sigma: f32,
) -> Array3<f32> {
    let (k, _, _) = maps.dim();
    let (hn, wn) = net_size;
    let (h, w) = guide.dim();
    let gl = downsample2(guide);
    let inv = 1.0 / (2.0 * sigma * sigma);
    let mut out = Array3::<f32>::zeros((k, h, w));
    let rows: Vec<Vec<f32>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut row = vec![0f32; k * w];
            let (y0, y1, fy) = up_taps(y, hn);
            for x in 0..w {
                let (x0, x1, fx) = up_taps(x, wn);
                let g = guide[[y, x]];
                let taps = [
                    (y0, x0, (1.0 - fy) * (1.0 - fx)),
                    (y0, x1, (1.0 - fy) * fx),
                    (y1, x0, fy * (1.0 - fx)),
                    (y1, x1, fy * fx),
                ];
                let mut ws = [0f32; 4];
                let mut sum = 0.0;
                for (j, &(yy, xx, s)) in taps.iter().enumerate() {
                    let d = g - gl[[yy, xx]];
                    ws[j] = s * (-d * d * inv).exp();
                    sum += ws[j];
                }
                if sum < 1e-12 {
                    for (j, &(_, _, s)) in taps.iter().enumerate() {
                        ws[j] = s;
                    }
                    sum = 1.0;
                }
                for c in 0..k {
                    let mut v = 0.0;
                    for (j, &(yy, xx, _)) in taps.iter().enumerate() {
                        v += ws[j] * maps[[c, yy, xx]];
                    }
                    row[c * w + x] = v / sum;
                }
            }
            row
        })
        .collect();
    for (y, row) in rows.iter().enumerate() {
        for c in 0..k {
            for x in 0..w {
                out[[c, y, x]] = row[c * w + x];
            }
        }
    }
    out
}

/// Forms the in-between from the network output `y` (shape (1, OUT_CHANNELS, Hp, Wp)):
/// `I_t = clamp(sum_k w_k cand_k + r, 0, 1)` with weights and residual upsampled by
/// [`upsample_guided`].
pub fn compose(inputs: &Inputs, y: &ndarray::ArrayViewD<f32>) -> Result<RgbF32> {
    let (hp, wp) = (inputs.x.dim().2, inputs.x.dim().3);
    if y.shape() != [1, OUT_CHANNELS, hp, wp] {
        return Err(Error::invalid(format!(
            "learned: network output has shape {:?}, expected [1, {OUT_CHANNELS}, {hp}, {wp}]",
            y.shape()
        )));
    }
    let maps = y
        .to_owned()
        .into_shape_with_order((OUT_CHANNELS, hp, wp))
        .map_err(|e| Error::invalid(format!("learned: output reshape: {e}")))?;
    let up = upsample_guided(&maps, inputs.net_size, &inputs.guide, GUIDE_SIGMA);
    let (h, w) = inputs.size;
    let cand = &inputs.cand;
    Ok(Array3::from_shape_fn((h, w, 3), |(yy, xx, c)| {
        let mut v = up[[3 + c, yy, xx]];
        for k in 0..3 {
            v += up[[k, yy, xx]] * cand[[k, yy, xx, c]];
        }
        v.clamp(0.0, 1.0)
    }))
}
