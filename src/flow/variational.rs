//! Variational refinement of a dense flow at one scale (Kroeger et al. 2016, sec. 2.3, after
//! Brox et al. 2004 and Weinzaepfel et al. 2013): the energy
//!
//! `E(du) = sum_x delta Psi(b_b r_b^2) + gamma Psi(b_x r_x^2 + b_y r_y^2)
//!        + alpha Psi(|grad(u + du)|^2 + |grad(v + dv)|^2)`
//!
//! with `Psi(s^2) = sqrt(s^2 + eps^2)`, the brightness residual `r_b = I_z + I_x du + I_y dv`,
//! the gradient residuals `r_x = I_xz + I_xx du + I_xy dv`, `r_y = I_yz + I_xy du + I_yy dv`, and
//! the normalizations `b = 1 / (|grad I|^2 + zeta^2)`, is linearized once around the current
//! flow (the target is warped once) and minimized over the increment by fixed-point iterations
//! on the robust weights, each solving the linear system by SOR sweeps.
//!
//! [`refine`] is the optimized form (slices, precomputed coefficients; its row kernels (warp,
//! data terms, smoothness weights, sweep constants, SOR sweep) also exist as AVX2 intrinsics
//! forms with the same operations in the same order and no FMA, picked by the options' CPU
//! level and tested bit-equal to the portable ones); [`refine_reference`] is the same
//! algorithm written plainly in f64 for the tests.

use super::plane::{rows_per_task, Plane};
use super::simd::dispatch;
use crate::scratch::F1;
use rayon::prelude::*;

/// `eps` of the robust penalty.
const EPS: f32 = 0.001;
/// `zeta` of the data-term normalization (intensities in [0, 255]).
const ZETA: f32 = 0.1;

/// Parameters of one refinement call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct VarParams {
    pub alpha: f32,
    pub delta: f32,
    pub gamma: f32,
    pub outer: usize,
    pub inner: usize,
    pub omega: f32,
    pub cpu: crate::cpu::CpuLevel,
}

/// Red-black ("checkerboard") split layout. Colour `c` holds the pixels with `(x + y) % 2 == c`;
/// its row `y` holds `x = 2 j + o`, `o = (y + c) % 2`, at slot `j + 1` of a row of `rs = n8 + 2`
/// slots (`hw = ceil(w / 2)` rounded up to `n8`, a multiple of 8), with a zero row above and
/// below and zero slots where no pixel is. A quantity with `nf` fields stores, per colour and row, `nf` consecutive slot rows. All
/// four neighbours of a pixel lie in the other colour, at slot `j + o` (left), `j + 1 + o`
/// (right) and `j + 1` of the rows above and below: contiguous, so every pass over a colour
/// vectorizes and its rows run in parallel.
pub(crate) struct Layout {
    w: usize,
    h: usize,
    hw: usize,
    /// `hw` rounded up to a multiple of 8: the kernels run over slots `1..=n8` in whole
    /// vectors (the slots past the last pixel hold zeros and stay zero, see [`Layout::cols`]).
    n8: usize,
    rs: usize,
    /// Per column parity `o`: the masks (1 or 0) `left exists`, `right exists`, `pixel
    /// exists` of slots `0..n8`.
    cols: [[Vec<f32>; 3]; 2],
}

/// One quantity in split layout: `[colour 0, colour 1]`.
type Split = [Vec<f32>; 2];

/// Returns a quantity's buffers to the pool.
fn give(s: Split) {
    let [a, b] = s;
    F1.give(a);
    F1.give(b);
}

impl Layout {
    pub(crate) fn new(w: usize, h: usize) -> Layout {
        let hw = w.div_ceil(2);
        let n8 = hw.next_multiple_of(8);
        let cols = std::array::from_fn(|o| {
            let m = |f: &dyn Fn(usize) -> bool| -> Vec<f32> {
                (0..n8).map(|j| f(2 * j + o) as u8 as f32).collect()
            };
            [m(&|x| x < w && x > 0), m(&|x| x + 1 < w), m(&|x| x < w)]
        });
        Layout {
            w,
            h,
            hw,
            n8,
            rs: n8 + 2,
            cols,
        }
    }
    /// A zeroed quantity with `nf` fields (buffers from the pool; see [`give`]).
    fn zeros(&self, nf: usize) -> Split {
        let n = (self.h + 2) * nf * self.rs;
        [F1.take(n), F1.take(n)]
    }
    /// Runs `f(y, row)` over the interior rows of colour `c` of `buf` (nf fields) in parallel.
    fn for_rows(&self, buf: &mut [f32], nf: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
        let n = nf * self.rs;
        buf[n..(self.h + 1) * n]
            .par_chunks_mut(n)
            .enumerate()
            .with_min_len(rows_per_task(self.w))
            .for_each(|(y, row)| f(y, row));
    }
    /// Natural-layout plane -> single-field split quantity.
    fn scatter(&self, src: &[f32]) -> Split {
        let mut out = self.zeros(1);
        for (c, buf) in out.iter_mut().enumerate() {
            self.for_rows(buf, 1, |y, row| {
                let o = (y + c) & 1;
                let sr = &src[y * self.w..(y + 1) * self.w];
                for (j, d) in row[1..1 + self.hw].iter_mut().enumerate() {
                    if 2 * j + o < self.w {
                        *d = sr[2 * j + o];
                    }
                }
            });
        }
        out
    }
    /// Adds a single-field split quantity to a natural-layout plane.
    fn add_to(&self, s: &Split, dst: &mut [f32]) {
        dst.par_chunks_mut(self.w)
            .enumerate()
            .with_min_len(rows_per_task(self.w))
            .for_each(|(y, row)| {
                for (x, d) in row.iter_mut().enumerate() {
                    let c = (x + y) & 1;
                    *d += s[c][(y + 1) * self.rs + (x >> 1) + 1];
                }
            });
    }
    /// The masks (left, right, pixel) of the slots of rows of parity `o` (see [`Layout::cols`])
    /// and the row flags (up exists, down exists) of row `y`. A slot's four neighbour masks
    /// are `(left, right, pixel * up, pixel * down)`; past the last pixel all are 0, so the
    /// zero slots there stay zero through every kernel (their weights multiply zeros).
    #[inline(always)]
    fn masks(&self, y: usize, o: usize) -> (&[f32], &[f32], &[f32], f32, f32) {
        let [l, r, e] = &self.cols[o];
        (
            &l[..self.n8],
            &r[..self.n8],
            &e[..self.n8],
            (y > 0) as u8 as f32,
            (y + 1 < self.h) as u8 as f32,
        )
    }
}

/// `Psi'(s^2) = 1 / (2 sqrt(s^2 + eps^2))`.
#[inline(always)]
fn psi_d(s2: f32) -> f32 {
    0.5 / (s2 + EPS * EPS).sqrt()
}

/// Fields of the linearized data terms (split layout, in this order).
const D_IX: usize = 0;
const D_IY: usize = 1;
const D_IZ: usize = 2;
const D_IXX: usize = 3;
const D_IXY: usize = 4;
const D_IYY: usize = 5;
const D_IXZ: usize = 6;
const D_IYZ: usize = 7;
/// Normalizations `b_b`, `b_x`, `b_y`, set to 0 where the warp leaves the frame.
const D_NB: usize = 8;
const D_NGX: usize = 9;
const D_NGY: usize = 10;
const D_N: usize = 11;

