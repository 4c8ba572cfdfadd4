//! Dense Inverse Search, one pyramid scale: inverse compositional Gauss-Newton on mean-normalized
//! square patches laid on a stride (Kroeger et al. 2016, sec. 2.1, eqs. 1-3), optional spatial
//! propagation between neighbouring patches, and densification by weighted patch averaging
//! (sec. 2.2, eq. 4: weight `1 / max(1, |I1(x + u_i) - I0(x)|)`).
//!
//! In the inverse compositional form the Hessian `H = sum grad T grad T^T` of the reference patch
//! `T` does not depend on the flow, so it is inverted once per patch; each iteration samples the
//! target patch bilinearly (translation only: the four bilinear weights are the same for every
//! pixel of the patch) and needs only the sums `sum W`, `sum gx W`, `sum gy W` (plus `sum W^2`,
//! `sum W T` for the SSD). The patch size is a const generic so the row loops vectorize.
//!
//! Every fast kernel here has a plain reference (`reference_*`) used by the tests.

use crate::cpu::CpuLevel;

use super::plane::{floor_fast, Padded, Plane};
use rayon::prelude::*;

/// Patch origins along one axis: `0, s, 2s, ...` and always `n - p` last, so every pixel is
/// covered. Empty when `n < p`.
pub(crate) fn positions(n: usize, p: usize, s: usize) -> Vec<usize> {
    if n < p {
        return Vec::new();
    }
    let last = n - p;
    let mut v: Vec<usize> = (0..last).step_by(s).collect();
    v.push(last);
    v
}

/// The patch grid of one scale.
#[derive(Clone, Debug)]
pub(crate) struct Grid {
    pub p: usize,
    pub xs: Vec<usize>,
    pub ys: Vec<usize>,
}

impl Grid {
    pub fn new(w: usize, h: usize, p: usize, s: usize) -> Grid {
        Grid {
            p,
            xs: positions(w, p, s),
            ys: positions(h, p, s),
        }
    }
    pub fn len(&self) -> usize {
        self.xs.len() * self.ys.len()
    }
}

/// The images of one scale as the search needs them.
pub(crate) struct LevelImages<'a> {
    /// Reference image (patches are taken from here).
    pub i0: &'a Plane,
    /// Sobel derivatives of `i0`.
    pub gx: &'a Plane,
    pub gy: &'a Plane,
    /// Target image, replicate-padded by at least the patch size.
    pub i1: &'a Padded,
}

/// Bounds of a patch's top-left position in the target so the padded sampling stays inside.
#[inline]
fn pos_bounds(i1: &Padded, p: usize) -> (f32, f32, f32, f32) {
    let pad = i1.pad as f32;
    (
        -pad,
        (i1.w + i1.pad - p - 1) as f32,
        -pad,
        (i1.h + i1.pad - p - 1) as f32,
    )
}

/// Clamps a flow so the displaced patch at (x0, y0) stays sampleable.
#[inline]
fn clamp_flow(i1: &Padded, p: usize, x0: usize, y0: usize, u: f32, v: f32) -> (f32, f32) {
    let (xl, xh, yl, yh) = pos_bounds(i1, p);
    let u = if u.is_finite() { u } else { 0.0 };
    let v = if v.is_finite() { v } else { 0.0 };
    (
        u.clamp(xl - x0 as f32, xh - x0 as f32),
        v.clamp(yl - y0 as f32, yh - y0 as f32),
    )
}

/// A prepared reference patch.
struct Template<const P: usize> {
    /// Mean-normalized intensities.
    t: [[f32; P]; P],
    gx: [[f32; P]; P],
    gy: [[f32; P]; P],
    /// Inverse Hessian [a b; b c] stored as (a, b, c).
    hinv: [f32; 3],
    sgx: f32,
    sgy: f32,
    sgxt: f32,
    sgyt: f32,
    stt: f32,
    /// False for texture-less patches (singular Hessian): no Gauss-Newton steps.
    ok: bool,
}

impl<const P: usize> Template<P> {
    /// All sums 0, no texture (filled by [`prepare`]).
    #[inline(always)]
    fn zeroed() -> Template<P> {
        Template {
            t: [[0.0; P]; P],
            gx: [[0.0; P]; P],
            gy: [[0.0; P]; P],
            hinv: [0.0; 3],
            sgx: 0.0,
            sgy: 0.0,
            sgxt: 0.0,
            sgyt: 0.0,
            stt: 0.0,
            ok: false,
        }
    }
}

#[inline(always)]
fn prepare<const P: usize, const F: bool>(lv: &LevelImages, x0: usize, y0: usize) -> Template<P> {
    #[cfg(target_arch = "x86_64")]
    if F && P == 8 {
        // SAFETY: `F` is only set by the AVX2 + FMA entry points, after `CpuLevel::fma()`.
        return unsafe { prepare8_fma::<P>(lv, x0, y0) };
    }
    let w = lv.i0.w;
    let mut tp = Template::<P>::zeroed();
    let mut sum = 0.0f32;
    let (mut hxx, mut hxy, mut hyy) = (0.0f32, 0.0f32, 0.0f32);
    for i in 0..P {
        let o = (y0 + i) * w + x0;
        let r = &lv.i0.data[o..o + P];
        let gxr = &lv.gx.data[o..o + P];
        let gyr = &lv.gy.data[o..o + P];
        for j in 0..P {
            tp.t[i][j] = r[j];
            tp.gx[i][j] = gxr[j];
            tp.gy[i][j] = gyr[j];
            sum += r[j];
            hxx += gxr[j] * gxr[j];
            hxy += gxr[j] * gyr[j];
            hyy += gyr[j] * gyr[j];
            tp.sgx += gxr[j];
            tp.sgy += gyr[j];
        }
    }
    let mean = sum / (P * P) as f32;
    for i in 0..P {
        for j in 0..P {
            let t = tp.t[i][j] - mean;
            tp.t[i][j] = t;
            tp.sgxt += tp.gx[i][j] * t;
            tp.sgyt += tp.gy[i][j] * t;
            tp.stt += t * t;
        }
    }
    let det = hxx * hyy - hxy * hxy;
    // Intensities are in [0, 255]; a patch whose gradient energy is this small has no texture.
    if det > 1e-6 * (P * P) as f32 && det.is_finite() {
        tp.hinv = [hyy / det, -hxy / det, hxx / det];
        tp.ok = true;
    }
    tp
}

/// `[sum W, sum gx W, sum gy W, sum W^2, sum W T]` of the target patch at top-left (xw, yw).
/// `G` false: the gradient sums are not needed (an SSD only); the FMA kernel then leaves them
/// 0 (each other sum is the same either way).
#[inline(always)]
fn sums<const P: usize, const F: bool, const G: bool>(
    tp: &Template<P>,
    i1: &Padded,
    xw: f32,
    yw: f32,
) -> [f32; 5] {
    #[cfg(target_arch = "x86_64")]
    if F && P == 8 {
        // SAFETY: `F` is only set by the AVX2 + FMA entry points, after `CpuLevel::fma()`.
        if let Some(s) = unsafe { sums8_fma::<P, G>(tp, i1, xw, yw) } {
            return s;
        }
    }
    let xf = floor_fast(xw);
    let yf = floor_fast(yw);
    let fx = xw - xf;
    let fy = yw - yf;
    let w00 = (1.0 - fx) * (1.0 - fy);
    let w01 = fx * (1.0 - fy);
    let w10 = (1.0 - fx) * fy;
    let w11 = fx * fy;
    let base = (yf as isize + i1.pad as isize) as usize * i1.stride
        + (xf as isize + i1.pad as isize) as usize;
    let mut aw = [0.0f32; P];
    let mut agx = [0.0f32; P];
    let mut agy = [0.0f32; P];
    let mut aww = [0.0f32; P];
    let mut awt = [0.0f32; P];
    let d = &i1.data;
    let mut r0 = &d[base..base + P + 1];
    for i in 0..P {
        let o1 = base + (i + 1) * i1.stride;
        let r1 = &d[o1..o1 + P + 1];
        let (tr, gxr, gyr) = (&tp.t[i], &tp.gx[i], &tp.gy[i]);
        for j in 0..P {
            let wv = w00 * r0[j] + w01 * r0[j + 1] + w10 * r1[j] + w11 * r1[j + 1];
            aw[j] += wv;
            agx[j] += gxr[j] * wv;
            agy[j] += gyr[j] * wv;
            aww[j] += wv * wv;
            awt[j] += tr[j] * wv;
        }
        r0 = r1;
    }
    [
        aw.iter().sum(),
        agx.iter().sum(),
        agy.iter().sum(),
        aww.iter().sum(),
        awt.iter().sum(),
    ]
}

/// SSD between the mean-normalized target patch and the template, from the sums.
#[inline(always)]
fn ssd_of<const P: usize>(tp: &Template<P>, s: &[f32; 5]) -> f32 {
    let n = (P * P) as f32;
    let m = s[0] / n;
    (s[3] - n * m * m - 2.0 * s[4] + tp.stt).max(0.0)
}

