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

fn check_sizes(
    i0: &RgbF32,
    i1: &RgbF32,
    flows: (&FlowField, &FlowField),
    masks: &PairMasks,
    composite: &RgbF32,
) -> Result<(usize, usize)> {
    let (h, w, c) = i0.dim();
    if c != 3 || h == 0 || w == 0 || i1.dim() != i0.dim() || composite.dim() != i0.dim() {
        return Err(Error::mismatch(
            "learned",
            format!(
                "keyframes {}x{}, {}x{} and composite {}x{}; expected three non-empty RGB \
             frames of one size",
                w,
                h,
                i1.dim().1,
                i1.dim().0,
                composite.dim().1,
                composite.dim().0
            ),
        ));
    }
    let (v01, v10) = flows;
    let same = |a: &GrayF32| a.dim() == (h, w);
    if !(same(&v01.u)
        && same(&v01.v)
        && same(&v10.u)
        && same(&v10.v)
        && same(&masks.fb_err0)
        && same(&masks.fb_err1)
        && same(&masks.m_edge0)
        && same(&masks.m_edge1))
    {
        return Err(Error::mismatch(
            "learned",
            format!("flows or masks are not {w}x{h} like the frames"),
        ));
    }
    Ok((h, w))
}

impl Inputs {
    /// Zero-filled inputs for a frame of `h` x `w` (the buffers [`assemble_into`] fills).
    pub fn zeros(h: usize, w: usize) -> Inputs {
        let (hp, wp) = padded_net_size(h, w);
        Inputs {
            size: (h, w),
            net_size: (h.div_ceil(NET_SCALE), w.div_ceil(NET_SCALE)),
            x: Array4::zeros((1, IN_CHANNELS, hp, wp)),
            cand: Array4::zeros((3, h, w, 3)),
            guide: Array2::zeros((h, w)),
            masks: Array3::zeros((4, h, w)),
        }
    }
}

/// Reusable buffers of [`assemble_into`]: the inputs of the last frame size and a scratch row
/// buffer, so consecutive in-betweens of one size allocate nothing.
#[derive(Default)]
pub struct Workspace {
    inputs: Option<Inputs>,
    rows: Vec<f32>,
    /// Per pixel: occlusion confidence of V01 and V10, |V01| (the maps the warps sample).
    maps: Vec<[f32; 3]>,
}

impl Workspace {
    /// The inputs assembled last (None before the first call).
    pub fn inputs(&self) -> Option<&Inputs> {
        self.inputs.as_ref()
    }
}

/// Keys bicubic sample (taps -1..2, borders replicated, clamped to [0, 1]) of an interleaved RGB
/// image: [`synth::warp`]'s bicubic kernel.
#[inline(always)]
fn sample_bicubic(img: &[f32], w: usize, h: usize, x: f32, y: f32, a: f32) -> [f32; 3] {
    crate::synth::sample_rgb(img, w, h, x, y, crate::synth::Kernel::Bicubic, a)
}

/// Bilinear taps (four indices, four weights) of a backward warp to (x, y), borders replicated:
/// the weights of [`warp_scalar`] as products, so every scalar map sharing the flow reuses them.
#[inline(always)]
fn bilinear_taps(w: usize, h: usize, x: f32, y: f32) -> ([usize; 4], f32, f32) {
    let sx = x.clamp(0.0, (w - 1) as f32);
    let sy = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    (
        [y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1],
        sx - x0 as f32,
        sy - y0 as f32,
    )
}

/// The bilinear mix of the values `m(index)` at the four taps (the order of [`warp_scalar`]).
#[inline(always)]
fn bilinear_with((i, fx, fy): &([usize; 4], f32, f32), m: impl Fn(usize) -> f32) -> f32 {
    let (fx, fy) = (*fx, *fy);
    (1.0 - fy) * ((1.0 - fx) * m(i[0]) + fx * m(i[1])) + fy * ((1.0 - fx) * m(i[2]) + fx * m(i[3]))
}

fn std_slice<'a, D: ndarray::Dimension>(
    a: &'a ndarray::Array<f32, D>,
) -> std::borrow::Cow<'a, [f32]> {
    match a.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(a.iter().copied().collect()),
    }
}

/// Assembles the network inputs of one in-between into fresh buffers (the fused fast path of
/// [`assemble_into`]; equal to [`assemble_reference`], see the tests).
pub fn assemble(
    i0: &RgbF32,
    i1: &RgbF32,
    flows: (&FlowField, &FlowField),
    masks: &PairMasks,
    composite: &RgbF32,
    t: f32,
) -> Result<Inputs> {
    let mut ws = Workspace::default();
    assemble_into(&mut ws, i0, i1, flows, masks, composite, t)?;
    Ok(ws.inputs.take().expect("filled"))
}