/// Fields of the sweep constants.
const C_A12: usize = 0;
/// `b + sum_n w_n (u_n - u_p)` for u and v (the flow itself is fixed during the sweeps).
const C_R1: usize = 1;
const C_R2: usize = 2;
/// `omega / (a11 + sum w)` and `omega / (a22 + sum w)`.
const C_I1: usize = 3;
const C_I2: usize = 4;
const C_N: usize = 5;

/// Clamped neighbour index tables of one axis: (i-1, i+1, (i-1)-1, (i-1)+1, (i+1)-1, (i+1)+1),
/// each clamped to [0, n) after every step, as nested clamped central differences need.
fn taps(n: usize) -> Vec<[usize; 6]> {
    let c = |i: isize| i.clamp(0, n as isize - 1) as usize;
    (0..n as isize)
        .map(|i| {
            let (m, p) = (c(i - 1), c(i + 1));
            [
                m,
                p,
                c(m as isize - 1),
                c(m as isize + 1),
                c(p as isize - 1),
                c(p as isize + 1),
            ]
        })
        .collect()
}

/// Derivatives along one row y of an image: `dx, dy, dxx, dxy, dyy` (nested clamped central
/// differences) from the rows `r = [y, y-1, y+1, (y-1)-1, (y-1)+1, (y+1)-1, (y+1)+1]` (clamped
/// as [`taps`] does). Interior columns use fixed offsets (vectorizable), the two columns at
/// each border the clamped tables.
#[inline(always)]
fn row_derivs(r: [&[f32]; 7], tx: &[[usize; 6]], out: &mut [Vec<f32>; 5]) {
    let w = r[0].len();
    let [c, m, p, mm, mp, pm, pp] = r;
    let [dx, dy, dxx, dxy, dyy] = out;
    // Row-direction terms need no x taps.
    for x in 0..w {
        dy[x] = 0.5 * (p[x] - m[x]);
        dyy[x] = 0.25 * (pp[x] - pm[x] - mp[x] + mm[x]);
    }
    let edge = |x: usize, dx: &mut [f32], dxx: &mut [f32], dxy: &mut [f32]| {
        let t = &tx[x];
        dx[x] = 0.5 * (c[t[1]] - c[t[0]]);
        dxx[x] = 0.25 * (c[t[5]] - c[t[4]] - c[t[3]] + c[t[2]]);
        dxy[x] = 0.25 * (p[t[1]] - p[t[0]] - m[t[1]] + m[t[0]]);
    };
    if w < 5 {
        for x in 0..w {
            edge(x, dx, dxx, dxy);
        }
        return;
    }
    for x in [0, 1, w - 2, w - 1] {
        edge(x, dx, dxx, dxy);
    }
    for x in 2..w - 2 {
        dx[x] = 0.5 * (c[x + 1] - c[x - 1]);
        dxx[x] = 0.25 * (c[x + 2] - 2.0 * c[x] + c[x - 2]);
        dxy[x] = 0.25 * (p[x + 1] - p[x - 1] - m[x + 1] + m[x - 1]);
    }
}

/// Row `y` of `i1` warped by the flow rows `ur`, `vr`: `out[x] = i1.bilinear(x + u, y + v)`
/// (the same expression, inlined so that the AVX2 copy vectorizes what it can).
#[inline(always)]
fn warp_row(i1: &Plane, y: usize, ur: &[f32], vr: &[f32], out: &mut [f32]) {
    let n = out.len();
    let (ur, vr) = (&ur[..n], &vr[..n]);
    for x in 0..n {
        out[x] = i1.bilinear(x as f32 + ur[x], y as f32 + vr[x]);
    }
}
/// [`warp_row`] written with AVX2 intrinsics and gathers, eight pixels a step: the same floor
/// (`floor_fast`), clamped taps and products in the same order, no FMA, so the values are
/// bit-identical. A group with a coordinate of magnitude 2^30 or more (or not finite), where
/// the vector truncation would differ from Rust's saturating one, and the row's tail run the
/// portable code.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn warp_row_avx2(i1: &Plane, y: usize, ur: &[f32], vr: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = out.len();
    let (ur, vr) = (&ur[..n], &vr[..n]);
    let (w, h) = (i1.w, i1.h);
    assert!(i1.data.len() >= w * h && w * h < (1 << 31) && w > 0 && h > 0);
    let (m, d, sub) = (_mm256_add_ps, _mm256_mul_ps, _mm256_sub_ps);
    let (one, big, sign) = (
        _mm256_set1_ps(1.0),
        _mm256_set1_ps((1u32 << 30) as f32),
        _mm256_set1_ps(-0.0),
    );
    let (zero_i, one_i, wm1, hm1, vw) = (
        _mm256_setzero_si256(),
        _mm256_set1_epi32(1),
        _mm256_set1_epi32(w as i32 - 1),
        _mm256_set1_epi32(h as i32 - 1),
        _mm256_set1_epi32(w as i32),
    );
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let yf = _mm256_set1_ps(y as f32);
    // Macros, not closures (see `sweep_row_avx2`). floor_fast: t = trunc(x); t - 1 where t > x.
    macro_rules! floor {
        ($x:expr) => {{
            let x = $x;
            let t = _mm256_cvtepi32_ps(_mm256_cvttps_epi32(x));
            _mm256_sub_ps(t, _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(t, x), one))
        }};
    }
    macro_rules! clamp {
        ($v:expr, $hi:expr) => {
            _mm256_min_epi32(_mm256_max_epi32($v, zero_i), $hi)
        };
    }
    let mut x = 0;
    while x + 8 <= n {
        // SAFETY: x + 8 <= n for the row slices; the gather indices are clamped into the
        // plane.
        let done = unsafe {
            let xs = m(
                m(_mm256_set1_ps(x as f32), lanes),
                _mm256_loadu_ps(ur.as_ptr().add(x)),
            );
            let ys = m(yf, _mm256_loadu_ps(vr.as_ptr().add(x)));
            // |x| < 2^30 and |y| < 2^30 (false for NaN) in every lane.
            let ok = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_andnot_ps(sign, xs), big),
                _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_andnot_ps(sign, ys), big),
            );
            if _mm256_movemask_ps(ok) != 0xff {
                false
            } else {
                let (xf, yfl) = (floor!(xs), floor!(ys));
                let (fx, fy) = (sub(xs, xf), sub(ys, yfl));
                let (xi, yi) = (_mm256_cvttps_epi32(xf), _mm256_cvttps_epi32(yfl));
                let (x0, x1) = (clamp!(xi, wm1), clamp!(_mm256_add_epi32(xi, one_i), wm1));
                let (y0, y1) = (clamp!(yi, hm1), clamp!(_mm256_add_epi32(yi, one_i), hm1));
                let (r0, r1) = (_mm256_mullo_epi32(y0, vw), _mm256_mullo_epi32(y1, vw));
                macro_rules! g {
                    ($i:expr) => {
                        _mm256_i32gather_ps::<4>(i1.data.as_ptr(), $i)
                    };
                }
                let (p00, p01) = (g!(_mm256_add_epi32(r0, x0)), g!(_mm256_add_epi32(r0, x1)));
                let (p10, p11) = (g!(_mm256_add_epi32(r1, x0)), g!(_mm256_add_epi32(r1, x1)));
                let gx = sub(one, fx);
                let top = m(d(gx, p00), d(fx, p01));
                let bot = m(d(gx, p10), d(fx, p11));
                let r = m(d(sub(one, fy), top), d(fy, bot));
                _mm256_storeu_ps(out.as_mut_ptr().add(x), r);
                true
            }
        };
        if !done {
            for k in x..x + 8 {
                out[k] = i1.bilinear(k as f32 + ur[k], y as f32 + vr[k]);
            }
        }
        x += 8;
    }
    for k in x..n {
        out[k] = i1.bilinear(k as f32 + ur[k], y as f32 + vr[k]);
    }
}