/// Horizontal sums of five 8-lane vectors: `[sum a, sum b, sum c, sum d, sum e]`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn hsum5(
    a: std::arch::x86_64::__m256,
    b: std::arch::x86_64::__m256,
    c: std::arch::x86_64::__m256,
    d: std::arch::x86_64::__m256,
    e: std::arch::x86_64::__m256,
) -> [f32; 5] {
    use std::arch::x86_64::*;
    // SAFETY (whole body): AVX2 is enabled in every caller.
    unsafe {
        let ab = _mm256_hadd_ps(a, b);
        let cd = _mm256_hadd_ps(c, d);
        let abcd = _mm256_hadd_ps(ab, cd);
        let q = _mm_add_ps(
            _mm256_castps256_ps128(abcd),
            _mm256_extractf128_ps::<1>(abcd),
        );
        let e4 = _mm_add_ps(_mm256_castps256_ps128(e), _mm256_extractf128_ps::<1>(e));
        let e2 = _mm_add_ps(e4, _mm_movehl_ps(e4, e4));
        let e1 = _mm_add_ss(e2, _mm_movehdup_ps(e2));
        let mut out = [0.0f32; 5];
        _mm_storeu_ps(out.as_mut_ptr(), q);
        out[4] = _mm_cvtss_f32(e1);
        out
    }
}

/// [`sums`] of an 8 x 8 template with AVX2 + FMA: one row of the patch per step, the four
/// bilinear taps as two unaligned row loads each. `None` where the rows would leave the padded
/// target (never for a flow from `clamp_flow`; the caller then takes the plain form).
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn sums8_fma<const P: usize, const G: bool>(
    tp: &Template<P>,
    i1: &Padded,
    xw: f32,
    yw: f32,
) -> Option<[f32; 5]> {
    use std::arch::x86_64::*;
    debug_assert_eq!(P, 8);
    let xf = floor_fast(xw);
    let yf = floor_fast(yw);
    let fx = xw - xf;
    let fy = yw - yf;
    let row = yf as isize + i1.pad as isize;
    let col = xf as isize + i1.pad as isize;
    if row < 0 || col < 0 {
        return None;
    }
    let base = row as usize * i1.stride + col as usize;
    // The last tap read: row base + 8 strides, columns up to + 8 (9 floats from the row start).
    if base + 8 * i1.stride + 9 > i1.data.len() {
        return None;
    }
    let (t, gx, gy) = (
        tp.t.as_flattened(),
        tp.gx.as_flattened(),
        tp.gy.as_flattened(),
    );
    let d = i1.data.as_ptr();
    // SAFETY (whole body): the bounds were checked above (rows base .. base + 8 strides, 9
    // floats each); the template planes are 64 floats; AVX2 and FMA per the contract.
    unsafe {
        let w00 = _mm256_set1_ps((1.0 - fx) * (1.0 - fy));
        let w01 = _mm256_set1_ps(fx * (1.0 - fy));
        let w10 = _mm256_set1_ps((1.0 - fx) * fy);
        let w11 = _mm256_set1_ps(fx * fy);
        let mut r0 = _mm256_loadu_ps(d.add(base));
        let mut r0s = _mm256_loadu_ps(d.add(base + 1));
        let mut aw = _mm256_setzero_ps();
        let mut agx = aw;
        let mut agy = aw;
        let mut aww = aw;
        let mut awt = aw;
        for i in 0..8 {
            let o1 = base + (i + 1) * i1.stride;
            let r1 = _mm256_loadu_ps(d.add(o1));
            let r1s = _mm256_loadu_ps(d.add(o1 + 1));
            let top = _mm256_fmadd_ps(w01, r0s, _mm256_mul_ps(w00, r0));
            let wv = _mm256_fmadd_ps(w11, r1s, _mm256_fmadd_ps(w10, r1, top));
            aw = _mm256_add_ps(aw, wv);
            if G {
                agx = _mm256_fmadd_ps(_mm256_loadu_ps(gx.as_ptr().add(8 * i)), wv, agx);
                agy = _mm256_fmadd_ps(_mm256_loadu_ps(gy.as_ptr().add(8 * i)), wv, agy);
            }
            aww = _mm256_fmadd_ps(wv, wv, aww);
            awt = _mm256_fmadd_ps(_mm256_loadu_ps(t.as_ptr().add(8 * i)), wv, awt);
            r0 = r1;
            r0s = r1s;
        }
        Some(hsum5(aw, agx, agy, aww, awt))
    }
}

/// [`prepare`] of an 8 x 8 template with AVX2 + FMA (the same quantities, summed over 8 lanes).
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn prepare8_fma<const P: usize>(lv: &LevelImages, x0: usize, y0: usize) -> Template<P> {
    use std::arch::x86_64::*;
    debug_assert_eq!(P, 8);
    let w = lv.i0.w;
    let mut tp = Template::<P>::zeroed();
    // Checked once: the patch's last row ends inside every plane.
    let last = (y0 + 7) * w + x0 + 8;
    assert!(
        x0 + 8 <= w
            && last <= lv.i0.data.len()
            && last <= lv.gx.data.len()
            && last <= lv.gy.data.len()
    );
    let (pi, px, py) = (
        lv.i0.data.as_ptr(),
        lv.gx.data.as_ptr(),
        lv.gy.data.as_ptr(),
    );
    let t = tp.t.as_flattened_mut().as_mut_ptr();
    let gxo = tp.gx.as_flattened_mut().as_mut_ptr();
    let gyo = tp.gy.as_flattened_mut().as_mut_ptr();
    // SAFETY (whole body): rows y0..y0 + 8, columns x0..x0 + 8 are inside the planes (asserted
    // above); the template planes hold 64 floats; AVX2 and FMA per the contract.
    unsafe {
        let z = _mm256_setzero_ps();
        let (mut sum, mut hxx, mut hxy, mut hyy, mut sgx, mut sgy) = (z, z, z, z, z, z);
        let mut rows = [z; 8];
        for (i, slot) in rows.iter_mut().enumerate() {
            let o = (y0 + i) * w + x0;
            let r = _mm256_loadu_ps(pi.add(o));
            let a = _mm256_loadu_ps(px.add(o));
            let b = _mm256_loadu_ps(py.add(o));
            *slot = r;
            _mm256_storeu_ps(gxo.add(8 * i), a);
            _mm256_storeu_ps(gyo.add(8 * i), b);
            sum = _mm256_add_ps(sum, r);
            hxx = _mm256_fmadd_ps(a, a, hxx);
            hxy = _mm256_fmadd_ps(a, b, hxy);
            hyy = _mm256_fmadd_ps(b, b, hyy);
            sgx = _mm256_add_ps(sgx, a);
            sgy = _mm256_add_ps(sgy, b);
        }
        let s1 = hsum5(sum, hxx, hxy, hyy, sgx);
        let s2 = hsum5(sgy, z, z, z, z);
        let mean = _mm256_set1_ps(s1[0] / 64.0);
        let (mut sgxt, mut sgyt, mut stt) = (z, z, z);
        for (i, r) in rows.iter().enumerate() {
            let tv = _mm256_sub_ps(*r, mean);
            _mm256_storeu_ps(t.add(8 * i), tv);
            sgxt = _mm256_fmadd_ps(_mm256_loadu_ps(gxo.add(8 * i)), tv, sgxt);
            sgyt = _mm256_fmadd_ps(_mm256_loadu_ps(gyo.add(8 * i)), tv, sgyt);
            stt = _mm256_fmadd_ps(tv, tv, stt);
        }
        let s3 = hsum5(sgxt, sgyt, stt, z, z);
        let (hxx, hxy, hyy) = (s1[1], s1[2], s1[3]);
        tp.sgx = s1[4];
        tp.sgy = s2[0];
        tp.sgxt = s3[0];
        tp.sgyt = s3[1];
        tp.stt = s3[2];
        let det = hxx * hyy - hxy * hxy;
        // The same texture test as `prepare`.
        if det > 1e-6 * 64.0 && det.is_finite() {
            tp.hinv = [hyy / det, -hxy / det, hxx / det];
            tp.ok = true;
        }
    }
    tp
}

/// SSD of the template at flow (u, v) (after clamping).
#[inline(always)]
fn eval<const P: usize, const F: bool>(
    tp: &Template<P>,
    i1: &Padded,
    x0: usize,
    y0: usize,
    u: f32,
    v: f32,
) -> (f32, f32, f32) {
    let (u, v) = clamp_flow(i1, P, x0, y0, u, v);
    let s = sums::<P, F, false>(tp, i1, x0 as f32 + u, y0 as f32 + v);
    (u, v, ssd_of(tp, &s))
}

/// Gauss-Newton from (u, v): returns the last iterate (clamped). Stops early once a step is
/// below 0.01 px. (Returning the lowest-SSD iterate instead biases sub-pixel flow towards whole
/// pixels: bilinear sampling blurs the target least at integer offsets.)
#[inline(always)]
fn descend_flow<const P: usize, const F: bool>(
    tp: &Template<P>,
    i1: &Padded,
    x0: usize,
    y0: usize,
    u: f32,
    v: f32,
    iters: usize,
) -> (f32, f32) {
    let (mut u, mut v) = clamp_flow(i1, P, x0, y0, u, v);
    let n = (P * P) as f32;
    if tp.ok {
        for _ in 0..iters {
            let s = sums::<P, F, true>(tp, i1, x0 as f32 + u, y0 as f32 + v);
            let m = s[0] / n;
            let bx = s[1] - m * tp.sgx - tp.sgxt;
            let by = s[2] - m * tp.sgy - tp.sgyt;
            let du = tp.hinv[0] * bx + tp.hinv[1] * by;
            let dv = tp.hinv[1] * bx + tp.hinv[2] * by;
            let (nu, nv) = clamp_flow(i1, P, x0, y0, u - du, v - dv);
            u = nu;
            v = nv;
            if du * du + dv * dv < 1e-4 {
                break;
            }
        }
    }
    (u, v)
}

