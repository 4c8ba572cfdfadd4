//! Single-channel f32 planes (row-major `Vec<f32>`), the working form of the flow estimator:
//! 2x2 area pyramids, Sobel gradients, replicate-padded copies for patch sampling, bilinear
//! sampling and flow upsampling. Hot loops index slices, never `ndarray`.

use ndarray::Array2;

use crate::scratch::F1;

/// `x.floor()` for finite |x| < 2^31 without a libm call (baseline x86-64 has no SSE4.1 round).
#[inline(always)]
pub(crate) fn floor_fast(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Rows per parallel task for planes `w` wide: about 64k pixels, so that the small coarse
/// scales run as one task (no scheduling cost) and full-resolution planes still split.
#[inline]
pub(crate) fn rows_per_task(w: usize) -> usize {
    (65536 / w.max(1)).max(2)
}

/// A row-major single-channel image.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Plane {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Plane {
    /// A plane with pooled storage and unspecified contents (see [`pool_take_dirty`]).
    pub fn pooled_dirty(w: usize, h: usize) -> Plane {
        Plane {
            w,
            h,
            data: F1.take_dirty(w * h),
        }
    }

    /// Gives the storage back to the pool.
    pub fn recycle(self) {
        F1.give(self.data);
    }

    pub fn zeros(w: usize, h: usize) -> Plane {
        Plane {
            w,
            h,
            data: vec![0.0; w * h],
        }
    }

    /// Copies an `Array2` (any memory layout) scaled by `scale`.
    pub fn from_array(a: &Array2<f32>, scale: f32) -> Plane {
        let (h, w) = a.dim();
        let data = a.iter().map(|&v| v * scale).collect();
        Plane { w, h, data }
    }

    #[cfg(test)]
    pub fn to_array(&self) -> Array2<f32> {
        Array2::from_shape_vec((self.h, self.w), self.data.clone()).expect("plane size")
    }

    #[inline]
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.w..(y + 1) * self.w]
    }

    /// Value with coordinates clamped to the image (replicate border).
    #[inline(always)]
    pub fn at_clamped(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.w as isize - 1) as usize;
        let y = y.clamp(0, self.h as isize - 1) as usize;
        self.data[y * self.w + x]
    }

    /// Bilinear sample at (x, y) with replicate border.
    #[inline(always)]
    pub fn bilinear(&self, x: f32, y: f32) -> f32 {
        let xf = floor_fast(x);
        let yf = floor_fast(y);
        let fx = x - xf;
        let fy = y - yf;
        let (xi, yi) = (xf as isize, yf as isize);
        let p00 = self.at_clamped(xi, yi);
        let p01 = self.at_clamped(xi + 1, yi);
        let p10 = self.at_clamped(xi, yi + 1);
        let p11 = self.at_clamped(xi + 1, yi + 1);
        (1.0 - fy) * ((1.0 - fx) * p00 + fx * p01) + fy * ((1.0 - fx) * p10 + fx * p11)
    }
}

/// 2x2 area downsampling: output pixel (x, y) is the mean of input pixels (2x..2x+1, 2y..2y+1);
/// the output is `max(1, w / 2) x max(1, h / 2)`. Coarse pixel xc has its centre at fine
/// coordinate `2 xc + 0.5`.
pub(crate) fn downsample2(p: &Plane) -> Plane {
    downsample2_slice(&p.data, p.w, p.h, 1.0)
}

/// [`downsample2`] of a row-major `w x h` slice, scaled by `scale` (pooled output).
pub(crate) fn downsample2_slice(src: &[f32], w: usize, h: usize, scale: f32) -> Plane {
    let (w2, h2) = ((w / 2).max(1), (h / 2).max(1));
    let mut out = Plane::pooled_dirty(w2, h2);
    let q = 0.25 * scale;
    for y in 0..h2 {
        let (y0, y1) = ((2 * y).min(h - 1), (2 * y + 1).min(h - 1));
        let r0 = &src[y0 * w..(y0 + 1) * w];
        let r1 = &src[y1 * w..(y1 + 1) * w];
        let o = &mut out.data[y * w2..(y + 1) * w2];
        if w >= 2 {
            for ((ov, a), b) in o.iter_mut().zip(r0.chunks_exact(2)).zip(r1.chunks_exact(2)) {
                *ov = q * (a[0] + a[1] + b[0] + b[1]);
            }
        } else {
            o[0] = q * (r0[0] + r0[0] + r1[0] + r1[0]);
        }
    }
    out
}

/// True when every value is finite (a vectorizable pass, no early exit).
pub(crate) fn all_finite(s: &[f32]) -> bool {
    s.iter().fold(true, |ok, v| ok & v.is_finite())
}