/// Per-task rows of [`data_terms`]: derivatives of i0 and of the warped i1, and the data-term
/// fields.
struct RowScratch {
    a: [Vec<f32>; 5],
    b: [Vec<f32>; 5],
    f: [Vec<f32>; D_N],
}

/// Read-only inputs of [`data_row`].
struct DataCtx<'a> {
    lay: &'a Layout,
    i0: &'a Plane,
    i1w: &'a Plane,
    u: &'a Plane,
    v: &'a Plane,
    tx: &'a [[usize; 6]],
    ty: &'a [[usize; 6]],
}

/// Row `y` of the data terms into the colour rows `c0`, `c1` (`D_N` fields each).
#[inline(always)]
fn data_row(d: &DataCtx, sc: &mut RowScratch, y: usize, c0: &mut [f32], c1: &mut [f32]) {
    row_derivs_pair(d, sc, y);
    let RowScratch { a, b, f } = sc;
    data_fields(d, y, 0, a, b, f);
    scatter_fields::<false>(d.lay, y, d.i0.w, f, c0, c1);
}

/// The derivative rows of `i0` (into `sc.a`) and of the warped `i1` (into `sc.b`) at row `y`.
#[inline(always)]
fn row_derivs_pair(d: &DataCtx, sc: &mut RowScratch, y: usize) {
    let t = &d.ty[y];
    let ys = [y, t[0], t[1], t[2], t[3], t[4], t[5]];
    row_derivs(ys.map(|yy| d.i0.row(yy)), d.tx, &mut sc.a);
    row_derivs(ys.map(|yy| d.i1w.row(yy)), d.tx, &mut sc.b);
}

/// The fields `f` of row `y` (`w` wide) into the colour rows `c0`, `c1` of the split layout:
/// colour `c` takes the pixels `x = 2 j + o`, `o = (y + c) % 2`. `AVX2`: eight slots a step by
/// an even-lane shuffle (only from an AVX2 function: `data_row_avx2`); the same values.
#[inline(always)]
fn scatter_fields<const AVX2: bool>(
    lay: &Layout,
    y: usize,
    w: usize,
    f: &[Vec<f32>; D_N],
    c0: &mut [f32],
    c1: &mut [f32],
) {
    for (c, dst) in [(0usize, c0), (1, c1)] {
        let o = (y + c) & 1;
        // Slots j with 2 j + o < w: all but possibly the last.
        let m = (w - o).div_ceil(2).min(lay.hw);
        if m == 0 {
            continue;
        }
        for (fi, src) in f.iter().enumerate() {
            let dv = &mut dst[fi * lay.rs + 1..fi * lay.rs + 1 + m];
            let sv = &src[o..o + 2 * m - 1];
            let mut j = 0;
            #[cfg(target_arch = "x86_64")]
            if AVX2 {
                // SAFETY: `AVX2` is set only by `data_row_avx2`, which runs where the CPU has
                // AVX2.
                j = unsafe { evens_avx2(sv, dv) };
            }
            for k in j..m {
                dv[k] = sv[2 * k];
            }
        }
    }
}

/// `dv[j] = sv[2 j]` for the whole vectors of eight slots that `sv` covers; returns how many
/// slots it wrote (the rest is the caller's).
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn evens_avx2(sv: &[f32], dv: &mut [f32]) -> usize {
    use std::arch::x86_64::*;
    let mut j = 0;
    while j + 8 <= dv.len() && 2 * j + 16 <= sv.len() {
        // SAFETY: 2 j + 16 <= sv.len() and j + 8 <= dv.len().
        unsafe {
            let p = sv.as_ptr().add(2 * j);
            let ev =
                _mm256_shuffle_ps::<0b10_00_10_00>(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
            let ev = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(ev)));
            _mm256_storeu_ps(dv.as_mut_ptr().add(j), ev);
        }
        j += 8;
    }
    j
}

/// The data-term fields of row `y` from column `from` on, from the derivative rows `a` (of
/// `i0`) and `b` (of the warped `i1`).
#[inline(always)]
fn data_fields(
    d: &DataCtx,
    y: usize,
    from: usize,
    a: &[Vec<f32>; 5],
    b: &[Vec<f32>; 5],
    f: &mut [Vec<f32>; D_N],
) {
    let (i0, i1w) = (d.i0, d.i1w);
    let w = i0.w;
    let (xm, ym) = ((w - 1) as f32, (i0.h - 1) as f32);
    let z2 = ZETA * ZETA;
    let (r0, r1) = (i0.row(y), i1w.row(y));
    let (ur, vr) = (d.u.row(y), d.v.row(y));
    for x in from..w {
        let xs = x as f32 + ur[x];
        let ys = y as f32 + vr[x];
        let valid = (xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym) as u8 as f32;
        let ix = 0.5 * (a[0][x] + b[0][x]);
        let iy = 0.5 * (a[1][x] + b[1][x]);
        let ixx = 0.5 * (a[2][x] + b[2][x]);
        let ixy = 0.5 * (a[3][x] + b[3][x]);
        let iyy = 0.5 * (a[4][x] + b[4][x]);
        f[D_IX][x] = ix;
        f[D_IY][x] = iy;
        f[D_IZ][x] = r1[x] - r0[x];
        f[D_IXX][x] = ixx;
        f[D_IXY][x] = ixy;
        f[D_IYY][x] = iyy;
        f[D_IXZ][x] = b[0][x] - a[0][x];
        f[D_IYZ][x] = b[1][x] - a[1][x];
        f[D_NB][x] = valid / (ix * ix + iy * iy + z2);
        f[D_NGX][x] = valid / (ixx * ixx + ixy * ixy + z2);
        f[D_NGY][x] = valid / (ixy * ixy + iyy * iyy + z2);
    }
}
/// [`data_row`] with the data-term fields and their scatter into the split layout written with
/// AVX2 intrinsics (the derivative rows are the portable code compiled with AVX2): the same
/// operations in the same order, no FMA, so the values are bit-identical
/// (`avx2_refinement_equals_portable`). The compiled copy of the portable loops ran scalar.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn data_row_avx2(
    d: &DataCtx,
    sc: &mut RowScratch,
    y: usize,
    c0: &mut [f32],
    c1: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (i0, i1w) = (d.i0, d.i1w);
    let w = i0.w;
    row_derivs_pair(d, sc, y);
    let RowScratch { a, b, f } = sc;
    let (r0, r1) = (&i0.row(y)[..w], &i1w.row(y)[..w]);
    let (ur, vr) = (&d.u.row(y)[..w], &d.v.row(y)[..w]);
    for k in 0..5 {
        assert!(a[k].len() >= w && b[k].len() >= w);
    }
    for fk in f.iter() {
        assert!(fk.len() >= w);
    }
    let (m, mu, sub) = (_mm256_add_ps, _mm256_mul_ps, _mm256_sub_ps);
    let (xm, ym) = (
        _mm256_set1_ps((w - 1) as f32),
        _mm256_set1_ps((i0.h - 1) as f32),
    );
    let (one, half, z2) = (
        _mm256_set1_ps(1.0),
        _mm256_set1_ps(0.5),
        _mm256_set1_ps(ZETA * ZETA),
    );
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let yf = _mm256_set1_ps(y as f32);
    let mut x = 0;
    while x + 8 <= w {
        // SAFETY: every row holds w values (asserted above) and x + 8 <= w.
        unsafe {
            macro_rules! ld {
                ($a:expr) => {
                    _mm256_loadu_ps($a.as_ptr().add(x))
                };
            }
            macro_rules! st {
                ($k:expr, $v:expr) => {
                    _mm256_storeu_ps(f[$k].as_mut_ptr().add(x), $v)
                };
            }
            let xs = m(m(_mm256_set1_ps(x as f32), lanes), ld!(ur));
            let ys = m(yf, ld!(vr));
            let valid = _mm256_and_ps(super::simd::in_frame_avx2(xs, ys, xm, ym), one);
            let (a0, b0, a1, b1) = (ld!(a[0]), ld!(b[0]), ld!(a[1]), ld!(b[1]));
            let ix = mu(half, m(a0, b0));
            let iy = mu(half, m(a1, b1));
            let ixx = mu(half, m(ld!(a[2]), ld!(b[2])));
            let ixy = mu(half, m(ld!(a[3]), ld!(b[3])));
            let iyy = mu(half, m(ld!(a[4]), ld!(b[4])));
            st!(D_IX, ix);
            st!(D_IY, iy);
            st!(D_IZ, sub(ld!(r1), ld!(r0)));
            st!(D_IXX, ixx);
            st!(D_IXY, ixy);
            st!(D_IYY, iyy);
            st!(D_IXZ, sub(b0, a0));
            st!(D_IYZ, sub(b1, a1));
            st!(D_NB, _mm256_div_ps(valid, m(m(mu(ix, ix), mu(iy, iy)), z2)));
            st!(
                D_NGX,
                _mm256_div_ps(valid, m(m(mu(ixx, ixx), mu(ixy, ixy)), z2))
            );
            st!(
                D_NGY,
                _mm256_div_ps(valid, m(m(mu(ixy, ixy), mu(iyy, iyy)), z2))
            );
        }
        x += 8;
    }
    data_fields(d, y, x, a, b, f);
    scatter_fields::<true>(d.lay, y, w, f, c0, c1);
}