/// [`descend_flow`] and the SSD at its result.
#[inline(always)]
fn descend<const P: usize, const F: bool>(
    tp: &Template<P>,
    i1: &Padded,
    x0: usize,
    y0: usize,
    u: f32,
    v: f32,
    iters: usize,
) -> (f32, f32, f32) {
    let (u, v) = descend_flow::<P, F>(tp, i1, x0, y0, u, v, iters);
    eval::<P, F>(tp, i1, x0, y0, u, v)
}

/// A patch whose SSD at its flow is above this fraction of its own energy (`sum T^2` of the
/// mean-normalized template) is not explained by that flow: [`wide_search`] looks further.
const POOR_FIT: f32 = 0.5;
/// A wide-search result replaces the flow only if its SSD is below this fraction of the old,
/// below [`WIDE_FIT`] of the template's energy (it explains the patch well, not just better),
/// and below [`WIDE_UNIQUE`] of the best SSD found farther than 4 pixels from it (no look-alike
/// elsewhere: repeated texture and occluded patches, which have no true match, stay as they
/// were).
const WIDE_GAIN: f32 = 0.5;
const WIDE_FIT: f32 = 0.2;
const WIDE_UNIQUE: f32 = 0.5;
/// Templates with less energy than this per pixel (intensity levels squared) are too flat to
/// be matched reliably far away.
const WIDE_MIN_ENERGY: f32 = 16.0;

/// Exhaustive search for the patches the coarse-to-fine flow does not explain: every patch of
/// the grid whose SSD at `found[k]` is above [`POOR_FIT`] of its energy is matched at every
/// displacement within `radius` pixels of zero (on a 2-pixel lattice, then the best point's
/// 3x3 neighbourhood), refined by Gauss-Newton, and takes the result where it at least halves
/// the SSD. Returns how many patches changed. This finds motions far beyond the pyramid's reach
/// (an object crossing the frame) at the cost of the poorly fitting patches only.
pub(crate) fn wide_search(
    lv: &LevelImages,
    grid: &Grid,
    found: &mut [[f32; 2]],
    radius: usize,
    iters: usize,
    cpu: CpuLevel,
) -> usize {
    match grid.p {
        4 => wide_search_p::<4>(lv, grid, found, radius, iters, cpu),
        8 => wide_search_p::<8>(lv, grid, found, radius, iters, cpu),
        12 => wide_search_p::<12>(lv, grid, found, radius, iters, cpu),
        16 => wide_search_p::<16>(lv, grid, found, radius, iters, cpu),
        p => unreachable!("patch size {p} is rejected by FlowOptions::validate"),
    }
}

/// One patch of [`wide_search`]: the new flow where it is found.
#[inline(always)]
fn wide_patch<const P: usize, const F: bool>(
    lv: &LevelImages,
    x0: usize,
    y0: usize,
    cur: [f32; 2],
    radius: isize,
    iters: usize,
) -> Option<[f32; 2]> {
    let tp = prepare::<P, F>(lv, x0, y0);
    if tp.stt < WIDE_MIN_ENERGY * (P * P) as f32 {
        return None;
    }
    let now = eval::<P, F>(&tp, lv.i1, x0, y0, cur[0], cur[1]);
    if now.2 <= POOR_FIT * tp.stt {
        return None;
    }
    let mut best = (f32::MAX, 0isize, 0isize);
    let probe = |du: isize, dv: isize, best: &mut (f32, isize, isize)| {
        let e = eval::<P, F>(&tp, lv.i1, x0, y0, du as f32, dv as f32);
        // `eval` clamps to the sampleable area: only unclamped positions count.
        if e.0 == du as f32 && e.1 == dv as f32 && e.2 < best.0 {
            *best = (e.2, du, dv);
        }
    };
    // The lattice scan keeps the SSDs to find the best one away from the winner afterwards.
    let mut lattice = Vec::with_capacity((radius as usize + 1).pow(2));
    for dv in (-radius..=radius).step_by(2) {
        for du in (-radius..=radius).step_by(2) {
            let e = eval::<P, F>(&tp, lv.i1, x0, y0, du as f32, dv as f32);
            if e.0 == du as f32 && e.1 == dv as f32 {
                lattice.push((e.2, du, dv));
                if e.2 < best.0 {
                    best = (e.2, du, dv);
                }
            }
        }
    }
    if best.0 == f32::MAX {
        return None;
    }
    let rival = lattice
        .iter()
        .filter(|&&(_, du, dv)| (du - best.1).abs() > 4 || (dv - best.2).abs() > 4)
        .map(|&(e, _, _)| e)
        .fold(f32::MAX, f32::min);
    if best.0 > WIDE_UNIQUE * rival {
        return None;
    }
    let (cu, cv) = (best.1, best.2);
    for dv in cv - 1..=cv + 1 {
        for du in cu - 1..=cu + 1 {
            probe(du, dv, &mut best);
        }
    }
    let res = descend::<P, F>(&tp, lv.i1, x0, y0, best.1 as f32, best.2 as f32, iters);
    let cand = if res.2 <= best.0 {
        res
    } else {
        (best.1 as f32, best.2 as f32, best.0)
    };
    (cand.2 < WIDE_GAIN * now.2 && cand.2 < WIDE_FIT * tp.stt).then_some([cand.0, cand.1])
}

#[inline(always)]
fn wide_rows<const P: usize, const F: bool>(
    lv: &LevelImages,
    grid: &Grid,
    r0: usize,
    rows: &mut [[f32; 2]],
    radius: isize,
    iters: usize,
) -> usize {
    let nc = grid.xs.len();
    let mut changed = 0;
    for (r, row) in rows.chunks_mut(nc).enumerate() {
        let y0 = grid.ys[r0 + r];
        for (c, f) in row.iter_mut().enumerate() {
            if let Some(n) = wide_patch::<P, F>(lv, grid.xs[c], y0, *f, radius, iters) {
                *f = n;
                changed += 1;
            }
        }
    }
    changed
}

/// [`wide_rows`] compiled with AVX2 enabled (same values; see [`super::simd`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn wide_rows_avx2<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    r0: usize,
    rows: &mut [[f32; 2]],
    radius: isize,
    iters: usize,
) -> usize {
    wide_rows::<P, false>(lv, grid, r0, rows, radius, iters)
}

/// [`wide_rows`] with AVX2 and the FMA patch kernels ([`sums8_fma`], [`prepare8_fma`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn wide_rows_fma<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    r0: usize,
    rows: &mut [[f32; 2]],
    radius: isize,
    iters: usize,
) -> usize {
    wide_rows::<P, true>(lv, grid, r0, rows, radius, iters)
}

fn wide_search_p<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    found: &mut [[f32; 2]],
    radius: usize,
    iters: usize,
    cpu: CpuLevel,
) -> usize {
    let nc = grid.xs.len();
    if nc == 0 || grid.ys.is_empty() {
        return 0;
    }
    let radius = radius as isize;
    found
        .par_chunks_mut(nc)
        .enumerate()
        .map(|(r, rows)| {
            #[cfg(target_arch = "x86_64")]
            {
                if cpu.fma() {
                    // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                    return unsafe { wide_rows_fma::<P>(lv, grid, r, rows, radius, iters) };
                }
                if cpu.avx2() {
                    // SAFETY: `avx2()` checked that the CPU supports AVX2.
                    return unsafe { wide_rows_avx2::<P>(lv, grid, r, rows, radius, iters) };
                }
            }
            let _ = cpu;
            wide_rows::<P, false>(lv, grid, r, rows, radius, iters)
        })
        .sum()
}

/// A candidate-search result replaces the flow only if its SSD is below this fraction of the
/// template's energy and below [`SEED_GAIN`] of the old SSD. Looser than the wide search's
/// [`WIDE_FIT`] / [`WIDE_GAIN`]: a seed is evidence of its own (a verified match nearby), and
/// the translation-only patch of a rotating or scaling layer never fits as well as a still one.
const SEED_FIT: f32 = 0.4;
const SEED_GAIN: f32 = 0.7;
/// Seeds whose point lies within this many patch sizes of a patch's centre are its candidates.
const SEED_REACH: f32 = 2.0;
/// At most this many (the nearest) seeds are tried per patch.
const SEED_MAX: usize = 8;
/// A seed flow is tried only where at least this many seeds within reach agree with it (within
/// `1 + SEED_SLOPE d` pixels in each component, `d` the distance between the two seeds' points):
/// one stray match moves nothing.
const SEED_SUPPORT: usize = 2;
/// How much two seeds' flows may differ per pixel between their points and still support each
/// other: matches on one rotating or scaling layer differ by about (angle + scale change) times
/// their distance (0.3: up to ~17 degrees or 30% between keyframes; with 0, seeds had to agree
/// within a pixel, and a layer turning 28 degrees kept few: docs/TUNING.md "Seed support").
const SEED_SLOPE: f32 = 0.3;
/// ... and only where it differs from the patch's flow by at least half a patch side: nearer
/// flows are the Gauss-Newton search's business, the seeds are for jumps it cannot make.
const SEED_JUMP: f32 = 0.5;