/// Sobel derivatives divided by 8 (so they estimate d/dx and d/dy), replicate border.
pub(crate) fn sobel(p: &Plane) -> (Plane, Plane) {
    let (w, h) = (p.w, p.h);
    let mut gx = Plane::pooled_dirty(w, h);
    let mut gy = Plane::pooled_dirty(w, h);
    for y in 0..h {
        let ru = p.row(y.saturating_sub(1));
        let rc = p.row(y);
        let rd = p.row((y + 1).min(h - 1));
        let ox = &mut gx.data[y * w..(y + 1) * w];
        let oy = &mut gy.data[y * w..(y + 1) * w];
        let at = |x: usize, ox: &mut [f32], oy: &mut [f32]| {
            let xl = x.saturating_sub(1);
            let xr = (x + 1).min(w - 1);
            ox[x] = 0.125 * ((ru[xr] - ru[xl]) + 2.0 * (rc[xr] - rc[xl]) + (rd[xr] - rd[xl]));
            oy[x] = 0.125 * ((rd[xl] - ru[xl]) + 2.0 * (rd[x] - ru[x]) + (rd[xr] - ru[xr]));
        };
        if w < 3 {
            for x in 0..w {
                at(x, ox, oy);
            }
            continue;
        }
        at(0, ox, oy);
        at(w - 1, ox, oy);
        // Interior: fixed offsets (vectorizable), the same expressions.
        for x in 1..w - 1 {
            let (xl, xr) = (x - 1, x + 1);
            ox[x] = 0.125 * ((ru[xr] - ru[xl]) + 2.0 * (rc[xr] - rc[xl]) + (rd[xr] - rd[xl]));
            oy[x] = 0.125 * ((rd[xl] - ru[xl]) + 2.0 * (rd[x] - ru[x]) + (rd[xr] - ru[xr]));
        }
    }
    (gx, gy)
}

/// A replicate-padded copy, so that patch sampling needs no bounds checks.
#[derive(Clone, Debug)]
pub(crate) struct Padded {
    pub w: usize,
    pub h: usize,
    pub pad: usize,
    pub stride: usize,
    pub data: Vec<f32>,
}

impl Padded {
    pub fn new(p: &Plane, pad: usize) -> Padded {
        let stride = p.w + 2 * pad;
        let hp = p.h + 2 * pad;
        let mut data = F1.take_dirty(stride * hp);
        for yp in 0..hp {
            let src = p.row((yp as isize - pad as isize).clamp(0, p.h as isize - 1) as usize);
            let dst = &mut data[yp * stride..(yp + 1) * stride];
            dst[..pad].fill(src[0]);
            dst[pad..pad + p.w].copy_from_slice(src);
            dst[pad + p.w..].fill(src[p.w - 1]);
        }
        Padded {
            w: p.w,
            h: p.h,
            pad,
            stride,
            data,
        }
    }

    /// Gives the storage back to the pool.
    pub fn recycle(self) {
        F1.give(self.data);
    }
}

/// Gaussian-free image pyramid: level 0 is the input, level l+1 = `downsample2(level l)`.
#[cfg(test)]
pub(crate) fn pyramid(base: Plane, levels: usize) -> Vec<Plane> {
    let mut v = Vec::with_capacity(levels + 1);
    v.push(base);
    for l in 0..levels {
        let next = downsample2(&v[l]);
        v.push(next);
    }
    v
}

/// Upsamples a flow component from a coarse level to a finer size `wf x hf` (one pyramid step,
/// or several at once), bilinearly with the coarse/fine pixel-centre relation of
/// [`downsample2`], and scales it by `factor` (2 per pyramid step). Pooled output.
pub(crate) fn upsample_flow(c: &Plane, wf: usize, hf: usize, factor: f32) -> Plane {
    let mut out = Plane::pooled_dirty(wf, hf);
    upsample_flow_into(c, wf, hf, factor, &mut out.data);
    out
}

/// [`upsample_flow`] into `out` (`wf * hf` values, every one written).
pub(crate) fn upsample_flow_into(c: &Plane, wf: usize, hf: usize, factor: f32, out: &mut [f32]) {
    use rayon::prelude::*;
    let up = Upsampler::new(c.w, c.h, wf, hf, factor);
    out[..wf * hf]
        .par_chunks_mut(wf)
        .enumerate()
        .with_min_len(rows_per_task(wf))
        .for_each_init(|| vec![0.0f32; c.w], |tmp, (y, o)| up.row(c, y, tmp, o));
}

/// Bilinear upsampling of a flow component from `cw x ch` to `wf x hf`, row by row: output
/// pixel (x, y) samples the coarse plane at `((x + 0.5) cw / wf - 0.5, (y + 0.5) ch / hf - 0.5)`
/// (clamped to the plane; the pixel-centre relation of [`downsample2`]) and is scaled by
/// `factor`. Each row interpolates the two coarse rows vertically first, then horizontally.
pub(crate) struct Upsampler {
    cw: usize,
    ch: usize,
    wf: usize,
    sy: f32,
    factor: f32,
    /// `(x0, x1, fx)` of every output column.
    taps: Vec<(usize, usize, f32)>,
    /// `wf / cw` where it is exactly 2 or 4 and the plane at least 3 wide: the interior
    /// columns then repeat `ratio` fixed phases (same values as the taps, vectorizable).
    ratio: usize,
}

