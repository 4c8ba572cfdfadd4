//! Warping both keyframes to t and compositing them.
//!
//! Each output pixel x gets two candidates, W0 = I0(x + F_t0(x)) and W1 = I1(x + F_t1(x)), each
//! with a confidence c_i = splat coverage x fb consistency x motion-boundary confidence (0 when
//! the sample falls outside the frame). With a_0 = (1 - t) c_0 and a_1 = t c_1 the weight of W0 is
//! a_0^p / (a_0^p + a_1^p): p = 1 where the candidates agree (a (1 - t, t) blend by confidence) and
//! grows to `select_power` where they disagree, or where the motion is strong (eq. 21) and one
//! side is occluded, so disagreeing texture is chosen, not averaged; both selections are gated by
//! the support contrast c_hi - c_lo (a selection needs one candidate to be better supported). The
//! weight map is then
//! box-smoothed so a selection is spatially coherent.

use super::splat::Splat;
use super::SynthOptions;

/// Per-pixel inputs of the compositor at one t (all slices of length w*h).
pub(crate) struct TimeFlows<'a> {
    pub ft0: &'a [[f32; 2]],
    pub ft1: &'a [[f32; 2]],
    /// Splat of each keyframe at t (coverage, fb-consistency confidence).
    pub s0: &'a Splat,
    pub s1: &'a Splat,
    /// Motion-boundary confidence M_edge of V01 (on I0) and V10 (on I1).
    pub medge0: &'a [f32],
    pub medge1: &'a [f32],
    /// Magnitude of the pair's motion at x (px), for M_high_motion (eq. 21).
    pub vmag: &'a [f32],
    /// Optional stroke-target bonus in [-1, 1]: > 0 favours W0, < 0 favours W1.
    pub target_bias: Option<&'a [f32]>,
}

/// The two warped candidates (padded RGB, w*h each) and the weight of W0 (w*h).
pub(crate) struct Candidates {
    pub w0: Vec<[f32; 4]>,
    pub w1: Vec<[f32; 4]>,
    pub wt: Vec<f32>,
}

#[inline]
fn smoothstep(x: f32, lo: f32, hi: f32) -> f32 {
    let s = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// Nearest-pixel sample of a scalar field, coordinates clamped to the image.
#[inline]
fn nearest(a: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let xi = (x + 0.5).clamp(0.0, (w - 1) as f32) as usize;
    let yi = (y + 0.5).clamp(0.0, (h - 1) as f32) as usize;
    a[yi * w + xi]
}

/// Warps both keyframes to t and computes the (box-smoothed) weight of W0, in one fused pass
/// over the rows (confidence, both samples, selection) plus the separable box filter.
#[allow(clippy::too_many_arguments)]
pub(crate) fn candidates(
    i0: &[[f32; 4]],
    i1: &[[f32; 4]],
    w: usize,
    h: usize,
    t: f32,
    tf: &TimeFlows<'_>,
    opts: &SynthOptions,
    select: bool,
) -> Candidates {
    use rayon::prelude::*;
    let n = w * h;
    let kernel = opts.kernel;
    let a = opts.bicubic_a;
    let ew = opts.edge_weight;
    let ow = opts.occluded_weight;
    let pmax = opts.select_power.round().clamp(1.0, 16.0) as i32;
    // Every element of these three is written below.
    let mut w0 = crate::scratch::F4.take_dirty(n);
    let mut w1 = crate::scratch::F4.take_dirty(n);
    let mut wt = crate::scratch::F1.take_dirty(n);
    let k = RowConsts {
        w,
        h,
        t,
        kernel,
        a,
        ew,
        ow,
        pmax,
        select,
    };
    w0.par_chunks_mut(w)
        .zip(w1.par_chunks_mut(w))
        .zip(wt.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((r0, r1), rw))| {
            #[cfg(target_arch = "x86_64")]
            if opts.cpu.fma() {
                // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                unsafe { candidates_row_fma(i0, i1, tf, opts, &k, y, r0, r1, rw) };
                return;
            }
            candidates_row(i0, i1, tf, opts, &k, y, r0, r1, rw)
        });
    // The weight box-smoothed (radius `select_smooth`, separable) so that a selection switches
    // between candidates over a few pixels instead of one.
    let r = if select { opts.select_smooth } else { 0 };
    if r > 0 {
        box_smooth(&mut wt, w, h, r);
    }
    Candidates { w0, w1, wt }
}

