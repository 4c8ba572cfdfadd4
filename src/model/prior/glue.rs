//! The glue between the prior's pieces: torch's bilinear resize (align_corners=False), the
//! border-clamped bilinear backward warp, and the final sigmoid-mask fuse, as plain reference
//! loops in training/prior/glue.py's float32 operation order ([`resize`], [`warp`], [`fuse`]),
//! and their fast twins ([`resize_fast`], [`warp_fast`], [`warp_resize_fast`]): row-parallel
//! (rayon) over contiguous slices, with the same arithmetic per value in the same order, so
//! their outputs equal the references' bit for bit (tests/api/model_prior.rs checks it).
//! [`warp_resize_fast`] warps only the pixels the following downsample reads (for a factor-k
//! downsample, 2 of every k rows and columns), which is what `resize(warp(x, f), 1/k)` computes.

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis};
use rayon::prelude::*;

/// The taps of one axis of a torch bilinear resize (align_corners=False) from `n_in` samples by
/// `factor`: for each output index, the two source indices and the weight of the second.
pub(super) fn axis_taps(n_in: usize, factor: f64) -> Vec<(usize, usize, f32)> {
    let n_out = (n_in as f64 * factor).floor() as usize;
    (0..n_out)
        .map(|d| {
            let src = ((d as f64 + 0.5) / factor - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (src - i0 as f64) as f32)
        })
        .collect()
}

/// Bilinear resize of a C x H x W tensor by `factor` with torch's `F.interpolate(...,
/// scale_factor=factor, mode="bilinear", align_corners=False)` semantics: output size
/// floor(n * factor), source coordinate (d + 0.5) / factor - 0.5 clamped at 0, the upper
/// neighbour clamped to the edge. Horizontal pass first, then vertical, each `a (1 - l) + b l`
/// in float32 (training/prior/glue.py's `resize`). `factor` 1.0 returns a copy.
pub fn resize(x: ArrayView3<f32>, factor: f64) -> Array3<f32> {
    if factor == 1.0 {
        return x.to_owned();
    }
    let (c, h, w) = x.dim();
    let tx = axis_taps(w, factor);
    let ty = axis_taps(h, factor);
    let (ho, wo) = (ty.len(), tx.len());
    let mut cols = Array3::<f32>::zeros((c, h, wo));
    for ch in 0..c {
        for y in 0..h {
            for (dx, &(x0, x1, l)) in tx.iter().enumerate() {
                cols[[ch, y, dx]] = x[[ch, y, x0]] * (1.0 - l) + x[[ch, y, x1]] * l;
            }
        }
    }
    let mut out = Array3::<f32>::zeros((c, ho, wo));
    for ch in 0..c {
        for (dy, &(y0, y1, l)) in ty.iter().enumerate() {
            for dx in 0..wo {
                out[[ch, dy, dx]] = cols[[ch, y0, dx]] * (1.0 - l) + cols[[ch, y1, dx]] * l;
            }
        }
    }
    out
}

/// Backward warp of a C x H x W tensor by a 2 x H x W flow (pixels: x, y): the value at
/// p + flow(p), bilinear, the coordinate clamped to [0, W-1] x [0, H-1] first (torch
/// `grid_sample(align_corners=True, padding_mode="border")`; training/prior/glue.py's `warp`,
/// in its float32 operation order).
pub fn warp(x: ArrayView3<f32>, flow: ArrayView3<f32>) -> Array3<f32> {
    let (c, h, w) = x.dim();
    assert_eq!(flow.dim(), (2, h, w), "warp: flow shape");
    let (fx, fy): (ArrayView2<f32>, ArrayView2<f32>) =
        (flow.index_axis(Axis(0), 0), flow.index_axis(Axis(0), 1));
    let mut out = Array3::<f32>::zeros((c, h, w));
    let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
    for y in 0..h {
        for xx in 0..w {
            let px = (xx as f32 + fx[[y, xx]]).max(0.0).min(wm);
            let py = (y as f32 + fy[[y, xx]]).max(0.0).min(hm);
            let (x0f, y0f) = (px.floor(), py.floor());
            let (x0, y0) = (x0f as usize, y0f as usize);
            let (ax, ay) = (px - x0f, py - y0f);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            for ch in 0..c {
                let top = x[[ch, y0, x0]] * (1.0 - ax) + x[[ch, y0, x1]] * ax;
                let bot = x[[ch, y1, x0]] * (1.0 - ax) + x[[ch, y1, x1]] * ax;
                out[[ch, y, xx]] = top * (1.0 - ay) + bot * ay;
            }
        }
    }
    out
}

/// The logistic function, computed in f64 as glue.py does.
pub fn sigmoid(x: f32) -> f32 {
    (1.0 / (1.0 + (-(x as f64)).exp())) as f32
}

