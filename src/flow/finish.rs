//! The last, full-resolution pass of [`super::bidirectional`]: each direction's flow is brought
//! from the finest searched scale to full size ([`Upsampler`]) and its masks (section II.C,
//! eq. 21; definitions in [`super::masks`]) are computed in the same pass over the rows, so the
//! full-size planes are only written, never read back.
//!
//! Every mask is computed from the full-size output flow V exactly as
//! [`super::compute_masks`] does, except the opposite flow's sample `W(x + V(x))` of the
//! forward-backward error: it is taken from the opposite direction's flow at the finest
//! searched scale (scaled by `factor`), bilinearly at the position that `x + V(x)` has there,
//! which is the same bilinear interpolant as the full-size W wherever a full-size pixel cell
//! lies inside one coarse cell, and differs by a fraction of the coarse flow's change across a
//! cell elsewhere (`tests.rs`: `finish_matches_upsample_then_masks`). At `factor` 1 both are the
//! same sample. The small plane stays in cache; the full-size W is never gathered.

use super::field::FlowField;
use super::masks::{edge_row, exp_fast, occlusion_row, FlowMasks};
use super::options::{MaskOptions, MaskSet};
use super::plane::{rows_per_task, Plane, Upsampler};
use super::simd::{avx2_copy, dispatch};
use ndarray::Array2;
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// One direction's flow at the finest searched scale (in that scale's pixels).
pub(crate) struct CoarseFlow<'a> {
    pub u: &'a Plane,
    pub v: &'a Plane,
}

/// Read-only inputs of one [`finish_row`] call.
struct Ctx<'a> {
    w: usize,
    h: usize,
    /// The opposite flow at the coarse scale.
    ou: &'a [f32],
    ov: &'a [f32],
    /// The same as `(u, v)` pairs, `(cw + 1) x (ch + 1)` with the last column and row
    /// repeated, so that both bilinear taps of a row are one 16-byte load.
    pairs: &'a [f32],
    cw: usize,
    ch: usize,
    /// Full-size -> coarse coordinate scales (`cw / w`, `ch / h`) and the flow factor.
    sx: f32,
    sy: f32,
    factor: f32,
    o: &'a MaskOptions,
}

/// Output rows of one [`finish_row`] call.
struct Rows<'a> {
    occ: &'a mut [bool],
    conf: &'a mut [f32],
    fb: &'a mut [f32],
    edge: &'a mut [f32],
    high: &'a mut [f32],
    /// `|V|` here; [`finish_direction`] turns it into `M_static` once `max |V|` is known.
    mag: &'a mut [f32],
    /// Every mask; false: only `fb` and `edge` (`MaskSet::FbAndEdge`; `occ`, `conf`, `high`
    /// and `mag` are then scratch left unspecified, and the row's largest `|V|` is 0).
    all: bool,
}