/// The per-call constants of [`candidates_row`].
struct RowConsts {
    w: usize,
    h: usize,
    t: f32,
    kernel: super::Kernel,
    a: f32,
    ew: f32,
    ow: f32,
    pmax: i32,
    select: bool,
}

/// `a^b` for b >= 0 by repeated squaring, the same sequence of products as the `powi` runtime
/// routine (so bit-identical to `a.powi(b)`), inlined.
#[inline(always)]
fn powi_sq(mut a: f32, mut b: i32) -> f32 {
    let mut r = 1.0f32;
    loop {
        if b & 1 != 0 {
            r *= a;
        }
        b /= 2;
        if b == 0 {
            break;
        }
        a *= a;
    }
    r
}

/// One output row of [`candidates`]: both samples (by `sample(image, x, y)`), the confidences
/// and the selection weight (before the box smoothing).
#[inline(always)]
fn candidates_row_with(
    sample: impl Fn(&[[f32; 4]], f32, f32) -> [f32; 4],
    tf: &TimeFlows<'_>,
    (i0, i1): (&[[f32; 4]], &[[f32; 4]]),
    opts: &SynthOptions,
    k: &RowConsts,
    y: usize,
    (r0, r1, rw): (&mut [[f32; 4]], &mut [[f32; 4]], &mut [f32]),
) {
    let RowConsts {
        w,
        h,
        t,
        kernel: _,
        a: _,
        ew,
        ow,
        pmax,
        select,
    } = *k;
    let py = y as f32;
    for x in 0..w {
        let i = y * w + x;
        let px = x as f32;
        let (f0, f1) = (tf.ft0[i], tf.ft1[i]);
        let (sx0, sy0) = (px + f0[0], py + f0[1]);
        let (sx1, sy1) = (px + f1[0], py + f1[1]);
        let q0 = sample(i0, sx0, sy0);
        let q1 = sample(i1, sx1, sy1);
        r0[x] = q0;
        r1[x] = q1;
        // Confidence: coverage x fb consistency x motion-boundary confidence, 0 when
        // the sample falls outside the frame.
        let c0 = if inside(sx0, sy0, w, h) {
            let e0 = nearest(tf.medge0, w, h, sx0, sy0);
            tf.s0.cov(i).min(1.0) * (ow + (1.0 - ow) * tf.s0.conf(i)) * (1.0 - ew + ew * e0)
        } else {
            0.0
        };
        let c1 = if inside(sx1, sy1, w, h) {
            let e1 = nearest(tf.medge1, w, h, sx1, sy1);
            tf.s1.cov(i).min(1.0) * (ow + (1.0 - ow) * tf.s1.conf(i)) * (1.0 - ew + ew * e1)
        } else {
            0.0
        };
        let mut a0 = (1.0 - t) * (c0 + 1e-4);
        let mut a1 = t * (c1 + 1e-4);
        rw[x] = if select {
            // Disagreement: largest channel difference of the candidates.
            let d = (q0[0] - q1[0])
                .abs()
                .max((q0[1] - q1[1]).abs())
                .max((q0[2] - q1[2]).abs());
            let occ = 1.0 - c0.min(c1);
            // Disagreement is grounds to select only where one candidate is better
            // supported than the other (the other has low coverage, is fb-inconsistent or on
            // a motion boundary): the gate is the contrast of the two supports,
            // c_hi - c_lo. Where both are equally well (or equally badly)
            // supported, nothing tells which is right: the difference is unpredictable
            // per-frame variation and the confidence-weighted (1 - t, t) blend is the best
            // estimate.
            // (Since the absolute form: two barely supported candidates, 0.05 against 0.01,
            // are not told apart by noise in their supports.)
            let gate = if opts.select_gated {
                (c0.max(c1) - c0.min(c1)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let mut s = gate * smoothstep(d, opts.agree_lo, opts.agree_hi);
            if occ > 1e-3 && s < 1.0 {
                // M_high_motion (eq. 21) of the motion at x: strong motion with occlusion
                // uses the visible source alone, as far as the supports say which one is
                // visible (the same gate).
                let m = 1.0 / (1.0 + (-opts.motion_k * (tf.vmag[i] - opts.motion_tau)).exp());
                s = s.max(gate * m * occ);
            }
            if let Some(b) = tf.target_bias {
                let k = (opts.target_gain * b[i]).exp();
                a0 *= k;
                a1 /= k;
            }
            // Soft: a0 / (a0 + a1); hard: a0^p / (a0^p + a1^p); mixed by s.
            let r = (a0 / a1).clamp(1e-8, 1e8);
            let rp = powi_sq(r, pmax);
            (1.0 - s) * (r / (1.0 + r)) + s * (rp / (1.0 + rp))
        } else {
            a0 / (a0 + a1)
        };
    }
}

/// The portable form of one output row: [`candidates_row_with`] and `warp::sample_rgba`.
#[allow(clippy::too_many_arguments)]
fn candidates_row(
    i0: &[[f32; 4]],
    i1: &[[f32; 4]],
    tf: &TimeFlows<'_>,
    opts: &SynthOptions,
    k: &RowConsts,
    y: usize,
    r0: &mut [[f32; 4]],
    r1: &mut [[f32; 4]],
    rw: &mut [f32],
) {
    let (w, h, kernel, a) = (k.w, k.h, k.kernel, k.a);
    candidates_row_with(
        |img: &[[f32; 4]], x: f32, y: f32| super::warp::sample_rgba(img, w, h, x, y, kernel, a),
        tf,
        (i0, i1),
        opts,
        k,
        y,
        (r0, r1, rw),
    )
}

/// [`candidates_row`] with AVX2 and FMA, in chunks of 64 pixels: first per pixel both samples
/// (bicubic by `warp::fma::bicubic_run`), the confidences and the disagreement (the same
/// scalar code as the portable row), then the selection weights eight pixels per register
/// (the same operations in the same order; only `exp` is a polynomial, `fma::exp`). Differs
/// from the portable row by rounding only: see the unit test.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn candidates_row_fma(
    i0: &[[f32; 4]],
    i1: &[[f32; 4]],
    tf: &TimeFlows<'_>,
    opts: &SynthOptions,
    k: &RowConsts,
    y: usize,
    r0: &mut [[f32; 4]],
    r1: &mut [[f32; 4]],
    rw: &mut [f32],
) {
    const CH: usize = 64;
    let RowConsts {
        w,
        h,
        kernel,
        a,
        ew,
        ow,
        ..
    } = *k;
    let kc = super::warp::fma::Cubic::new(a, w, h);
    let bicubic = kernel == super::Kernel::Bicubic;
    let py = y as f32;
    let mut x0 = 0;
    while x0 < w {
        let n = CH.min(w - x0);
        // Per-pixel inputs of the selection; the padding lanes hold harmless values.
        let mut cc = [[1f32; CH]; 2];
        let mut dd = [0f32; CH];
        let mut vm = [0f32; CH];
        let mut bb = [0f32; CH];
        // The confidences of full groups of eight at once (the same values).
        let full = n / 8 * 8;
        for g in (0..full).step_by(8) {
            let (lo, hi) = cc.split_at_mut(1);
            fma::confidences(
                tf,
                y * w + x0 + g,
                x0 + g,
                py,
                (w, h, ow, ew),
                (&mut lo[0][g..g + 8], &mut hi[0][g..g + 8]),
            );
        }
        // Both candidate rows as sample runs (eight pixels' positions and weights at once).
        for (img, ft, ro) in [(i0, tf.ft0, &mut *r0), (i1, tf.ft1, &mut *r1)] {
            let row = y * w + x0..y * w + x0 + n;
            if bicubic {
                super::warp::fma::bicubic_run(
                    img,
                    w,
                    h,
                    &kc,
                    x0,
                    py,
                    &ft[row],
                    &mut ro[x0..x0 + n],
                );
            } else {
                super::warp::fma::bilinear_run(img, w, h, x0, py, &ft[row], &mut ro[x0..x0 + n]);
            }
        }
        // The disagreement of full groups of eight at once (the same values: maxima of
        // absolute differences); the rest per pixel.
        let scalar_from = full;
        for g in (0..scalar_from).step_by(8) {
            let x = x0 + g;
            let i = y * w + x;
            // SAFETY: pixels x .. x + 8 of both rows exist (g + 8 <= full <= n).
            unsafe {
                use std::arch::x86_64::*;
                let p = crate::simd::load_aos4(r0[x..x + 8].as_ptr());
                let q = crate::simd::load_aos4(r1[x..x + 8].as_ptr());
                let ad =
                    |c: usize| _mm256_andnot_ps(_mm256_set1_ps(-0.0), _mm256_sub_ps(p[c], q[c]));
                let d = _mm256_max_ps(_mm256_max_ps(ad(0), ad(1)), ad(2));
                _mm256_storeu_ps(dd.as_mut_ptr().add(g), d);
            }
            vm[g..g + 8].copy_from_slice(&tf.vmag[i..i + 8]);
            if let Some(b) = tf.target_bias {
                bb[g..g + 8].copy_from_slice(&b[i..i + 8]);
            }
        }
        for j in scalar_from..n {
            let x = x0 + j;
            let i = y * w + x;
            let px = x as f32;
            let (f0, f1) = (tf.ft0[i], tf.ft1[i]);
            let (sx0, sy0) = (px + f0[0], py + f0[1]);
            let (sx1, sy1) = (px + f1[0], py + f1[1]);
            let (q0, q1) = (r0[x], r1[x]);
            cc[0][j] = if inside(sx0, sy0, w, h) {
                let e0 = nearest(tf.medge0, w, h, sx0, sy0);
                tf.s0.cov(i).min(1.0) * (ow + (1.0 - ow) * tf.s0.conf(i)) * (1.0 - ew + ew * e0)
            } else {
                0.0
            };
            cc[1][j] = if inside(sx1, sy1, w, h) {
                let e1 = nearest(tf.medge1, w, h, sx1, sy1);
                tf.s1.cov(i).min(1.0) * (ow + (1.0 - ow) * tf.s1.conf(i)) * (1.0 - ew + ew * e1)
            } else {
                0.0
            };
            dd[j] = (q0[0] - q1[0])
                .abs()
                .max((q0[1] - q1[1]).abs())
                .max((q0[2] - q1[2]).abs());
            vm[j] = tf.vmag[i];
            if let Some(b) = tf.target_bias {
                bb[j] = b[i];
            }
        }
        let mut out = [0f32; CH];
        for v in 0..n.div_ceil(8) {
            let o = v * 8;
            // SAFETY: every array has CH = 64 elements and o + 8 <= 64.
            unsafe {
                let ld = |p: &[f32; CH]| std::arch::x86_64::_mm256_loadu_ps(p.as_ptr().add(o));
                let r = fma::weights(
                    ld(&cc[0]),
                    ld(&cc[1]),
                    ld(&dd),
                    ld(&vm),
                    tf.target_bias.is_some().then(|| ld(&bb)),
                    opts,
                    k,
                );
                std::arch::x86_64::_mm256_storeu_ps(out.as_mut_ptr().add(o), r);
            }
        }
        rw[x0..x0 + n].copy_from_slice(&out[..n]);
        x0 += n;
    }
}

/// The selection weights of [`candidates_row_fma`], eight pixels per register.
#[cfg(target_arch = "x86_64")]
mod fma {
    use super::{RowConsts, SynthOptions};
    use std::arch::x86_64::*;

    /// The confidences c0, c1 of the eight pixels i .. i + 8 (pixel x .. x + 8 of row y at
    /// `py`): the expressions of `candidates_row_with`, operation by operation (so the same
    /// values), with the M_edge and splat lookups as gathers.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) fn confidences(
        tf: &super::TimeFlows<'_>,
        i: usize,
        x: usize,
        py: f32,
        (w, h, ow, ew): (usize, usize, f32, f32),
        (out0, out1): (&mut [f32], &mut [f32]),
    ) {
        let xs = _mm256_add_ps(
            _mm256_set1_ps(x as f32),
            _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
        );
        let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
        let (wl, hl) = (w as f32 - 0.5, h as f32 - 0.5);
        let one = _mm256_set1_ps(1.0);
        let half = _mm256_set1_ps(0.5);
        for (ft, sp, me, out) in [
            (tf.ft0, tf.s0, tf.medge0, out0),
            (tf.ft1, tf.s1, tf.medge1, out1),
        ] {
            let f = &ft[i..i + 8];
            let px = &sp.px[i..i + 8];
            let p = f.as_ptr() as *const f32;
            // SAFETY: `f` holds 16 floats, `px` 32, `out` 8; gather indices stay inside `px`
            // and (clamped) inside `me` (w h values).
            unsafe {
                let (a, b) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
                let order = |v: __m256| {
                    _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(v)))
                };
                let fx = order(_mm256_shuffle_ps::<0x88>(a, b));
                let fy = order(_mm256_shuffle_ps::<0xDD>(a, b));
                let sx = _mm256_add_ps(xs, fx);
                let sy = _mm256_add_ps(_mm256_set1_ps(py), fy);
                let inside = _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(sx, _mm256_set1_ps(-0.5)),
                        _mm256_cmp_ps::<_CMP_GE_OQ>(sy, _mm256_set1_ps(-0.5)),
                    ),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_LE_OQ>(sx, _mm256_set1_ps(wl)),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(sy, _mm256_set1_ps(hl)),
                    ),
                );
                let near = |v: __m256, m: f32| {
                    _mm256_cvttps_epi32(_mm256_min_ps(
                        _mm256_max_ps(_mm256_add_ps(v, half), _mm256_setzero_ps()),
                        _mm256_set1_ps(m),
                    ))
                };
                let idx = _mm256_add_epi32(
                    _mm256_mullo_epi32(near(sy, hm), _mm256_set1_epi32(w as i32)),
                    near(sx, wm),
                );
                let e = _mm256_i32gather_ps::<4>(me.as_ptr(), idx);
                // Lanes 2 and 3 of the eight splat pixels (four loads and a transpose: a
                // gather with constant strides costs several times that).
                let lanes = crate::simd::load_aos4(px.as_ptr());
                let (conf, cov) = (lanes[2], lanes[3]);
                let c = _mm256_mul_ps(
                    _mm256_mul_ps(
                        _mm256_min_ps(cov, one),
                        _mm256_add_ps(
                            _mm256_set1_ps(ow),
                            _mm256_mul_ps(_mm256_set1_ps(1.0 - ow), conf),
                        ),
                    ),
                    _mm256_add_ps(
                        _mm256_set1_ps(1.0 - ew),
                        _mm256_mul_ps(_mm256_set1_ps(ew), e),
                    ),
                );
                _mm256_storeu_ps(out.as_mut_ptr(), _mm256_and_ps(c, inside));
            }
        }
    }

    /// f32::clamp(v, lo, hi) on each lane (finite inputs).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn clamp(v: __m256, lo: f32, hi: f32) -> __m256 {
        _mm256_min_ps(_mm256_max_ps(v, _mm256_set1_ps(lo)), _mm256_set1_ps(hi))
    }

    /// The weight of W0 for eight pixels from their confidences c0, c1, disagreement d,
    /// motion magnitude and optional stroke-target bias: the selection of
    /// `candidates_row_with`, operation by operation.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) fn weights(
        c0: __m256,
        c1: __m256,
        d: __m256,
        vmag: __m256,
        bias: Option<__m256>,
        opts: &SynthOptions,
        k: &RowConsts,
    ) -> __m256 {
        let one = _mm256_set1_ps(1.0);
        let t = k.t;
        let mut a0 = _mm256_mul_ps(
            _mm256_set1_ps(1.0 - t),
            _mm256_add_ps(c0, _mm256_set1_ps(1e-4)),
        );
        let mut a1 = _mm256_mul_ps(_mm256_set1_ps(t), _mm256_add_ps(c1, _mm256_set1_ps(1e-4)));
        if !k.select {
            return _mm256_div_ps(a0, _mm256_add_ps(a0, a1));
        }
        let lo = _mm256_min_ps(c0, c1);
        let occ = _mm256_sub_ps(one, lo);
        let gate = if opts.select_gated {
            clamp(_mm256_sub_ps(_mm256_max_ps(c0, c1), lo), 0.0, 1.0)
        } else {
            one
        };
        // smoothstep(d, agree_lo, agree_hi)
        let ss = clamp(
            _mm256_div_ps(
                _mm256_sub_ps(d, _mm256_set1_ps(opts.agree_lo)),
                _mm256_set1_ps(opts.agree_hi - opts.agree_lo),
            ),
            0.0,
            1.0,
        );
        let ss = _mm256_mul_ps(
            _mm256_mul_ps(ss, ss),
            _mm256_sub_ps(_mm256_set1_ps(3.0), _mm256_mul_ps(_mm256_set1_ps(2.0), ss)),
        );
        let mut s = _mm256_mul_ps(gate, ss);
        // M_high_motion (eq. 21) where occ > 1e-3 and s < 1.
        let cond = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(occ, _mm256_set1_ps(1e-3)),
            _mm256_cmp_ps::<_CMP_LT_OQ>(s, one),
        );
        if _mm256_movemask_ps(cond) != 0 {
            let z = _mm256_mul_ps(
                _mm256_set1_ps(-opts.motion_k),
                _mm256_sub_ps(vmag, _mm256_set1_ps(opts.motion_tau)),
            );
            let m = _mm256_div_ps(one, _mm256_add_ps(one, crate::simd::exp256(z)));
            s = _mm256_blendv_ps(
                s,
                _mm256_max_ps(s, _mm256_mul_ps(_mm256_mul_ps(gate, m), occ)),
                cond,
            );
        }
        if let Some(b) = bias {
            let kk = crate::simd::exp256(_mm256_mul_ps(_mm256_set1_ps(opts.target_gain), b));
            a0 = _mm256_mul_ps(a0, kk);
            a1 = _mm256_div_ps(a1, kk);
        }
        let r = clamp(_mm256_div_ps(a0, a1), 1e-8, 1e8);
        // r^p by repeated squaring (the sequence of `powi_sq`).
        let (mut rp, mut base, mut b) = (one, r, k.pmax);
        loop {
            if b & 1 != 0 {
                rp = _mm256_mul_ps(rp, base);
            }
            b /= 2;
            if b == 0 {
                break;
            }
            base = _mm256_mul_ps(base, base);
        }
        let soft = _mm256_div_ps(r, _mm256_add_ps(one, r));
        let hard = _mm256_div_ps(rp, _mm256_add_ps(one, rp));
        _mm256_add_ps(
            _mm256_mul_ps(_mm256_sub_ps(one, s), soft),
            _mm256_mul_ps(s, hard),
        )
    }
}

