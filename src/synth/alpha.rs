//! Alpha through the synthesis: RGBA in-betweens from premultiplied keyframes (issue 10 item 4).
//!
//! Takes a pair's [`PairContext`] built from *premultiplied* keyframes (colour x alpha, so the
//! colour under transparent pixels is 0 and cannot bleed into visible ones) and the keyframes'
//! straight alphas A0, A1 (shape (height, width), values in [0, 1]); gives the premultiplied
//! in-between P_t and its alpha A_t. The alpha goes through exactly the steps of the colour in
//! [`super::synthesize`]: the same flows at t (splat, fill, push-pull, `time_inputs`), the same
//! backward-warp kernel at the same source positions x + F_t0(x), x + F_t1(x), the same
//! per-pixel selection weight of W0 (`composite::candidates`, computed from the colour
//! candidates), the same flow-failure blend and the same temporal-rigidity rule (eq. 18-19),
//! which for the alpha is further held back wherever the keyframes' alphas differ in the 5x5
//! neighbourhood (a dark sprite has the same premultiplied colour as the transparent background
//! it moves over, so only the alpha says it moved). Scene cuts and identical keyframes return
//! the nearer keyframe's colour and alpha. The colour is computed by the same arithmetic as
//! [`super::synthesize`] (the test `colour_matches_synthesize` checks it bit for bit).
//! Un-premultiplying (P / A) is the caller's ([`crate::frame::unpremultiply`]), after
//! post-processing. No new paper equation: the alpha is one more channel of the same warp.

use super::composite::{self, TimeFlows};
use super::{fail_weight, max_filter, rigid_value, time_inputs, PairContext, SynthOptions};
use super::{warp::sample_rgba, TimeInputs, RIGID_RADIUS};
use crate::error::{Error, Result};
use crate::frame::{GrayF32, RgbF32};
use ndarray::{Array2, Array3};
use rayon::prelude::*;

fn check_alpha(name: &str, a: &GrayF32, w: usize, h: usize) -> Result<()> {
    if a.dim() != (h, w) {
        return Err(Error::invalid(format!(
            "alpha {name} is {}x{}, expected {w}x{h} like the keyframes",
            a.ncols(),
            a.nrows()
        )));
    }
    if let Some(i) = a.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(format!(
            "alpha {name} has a non-finite value at x={}, y={}",
            i % w,
            i / w
        )));
    }
    Ok(())
}