/// Seed flows (from sparse matches) bucketed by position, for [`candidate_search`].
pub(crate) struct Seeds {
    cell: f32,
    nx: usize,
    ny: usize,
    /// `(x, y, u, v)` per bucket, pixels of the search scale.
    buckets: Vec<Vec<[f32; 4]>>,
}

impl Seeds {
    /// Buckets `pts` (`(x, y, u, v)`, pixels of a `w x h` scale) for patches of side `p`.
    pub fn new(pts: &[[f32; 4]], w: usize, h: usize, p: usize) -> Seeds {
        let cell = Seeds::reach(p);
        let nx = (w as f32 / cell).ceil().max(1.0) as usize;
        let ny = (h as f32 / cell).ceil().max(1.0) as usize;
        let mut buckets = vec![Vec::new(); nx * ny];
        for s in pts {
            if !(s.iter().all(|v| v.is_finite())) {
                continue;
            }
            let bx = ((s[0] / cell).max(0.0) as usize).min(nx - 1);
            let by = ((s[1] / cell).max(0.0) as usize).min(ny - 1);
            buckets[by * nx + bx].push(*s);
        }
        Seeds {
            cell,
            nx,
            ny,
            buckets,
        }
    }

    /// How far (pixels of the search scale) a seed reaches for patches of side `p`.
    pub fn reach(p: usize) -> f32 {
        SEED_REACH * p as f32
    }

    /// The flows of the (at most [`SEED_MAX`]) nearest seeds within reach of `(cx, cy)`,
    /// nearest first (ties by flow, so the order is fixed), without near-duplicates.
    fn near(&self, cx: f32, cy: f32) -> Vec<[f32; 2]> {
        let bx = (cx / self.cell).max(0.0) as isize;
        let by = (cy / self.cell).max(0.0) as isize;
        let mut c: Vec<(f32, [f32; 2], [f32; 2])> = Vec::new();
        for y in by - 1..=by + 1 {
            for x in bx - 1..=bx + 1 {
                if x < 0 || y < 0 || x as usize >= self.nx || y as usize >= self.ny {
                    continue;
                }
                for s in &self.buckets[y as usize * self.nx + x as usize] {
                    let d2 = (s[0] - cx).powi(2) + (s[1] - cy).powi(2);
                    if d2 <= self.cell * self.cell {
                        c.push((d2, [s[2], s[3]], [s[0], s[1]]));
                    }
                }
            }
        }
        c.sort_by(|a, b| {
            a.0.total_cmp(&b.0)
                .then(a.1[0].total_cmp(&b.1[0]))
                .then(a.1[1].total_cmp(&b.1[1]))
        });
        let mut out: Vec<[f32; 2]> = Vec::with_capacity(SEED_MAX);
        for &(_, f, p) in &c {
            if c.iter()
                .filter(|g| {
                    let tol = 1.0 + SEED_SLOPE * (g.2[0] - p[0]).hypot(g.2[1] - p[1]);
                    (g.1[0] - f[0]).abs() <= tol && (g.1[1] - f[1]).abs() <= tol
                })
                .count()
                < SEED_SUPPORT
            {
                continue;
            }
            if out.len() == SEED_MAX {
                break;
            }
            if out
                .iter()
                .all(|g| (g[0] - f[0]).abs() > 0.5 || (g[1] - f[1]).abs() > 0.5)
            {
                out.push(f);
            }
        }
        out
    }
}

/// Whether patch (x0, y0) with flow `cur` is badly explained (as [`wide_patch`] decides).
#[inline(always)]
fn poor_patch<const P: usize, const F: bool>(
    lv: &LevelImages,
    x0: usize,
    y0: usize,
    cur: [f32; 2],
) -> bool {
    let tp = prepare::<P, F>(lv, x0, y0);
    tp.stt >= WIDE_MIN_ENERGY * (P * P) as f32
        && eval::<P, F>(&tp, lv.i1, x0, y0, cur[0], cur[1]).2 > POOR_FIT * tp.stt
}

/// One patch of [`candidate_search`]: the best seed flow after Gauss-Newton, where it explains
/// the patch well enough and clearly better than its flow ([`SEED_FIT`], [`SEED_GAIN`]).
#[inline(always)]
fn seed_patch<const P: usize, const F: bool>(
    lv: &LevelImages,
    x0: usize,
    y0: usize,
    cur: [f32; 2],
    seeds: &Seeds,
    iters: usize,
) -> Option<[f32; 2]> {
    let tp = prepare::<P, F>(lv, x0, y0);
    let now = eval::<P, F>(&tp, lv.i1, x0, y0, cur[0], cur[1]);
    let half = (P / 2) as f32;
    let mut best = (0.0f32, 0.0f32, f32::MAX);
    let jump = SEED_JUMP * P as f32;
    for f in seeds.near(x0 as f32 + half, y0 as f32 + half) {
        if (f[0] - cur[0]).hypot(f[1] - cur[1]) < jump {
            continue;
        }
        let r = descend::<P, F>(&tp, lv.i1, x0, y0, f[0], f[1], iters);
        if r.2 < best.2 {
            best = r;
        }
    }
    if best.2 < f32::MAX && !(best.2 < SEED_GAIN * now.2 && best.2 < SEED_FIT * tp.stt) {
        // The translation-only fit of a turning or scaling layer's patch fails even from the
        // right start: refine the best start with an affine patch warp, keep its centre flow.
        if let Some(a) = affine_fit::<P>(&tp, lv.i1, x0, y0, [best.0, best.1], AFFINE_ITERS) {
            if a.2 < best.2 {
                best = a;
            }
        }
    }
    (best.2 < SEED_GAIN * now.2 && best.2 < SEED_FIT * tp.stt).then_some([best.0, best.1])
}

/// Gauss-Newton iterations of [`affine_fit`].
const AFFINE_ITERS: usize = 10;

/// Bilinear sample of the padded target at image position (x, y), clamped into the padding.
#[inline(always)]
fn padded_bilinear(i1: &Padded, x: f32, y: f32) -> f32 {
    let pad = i1.pad as f32;
    let xs = (x + pad).clamp(0.0, (i1.stride - 1) as f32 - 1e-3);
    let ys = (y + pad).clamp(0.0, (i1.h + 2 * i1.pad - 1) as f32 - 1e-3);
    let (xf, yf) = (xs.floor(), ys.floor());
    let (fx, fy) = (xs - xf, ys - yf);
    let (xi, yi) = (xf as usize, yf as usize);
    let xi1 = (xi + 1).min(i1.stride - 1);
    let yi1 = (yi + 1).min(i1.h + 2 * i1.pad - 1);
    let at = |x: usize, y: usize| i1.data[y * i1.stride + x];
    (1.0 - fy) * ((1.0 - fx) * at(xi, yi) + fx * at(xi1, yi))
        + fy * ((1.0 - fx) * at(xi, yi1) + fx * at(xi1, yi1))
}

/// Inverse-compositional affine fit (Baker and Matthews 2004) of the patch at (x0, y0), from the
/// translation `start`: the warp `d -> c + t + M d` of the patch's offsets `d` from its centre
/// `c`, with the template's gradients as the Jacobian's image part. Returns the centre's flow
/// `t` and the mean-normalized SSD there (as [`eval`] measures a translation), or None where the
/// patch has no texture, the system is singular or the warp turns implausible (`|M - I|` entries
/// above [`AFFINE_MAX_DEV`]). Plain scalar code, the same in every CPU copy.
fn affine_fit<const P: usize>(
    tp: &Template<P>,
    i1: &Padded,
    x0: usize,
    y0: usize,
    start: [f32; 2],
    iters: usize,
) -> Option<(f32, f32, f32)> {
    if !tp.ok {
        return None;
    }
    let c = (P as f32 - 1.0) / 2.0;
    let (cx, cy) = (x0 as f32 + c, y0 as f32 + c);
    // Jacobian rows and the Hessian (f64), fixed over the iterations.
    // The residual is mean-normalized (a brightness offset is not a mismatch), so the Jacobian
    // is too: its patch mean is subtracted.
    let mut h = [[0f64; 6]; 6];
    let mut jac = [[[0f32; 6]; P]; P];
    let mut jm = [0f32; 6];
    for i in 0..P {
        for j in 0..P {
            let (dx, dy) = (j as f32 - c, i as f32 - c);
            let (gx, gy) = (tp.gx[i][j], tp.gy[i][j]);
            jac[i][j] = [gx, gy, gx * dx, gx * dy, gy * dx, gy * dy];
            for (a, m) in jm.iter_mut().enumerate() {
                *m += jac[i][j][a] / (P * P) as f32;
            }
        }
    }
    for row in jac.iter_mut() {
        for r in row.iter_mut() {
            for a in 0..6 {
                r[a] -= jm[a];
            }
            for a in 0..6 {
                for b in 0..6 {
                    h[a][b] += r[a] as f64 * r[b] as f64;
                }
            }
        }
    }
    let n = (P * P) as f32;
    let mut t = start;
    let mut m = [[1f32, 0.0], [0.0, 1.0]];
    let residuals = |t: [f32; 2], m: [[f32; 2]; 2], e: &mut [[f32; P]; P]| {
        let mut sum = 0f32;
        for i in 0..P {
            for j in 0..P {
                let (dx, dy) = (j as f32 - c, i as f32 - c);
                let x = cx + t[0] + m[0][0] * dx + m[0][1] * dy;
                let y = cy + t[1] + m[1][0] * dx + m[1][1] * dy;
                e[i][j] = padded_bilinear(i1, x, y);
                sum += e[i][j];
            }
        }
        let mean = sum / n;
        let mut ssd = 0f32;
        for i in 0..P {
            for j in 0..P {
                e[i][j] -= mean + tp.t[i][j];
                ssd += e[i][j] * e[i][j];
            }
        }
        ssd
    };
    let mut e = [[0f32; P]; P];
    for _ in 0..iters {
        residuals(t, m, &mut e);
        let mut b = [0f64; 6];
        for i in 0..P {
            for j in 0..P {
                for (a, bv) in b.iter_mut().enumerate() {
                    *bv += jac[i][j][a] as f64 * e[i][j] as f64;
                }
            }
        }
        let dp = solve6(h, b)?;
        // W <- W o W(dp)^-1: M' = M N, t' = t - M N dt, N = (I + dA)^-1.
        let (a11, a12, a21, a22) = (1.0 + dp[2], dp[3], dp[4], 1.0 + dp[5]);
        let det = a11 * a22 - a12 * a21;
        if det.abs() < 1e-6 {
            return None;
        }
        let nn = [[a22 / det, -a12 / det], [-a21 / det, a11 / det]];
        let mn = [
            [
                m[0][0] as f64 * nn[0][0] + m[0][1] as f64 * nn[1][0],
                m[0][0] as f64 * nn[0][1] + m[0][1] as f64 * nn[1][1],
            ],
            [
                m[1][0] as f64 * nn[0][0] + m[1][1] as f64 * nn[1][0],
                m[1][0] as f64 * nn[0][1] + m[1][1] as f64 * nn[1][1],
            ],
        ];
        let dt = [
            mn[0][0] * dp[0] + mn[0][1] * dp[1],
            mn[1][0] * dp[0] + mn[1][1] * dp[1],
        ];
        t = [t[0] - dt[0] as f32, t[1] - dt[1] as f32];
        m = [
            [mn[0][0] as f32, mn[0][1] as f32],
            [mn[1][0] as f32, mn[1][1] as f32],
        ];
        if !(t[0].is_finite() && t[1].is_finite())
            || (m[0][0] - 1.0).abs() > AFFINE_MAX_DEV
            || m[0][1].abs() > AFFINE_MAX_DEV
            || m[1][0].abs() > AFFINE_MAX_DEV
            || (m[1][1] - 1.0).abs() > AFFINE_MAX_DEV
        {
            return None;
        }
        if dp.iter().map(|v| v * v).sum::<f64>() < 1e-8 {
            break;
        }
    }
    let (u, v) = clamp_flow(i1, P, x0, y0, t[0], t[1]);
    let ssd = residuals([u, v], m, &mut e);
    Some((u, v, ssd))
}

