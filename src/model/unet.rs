//! The generator's interface (issue 20, paper II.D): the inputs of the stroke-supervised U-Net
//! that refines the motion prior, and the recombination of its output. One source of truth for
//! inference (`--method learned` with a U-Net model) and for `brushflow dataset --prior`.
//!
//! The U-Net sees, at full resolution, [`UNET_IN`] channels (CHW, in this order):
//!
//! | channels | what |
//! |---|---|
//! | 0-2, 3-5 | the keyframes I0, I1 (RGB in [0, 1]) |
//! | 6-8, 9-11 | the prior's candidates P0 = W(I0, f_t0), P1 = W(I1, f_t1) ([`PriorOutput`]) |
//! | 12 | the prior's fusion mask m (weight of P0) |
//! | 13-15 | the model-free composite C at t (`composite`, before post-processing) |
//! | 16, 17 | occlusion confidence of the composite's W0 and W1 ([`features::Inputs::masks`]) |
//! | 18 | the motion heatmap M_high_motion of eq. 21 |
//! | 19 | the composite's carried flow magnitude / [`FLOW_NORM`] |
//! | 20 | mean_c abs(P0 - P1): where the prior's two candidates disagree |
//! | 21 | mean_c abs(C - B), B = m P0 + (1 - m) P1 the prior's in-between: where the two paths disagree |
//! | 22 | the prior's flow magnitude (abs(f_t0) + abs(f_t1)) / 2 / [`FLOW_NORM`] |
//! | 23 | t |
//! | 24 | generator v3 only ([`UNET_IN_V3`]): E_target, the interpolated stroke edges of eq. 12-13 ([`stroke_inputs`]) |
//! | 25, 26 | v3: D* as cos 2 theta, sin 2 theta (the stroke-crossing orientation at t, eq. 11) |
//! | 27 | v3: T* / [`THICKNESS_NORM`] (the stroke's full width at t) |
//! | 28 | v3: the stroke targets' weight (0.5 + 0.5 score matched, 0.35 flow-carried, 0 no stroke) |
//!
//! Channels 24-28 are `synth::stroke_targets` with its default options (docs/stroke-targets.md)
//! on the keyframes' stroke fields and on the keyframe-to-keyframe flows read from the prior's
//! flows at t ([`keyframe_flows`]), the flows the network's candidates come from. A v2 network
//! (24 channels) gets the first 24 only; they are the same values either way.
//!
//! Its output `y` has [`UNET_OUT`] channels: a gate logit g and a residual r (3, bounded to
//! +-[`UNET_RESIDUAL_BOUND`] by a tanh inside the graph), and the in-between is
//! `I_t = B + sigmoid(g) (C - B) + r` ([`compose`]): the prior's in-between, pulled towards the
//! composite where the network trusts it, plus a small correction. A network whose last layer is
//! zero except for a negative gate bias starts as the prior itself.
//!
//! [`inputs_hash`] keys `brushflow dataset`'s cache to the source text of the code that makes
//! these inputs (this file, the composite, the flow, the masks, the prior's glue), so a cache
//! made by another version is detected instead of silently mixed in.

use ndarray::{s, Array2, Array3, ArrayView3};

use super::prior::PriorOutput;
use crate::flow::FlowField;
use crate::frame::RgbF32;
use crate::strokes::{self, StrokeOptions};
use crate::synth::{stroke_targets, StrokeTargetOptions};
use crate::{Error, Result};

/// Channels of the U-Net v2's input (see the table in the module docs).
pub const UNET_IN: usize = 24;
/// Channels of the U-Net v3's input: v2's and the five stroke-target channels.
pub const UNET_IN_V3: usize = UNET_IN + STROKE_CHANNELS;
/// Stroke-target channels of v3 (24-28).
pub const STROKE_CHANNELS: usize = 5;
/// T* enters divided by this (pixels).
pub const THICKNESS_NORM: f32 = 8.0;
/// Fixed-point iterations of [`keyframe_flows`].
const FLOW_ITERS: usize = 4;
/// Channels of the U-Net's output: gate logit, residual (3).
pub const UNET_OUT: usize = 4;
/// Bound of the residual, in [0, 1] intensity units.
pub const UNET_RESIDUAL_BOUND: f32 = 0.25;
/// Flow magnitudes enter divided by this (pixels).
pub const FLOW_NORM: f32 = 32.0;
/// The U-Net's input size is padded (edge replication) to a multiple of this (five stride-2
/// levels below full resolution).
pub const UNET_PAD: usize = 32;

