//! Flow to time t by forward splatting with occlusion ordering.
//!
//! Every pixel p of keyframe a moves to p + s V_ab(p) at time t (s = t for I0, 1 - t for I1).
//! Its flow is splatted onto the four pixels around that point with bilinear weights, each
//! splat further weighted by z = 1 / (1 + (e(p) / depth_px)^4), e the forward-backward error: where
//! several source pixels land on one target pixel the consistent ones (visible in both
//! keyframes, so in front of one about to be covered) dominate by orders of magnitude, a soft
//! z-buffer in a single pass. The result per target pixel x is the z-weighted mean source flow,
//! the plain splat coverage (0 = visible from a at t nowhere near x) and the z-weighted mean
//! consistency of what landed there.

use crate::cpu::CpuLevel;

/// Accumulated splat of one keyframe's flow to time t: per target pixel
/// `[u, v, conf, cov]`, the z-weighted mean flow V_ab of the source pixels landing there, the
/// z-weighted mean of their fb-consistency confidence (in [0, 1]) and the plain sum of their
/// bilinear weights (the coverage; 0 = nothing landed).
pub(crate) struct Splat {
    pub px: Vec<[f32; 4]>,
}

impl Splat {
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
    let mut out = crate::scratch::F4.take_dirty(u.len()); // every element is written
    out.par_iter_mut()
        .zip(u.par_iter())
        .zip(v.par_iter())
        .zip(err.par_iter())
        .for_each(|(((o, &u), &v), &e)| *o = source_weight(u, v, e, depth_px, thr_px));
    out
}

/// One source pixel of [`source_weights`]: flow (u, v), fb error e.
#[inline(always)]
pub(crate) fn source_weight(u: f32, v: f32, e: f32, depth_px: f32, thr_px: f32) -> [f32; 4] {
    let e = e.min(DEPTH_MAX_PX);
    let z = occ_conf(e, depth_px);
    let g = occ_conf(e, thr_px);
    [z * u, z * v, z * g, z]
}

/// The raw sums of a splat before normalization: per target pixel `[sum z u, sum z v,
/// sum z g, sum z]` and the plain coverage sum (see [`splat`]).
pub(crate) struct RawSplat {
    pub acc: Vec<[f32; 4]>,
    pub cov: Vec<f32>,
}

impl RawSplat {
    /// The normalized splat pixel `[u, v, conf, cov]` of target `i` (zeros where nothing
    /// landed).
    #[inline(always)]
    pub fn normalized(&self, i: usize) -> [f32; 4] {
        let a = self.acc[i];
        if a[3] > 0.0 {
            let r = 1.0 / a[3];
            [a[0] * r, a[1] * r, a[2] * r, self.cov[i]]
        } else {
            [0.0; 4]
        }
    }
}

/// One row of the flows-at-t pass: both splats normalized (written to `sp0`, `sp1`), the
/// backward flows at t to each keyframe (`ft0`, `ft1`; own splat first, the other's only where
/// the own one is nearly empty), the hole weight `wt` (0 = nothing landed: push-pull fills it)
/// and the motion magnitude at x (`vmag`). All slices hold the row's `w` pixels.
pub(crate) struct FlowsRow<'a> {
    pub ft0: &'a mut [[f32; 2]],
    pub ft1: &'a mut [[f32; 2]],
    pub wt: &'a mut [f32],
    pub vmag: &'a mut [f32],
    pub sp0: &'a mut [[f32; 4]],
    pub sp1: &'a mut [[f32; 4]],
}

/// Row `y` of the flows at `t` from the raw splats of I0 (scaled by t) and I1 (by 1 - t):
/// [`flows_at_t_pixels`] for the whole row, or its AVX2 form (eight pixels at once, the same
/// operations in the same order, so bit-identical: unit test).
pub(crate) fn flows_at_t_row(
    raw: (&RawSplat, &RawSplat),
    t: f32,
    y: usize,
    out: FlowsRow<'_>,
    cpu: CpuLevel,
) {
    let w = out.wt.len();
    let mut out = out;
    #[cfg(target_arch = "x86_64")]
    if cpu.fma() {
        // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
        unsafe { flows_at_t_row_fma(raw, t, y, &mut out) };
        return;
    }
    flows_at_t_pixels(raw, t, y * w, 0..w, &mut out);
}

