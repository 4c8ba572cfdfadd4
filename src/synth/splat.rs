//! Flow to time t by forward splatting with occlusion ordering (issue item 1).
//!
//! Every pixel p of keyframe a moves to p + s V_ab(p) at time t (s = t for I0, 1 - t for I1).
//! Its flow is splatted onto the four pixels around that point with bilinear weights, each
//! splat further weighted by z = 1 / (1 + (e(p) / depth_px)^4), e the forward-backward error: where
//! several source pixels land on one target pixel the consistent ones (visible in both
//! keyframes, so in front of one about to be covered) dominate by orders of magnitude, a soft
//! z-buffer in a single pass. The result per target pixel x is the z-weighted mean source flow,
//! the plain splat coverage (0 = visible from a at t nowhere near x) and the z-weighted mean
//! consistency of what landed there.

/// Accumulated splat of one keyframe's flow to time t: per target pixel
/// `[u, v, conf, cov]`, the z-weighted mean flow V_ab of the source pixels landing there, the
/// z-weighted mean of their fb-consistency confidence (in [0, 1]) and the plain sum of their
/// bilinear weights (the coverage; 0 = nothing landed).
pub(crate) struct Splat {
    pub px: Vec<[f32; 4]>,
}

impl Splat {
    #[inline]
    pub fn flow(&self, i: usize) -> [f32; 2] {
        let p = self.px[i];
        [p[0], p[1]]
    }
    #[inline]
    pub fn conf(&self, i: usize) -> f32 {
        self.px[i][2]
    }
    #[inline]
    pub fn cov(&self, i: usize) -> f32 {
        self.px[i][3]
    }
}

/// Largest fb error (px) that still orders splats; above it all are equally unreliable.
const DEPTH_MAX_PX: f32 = 16.0;

/// Soft occlusion confidence from the fb error: 1 well below `thr_px`, 0 well above
/// (paper II.C: occluded where the error exceeds 2 px).
#[inline]
pub(crate) fn occ_conf(err_px: f32, thr_px: f32) -> f32 {
    let r = err_px / thr_px;
    let r2 = r * r;
    1.0 / (1.0 + r2 * r2)
}

/// The t-independent part of a keyframe's splat, per source pixel: `[z u, z v, z g, z]` with
/// z = occ_conf(e, depth_px) the soft z-buffer weight and g = occ_conf(e, thr_px) the
/// consistency confidence of fb error e (computed once per pair).
pub(crate) fn source_weights(
    u: &[f32],
    v: &[f32],
    err: &[f32],
    depth_px: f32,
    thr_px: f32,
) -> Vec<[f32; 4]> {
    use rayon::prelude::*;
    let mut out = super::scratch::F4.take_dirty(u.len()); // every element is written
    out.par_iter_mut()
        .zip(u.par_iter())
        .zip(v.par_iter())
        .zip(err.par_iter())
        .for_each(|(((o, &u), &v), &e)| {
            let e = e.min(DEPTH_MAX_PX);
            let z = occ_conf(e, depth_px);
            let g = occ_conf(e, thr_px);
            *o = [z * u, z * v, z * g, z];
        });
    out
}

/// Forward-splats keyframe a's flow (u, v slices, size w x h) scaled by `s`, with the source
/// weights of [`source_weights`] (any consistent `depth_px`, `thr_px`).
pub(crate) fn splat(u: &[f32], v: &[f32], src: &[[f32; 4]], w: usize, h: usize, s: f32) -> Splat {
    let n = w * h;
    // Accumulators per target pixel: z-weighted u, v, conf, the z weight; plain coverage.
    let mut acc = super::scratch::F4.take(n);
    let mut cov = super::scratch::F1.take(n);
    super::simd::dispatch!(
        scatter,
        scatter_avx2,
        (u, v, src, w, h, s, &mut acc, &mut cov)
    );
    for (a, &c) in acc.iter_mut().zip(&cov) {
        *a = if a[3] > 0.0 {
            let r = 1.0 / a[3];
            [a[0] * r, a[1] * r, a[2] * r, c]
        } else {
            [0.0; 4]
        };
    }
    super::scratch::F1.give(cov);
    Splat { px: acc }
}