/// The linearized data terms of one scale, computed row by row (in parallel) and scattered into
/// the split layout.
pub(crate) fn data_terms(
    lay: &Layout,
    i0: &Plane,
    i1: &Plane,
    u: &Plane,
    v: &Plane,
    cpu: crate::cpu::CpuLevel,
) -> Split {
    let (w, h) = (i0.w, i0.h);
    let mut i1w = Plane {
        w,
        h,
        data: F1.take_dirty(w * h),
    };
    i1w.data
        .par_chunks_mut(w)
        .enumerate()
        .with_min_len(rows_per_task(w))
        .for_each(|(y, o)| dispatch!(cpu, warp_row, warp_row_avx2, (i1, y, u.row(y), v.row(y), o)));
    let (tx, ty) = (taps(w), taps(h));
    let mut out = lay.zeros(D_N);
    let n = D_N * lay.rs;
    let [o0, o1] = &mut out;
    let d = DataCtx {
        lay,
        i0,
        i1w: &i1w,
        u,
        v,
        tx: &tx,
        ty: &ty,
    };
    o0[n..(h + 1) * n]
        .par_chunks_mut(n)
        .zip(o1[n..(h + 1) * n].par_chunks_mut(n))
        .enumerate()
        .with_min_len(rows_per_task(w))
        .for_each_init(
            || RowScratch {
                a: std::array::from_fn(|_| vec![0.0f32; w]),
                b: std::array::from_fn(|_| vec![0.0f32; w]),
                f: std::array::from_fn(|_| vec![0.0f32; w]),
            },
            |sc, (y, (c0, c1))| dispatch!(cpu, data_row, data_row_avx2, (&d, sc, y, c0, c1)),
        );
    F1.give(i1w.data);
    out
}

/// `&a[off..off + n]`.
#[inline(always)]
fn nbr(a: &[f32], off: usize, n: usize) -> &[f32] {
    &a[off..off + n]
}

/// Smoothness weights `alpha Psi'(|grad(u + du)|^2)` (forward differences) of one row of one
/// colour. `s`: u, v, du, dv at the pixel, at its right neighbour, at its lower neighbour.
#[inline(always)]
fn weights_row(lay: &Layout, y: usize, o: usize, alpha: f32, out: &mut [f32], s: [&[f32]; 12]) {
    let n = lay.n8;
    let [uc, vc, dc, ec, ur, vr, dr, er, ud, vd, dd, ed] = s.map(|a| &a[..n]);
    let out = &mut out[..n];
    // A macro rather than a closure, so the body is inlined into the AVX2 copy and vectorized.
    macro_rules! at {
        ($j:expr, $mr:expr, $md:expr) => {{
            let j: usize = $j;
            let (mr, md): (f32, f32) = ($mr, $md);
            let (pu, pv) = (uc[j] + dc[j], vc[j] + ec[j]);
            let ux = (ur[j] + dr[j] - pu) * mr;
            let vx = (vr[j] + er[j] - pv) * mr;
            let uy = (ud[j] + dd[j] - pu) * md;
            let vy = (vd[j] + ed[j] - pv) * md;
            out[j] = alpha * psi_d(ux * ux + uy * uy + vx * vx + vy * vy);
        }};
    }
    let (_, mr, me, _, fd) = lay.masks(y, o);
    for j in 0..n {
        at!(j, mr[j], me[j] * fd);
    }
}
/// [`weights_row`] written with AVX2 intrinsics, eight slots a step (no scalar tail): the same
/// operations in the same order, no FMA (`sqrt` and division exact), so the values are
/// bit-identical (`avx2_refinement_equals_portable`).
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn weights_row_avx2(
    lay: &Layout,
    y: usize,
    o: usize,
    alpha: f32,
    out: &mut [f32],
    s: [&[f32]; 12],
) {
    use std::arch::x86_64::*;
    let n = lay.n8;
    // Plain loops and macros, not closures (see `sweep_row_avx2`).
    for a in &s {
        assert!(a.len() >= n);
    }
    let [uc, vc, dc, ec, ur, vr, dr, er, ud, vd, dd, ed] = s;
    let out = &mut out[..n];
    let (_, mr, me, _, fd) = lay.masks(y, o);
    let (mr, me) = (&mr[..n], &me[..n]);
    let (m, d, sub) = (_mm256_add_ps, _mm256_mul_ps, _mm256_sub_ps);
    let (va, vfd, eps2, half) = (
        _mm256_set1_ps(alpha),
        _mm256_set1_ps(fd),
        _mm256_set1_ps(EPS * EPS),
        _mm256_set1_ps(0.5),
    );
    let mut j = 0;
    while j < n {
        // SAFETY: every slice holds n values (asserted above) and j + 8 <= n.
        unsafe {
            macro_rules! ld {
                ($a:expr) => {
                    _mm256_loadu_ps($a.as_ptr().add(j))
                };
            }
            let (vmr, vmd) = (ld!(mr), d(ld!(me), vfd));
            let (pu, pv) = (m(ld!(uc), ld!(dc)), m(ld!(vc), ld!(ec)));
            let ux = d(sub(m(ld!(ur), ld!(dr)), pu), vmr);
            let vx = d(sub(m(ld!(vr), ld!(er)), pv), vmr);
            let uy = d(sub(m(ld!(ud), ld!(dd)), pu), vmd);
            let vy = d(sub(m(ld!(vd), ld!(ed)), pv), vmd);
            let s2 = m(m(m(d(ux, ux), d(uy, uy)), d(vx, vx)), d(vy, vy));
            let psi = _mm256_div_ps(half, _mm256_sqrt_ps(m(s2, eps2)));
            _mm256_storeu_ps(out.as_mut_ptr().add(j), d(va, psi));
        }
        j += 8;
    }
}