/// Pixels `xs` of a row starting at pixel index `base` (the portable form of
/// [`flows_at_t_row`]).
#[inline(always)]
fn flows_at_t_pixels(
    (raw0, raw1): (&RawSplat, &RawSplat),
    t: f32,
    base: usize,
    xs: std::ops::Range<usize>,
    o: &mut FlowsRow<'_>,
) {
    for x in xs {
        let i = base + x;
        let (p0, p1) = (raw0.normalized(i), raw1.normalized(i));
        (o.sp0[x], o.sp1[x]) = (p0, p1);
        let (c0, c1) = (p0[3].min(1.0), p1[3].min(1.0));
        if c0 + c1 <= 0.0 {
            // A hole: filled by push-pull (weight 0), no motion.
            o.ft0[x] = [0.0; 2];
            o.ft1[x] = [0.0; 2];
            o.wt[x] = 0.0;
            o.vmag[x] = 0.0;
            continue;
        }
        let (f0, f1) = ([p0[0], p0[1]], [p1[0], p1[1]]);
        // Own splat first; the other's counts only where the own one is (nearly) empty.
        let (a, b) = (c0, 0.01 * c1);
        let k = 1.0 / (a + b);
        o.ft0[x] = [
            (a * -t * f0[0] + b * t * f1[0]) * k,
            (a * -t * f0[1] + b * t * f1[1]) * k,
        ];
        let (a1, b1) = (c1, 0.01 * c0);
        let k1 = 1.0 / (a1 + b1);
        o.ft1[x] = [
            (a1 * -(1.0 - t) * f1[0] + b1 * (1.0 - t) * f0[0]) * k1,
            (a1 * -(1.0 - t) * f1[1] + b1 * (1.0 - t) * f0[1]) * k1,
        ];
        o.wt[x] = 1.0;
        let f = if c0 >= c1 { f0 } else { f1 };
        o.vmag[x] = (f[0] * f[0] + f[1] * f[1]).sqrt();
    }
}

/// [`flows_at_t_pixels`] with AVX2, eight pixels per register: the four-lane pixels are
/// transposed to one register per lane, every expression evaluated in the scalar order
/// (multiplies and adds, no fused forms; divisions and square roots are exact in both), holes
/// masked, and transposed back; the row's last `w % 8` pixels take the scalar form.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn flows_at_t_row_fma(
    (raw0, raw1): (&RawSplat, &RawSplat),
    t: f32,
    y: usize,
    o: &mut FlowsRow<'_>,
) {
    use std::arch::x86_64::*;
    let w = o.wt.len();
    let base = y * w;
    let full = w / 8 * 8;
    let (one, zero) = (_mm256_set1_ps(1.0), _mm256_setzero_ps());
    let c01 = _mm256_set1_ps(0.01);
    let (mt, tt) = (_mm256_set1_ps(-t), _mm256_set1_ps(t));
    let (mu, uu) = (_mm256_set1_ps(-(1.0 - t)), _mm256_set1_ps(1.0 - t));
    let mut x = 0;
    while x < full {
        let i = base + x;
        // SAFETY: pixels i .. i + 8 of the raw splats and x .. x + 8 of the row slices exist
        // (x + 8 <= full <= w; the splats hold the whole frame).
        unsafe {
            let norm = |raw: &RawSplat| {
                let [ax, ay, az, aw] = crate::simd::load_aos4(raw.acc.as_ptr().add(i));
                let cov = _mm256_loadu_ps(raw.cov.as_ptr().add(i));
                let valid = _mm256_cmp_ps::<_CMP_GT_OQ>(aw, zero);
                let r = _mm256_div_ps(one, aw);
                let m = |v: __m256| _mm256_and_ps(v, valid);
                [
                    m(_mm256_mul_ps(ax, r)),
                    m(_mm256_mul_ps(ay, r)),
                    m(_mm256_mul_ps(az, r)),
                    m(cov),
                ]
            };
            let p0 = norm(raw0);
            let p1 = norm(raw1);
            crate::simd::store_aos4(o.sp0.as_mut_ptr().add(x), p0);
            crate::simd::store_aos4(o.sp1.as_mut_ptr().add(x), p1);
            let (c0, c1) = (_mm256_min_ps(p0[3], one), _mm256_min_ps(p1[3], one));
            let filled = _mm256_cmp_ps::<_CMP_NLE_UQ>(_mm256_add_ps(c0, c1), zero);
            let keep = |v: __m256| _mm256_and_ps(v, filled);
            let (a, b) = (c0, _mm256_mul_ps(c01, c1));
            let k = _mm256_div_ps(one, _mm256_add_ps(a, b));
            let am = _mm256_mul_ps(a, mt);
            let bt = _mm256_mul_ps(b, tt);
            let f0x = keep(_mm256_mul_ps(
                _mm256_add_ps(_mm256_mul_ps(am, p0[0]), _mm256_mul_ps(bt, p1[0])),
                k,
            ));
            let f0y = keep(_mm256_mul_ps(
                _mm256_add_ps(_mm256_mul_ps(am, p0[1]), _mm256_mul_ps(bt, p1[1])),
                k,
            ));
            crate::simd::store_aos2(o.ft0.as_mut_ptr().add(x), f0x, f0y);
            let (a1, b1) = (c1, _mm256_mul_ps(c01, c0));
            let k1 = _mm256_div_ps(one, _mm256_add_ps(a1, b1));
            let am1 = _mm256_mul_ps(a1, mu);
            let bu1 = _mm256_mul_ps(b1, uu);
            let f1x = keep(_mm256_mul_ps(
                _mm256_add_ps(_mm256_mul_ps(am1, p1[0]), _mm256_mul_ps(bu1, p0[0])),
                k1,
            ));
            let f1y = keep(_mm256_mul_ps(
                _mm256_add_ps(_mm256_mul_ps(am1, p1[1]), _mm256_mul_ps(bu1, p0[1])),
                k1,
            ));
            crate::simd::store_aos2(o.ft1.as_mut_ptr().add(x), f1x, f1y);
            _mm256_storeu_ps(o.wt.as_mut_ptr().add(x), keep(one));
            let first = _mm256_cmp_ps::<_CMP_GE_OQ>(c0, c1);
            let fx = _mm256_blendv_ps(p1[0], p0[0], first);
            let fy = _mm256_blendv_ps(p1[1], p0[1], first);
            let mag = _mm256_sqrt_ps(_mm256_add_ps(_mm256_mul_ps(fx, fx), _mm256_mul_ps(fy, fy)));
            _mm256_storeu_ps(o.vmag.as_mut_ptr().add(x), keep(mag));
        }
        x += 8;
    }
    flows_at_t_pixels((raw0, raw1), t, base, full..w, o);
}

