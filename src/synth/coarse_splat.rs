//! The flows at t from a coarser splat ([`SynthOptions::splat_scale`]: half size in
//! `balanced`, quarter size in `fast`, the scale each preset's flow is searched at).
//!
//! The pair's flow is searched at half (`balanced`) or quarter (`fast`) resolution and brought
//! to full size by a bilinear step, so splatting it per full-resolution pixel spends most of
//! the synthesis on interpolated values. Here each keyframe's flow and splat weights are
//! averaged over f x f cells (f = 2 or 4) once per pair (in the context), and per t splatted,
//! crack-filled, turned into flows at t and push-pull filled at that size (the same steps as
//! the full-size path, `super::flows_at_t`, on 1/f^2 of the pixels); one bilinear step brings
//! the flows at t, the splats' confidences and the motion magnitude back to full size. The
//! warps and the compositor still run per full-resolution pixel. Measured against the
//! full-size splat on the dev triplets and the large-motion set (docs/TUNING.md, "Coarse
//! splat"): better at both presets, and cheaper.

use super::splat::{self, Splat};
use super::{PairContext, SynthOptions};
use crate::flow::FlowField;
use crate::scratch;
use ndarray::Array2;
use rayon::prelude::*;

/// Both keyframes' flows at the splat's size (in its pixels), t-independent: made once per
/// pair by [`coarse_sources`]; their splat weights are the context's `src0`, `src1`.
pub(crate) struct CoarseFlows {
    pub w2: usize,
    pub h2: usize,
    /// How many times smaller than the frame (2 or 4).
    pub f: usize,
    pub u0: Vec<f32>,
    pub v0: Vec<f32>,
    pub u1: Vec<f32>,
    pub v1: Vec<f32>,
}

impl CoarseFlows {
    /// The buffers go back to the scratch pool.
    pub fn recycle(self) {
        for b in [self.u0, self.v0, self.u1, self.v1] {
            scratch::F1.give(b);
        }
    }
}

/// A frame side at the splat's size, `f` times smaller (rounded up).
pub(crate) fn coarse(n: usize, f: usize) -> usize {
    n.div_ceil(f)
}

/// One keyframe's splat inputs at `f` times smaller size (`f` 2 or 4): over each f x f cell
/// of the full-size frame (cells clipped at the frame's edge repeat their last row or column),
/// the mean flow in coarse pixels and the mean of the full-size source weights
/// `splat::source_weight` (z u, z v in coarse pixels, z g, z).
pub(crate) fn coarse_sources(
    fl: &FlowField,
    err: &Array2<f32>,
    (w, h): (usize, usize),
    f: usize,
    dt: (f32, f32),
) -> (Vec<f32>, Vec<f32>, Vec<[f32; 4]>) {
    coarse_sources_on(
        fl,
        err,
        (w, h),
        f,
        dt,
        crate::cpu::CpuLevel::detect().avx2(),
    )
}

/// [`coarse_sources`] with the AVX2 build of its rows where `avx2` (equal bits either way).
fn coarse_sources_on(
    fl: &FlowField,
    err: &Array2<f32>,
    (w, h): (usize, usize),
    f: usize,
    (depth_px, thr_px): (f32, f32),
    avx2: bool,
) -> (Vec<f32>, Vec<f32>, Vec<[f32; 4]>) {
    assert!(f == 2 || f == 4, "splat factor 2 or 4");
    let (u, v) = (fl.u.as_slice().unwrap(), fl.v.as_slice().unwrap());
    let e = err.as_slice().unwrap();
    let (w2, h2) = (coarse(w, f), coarse(h, f));
    let n2 = w2 * h2;
    let mut u2 = scratch::F1.take_dirty(n2); // every element is written
    let mut v2 = scratch::F1.take_dirty(n2);
    let mut s2 = scratch::F4.take_dirty(n2);
    let src = CellSrc {
        u,
        v,
        e,
        w,
        h,
        depth_px,
        thr_px,
    };
    u2.par_chunks_mut(w2)
        .zip(v2.par_chunks_mut(w2))
        .zip(s2.par_chunks_mut(w2))
        .enumerate()
        .for_each_init(
            || vec![[0f32; 4]; f * w],
            |q, (y2, ((ru, rv), rs))| match f {
                2 => cell_row::<2>(&src, y2, q, (ru, rv, rs), avx2),
                _ => cell_row::<4>(&src, y2, q, (ru, rv, rs), avx2),
            },
        );
    (u2, v2, s2)
}