/// Weights of one [`consts_row`] call.
struct ConstK {
    delta: f32,
    gamma: f32,
    om: f32,
}

/// Sweep constants of one row of one colour (fields `C_*` of `out`, each `rs` long, slot 1 on).
/// `s`: the 11 data-term fields, du, dv, u, v at the pixel, u, v at the left, right, upper and
/// lower neighbours, the smoothness weights of the left, own and upper edges.
#[inline(always)]
fn consts_row(lay: &Layout, y: usize, o: usize, k: &ConstK, out: &mut [f32], s: [&[f32]; 26]) {
    let [ix, iy, iz, ixx, ixy, iyy, ixz, iyz, nb, ngx, ngy, dc, ec, uc, vc, ul, vl, ur, vr, uu, vu, ud, vd, wsl, wsc, wsu] =
        s.map(|a| &a[..lay.n8]);
    let (rs, n) = (lay.rs, lay.n8);
    let (delta, gamma, om) = (k.delta, k.gamma, k.om);
    let (o_a12, rest) = out.split_at_mut(rs);
    let (o_r1, rest) = rest.split_at_mut(rs);
    let (o_r2, rest) = rest.split_at_mut(rs);
    let (o_i1, o_i2) = rest.split_at_mut(rs);
    let (o_a12, o_r1, o_r2) = (
        &mut o_a12[1..1 + n],
        &mut o_r1[1..1 + n],
        &mut o_r2[1..1 + n],
    );
    let (o_i1, o_i2) = (&mut o_i1[1..1 + n], &mut o_i2[1..1 + n]);
    // A macro rather than a closure, so the body is inlined into the AVX2 copy and vectorized.
    macro_rules! at {
        ($j:expr, $m:expr) => {{
            let j: usize = $j;
            let (ml, mr, mu, md): (f32, f32, f32, f32) = $m;
            let (dk, ek) = (dc[j], ec[j]);
            let rb = iz[j] + ix[j] * dk + iy[j] * ek;
            let wb = delta * nb[j] * psi_d(nb[j] * rb * rb);
            let rx = ixz[j] + ixx[j] * dk + ixy[j] * ek;
            let ry = iyz[j] + ixy[j] * dk + iyy[j] * ek;
            let pg = gamma * psi_d(ngx[j] * rx * rx + ngy[j] * ry * ry);
            let (wx, wy) = (ngx[j] * pg, ngy[j] * pg);
            let a11 = wb * ix[j] * ix[j] + wx * ixx[j] * ixx[j] + wy * ixy[j] * ixy[j];
            let a12 = wb * ix[j] * iy[j] + wx * ixx[j] * ixy[j] + wy * ixy[j] * iyy[j];
            let a22 = wb * iy[j] * iy[j] + wx * ixy[j] * ixy[j] + wy * iyy[j] * iyy[j];
            let b1 = -(wb * ix[j] * iz[j] + wx * ixx[j] * ixz[j] + wy * ixy[j] * iyz[j]);
            let b2 = -(wb * iy[j] * iz[j] + wx * ixy[j] * ixz[j] + wy * iyy[j] * iyz[j]);
            let wl = wsl[j] * ml;
            let wr = wsc[j] * mr;
            let wu = wsu[j] * mu;
            let wd = wsc[j] * md;
            let r1 = b1
                + wl * (ul[j] - uc[j])
                + wr * (ur[j] - uc[j])
                + wu * (uu[j] - uc[j])
                + wd * (ud[j] - uc[j]);
            let r2 = b2
                + wl * (vl[j] - vc[j])
                + wr * (vr[j] - vc[j])
                + wu * (vu[j] - vc[j])
                + wd * (vd[j] - vc[j]);
            let sw = wl + wr + wu + wd;
            o_a12[j] = a12;
            o_r1[j] = r1;
            o_r2[j] = r2;
            o_i1[j] = om / (a11 + sw).max(1e-12);
            o_i2[j] = om / (a22 + sw).max(1e-12);
        }};
    }
    let (ml, mr, me, fu, fd) = lay.masks(y, o);
    for j in 0..n {
        at!(j, (ml[j], mr[j], me[j] * fu, me[j] * fd));
    }
}
/// [`consts_row`] written with AVX2 intrinsics, eight slots a step (no scalar tail): the same
/// operations in the same order, no FMA (`sqrt` and division are exact in both), so the values
/// are bit-identical (`avx2_refinement_equals_portable`).
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn consts_row_avx2(
    lay: &Layout,
    y: usize,
    o: usize,
    k: &ConstK,
    out: &mut [f32],
    s: [&[f32]; 26],
) {
    use std::arch::x86_64::*;
    let (rs, n) = (lay.rs, lay.n8);
    // Plain loops and macros, not closures (see `sweep_row_avx2`).
    for a in &s {
        assert!(a.len() >= n);
    }
    let [ix, iy, iz, ixx, ixy, iyy, ixz, iyz, nb, ngx, ngy, dc, ec, uc, vc, ul, vl, ur, vr, uu, vu, ud, vd, wsl, wsc, wsu] =
        s;
    let (o_a12, rest) = out.split_at_mut(rs);
    let (o_r1, rest) = rest.split_at_mut(rs);
    let (o_r2, rest) = rest.split_at_mut(rs);
    let (o_i1, o_i2) = rest.split_at_mut(rs);
    let (o_a12, o_r1, o_r2) = (
        &mut o_a12[1..1 + n],
        &mut o_r1[1..1 + n],
        &mut o_r2[1..1 + n],
    );
    let (o_i1, o_i2) = (&mut o_i1[1..1 + n], &mut o_i2[1..1 + n]);
    let (ml, mr, me, fu, fd) = lay.masks(y, o);
    let (ml, mr, me) = (&ml[..n], &mr[..n], &me[..n]);
    let (delta, gamma, om) = (
        _mm256_set1_ps(k.delta),
        _mm256_set1_ps(k.gamma),
        _mm256_set1_ps(k.om),
    );
    let (vfu, vfd, eps2, half, tiny, sign) = (
        _mm256_set1_ps(fu),
        _mm256_set1_ps(fd),
        _mm256_set1_ps(EPS * EPS),
        _mm256_set1_ps(0.5),
        _mm256_set1_ps(1e-12),
        _mm256_set1_ps(-0.0),
    );
    let (m, d, sub) = (_mm256_add_ps, _mm256_mul_ps, _mm256_sub_ps);
    // psi_d(s2) = 0.5 / sqrt(s2 + eps^2), as `psi_d`.
    macro_rules! psi {
        ($s2:expr) => {
            _mm256_div_ps(half, _mm256_sqrt_ps(m($s2, eps2)))
        };
    }
    let mut j = 0;
    while j < n {
        // SAFETY: every slice holds n values (checked by the slicing above) and j + 8 <= n.
        unsafe {
            macro_rules! ld {
                ($a:expr) => {
                    _mm256_loadu_ps($a.as_ptr().add(j))
                };
            }
            let (dk, ek) = (ld!(dc), ld!(ec));
            let (vix, viy, viz) = (ld!(ix), ld!(iy), ld!(iz));
            let (vixx, vixy, viyy) = (ld!(ixx), ld!(ixy), ld!(iyy));
            let (vixz, viyz) = (ld!(ixz), ld!(iyz));
            let (vnb, vngx, vngy) = (ld!(nb), ld!(ngx), ld!(ngy));
            let rb = m(m(viz, d(vix, dk)), d(viy, ek));
            let wb = d(d(delta, vnb), psi!(d(d(vnb, rb), rb)));
            let rx = m(m(vixz, d(vixx, dk)), d(vixy, ek));
            let ry = m(m(viyz, d(vixy, dk)), d(viyy, ek));
            let pg = d(gamma, psi!(m(d(d(vngx, rx), rx), d(d(vngy, ry), ry))));
            let (wx, wy) = (d(vngx, pg), d(vngy, pg));
            let a11 = m(
                m(d(d(wb, vix), vix), d(d(wx, vixx), vixx)),
                d(d(wy, vixy), vixy),
            );
            let a12 = m(
                m(d(d(wb, vix), viy), d(d(wx, vixx), vixy)),
                d(d(wy, vixy), viyy),
            );
            let a22 = m(
                m(d(d(wb, viy), viy), d(d(wx, vixy), vixy)),
                d(d(wy, viyy), viyy),
            );
            let b1 = _mm256_xor_ps(
                m(
                    m(d(d(wb, vix), viz), d(d(wx, vixx), vixz)),
                    d(d(wy, vixy), viyz),
                ),
                sign,
            );
            let b2 = _mm256_xor_ps(
                m(
                    m(d(d(wb, viy), viz), d(d(wx, vixy), vixz)),
                    d(d(wy, viyy), viyz),
                ),
                sign,
            );
            let e = ld!(me);
            let wl = d(ld!(wsl), ld!(ml));
            let wr = d(ld!(wsc), ld!(mr));
            let wu = d(ld!(wsu), d(e, vfu));
            let wd = d(ld!(wsc), d(e, vfd));
            let (pu, pv) = (ld!(uc), ld!(vc));
            let r1 = m(
                m(
                    m(m(b1, d(wl, sub(ld!(ul), pu))), d(wr, sub(ld!(ur), pu))),
                    d(wu, sub(ld!(uu), pu)),
                ),
                d(wd, sub(ld!(ud), pu)),
            );
            let r2 = m(
                m(
                    m(m(b2, d(wl, sub(ld!(vl), pv))), d(wr, sub(ld!(vr), pv))),
                    d(wu, sub(ld!(vu), pv)),
                ),
                d(wd, sub(ld!(vd), pv)),
            );
            let sw = m(m(m(wl, wr), wu), wd);
            macro_rules! st {
                ($o:expr, $v:expr) => {
                    _mm256_storeu_ps($o.as_mut_ptr().add(j), $v)
                };
            }
            st!(o_a12, a12);
            st!(o_r1, r1);
            st!(o_r2, r2);
            st!(o_i1, _mm256_div_ps(om, _mm256_max_ps(m(a11, sw), tiny)));
            st!(o_i2, _mm256_div_ps(om, _mm256_max_ps(m(a22, sw), tiny)));
        }
        j += 8;
    }
}