/// Row `y` of the flow and of every mask but `M_static` (its `|V|` instead); `up`, `cu`, `dn`:
/// the full-size flow rows `max(y - 1, 0)`, `y`, `min(y + 1, h - 1)` as `(u, v)`. Returns the
/// row's largest finite `|V|` (0 if none).
#[inline(always)]
fn finish_row(
    c: &Ctx,
    y: usize,
    up: (&[f32], &[f32]),
    cu: (&[f32], &[f32]),
    dn: (&[f32], &[f32]),
    r: Rows,
) -> f32 {
    let (wd, h, o) = (c.w, c.h, c.o);
    let (ru, rv) = (&cu.0[..wd], &cu.1[..wd]);
    let (ro, rc, rf) = (&mut r.occ[..wd], &mut r.conf[..wd], &mut r.fb[..wd]);
    let (re, rh, rm) = (&mut r.edge[..wd], &mut r.high[..wd], &mut r.mag[..wd]);
    // Forward-backward error: the opposite flow sampled at the coarse scale; leaves the
    // squared error in `rf` and the in-frame flag in `rc`.
    #[cfg(target_arch = "x86_64")]
    {
        if o.cpu.avx2() {
            // SAFETY: `avx2()` checked that the CPU supports AVX2.
            unsafe { fb_row_avx2(c, y, ru, rv, rf, rc) };
        } else {
            fb_row(c, y, 0, ru, rv, rf, rc);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    fb_row(c, y, 0, ru, rv, rf, rc);
    let inv_sig = 1.0 / o.occlusion_sigma;
    let inv_sv = 1.0 / o.sigma_v;
    let thr = o.occlusion_threshold;
    if r.all {
        occlusion_row(rf, ro, rc, thr, inv_sig);
    } else {
        for e in rf.iter_mut() {
            *e = e.sqrt();
        }
    }
    // Motion boundary: central differences, one-sided at the borders (as `compute_masks`).
    let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
    let sdy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
    let (uu, uv, du, dv) = (&up.0[..wd], &up.1[..wd], &dn.0[..wd], &dn.1[..wd]);
    edge_row(re, (ru, rv), (uu, uv), (du, dv), sdy, inv_sv);
    if !r.all {
        return 0.0;
    }
    let (k, tau) = (o.k, o.tau);
    for x in 0..wd {
        let m = (ru[x] * ru[x] + rv[x] * rv[x]).sqrt();
        rh[x] = 1.0 / (1.0 + exp_fast(-k * (m - tau)));
        rm[x] = m;
    }
    max_finite(rm)
}

/// The largest finite value of `s` (0 if none), over 8 lanes so that it vectorizes.
#[inline(always)]
fn max_finite(s: &[f32]) -> f32 {
    let mut m = [0.0f32; 8];
    let c = s.chunks_exact(8);
    let tail = c.remainder();
    for a in c {
        for j in 0..8 {
            // Non-finite values are skipped (`<` is false for NaN).
            if a[j] < f32::INFINITY && a[j] > m[j] {
                m[j] = a[j];
            }
        }
    }
    let mut best = m.iter().copied().fold(0.0f32, f32::max);
    for &v in tail {
        if v < f32::INFINITY && v > best {
            best = v;
        }
    }
    best
}

/// Squared forward-backward error `rf` and in-frame flag `rc` (1 or 0) of row `y` with flow
/// row `(ru, rv)` from column `from` on: the opposite flow sampled bilinearly at the coarse
/// scale. Plain form.
#[inline(always)]
fn fb_row(c: &Ctx, y: usize, from: usize, ru: &[f32], rv: &[f32], rf: &mut [f32], rc: &mut [f32]) {
    let (wd, h) = (c.w, c.h);
    let (xm, ym) = ((wd - 1) as f32, (h - 1) as f32);
    let (cxm, cym) = ((c.cw - 1) as f32, (c.ch - 1) as f32);
    let (sx, sy, f) = (c.sx, c.sy, c.factor);
    for x in from..wd {
        let (u, vy) = (ru[x], rv[x]);
        let (xs, ys) = (x as f32 + u, y as f32 + vy);
        let inside = xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym;
        // Clamped to the frame (a NaN coordinate maps to 0), then to the coarse plane.
        let xc = if xs >= 0.0 { xs.min(xm) } else { 0.0 };
        let yc = if ys >= 0.0 { ys.min(ym) } else { 0.0 };
        let mx = ((xc + 0.5) * sx - 0.5).clamp(0.0, cxm);
        let my = ((yc + 0.5) * sy - 0.5).clamp(0.0, cym);
        // SAFETY: mx, my are finite and in [0, cw - 1], [0, ch - 1] (clamped above), so the
        // truncating conversion is in range (and is floor).
        let (x0, y0) = unsafe {
            (
                mx.to_int_unchecked::<i32>() as usize,
                my.to_int_unchecked::<i32>() as usize,
            )
        };
        let (x1, y1) = ((x0 + 1).min(c.cw - 1), (y0 + 1).min(c.ch - 1));
        let (fx, fy) = (mx - x0 as f32, my - y0 as f32);
        let (k00, k01, k10, k11) = (
            y0 * c.cw + x0,
            y0 * c.cw + x1,
            y1 * c.cw + x0,
            y1 * c.cw + x1,
        );
        // x0, x1 < cw and y0, y1 < ch, so every index is below cw ch = the length of both
        // coarse planes (checked by `finish_direction`).
        debug_assert!(k11 < c.ou.len() && k11 < c.ov.len());
        let bil = |p: &[f32]| {
            // SAFETY: see above; `p` is `c.ou` or `c.ov`, each `cw ch` long.
            let (p00, p01, p10, p11) = unsafe {
                (
                    *p.get_unchecked(k00),
                    *p.get_unchecked(k01),
                    *p.get_unchecked(k10),
                    *p.get_unchecked(k11),
                )
            };
            let top = p00 + fx * (p01 - p00);
            let bot = p10 + fx * (p11 - p10);
            top + fy * (bot - top)
        };
        let eu = u + f * bil(c.ou);
        let ev = vy + f * bil(c.ov);
        rf[x] = eu * eu + ev * ev;
        rc[x] = if inside { 1.0 } else { 0.0 };
    }
}

/// [`fb_row`] with AVX2, 8 pixels at a time (taps from `pairs`) (the same operations in the same order, so
/// the same values; the tail goes through [`fb_row`]'s loop).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fb_row_avx2(c: &Ctx, y: usize, ru: &[f32], rv: &[f32], rf: &mut [f32], rc: &mut [f32]) {
    use std::arch::x86_64::*;
    let (wd, h) = (c.w, c.h);
    let n8 = wd / 8 * 8;
    let (ru, rv) = (&ru[..wd], &rv[..wd]);
    let (rf, rc) = (&mut rf[..wd], &mut rc[..wd]);
    let zero = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let half = _mm256_set1_ps(0.5);
    let (xm, ym) = (
        _mm256_set1_ps((wd - 1) as f32),
        _mm256_set1_ps((h - 1) as f32),
    );
    let (cxm, cym) = (
        _mm256_set1_ps((c.cw - 1) as f32),
        _mm256_set1_ps((c.ch - 1) as f32),
    );
    let (sx, sy, f) = (
        _mm256_set1_ps(c.sx),
        _mm256_set1_ps(c.sy),
        _mm256_set1_ps(c.factor),
    );
    let yv = _mm256_set1_ps(y as f32);
    let lane = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    // Float offset of pair (x, y) in `pairs`: 2 (y (cw + 1) + x).
    let prow = _mm256_set1_epi32(2 * (c.cw as i32 + 1));
    let two = _mm256_set1_epi32(2);
    let pp = c.pairs.as_ptr();
    let mut x = 0;
    while x < n8 {
        // SAFETY: x + 8 <= wd, the length of every row slice.
        let u = _mm256_loadu_ps(ru.as_ptr().add(x));
        let v = _mm256_loadu_ps(rv.as_ptr().add(x));
        let xs = _mm256_add_ps(_mm256_add_ps(_mm256_set1_ps(x as f32), lane), u);
        let ys = _mm256_add_ps(yv, v);
        let inside = super::simd::in_frame_avx2(xs, ys, xm, ym);
        // `if s >= 0 { s.min(m) } else { 0 }` (NaN -> 0).
        let xc = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(xs, zero), _mm256_min_ps(xs, xm));
        let yc = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(ys, zero), _mm256_min_ps(ys, ym));
        // `clamp(0, m)` of finite values.
        let mx = _mm256_min_ps(
            _mm256_max_ps(
                _mm256_sub_ps(_mm256_mul_ps(_mm256_add_ps(xc, half), sx), half),
                zero,
            ),
            cxm,
        );
        let my = _mm256_min_ps(
            _mm256_max_ps(
                _mm256_sub_ps(_mm256_mul_ps(_mm256_add_ps(yc, half), sy), half),
                zero,
            ),
            cym,
        );
        let (x0, y0) = (_mm256_cvttps_epi32(mx), _mm256_cvttps_epi32(my));
        let fx = _mm256_sub_ps(mx, _mm256_cvtepi32_ps(x0));
        let fy = _mm256_sub_ps(my, _mm256_cvtepi32_ps(y0));
        let k = _mm256_add_epi32(_mm256_mullo_epi32(y0, prow), _mm256_mullo_epi32(x0, two));
        let mut ks = [0i32; 8];
        _mm256_storeu_si256(ks.as_mut_ptr() as *mut __m256i, k);
        // Pixel i's taps (u0, v0, u1, v1) of one coarse row: a 16-byte load at ks[i] (+ one
        // padded row), lanes i and i + 4 in one register, then a 4 x 4 transpose per half.
        // SAFETY: x0 <= cw - 1 and y0 <= ch - 1, so the four floats from ks[i] (+ 2 (cw + 1))
        // lie inside `pairs` ((cw + 1) (ch + 1) pairs, checked by `finish_direction`).
        let taps = |off: usize| {
            let ld = |i: usize, j: usize| {
                _mm256_loadu2_m128(pp.add(ks[j] as usize + off), pp.add(ks[i] as usize + off))
            };
            let (m0, m1, m2, m3) = (ld(0, 4), ld(1, 5), ld(2, 6), ld(3, 7));
            let (t0, t1) = (_mm256_unpacklo_ps(m0, m1), _mm256_unpacklo_ps(m2, m3));
            let (t2, t3) = (_mm256_unpackhi_ps(m0, m1), _mm256_unpackhi_ps(m2, m3));
            (
                _mm256_shuffle_ps::<0b01_00_01_00>(t0, t1),
                _mm256_shuffle_ps::<0b11_10_11_10>(t0, t1),
                _mm256_shuffle_ps::<0b01_00_01_00>(t2, t3),
                _mm256_shuffle_ps::<0b11_10_11_10>(t2, t3),
            )
        };
        let (u00, v00, u01, v01) = taps(0);
        let (u10, v10, u11, v11) = taps(2 * (c.cw + 1));
        let bil = |p00: __m256, p01: __m256, p10: __m256, p11: __m256| {
            let top = _mm256_add_ps(p00, _mm256_mul_ps(fx, _mm256_sub_ps(p01, p00)));
            let bot = _mm256_add_ps(p10, _mm256_mul_ps(fx, _mm256_sub_ps(p11, p10)));
            _mm256_add_ps(top, _mm256_mul_ps(fy, _mm256_sub_ps(bot, top)))
        };
        let eu = _mm256_add_ps(u, _mm256_mul_ps(f, bil(u00, u01, u10, u11)));
        let ev = _mm256_add_ps(v, _mm256_mul_ps(f, bil(v00, v01, v10, v11)));
        let e2 = _mm256_add_ps(_mm256_mul_ps(eu, eu), _mm256_mul_ps(ev, ev));
        _mm256_storeu_ps(rf.as_mut_ptr().add(x), e2);
        _mm256_storeu_ps(rc.as_mut_ptr().add(x), _mm256_and_ps(inside, one));
        x += 8;
    }
    if n8 < wd {
        fb_row(c, y, n8, ru, rv, rf, rc);
    }
}

