//! Flow to time t by forward splatting with occlusion ordering (issue item 1).
//!
//! Every pixel p of keyframe a moves to p + s V_ab(p) at time t (s = t for I0, 1 - t for I1).
//! Its flow is splatted onto the four pixels around that point with bilinear weights; where
//! several source pixels land on one target pixel, only those whose forward-backward error is
//! within a tolerance of the smallest one there count (a z-buffer whose depth is the fb error: a
//! point visible in both keyframes lies in front of one about to be covered). The result per
//! target pixel x is the mean source flow, the splat coverage (0 = visible from a at t nowhere
//! near x) and the mean consistency of the winners.

/// Accumulated splat of one keyframe's flow to time t.
pub(crate) struct Splat {
    /// Mean flow V_ab of the source pixels landing on each target pixel (u, v interleaved).
    pub flow: Vec<[f32; 2]>,
    /// Sum of bilinear weights of the winning source pixels.
    pub cov: Vec<f32>,
    /// Weighted mean of the winners' fb-consistency confidence (in [0, 1]).
    pub conf: Vec<f32>,
}

/// Depth quantization of the fb error (keys per pixel of error).
const KEY_SCALE: f32 = 32.0;
/// Largest fb error that still orders splats; above it all are equally unreliable.
const KEY_MAX_PX: f32 = 16.0;

/// Soft occlusion confidence from the fb error: 1 well below `thr_px`, 0 well above
/// (paper II.C: occluded where the error exceeds 2 px).
#[inline]
pub(crate) fn occ_conf(err_px: f32, thr_px: f32) -> f32 {
    let r = err_px / thr_px;
    let r2 = r * r;
    1.0 / (1.0 + r2 * r2)
}

/// Forward-splats `flow` (u, v slices of keyframe a, size w x h) scaled by `s`.
/// `err` is the fb error of a; `tol_px` the depth tolerance; `thr_px` the occlusion threshold.
#[allow(clippy::too_many_arguments)]
pub(crate) fn splat(
    u: &[f32],
    v: &[f32],
    err: &[f32],
    w: usize,
    h: usize,
    s: f32,
    tol_px: f32,
    thr_px: f32,
) -> Splat {
    let n = w * h;
    let mut zbuf = vec![u32::MAX; n];
    let key = |e: f32| (e.clamp(0.0, KEY_MAX_PX) * KEY_SCALE) as u32;
    let tol = (tol_px * KEY_SCALE) as u32;
    // Visits the (up to) four target pixels of source pixel i with their bilinear weights.
    let cells = |i: usize| -> ([usize; 4], [f32; 4]) {
        let (x, y) = ((i % w) as f32, (i / w) as f32);
        let tx = x + s * u[i];
        let ty = y + s * v[i];
        let mut idx = [usize::MAX; 4];
        let mut wt = [0f32; 4];
        if !(tx > -1.0 && ty > -1.0 && tx < w as f32 && ty < h as f32) {
            return (idx, wt);
        }
        let x0 = tx.floor();
        let y0 = ty.floor();
        let (fx, fy) = (tx - x0, ty - y0);
        let (x0, y0) = (x0 as isize, y0 as isize);
        let cand = [
            (x0, y0, (1.0 - fx) * (1.0 - fy)),
            (x0 + 1, y0, fx * (1.0 - fy)),
            (x0, y0 + 1, (1.0 - fx) * fy),
            (x0 + 1, y0 + 1, fx * fy),
        ];
        for (k, &(cx, cy, cw)) in cand.iter().enumerate() {
            if cx >= 0 && cy >= 0 && (cx as usize) < w && (cy as usize) < h && cw > 0.0 {
                idx[k] = cy as usize * w + cx as usize;
                wt[k] = cw;
            }
        }
        (idx, wt)
    };
    for i in 0..n {
        let k = key(err[i]);
        let (idx, _) = cells(i);
        for &c in idx.iter().filter(|&&c| c != usize::MAX) {
            if k < zbuf[c] {
                zbuf[c] = k;
            }
        }
    }
    let mut flow = vec![[0f32; 2]; n];
    let mut cov = vec![0f32; n];
    let mut conf = vec![0f32; n];
    for i in 0..n {
        let k = key(err[i]);
        let g = occ_conf(err[i], thr_px);
        let (idx, wt) = cells(i);
        for (&c, &cw) in idx.iter().zip(wt.iter()) {
            if c != usize::MAX && k <= zbuf[c].saturating_add(tol) {
                flow[c][0] += cw * u[i];
                flow[c][1] += cw * v[i];
                cov[c] += cw;
                conf[c] += cw * g;
            }
        }
    }
    for ((f, &c), g) in flow.iter_mut().zip(cov.iter()).zip(conf.iter_mut()) {
        if c > 0.0 {
            f[0] /= c;
            f[1] /= c;
            *g /= c;
        }
    }
    Splat { flow, cov, conf }
}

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