/// One SOR half-sweep over a row of one colour: updates the increments `cu`, `cv` in place.
/// `s`: the constants a12, r1, r2, i1, i2, the other colour's du, dv at the left, right, upper
/// and lower neighbours, the smoothness weights of the left, own and upper edges.
#[inline(always)]
fn sweep_row(
    lay: &Layout,
    y: usize,
    o: usize,
    keep: f32,
    cu: &mut [f32],
    cv: &mut [f32],
    s: [&[f32]; 16],
) {
    let n = lay.n8;
    let [a12, r1, r2, i1, i2, lu, lv, ru, rv, au, av, bu, bv, wsl, wsc, wsu] = s.map(|a| &a[..n]);
    let (cu, cv) = (&mut cu[..n], &mut cv[..n]);
    // A macro rather than a closure, so the body is inlined into the AVX2 copy and vectorized.
    macro_rules! at {
        ($j:expr, $m:expr) => {{
            let j: usize = $j;
            let (ml, mr, mu, md): (f32, f32, f32, f32) = $m;
            let (wl, wr, wu, wd) = (wsl[j] * ml, wsc[j] * mr, wsu[j] * mu, wsc[j] * md);
            let su = wl * lu[j] + wr * ru[j] + wu * au[j] + wd * bu[j];
            let sv = wl * lv[j] + wr * rv[j] + wu * av[j] + wd * bv[j];
            let nu = keep * cu[j] + i1[j] * (r1[j] - a12[j] * cv[j] + su);
            let nv = keep * cv[j] + i2[j] * (r2[j] - a12[j] * nu + sv);
            cu[j] = nu;
            cv[j] = nv;
        }};
    }
    let (ml, mr, me, fu, fd) = lay.masks(y, o);
    for j in 0..n {
        at!(j, (ml[j], mr[j], me[j] * fu, me[j] * fd));
    }
}
/// [`sweep_row`] written with AVX2 intrinsics, eight slots a step over the row's `n8` slots
/// (no remainder: `n8` is a multiple of 8): the same products and sums in the same order, no
/// FMA, so the values are bit-identical (`avx2_refinement_equals_portable`). The compiled copy
/// of the portable loop kept its 18 row pointers on the stack and ran a scalar tail.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sweep_row_avx2(
    lay: &Layout,
    y: usize,
    o: usize,
    keep: f32,
    cu: &mut [f32],
    cv: &mut [f32],
    s: [&[f32]; 16],
) {
    use std::arch::x86_64::*;
    let n = lay.n8;
    // Plain loops and macros, not closures: `array::map` and closures called per element did
    // not inline into this AVX2 function.
    for a in &s {
        assert!(a.len() >= n);
    }
    let [a12, r1, r2, i1, i2, lu, lv, ru, rv, au, av, bu, bv, wsl, wsc, wsu] = s;
    let (cu, cv) = (&mut cu[..n], &mut cv[..n]);
    let (ml, mr, me, fu, fd) = lay.masks(y, o);
    let (ml, mr, me) = (&ml[..n], &mr[..n], &me[..n]);
    let (vk, vfu, vfd) = (_mm256_set1_ps(keep), _mm256_set1_ps(fu), _mm256_set1_ps(fd));
    let mut j = 0;
    while j < n {
        // SAFETY: every slice holds n values (checked by the slicing above) and j + 8 <= n.
        unsafe {
            macro_rules! ld {
                ($a:expr) => {
                    _mm256_loadu_ps($a.as_ptr().add(j))
                };
            }
            let (m, d) = (_mm256_add_ps, _mm256_mul_ps);
            let e = ld!(me);
            let wl = d(ld!(wsl), ld!(ml));
            let wr = d(ld!(wsc), ld!(mr));
            let wu = d(ld!(wsu), d(e, vfu));
            let wd = d(ld!(wsc), d(e, vfd));
            let su = m(
                m(m(d(wl, ld!(lu)), d(wr, ld!(ru))), d(wu, ld!(au))),
                d(wd, ld!(bu)),
            );
            let sv = m(
                m(m(d(wl, ld!(lv)), d(wr, ld!(rv))), d(wu, ld!(av))),
                d(wd, ld!(bv)),
            );
            let (ou, ov) = (ld!(cu), ld!(cv));
            let a = ld!(a12);
            let nu = m(
                d(vk, ou),
                d(ld!(i1), m(_mm256_sub_ps(ld!(r1), d(a, ov)), su)),
            );
            let nv = m(
                d(vk, ov),
                d(ld!(i2), m(_mm256_sub_ps(ld!(r2), d(a, nu)), sv)),
            );
            _mm256_storeu_ps(cu.as_mut_ptr().add(j), nu);
            _mm256_storeu_ps(cv.as_mut_ptr().add(j), nv);
        }
        j += 8;
    }
}