avx2_copy!(finish_row, finish_row_avx2, (c: &Ctx, y: usize, up: (&[f32], &[f32]), cu: (&[f32], &[f32]), dn: (&[f32], &[f32]), r: Rows) -> f32);

/// Pixels `lo..hi` of row `y` of every mask after the forward-backward step (which left the
/// squared error in `r.fb` and the in-frame flag in `r.conf`), one at a time: the formulas of
/// [`finish_row`], for the columns [`finish_row_fma`] leaves to scalar code.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn masks_scalar(
    c: &Ctx,
    y: usize,
    up: (&[f32], &[f32]),
    cu: (&[f32], &[f32]),
    dn: (&[f32], &[f32]),
    r: &mut Rows,
    lo: usize,
    hi: usize,
) {
    let (wd, h, o) = (c.w, c.h, c.o);
    let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
    let sdy = if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 };
    let (inv_sig, inv_sv) = (1.0 / o.occlusion_sigma, 1.0 / o.sigma_v);
    for x in lo..hi {
        let e = r.fb[x].sqrt();
        r.fb[x] = e;
        let (xl, xr) = (x.saturating_sub(1), (x + 1).min(wd - 1));
        let sdx = if xr > xl { 1.0 / (xr - xl) as f32 } else { 0.0 };
        let (ux, vx) = ((cu.0[xr] - cu.0[xl]) * sdx, (cu.1[xr] - cu.1[xl]) * sdx);
        let (uy, vy) = ((dn.0[x] - up.0[x]) * sdy, (dn.1[x] - up.1[x]) * sdy);
        r.edge[x] = exp_fast(-(ux * ux + vx * vx + uy * uy + vy * vy).sqrt() * inv_sv);
        if !r.all {
            continue;
        }
        r.occ[x] = !(r.conf[x] > 0.0 && e <= o.occlusion_threshold);
        let q = e * inv_sig;
        r.conf[x] *= exp_fast(-(q * q));
        let m = (cu.0[x] * cu.0[x] + cu.1[x] * cu.1[x]).sqrt();
        r.high[x] = 1.0 / (1.0 + exp_fast(-o.k * (m - o.tau)));
        r.mag[x] = m;
    }
}