/// The full-size inputs of [`coarse_sources`].
struct CellSrc<'a> {
    u: &'a [f32],
    v: &'a [f32],
    e: &'a [f32],
    w: usize,
    h: usize,
    depth_px: f32,
    thr_px: f32,
}

/// Row `y2` of [`coarse_sources`] at factor `F`, compiled for AVX2 where `avx2` (the same
/// arithmetic in the same order: equal bits).
fn cell_row<const F: usize>(
    s: &CellSrc,
    y2: usize,
    q: &mut [[f32; 4]],
    out: (&mut [f32], &mut [f32], &mut [[f32; 4]]),
    avx2: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: the CPU supports AVX2 (checked by the caller through `CpuLevel`).
        return unsafe { cell_row_avx2::<F>(s, y2, q, out) };
    }
    let _ = avx2;
    cell_row_body::<F>(s, y2, q, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cell_row_avx2<const F: usize>(
    s: &CellSrc,
    y2: usize,
    q: &mut [[f32; 4]],
    out: (&mut [f32], &mut [f32], &mut [[f32; 4]]),
) {
    cell_row_body::<F>(s, y2, q, out)
}

/// The plain row of [`coarse_sources_reference`] with the cell size a constant and the cells that lie
/// wholly inside the frame summed without clamping (same terms, same order).
#[inline(always)]
fn cell_row_body<const F: usize>(
    s: &CellSrc,
    y2: usize,
    q: &mut [[f32; 4]],
    (ru, rv, rs): (&mut [f32], &mut [f32], &mut [[f32; 4]]),
) {
    let (w, h) = (s.w, s.h);
    // Means (/f^2), flows in coarse pixels (/f more): exact powers of two.
    let (mf, mw) = (1.0 / (F * F * F) as f32, 1.0 / (F * F) as f32);
    let ys: [usize; F] = std::array::from_fn(|k| (F * y2 + k).min(h - 1));
    for (k, &y) in ys.iter().enumerate() {
        let r = y * w..y * w + w;
        for (((o, &u), &v), &e) in q[k * w..k * w + w]
            .iter_mut()
            .zip(&s.u[r.clone()])
            .zip(&s.v[r.clone()])
            .zip(&s.e[r])
        {
            *o = splat::source_weight(u, v, e, s.depth_px, s.thr_px);
        }
    }
    let rows_u: [&[f32]; F] = std::array::from_fn(|k| &s.u[ys[k] * w..ys[k] * w + w]);
    let rows_v: [&[f32]; F] = std::array::from_fn(|k| &s.v[ys[k] * w..ys[k] * w + w]);
    let rows_q: [&[[f32; 4]]; F] = std::array::from_fn(|k| &q[k * w..k * w + w]);
    // Plain loops, no closure: a closure here would be compiled without the target features
    // of [`cell_row_avx2`].
    let whole = w / F;
    for (x2, ((u2, v2), s2)) in ru
        .iter_mut()
        .zip(rv.iter_mut())
        .zip(rs.iter_mut())
        .enumerate()
    {
        let xs: [usize; F] = if x2 < whole {
            std::array::from_fn(|j| F * x2 + j)
        } else {
            std::array::from_fn(|j| (F * x2 + j).min(w - 1))
        };
        let (mut su, mut sv, mut ss) = (0f32, 0f32, [0f32; 4]);
        for k in 0..F {
            for &x in &xs {
                su += rows_u[k][x];
                sv += rows_v[k][x];
                let qi = &rows_q[k][x];
                for c in 0..4 {
                    ss[c] += qi[c];
                }
            }
        }
        *u2 = su * mf;
        *v2 = sv * mf;
        *s2 = [ss[0] * mf, ss[1] * mf, ss[2] * mw, ss[3] * mw];
    }
}

/// Plain reference of [`coarse_sources`]: every cell's taps clamped and summed through
/// indexing (its equality test is `coarse_sources_equal_their_reference`).
#[cfg(test)]
pub(crate) fn coarse_sources_reference(
    fl: &FlowField,
    err: &Array2<f32>,
    (w, h): (usize, usize),
    f: usize,
    (depth_px, thr_px): (f32, f32),
) -> (Vec<f32>, Vec<f32>, Vec<[f32; 4]>) {
    assert!(f == 2 || f == 4, "splat factor 2 or 4");
    let (u, v) = (fl.u.as_slice().unwrap(), fl.v.as_slice().unwrap());
    let e = err.as_slice().unwrap();
    let (w2, h2) = (coarse(w, f), coarse(h, f));
    // Means (/f^2), flows in coarse pixels (/f more): exact powers of two.
    let (mf, mw) = (1.0 / (f * f * f) as f32, 1.0 / (f * f) as f32);
    let n2 = w2 * h2;
    let mut u2 = scratch::F1.take_dirty(n2); // every element is written
    let mut v2 = scratch::F1.take_dirty(n2);
    let mut s2 = scratch::F4.take_dirty(n2);
    u2.par_chunks_mut(w2)
        .zip(v2.par_chunks_mut(w2))
        .zip(s2.par_chunks_mut(w2))
        .enumerate()
        .for_each_init(
            || vec![[0f32; 4]; f * w],
            |q, (y2, ((ru, rv), rs))| {
                let cell = |i: usize, n: usize| [0, 1, 2, 3].map(|k| (f * i + k).min(n - 1));
                let ys = &cell(y2, h)[..f];
                // The source weights of the cell's full-size rows first (one pass per row
                // over contiguous slices), then the cells.
                for (k, &y) in ys.iter().enumerate() {
                    let r = y * w..y * w + w;
                    for (((o, &u), &v), &e) in q[k * w..k * w + w]
                        .iter_mut()
                        .zip(&u[r.clone()])
                        .zip(&v[r.clone()])
                        .zip(&e[r])
                    {
                        *o = splat::source_weight(u, v, e, depth_px, thr_px);
                    }
                }
                for x2 in 0..w2 {
                    let xs = &cell(x2, w)[..f];
                    let (mut su, mut sv, mut ss) = (0f32, 0f32, [0f32; 4]);
                    for (k, &y) in ys.iter().enumerate() {
                        for &x in xs {
                            let i = y * w + x;
                            su += u[i];
                            sv += v[i];
                            let qi = &q[k * w + x];
                            for c in 0..4 {
                                ss[c] += qi[c];
                            }
                        }
                    }
                    ru[x2] = su * mf;
                    rv[x2] = sv * mf;
                    rs[x2] = [ss[0] * mf, ss[1] * mf, ss[2] * mw, ss[3] * mw];
                }
            },
        );
    (u2, v2, s2)
}

/// The bilinear taps on a side of `n2` pixels `f` times smaller of full-size coordinate `x`:
/// lower neighbour, upper neighbour, weight of the upper one. Pixel centres: full-size x lies
/// at (x + 1/2) / f - 1/2 on the coarse grid (x / 2 - 1/4 for f = 2), clamped to its first and
/// last pixel.
#[inline(always)]
pub(crate) fn tap(x: usize, n2: usize, f: usize) -> (usize, usize, f32) {
    let r = 1.0 / f as f32;
    let s = (x as f32 * r + (0.5 * r - 0.5)).clamp(0.0, (n2 - 1) as f32);
    let i0 = s as usize;
    (i0, (i0 + 1).min(n2 - 1), s - i0 as f32)
}

/// Row `y` of the bilinear upsampling of coarse `src` (`w2` pixels of `C` interleaved channels
/// per row, `f` times smaller) to a full-size row `out` (`xt`: the taps of every column), each
/// channel times `scale[c]`: first the two coarse rows blended into `vr` (vertical), then the
/// columns.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn up_row<const C: usize>(
    src: &[f32],
    w2: usize,
    f: usize,
    (ya, yb, fy): (usize, usize, f32),
    xt: &[(usize, usize, f32)],
    scale: [f32; C],
    vr: &mut [f32],
    out: &mut [f32],
) {
    let rw = w2 * C;
    let (a, b) = (&src[ya * rw..ya * rw + rw], &src[yb * rw..yb * rw + rw]);
    for ((o, &pa), &pb) in vr.iter_mut().zip(a).zip(b) {
        *o = pa + fy * (pb - pa);
    }
    let w = out.len() / C;
    if f != 2 || (w != 2 * w2 && w != 2 * w2 - 1) {
        // Other factors (and rows of other sizes, which only the tests make): the taps as
        // given, in runs of columns between the same two coarse pixels.
        return up_runs(vr, xt, scale, out);
    }
    // The taps of `tap` on a half-size row, in closed form: column 0 is half-size pixel 0
    // (weight 0 on pixel 1), columns 2k + 1 and 2k + 2 lie between pixels k and k + 1 at
    // weights 1/4 and 3/4, and the last column of an even row is the last pixel. The same
    // expression as `up_cols`, so the same values (unit test).
    for c in 0..C {
        out[c] = scale[c] * (vr[c] + 0.0 * (vr[C.min(vr.len() - C) + c] - vr[c]));
    }
    let pairs = w2.saturating_sub(1);
    for (k, o) in out[C..].chunks_mut(2 * C).take(pairs).enumerate() {
        let (pa, pb) = (&vr[k * C..k * C + C], &vr[(k + 1) * C..(k + 2) * C]);
        for c in 0..C {
            o[c] = scale[c] * (pa[c] + 0.25 * (pb[c] - pa[c]));
        }
        if o.len() == 2 * C {
            for c in 0..C {
                o[C + c] = scale[c] * (pa[c] + 0.75 * (pb[c] - pa[c]));
            }
        }
    }
    if w == 2 * w2 && w2 > 0 && w > 1 {
        let last = (w2 - 1) * C;
        let o = &mut out[(w - 1) * C..];
        for c in 0..C {
            // pa + 0 (pb - pa) with pb = pa: pa + 0.0, as the taps give it (-0.0 included).
            o[c] = scale[c] * (vr[last + c] + 0.0);
        }
    }
}