/// Refines (u, v) in place (one linearization, `prm.outer` fixed-point iterations of
/// `prm.inner` red-black SOR sweeps each). Images are in [0, 255].
pub(crate) fn refine(i0: &Plane, i1: &Plane, u: &mut Plane, v: &mut Plane, prm: &VarParams) {
    let (w, h) = (i0.w, i0.h);
    if prm.outer == 0 || w * h == 0 {
        return;
    }
    let lay = Layout::new(w, h);
    // Every kernel runs over the `n8` slots of a row (see `Layout::masks`).
    let (rs, hw) = (lay.rs, lay.n8);
    let dt = data_terms(&lay, i0, i1, u, v, prm.cpu);
    let us = lay.scatter(&u.data);
    let vs = lay.scatter(&v.data);
    let mut du = lay.zeros(1);
    let mut dv = lay.zeros(1);
    let mut ws = lay.zeros(1);
    let mut cf = lay.zeros(C_N);
    let om = prm.omega;
    let keep = 1.0 - om;
    let (alpha, delta, gamma) = (prm.alpha, prm.delta, prm.gamma);
    for _ in 0..prm.outer {
        // Smoothness weights alpha Psi'(|grad(u + du)|^2), forward differences.
        for c in 0..2 {
            let oc = 1 - c;
            let (us, vs, du, dv, lay) = (&us, &vs, &du, &dv, &lay);
            lay.for_rows(&mut ws[c], 1, |y, out| {
                let o = (y + c) & 1;
                let r = (y + 1) * rs;
                let out = &mut out[1..1 + hw];
                let s = [
                    &us[c][r + 1..],
                    &vs[c][r + 1..],
                    &du[c][r + 1..],
                    &dv[c][r + 1..],
                    &us[oc][r + 1 + o..],
                    &vs[oc][r + 1 + o..],
                    &du[oc][r + 1 + o..],
                    &dv[oc][r + 1 + o..],
                    &us[oc][r + rs + 1..],
                    &vs[oc][r + rs + 1..],
                    &du[oc][r + rs + 1..],
                    &dv[oc][r + rs + 1..],
                ];
                dispatch!(
                    prm.cpu,
                    weights_row,
                    weights_row_avx2,
                    (lay, y, o, alpha, out, s)
                );
            });
        }
        // Sweep constants at the current increment.
        for c in 0..2 {
            let oc = 1 - c;
            let (us, vs, du, dv, dt, ws, lay) = (&us, &vs, &du, &dv, &dt, &ws, &lay);
            lay.for_rows(&mut cf[c], C_N, |y, out| {
                let o = (y + c) & 1;
                let r = (y + 1) * rs;
                let dtr = (y + 1) * D_N * rs;
                let fld = |f: usize| &dt[c][dtr + f * rs + 1..dtr + f * rs + 1 + hw];
                let s = [
                    fld(D_IX),
                    fld(D_IY),
                    fld(D_IZ),
                    fld(D_IXX),
                    fld(D_IXY),
                    fld(D_IYY),
                    fld(D_IXZ),
                    fld(D_IYZ),
                    fld(D_NB),
                    fld(D_NGX),
                    fld(D_NGY),
                    &du[c][r + 1..r + 1 + hw],
                    &dv[c][r + 1..r + 1 + hw],
                    &us[c][r + 1..r + 1 + hw],
                    &vs[c][r + 1..r + 1 + hw],
                    nbr(&us[oc], r + o, hw),
                    nbr(&vs[oc], r + o, hw),
                    nbr(&us[oc], r + 1 + o, hw),
                    nbr(&vs[oc], r + 1 + o, hw),
                    nbr(&us[oc], r - rs + 1, hw),
                    nbr(&vs[oc], r - rs + 1, hw),
                    nbr(&us[oc], r + rs + 1, hw),
                    nbr(&vs[oc], r + rs + 1, hw),
                    nbr(&ws[oc], r + o, hw),
                    nbr(&ws[c], r + 1, hw),
                    nbr(&ws[oc], r - rs + 1, hw),
                ];
                let k = ConstK { delta, gamma, om };
                dispatch!(
                    prm.cpu,
                    consts_row,
                    consts_row_avx2,
                    (lay, y, o, &k, out, s)
                );
            });
        }
        for _ in 0..prm.inner {
            for c in 0..2 {
                let oc = 1 - c;
                let (mu, ou) = split_pair(&mut du, c);
                let (mv, ov) = split_pair(&mut dv, c);
                let (f, ws, lay) = (&cf[c], &ws, &lay);
                let (mu_i, mv_i) = (&mut mu[rs..rs * (h + 1)], &mut mv[rs..rs * (h + 1)]);
                mu_i.par_chunks_mut(rs)
                    .zip(mv_i.par_chunks_mut(rs))
                    .enumerate()
                    .with_min_len(rows_per_task(w))
                    .for_each(|(y, (cu, cv))| {
                        let o = (y + c) & 1;
                        let r = (y + 1) * rs;
                        let fr = (y + 1) * C_N * rs;
                        let g = |k: usize| &f[fr + k * rs + 1..fr + k * rs + 1 + hw];
                        let s = [
                            g(C_A12),
                            g(C_R1),
                            g(C_R2),
                            g(C_I1),
                            g(C_I2),
                            nbr(ou, r + o, hw),
                            nbr(ov, r + o, hw),
                            nbr(ou, r + 1 + o, hw),
                            nbr(ov, r + 1 + o, hw),
                            nbr(ou, r - rs + 1, hw),
                            nbr(ov, r - rs + 1, hw),
                            nbr(ou, r + rs + 1, hw),
                            nbr(ov, r + rs + 1, hw),
                            nbr(&ws[oc], r + o, hw),
                            nbr(&ws[c], r + 1, hw),
                            nbr(&ws[oc], r - rs + 1, hw),
                        ];
                        let cu = &mut cu[1..1 + hw];
                        let cv = &mut cv[1..1 + hw];
                        dispatch!(
                            prm.cpu,
                            sweep_row,
                            sweep_row_avx2,
                            (lay, y, o, keep, cu, cv, s)
                        );
                    });
            }
        }
    }
    lay.add_to(&du, &mut u.data);
    lay.add_to(&dv, &mut v.data);
    for q in [dt, us, vs, du, dv, ws, cf] {
        give(q);
    }
}

/// (`&mut v[c]`, `&v[1 - c]`).
fn split_pair(v: &mut Split, c: usize) -> (&mut [f32], &[f32]) {
    let (a, b) = v.split_at_mut(1);
    if c == 0 {
        (&mut a[0], &b[0])
    } else {
        (&mut b[0], &a[0])
    }
}