/// Synthesizes the premultiplied in-between P_t and its alpha A_t at `t` in [0, 1] from a pair
/// context of premultiplied keyframes and their alphas `a0`, `a1` (see the module text).
pub fn synthesize_alpha(
    ctx: &PairContext,
    t: f32,
    opts: &SynthOptions,
    a0: &GrayF32,
    a1: &GrayF32,
) -> Result<(RgbF32, GrayF32)> {
    opts.validate()?;
    if !(0.0..=1.0).contains(&t) {
        return Err(Error::invalid(format!(
            "t = {t} out of range (expected 0 ..= 1)"
        )));
    }
    let (w, h) = (ctx.w, ctx.h);
    check_alpha("A0", a0, w, h)?;
    check_alpha("A1", a1, w, h)?;
    let a0 = a0.as_standard_layout();
    let a1 = a1.as_standard_layout();
    let (al0, al1) = (a0.as_slice().unwrap(), a1.as_slice().unwrap());
    // Identical colour is not enough to skip: the alpha may still have moved.
    let identical = ctx.identical && al0 == al1;
    if identical || t == 0.0 || (ctx.cut.is_some() && t <= 0.5) {
        return Ok((ctx.keyframe(true), a0.into_owned()));
    }
    if t == 1.0 || ctx.cut.is_some() {
        return Ok((ctx.keyframe(false), a1.into_owned()));
    }
    let n = w * h;
    let TimeInputs {
        ft0,
        ft1,
        s0,
        s1,
        vmag,
        bias,
    } = time_inputs(ctx, t, opts);
    let (i0, i1) = (ctx.img0(), ctx.img1());
    let tf = TimeFlows {
        ft0: &ft0,
        ft1: &ft1,
        s0: &s0,
        s1: &s1,
        medge0: ctx.masks.m_edge0.as_slice().unwrap(),
        medge1: ctx.masks.m_edge1.as_slice().unwrap(),
        vmag: &vmag,
        target_bias: bias.as_deref(),
    };
    let cand = composite::candidates(
        &ctx.rgba0,
        &ctx.rgba1,
        w,
        h,
        t,
        &tf,
        opts,
        !opts.ablate.select,
    );
    let fail = fail_weight(ctx, opts);
    let rigid: &[f32] = if opts.ablate.rigidity {
        &[]
    } else {
        &ctx.rigid
    };
    let release = 1.0 / opts.rigid_motion_px.max(1e-6);
    // The alpha in the sampler's 4-lane layout (lane 0), and where the keyframes' alphas agree.
    let lanes = |a: &[f32]| {
        a.par_iter()
            .map(|&v| [v, 0.0, 0.0, 0.0])
            .collect::<Vec<_>>()
    };
    let (la0, la1) = rayon::join(|| lanes(al0), || lanes(al1));
    let alpha_diff: Vec<f32> = if rigid.is_empty() {
        Vec::new()
    } else {
        let d: Vec<f32> = al0
            .par_iter()
            .zip(al1.par_iter())
            .map(|(x, y)| (x - y).abs())
            .collect();
        max_filter(&d, w, h, RIGID_RADIUS)
    };
    let agree = opts.rigid_agree.max(1e-6);
    let (kernel, ka) = (opts.kernel, opts.bicubic_a);
    let mut out = vec![0f32; n * 3];
    let mut alpha = vec![0f32; n];
    out.par_chunks_mut(w * 3)
        .zip(alpha.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (ro, ra))| {
            for x in 0..w {
                let i = y * w + x;
                let k = i * 3;
                let wt0 = cand.wt[i];
                // Colour: the arithmetic of `synthesize`.
                let (q0, q1) = (&cand.w0[i], &cand.w1[i]);
                for c in 0..3 {
                    let mut v = wt0 * q0[c] + (1.0 - wt0) * q1[c];
                    if fail > 0.0 {
                        let b = (1.0 - t) * i0[k + c] + t * i1[k + c];
                        v = (1.0 - fail) * v + fail * b;
                    }
                    ro[x * 3 + c] = v;
                }
                // Alpha: sampled at the colour's source positions, weighted alike.
                let (f0, f1) = (ft0[i], ft1[i]);
                let (px, py) = (x as f32, y as f32);
                let qa0 = sample_rgba(&la0, w, h, px + f0[0], py + f0[1], kernel, ka)[0];
                let qa1 = sample_rgba(&la1, w, h, px + f1[0], py + f1[1], kernel, ka)[0];
                let mut av = wt0 * qa0 + (1.0 - wt0) * qa1;
                if fail > 0.0 {
                    let b = (1.0 - t) * al0[i] + t * al1[i];
                    av = (1.0 - fail) * av + fail * b;
                }
                if let Some(&r) = rigid.get(i) {
                    let r = r * (1.0 - vmag[i] * release).clamp(0.0, 1.0);
                    if r > 0.0 {
                        rigid_value(
                            &mut ro[x * 3..x * 3 + 3],
                            &i0[k..k + 3],
                            &i1[k..k + 3],
                            r,
                            t,
                        );
                        let ra_w = r * (1.0 - alpha_diff[i] / agree).clamp(0.0, 1.0);
                        if ra_w > 0.0 {
                            let mut one = [av, av, av];
                            rigid_value(&mut one, &[al0[i]; 3], &[al1[i]; 3], ra_w, t);
                            av = one[0];
                        }
                    }
                }
                ra[x] = av.clamp(0.0, 1.0);
            }
        });
    Ok((
        Array3::from_shape_vec((h, w, 3), out).expect("shape"),
        Array2::from_shape_vec((h, w), alpha).expect("shape"),
    ))
}

/// The alpha counterpart of [`super::TemporalState`]: where the pair's rigidity weight is above
/// one half, an alpha that differs from the previously emitted one by less than `hold` keeps the
/// previous value exactly (the same rule as the colour's).
#[derive(Clone, Debug)]
pub struct AlphaHold {
    prev: Option<GrayF32>,
    /// Largest change a rigid pixel suppresses; default 1.5 / 255 like the colour's.
    pub hold: f32,
}

impl Default for AlphaHold {
    fn default() -> Self {
        AlphaHold {
            prev: None,
            hold: 1.5 / 255.0,
        }
    }
}