/// [`exp_fast`] of 8 lanes with FMA (the same steps; the polynomial's rounding differs).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let t = _mm256_min_ps(
        _mm256_max_ps(
            _mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)),
            _mm256_set1_ps(-126.0),
        ),
        _mm256_set1_ps(127.0),
    );
    let magic = _mm256_set1_ps(12_582_912.0);
    let r = _mm256_add_ps(t, magic);
    let n = _mm256_sub_ps(r, magic);
    let ni = _mm256_sub_epi32(_mm256_castps_si256(r), _mm256_set1_epi32(0x4B40_0000));
    let y = _mm256_mul_ps(_mm256_sub_ps(t, n), _mm256_set1_ps(std::f32::consts::LN_2));
    let mut p = _mm256_set1_ps(1.0 / 720.0);
    for k in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = _mm256_fmadd_ps(p, y, _mm256_set1_ps(k));
    }
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        ni,
        _mm256_set1_epi32(127),
    )));
    _mm256_mul_ps(scale, p)
}

/// [`finish_row`] with AVX2 and FMA: the forward-backward step of [`fb_row_avx2`], then every
/// mask of 8 interior pixels at a time in one loop (the borders and the tail through
/// [`masks_scalar`]). The same formulas; [`exp8`]'s FMA rounding makes the values differ from
/// the portable form's by a few ulp (`tests.rs`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn finish_row_fma(
    c: &Ctx,
    y: usize,
    up: (&[f32], &[f32]),
    cu: (&[f32], &[f32]),
    dn: (&[f32], &[f32]),
    mut r: Rows,
) -> f32 {
    use std::arch::x86_64::*;
    let (wd, h, o) = (c.w, c.h, c.o);
    let (ru, rv) = (&cu.0[..wd], &cu.1[..wd]);
    let (uu, uv, du, dv) = (&up.0[..wd], &up.1[..wd], &dn.0[..wd], &dn.1[..wd]);
    // SAFETY: the caller checked AVX2 (and FMA).
    unsafe { fb_row_avx2(c, y, ru, rv, &mut r.fb[..wd], &mut r.conf[..wd]) };
    // Interior columns 1..1 + n8 (both x - 1 and x + 1 exist).
    let n8 = if wd >= 2 { (wd - 2) / 8 * 8 } else { 0 };
    let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
    let sdy = _mm256_set1_ps(if yd > yu { 1.0 / (yd - yu) as f32 } else { 0.0 });
    let (isig, isv) = (
        _mm256_set1_ps(1.0 / o.occlusion_sigma),
        _mm256_set1_ps(1.0 / o.sigma_v),
    );
    let thr = _mm256_set1_ps(o.occlusion_threshold);
    let (kk, tau) = (_mm256_set1_ps(o.k), _mm256_set1_ps(o.tau));
    let (zero, one, half) = (
        _mm256_setzero_ps(),
        _mm256_set1_ps(1.0),
        _mm256_set1_ps(0.5),
    );
    let neg = _mm256_set1_ps(-0.0);
    macro_rules! ld {
        ($s:expr, $i:expr) => {{
            let (s, i): (&[f32], usize) = (&$s[..wd], $i);
            debug_assert!(i + 8 <= s.len());
            // SAFETY: every index used is at most n8 + 1 and reads 8 values: below wd.
            unsafe { _mm256_loadu_ps(s.as_ptr().add(i)) }
        }};
    }
    // M_edge of pixels x .. x + 8 (central differences).
    macro_rules! edge8 {
        ($x:expr) => {{
            let x: usize = $x;
            let ux = _mm256_mul_ps(_mm256_sub_ps(ld!(ru, x + 1), ld!(ru, x - 1)), half);
            let vx = _mm256_mul_ps(_mm256_sub_ps(ld!(rv, x + 1), ld!(rv, x - 1)), half);
            let uy = _mm256_mul_ps(_mm256_sub_ps(ld!(du, x), ld!(uu, x)), sdy);
            let vy = _mm256_mul_ps(_mm256_sub_ps(ld!(dv, x), ld!(uv, x)), sdy);
            let g2 = _mm256_fmadd_ps(
                vy,
                vy,
                _mm256_fmadd_ps(uy, uy, _mm256_fmadd_ps(vx, vx, _mm256_mul_ps(ux, ux))),
            );
            exp8(_mm256_xor_ps(_mm256_mul_ps(_mm256_sqrt_ps(g2), isv), neg))
        }};
    }
    let mut x = 1;
    // Only the forward-backward error and M_edge.
    while !r.all && x < 1 + n8 {
        let e = _mm256_sqrt_ps(ld!(r.fb, x));
        let edge = edge8!(x);
        // SAFETY: x + 8 <= 1 + n8 <= wd - 1, inside every row slice.
        unsafe {
            _mm256_storeu_ps(r.fb.as_mut_ptr().add(x), e);
            _mm256_storeu_ps(r.edge.as_mut_ptr().add(x), edge);
        }
        x += 8;
    }
    while r.all && x < 1 + n8 {
        let e = _mm256_sqrt_ps(ld!(r.fb, x));
        let inside = ld!(r.conf, x);
        // Occluded unless in frame and e <= threshold (NaN: occluded).
        let vis = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(inside, zero),
            _mm256_cmp_ps::<_CMP_LE_OQ>(e, thr),
        );
        let bits = _mm256_movemask_ps(vis) as u32;
        for k in 0..8 {
            r.occ[x + k] = (bits >> k) & 1 == 0;
        }
        let q = _mm256_mul_ps(e, isig);
        let conf = _mm256_mul_ps(inside, exp8(_mm256_xor_ps(_mm256_mul_ps(q, q), neg)));
        let edge = edge8!(x);
        let (u, v) = (ld!(ru, x), ld!(rv, x));
        let m = _mm256_sqrt_ps(_mm256_fmadd_ps(v, v, _mm256_mul_ps(u, u)));
        let ex = exp8(_mm256_xor_ps(_mm256_mul_ps(kk, _mm256_sub_ps(m, tau)), neg));
        let high = _mm256_div_ps(one, _mm256_add_ps(one, ex));
        // SAFETY: x + 8 <= 1 + n8 <= wd - 1, inside every row slice.
        unsafe {
            _mm256_storeu_ps(r.fb.as_mut_ptr().add(x), e);
            _mm256_storeu_ps(r.conf.as_mut_ptr().add(x), conf);
            _mm256_storeu_ps(r.edge.as_mut_ptr().add(x), edge);
            _mm256_storeu_ps(r.high.as_mut_ptr().add(x), high);
            _mm256_storeu_ps(r.mag.as_mut_ptr().add(x), m);
        }
        x += 8;
    }
    masks_scalar(c, y, up, cu, dn, &mut r, 0, 1.min(wd));
    masks_scalar(c, y, up, cu, dn, &mut r, (1 + n8).min(wd), wd);
    if r.all {
        max_finite(&r.mag[..wd])
    } else {
        0.0
    }
}

