//! What the GPU backend ([`crate::gpu`]) reads from the synthesis: a pair's per-pixel data and
//! one t's compositor inputs, computed by the same CPU code as [`super::synthesize`] (splats,
//! flows at t, stroke-target bias), so the device runs exactly the steps after them.

use super::{fail_weight, time_inputs, PairContext, SynthOptions};
use crate::frame::RgbF32;
use std::sync::Arc;

/// A pair's per-pixel data, borrowed from its context.
pub(crate) struct PairView<'a> {
    pub w: usize,
    pub h: usize,
    pub i0: &'a Arc<RgbF32>,
    pub i1: &'a Arc<RgbF32>,
    /// Flat bicubic windows of each keyframe (always empty: the CPU sampler evaluates every
    /// window in full).
    pub flat0: &'a [bool],
    pub flat1: &'a [bool],
    pub medge0: &'a [f32],
    pub medge1: &'a [f32],
    /// Temporal-rigidity weights (empty when rigidity is ablated).
    pub rigid: &'a [f32],
}

/// The pair's data for the device.
pub(crate) fn pair_view(ctx: &PairContext) -> PairView<'_> {
    PairView {
        w: ctx.w,
        h: ctx.h,
        i0: &ctx.i0,
        i1: &ctx.i1,
        // The CPU sampler has no flat-window shortcut any more (every pixel samples the
        // full kernel), so none is flagged for the device either.
        flat0: &[],
        flat1: &[],
        medge0: ctx.masks.m_edge0.as_slice().expect("standard layout"),
        medge1: ctx.masks.m_edge1.as_slice().expect("standard layout"),
        rigid: &ctx.rigid,
    }
}

/// `Some(true)` / `Some(false)` when [`super::synthesize`] returns keyframe I0 / I1 unchanged
/// at this t (identical keyframes, t = 0 or 1, scene cut), else `None`.
pub(crate) fn keyframe_at(ctx: &PairContext, t: f32) -> Option<bool> {
    if ctx.identical || t == 0.0 || (ctx.cut.is_some() && t <= 0.5) {
        return Some(true);
    }
    if t == 1.0 || ctx.cut.is_some() {
        return Some(false);
    }
    None
}

/// One t's compositor inputs, packed for upload (per pixel).
pub(crate) struct TimeView {
    /// (F_t0.x, F_t0.y, F_t1.x, F_t1.y).
    pub flows: Vec<[f32; 4]>,
    /// (cov0, cov1, conf0, conf1).
    pub conf: Vec<[f32; 4]>,
    /// (|V| at x, stroke-target bias or 0).
    pub misc: Vec<[f32; 2]>,
    /// Whether a stroke-target bias is present.
    pub has_bias: bool,
    /// Flow-failure blend weight of the pair.
    pub fail: f32,
}

/// Computes one t's inputs on the CPU (the same code as the CPU synthesis).
pub(crate) fn time_view(ctx: &PairContext, t: f32, opts: &SynthOptions) -> TimeView {
    let ti = time_inputs(ctx, t, opts);
    let n = ctx.w * ctx.h;
    let flows = (0..n)
        .map(|i| [ti.ft0[i][0], ti.ft0[i][1], ti.ft1[i][0], ti.ft1[i][1]])
        .collect();
    let conf = (0..n)
        .map(|i| [ti.s0.cov(i), ti.s1.cov(i), ti.s0.conf(i), ti.s1.conf(i)])
        .collect();
    let misc = (0..n)
        .map(|i| [ti.vmag[i], ti.bias.as_ref().map_or(0.0, |b| b[i])])
        .collect();
    TimeView {
        flows,
        conf,
        misc,
        has_bias: ti.bias.is_some(),
        fail: fail_weight(ctx, opts),
    }
}