/// The final fuse: m = sigmoid(logit) (1 x H x W), image = m w0 + (1 - m) w1 (3 x H x W);
/// returns (m, image).
pub fn fuse(
    logit: ArrayView3<f32>,
    w0: ArrayView3<f32>,
    w1: ArrayView3<f32>,
) -> (Array2<f32>, Array3<f32>) {
    let m = logit.index_axis(Axis(0), 0).mapv(sigmoid);
    let (c, h, w) = w0.dim();
    let image = Array3::from_shape_fn((c, h, w), |(ch, y, x)| {
        let k = m[[y, x]];
        k * w0[[ch, y, x]] + (1.0 - k) * w1[[ch, y, x]]
    });
    (m, image)
}

/// One bilinear sample: the top-left source offset, the steps to its right and lower
/// neighbours (0 at the clamped edge), and the weights of the right and lower neighbours.
#[derive(Clone, Copy, Default)]
struct Tap {
    base: u32,
    sx: u32,
    sy: u32,
    ax: f32,
    ay: f32,
}

/// The warp's taps of one grid row: at source row `y` and columns `cols` of an `h` x `w` flow
/// (x plane `fx`, y plane `fy`, row-major), exactly [`warp`]'s coordinate arithmetic (the
/// clamped coordinate is >= 0, so its floor is the truncating cast).
fn warp_taps_row(
    fx: &[f32],
    fy: &[f32],
    (h, w): (usize, usize),
    y: usize,
    cols: &[usize],
    taps: &mut Vec<Tap>,
) {
    let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
    taps.clear();
    taps.extend(cols.iter().map(|&xx| {
        let i = y * w + xx;
        let px = (xx as f32 + fx[i]).max(0.0).min(wm);
        let py = (y as f32 + fy[i]).max(0.0).min(hm);
        let (x0, y0) = (px as usize, py as usize);
        let (x0f, y0f) = (x0 as f32, y0 as f32);
        Tap {
            base: (y0 * w + x0) as u32,
            sx: ((x0 + 1).min(w - 1) - x0) as u32,
            sy: (((y0 + 1).min(h - 1) - y0) * w) as u32,
            ax: px - x0f,
            ay: py - y0f,
        }
    }));
}

/// One row of one channel plane gathered through `taps`.
fn gather_row(plane: &[f32], taps: &[Tap], out: &mut [f32]) {
    for (v, t) in out.iter_mut().zip(taps) {
        let b = t.base as usize;
        let (sx, sy) = (t.sx as usize, t.sy as usize);
        let (ax, ay) = (t.ax, t.ay);
        let top = plane[b] * (1.0 - ax) + plane[b + sx] * ax;
        let bot = plane[b + sy] * (1.0 - ax) + plane[b + sy + sx] * ax;
        *v = top * (1.0 - ay) + bot * ay;
    }
}

/// Every tensor of `xs` (C_k x H x W) warped by `flow` (2 x H x W) at the grid rows x cols.
/// Row-parallel: each grid row's taps are computed once and gathered from every channel while
/// they are in cache.
fn warp_grid(
    xs: &[ArrayView3<f32>],
    flow: ArrayView3<f32>,
    rows: &[usize],
    cols: &[usize],
) -> Vec<Array3<f32>> {
    let (_, h, w) = flow.dim();
    let fx = flow
        .index_axis(Axis(0), 0)
        .as_standard_layout()
        .into_owned();
    let fy = flow
        .index_axis(Axis(0), 1)
        .as_standard_layout()
        .into_owned();
    let (fx, fy) = (fx.as_slice().unwrap(), fy.as_slice().unwrap());
    let srcs: Vec<_> = xs
        .iter()
        .map(|x| {
            assert_eq!(&x.shape()[1..], &[h, w], "warp: tensor and flow sizes");
            x.as_standard_layout()
        })
        .collect();
    // Every source channel plane, in output order.
    let planes: Vec<&[f32]> = srcs
        .iter()
        .flat_map(|x| x.as_slice().unwrap().chunks(h * w))
        .collect();
    let n = rows.len() * cols.len();
    let mut outs: Vec<Vec<f32>> = xs.iter().map(|x| vec![0.0f32; x.dim().0 * n]).collect();
    if n > 0 {
        // Per grid row, its slice of every output channel plane.
        let mut per_row: Vec<Vec<&mut [f32]>> = (0..rows.len())
            .map(|_| Vec::with_capacity(planes.len()))
            .collect();
        for out in outs.iter_mut() {
            for plane in out.chunks_mut(n) {
                for (r, row) in plane.chunks_mut(cols.len()).enumerate() {
                    per_row[r].push(row);
                }
            }
        }
        per_row.into_par_iter().zip(rows.par_iter()).for_each_init(
            Vec::new,
            |taps, (mut row_outs, &y)| {
                warp_taps_row(fx, fy, (h, w), y, cols, taps);
                for (o, plane) in row_outs.iter_mut().zip(&planes) {
                    gather_row(plane, taps, o);
                }
            },
        );
    }
    outs.into_iter()
        .zip(xs)
        .map(|(o, x)| Array3::from_shape_vec((x.dim().0, rows.len(), cols.len()), o).unwrap())
        .collect()
}