/// Largest deviation of an affine patch warp's matrix from the identity in [`affine_fit`]: a
/// turn of about 35 degrees or a scale change of 60 %.
const AFFINE_MAX_DEV: f32 = 0.6;

/// Solves the 6x6 system `h x = b` by Gaussian elimination with partial pivoting; None where it
/// is singular.
fn solve6(mut h: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = (0..6).map(|k| h[k][k].abs()).fold(0.0, f64::max);
    if !(scale > 0.0) {
        return None;
    }
    for k in 0..6 {
        let p = (k..6).max_by(|&a, &c| h[a][k].abs().total_cmp(&h[c][k].abs()))?;
        if h[p][k].abs() < 1e-9 * scale {
            return None;
        }
        h.swap(k, p);
        b.swap(k, p);
        for r in k + 1..6 {
            let f = h[r][k] / h[k][k];
            for cc in k..6 {
                h[r][cc] -= f * h[k][cc];
            }
            b[r] -= f * b[k];
        }
    }
    let mut x = [0f64; 6];
    for k in (0..6).rev() {
        let mut s = b[k];
        for cc in k + 1..6 {
            s -= h[k][cc] * x[cc];
        }
        x[k] = s / h[k][k];
    }
    Some(x)
}

/// The work of [`poor_patches`] (`seeds` None: `Some(flow)` for each badly explained patch of
/// `which`) and of [`candidate_search`] (the new flow of each patch of `which`, where a seed
/// gives one). A plain loop, no closures: a closure inside the target-feature copies below
/// would be compiled without their features.
#[inline(always)]
fn seed_work<const P: usize, const F: bool>(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    which: &[u32],
    seeds: Option<&Seeds>,
    iters: usize,
) -> Vec<Option<[f32; 2]>> {
    let nc = grid.xs.len();
    let mut out = Vec::with_capacity(which.len());
    for &k in which {
        let k = k as usize;
        let (x0, y0, f) = (grid.xs[k % nc], grid.ys[k / nc], found[k]);
        out.push(match seeds {
            None => poor_patch::<P, F>(lv, x0, y0, f).then_some(f),
            Some(sd) => seed_patch::<P, F>(lv, x0, y0, f, sd, iters),
        });
    }
    out
}

/// [`seed_work`] compiled with AVX2 (same values; see [`super::simd`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn seed_work_avx2<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    which: &[u32],
    seeds: Option<&Seeds>,
    iters: usize,
) -> Vec<Option<[f32; 2]>> {
    seed_work::<P, false>(lv, grid, found, which, seeds, iters)
}

/// [`seed_work`] with AVX2 and the FMA patch kernels.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn seed_work_fma<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    which: &[u32],
    seeds: Option<&Seeds>,
    iters: usize,
) -> Vec<Option<[f32; 2]>> {
    seed_work::<P, true>(lv, grid, found, which, seeds, iters)
}

fn seed_work_p<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    which: &[u32],
    seeds: Option<&Seeds>,
    iters: usize,
    cpu: CpuLevel,
) -> Vec<Option<[f32; 2]>> {
    #[cfg(target_arch = "x86_64")]
    {
        if cpu.fma() {
            // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
            return unsafe { seed_work_fma::<P>(lv, grid, found, which, seeds, iters) };
        }
        if cpu.avx2() {
            // SAFETY: `avx2()` checked that the CPU supports AVX2.
            return unsafe { seed_work_avx2::<P>(lv, grid, found, which, seeds, iters) };
        }
    }
    let _ = cpu;
    seed_work::<P, false>(lv, grid, found, which, seeds, iters)
}

/// [`seed_work`] for the grid's patch size, patches in parallel chunks (the result does not
/// depend on the thread count).
fn seed_work_par(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    which: &[u32],
    seeds: Option<&Seeds>,
    iters: usize,
    cpu: CpuLevel,
) -> Vec<Option<[f32; 2]>> {
    let run = |part: &[u32]| match grid.p {
        4 => seed_work_p::<4>(lv, grid, found, part, seeds, iters, cpu),
        8 => seed_work_p::<8>(lv, grid, found, part, seeds, iters, cpu),
        12 => seed_work_p::<12>(lv, grid, found, part, seeds, iters, cpu),
        16 => seed_work_p::<16>(lv, grid, found, part, seeds, iters, cpu),
        p => unreachable!("patch size {p} is rejected by FlowOptions::validate"),
    };
    which.par_chunks(64).flat_map_iter(run).collect()
}

/// The patches (indices into the grid) whose flow `found[k]` leaves them badly explained (SSD
/// above [`POOR_FIT`] of a template with at least [`WIDE_MIN_ENERGY`] per pixel).
pub(crate) fn poor_patches(
    lv: &LevelImages,
    grid: &Grid,
    found: &[[f32; 2]],
    cpu: CpuLevel,
) -> Vec<u32> {
    let all: Vec<u32> = (0..found.len() as u32).collect();
    let res = seed_work_par(lv, grid, found, &all, None, 0, cpu);
    all.into_iter()
        .zip(res)
        .filter_map(|(k, r)| r.map(|_| k))
        .collect()
}

/// Tries the seed flows near each patch of `which` (from [`poor_patches`]) as starts of the
/// Gauss-Newton search and takes the best where it explains the patch well enough
/// ([`SEED_FIT`]) and clearly better than its flow did ([`SEED_GAIN`]). Returns how many patches changed. Seeds come from
/// sparse matches (`super::matches`), so displacements of any size are found where a match
/// lies on the same object; patches in parallel, the result independent of the thread count.
pub(crate) fn candidate_search(
    lv: &LevelImages,
    grid: &Grid,
    found: &mut [[f32; 2]],
    which: &[u32],
    seeds: &Seeds,
    iters: usize,
    cpu: CpuLevel,
) -> usize {
    let res = seed_work_par(lv, grid, found, which, Some(seeds), iters, cpu);
    let mut changed = 0;
    for (&k, r) in which.iter().zip(res) {
        if let Some(f) = r {
            found[k as usize] = f;
            changed += 1;
        }
    }
    changed
}

/// Searches every patch of one scale. `init[k]` is the start flow of patch k (row-major over
/// the grid). With `propagate`, patch rows are processed in fixed stripes: a forward sweep
/// (candidates: start, left, upper neighbour) and a backward sweep (current, right, lower),
/// each with half of the iterations. A result that moved more than a patch size from its start
/// is replaced by the start.
pub(crate) fn search_level(
    lv: &LevelImages,
    grid: &Grid,
    init: &[[f32; 2]],
    iters: usize,
    propagate: bool,
    cpu: CpuLevel,
) -> Vec<[f32; 2]> {
    match grid.p {
        4 => search_level_p::<4>(lv, grid, init, iters, propagate, cpu),
        8 => search_level_p::<8>(lv, grid, init, iters, propagate, cpu),
        12 => search_level_p::<12>(lv, grid, init, iters, propagate, cpu),
        16 => search_level_p::<16>(lv, grid, init, iters, propagate, cpu),
        p => unreachable!("patch size {p} is rejected by FlowOptions::validate"),
    }
}