/// Forward-splats keyframe a's flow (u, v slices, size w x h) scaled by `s`, with the source
/// weights of [`source_weights`] (any consistent `depth_px`, `thr_px`): the sums, normalized
/// by the caller ([`RawSplat::normalized`], fused into its own pass over the pixels).
pub(crate) fn splat_raw(
    u: &[f32],
    v: &[f32],
    src: &[[f32; 4]],
    w: usize,
    h: usize,
    s: f32,
    cpu: CpuLevel,
) -> RawSplat {
    let n = w * h;
    // Accumulators per target pixel: z-weighted u, v, conf, the z weight; plain coverage.
    let mut acc = crate::scratch::F4.take(n);
    let mut cov = crate::scratch::F1.take(n);
    #[cfg(target_arch = "x86_64")]
    if cpu.fma() {
        // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
        unsafe { scatter_carry_fma(u, v, src, w, h, s, &mut acc, &mut cov) };
        return RawSplat { acc, cov };
    }
    scatter_carry(u, v, src, w, h, s, &mut acc, &mut cov);
    RawSplat { acc, cov }
}

/// The plain scatter (reference of [`scatter_carry`]): every source pixel's weights added onto
/// the four target pixels around p + s V(p) (accumulators `acc`, coverage `cov`, both zeroed
/// by the caller).
#[cfg(test)]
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

/// Contributions of a source pixel's right column, held back for the next pixel of the row.
struct Pending {
    /// Target index of the top-right cell (the bottom one is `k + w`).
    k: usize,
    top: [f32; 4],
    bot: [f32; 4],
    ctop: f32,
    cbot: f32,
}

#[inline(always)]
fn add4(a: &mut [f32; 4], p: &[f32; 4]) {
    for c in 0..4 {
        a[c] += p[c];
    }
}

#[inline(always)]
fn flush(p: Option<Pending>, w: usize, acc: &mut [[f32; 4]], cov: &mut [f32]) {
    if let Some(p) = p {
        add4(&mut acc[p.k], &p.top);
        cov[p.k] += p.ctop;
        add4(&mut acc[p.k + w], &p.bot);
        cov[p.k + w] += p.cbot;
    }
}

/// [`scatter`] with each source pixel's right column carried to the next pixel: where that
/// pixel's left column is the same two cells (smooth flow), both contributions are added in
/// one read-modify-write, so consecutive pixels do not wait on each other's stores. Every
/// cell still receives the same products in the same order, so the sums are bit-identical to
/// [`scatter`] (unit test).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scatter_carry(
    u: &[f32],
    v: &[f32],
    src: &[[f32; 4]],
    w: usize,
    h: usize,
    s: f32,
    acc: &mut [[f32; 4]],
    cov: &mut [f32],
) {
    let (wf, hf) = (w as f32, h as f32);
    for y in 0..h {
        let yf = y as f32;
        let mut pend: Option<Pending> = None;
        for x in 0..w {
            let i = y * w + x;
            let tx = x as f32 + s * u[i];
            let ty = yf + s * v[i];
            if !(tx > -1.0 && ty > -1.0 && tx < wf && ty < hf) {
                continue;
            }
            let x0 = (tx + 1.0) as isize - 1;
            let y0 = (ty + 1.0) as isize - 1;
            let (fx, fy) = (tx - x0 as f32, ty - y0 as f32);
            let cws = [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ];
            carry_one(&mut pend, x0, y0, cws, &src[i], w, h, acc, cov);
        }
        flush(pend, w, acc, cov);
    }
}

