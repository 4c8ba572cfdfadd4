//! Alpha through the synthesis: RGBA in-betweens from premultiplied keyframes.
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
//! [`antialias_alpha`] is the post step of eq. 23-24 with the colour's weights carried to the
//! alpha. Un-premultiplying (P / A) is the caller's ([`crate::frame::unpremultiply`]), after
//! post-processing. No new paper equation: the alpha is one more channel of the same warp.

use super::{max_filter, rigid_value, time_candidates, PairContext, SynthOptions, TimeCandidates};
use super::{warp::sample_rgba, TimeInputs, RIGID_RADIUS};
use crate::error::{Error, Result};
use crate::frame::{GrayF32, RgbF32};
use ndarray::{Array2, Array3};
use rayon::prelude::*;

fn check_alpha(name: &str, a: &GrayF32, w: usize, h: usize) -> Result<()> {
    if a.dim() != (h, w) {
        return Err(Error::mismatch(
            "synthesis",
            format!(
                "alpha {name} is {}x{}, expected {w}x{h} like the keyframes",
                a.ncols(),
                a.nrows()
            ),
        ));
    }
    if let Some(i) = a.iter().position(|v| !v.is_finite()) {
        return Err(Error::format(
            "synthesis",
            format!(
                "alpha {name} has a non-finite value at x={}, y={}",
                i % w,
                i / w
            ),
        ));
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
        return Err(Error::out_of_range("t", t, 0, 1));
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
    let TimeCandidates {
        inputs: TimeInputs { ft0, ft1, vmag, .. },
        cand,
        fail,
        rigid,
        release,
    } = time_candidates(ctx, t, opts);
    let (i0, i1) = (ctx.img0(), ctx.img1());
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

/// Edge-directed anti-aliasing (paper eq. 23-24, as [`crate::post::antialias`]) of an RGBA
/// in-between: the direction, the neighbourhood length and every sample weight come from the
/// premultiplied colour exactly as for an RGB frame, and the same weighted mean is taken of the
/// colour and of the alpha, so P / A at an edge stays the colour of the sprite (anti-aliasing
/// the two separately, each by its own edges, darkens partly transparent edge pixels by about 3%
/// on the `users_alpha` sprite). The colour is [`crate::post::antialias`]'s (bit-identical to
/// its portable form; its AVX2 form differs by the polynomial `exp` of the weights, below
/// 2e-6).
pub fn antialias_alpha(
    img: &RgbF32,
    alpha: &GrayF32,
    opts: &crate::post::PostOptions,
) -> Result<(RgbF32, GrayF32)> {
    opts.validate()?;
    let (h, w, c) = img.dim();
    if c != 3 || w == 0 || h == 0 {
        return Err(Error::mismatch(
            "anti-aliasing",
            format!("image is {w}x{h}x{c}, expected a non-empty RGB image"),
        ));
    }
    check_alpha("to anti-alias", alpha, w, h)?;
    let std = img.as_standard_layout();
    let src = std.as_slice().expect("standard layout");
    let astd = alpha.as_standard_layout();
    let asrc = astd.as_slice().expect("standard layout");
    let lum = |p: &[f32]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
    let y: Vec<f32> = src.par_chunks_exact(3).map(lum).collect();
    let mut out = src.to_vec();
    let mut aout = asrc.to_vec();
    let inv_s = 1.0 / (2.0 * opts.sigma_s * opts.sigma_s);
    let inv_c = 1.0 / (2.0 * opts.sigma_c * opts.sigma_c);
    let half_len = |m: f32| -> usize {
        if m <= opts.aa_threshold {
            return 0;
        }
        let s = ((m - opts.aa_threshold) / (1.0 - opts.aa_threshold).max(1e-6)).clamp(0.0, 1.0);
        1 + ((opts.aa_max_len - 1) as f32 * s).round() as usize
    };
    // Bilinear sample of the colour (3 lanes) and the alpha at (x, y), borders clamped.
    let sample = |x: f32, yy: f32| -> ([f32; 3], f32) {
        let x = x.clamp(0.0, (w - 1) as f32);
        let yy = yy.clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (x as usize, yy as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (x - x0 as f32, yy - y0 as f32);
        let mut o = [0f32; 3];
        for (c, oc) in o.iter_mut().enumerate() {
            let a = src[(y0 * w + x0) * 3 + c] * (1.0 - fx) + src[(y0 * w + x1) * 3 + c] * fx;
            let b = src[(y1 * w + x0) * 3 + c] * (1.0 - fx) + src[(y1 * w + x1) * 3 + c] * fx;
            *oc = a * (1.0 - fy) + b * fy;
        }
        let a = asrc[y0 * w + x0] * (1.0 - fx) + asrc[y0 * w + x1] * fx;
        let b = asrc[y1 * w + x0] * (1.0 - fx) + asrc[y1 * w + x1] * fx;
        (o, a * (1.0 - fy) + b * fy)
    };
    out.par_chunks_mut(w * 3)
        .zip(aout.par_chunks_mut(w))
        .enumerate()
        .for_each(|(r, (row, arow))| {
            let (rm, rp) = (r.saturating_sub(1), (r + 1).min(h - 1));
            for x in 0..w {
                let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let p = |yy: usize, xx: usize| y[yy * w + xx];
                let gx = (p(rm, xp) + 2.0 * p(r, xp) + p(rp, xp))
                    - (p(rm, xm) + 2.0 * p(r, xm) + p(rp, xm));
                let gy = (p(rp, xm) + 2.0 * p(rp, x) + p(rp, xp))
                    - (p(rm, xm) + 2.0 * p(rm, x) + p(rm, xp));
                let m = 0.25 * (gx * gx + gy * gy).sqrt();
                let l = half_len(m);
                if l == 0 {
                    continue;
                }
                let (nx, ny) = (gx / (4.0 * m), gy / (4.0 * m));
                let c0 = &src[(r * w + x) * 3..(r * w + x) * 3 + 3];
                let mut acc = [c0[0], c0[1], c0[2]];
                let mut aacc = asrc[r * w + x];
                let mut wsum = 1.0;
                for k in 1..=l as i32 {
                    for sgn in [-1.0f32, 1.0] {
                        let d = sgn * k as f32;
                        let (q, qa) = sample(x as f32 + d * nx, r as f32 + d * ny);
                        let dc = (q[0] - c0[0]).powi(2)
                            + (q[1] - c0[1]).powi(2)
                            + (q[2] - c0[2]).powi(2);
                        let wt = (-(d * d) * inv_s - dc * inv_c).exp();
                        acc[0] += wt * q[0];
                        acc[1] += wt * q[1];
                        acc[2] += wt * q[2];
                        aacc += wt * qa;
                        wsum += wt;
                    }
                }
                for c in 0..3 {
                    row[x * 3 + c] = acc[c] / wsum;
                }
                arow[x] = aacc / wsum;
            }
        });
    Ok((
        Array3::from_shape_vec((h, w, 3), out).expect("shape"),
        Array2::from_shape_vec((h, w), aout).expect("shape"),
    ))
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

    #[test]
    fn antialias_alpha_matches_post_and_carries_the_weights_to_the_alpha() {
        let (w, h) = (40, 24);
        let (p, a) = sprite(w, h, 17.0);
        let opts = crate::post::PostOptions::default();
        let (c, aa) = antialias_alpha(&p, &a, &opts).unwrap();
        // The colour: the same filter (the RGB one's AVX2 form differs by its polynomial exp
        // only, within 2e-6; flat pixels untouched in both).
        let rgb = crate::post::antialias(&p, &opts).unwrap();
        for ((q, r), s) in c.iter().zip(rgb.iter()).zip(p.iter()) {
            assert!((q - r).abs() <= 2e-6, "{q} vs {r}");
            assert_eq!(q == s, r == s);
        }
        // An alpha equal to the colour's first channel gets exactly that channel's result.
        let a0 = p.index_axis(ndarray::Axis(2), 0).to_owned();
        let (c2, aa2) = antialias_alpha(&p, &a0, &opts).unwrap();
        assert_eq!(aa2, c2.index_axis(ndarray::Axis(2), 0).to_owned());
        // Straight colour = P / A is preserved where the colour is flat: a flat colour times
        // an edge alpha stays that flat colour after un-premultiplying.
        let flat = Array3::from_shape_fn((h, w, 3), |(y, x, c)| [0.8, 0.5, 0.3][c] * a[[y, x]]);
        let (pf, af) = antialias_alpha(&flat, &a, &opts).unwrap();
        for ((y, x), &av) in af.indexed_iter() {
            if av > 0.05 {
                let r = pf[[y, x, 0]] / av;
                assert!((r - 0.8).abs() < 1e-4, "({x}, {y}): {r}");
            }
        }
        assert!(aa.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!(antialias_alpha(&p, &GrayF32::zeros((h, w + 1)), &opts).is_err());
    }
}