/// Separable box mean of radius `r` (windows clipped at the borders), in place.
pub(crate) fn box_smooth(wt: &mut [f32], w: usize, h: usize, r: usize) {
    use rayon::prelude::*;
    let n = w * h;
    let mut tmp = crate::scratch::F1.take_dirty(n); // every element is written
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &wt[y * w..y * w + w];
        // Running sum along the row.
        let mut s: f32 = src[..=r.min(w - 1)].iter().sum();
        for (x, o) in row.iter_mut().enumerate() {
            let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1));
            *o = s / (x1 - x0 + 1) as f32;
            if x + r + 1 < w {
                s += src[x + r + 1];
            }
            if x >= r {
                s -= src[x - r];
            }
        }
    });
    wt.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        let k = 1.0 / (y1 - y0 + 1) as f32;
        row.fill(0.0);
        for yy in y0..=y1 {
            for (o, &v) in row.iter_mut().zip(&tmp[yy * w..yy * w + w]) {
                *o += v;
            }
        }
        row.iter_mut().for_each(|o| *o *= k);
    });
    crate::scratch::F1.give(tmp);
}

/// Plain reference of [`box_smooth`]: every window summed directly.
#[cfg(test)]
pub(crate) fn box_smooth_reference(wt: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut c) = (0f64, 0usize);
            for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                    s += wt[yy * w + xx] as f64;
                    c += 1;
                }
            }
            out[y * w + x] = (s / c as f64) as f32;
        }
    }
    out
}