impl AlphaHold {
    /// Applies the hold rule to `alpha` (in place) and remembers it as the last emitted alpha.
    pub fn apply(&mut self, ctx: &PairContext, alpha: &mut GrayF32) {
        if let Some(prev) = &self.prev {
            if prev.dim() == alpha.dim() && alpha.dim() == (ctx.h, ctx.w) && !ctx.rigid.is_empty() {
                let hold = self.hold;
                for (((y, x), v), &r) in alpha.indexed_iter_mut().zip(&ctx.rigid) {
                    let q = prev[[y, x]];
                    if r > 0.5 && (*v - q).abs() < hold {
                        *v = q;
                    }
                }
            }
        }
        self.prev = Some(alpha.clone());
    }

    /// Forgets the last alpha.
    pub fn reset(&mut self) {
        self.prev = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::FlowField;

    fn sprite(w: usize, h: usize, cx: f32) -> (RgbF32, GrayF32) {
        let a = Array2::from_shape_fn((h, w), |(y, x)| {
            let d = ((x as f32 - cx).powi(2) + (y as f32 - h as f32 / 2.0).powi(2)).sqrt();
            (1.0 - (d - 6.0) / 3.0).clamp(0.0, 1.0)
        });
        let p = Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
            let tex =
                0.5 + 0.4 * (((x as f32 - cx) * 0.9 + c as f32).sin() * (y as f32 * 0.7).cos());
            tex * a[[y, x]]
        });
        (p, a)
    }

    fn shift(w: usize, h: usize, dx: f32) -> FlowField {
        let mut f = FlowField::zeros(w, h);
        f.u.fill(dx);
        f
    }

    #[test]
    fn colour_matches_synthesize() {
        let (w, h) = (40, 24);
        let (p0, a0) = sprite(w, h, 14.0);
        let (p1, a1) = sprite(w, h, 20.0);
        for opts in [SynthOptions::balanced(), SynthOptions::fast()] {
            let ctx =
                PairContext::new(&p0, &p1, &shift(w, h, 6.0), &shift(w, h, -6.0), None, &opts)
                    .unwrap();
            for t in [0.0, 0.25, 0.5, 0.8, 1.0] {
                let c = super::super::synthesize(&ctx, t, &opts).unwrap();
                let (p, a) = synthesize_alpha(&ctx, t, &opts, &a0, &a1).unwrap();
                assert_eq!(c, p, "t = {t}");
                assert!(a.iter().all(|v| (0.0..=1.0).contains(v)));
            }
        }
    }

    #[test]
    fn alpha_moves_with_the_colour() {
        let (w, h) = (40, 24);
        let (p0, a0) = sprite(w, h, 14.0);
        let (p1, a1) = sprite(w, h, 20.0);
        let (_, truth) = sprite(w, h, 17.0);
        let opts = SynthOptions::balanced();
        let ctx =
            PairContext::new(&p0, &p1, &shift(w, h, 6.0), &shift(w, h, -6.0), None, &opts).unwrap();
        let (_, a) = synthesize_alpha(&ctx, 0.5, &opts, &a0, &a1).unwrap();
        let err = (&a - &truth).mapv(f32::abs).mean().unwrap();
        let blend = ((&a0 + &a1) * 0.5 - &truth).mapv(f32::abs).mean().unwrap();
        assert!(
            err < 0.02 && err < blend / 3.0,
            "alpha error {err}, blend {blend}"
        );
    }

    #[test]
    fn bad_alpha_is_an_error() {
        let (w, h) = (12, 8);
        let (p0, a0) = sprite(w, h, 4.0);
        let opts = SynthOptions::balanced();
        let ctx =
            PairContext::new(&p0, &p0, &shift(w, h, 0.0), &shift(w, h, 0.0), None, &opts).unwrap();
        let small = GrayF32::zeros((h, w - 1));
        assert!(synthesize_alpha(&ctx, 0.5, &opts, &small, &a0).is_err());
        let mut nan = a0.clone();
        nan[[1, 1]] = f32::NAN;
        assert!(synthesize_alpha(&ctx, 0.5, &opts, &a0, &nan).is_err());
        assert!(synthesize_alpha(&ctx, 1.5, &opts, &a0, &a0).is_err());
    }
}