/// The 16 per-pixel feature channels at full resolution (the network input before the 2x2
/// downsampling and the constant t channel).
const FEAT: usize = IN_CHANNELS - 1;

/// Assembles the network inputs of one in-between into `ws` (buffers reused while the frame
/// size stays), rows in parallel. Pass 1 is the guide luma and the scalar maps the warps sample
/// (occlusion confidences, |V01|), once per pixel; pass 2,
/// per pair of full-resolution rows, computes every channel of each pixel once (time flows,
/// bicubic candidates, bilinear masks with shared taps, motion heatmap, Sobel edges of the guide,
/// candidate difference), writes the candidates and masks, and accumulates the 2x2 means of the
/// network rows; a last pass lays those rows out as the padded CHW tensor.
pub fn assemble_into(
    ws: &mut Workspace,
    i0: &RgbF32,
    i1: &RgbF32,
    flows: (&FlowField, &FlowField),
    masks: &PairMasks,
    composite: &RgbF32,
    t: f32,
) -> Result<()> {
    let (h, w) = check_sizes(i0, i1, flows, masks, composite)?;
    if !matches!(&ws.inputs, Some(inp) if inp.size == (h, w)) {
        ws.inputs = Some(Inputs::zeros(h, w));
    }
    let inp = ws.inputs.as_mut().expect("set above");
    let (hn, wn) = inp.net_size;
    let (hp, wp) = (inp.x.dim().2, inp.x.dim().3);
    let (v01, v10) = flows;
    let (s0, s1, sc) = (std_slice(i0), std_slice(i1), std_slice(composite));
    let (u01, w01, u10, w10) = (
        std_slice(&v01.u),
        std_slice(&v01.v),
        std_slice(&v10.u),
        std_slice(&v10.v),
    );
    let (fb0, fb1, me0, me1) = (
        std_slice(&masks.fb_err0),
        std_slice(&masks.fb_err1),
        std_slice(&masks.m_edge0),
        std_slice(&masks.m_edge1),
    );
    // Pass 1: the guide (luma of C, the frame module's BT.601 weights in its order).
    let guide = inp.guide.as_slice_mut().expect("owned standard layout");
    guide
        .par_chunks_mut(w)
        .zip(sc.par_chunks(w * 3))
        .for_each(|(g, c)| {
            for (o, p) in g.iter_mut().zip(c.chunks_exact(3)) {
                *o = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
            }
        });
    let guide: &[f32] = inp.guide.as_slice().expect("owned standard layout");
    // Pass 1b: the scalar maps the bilinear warps sample, once per pixel (not per tap).
    let conf = |e: f32| (-e.max(0.0) / 2.0).exp();
    ws.maps.resize(h * w, [0.0; 3]);
    ws.maps.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, m) in row.iter_mut().enumerate() {
            let i = y * w + x;
            *m = [
                conf(fb0[i]),
                conf(fb1[i]),
                (u01[i].powi(2) + w01[i].powi(2)).sqrt(),
            ];
        }
    });
    let maps = &ws.maps;
    // Pass 2: per network row, the two frame rows it averages.
    let row_len = FEAT * wp;
    ws.rows.clear();
    ws.rows.resize(hn * row_len, 0.0);
    let (tt, s) = (t, 1.0 - t);
    let (a0, b0, a1, b1) = (-s * tt, tt * tt, s * s, -tt * s);
    let cand = inp.cand.as_slice_mut().expect("owned standard layout");
    let (cc, rest) = cand.split_at_mut(h * w * 3);
    let (cw0, cw1) = rest.split_at_mut(h * w * 3);
    let mk = inp.masks.as_slice_mut().expect("owned standard layout");
    let (mo0, rest) = mk.split_at_mut(h * w);
    let (mo1, rest) = rest.split_at_mut(h * w);
    let (mhm, mvm) = rest.split_at_mut(h * w);
    let band = 2 * w;
    let lum = |y: isize, x: isize| {
        guide[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
    };
    ws.rows
        .par_chunks_mut(row_len)
        .zip(cc.par_chunks_mut(band * 3))
        .zip(cw0.par_chunks_mut(band * 3))
        .zip(cw1.par_chunks_mut(band * 3))
        .zip(mo0.par_chunks_mut(band))
        .zip(mo1.par_chunks_mut(band))
        .zip(mhm.par_chunks_mut(band))
        .zip(mvm.par_chunks_mut(band))
        .enumerate()
        .for_each(
            |(yl, (((((((acc, oc), ow0), ow1), oo0), oo1), ohm), ovm))| {
                for dy in 0..2 {
                    let y = 2 * yl + dy;
                    if y >= h {
                        break;
                    }
                    for x in 0..w {
                        let i = y * w + x;
                        let j = dy * w + x; // index within the band
                        let (xf, yf) = (x as f32, y as f32);
                        let f0 = (u01[i] * a0 + u10[i] * b0, w01[i] * a0 + w10[i] * b0);
                        let f1 = (u01[i] * a1 + u10[i] * b1, w01[i] * a1 + w10[i] * b1);
                        let p0 = sample_bicubic(&s0, w, h, xf + f0.0, yf + f0.1, -0.5);
                        let p1 = sample_bicubic(&s1, w, h, xf + f1.0, yf + f1.1, -0.5);
                        let t0 = bilinear_taps(w, h, xf + f0.0, yf + f0.1);
                        let t1 = bilinear_taps(w, h, xf + f1.0, yf + f1.1);
                        let occ0 = bilinear_with(&t0, |k| maps[k][0]);
                        let occ1 = bilinear_with(&t1, |k| maps[k][1]);
                        let e0 = bilinear_with(&t0, |k| me0[k]);
                        let e1 = bilinear_with(&t1, |k| me1[k]);
                        let vm = bilinear_with(&t0, |k| maps[k][2]);
                        let hm = 1.0 / (1.0 + (-MOTION_K * (vm - MOTION_TAU)).exp());
                        let (yi, xi) = (y as isize, x as isize);
                        let gx = lum(yi - 1, xi + 1) + 2.0 * lum(yi, xi + 1) + lum(yi + 1, xi + 1)
                            - lum(yi - 1, xi - 1)
                            - 2.0 * lum(yi, xi - 1)
                            - lum(yi + 1, xi - 1);
                        let gy = lum(yi + 1, xi - 1) + 2.0 * lum(yi + 1, xi) + lum(yi + 1, xi + 1)
                            - lum(yi - 1, xi - 1)
                            - 2.0 * lum(yi - 1, xi)
                            - lum(yi - 1, xi + 1);
                        let edge = ((gx * gx + gy * gy).sqrt() * 0.25).min(1.0);
                        let c = &sc[i * 3..i * 3 + 3];
                        let diff = (0..3).map(|k| (p0[k] - p1[k]).abs()).sum::<f32>() / 3.0;
                        oc[j * 3..j * 3 + 3].copy_from_slice(c);
                        ow0[j * 3..j * 3 + 3].copy_from_slice(&p0);
                        ow1[j * 3..j * 3 + 3].copy_from_slice(&p1);
                        oo0[j] = occ0;
                        oo1[j] = occ1;
                        ohm[j] = hm;
                        ovm[j] = vm;
                        let v: [f32; FEAT] = [
                            c[0], c[1], c[2], p0[0], p0[1], p0[2], p1[0], p1[1], p1[2], diff, occ0,
                            occ1, e0, e1, hm, edge,
                        ];
                        let xl = x / 2;
                        for (k, &vk) in v.iter().enumerate() {
                            acc[k * wp + xl] += vk;
                        }
                    }
                }
                // 2x2 means over the pixels present, then the padding columns replicate the last.
                let ny = if 2 * yl + 1 < h { 2.0 } else { 1.0 };
                for k in 0..FEAT {
                    let r = &mut acc[k * wp..(k + 1) * wp];
                    for (xl, v) in r[..wn].iter_mut().enumerate() {
                        let nx = if 2 * xl + 1 < w { 2.0 } else { 1.0 };
                        *v /= ny * nx;
                    }
                    let last = r[wn - 1];
                    r[wn..].fill(last);
                }
            },
        );
    // Last pass: the padded CHW tensor (rows past the network size replicate the last one).
    let rows = &ws.rows;
    let xs = inp.x.as_slice_mut().expect("owned standard layout");
    xs.par_chunks_mut(hp * wp)
        .enumerate()
        .for_each(|(k, plane)| {
            if k == FEAT {
                plane.fill(t);
                return;
            }
            for (yl, dst) in plane.chunks_mut(wp).enumerate() {
                let src = yl.min(hn - 1) * row_len + k * wp;
                dst.copy_from_slice(&rows[src..src + wp]);
            }
        });
    Ok(())
}

