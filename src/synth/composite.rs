//! Warping both keyframes to t and compositing them (issue items 2, 3, 5).
//!
//! Each output pixel x gets two candidates, W0 = I0(x + F_t0(x)) and W1 = I1(x + F_t1(x)), each
//! with a confidence c_i = splat coverage x fb consistency x motion-boundary confidence (0 when
//! the sample falls outside the frame). With a_0 = (1 - t) c_0 and a_1 = t c_1 the weight of W0 is
//! a_0^p / (a_0^p + a_1^p): p = 1 where the candidates agree (a (1 - t, t) blend by confidence) and
//! grows to `select_power` where they disagree, or where the motion is strong (eq. 21) and one
//! side is occluded, so disagreeing texture is chosen, not averaged. The weight map is then
//! box-smoothed so a selection is spatially coherent.

use super::{Kernel, SynthOptions};

/// Per-pixel inputs of the compositor at one t (all slices of length w*h).
pub(crate) struct TimeFlows<'a> {
    pub ft0: &'a [[f32; 2]],
    pub ft1: &'a [[f32; 2]],
    pub c0: &'a [f32],
    pub c1: &'a [f32],
    /// Magnitude of the pair's motion at x (px), for M_high_motion (eq. 21).
    pub vmag: &'a [f32],
    /// Optional stroke-target bonus in [-1, 1]: > 0 favours W0, < 0 favours W1.
    pub target_bias: Option<&'a [f32]>,
}

#[inline]
fn smoothstep(x: f32, lo: f32, hi: f32) -> f32 {
    let s = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// Warps and composites; returns the interleaved RGB result (w*h*3).
#[allow(clippy::too_many_arguments)]
pub(crate) fn composite(
    i0: &[f32],
    i1: &[f32],
    w: usize,
    h: usize,
    t: f32,
    tf: &TimeFlows<'_>,
    opts: &SynthOptions,
    select: bool,
) -> Vec<f32> {
    use rayon::prelude::*;
    let n = w * h;
    let kernel = opts.kernel;
    let a = opts.bicubic_a;
    // Pass 1: the two candidates.
    let mut w0 = vec![0f32; n * 3];
    let mut w1 = vec![0f32; n * 3];
    w0.par_chunks_mut(w * 3)
        .zip(w1.par_chunks_mut(w * 3))
        .enumerate()
        .for_each(|(y, (r0, r1))| {
            for x in 0..w {
                let i = y * w + x;
                let (fx, fy) = (x as f32, y as f32);
                let p0 = sample(i0, w, h, fx + tf.ft0[i][0], fy + tf.ft0[i][1], kernel, a);
                let p1 = sample(i1, w, h, fx + tf.ft1[i][0], fy + tf.ft1[i][1], kernel, a);
                r0[x * 3..x * 3 + 3].copy_from_slice(&p0);
                r1[x * 3..x * 3 + 3].copy_from_slice(&p1);
            }
        });
    // Pass 2: the weight of W0 per pixel.
    let pmax = opts.select_power.round().clamp(1.0, 16.0) as i32;
    let mut wt = vec![0f32; n];
    wt.par_chunks_mut(w).enumerate().for_each(|(y, rw)| {
        for x in 0..w {
            let i = y * w + x;
            let inside0 = inside(x, y, tf.ft0[i], w, h);
            let inside1 = inside(x, y, tf.ft1[i], w, h);
            let c0 = if inside0 { tf.c0[i] } else { 0.0 };
            let c1 = if inside1 { tf.c1[i] } else { 0.0 };
            let mut a0 = (1.0 - t) * (c0 + 1e-4);
            let mut a1 = t * (c1 + 1e-4);
            rw[x] = if select {
                // Disagreement: largest channel difference of the candidates (the weight is
                // box-smoothed below, which keeps the selection spatially coherent).
                let (q0, q1) = (&w0[i * 3..i * 3 + 3], &w1[i * 3..i * 3 + 3]);
                let d = (q0[0] - q1[0])
                    .abs()
                    .max((q0[1] - q1[1]).abs())
                    .max((q0[2] - q1[2]).abs());
                let mut s = smoothstep(d, opts.agree_lo, opts.agree_hi);
                let occ = 1.0 - c0.min(c1);
                if occ > 1e-3 && s < 1.0 {
                    // M_high_motion (eq. 21) of the motion at x.
                    let m = 1.0 / (1.0 + (-opts.motion_k * (tf.vmag[i] - opts.motion_tau)).exp());
                    s = s.max(m * occ);
                }
                if let Some(b) = tf.target_bias {
                    let k = (opts.target_gain * b[i]).exp();
                    a0 *= k;
                    a1 /= k;
                }
                // Soft: a0 / (a0 + a1); hard: a0^p / (a0^p + a1^p); mixed by s.
                let r = (a0 / a1).clamp(1e-8, 1e8);
                let rp = r.powi(pmax);
                (1.0 - s) * (r / (1.0 + r)) + s * (rp / (1.0 + rp))
            } else {
                a0 / (a0 + a1)
            };
        }
    });
    // Pass 3: output, the weight optionally box-smoothed (radius `select_smooth`, separable) so
    // that a selection switches between candidates over a few pixels instead of one.
    let r = if select { opts.select_smooth } else { 0 };
    if r > 0 {
        let mut tmp = vec![0f32; n];
        tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let src = &wt[y * w..y * w + w];
            for (x, o) in row.iter_mut().enumerate() {
                let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1));
                *o = src[x0..=x1].iter().sum::<f32>() / (x1 - x0 + 1) as f32;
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
    }
    let mut out = vec![0f32; n * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, ro)| {
        for x in 0..w {
            let i = y * w + x;
            let wt0 = wt[i];
            let q0 = &w0[i * 3..i * 3 + 3];
            let q1 = &w1[i * 3..i * 3 + 3];
            for c in 0..3 {
                ro[x * 3 + c] = wt0 * q0[c] + (1.0 - wt0) * q1[c];
            }
        }
    });
    out
}

#[inline]
fn inside(x: usize, y: usize, f: [f32; 2], w: usize, h: usize) -> bool {
    let sx = x as f32 + f[0];
    let sy = y as f32 + f[1];
    sx >= -0.5 && sy >= -0.5 && sx <= w as f32 - 0.5 && sy <= h as f32 - 0.5
}

#[inline]
fn sample(img: &[f32], w: usize, h: usize, x: f32, y: f32, k: Kernel, a: f32) -> [f32; 3] {
    super::warp::sample_rgb(img, w, h, x, y, k, a)
}