impl Upsampler {
    /// An upsampler from `cw x ch` (both >= 1) to `wf x hf`.
    pub fn new(cw: usize, ch: usize, wf: usize, hf: usize, factor: f32) -> Upsampler {
        let sx = cw as f32 / wf as f32;
        let taps = (0..wf)
            .map(|x| {
                let xc = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (cw - 1) as f32);
                let x0 = xc as usize;
                (x0, (x0 + 1).min(cw - 1), xc - x0 as f32)
            })
            .collect();
        let ratio = match wf.checked_div(cw) {
            Some(r @ (2 | 4)) if r * cw == wf && cw >= 3 => r,
            _ => 0,
        };
        Upsampler {
            cw,
            ch,
            wf,
            sy: ch as f32 / hf as f32,
            factor,
            taps,
            ratio,
        }
    }

    /// Output row `y` of the upsampled, scaled `c` (a `cw x ch` plane) into `out[..wf]`;
    /// `tmp` is scratch of at least `cw` values.
    #[inline(always)]
    pub fn row(&self, c: &Plane, y: usize, tmp: &mut [f32], out: &mut [f32]) {
        let (cw, wf) = (self.cw, self.wf);
        let yc = ((y as f32 + 0.5) * self.sy - 0.5).clamp(0.0, (self.ch - 1) as f32);
        let y0 = yc as usize;
        let y1 = (y0 + 1).min(self.ch - 1);
        let fy = yc - y0 as f32;
        let (r0, r1) = (&c.row(y0)[..cw], &c.row(y1)[..cw]);
        let (t, f) = (&mut tmp[..cw], self.factor);
        for k in 0..cw {
            t[k] = f * (r0[k] + fy * (r1[k] - r0[k]));
        }
        let out = &mut out[..wf];
        let edge = |out: &mut [f32], x: usize| {
            let (x0, x1, fx) = self.taps[x];
            out[x] = t[x0] + fx * (t[x1] - t[x0]);
        };
        match self.ratio {
            4 => {
                for x in (0..4).chain(wf - 4..wf) {
                    edge(out, x);
                }
                // Column 4k + j samples between coarse k - 1 and k (j < 2) or k and k + 1.
                for (o, w) in out[4..wf - 4].chunks_exact_mut(4).zip(t.windows(3)) {
                    let (a, b, c) = (w[0], w[1], w[2]);
                    o[0] = a + 0.625 * (b - a);
                    o[1] = a + 0.875 * (b - a);
                    o[2] = b + 0.125 * (c - b);
                    o[3] = b + 0.375 * (c - b);
                }
            }
            2 => {
                for x in [0, 1, wf - 2, wf - 1] {
                    edge(out, x);
                }
                for (o, w) in out[2..wf - 2].chunks_exact_mut(2).zip(t.windows(3)) {
                    let (a, b, c) = (w[0], w[1], w[2]);
                    o[0] = a + 0.75 * (b - a);
                    o[1] = b + 0.25 * (c - b);
                }
            }
            _ => {
                for x in 0..wf {
                    edge(out, x);
                }
            }
        }
    }
}

/// Plain reference of [`upsample_flow`]: the clamped bilinear sample of every output pixel in
/// f64.
#[cfg(test)]
pub(crate) fn upsample_reference(c: &Plane, wf: usize, hf: usize, factor: f32) -> Plane {
    let mut out = Plane::zeros(wf, hf);
    let (sx, sy) = (c.w as f64 / wf as f64, c.h as f64 / hf as f64);
    for y in 0..hf {
        for x in 0..wf {
            let xc = ((x as f64 + 0.5) * sx - 0.5).clamp(0.0, (c.w - 1) as f64);
            let yc = ((y as f64 + 0.5) * sy - 0.5).clamp(0.0, (c.h - 1) as f64);
            let (x0, y0) = (xc.floor() as usize, yc.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(c.w - 1), (y0 + 1).min(c.h - 1));
            let (fx, fy) = (xc - x0 as f64, yc - y0 as f64);
            let at = |x: usize, y: usize| c.data[y * c.w + x] as f64;
            let v = (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x1, y0))
                + fy * ((1.0 - fx) * at(x0, y1) + fx * at(x1, y1));
            out.data[y * wf + x] = (factor as f64 * v) as f32;
        }
    }
    out
}

/// Area-downsamples a flow component to `wc x hc` (mean over the covered fine pixels) and scales.
pub(crate) fn downsample_flow(f: &Plane, wc: usize, hc: usize, factor: f32) -> Plane {
    let mut out = Plane::zeros(wc, hc);
    for y in 0..hc {
        let ya = y * f.h / hc;
        let yb = ((y + 1) * f.h / hc).max(ya + 1).min(f.h);
        for x in 0..wc {
            let xa = x * f.w / wc;
            let xb = ((x + 1) * f.w / wc).max(xa + 1).min(f.w);
            let mut s = 0.0;
            for yy in ya..yb {
                s += f.row(yy)[xa..xb].iter().sum::<f32>();
            }
            out.data[y * wc + x] = factor * s / ((yb - ya) * (xb - xa)) as f32;
        }
    }
    out
}