/// The plain reference of [`assemble`]: one whole-image pass per channel, written for clarity
/// (tests compare the fused fast path against it).
pub fn assemble_reference(
    i0: &RgbF32,
    i1: &RgbF32,
    flows: (&FlowField, &FlowField),
    masks: &PairMasks,
    composite: &RgbF32,
    t: f32,
) -> Result<Inputs> {
    let (h, w, c) = i0.dim();
    if c != 3 || h == 0 || w == 0 || i1.dim() != i0.dim() || composite.dim() != i0.dim() {
        return Err(Error::mismatch(
            "learned",
            format!(
                "keyframes {}x{}, {}x{} and composite {}x{}; expected three non-empty RGB \
             frames of one size",
                w,
                h,
                i1.dim().1,
                i1.dim().0,
                composite.dim().1,
                composite.dim().0
            ),
        ));
    }
    let (v01, v10) = flows;
    if v01.u.dim() != (h, w) || v10.u.dim() != (h, w) || masks.fb_err0.dim() != (h, w) {
        return Err(Error::mismatch(
            "learned",
            format!("flows or masks are not {w}x{h} like the frames"),
        ));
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
/// [`upsample_guided`] — fused per pixel (rows in parallel, no full-resolution map in between);
/// equal to [`compose_reference`].
pub fn compose(inputs: &Inputs, y: &ndarray::ArrayViewD<f32>) -> Result<RgbF32> {
    let (hp, wp) = (inputs.x.dim().2, inputs.x.dim().3);
    if y.shape() != [1, OUT_CHANNELS, hp, wp] {
        return Err(Error::mismatch(
            "learned",
            format!(
                "network output has shape {:?}, expected [1, {OUT_CHANNELS}, {hp}, {wp}]",
                y.shape()
            ),
        ));
    }
    let (h, w) = inputs.size;
    let (hn, wn) = inputs.net_size;
    if inputs.guide.dim() != (h, w) || inputs.cand.dim() != (3, h, w, 3) || hn > hp || wn > wp {
        return Err(Error::mismatch(
            "learned",
            format!(
                "inputs of {w}x{h} with guide {:?} and candidates {:?} do not fit",
                inputs.guide.dim(),
                inputs.cand.dim()
            ),
        ));
    }
    let ys = y.as_standard_layout();
    let ys = ys.as_slice().expect("standard layout");
    let g = std_slice(&inputs.guide);
    let cand = std_slice(&inputs.cand);
    let gl = downsample2(&inputs.guide);
    let gl = gl.as_slice().expect("owned standard layout");
    let inv = 1.0 / (2.0 * GUIDE_SIGMA * GUIDE_SIGMA);
    let plane = hp * wp;
    let n3 = h * w * 3;
    let xt: Vec<(usize, usize, f32)> = (0..w).map(|x| up_taps(x, wn)).collect();
    let mut out = vec![0f32; n3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(yy, row)| {
        let (y0, y1, fy) = up_taps(yy, hn);
        for (xx, &(x0, x1, fx)) in xt.iter().enumerate() {
            let gv = g[yy * w + xx];
            let taps = [
                (y0, x0, (1.0 - fy) * (1.0 - fx)),
                (y0, x1, (1.0 - fy) * fx),
                (y1, x0, fy * (1.0 - fx)),
                (y1, x1, fy * fx),
            ];
            let mut ws = [0f32; 4];
            let mut sum = 0.0;
            for (j, &(ty, tx, s)) in taps.iter().enumerate() {
                let d = gv - gl[ty * wn + tx];
                ws[j] = s * (-d * d * inv).exp();
                sum += ws[j];
            }
            if sum < 1e-12 {
                for (j, &(_, _, s)) in taps.iter().enumerate() {
                    ws[j] = s;
                }
                sum = 1.0;
            }
            let mut up = [0f32; OUT_CHANNELS];
            for (c, u) in up.iter_mut().enumerate() {
                let mut v = 0.0;
                for (j, &(ty, tx, _)) in taps.iter().enumerate() {
                    v += ws[j] * ys[c * plane + ty * wp + tx];
                }
                *u = v / sum;
            }
            let i = (yy * w + xx) * 3;
            for c in 0..3 {
                let mut v = up[3 + c];
                for k in 0..3 {
                    v += up[k] * cand[k * n3 + i + c];
                }
                row[xx * 3 + c] = v.clamp(0.0, 1.0);
            }
        }
    });
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}

/// The plain reference of [`compose`]: the whole upsampled map first ([`upsample_guided`]),
/// then the mix.
pub fn compose_reference(inputs: &Inputs, y: &ndarray::ArrayViewD<f32>) -> Result<RgbF32> {
    let (hp, wp) = (inputs.x.dim().2, inputs.x.dim().3);
    if y.shape() != [1, OUT_CHANNELS, hp, wp] {
        return Err(Error::mismatch(
            "learned",
            format!(
                "network output has shape {:?}, expected [1, {OUT_CHANNELS}, {hp}, {wp}]",
                y.shape()
            ),
        ));
    }
    let maps = y
        .to_owned()
        .into_shape_with_order((OUT_CHANNELS, hp, wp))
        .map_err(|e| Error::mismatch("learned", format!("output reshape: {e}")))?;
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