/// One source pixel of [`scatter_carry`]: its bilinear weights `cws` (cells (x0, y0),
/// (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)) times its source weights `sw` added, the
/// right column held back in `pend`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn carry_one(
    pend: &mut Option<Pending>,
    x0: isize,
    y0: isize,
    cws: [f32; 4],
    sw: &[f32; 4],
    w: usize,
    h: usize,
    acc: &mut [[f32; 4]],
    cov: &mut [f32],
) {
    let (wi, hi) = (w as isize, h as isize);
    let prod = |cw: f32| [cw * sw[0], cw * sw[1], cw * sw[2], cw * sw[3]];
    if !(x0 >= 0 && y0 >= 0 && x0 + 1 < wi && y0 + 1 < hi) {
        // At the border: the plain per-corner form, after what is held back.
        flush(pend.take(), w, acc, cov);
        for (cx, cy, cw) in [
            (x0, y0, cws[0]),
            (x0 + 1, y0, cws[1]),
            (x0, y0 + 1, cws[2]),
            (x0 + 1, y0 + 1, cws[3]),
        ] {
            if cx >= 0 && cy >= 0 && cx < wi && cy < hi {
                let k = cy as usize * w + cx as usize;
                add4(&mut acc[k], &prod(cw));
                cov[k] += cw;
            }
        }
        return;
    }
    let k = y0 as usize * w + x0 as usize;
    let (pl0, pl1) = (prod(cws[0]), prod(cws[2]));
    match pend.take() {
        Some(p) if p.k == k => {
            let a = &mut acc[k];
            add4(a, &p.top);
            add4(a, &pl0);
            cov[k] = cov[k] + p.ctop + cws[0];
            let b = &mut acc[k + w];
            add4(b, &p.bot);
            add4(b, &pl1);
            cov[k + w] = cov[k + w] + p.cbot + cws[2];
        }
        other => {
            flush(other, w, acc, cov);
            add4(&mut acc[k], &pl0);
            cov[k] += cws[0];
            add4(&mut acc[k + w], &pl1);
            cov[k + w] += cws[2];
        }
    }
    *pend = Some(Pending {
        k: k + 1,
        top: prod(cws[1]),
        bot: prod(cws[3]),
        ctop: cws[1],
        cbot: cws[3],
    });
}

/// [`scatter_carry`] with AVX2: the target positions, cells and bilinear weights of eight
/// source pixels at once (the same operations, so the same values), then [`carry_one`] per
/// pixel; bit-identical to [`scatter_carry`] (unit test).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn scatter_carry_fma(
    u: &[f32],
    v: &[f32],
    src: &[[f32; 4]],
    w: usize,
    h: usize,
    s: f32,
    acc: &mut [[f32; 4]],
    cov: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (wf, hf) = (w as f32, h as f32);
    let one = _mm256_set1_ps(1.0);
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let sv = _mm256_set1_ps(s);
    for y in 0..h {
        let yf = y as f32;
        let row = y * w;
        let mut pend: Option<Pending> = None;
        let mut x = 0;
        while x + 8 <= w {
            let (ur, vr) = (&u[row + x..row + x + 8], &v[row + x..row + x + 8]);
            // SAFETY: `ur`, `vr` hold eight floats.
            let (uu, vv) = unsafe { (_mm256_loadu_ps(ur.as_ptr()), _mm256_loadu_ps(vr.as_ptr())) };
            // x as f32 is exact below 2^24.
            let xs = _mm256_add_ps(_mm256_set1_ps(x as f32), lanes);
            let tx = _mm256_add_ps(xs, _mm256_mul_ps(sv, uu));
            let ty = _mm256_add_ps(_mm256_set1_ps(yf), _mm256_mul_ps(sv, vv));
            let valid = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(tx, _mm256_set1_ps(-1.0)),
                    _mm256_cmp_ps::<_CMP_GT_OQ>(ty, _mm256_set1_ps(-1.0)),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_LT_OQ>(tx, _mm256_set1_ps(wf)),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(ty, _mm256_set1_ps(hf)),
                ),
            );
            let m = _mm256_movemask_ps(valid);
            if m != 0 {
                // floor by truncation of t + 1 > 0, as the scalar form.
                let ione = _mm256_set1_epi32(1);
                let x0 = _mm256_sub_epi32(_mm256_cvttps_epi32(_mm256_add_ps(tx, one)), ione);
                let y0 = _mm256_sub_epi32(_mm256_cvttps_epi32(_mm256_add_ps(ty, one)), ione);
                let fx = _mm256_sub_ps(tx, _mm256_cvtepi32_ps(x0));
                let fy = _mm256_sub_ps(ty, _mm256_cvtepi32_ps(y0));
                let (gx, gy) = (_mm256_sub_ps(one, fx), _mm256_sub_ps(one, fy));
                let mut xi = [0i32; 8];
                let mut yi = [0i32; 8];
                let mut c = [[0f32; 8]; 4];
                // SAFETY: every store writes eight lanes into an eight-element array.
                unsafe {
                    _mm256_storeu_si256(xi.as_mut_ptr() as *mut __m256i, x0);
                    _mm256_storeu_si256(yi.as_mut_ptr() as *mut __m256i, y0);
                    _mm256_storeu_ps(c[0].as_mut_ptr(), _mm256_mul_ps(gx, gy));
                    _mm256_storeu_ps(c[1].as_mut_ptr(), _mm256_mul_ps(fx, gy));
                    _mm256_storeu_ps(c[2].as_mut_ptr(), _mm256_mul_ps(gx, fy));
                    _mm256_storeu_ps(c[3].as_mut_ptr(), _mm256_mul_ps(fx, fy));
                }
                for j in 0..8 {
                    if m & (1 << j) != 0 {
                        let cws = [c[0][j], c[1][j], c[2][j], c[3][j]];
                        let (x0, y0) = (xi[j] as isize, yi[j] as isize);
                        carry_one(&mut pend, x0, y0, cws, &src[row + x + j], w, h, acc, cov);
                    }
                }
            }
            x += 8;
        }
        for x in x..w {
            let i = row + x;
            let tx = x as f32 + s * u[i];
            let ty = yf + s * v[i];
            if !(tx > -1.0 && ty > -1.0 && tx < wf && ty < hf) {
                continue;
            }
            let x0 = (tx + 1.0) as isize - 1;
            let y0 = (ty + 1.0) as isize - 1;
            let (fx, fy) = (tx - x0 as f32, ty - y0 as f32);
            let cws = [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ];
            carry_one(&mut pend, x0, y0, cws, &src[i], w, h, acc, cov);
        }
        flush(pend, w, acc, cov);
    }
}