/// `M_static = clamp(1 - |V| / max, 0, 1)` in place over `|V|` (1 everywhere when `max` is 0).
#[inline(always)]
fn static_from_mag(s: &mut [f32], max: f32) {
    if max > 0.0 {
        let inv = 1.0 / max;
        for v in s.iter_mut() {
            *v = (1.0 - *v * inv).clamp(0.0, 1.0);
        }
    } else {
        s.fill(1.0);
    }
}

avx2_copy!(static_from_mag, static_from_mag_avx2, (s: &mut [f32], max: f32));

/// An output array being filled: its own storage where it already has the size, else a new
/// uninitialized array that replaces it once every element is written (so fresh outputs are
/// not zeroed first: the pass writes each element once).
enum Dest<'a, T> {
    Reuse(&'a mut Array2<T>),
    Fresh(&'a mut Array2<T>, Array2<MaybeUninit<T>>),
}

impl<'a, T: Copy> Dest<'a, T> {
    fn new(a: &'a mut Array2<T>, h: usize, w: usize) -> Dest<'a, T> {
        if a.dim() == (h, w) && a.is_standard_layout() {
            Dest::Reuse(a)
        } else {
            Dest::Fresh(a, Array2::uninit((h, w)))
        }
    }

    /// The storage, row-major, to be written (never read).
    fn slice(&mut self) -> &mut [MaybeUninit<T>] {
        match self {
            Dest::Reuse(a) => {
                let s = a.as_slice_mut().expect("standard layout");
                // SAFETY: `MaybeUninit<T>` has `T`'s layout; only initialized values are
                // written through the view, so `a` stays valid.
                unsafe { &mut *(s as *mut [T] as *mut [MaybeUninit<T>]) }
            }
            Dest::Fresh(_, u) => u.as_slice_mut().expect("standard layout"),
        }
    }

    /// Puts a fresh array in place.
    ///
    /// # Safety
    /// Every element of [`Dest::slice`] has been written.
    unsafe fn done(self) {
        if let Dest::Fresh(a, u) = self {
            // SAFETY: the caller wrote every element.
            *a = unsafe { u.assume_init() };
        }
    }
}

/// Copies `src` into `dst` (same length; `T` plain data).
#[inline(always)]
fn put<T: Copy>(dst: &mut [MaybeUninit<T>], src: &[T]) {
    assert_eq!(dst.len(), src.len());
    // SAFETY: both ranges are `src.len()` values long and distinct (`dst` is an output
    // array, `src` scratch); writing initialized values into `MaybeUninit` storage is sound.
    unsafe { std::ptr::copy_nonoverlapping(src.as_ptr(), dst.as_mut_ptr() as *mut T, src.len()) };
}

/// One direction at full size `w x h`: the flow `v` (coarse, upsampled by `factor`) into
/// `flow` and its masks against the opposite flow `opp` (coarse, same size as `v`) into `m`.
/// Every element of `flow` and `m` is written; their storage is reused where the size fits
/// (new arrays are not zeroed first).
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish_direction(
    v: &CoarseFlow,
    opp: &CoarseFlow,
    w: usize,
    h: usize,
    factor: f32,
    o: &MaskOptions,
    flow: &mut FlowField,
    m: &mut FlowMasks,
) {
    let FlowMasks {
        occlusion,
        occlusion_confidence,
        fb_error,
        edge,
        high_motion,
        static_region,
    } = m;
    let all = o.set == MaskSet::All;
    if !all {
        // Not computed: 0 x 0 (their storage is given back).
        *occlusion = Array2::from_elem((0, 0), false);
        for a in [
            &mut *occlusion_confidence,
            &mut *high_motion,
            &mut *static_region,
        ] {
            *a = Array2::zeros((0, 0));
        }
    }
    let mut d_u = Dest::new(&mut flow.u, h, w);
    let mut d_v = Dest::new(&mut flow.v, h, w);
    let mut d_fb = Dest::new(fb_error, h, w);
    let mut d_edge = Dest::new(edge, h, w);
    let mut rest = all.then(|| {
        (
            Dest::new(occlusion, h, w),
            Dest::new(occlusion_confidence, h, w),
            Dest::new(high_motion, h, w),
            Dest::new(static_region, h, w),
        )
    });
    if w > 0 && h > 0 {
        let extra = rest
            .as_mut()
            .map(|(occ, conf, high, stat)| (occ.slice(), conf.slice(), high.slice(), stat.slice()));
        fill(
            v,
            opp,
            w,
            h,
            factor,
            o,
            [d_u.slice(), d_v.slice(), d_fb.slice(), d_edge.slice()],
            extra,
        );
    }
    // SAFETY: `fill` wrote every element (or there are none).
    unsafe {
        d_u.done();
        d_v.done();
        d_fb.done();
        d_edge.done();
        if let Some((occ, conf, high, stat)) = rest {
            occ.done();
            conf.done();
            high.done();
            stat.done();
        }
    }
}

/// Row `y` of every output: [`finish_row_fma`] where the CPU has AVX2 and FMA, else
/// [`finish_row`] (its AVX2 copy where there is AVX2).
#[inline(always)]
fn row(
    c: &Ctx,
    y: usize,
    up: (&[f32], &[f32]),
    cu: (&[f32], &[f32]),
    dn: (&[f32], &[f32]),
    r: Rows,
) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if c.o.cpu.fma() {
            // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
            return unsafe { finish_row_fma(c, y, up, cu, dn, r) };
        }
    }
    dispatch!(c.o.cpu, finish_row, finish_row_avx2, (c, y, up, cu, dn, r))
}