/// The columns of [`up_row`] in runs of equal taps (the two coarse pixels held while their
/// columns are written); the same expression as [`up_cols`], so the same values (unit test).
fn up_runs<const C: usize>(
    vr: &[f32],
    xt: &[(usize, usize, f32)],
    scale: [f32; C],
    out: &mut [f32],
) {
    let mut x = 0;
    while x < xt.len() {
        let (xa, xb, _) = xt[x];
        let end = x + xt[x..]
            .iter()
            .take_while(|t| (t.0, t.1) == (xa, xb))
            .count();
        let mut pa = [0f32; C];
        let mut pb = [0f32; C];
        pa.copy_from_slice(&vr[xa * C..xa * C + C]);
        pb.copy_from_slice(&vr[xb * C..xb * C + C]);
        for (o, t) in out[x * C..end * C].chunks_exact_mut(C).zip(&xt[x..end]) {
            let fx = t.2;
            for c in 0..C {
                o[c] = scale[c] * (pa[c] + fx * (pb[c] - pa[c]));
            }
        }
        x = end;
    }
}

/// The columns of [`up_row`] from explicit taps (the reference of its faster forms).
#[cfg(test)]
fn up_cols<const C: usize>(
    vr: &[f32],
    xt: &[(usize, usize, f32)],
    scale: [f32; C],
    out: &mut [f32],
) {
    for (o, &(xa, xb, fx)) in out.chunks_exact_mut(C).zip(xt) {
        let (pa, pb) = (&vr[xa * C..xa * C + C], &vr[xb * C..xb * C + C]);
        for c in 0..C {
            o[c] = scale[c] * (pa[c] + fx * (pb[c] - pa[c]));
        }
    }
}