/// The composite-side maps the U-Net reads, at full resolution.
pub struct CompositeMaps<'a> {
    /// The composite C at t (h, w, 3).
    pub image: &'a RgbF32,
    /// (4, h, w): occlusion confidence of W0, of W1, M_high_motion, carried flow magnitude (px)
    /// ([`super::features::Inputs::masks`]).
    pub masks: ArrayView3<'a, f32>,
}

/// The U-Net's input (UNET_IN, h, w) for one in-between (unpadded; see [`pad_input`]).
pub fn assemble(
    i0: &RgbF32,
    i1: &RgbF32,
    prior: &PriorOutput,
    comp: &CompositeMaps,
    t: f32,
) -> Result<Array3<f32>> {
    let (h, w, _) = i0.dim();
    let same = |what: &'static str, d: (usize, usize)| {
        if d == (h, w) {
            Ok(())
        } else {
            Err(Error::mismatch(
                "U-Net inputs",
                format!("{what} is {}x{}, the keyframes {w}x{h}", d.1, d.0),
            ))
        }
    };
    same("I1", (i1.dim().0, i1.dim().1))?;
    same(
        "the prior's warped0",
        (prior.warped0.dim().0, prior.warped0.dim().1),
    )?;
    same(
        "the prior's warped1",
        (prior.warped1.dim().0, prior.warped1.dim().1),
    )?;
    same("the prior's mask", prior.mask.dim())?;
    same(
        "the prior's flow",
        (prior.flow_t0.height(), prior.flow_t0.width()),
    )?;
    same("the composite", (comp.image.dim().0, comp.image.dim().1))?;
    if comp.masks.dim() != (4, h, w) {
        return Err(Error::mismatch(
            "U-Net inputs",
            format!(
                "composite masks are {:?}, expected (4, {h}, {w})",
                comp.masks.dim()
            ),
        ));
    }
    let mut x = Array3::<f32>::zeros((UNET_IN, h, w));
    let (f0u, f0v) = (&prior.flow_t0.u, &prior.flow_t0.v);
    let (f1u, f1v) = (&prior.flow_t1.u, &prior.flow_t1.v);
    for y in 0..h {
        for xx in 0..w {
            let m = prior.mask[[y, xx]];
            let (mut d01, mut dcb) = (0.0f32, 0.0f32);
            for c in 0..3 {
                let (p0, p1) = (prior.warped0[[y, xx, c]], prior.warped1[[y, xx, c]]);
                let cc = comp.image[[y, xx, c]];
                let b = m * p0 + (1.0 - m) * p1;
                x[[c, y, xx]] = i0[[y, xx, c]];
                x[[3 + c, y, xx]] = i1[[y, xx, c]];
                x[[6 + c, y, xx]] = p0;
                x[[9 + c, y, xx]] = p1;
                x[[13 + c, y, xx]] = cc;
                d01 += (p0 - p1).abs();
                dcb += (cc - b).abs();
            }
            x[[12, y, xx]] = m;
            x[[16, y, xx]] = comp.masks[[0, y, xx]];
            x[[17, y, xx]] = comp.masks[[1, y, xx]];
            x[[18, y, xx]] = comp.masks[[2, y, xx]];
            x[[19, y, xx]] = comp.masks[[3, y, xx]] / FLOW_NORM;
            x[[20, y, xx]] = d01 / 3.0;
            x[[21, y, xx]] = dcb / 3.0;
            let a0 = f0u[[y, xx]].hypot(f0v[[y, xx]]);
            let a1 = f1u[[y, xx]].hypot(f1v[[y, xx]]);
            x[[22, y, xx]] = 0.5 * (a0 + a1) / FLOW_NORM;
            x[[23, y, xx]] = t;
        }
    }
    Ok(x)
}

/// Bilinear sample of `a` at (x, y), clamped to the edges.
fn bilinear(a: &Array2<f32>, x: f32, y: f32) -> f32 {
    let (h, w) = a.dim();
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let top = a[[y0, x0]] + fx * (a[[y0, x1]] - a[[y0, x0]]);
    let bot = a[[y1, x0]] + fx * (a[[y1, x1]] - a[[y1, x0]]);
    top + fy * (bot - top)
}