/// The outputs of [`fill`] beyond the flow, `fb` and `edge`: `occ`, `conf`, `high`, `static`.
type Extra<'a> = (
    &'a mut [MaybeUninit<bool>],
    &'a mut [MaybeUninit<f32>],
    &'a mut [MaybeUninit<f32>],
    &'a mut [MaybeUninit<f32>],
);

/// The pass of [`finish_direction`] into the outputs `[u, v, fb, edge]` and, where given,
/// `extra` (each `w h` long, `w, h >= 1`); writes every element of each.
#[allow(clippy::too_many_arguments)]
fn fill(
    v: &CoarseFlow,
    opp: &CoarseFlow,
    w: usize,
    h: usize,
    factor: f32,
    o: &MaskOptions,
    outs: [&mut [MaybeUninit<f32>]; 4],
    extra: Option<Extra<'_>>,
) {
    let (cw, ch) = (v.u.w, v.u.h);
    let n = cw * ch;
    // The unchecked gathers of `finish_row` rely on these lengths.
    assert!(
        v.v.data.len() == n && opp.u.data.len() == n && opp.v.data.len() == n,
        "coarse flows of one size"
    );
    let up = Upsampler::new(cw, ch, w, h, factor);
    let mut pairs = vec![0.0f32; 2 * (cw + 1) * (ch + 1)];
    for (yp, row) in pairs.chunks_exact_mut(2 * (cw + 1)).enumerate() {
        let yc = yp.min(ch - 1);
        for (xp, q) in row.chunks_exact_mut(2).enumerate() {
            let k = yc * cw + xp.min(cw - 1);
            q[0] = opp.u.data[k];
            q[1] = opp.v.data[k];
        }
    }
    let c = Ctx {
        w,
        h,
        ou: &opp.u.data,
        ov: &opp.v.data,
        pairs: &pairs,
        cw,
        ch,
        sx: cw as f32 / w as f32,
        sy: ch as f32 / h as f32,
        factor,
        o,
    };
    let bh = rows_per_task(w);
    // Every output row, computed in scratch rows and stored once (`|V|` in place of
    // `M_static`), and the largest |V|.
    let nb = bh * w;
    let [o_u, o_v, o_fb, o_edge] = outs;
    let all = extra.is_some();
    // The chunks of the optional outputs, one entry per chunk of the others either way.
    let nchunks = o_u.len().div_ceil(nb);
    let (extra_chunks, o_stat): (Vec<Option<Extra<'_>>>, _) = match extra {
        Some((occ, conf, high, stat)) => {
            // SAFETY (of the view below): `stat` is written through these chunks before
            // the M_static pass reads it.
            let stat_ptr: *mut [MaybeUninit<f32>] = stat;
            let chunks = occ
                .chunks_mut(nb)
                .zip(conf.chunks_mut(nb))
                .zip(high.chunks_mut(nb))
                .zip(unsafe { &mut *stat_ptr }.chunks_mut(nb))
                .map(|(((a, b), c), d)| Some((a, b, c, d)))
                .collect();
            (chunks, Some(stat_ptr))
        }
        None => ((0..nchunks).map(|_| None).collect(), None),
    };
    let max = o_u
        .par_chunks_mut(nb)
        .zip(o_v.par_chunks_mut(nb))
        .zip(o_fb.par_chunks_mut(nb))
        .zip(o_edge.par_chunks_mut(nb))
        .zip(extra_chunks.into_par_iter())
        .enumerate()
        .map(|(bi, ((((bu, bv), bf), be), mut bx))| {
            // Full-size flow rows y - 1, y, y + 1 in a ring of three (row r in slot r % 3).
            let mut ring: [(Vec<f32>, Vec<f32>); 3] =
                std::array::from_fn(|_| (vec![0.0f32; w], vec![0.0f32; w]));
            let mut have = [usize::MAX; 3];
            let mut tmp = vec![0.0f32; cw];
            let mut fill = |ring: &mut [(Vec<f32>, Vec<f32>); 3], r: usize| {
                if have[r % 3] != r {
                    let (a, b) = &mut ring[r % 3];
                    up.row(v.u, r, &mut tmp, a);
                    up.row(v.v, r, &mut tmp, b);
                    have[r % 3] = r;
                }
            };
            // Scratch rows: conf, fb, edge, high, |V| -> M_static, and the occlusion flags (the
            // flow rows are stored from the ring).
            let mut sc: [Vec<f32>; 5] = std::array::from_fn(|_| vec![0.0f32; w]);
            let mut so = vec![false; w];
            let rows = bu.len() / w;
            let mut best = 0.0f32;
            for i in 0..rows {
                let y = bi * bh + i;
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                fill(&mut ring, yu);
                fill(&mut ring, y);
                fill(&mut ring, yd);
                let pick = |r: usize| (&ring[r % 3].0[..], &ring[r % 3].1[..]);
                let [s_conf, s_fb, s_edge, s_high, s_stat] = &mut sc;
                let rr = Rows {
                    occ: &mut so,
                    conf: s_conf,
                    fb: s_fb,
                    edge: s_edge,
                    high: s_high,
                    mag: s_stat,
                    all,
                };
                let (pu, pc, pd) = (pick(yu), pick(y), pick(yd));
                let m = row(&c, y, pu, pc, pd, rr);
                best = best.max(m);
                let s = i * w..(i + 1) * w;
                put(&mut bu[s.clone()], pc.0);
                put(&mut bv[s.clone()], pc.1);
                put(&mut bf[s.clone()], s_fb);
                put(&mut be[s.clone()], s_edge);
                if let Some((bo, bc, bhm, bs)) = &mut bx {
                    put(&mut bo[s.clone()], &so);
                    put(&mut bc[s.clone()], s_conf);
                    put(&mut bhm[s.clone()], s_high);
                    put(&mut bs[s], s_stat);
                }
            }
            best
        })
        .reduce(|| 0.0f32, f32::max);
    if let Some(stat) = o_stat {
        // SAFETY: the pass above wrote every element of `stat` (through its chunks, which
        // are gone now).
        let stat = unsafe { &mut *(stat as *mut [f32]) };
        stat.par_chunks_mut(nb)
            .for_each(|s| dispatch!(o.cpu, static_from_mag, static_from_mag_avx2, (s, max)));
    }
}