/// Plain f64 reference of [`refine`]: same discretization, written pixel by pixel with 2-D
/// indexing and explicit neighbour checks.
#[cfg(test)]
pub(crate) fn refine_reference(
    i0: &Plane,
    i1: &Plane,
    u: &mut Plane,
    v: &mut Plane,
    prm: &VarParams,
) {
    let (w, h) = (i0.w, i0.h);
    if prm.outer == 0 || w * h == 0 {
        return;
    }
    let at = |p: &[f64], x: isize, y: isize| {
        p[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize]
    };
    let dxr = |p: &[f64]| -> Vec<f64> {
        (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as isize, (k / w) as isize);
                0.5 * (at(p, x + 1, y) - at(p, x - 1, y))
            })
            .collect()
    };
    let dyr = |p: &[f64]| -> Vec<f64> {
        (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as isize, (k / w) as isize);
                0.5 * (at(p, x, y + 1) - at(p, x, y - 1))
            })
            .collect()
    };
    let a: Vec<f64> = i0.data.iter().map(|&q| q as f64).collect();
    let mut bw = vec![0.0f64; w * h];
    let mut valid = vec![false; w * h];
    for k in 0..w * h {
        let xs = (k % w) as f32 + u.data[k];
        let ys = (k / w) as f32 + v.data[k];
        valid[k] = xs >= 0.0 && xs <= (w - 1) as f32 && ys >= 0.0 && ys <= (h - 1) as f32;
        bw[k] = i1.bilinear(xs, ys) as f64;
    }
    let (ax, ay, bx, by) = (dxr(&a), dyr(&a), dxr(&bw), dyr(&bw));
    let (axx, axy, ayy) = (dxr(&ax), dyr(&ax), dyr(&ay));
    let (bxx, bxy, byy) = (dxr(&bx), dyr(&bx), dyr(&by));
    let (eps2, z2) = ((EPS as f64).powi(2), (ZETA as f64).powi(2));
    let psi = |s2: f64| 0.5 / (s2 + eps2).sqrt();
    let (alpha, delta, gamma) = (prm.alpha as f64, prm.delta as f64, prm.gamma as f64);
    let mut du = vec![0.0f64; w * h];
    let mut dv = vec![0.0f64; w * h];
    let uu: Vec<f64> = u.data.iter().map(|&q| q as f64).collect();
    let vv: Vec<f64> = v.data.iter().map(|&q| q as f64).collect();
    let mut coef = vec![[0.0f64; 5]; w * h];
    let mut ws = vec![0.0f64; w * h];
    for _ in 0..prm.outer {
        for k in 0..w * h {
            let ix = 0.5 * (ax[k] + bx[k]);
            let iy = 0.5 * (ay[k] + by[k]);
            let ixx = 0.5 * (axx[k] + bxx[k]);
            let ixy = 0.5 * (axy[k] + bxy[k]);
            let iyy = 0.5 * (ayy[k] + byy[k]);
            let (iz, ixz, iyz) = (bw[k] - a[k], bx[k] - ax[k], by[k] - ay[k]);
            if !valid[k] {
                coef[k] = [0.0; 5];
                continue;
            }
            let nb = 1.0 / (ix * ix + iy * iy + z2);
            let ngx = 1.0 / (ixx * ixx + ixy * ixy + z2);
            let ngy = 1.0 / (ixy * ixy + iyy * iyy + z2);
            let rb = iz + ix * du[k] + iy * dv[k];
            let rx = ixz + ixx * du[k] + ixy * dv[k];
            let ry = iyz + ixy * du[k] + iyy * dv[k];
            let wb = delta * nb * psi(nb * rb * rb);
            let pg = psi(ngx * rx * rx + ngy * ry * ry);
            let (wx, wy) = (gamma * ngx * pg, gamma * ngy * pg);
            coef[k] = [
                wb * ix * ix + wx * ixx * ixx + wy * ixy * ixy,
                wb * ix * iy + wx * ixx * ixy + wy * ixy * iyy,
                wb * iy * iy + wx * ixy * ixy + wy * iyy * iyy,
                -(wb * ix * iz + wx * ixx * ixz + wy * ixy * iyz),
                -(wb * iy * iz + wx * ixy * ixz + wy * iyy * iyz),
            ];
        }
        for y in 0..h {
            for x in 0..w {
                let k = y * w + x;
                let fu = |q: usize| uu[q] + du[q];
                let fv = |q: usize| vv[q] + dv[q];
                let (ux, vx) = if x + 1 < w {
                    (fu(k + 1) - fu(k), fv(k + 1) - fv(k))
                } else {
                    (0.0, 0.0)
                };
                let (uy, vy) = if y + 1 < h {
                    (fu(k + w) - fu(k), fv(k + w) - fv(k))
                } else {
                    (0.0, 0.0)
                };
                ws[k] = alpha * psi(ux * ux + uy * uy + vx * vx + vy * vy);
            }
        }
        for _ in 0..prm.inner {
            // Red-black order: all pixels with even x + y, then the others.
            for colour in 0..2 {
                for y in 0..h {
                    for x in 0..w {
                        if (x + y) % 2 != colour {
                            continue;
                        }
                        let k = y * w + x;
                        // (neighbour index, weight of the shared edge)
                        let mut nbrs = Vec::with_capacity(4);
                        if x > 0 {
                            nbrs.push((k - 1, ws[k - 1]));
                        }
                        if x + 1 < w {
                            nbrs.push((k + 1, ws[k]));
                        }
                        if y > 0 {
                            nbrs.push((k - w, ws[k - w]));
                        }
                        if y + 1 < h {
                            nbrs.push((k + w, ws[k]));
                        }
                        let sw: f64 = nbrs.iter().map(|n| n.1).sum();
                        let su: f64 = nbrs.iter().map(|&(q, c)| c * (uu[q] + du[q])).sum();
                        let sv: f64 = nbrs.iter().map(|&(q, c)| c * (vv[q] + dv[q])).sum();
                        let [a11, a12, a22, b1, b2] = coef[k];
                        let om = prm.omega as f64;
                        if a11 + sw > 1e-12 {
                            let nu = (b1 - a12 * dv[k] + su - sw * uu[k]) / (a11 + sw);
                            du[k] += om * (nu - du[k]);
                        }
                        if a22 + sw > 1e-12 {
                            let nv = (b2 - a12 * du[k] + sv - sw * vv[k]) / (a22 + sw);
                            dv[k] += om * (nv - dv[k]);
                        }
                    }
                }
            }
        }
    }
    for k in 0..w * h {
        u.data[k] = (uu[k] + du[k]) as f32;
        v.data[k] = (vv[k] + dv[k]) as f32;
    }
}

#[cfg(test)]
mod warp_tests {
    use super::*;

    /// The AVX2 warp row equals the portable one bit for bit, with flows that leave the frame
    /// on every side, fractional and integer positions, and lanes with huge, infinite and NaN
    /// coordinates (those groups take the portable code).
    #[test]
    fn warp_row_avx2_matches_portable() {
        if !crate::cpu::CpuLevel::detect().avx2() {
            eprintln!("skipped: this CPU has no AVX2");
            return;
        }
        for (w, h) in [(37usize, 11usize), (8, 3), (5, 7), (64, 2)] {
            let i1 = Plane {
                w,
                h,
                data: (0..w * h)
                    .map(|k| ((k * 7919) % 255) as f32 * 0.9)
                    .collect(),
            };
            for y in 0..h {
                let ur: Vec<f32> = (0..w)
                    .map(|x| match (x * 13 + y) % 17 {
                        0 => 3e9,
                        1 => f32::NAN,
                        2 => -f32::INFINITY,
                        3 => 2.0,
                        k => (k as f32 - 9.0) * 1.37,
                    })
                    .collect();
                let vr: Vec<f32> = (0..w)
                    .map(|x| ((x + 3 * y) % 9) as f32 * 0.83 - 3.2)
                    .collect();
                let mut plain = vec![0f32; w];
                let mut fast = vec![0f32; w];
                warp_row(&i1, y, &ur, &vr, &mut plain);
                #[cfg(target_arch = "x86_64")]
                // SAFETY: AVX2 checked above.
                unsafe {
                    warp_row_avx2(&i1, y, &ur, &vr, &mut fast)
                };
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fast), bits(&plain), "{w}x{h} row {y}");
            }
        }
    }
}