/// Coverage below which a target pixel counts as a splat gap (see [`fill_gaps`]).
const GAP_COV: f32 = 0.5;

/// Closes the cracks a stretching flow leaves in a splat. Where the motion spreads the source
/// pixels apart (a zoom, or the smooth ramp a flow has across a motion boundary), target pixels
/// between the landed ones get little or no coverage in a regular pattern; per-pixel flows and
/// confidences from such a splat flip between the candidates in hatching (the flows at t fall
/// back to the other keyframe's splat in every crack). So each gap pixel (coverage below
/// [`GAP_COV`]) whose (2r+1)^2 window has landed cells on all four sides (its outermost rows
/// and columns, within the frame) takes the window's sums (flow, consistency and z weight)
/// and, as its coverage, the window's mean of min(coverage, 1): it reads as the stretched
/// surface around it. A real hole (what the keyframe does not see at t, wider than the
/// window) keeps its splat, rim included: the rim's window has an empty side facing the hole.
/// `r = 0` leaves the splat as it is.
pub(crate) fn fill_gaps(raw: &mut RawSplat, w: usize, h: usize, r: usize) {
    use rayon::prelude::*;
    if r == 0 || w == 0 || h == 0 {
        return;
    }
    let (acc, cov) = (&raw.acc, &raw.cov);
    // Collected per row from the unmodified sums, then written.
    let fills: Vec<Vec<(usize, [f32; 4], f32)>> = (0..h)
        .into_par_iter()
        .map(|y| gap_row(acc, cov, w, h, r, y))
        .collect();
    for (i, a, m) in fills.into_iter().flatten() {
        raw.acc[i] = a;
        raw.cov[i] = m;
    }
}

/// Coverage above which a cell counts as landed on, for the sides of a gap's window.
const SIDE_COV: f32 = 0.01;

/// Largest window radius of [`fill_gaps`].
pub(crate) const GAP_MAX_R: usize = 4;