#[inline]
fn inside(sx: f32, sy: f32, w: usize, h: usize) -> bool {
    sx >= -0.5 && sy >= -0.5 && sx <= w as f32 - 0.5 && sy <= h as f32 - 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_smooth_matches_reference() {
        for (w, h, r) in [(17, 9, 2), (1, 1, 2), (3, 5, 4), (40, 3, 1)] {
            let v: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 97) as f32 / 97.0)
                .collect();
            let mut fast = v.clone();
            box_smooth(&mut fast, w, h, r);
            let slow = box_smooth_reference(&v, w, h, r);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((a - b).abs() < 1e-5, "{w}x{h} r={r}: {a} vs {b}");
            }
        }
    }

    /// The vector exp against f32::exp: relative error below 1e-6 over the range the
    /// selection uses (and beyond).
    #[test]
    fn vector_exp_matches_exp() {
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::CpuLevel::detect().fma() {
            use std::arch::x86_64::*;
            for k in 0..4000 {
                let x = -80.0 + k as f32 * 0.04;
                let mut o = [0f32; 8];
                // SAFETY: AVX2 and FMA checked above.
                unsafe { _mm256_storeu_ps(o.as_mut_ptr(), crate::simd::exp256(_mm256_set1_ps(x))) };
                let e = x.exp();
                assert!(((o[0] - e) / e).abs() < 1e-6, "exp({x}) = {} vs {e}", o[0]);
            }
        }
    }

    #[test]
    fn powi_sq_is_powi() {
        for p in 1..=16 {
            for k in 0..2000 {
                let r = 1e-8f32 * 1.013f32.powi(k * 7);
                assert_eq!(powi_sq(r, p).to_bits(), r.powi(p).to_bits(), "{r}^{p}");
            }
        }
    }

    /// The AVX2 / FMA row kernel against the portable one: candidates within 1e-6, selection
    /// weights within 1e-4 (the samples differ by rounding; the disagreement's smoothstep and
    /// the a^p selection amplify that by at most ~50 here).
    #[test]
    fn candidates_row_fma_matches_portable() {
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::CpuLevel::detect().fma() {
            let (w, h) = (37, 11);
            let n = w * h;
            let f = |i: usize, m: usize| ((i * 7919 + m * 104729) % 1000) as f32 / 1000.0;
            let img0: Vec<[f32; 4]> = (0..n).map(|i| [f(i, 1), f(i, 2), f(i, 3), 0.0]).collect();
            let img1: Vec<[f32; 4]> = (0..n).map(|i| [f(i, 4), f(i, 5), f(i, 6), 0.0]).collect();
            let ft0: Vec<[f32; 2]> = (0..n)
                .map(|i| [6.0 * f(i, 7) - 3.0, 4.0 * f(i, 8) - 2.0])
                .collect();
            let ft1: Vec<[f32; 2]> = (0..n)
                .map(|i| [6.0 * f(i, 9) - 3.0, 4.0 * f(i, 10) - 2.0])
                .collect();
            let sp = |m: usize| Splat {
                px: (0..n)
                    .map(|i| [0.0, 0.0, f(i, m), 1.5 * f(i, m + 1)])
                    .collect(),
            };
            let (s0, s1) = (sp(11), sp(13));
            let me0: Vec<f32> = (0..n).map(|i| f(i, 15)).collect();
            let me1: Vec<f32> = (0..n).map(|i| f(i, 16)).collect();
            let vmag: Vec<f32> = (0..n).map(|i| 12.0 * f(i, 17)).collect();
            let bias: Vec<f32> = (0..n).map(|i| 2.0 * f(i, 18) - 1.0).collect();
            for (kernel, with_bias, select) in [
                (super::super::Kernel::Bicubic, false, true),
                (super::super::Kernel::Bicubic, true, true),
                (super::super::Kernel::Bilinear, false, true),
                (super::super::Kernel::Bicubic, false, false),
            ] {
                let tf = TimeFlows {
                    ft0: &ft0,
                    ft1: &ft1,
                    s0: &s0,
                    s1: &s1,
                    medge0: &me0,
                    medge1: &me1,
                    vmag: &vmag,
                    target_bias: with_bias.then_some(&bias[..]),
                };
                let opts = SynthOptions::default();
                let k = RowConsts {
                    w,
                    h,
                    t: 0.37,
                    kernel,
                    a: -0.5,
                    ew: opts.edge_weight,
                    ow: opts.occluded_weight,
                    pmax: 4,
                    select,
                };
                for y in 0..h {
                    let (mut a0, mut a1, mut aw) =
                        (vec![[0f32; 4]; w], vec![[0f32; 4]; w], vec![0f32; w]);
                    let (mut b0, mut b1, mut bw) = (a0.clone(), a1.clone(), aw.clone());
                    candidates_row(&img0, &img1, &tf, &opts, &k, y, &mut a0, &mut a1, &mut aw);
                    // SAFETY: AVX2 and FMA checked above.
                    unsafe {
                        candidates_row_fma(
                            &img0, &img1, &tf, &opts, &k, y, &mut b0, &mut b1, &mut bw,
                        )
                    };
                    let close = |p: &[[f32; 4]], q: &[[f32; 4]]| {
                        p.iter()
                            .flatten()
                            .zip(q.iter().flatten())
                            .all(|(a, b)| (a - b).abs() <= 1e-6)
                    };
                    assert!(close(&a0, &b0), "W0 row {y}");
                    assert!(close(&a1, &b1), "W1 row {y}");
                    for (x, (p, q)) in aw.iter().zip(&bw).enumerate() {
                        assert!((p - q).abs() <= 1e-4, "weight ({x}, {y}): {p} vs {q}");
                    }
                }
            }
        }
    }
}