/// The scatter of [`splat`]: every source pixel's weights added onto the four target pixels
/// around p + s V(p) (accumulators `acc`, coverage `cov`, both zeroed by the caller).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scatter(
    u: &[f32],
    v: &[f32],
    src: &[[f32; 4]],
    w: usize,
    h: usize,
    s: f32,
    acc: &mut [[f32; 4]],
    cov: &mut [f32],
) {
    let (wi, hi) = (w as isize, h as isize);
    let (wf, hf) = (w as f32, h as f32);
    for y in 0..h {
        let yf = y as f32;
        for x in 0..w {
            let i = y * w + x;
            let tx = x as f32 + s * u[i];
            let ty = yf + s * v[i];
            if !(tx > -1.0 && ty > -1.0 && tx < wf && ty < hf) {
                continue;
            }
            // floor by truncation (tx, ty > -1 here; avoids a libm call on baseline x86-64)
            let x0 = (tx + 1.0) as isize - 1;
            let y0 = (ty + 1.0) as isize - 1;
            let (fx, fy) = (tx - x0 as f32, ty - y0 as f32);
            let sw = src[i];
            let inner = x0 >= 0 && y0 >= 0 && x0 + 1 < wi && y0 + 1 < hi;
            for (cx, cy, cw) in [
                (x0, y0, (1.0 - fx) * (1.0 - fy)),
                (x0 + 1, y0, fx * (1.0 - fy)),
                (x0, y0 + 1, (1.0 - fx) * fy),
                (x0 + 1, y0 + 1, fx * fy),
            ] {
                if inner || (cx >= 0 && cy >= 0 && cx < wi && cy < hi) {
                    let k = cy as usize * w + cx as usize;
                    let a = &mut acc[k];
                    for c in 0..4 {
                        a[c] += cw * sw[c];
                    }
                    cov[k] += cw;
                }
            }
        }
    }
}

super::simd::avx2_copy!(
    scatter,
    scatter_avx2,
    (
        u: &[f32],
        v: &[f32],
        src: &[[f32; 4]],
        w: usize,
        h: usize,
        s: f32,
        acc: &mut [[f32; 4]],
        cov: &mut [f32]
    )
);

/// Fills pixels with weight 0 of a field of 2-vectors by push-pull over an image pyramid
/// (weighted means downwards, holes take their parent's value upwards).
pub(crate) fn push_pull_fill(val: &mut [[f32; 2]], wgt: &[f32], w: usize, h: usize) {
    if w == 0 || h == 0 || wgt.iter().all(|&x| x > 0.0) {
        return;
    }
    if wgt.iter().all(|&x| x <= 0.0) {
        val.iter_mut().for_each(|p| *p = [0.0; 2]);
        return;
    }
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut cval = vec![[0f32; 2]; cw * ch];
    let mut cwgt = vec![0f32; cw * ch];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if wgt[i] > 0.0 {
                let c = (y / 2) * cw + x / 2;
                let ww = wgt[i].min(1.0);
                cval[c][0] += ww * val[i][0];
                cval[c][1] += ww * val[i][1];
                cwgt[c] += ww;
            }
        }
    }
    for (v, &ww) in cval.iter_mut().zip(cwgt.iter()) {
        if ww > 0.0 {
            v[0] /= ww;
            v[1] /= ww;
        }
    }
    if (cw, ch) != (w, h) {
        push_pull_fill(&mut cval, &cwgt, cw, ch);
    }
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if wgt[i] <= 0.0 {
                val[i] = cval[(y / 2) * cw + x / 2];
            }
        }
    }
}

/// 3x3 mean of a field of 2-vectors weighted by the splat coverage of `wgt` (clamped to [0.05, 1] so that every pixel
/// counts a little) over the neighbours whose vector lies within 1 px of the centre's (so motion
/// boundaries stay sharp), rows in parallel.
pub(crate) fn smooth3(val: &[[f32; 2]], wgt: &Splat, w: usize, h: usize) -> Vec<[f32; 2]> {
    use rayon::prelude::*;
    let mut out = vec![[0f32; 2]; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for (x, o) in row.iter_mut().enumerate() {
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (mut su, mut sv, mut sw) = (0f32, 0f32, 0f32);
            let f = val[y * w + x];
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    let k = yy * w + xx;
                    let (du, dv) = (val[k][0] - f[0], val[k][1] - f[1]);
                    if du * du + dv * dv > 1.0 {
                        continue; // another motion: keep motion boundaries sharp
                    }
                    let c = wgt.cov(k).clamp(0.05, 1.0);
                    su += c * val[k][0];
                    sv += c * val[k][1];
                    sw += c;
                }
            }
            *o = [su / sw, sv / sw];
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 copy of the scatter gives bit-identical accumulators.
    #[test]
    fn scatter_avx2_matches_portable() {
        #[cfg(target_arch = "x86_64")]
        if crate::synth::simd::use_avx2() {
            let (w, h) = (41, 23);
            let n = w * h;
            let f = |i: usize, m: usize| ((i * 7919 + m * 104729) % 1000) as f32 / 1000.0;
            let u: Vec<f32> = (0..n).map(|i| 8.0 * f(i, 1) - 4.0).collect();
            let v: Vec<f32> = (0..n).map(|i| 6.0 * f(i, 2) - 3.0).collect();
            let e: Vec<f32> = (0..n).map(|i| 5.0 * f(i, 3)).collect();
            let src = source_weights(&u, &v, &e, 0.5, 2.0);
            let (mut a, mut ca) = (vec![[0f32; 4]; n], vec![0f32; n]);
            let (mut b, mut cb) = (a.clone(), ca.clone());
            scatter(&u, &v, &src, w, h, 0.6, &mut a, &mut ca);
            // SAFETY: AVX2 checked above.
            unsafe { scatter_avx2(&u, &v, &src, w, h, 0.6, &mut b, &mut cb) };
            assert_eq!(a, b);
            assert_eq!(ca, cb);
        }
    }
}