/// The fills of row `y` of [`fill_gaps`]: (pixel, window sums, window coverage). The column
/// sums of the window are kept in a ring of the last 2r+1 columns, so a run of gap pixels (a
/// crack, a hole's rim) reads each column once instead of 2r+1 times.
fn gap_row(
    acc: &[[f32; 4]],
    cov: &[f32],
    w: usize,
    h: usize,
    r: usize,
    y: usize,
) -> Vec<(usize, [f32; 4], f32)> {
    const RING: usize = 2 * GAP_MAX_R + 1;
    let mut out = Vec::new();
    let (ya, yb) = (y.saturating_sub(r), (y + r).min(h - 1));
    let rows = (yb - ya + 1) as f32;
    // Ring slot x % RING holds column x's sums when `col_x[slot] == x`.
    let mut col_x = [usize::MAX; RING];
    let mut col_a = [[0f32; 4]; RING];
    let mut col_c = [0f32; RING];
    let row = &cov[y * w..y * w + w];
    for (x, &c) in row.iter().enumerate() {
        if c >= GAP_COV {
            continue;
        }
        let (xa, xb) = (x.saturating_sub(r), (x + r).min(w - 1));
        let mut sa = [0f32; 4];
        let mut sc = 0f32;
        for xx in xa..=xb {
            let slot = xx % RING;
            if col_x[slot] != xx {
                let mut a = [0f32; 4];
                let mut cc = 0f32;
                for yy in ya..=yb {
                    let k = yy * w + xx;
                    add4(&mut a, &acc[k]);
                    cc += cov[k].min(1.0);
                }
                (col_x[slot], col_a[slot], col_c[slot]) = (xx, a, cc);
            }
            add4(&mut sa, &col_a[slot]);
            sc += col_c[slot];
        }
        // A crack lies inside the surface: something landed in each half of its window
        // (left, right, above, below; a half outside the frame does not count against it).
        // A pixel near a hole's rim has an empty half facing into the hole and keeps its own
        // splat.
        let rows_landed = |ys: std::ops::Range<usize>| {
            ys.is_empty()
                || ys.into_iter().any(|yy| {
                    let k = yy * w;
                    cov[k + xa..=k + xb].iter().any(|&c| c > SIDE_COV)
                })
        };
        let cols_landed = |xs: std::ops::Range<usize>| {
            xs.is_empty() || xs.into_iter().any(|xx| col_c[xx % RING] > SIDE_COV)
        };
        let m = sc / (rows * (xb - xa + 1) as f32);
        // (The cheap tests first: inside a hole the window is empty.)
        if sa[3] > 0.0
            && m > c
            && cols_landed(xa..x)
            && cols_landed(x + 1..xb + 1)
            && rows_landed(ya..y)
            && rows_landed(y + 1..yb + 1)
        {
            out.push((y * w + x, sa, m));
        }
    }
    out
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

    /// The AVX2 flows-at-t row is bit-identical to the portable pixels: rows with holes
    /// (nothing landed), splats with coverage but no z weight, one side only, widths around the
    /// group of eight.
    #[test]
    fn flows_at_t_row_fma_matches_portable_bit_for_bit() {
        let f = |i: usize, m: usize| ((i * 7919 + m * 104729) % 1000) as f32 / 1000.0;
        for w in [1usize, 7, 8, 13, 64, 70] {
            let h = 3;
            let n = w * h;
            let raw = |m: usize| RawSplat {
                acc: (0..n)
                    .map(|i| match (i % 7, (i + m) % 5) {
                        (0, _) => [0.0; 4],
                        (_, 1) => [0.3, -0.2, 0.1, 0.0],
                        _ => [
                            8.0 * f(i, m) - 4.0,
                            6.0 * f(i, m + 1) - 3.0,
                            f(i, m + 2),
                            0.05 + 2.0 * f(i, m + 3),
                        ],
                    })
                    .collect(),
                cov: (0..n)
                    .map(|i| if i % 7 == 0 { 0.0 } else { 1.8 * f(i, m + 4) })
                    .collect(),
            };
            let (r0, r1) = (raw(1), raw(3));
            for t in [0.5f32, 0.25, 0.9] {
                for y in 0..h {
                    let bufs = |()| {
                        (
                            vec![[9f32; 2]; w],
                            vec![[9f32; 2]; w],
                            vec![9f32; w],
                            vec![9f32; w],
                            vec![[9f32; 4]; w],
                            vec![[9f32; 4]; w],
                        )
                    };
                    let (mut a0, mut a1, mut aw, mut am, mut as0, mut as1) = bufs(());
                    let (mut b0, mut b1, mut bw, mut bm, mut bs0, mut bs1) = bufs(());
                    let mut oa = FlowsRow {
                        ft0: &mut a0,
                        ft1: &mut a1,
                        wt: &mut aw,
                        vmag: &mut am,
                        sp0: &mut as0,
                        sp1: &mut as1,
                    };
                    flows_at_t_pixels((&r0, &r1), t, y * w, 0..w, &mut oa);
                    let ob = FlowsRow {
                        ft0: &mut b0,
                        ft1: &mut b1,
                        wt: &mut bw,
                        vmag: &mut bm,
                        sp0: &mut bs0,
                        sp1: &mut bs1,
                    };
                    flows_at_t_row((&r0, &r1), t, y, ob, CpuLevel::detect());
                    let b2 = |v: &[[f32; 2]]| {
                        v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>()
                    };
                    let b4 = |v: &[[f32; 4]]| {
                        v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>()
                    };
                    let bb = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    let what = format!("w={w} t={t} y={y}");
                    assert_eq!(b2(&a0), b2(&b0), "ft0 {what}");
                    assert_eq!(b2(&a1), b2(&b1), "ft1 {what}");
                    assert_eq!(bb(&aw), bb(&bw), "wt {what}");
                    assert_eq!(bb(&am), bb(&bm), "vmag {what}");
                    assert_eq!(b4(&as0), b4(&bs0), "sp0 {what}");
                    assert_eq!(b4(&as1), b4(&bs1), "sp1 {what}");
                    assert!(aw.iter().any(|&v| v == 0.0) || w < 7, "a hole in {what}");
                }
            }
        }
    }

    /// The carrying scatter gives bit-identical sums to the plain one: smooth flows (carried
    /// almost everywhere), rough flows (rarely), borders, and a 2-pixel-wide frame.
    #[test]
    fn scatter_carry_matches_plain_bit_for_bit() {
        let f = |i: usize, m: usize| ((i * 7919 + m * 104729) % 1000) as f32 / 1000.0;
        for (w, h, rough) in [
            (41, 23, true),
            (64, 31, false),
            (2, 5, true),
            (1, 3, false),
            (19, 9, false),
        ] {
            let n = w * h;
            let (u, v): (Vec<f32>, Vec<f32>) = if rough {
                (
                    (0..n).map(|i| 8.0 * f(i, 1) - 4.0).collect(),
                    (0..n).map(|i| 6.0 * f(i, 2) - 3.0).collect(),
                )
            } else {
                (
                    (0..n).map(|i| 2.3 + 0.02 * (i % w) as f32).collect(),
                    (0..n).map(|i| -1.7 + 0.01 * (i / w) as f32).collect(),
                )
            };
            let e: Vec<f32> = (0..n).map(|i| 5.0 * f(i, 3)).collect();
            let src = source_weights(&u, &v, &e, 0.5, 2.0);
            for s in [0.6, 0.25, 1.0] {
                let (mut a, mut ca) = (vec![[0f32; 4]; n], vec![0f32; n]);
                let (mut b, mut cb) = (a.clone(), ca.clone());
                scatter(&u, &v, &src, w, h, s, &mut a, &mut ca);
                scatter_carry(&u, &v, &src, w, h, s, &mut b, &mut cb);
                let bits =
                    |p: &[[f32; 4]]| p.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{w}x{h} rough={rough} s={s}");
                let bits1 = |p: &[f32]| p.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits1(&ca), bits1(&cb), "{w}x{h} rough={rough} s={s}");
                #[cfg(target_arch = "x86_64")]
                if crate::cpu::CpuLevel::detect().fma() {
                    let (mut c, mut cc) = (vec![[0f32; 4]; n], vec![0f32; n]);
                    // SAFETY: AVX2 and FMA checked.
                    unsafe { scatter_carry_fma(&u, &v, &src, w, h, s, &mut c, &mut cc) };
                    assert_eq!(bits(&a), bits(&c));
                    assert_eq!(bits1(&ca), bits1(&cc));
                }
            }
        }
    }

    /// [`fill_gaps`]'s plain form: every window summed cell by cell.
    fn fill_gaps_reference(raw: &mut RawSplat, w: usize, h: usize, r: usize) {
        let (acc, cov) = (raw.acc.clone(), raw.cov.clone());
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if r == 0 || cov[i] >= GAP_COV {
                    continue;
                }
                let (mut sa, mut sc, mut cells) = ([0f32; 4], 0f32, 0usize);
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                        add4(&mut sa, &acc[yy * w + xx]);
                        sc += cov[yy * w + xx].min(1.0);
                        cells += 1;
                    }
                }
                let (xa, xb) = (x.saturating_sub(r), (x + r).min(w - 1));
                let (ya, yb) = (y.saturating_sub(r), (y + r).min(h - 1));
                // Something landed in each half of the window (halves outside the frame
                // count as landed).
                let landed = |xs: std::ops::RangeInclusive<usize>,
                              ys: std::ops::RangeInclusive<usize>| {
                    xs.is_empty()
                        || ys.is_empty()
                        || ys
                            .into_iter()
                            .any(|yy| xs.clone().any(|xx| cov[yy * w + xx].min(1.0) > SIDE_COV))
                };
                // (Left and right: a column whose window cells sum above the threshold.)
                let col = |xx: usize| (ya..=yb).map(|yy| cov[yy * w + xx].min(1.0)).sum::<f32>();
                let enclosed = (x == xa || (xa..x).any(|xx| col(xx) > SIDE_COV))
                    && (x == xb || (x + 1..=xb).any(|xx| col(xx) > SIDE_COV))
                    && (y == ya || landed(xa..=xb, ya..=y - 1))
                    && landed(xa..=xb, y + 1..=yb);
                let m = sc / cells as f32;
                if enclosed && sa[3] > 0.0 && m > cov[i] {
                    raw.acc[i] = sa;
                    raw.cov[i] = m;
                }
            }
        }
    }

    /// A zoom about the centre: the splat of a uniform source leaves cracks (coverage near 0
    /// in a regular pattern) all over the stretched surface; after `fill_gaps` no pixel inside
    /// it is a crack, its coverage is about the area ratio everywhere and its flow is the
    /// zoom's (smooth: no other keyframe's fallback). A hole wider than the window (a disc of
    /// radius 6 where nothing lands) stays a hole up to its rim. Spread 1.8 with r = 1 and 2.5
    /// with r = 2 (wider cracks need the wider window). The row form with its column ring
    /// equals the cell-by-cell reference for r = 0 ..= 4.
    #[test]
    fn fill_gaps_closes_stretch_cracks_and_keeps_real_holes() {
        let (w, h) = (64usize, 48usize);
        let n = w * h;
        let (cx, cy) = (32.0f32, 24.0f32);
        for (k, r) in [(0.8f32, 1usize), (1.5, 2)] {
            // V(p) = k (p - c): at s = 1 the points spread by 1 + k.
            let mut u = vec![0f32; n];
            let mut v = vec![0f32; n];
            let mut src = vec![[0f32; 4]; n];
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    u[i] = k * (x as f32 - cx);
                    v[i] = k * (y as f32 - cy);
                    src[i] = [u[i], v[i], 1.0, 1.0];
                    // The hole: pixels that would land within 6 px of (44, 24) are dropped.
                    let (tx, ty) = (x as f32 + u[i], y as f32 + v[i]);
                    if (tx - 44.0).hypot(ty - 24.0) < 6.0 {
                        u[i] = 1e4; // lands outside the frame
                    }
                }
            }
            let raw = splat_raw(&u, &v, &src, w, h, 1.0, CpuLevel::Reference);
            let copy = || RawSplat {
                acc: raw.acc.clone(),
                cov: raw.cov.clone(),
            };
            let inner = |i: usize| {
                let (x, y) = (i % w, i / w);
                (6..w - 6).contains(&x)
                    && (6..h - 6).contains(&y)
                    && (x as f32 - 44.0).hypot(y as f32 - 24.0) > 10.0
            };
            // Cracks: pixels of the surface that (nearly) nothing landed on, against the
            // coverage a uniformly covered stretched surface has (its area ratio).
            let area = 1.0 / ((1.0 + k) * (1.0 + k));
            let cracks = |s: &RawSplat| {
                (0..n)
                    .filter(|&i| inner(i) && s.cov[i] < 0.3 * area)
                    .count()
            };
            let lowest = |s: &RawSplat| {
                (0..n)
                    .filter(|&i| inner(i))
                    .map(|i| s.cov[i])
                    .fold(f32::MAX, f32::min)
            };
            let before = cracks(&raw);
            assert!(
                before > 100,
                "k={k}: the zoom leaves cracks ({before} pixels)"
            );
            let mut fast = copy();
            fill_gaps(&mut fast, w, h, r);
            assert_eq!(cracks(&fast), 0, "k={k} r={r}: a crack left (was {before})");
            let lo = lowest(&fast);
            assert!(
                lo > 0.6 * area,
                "k={k} r={r}: lowest coverage {lo}, area ratio {area}"
            );
            for i in (0..n).filter(|&i| inner(i)) {
                let p = fast.normalized(i);
                // The flow at target x of the zoom is k / (1 + k) (x - c), to within the
                // window's reach.
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let want = [k / (1.0 + k) * (x - cx), k / (1.0 + k) * (y - cy)];
                let tol = r as f32;
                assert!(
                    (p[0] - want[0]).abs() < tol && (p[1] - want[1]).abs() < tol,
                    "k={k}: flow at ({x}, {y}) {:?} vs {want:?}",
                    &p[..2]
                );
            }
            for i in 0..n {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                if (x - 44.0).hypot(y - 24.0) < 6.0 - r as f32 {
                    assert_eq!(
                        fast.cov[i], raw.cov[i],
                        "k={k}: hole pixel ({x}, {y}) filled"
                    );
                }
            }
            assert_eq!(
                fast.cov[24 * w + 44],
                0.0,
                "k={k}: the hole's middle stays empty"
            );
            for r in 0..=GAP_MAX_R {
                let (mut a, mut b) = (copy(), copy());
                fill_gaps(&mut a, w, h, r);
                fill_gaps_reference(&mut b, w, h, r);
                for i in 0..n {
                    assert!((a.cov[i] - b.cov[i]).abs() <= 1e-6, "k={k} r={r} cov {i}");
                    for c in 0..4 {
                        let (p, q) = (a.acc[i][c], b.acc[i][c]);
                        assert!(
                            (p - q).abs() <= 1e-5 * (1.0 + q.abs()),
                            "k={k} r={r} acc {i}"
                        );
                    }
                }
                if r == 0 {
                    assert_eq!(a.cov, raw.cov);
                }
            }
        }
    }
}