/// Number of independent stripes of patch rows (fixed, so results do not depend on the thread
/// count).
const STRIPES: usize = 8;

/// The work of one stripe of [`search_level`]: patch rows `r0..r0 + chunk.len() / nc`.
struct Stripe<'a> {
    lv: &'a LevelImages<'a>,
    grid: &'a Grid,
    init: &'a [[f32; 2]],
    r0: usize,
    it1: usize,
    it2: usize,
    propagate: bool,
}

/// Runs one stripe (both sweeps) into `chunk`; `ssd` is scratch of the same length.
#[inline(always)]
fn search_stripe<const P: usize, const F: bool>(
    st: &Stripe,
    chunk: &mut [[f32; 2]],
    ssd: &mut [f32],
) {
    let (lv, grid, r0) = (st.lv, st.grid, st.r0);
    let nc = grid.xs.len();
    let nrows = chunk.len() / nc;
    let maxd2 = (P * P) as f32;
    // Forward sweep.
    for r in 0..nrows {
        let y0 = grid.ys[r0 + r];
        for c in 0..nc {
            let x0 = grid.xs[c];
            let k = r * nc + c;
            let tp = prepare::<P, F>(lv, x0, y0);
            let s0 = st.init[(r0 + r) * nc + c];
            if !st.propagate {
                // No candidates to compare and no backward sweep: no SSD is needed.
                let start = clamp_flow(lv.i1, P, x0, y0, s0[0], s0[1]);
                let res = descend_flow::<P, F>(&tp, lv.i1, x0, y0, start.0, start.1, st.it1);
                let (du, dv) = (res.0 - start.0, res.1 - start.1);
                chunk[k] = if du * du + dv * dv > maxd2 {
                    [start.0, start.1]
                } else {
                    [res.0, res.1]
                };
                continue;
            }
            let mut start = eval::<P, F>(&tp, lv.i1, x0, y0, s0[0], s0[1]);
            {
                if c > 0 {
                    let q = chunk[k - 1];
                    if q[0] != start.0 || q[1] != start.1 {
                        let e = eval::<P, F>(&tp, lv.i1, x0, y0, q[0], q[1]);
                        if e.2 < start.2 {
                            start = e;
                        }
                    }
                }
                if r > 0 {
                    let q = chunk[k - nc];
                    if q[0] != start.0 || q[1] != start.1 {
                        let e = eval::<P, F>(&tp, lv.i1, x0, y0, q[0], q[1]);
                        if e.2 < start.2 {
                            start = e;
                        }
                    }
                }
            }
            let res = descend::<P, F>(&tp, lv.i1, x0, y0, start.0, start.1, st.it1);
            let (du, dv) = (res.0 - start.0, res.1 - start.1);
            (chunk[k], ssd[k]) = if du * du + dv * dv > maxd2 {
                ([start.0, start.1], start.2)
            } else {
                ([res.0, res.1], res.2)
            };
        }
    }
    if !st.propagate {
        return;
    }
    // Backward sweep; the SSD of each patch's current flow is known from the forward sweep.
    for r in (0..nrows).rev() {
        let y0 = grid.ys[r0 + r];
        for c in (0..nc).rev() {
            let x0 = grid.xs[c];
            let k = r * nc + c;
            let tp = prepare::<P, F>(lv, x0, y0);
            let cur = chunk[k];
            let mut start = (cur[0], cur[1], ssd[k]);
            if c + 1 < nc {
                let q = chunk[k + 1];
                if q[0] != start.0 || q[1] != start.1 {
                    let e = eval::<P, F>(&tp, lv.i1, x0, y0, q[0], q[1]);
                    if e.2 < start.2 {
                        start = e;
                    }
                }
            }
            if r + 1 < nrows {
                let q = chunk[k + nc];
                if q[0] != start.0 || q[1] != start.1 {
                    let e = eval::<P, F>(&tp, lv.i1, x0, y0, q[0], q[1]);
                    if e.2 < start.2 {
                        start = e;
                    }
                }
            }
            if st.it2 > 0 {
                let res = descend_flow::<P, F>(&tp, lv.i1, x0, y0, start.0, start.1, st.it2);
                let (du, dv) = (res.0 - start.0, res.1 - start.1);
                chunk[k] = if du * du + dv * dv > maxd2 {
                    [start.0, start.1]
                } else {
                    [res.0, res.1]
                };
            } else {
                chunk[k] = [start.0, start.1];
            }
        }
    }
}

/// [`search_stripe`] compiled with AVX2 enabled (same values; see [`super::simd`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn search_stripe_avx2<const P: usize>(st: &Stripe, chunk: &mut [[f32; 2]], ssd: &mut [f32]) {
    search_stripe::<P, false>(st, chunk, ssd)
}

/// [`search_stripe`] with AVX2 and the FMA patch kernels ([`sums8_fma`], [`prepare8_fma`]):
/// the same steps, rounded differently (`tests.rs`: `fma_patch_search_matches_portable`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn search_stripe_fma<const P: usize>(st: &Stripe, chunk: &mut [[f32; 2]], ssd: &mut [f32]) {
    search_stripe::<P, true>(st, chunk, ssd)
}

fn search_level_p<const P: usize>(
    lv: &LevelImages,
    grid: &Grid,
    init: &[[f32; 2]],
    iters: usize,
    propagate: bool,
    cpu: CpuLevel,
) -> Vec<[f32; 2]> {
    let nc = grid.xs.len();
    let nr = grid.ys.len();
    let mut out = vec![[0.0f32; 2]; nr * nc];
    if nr == 0 || nc == 0 {
        return out;
    }
    let rows_per = nr.div_ceil(STRIPES.min(nr));
    let (it1, it2) = if propagate {
        (iters.div_ceil(2), iters / 2)
    } else {
        (iters, 0)
    };
    out.par_chunks_mut(rows_per * nc)
        .enumerate()
        .for_each(|(si, chunk)| {
            let st = Stripe {
                lv,
                grid,
                init,
                r0: si * rows_per,
                it1,
                it2,
                propagate,
            };
            let mut ssd = vec![0.0f32; chunk.len()];
            #[cfg(target_arch = "x86_64")]
            {
                if cpu.fma() {
                    // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                    unsafe { search_stripe_fma::<P>(&st, chunk, &mut ssd) };
                    return;
                }
                if cpu.avx2() {
                    // SAFETY: `avx2()` checked that the CPU supports AVX2.
                    unsafe { search_stripe_avx2::<P>(&st, chunk, &mut ssd) };
                    return;
                }
            }
            search_stripe::<P, false>(&st, chunk, &mut ssd);
        });
    out
}

/// Plain reference of one patch's Gauss-Newton search without propagation (f64, explicit mean
/// normalization of both patches at every step, clamped bilinear sampling of the unpadded
/// target). Same algorithm and stopping rules as the fast path.
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn search_patch_reference(
    i0: &Plane,
    i1: &Plane,
    pad: usize,
    p: usize,
    x0: usize,
    y0: usize,
    init: [f32; 2],
    iters: usize,
) -> [f32; 2] {
    let (gx, gy) = super::plane::sobel(i0);
    let n = (p * p) as f64;
    let xl = -(pad as f64);
    let xh = (i1.w + pad - p - 1) as f64;
    let yh = (i1.h + pad - p - 1) as f64;
    let clamp = |u: f64, v: f64| {
        (
            u.clamp(xl - x0 as f64, xh - x0 as f64),
            v.clamp(xl - y0 as f64, yh - y0 as f64),
        )
    };
    let mut t = vec![0.0f64; p * p];
    let mut g = vec![(0.0f64, 0.0f64); p * p];
    for i in 0..p {
        for j in 0..p {
            t[i * p + j] = i0.data[(y0 + i) * i0.w + x0 + j] as f64;
            g[i * p + j] = (
                gx.data[(y0 + i) * i0.w + x0 + j] as f64,
                gy.data[(y0 + i) * i0.w + x0 + j] as f64,
            );
        }
    }
    let tm = t.iter().sum::<f64>() / n;
    t.iter_mut().for_each(|v| *v -= tm);
    let (mut hxx, mut hxy, mut hyy) = (0.0, 0.0, 0.0);
    for &(a, b) in &g {
        hxx += a * a;
        hxy += a * b;
        hyy += b * b;
    }
    let det = hxx * hyy - hxy * hxy;
    let ok = det > 1e-6 * n;
    let ssd_grad = |u: f64, v: f64| {
        let mut wv: Vec<f64> = (0..p * p)
            .map(|k| {
                i1.bilinear(
                    (x0 + k % p) as f32 + u as f32,
                    (y0 + k / p) as f32 + v as f32,
                ) as f64
            })
            .collect();
        let m = wv.iter().sum::<f64>() / n;
        wv.iter_mut().for_each(|x| *x -= m);
        let (mut e, mut bx, mut by) = (0.0, 0.0, 0.0);
        for k in 0..p * p {
            let r = wv[k] - t[k];
            e += r * r;
            bx += g[k].0 * r;
            by += g[k].1 * r;
        }
        (e, bx, by)
    };
    let (mut u, mut v) = clamp(init[0] as f64, init[1] as f64);
    if ok {
        for _ in 0..iters {
            let (_, bx, by) = ssd_grad(u, v);
            let du = (hyy * bx - hxy * by) / det;
            let dv = (-hxy * bx + hxx * by) / det;
            let c = clamp(u - du, v - dv);
            u = c.0;
            v = c.1;
            if du * du + dv * dv < 1e-4 {
                break;
            }
        }
    }
    [u as f32, v as f32]
}