/// [`up_row`] over a whole frame, rows in parallel: the full-size `w x h` image of coarse
/// `src` (`f` times smaller, both with `C` interleaved channels).
fn upsample<const C: usize>(
    src: &[f32],
    (w2, h2, f): (usize, usize, usize),
    (w, h): (usize, usize),
    scale: [f32; C],
    out: &mut [f32],
) {
    let xt: Vec<(usize, usize, f32)> = (0..w).map(|x| tap(x, w2, f)).collect();
    out[..w * h * C]
        .par_chunks_mut(w * C)
        .enumerate()
        .for_each_init(
            || vec![0f32; w2 * C],
            |vr, (y, row)| up_row(src, w2, f, tap(y, h2, f), &xt, scale, vr, row),
        );
}

/// The flows at t, both splats and the motion magnitude at full size from the coarse
/// splat of the context's [`CoarseFlows`] (see the module's notes).
#[allow(clippy::type_complexity)]
pub(crate) fn flows_at_t_coarse(
    ctx: &PairContext,
    hf: &CoarseFlows,
    t: f32,
    opts: &SynthOptions,
) -> ((Vec<[f32; 2]>, Vec<[f32; 2]>), (Splat, Splat), Vec<f32>) {
    let (w, h) = (ctx.w, ctx.h);
    let (w2, h2, f) = (hf.w2, hf.h2, hf.f);
    let ((f0, f1), (s0, s1), m) = super::flows_at_t(
        ((&hf.u0, &hf.v0), &ctx.src0),
        ((&hf.u1, &hf.v1), &ctx.src1),
        (w2, h2),
        opts.splat_fill.div_ceil(f),
        t,
        opts,
    );
    let n = w * h;
    let mut ft0 = scratch::F2.take_dirty(n); // every element is written by `upsample`
    let mut ft1 = scratch::F2.take_dirty(n);
    let mut vmag = scratch::F1.take_dirty(n);
    let (mut p0, mut p1) = (scratch::F4.take_dirty(n), scratch::F4.take_dirty(n));
    let (d, e) = ((w2, h2, f), (w, h));
    // Flows (and the splats' flow parts) in full-size pixels: f times the coarse values.
    let g = f as f32;
    let (fs, ss) = ([g, g], [g, g, 1.0, 1.0]);
    rayon::join(
        || {
            rayon::join(
                || upsample(f0.as_flattened(), d, e, fs, ft0.as_flattened_mut()),
                || upsample(f1.as_flattened(), d, e, fs, ft1.as_flattened_mut()),
            )
        },
        || {
            rayon::join(
                || {
                    upsample(s0.px.as_flattened(), d, e, ss, p0.as_flattened_mut());
                    upsample(&m, d, e, [g], &mut vmag);
                },
                || upsample(s1.px.as_flattened(), d, e, ss, p1.as_flattened_mut()),
            )
        },
    );
    for b in [f0, f1] {
        scratch::F2.give(b);
    }
    scratch::F1.give(m);
    scratch::F4.give(s0.px);
    scratch::F4.give(s1.px);
    ((ft0, ft1), (Splat { px: p0 }, Splat { px: p1 }), vmag)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-specialized, AVX2-built cell means equal the plain reference bit for bit, at
    /// factors 2 and 4, odd and even sizes (cells clipped at the edges), both builds.
    #[test]
    fn coarse_sources_equal_their_reference() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for (w, h) in [(37, 23), (40, 16), (5, 3), (1, 1)] {
            let u = Array2::from_shape_fn((h, w), |_| 40.0 * rnd() - 20.0);
            let v = Array2::from_shape_fn((h, w), |_| 30.0 * rnd() - 15.0);
            let err = Array2::from_shape_fn((h, w), |_| 6.0 * rnd());
            let fl = FlowField { u, v };
            for f in [2, 4] {
                let want = coarse_sources_reference(&fl, &err, (w, h), f, (0.5, 2.0));
                for avx2 in [false, crate::cpu::CpuLevel::detect().avx2()] {
                    let got = coarse_sources_on(&fl, &err, (w, h), f, (0.5, 2.0), avx2);
                    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got.0), bits(&want.0), "u {w}x{h} f {f} avx2 {avx2}");
                    assert_eq!(bits(&got.1), bits(&want.1), "v {w}x{h} f {f} avx2 {avx2}");
                    assert_eq!(
                        bits(got.2.as_flattened()),
                        bits(want.2.as_flattened()),
                        "weights {w}x{h} f {f} avx2 {avx2}"
                    );
                }
            }
        }
    }

    /// The upsampling keeps a constant exactly and reproduces a linear ramp between the
    /// border columns (bilinear on the half-size pixel centres), at odd and even sizes.
    #[test]
    fn upsample_keeps_constants_and_ramps() {
        for (w, h) in [(9, 7), (10, 6), (2, 2)] {
            let (w2, h2) = (coarse(w, 2), coarse(h, 2));
            let src: Vec<[f32; 2]> = (0..w2 * h2)
                .map(|i| [3.5, 2.0 * (i % w2) as f32 + 0.5])
                .collect();
            let mut out = vec![[0f32; 2]; w * h];
            upsample(
                src.as_flattened(),
                (w2, h2, 2),
                (w, h),
                [1.0, 1.0],
                out.as_flattened_mut(),
            );
            for y in 0..h {
                for x in 0..w {
                    let o = out[y * w + x];
                    assert_eq!(o[0], 3.5, "{w}x{h} at {x},{y}");
                    // Half-size column c holds 2 c + 0.5, the full-size centre of its cell:
                    // inside the first and last centres the ramp is x itself.
                    let want = (x as f32).clamp(0.5, 2.0 * (w2 - 1) as f32 + 0.5);
                    assert!((o[1] - want).abs() < 1e-5, "{w}x{h} at {x},{y}: {}", o[1]);
                }
            }
        }
    }

    /// The closed-form columns of `up_row` (factor 2) and its runs (factor 4) equal the
    /// explicit taps bit for bit, at even and odd widths and one, two and four channels.
    #[test]
    fn up_row_closed_form_equals_taps() {
        fn check<const C: usize>(w: usize, f: usize) {
            let w2 = coarse(w, f);
            let mut seed = 0x9e37_79b9u32 ^ (w as u32 * 31 + C as u32);
            let mut rnd = || {
                seed ^= seed << 13;
                seed ^= seed >> 17;
                seed ^= seed << 5;
                (seed % 20001) as f32 / 1000.0 - 10.0
            };
            let src: Vec<f32> = (0..2 * w2 * C).map(|_| rnd()).collect();
            let xt: Vec<(usize, usize, f32)> = (0..w).map(|x| tap(x, w2, f)).collect();
            let scale = [1.5f32; C];
            let mut vr = vec![0f32; w2 * C];
            let mut fast = vec![0f32; w * C];
            up_row(&src, w2, f, (0, 1, 0.3), &xt, scale, &mut vr, &mut fast);
            let mut slow = vec![0f32; w * C];
            up_cols(&vr, &xt, scale, &mut slow);
            for (k, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "w {w} f {f} C {C} at {k}");
            }
        }
        for f in [2, 4] {
            for w in [1, 2, 3, 4, 5, 9, 10, 33, 64, 67] {
                check::<1>(w, f);
                check::<2>(w, f);
                check::<4>(w, f);
            }
        }
    }

    /// A uniform translation: the coarse sources (half and quarter size) are the full-size
    /// weights with the flow scaled down, and the flows at t, the splats' coverage and the motion magnitude at full size
    /// are those of the full-size path away from the borders the motion uncovers.
    #[test]
    fn coarse_splats_of_a_translation_match_the_full_one() {
        let (w, h) = (40, 30);
        let (du, dv) = (3.0f32, -2.0f32);
        let flow = |a: f32, b: f32| FlowField {
            u: Array2::from_elem((h, w), a),
            v: Array2::from_elem((h, w), b),
        };
        let v01 = flow(du, dv);
        let err = Array2::from_elem((h, w), 0.3f32);
        let q = splat::source_weight(du, dv, 0.3, 0.5, 2.0);
        for f in [2usize, 4] {
            let (u2, v2, s2) = coarse_sources(&v01, &err, (w, h), f, (0.5, 2.0));
            let r = 1.0 / f as f32;
            assert!(u2.iter().all(|&u| u == du * r) && v2.iter().all(|&v| v == dv * r));
            for p in &s2 {
                let want = [q[0] * r, q[1] * r, q[2], q[3]];
                for c in 0..4 {
                    assert!((p[c] - want[c]).abs() < 1e-6, "{p:?} vs {want:?}");
                }
            }
        }
        let (f, b) = (
            FlowField {
                u: Array2::from_elem((h, w), du),
                v: Array2::from_elem((h, w), dv),
            },
            FlowField {
                u: Array2::from_elem((h, w), -du),
                v: Array2::from_elem((h, w), -dv),
            },
        );
        let img = |s: f32| {
            std::sync::Arc::new(ndarray::Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
                ((x * 7 + y * 3 + c) as f32 * s).sin() * 0.5 + 0.5
            }))
        };
        let masks = super::super::PairMasks {
            fb_err0: err.clone(),
            fb_err1: err.clone(),
            m_edge0: Array2::ones((h, w)),
            m_edge1: Array2::ones((h, w)),
        };
        let t = 0.5;
        let mut inputs = vec![];
        for splat_scale in [0, 1, 2] {
            let opts = SynthOptions {
                splat_scale,
                ..SynthOptions::fast()
            };
            let ctx = PairContext::from_owned(
                img(0.1),
                img(0.1),
                f.clone(),
                b.clone(),
                masks.clone(),
                None,
                &opts,
            )
            .unwrap();
            assert_eq!(
                ctx.coarse.as_ref().map(|h| h.f),
                [None, Some(2), Some(4)][splat_scale]
            );
            inputs.push(super::super::time_inputs(&ctx, t, &opts));
        }
        let full = &inputs[0];
        let mut compared = 0;
        for (k, halfi) in inputs[1..].iter().enumerate() {
            // Away from the frame's edge, which the motion uncovers: 4 px and one coarse cell.
            let m = 4 + (2 << k);
            for y in m..h - m {
                for x in m..w - m {
                    let i = y * w + x;
                    for c in 0..2 {
                        assert!(
                            (full.ft0[i][c] - halfi.ft0[i][c]).abs() < 1e-4,
                            "ft0 at {x},{y}"
                        );
                        assert!(
                            (full.ft1[i][c] - halfi.ft1[i][c]).abs() < 1e-4,
                            "ft1 at {x},{y}"
                        );
                    }
                    assert!((full.vmag[i] - halfi.vmag[i]).abs() < 1e-4);
                    assert!((full.s0.cov(i) - halfi.s0.cov(i)).abs() < 1e-4);
                    assert!((full.s1.conf(i) - halfi.s1.conf(i)).abs() < 1e-4);
                    compared += 1;
                }
            }
        }
        assert!(compared > 800);
    }
}