/// The keyframe-to-keyframe flows (V01, V10) implied by the prior's flows at t: pixel p of the
/// in-between is I0 at p + f_t0(p) and I1 at p + f_t1(p), so D = f_t1 - f_t0 links the two.
/// Under the prior's own linear-motion reading a pixel q of I0 is at q + t V01(q) at t, so
/// V01(q) = D(q + t V01(q)), and V10(q) = -D(q + (1 - t) V10(q)) for q of I1; both solved by
/// [`FLOW_ITERS`] fixed-point steps from V = +-D(q) (bilinear, edge-clamped).
pub fn keyframe_flows(prior: &PriorOutput, t: f32) -> (FlowField, FlowField) {
    let du = &prior.flow_t1.u - &prior.flow_t0.u;
    let dv = &prior.flow_t1.v - &prior.flow_t0.v;
    let (h, w) = du.dim();
    let solve = |sign: f32, tau: f32| {
        let mut f = FlowField::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                let (mut u, mut v) = (sign * du[[y, x]], sign * dv[[y, x]]);
                for _ in 0..FLOW_ITERS {
                    let (px, py) = (x as f32 + tau * u, y as f32 + tau * v);
                    u = sign * bilinear(&du, px, py);
                    v = sign * bilinear(&dv, px, py);
                }
                f.u[[y, x]] = u;
                f.v[[y, x]] = v;
            }
        }
        f
    };
    (solve(1.0, t), solve(-1.0, 1.0 - t))
}

/// The stroke-target channels of v3 (STROKE_CHANNELS, h, w): `synth::stroke_targets` of the
/// keyframes' stroke fields (`strokes::analyze`, default options) under [`keyframe_flows`] at
/// t: E_target, D* (cos 2 theta, sin 2 theta), T* / [`THICKNESS_NORM`], weight.
pub fn stroke_inputs(i0: &RgbF32, i1: &RgbF32, prior: &PriorOutput, t: f32) -> Result<Array3<f32>> {
    let sopts = StrokeOptions::default();
    let (s0, s1) = rayon::join(
        || strokes::analyze(i0, &sopts),
        || strokes::analyze(i1, &sopts),
    );
    let (s0, s1) = (s0?, s1?);
    let (v01, v10) = keyframe_flows(prior, t);
    let tg = stroke_targets(&s0, &s1, &v01, &v10, t, &StrokeTargetOptions::default())?;
    let (h, w) = tg.edges.dim();
    let mut x = Array3::<f32>::zeros((STROKE_CHANNELS, h, w));
    x.slice_mut(s![0, .., ..]).assign(&tg.edges);
    x.slice_mut(s![1, .., ..]).assign(&tg.direction[0]);
    x.slice_mut(s![2, .., ..]).assign(&tg.direction[1]);
    x.slice_mut(s![3, .., ..])
        .assign(&tg.thickness.mapv(|v| v / THICKNESS_NORM));
    x.slice_mut(s![4, .., ..]).assign(&tg.weight);
    Ok(x)
}

/// The v3 input (UNET_IN_V3, h, w): `x` of [`assemble`] (UNET_IN channels) with the
/// [`stroke_inputs`] appended.
pub fn append_strokes(x: Array3<f32>, strokes: &Array3<f32>) -> Result<Array3<f32>> {
    if x.dim().0 != UNET_IN
        || strokes.dim().0 != STROKE_CHANNELS
        || x.dim().1 != strokes.dim().1
        || x.dim().2 != strokes.dim().2
    {
        return Err(Error::mismatch(
            "U-Net inputs",
            format!(
                "cannot append stroke channels {:?} to inputs {:?}",
                strokes.dim(),
                x.dim()
            ),
        ));
    }
    ndarray::concatenate(ndarray::Axis(0), &[x.view(), strokes.view()])
        .map_err(|e| Error::mismatch("U-Net inputs", e.to_string()))
}

/// The padded size (height, width) the U-Net runs a `h` x `w` frame at.
pub fn padded_size(h: usize, w: usize) -> (usize, usize) {
    (
        h.div_ceil(UNET_PAD).max(1) * UNET_PAD,
        w.div_ceil(UNET_PAD).max(1) * UNET_PAD,
    )
}