/// Fast path of one patch's search without propagation (for the reference test); `fma` takes
/// the AVX2 + FMA patch kernels (where the CPU has them; the portable form otherwise).
#[cfg(test)]
pub(crate) fn fast_search_patch(
    lv: &LevelImages,
    p: usize,
    x0: usize,
    y0: usize,
    init: [f32; 2],
    iters: usize,
    fma: bool,
) -> [f32; 2] {
    fn go<const P: usize, const F: bool>(
        lv: &LevelImages,
        x0: usize,
        y0: usize,
        init: [f32; 2],
        iters: usize,
    ) -> [f32; 2] {
        let tp = prepare::<P, F>(lv, x0, y0);
        let r = descend::<P, F>(&tp, lv.i1, x0, y0, init[0], init[1], iters);
        [r.0, r.1]
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn go_fma<const P: usize>(
        lv: &LevelImages,
        x0: usize,
        y0: usize,
        init: [f32; 2],
        iters: usize,
    ) -> [f32; 2] {
        go::<P, true>(lv, x0, y0, init, iters)
    }
    #[cfg(target_arch = "x86_64")]
    if fma && CpuLevel::detect().fma() {
        // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
        return unsafe {
            match p {
                4 => go_fma::<4>(lv, x0, y0, init, iters),
                8 => go_fma::<8>(lv, x0, y0, init, iters),
                12 => go_fma::<12>(lv, x0, y0, init, iters),
                _ => go_fma::<16>(lv, x0, y0, init, iters),
            }
        };
    }
    let _ = fma;
    match p {
        4 => go::<4, false>(lv, x0, y0, init, iters),
        8 => go::<8, false>(lv, x0, y0, init, iters),
        12 => go::<12, false>(lv, x0, y0, init, iters),
        _ => go::<16, false>(lv, x0, y0, init, iters),
    }
}

/// Densification (eq. 4): each pixel's flow is the average of the flows of the patches that
/// cover it, weighted by `1 / max(1, |I1(x + u_i) - I0(x)|)` (intensities in [0, 255]).
/// Parallel over output rows; each row gathers from the patch rows covering it.
pub(crate) fn densify(
    i0: &Plane,
    i1: &Padded,
    grid: &Grid,
    flows: &[[f32; 2]],
    out_u: &mut Plane,
    out_v: &mut Plane,
    cpu: CpuLevel,
) {
    match grid.p {
        4 => densify_p::<4>(i0, i1, grid, flows, out_u, out_v, cpu),
        8 => densify_p::<8>(i0, i1, grid, flows, out_u, out_v, cpu),
        12 => densify_p::<12>(i0, i1, grid, flows, out_u, out_v, cpu),
        16 => densify_p::<16>(i0, i1, grid, flows, out_u, out_v, cpu),
        p => unreachable!("patch size {p} is rejected by FlowOptions::validate"),
    }
}

/// One output row of [`densify`]. `acc` is scratch of `3 w` values.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn densify_row<const P: usize>(
    y: usize,
    i0r: &[f32],
    i1: &Padded,
    grid: &Grid,
    flows: &[[f32; 2]],
    ru: &mut [f32],
    rv: &mut [f32],
    acc: &mut [f32],
) {
    let w = i0r.len();
    let nc = grid.xs.len();
    let (xl, xh, yl, _) = pos_bounds(i1, P);
    // A single row is sampled: its bound is one row below the patch bound.
    let yh = (i1.h + i1.pad - 2) as f32;
    acc[..3 * w].fill(0.0);
    let (au, rest) = acc.split_at_mut(w);
    let (av, aw) = rest.split_at_mut(w);
    // Patches `step` columns apart do not overlap: visiting the columns in that interleaved
    // order keeps consecutive read-modify-writes of the accumulators apart (no store-forwarding
    // stalls on partially overlapping vectors).
    let step = match grid.xs.as_slice() {
        [a, b, ..] => P.div_ceil(b - a).max(1),
        _ => 1,
    };
    let order = (0..step).flat_map(|s0| (s0..nc).step_by(step));
    for (r, &py) in grid.ys.iter().enumerate() {
        if y < py || y >= py + P {
            continue;
        }
        for c in order.clone() {
            let x0 = grid.xs[c];
            let [u, v] = flows[r * nc + c];
            let xw = (x0 as f32 + u).clamp(xl, xh);
            let yw = (y as f32 + v).clamp(yl, yh);
            let xf = floor_fast(xw);
            let yf = floor_fast(yw);
            let fx = xw - xf;
            let fy = yw - yf;
            let base = (yf as isize + i1.pad as isize) as usize * i1.stride
                + (xf as isize + i1.pad as isize) as usize;
            let r0 = &i1.data[base..base + P + 1];
            let r1 = &i1.data[base + i1.stride..base + i1.stride + P + 1];
            let a = &i0r[x0..x0 + P];
            let (su, sv, sw) = (
                &mut au[x0..x0 + P],
                &mut av[x0..x0 + P],
                &mut aw[x0..x0 + P],
            );
            for j in 0..P {
                let top = r0[j] + fx * (r0[j + 1] - r0[j]);
                let bot = r1[j] + fx * (r1[j + 1] - r1[j]);
                let d = (top + fy * (bot - top)) - a[j];
                let wt = 1.0 / d.abs().max(1.0);
                su[j] += wt * u;
                sv[j] += wt * v;
                sw[j] += wt;
            }
        }
    }
    for x in 0..w {
        if aw[x] > 0.0 {
            ru[x] = au[x] / aw[x];
            rv[x] = av[x] / aw[x];
        }
    }
}

/// [`densify_row`] compiled with AVX2 enabled (same values; see [`super::simd`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn densify_row_avx2<const P: usize>(
    y: usize,
    i0r: &[f32],
    i1: &Padded,
    grid: &Grid,
    flows: &[[f32; 2]],
    ru: &mut [f32],
    rv: &mut [f32],
    acc: &mut [f32],
) {
    densify_row::<P>(y, i0r, i1, grid, flows, ru, rv, acc)
}

/// [`densify_row`] of 8 x 8 patches with AVX2 + FMA: one patch row segment per vector step
/// (the compiler leaves the generic form scalar). The same steps; the bilinear sample is fused
/// (`tests.rs`: `fast_densify_matches_reference` runs both levels against the f64 reference).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn densify_row8_fma(
    y: usize,
    i0r: &[f32],
    i1: &Padded,
    grid: &Grid,
    flows: &[[f32; 2]],
    ru: &mut [f32],
    rv: &mut [f32],
    acc: &mut [f32],
) {
    use std::arch::x86_64::*;
    const P: usize = 8;
    let w = i0r.len();
    let nc = grid.xs.len();
    let (xl, xh, yl, _) = pos_bounds(i1, P);
    let yh = (i1.h + i1.pad - 2) as f32;
    acc[..3 * w].fill(0.0);
    let (au, rest) = acc.split_at_mut(w);
    let (av, aw) = rest.split_at_mut(w);
    let step = match grid.xs.as_slice() {
        [a, b, ..] => P.div_ceil(b - a).max(1),
        _ => 1,
    };
    let one = _mm256_set1_ps(1.0);
    let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    for (r, &py) in grid.ys.iter().enumerate() {
        if y < py || y >= py + P {
            continue;
        }
        for s0 in 0..step {
            for c in (s0..nc).step_by(step) {
                let x0 = grid.xs[c];
                let [u, v] = flows[r * nc + c];
                let xw = (x0 as f32 + u).clamp(xl, xh);
                let yw = (y as f32 + v).clamp(yl, yh);
                let xf = floor_fast(xw);
                let yf = floor_fast(yw);
                let (fx, fy) = (xw - xf, yw - yf);
                let base = (yf as isize + i1.pad as isize) as usize * i1.stride
                    + (xf as isize + i1.pad as isize) as usize;
                // Bounds-checked once per patch: 9 floats of two target rows, 8 of the
                // reference row and of each accumulator.
                let r0 = &i1.data[base..base + P + 1];
                let r1 = &i1.data[base + i1.stride..base + i1.stride + P + 1];
                let a = &i0r[x0..x0 + P];
                let (su, sv, sw) = (
                    &mut au[x0..x0 + P],
                    &mut av[x0..x0 + P],
                    &mut aw[x0..x0 + P],
                );
                // SAFETY: every load and store below stays inside the slices just taken
                // (offsets 0..8 and 1..9 of 9-float rows, 0..8 of 8-float slices); AVX2 and FMA
                // are enabled on this function and checked by its caller.
                unsafe {
                    let (fxv, fyv) = (_mm256_set1_ps(fx), _mm256_set1_ps(fy));
                    let (p0, p0s) = (
                        _mm256_loadu_ps(r0.as_ptr()),
                        _mm256_loadu_ps(r0.as_ptr().add(1)),
                    );
                    let (p1, p1s) = (
                        _mm256_loadu_ps(r1.as_ptr()),
                        _mm256_loadu_ps(r1.as_ptr().add(1)),
                    );
                    let top = _mm256_fmadd_ps(fxv, _mm256_sub_ps(p0s, p0), p0);
                    let bot = _mm256_fmadd_ps(fxv, _mm256_sub_ps(p1s, p1), p1);
                    let smp = _mm256_fmadd_ps(fyv, _mm256_sub_ps(bot, top), top);
                    let d = _mm256_sub_ps(smp, _mm256_loadu_ps(a.as_ptr()));
                    let wt = _mm256_div_ps(one, _mm256_max_ps(_mm256_and_ps(d, abs), one));
                    let (pu, pv, pw) = (su.as_mut_ptr(), sv.as_mut_ptr(), sw.as_mut_ptr());
                    _mm256_storeu_ps(
                        pu,
                        _mm256_fmadd_ps(wt, _mm256_set1_ps(u), _mm256_loadu_ps(pu)),
                    );
                    _mm256_storeu_ps(
                        pv,
                        _mm256_fmadd_ps(wt, _mm256_set1_ps(v), _mm256_loadu_ps(pv)),
                    );
                    _mm256_storeu_ps(pw, _mm256_add_ps(wt, _mm256_loadu_ps(pw)));
                }
            }
        }
    }
    for x in 0..w {
        if aw[x] > 0.0 {
            ru[x] = au[x] / aw[x];
            rv[x] = av[x] / aw[x];
        }
    }
}