/// [`warp`] of every tensor of `xs` by one flow (the flow's taps computed once), row-parallel:
/// equal to the reference bit for bit.
pub fn warp_fast(xs: &[ArrayView3<f32>], flow: ArrayView3<f32>) -> Vec<Array3<f32>> {
    let (_, h, w) = flow.dim();
    let rows: Vec<usize> = (0..h).collect();
    let cols: Vec<usize> = (0..w).collect();
    warp_grid(xs, flow, &rows, &cols)
}

/// The sorted source indices a resize's taps read, and the taps renumbered into that list.
fn compact(taps: &[(usize, usize, f32)]) -> (Vec<usize>, Vec<(usize, usize, f32)>) {
    let mut used: Vec<usize> = taps.iter().flat_map(|&(a, b, _)| [a, b]).collect();
    used.sort_unstable();
    used.dedup();
    let at = |i: usize| used.binary_search(&i).unwrap();
    let renumbered = taps.iter().map(|&(a, b, l)| (at(a), at(b), l)).collect();
    (used, renumbered)
}

/// `resize(warp(x, flow), factor)` for every tensor of `xs`, warping only the pixels the resize
/// reads: equal to the references bit for bit.
pub fn warp_resize_fast(
    xs: &[ArrayView3<f32>],
    flow: ArrayView3<f32>,
    factor: f64,
) -> Vec<Array3<f32>> {
    if factor == 1.0 {
        return warp_fast(xs, flow);
    }
    let (_, h, w) = flow.dim();
    let (rows, ty) = compact(&axis_taps(h, factor));
    let (cols, tx) = compact(&axis_taps(w, factor));
    warp_grid(xs, flow, &rows, &cols)
        .into_iter()
        .map(|g| resize_taps(g.view(), &ty, &tx))
        .collect()
}

/// [`resize`], row-parallel over slices: equal to the reference bit for bit.
pub fn resize_fast(x: ArrayView3<f32>, factor: f64) -> Array3<f32> {
    if factor == 1.0 {
        return x.to_owned();
    }
    let (_, h, w) = x.dim();
    resize_taps(x, &axis_taps(h, factor), &axis_taps(w, factor))
}

/// The two passes of [`resize`] with given taps (rows `ty`, columns `tx`).
fn resize_taps(
    x: ArrayView3<f32>,
    ty: &[(usize, usize, f32)],
    tx: &[(usize, usize, f32)],
) -> Array3<f32> {
    let (c, h, w) = x.dim();
    let (ho, wo) = (ty.len(), tx.len());
    let x = x.as_standard_layout();
    let src = x.as_slice().unwrap();
    // Horizontal pass: C*H rows of wo.
    let mut cols = vec![0.0f32; c * h * wo];
    if wo > 0 {
        cols.par_chunks_mut(wo)
            .zip(src.par_chunks(w.max(1)))
            .for_each(|(o, row)| {
                for (v, &(x0, x1, l)) in o.iter_mut().zip(tx) {
                    *v = row[x0] * (1.0 - l) + row[x1] * l;
                }
            });
    }
    // Vertical pass: C*ho rows of wo.
    let mut out = vec![0.0f32; c * ho * wo];
    if wo > 0 {
        out.par_chunks_mut(wo).enumerate().for_each(|(r, o)| {
            let (ch, dy) = (r / ho, r % ho);
            let (y0, y1, l) = ty[dy];
            let a = &cols[(ch * h + y0) * wo..(ch * h + y0 + 1) * wo];
            let b = &cols[(ch * h + y1) * wo..(ch * h + y1 + 1) * wo];
            for ((v, &p), &q) in o.iter_mut().zip(a).zip(b) {
                *v = p * (1.0 - l) + q * l;
            }
        });
    }
    Array3::from_shape_vec((c, ho, wo), out).unwrap()
}

/// [`fuse`], row-parallel: equal to the reference bit for bit.
pub fn fuse_fast(
    logit: ArrayView3<f32>,
    w0: ArrayView3<f32>,
    w1: ArrayView3<f32>,
) -> (Array2<f32>, Array3<f32>) {
    let (c, h, w) = w0.dim();
    let logit = logit.as_standard_layout();
    let mut m = vec![0.0f32; h * w];
    m.par_iter_mut()
        .zip(logit.as_slice().unwrap().par_iter())
        .for_each(|(m, &l)| *m = sigmoid(l));
    let (w0, w1) = (w0.as_standard_layout(), w1.as_standard_layout());
    let (a, b) = (w0.as_slice().unwrap(), w1.as_slice().unwrap());
    let mut image = vec![0.0f32; c * h * w];
    let n = w.max(1);
    image.par_chunks_mut(n).enumerate().for_each(|(r, o)| {
        let off = r * w;
        let mrow = &m[(r % h.max(1)) * w..(r % h.max(1)) * w + w];
        for (k, v) in o.iter_mut().enumerate() {
            let q = mrow[k];
            *v = q * a[off + k] + (1.0 - q) * b[off + k];
        }
    });
    (
        Array2::from_shape_vec((h, w), m).unwrap(),
        Array3::from_shape_vec((c, h, w), image).unwrap(),
    )
}