/// `x` (C, h, w) padded right and bottom by edge replication to [`padded_size`], as (1, C, Hp, Wp).
pub fn pad_input(x: &Array3<f32>) -> ndarray::Array4<f32> {
    let (c, h, w) = x.dim();
    let (hp, wp) = padded_size(h, w);
    let mut out = ndarray::Array4::<f32>::zeros((1, c, hp, wp));
    for k in 0..c {
        for y in 0..hp {
            let sy = y.min(h - 1);
            for xx in 0..wp {
                out[[0, k, y, xx]] = x[[k, sy, xx.min(w - 1)]];
            }
        }
    }
    out
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// The in-between from the network's output `y` (UNET_OUT, Hp, Wp, padded; cropped here) and
/// the unpadded input `x` it was run on: `B + sigmoid(g) (C - B) + r`, clamped to [0, 1].
pub fn compose(x: &Array3<f32>, y: ArrayView3<f32>) -> Result<RgbF32> {
    let (_, h, w) = x.dim();
    let (yc, yh, yw) = y.dim();
    if yc != UNET_OUT || yh < h || yw < w {
        return Err(Error::model(
            "U-Net",
            format!("output is {yc}x{yh}x{yw}, expected {UNET_OUT} channels of at least {h}x{w}"),
        ));
    }
    let mut out = RgbF32::zeros((h, w, 3));
    for yy in 0..h {
        for xx in 0..w {
            let m = x[[12, yy, xx]];
            let g = sigmoid(y[[0, yy, xx]]);
            for c in 0..3 {
                let b = m * x[[6 + c, yy, xx]] + (1.0 - m) * x[[9 + c, yy, xx]];
                let cc = x[[13 + c, yy, xx]];
                let v = b + g * (cc - b) + y[[1 + c, yy, xx]];
                out[[yy, xx, c]] = v.clamp(0.0, 1.0);
            }
        }
    }
    Ok(out)
}

/// The prior's in-between B read back from an input tensor (channels 6-12).
pub fn prior_image(x: &Array3<f32>) -> RgbF32 {
    let (_, h, w) = x.dim();
    let m = x.slice(s![12, .., ..]);
    RgbF32::from_shape_fn((h, w, 3), |(yy, xx, c)| {
        let mm = m[[yy, xx]];
        mm * x[[6 + c, yy, xx]] + (1.0 - mm) * x[[9 + c, yy, xx]]
    })
}

/// The source text the inputs depend on (hashed by [`inputs_hash`]).
const INPUT_SOURCES: &[&str] = &[
    include_str!("unet.rs"),
    include_str!("features.rs"),
    include_str!("prior/mod.rs"),
    include_str!("prior/glue.rs"),
    include_str!("../methods/composite.rs"),
    include_str!("../synth/mod.rs"),
    include_str!("../synth/composite.rs"),
    include_str!("../synth/warp.rs"),
    include_str!("../synth/splat.rs"),
    include_str!("../synth/coarse_splat.rs"),
    include_str!("../synth/context_simd.rs"),
    include_str!("../synth/alpha.rs"),
    include_str!("../synth/standin.rs"),
    include_str!("../synth/targets.rs"),
    include_str!("../synth/stroke_targets.rs"),
    include_str!("../strokes/mod.rs"),
    include_str!("../strokes/bezier.rs"),
    include_str!("../strokes/canny.rs"),
    include_str!("../strokes/contour.rs"),
    include_str!("../strokes/edt.rs"),
    include_str!("../strokes/filter.rs"),
    include_str!("../strokes/tensor.rs"),
    include_str!("../strokes/texture.rs"),
    include_str!("../flow/mod.rs"),
    include_str!("../flow/field.rs"),
    include_str!("../flow/finish.rs"),
    include_str!("../flow/masks.rs"),
    include_str!("../flow/matches.rs"),
    include_str!("../flow/options.rs"),
    include_str!("../flow/patch.rs"),
    include_str!("../flow/plane.rs"),
    include_str!("../flow/simd.rs"),
    include_str!("../flow/variational.rs"),
    include_str!("../flow/warp.rs"),
];

/// FNV-1a 64 of the source text of the code that makes the U-Net's inputs, as 16 hex digits:
/// `brushflow dataset` records it, training refuses a cache whose hash differs from the
/// binary's, and a test checks that the dataset's tensors equal the inference inputs.
pub fn inputs_hash() -> String {
    let mut hsh: u64 = 0xcbf2_9ce4_8422_2325;
    for src in INPUT_SOURCES {
        for b in src.bytes().chain([0u8]) {
            hsh ^= b as u64;
            hsh = hsh.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{hsh:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_sizes() {
        assert_eq!(padded_size(360, 640), (384, 640));
        assert_eq!(padded_size(1, 1), (32, 32));
        assert_eq!(padded_size(64, 65), (64, 96));
    }

    #[test]
    fn pad_replicates_edges() {
        let x = Array3::from_shape_fn((2, 3, 5), |(c, y, x)| (c * 100 + y * 10 + x) as f32);
        let p = pad_input(&x);
        assert_eq!(p.dim(), (1, 2, 32, 32));
        assert_eq!(p[[0, 1, 2, 4]], x[[1, 2, 4]]);
        assert_eq!(p[[0, 1, 31, 31]], x[[1, 2, 4]]);
        assert_eq!(p[[0, 0, 0, 20]], x[[0, 0, 4]]);
    }

    #[test]
    fn compose_gate_and_residual() {
        let (h, w) = (2, 3);
        let mut x = Array3::<f32>::zeros((UNET_IN, h, w));
        for c in 0..3 {
            x.slice_mut(s![6 + c, .., ..]).fill(0.2); // P0
            x.slice_mut(s![9 + c, .., ..]).fill(0.6); // P1
            x.slice_mut(s![13 + c, .., ..]).fill(0.9); // C
        }
        x.slice_mut(s![12, .., ..]).fill(0.25); // m: B = 0.25 * 0.2 + 0.75 * 0.6 = 0.5
        let mut y = Array3::<f32>::zeros((UNET_OUT, 32, 32));
        y.slice_mut(s![0, .., ..]).fill(-1e4); // gate closed: B
        let out = compose(&x, y.view()).unwrap();
        assert!((out[[1, 2, 0]] - 0.5).abs() < 1e-6);
        y.slice_mut(s![0, .., ..]).fill(1e4); // gate open: C
        y[[2, 0, 1]] = 0.05;
        let out = compose(&x, y.view()).unwrap();
        assert!((out[[0, 0, 0]] - 0.9).abs() < 1e-6);
        assert!((out[[0, 1, 1]] - 0.95).abs() < 1e-6);
        assert!((prior_image(&x)[[1, 1, 2]] - 0.5).abs() < 1e-6);
        assert!(compose(&x, Array3::<f32>::zeros((3, 32, 32)).view()).is_err());
    }

    #[test]
    fn keyframe_flows_invert_a_translation() {
        // A uniform motion of (6, -2) px: f_t0 = -t V, f_t1 = (1 - t) V at every pixel.
        let (h, w, t) = (8usize, 10usize, 0.25f32);
        let mk = |k: f32| FlowField {
            u: Array2::from_elem((h, w), k * 6.0),
            v: Array2::from_elem((h, w), k * -2.0),
        };
        let po = PriorOutput {
            flow_t0: mk(-t),
            flow_t1: mk(1.0 - t),
            mask: Array2::zeros((h, w)),
            mask_logit: Array2::zeros((h, w)),
            warped0: RgbF32::zeros((h, w, 3)),
            warped1: RgbF32::zeros((h, w, 3)),
            image: RgbF32::zeros((h, w, 3)),
        };
        let (v01, v10) = keyframe_flows(&po, t);
        assert!(v01.u.iter().all(|&u| (u - 6.0).abs() < 1e-5));
        assert!(v01.v.iter().all(|&v| (v + 2.0).abs() < 1e-5));
        assert!(v10.u.iter().all(|&u| (u + 6.0).abs() < 1e-5));
        assert!(v10.v.iter().all(|&v| (v - 2.0).abs() < 1e-5));
        assert!(
            append_strokes(Array3::zeros((UNET_IN, h, w)), &Array3::zeros((5, h, w)))
                .is_ok_and(|x| x.dim() == (UNET_IN_V3, h, w))
        );
        assert!(append_strokes(Array3::zeros((UNET_IN, h, w)), &Array3::zeros((5, h, 1))).is_err());
    }

    #[test]
    fn hash_is_stable_hex() {
        let a = inputs_hash();
        assert_eq!(a.len(), 16);
        assert_eq!(a, inputs_hash());
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
    }
}