fn densify_p<const P: usize>(
    i0: &Plane,
    i1: &Padded,
    grid: &Grid,
    flows: &[[f32; 2]],
    out_u: &mut Plane,
    out_v: &mut Plane,
    cpu: CpuLevel,
) {
    let w = i0.w;
    out_u
        .data
        .par_chunks_mut(w)
        .zip(out_v.data.par_chunks_mut(w))
        .enumerate()
        .with_min_len(super::plane::rows_per_task(w))
        .for_each_init(
            || vec![0.0f32; 3 * w],
            |acc, (y, (ru, rv))| {
                let i0r = i0.row(y);
                #[cfg(target_arch = "x86_64")]
                {
                    if P == 8 && cpu.fma() {
                        // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                        unsafe { densify_row8_fma(y, i0r, i1, grid, flows, ru, rv, acc) };
                        return;
                    }
                    if cpu.avx2() {
                        // SAFETY: `avx2()` checked that the CPU supports AVX2.
                        unsafe { densify_row_avx2::<P>(y, i0r, i1, grid, flows, ru, rv, acc) };
                        return;
                    }
                }
                densify_row::<P>(y, i0r, i1, grid, flows, ru, rv, acc);
            },
        );
}

/// Plain reference of [`densify`]: scatter every patch into full-size accumulators.
#[cfg(test)]
pub(crate) fn densify_reference(
    i0: &Plane,
    i1: &Plane,
    grid: &Grid,
    flows: &[[f32; 2]],
) -> (Plane, Plane) {
    let (w, h, p) = (i0.w, i0.h, grid.p);
    let mut au = vec![0.0f64; w * h];
    let mut av = vec![0.0f64; w * h];
    let mut aw = vec![0.0f64; w * h];
    let nc = grid.xs.len();
    for (r, &y0) in grid.ys.iter().enumerate() {
        for (c, &x0) in grid.xs.iter().enumerate() {
            let [u, v] = flows[r * nc + c];
            for i in 0..p {
                for j in 0..p {
                    let (x, y) = (x0 + j, y0 + i);
                    let d = i1.bilinear(x as f32 + u, y as f32 + v) - i0.data[y * w + x];
                    let wt = 1.0 / (d.abs().max(1.0) as f64);
                    au[y * w + x] += wt * u as f64;
                    av[y * w + x] += wt * v as f64;
                    aw[y * w + x] += wt;
                }
            }
        }
    }
    let mut ou = Plane::zeros(w, h);
    let mut ov = Plane::zeros(w, h);
    for k in 0..w * h {
        if aw[k] > 0.0 {
            ou.data[k] = (au[k] / aw[k]) as f32;
            ov.data[k] = (av[k] / aw[k]) as f32;
        }
    }
    (ou, ov)
}

#[cfg(test)]
mod seed_tests {
    use super::*;

    /// Seeds on a turning layer (flows that change linearly with position, as a rotation by
    /// ~14 degrees makes them) support each other and are tried; a lone seed still is not, and
    /// seeds on a still layer agree as before.
    #[test]
    fn seeds_on_a_turning_layer_support_each_other() {
        let (w, h, p) = (200, 120, 8);
        // Rotation about (100, 60) by 0.25 rad: flow = (R - I)(x - c), |d flow| = 0.25 |d x|.
        let (cs, sn) = (0.25f32.cos(), 0.25f32.sin());
        let rot = |x: f32, y: f32| {
            let (dx, dy) = (x - 100.0, y - 60.0);
            [cs * dx - sn * dy - dx + 30.0, sn * dx + cs * dy - dy]
        };
        let mut pts = Vec::new();
        for (x, y) in [(60.0, 40.0), (70.0, 46.0), (66.0, 52.0)] {
            let f = rot(x, y);
            pts.push([x, y, f[0], f[1]]);
        }
        // A lone seed far from the others' flows, and a still pair elsewhere.
        pts.push([150.0, 80.0, -40.0, 12.0]);
        pts.push([150.0, 30.0, 5.0, 0.0]);
        pts.push([154.0, 33.0, 5.2, -0.3]);
        let seeds = Seeds::new(&pts, w, h, p);
        let near = seeds.near(65.0, 46.0);
        assert_eq!(near.len(), 3, "turning layer: {near:?}");
        // Before the slope tolerance (agreement within 1 px) none of them had support.
        let apart = (rot(60.0, 40.0)[0] - rot(70.0, 46.0)[0]).abs();
        assert!(apart > 1.0, "the test's seeds differ by {apart} px only");
        assert!(seeds.near(150.0, 82.0).is_empty(), "a lone seed was tried");
        // The still pair agrees within half a pixel: one candidate (near-duplicates dropped).
        assert_eq!(seeds.near(152.0, 31.0), vec![[5.0, 0.0]]);
    }

    /// A patch of a layer turned by 0.3 rad (17 degrees) and moved: from a start 1.8 px off, the
    /// affine fit finds the centre flow within 0.1 px and leaves a twentieth of the residual the
    /// translation-only fit leaves even from the true centre flow; on a pure translation it
    /// finds the translation.
    #[test]
    fn affine_fit_follows_a_turning_patch() {
        let (w, h) = (96usize, 96usize);
        let tex = |x: f32, y: f32| {
            128.0
                + 40.0 * (0.21 * x + 0.11 * y).sin()
                + 30.0 * (0.17 * y - 0.09 * x).cos()
                + 20.0 * (0.05 * x + 0.19 * y).sin()
        };
        let (c, t, ang) = ([48.0f32, 48.0], [6.0f32, -4.0], 0.3f32);
        let (cs, sn) = (ang.cos(), ang.sin());
        // I1(q) = I0(p) for q = c + t + R (p - c).
        let i0 = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|k| tex((k % w) as f32, (k / w) as f32))
                .collect(),
        };
        let i1 = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|k| {
                    let (qx, qy) = ((k % w) as f32 - c[0] - t[0], (k / w) as f32 - c[1] - t[1]);
                    tex(c[0] + cs * qx + sn * qy, c[1] - sn * qx + cs * qy)
                })
                .collect(),
        };
        let (gx, gy) = super::super::plane::sobel(&i0);
        let pad = Padded::new(&i1, 16);
        let lv = LevelImages {
            i0: &i0,
            gx: &gx,
            gy: &gy,
            i1: &pad,
        };
        // A patch whose centre (x0 + 3.5, y0 + 3.5) lies 12 px from the turn's centre.
        let (x0, y0) = (56usize, 40usize);
        let pc = [x0 as f32 + 3.5 - c[0], y0 as f32 + 3.5 - c[1]];
        let truth = [
            t[0] + cs * pc[0] - sn * pc[1] - pc[0],
            t[1] + sn * pc[0] + cs * pc[1] - pc[1],
        ];
        let tp = prepare::<8, false>(&lv, x0, y0);
        let tr = descend::<8, false>(&tp, &pad, x0, y0, truth[0], truth[1], 8);
        let af = affine_fit::<8>(
            &tp,
            &pad,
            x0,
            y0,
            [truth[0] + 1.5, truth[1] - 1.0],
            AFFINE_ITERS,
        )
        .expect("a textured patch fits");
        let err = (af.0 - truth[0]).hypot(af.1 - truth[1]);
        assert!(
            err < 0.1,
            "affine centre flow off by {err} px ({af:?} vs {truth:?})"
        );
        // The translation leaves the turn's residual; the affine warp explains the patch.
        assert!(
            af.2 < 0.01 * tp.stt && af.2 * 20.0 < tr.2,
            "affine SSD {} vs translation {} (template energy {})",
            af.2,
            tr.2,
            tp.stt
        );
        // A pure translation: both fits agree.
        let i2 = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|k| tex((k % w) as f32 - 3.25, (k / w) as f32 + 2.5))
                .collect(),
        };
        let pad2 = Padded::new(&i2, 16);
        let af2 = affine_fit::<8>(&tp, &pad2, x0, y0, [2.0, -1.0], AFFINE_ITERS).unwrap();
        assert!(
            (af2.0 - 3.25).abs() < 0.05 && (af2.1 + 2.5).abs() < 0.05,
            "{af2:?}"
        );
    }
}
