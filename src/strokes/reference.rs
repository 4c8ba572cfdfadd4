//! Plain, obviously-correct per-pixel versions of the fast stroke-analysis kernels.
//!
//! Slow on purpose (direct 2D sums, a full recount of every window, brute-force distances,
//! exact `atan2`/`powf`): the tests compare the fast paths in the sibling modules with these,
//! each with a stated tolerance. Not for production use.

use ndarray::Array2;

use super::filter::{gaussian_kernel, srgb_to_linear_exact, y_to_lstar_exact};
use crate::frame::{GrayF32, RgbF32};

fn clamp_idx(v: isize, n: usize) -> usize {
    v.clamp(0, n as isize - 1) as usize
}

/// Gaussian blur by the direct 2D sum of eq. 1 (border replicated).
pub fn gaussian_blur(img: &GrayF32, sigma: f32) -> GrayF32 {
    let (h, w) = img.dim();
    if sigma.is_nan() || sigma <= 0.0 || w * h == 0 {
        return img.clone();
    }
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as isize;
    Array2::from_shape_fn((h, w), |(y, x)| {
        let mut s = 0.0f64;
        for dy in -r..=r {
            for dx in -r..=r {
                let yy = clamp_idx(y as isize + dy, h);
                let xx = clamp_idx(x as isize + dx, w);
                s += (k[(dy + r) as usize] * k[(dx + r) as usize]) as f64 * img[[yy, xx]] as f64;
            }
        }
        s as f32
    })
}

/// Sobel by the 3x3 masks of eq. 2 (border replicated).
pub fn sobel(img: &GrayF32) -> (GrayF32, GrayF32) {
    let (h, w) = img.dim();
    const KX: [[f32; 3]; 3] = [[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]];
    const KY: [[f32; 3]; 3] = [[-1.0, -2.0, -1.0], [0.0, 0.0, 0.0], [1.0, 2.0, 1.0]];
    let at = |y: usize, x: usize, dy: isize, dx: isize| {
        img[[clamp_idx(y as isize + dy, h), clamp_idx(x as isize + dx, w)]]
    };
    let conv = |k: &[[f32; 3]; 3]| {
        Array2::from_shape_fn((h, w), |(y, x)| {
            let mut s = 0.0;
            for (i, row) in k.iter().enumerate() {
                for (j, &c) in row.iter().enumerate() {
                    s += c * at(y, x, i as isize - 1, j as isize - 1);
                }
            }
            s
        })
    };
    (conv(&KX), conv(&KY))
}

/// Exact CIE L* (sRGB, D65) per pixel with `powf` and `cbrt`.
pub fn lab_l(img: &RgbF32) -> GrayF32 {
    let (h, w, _) = img.dim();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let lin = |c: usize| srgb_to_linear_exact(img[[y, x, c]].clamp(0.0, 1.0) as f64);
        let yl = 0.2126729 * lin(0) + 0.7151522 * lin(1) + 0.0721750 * lin(2);
        y_to_lstar_exact(yl.clamp(0.0, 1.0)) as f32
    })
}

/// Window bounds [lo, hi) of side `win` around `c`, clipped to [0, n).
fn window(c: usize, win: usize, n: usize) -> (usize, usize) {
    let r = win / 2;
    (c.saturating_sub(r), (c + r + 1).min(n))
}

/// Local variance (eq. 6) by a two-pass recount of every window, in f64.
pub fn local_variance(l: &GrayF32, win: usize) -> GrayF32 {
    let (h, w) = l.dim();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (y0, y1) = window(y, win, h);
        let (x0, x1) = window(x, win, w);
        let cnt = ((y1 - y0) * (x1 - x0)) as f64;
        let mut m = 0.0f64;
        for yy in y0..y1 {
            for xx in x0..x1 {
                m += l[[yy, xx]] as f64;
            }
        }
        m /= cnt;
        let mut v = 0.0f64;
        for yy in y0..y1 {
            for xx in x0..x1 {
                let d = l[[yy, xx]] as f64 - m;
                v += d * d;
            }
        }
        (v / cnt) as f32
    })
}

/// Local Shannon entropy (eq. 7, bits) by building the histogram of every window afresh.
pub fn local_entropy(l: &GrayF32, win: usize, bins: usize) -> GrayF32 {
    let (h, w) = l.dim();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (y0, y1) = window(y, win, h);
        let (x0, x1) = window(x, win, w);
        let mut hist = vec![0usize; bins];
        for yy in y0..y1 {
            for xx in x0..x1 {
                hist[super::texture::bin_of(l[[yy, xx]], bins) as usize] += 1;
            }
        }
        let cnt = ((y1 - y0) * (x1 - x0)) as f64;
        let mut e = 0.0f64;
        for &c in &hist {
            if c > 0 {
                let p = c as f64 / cnt;
                e -= p * p.log2();
            }
        }
        e as f32
    })
}

/// Exact Euclidean distance to the nearest 0 pixel by trying every 0 pixel.
pub fn edt(mask: &Array2<u8>) -> Array2<f32> {
    let (h, w) = mask.dim();
    let zeros: Vec<(usize, usize)> = ndarray::indices((h, w))
        .into_iter()
        .filter(|&(y, x)| mask[[y, x]] == 0)
        .collect();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let mut best = f64::INFINITY;
        for &(zy, zx) in &zeros {
            let dy = zy as f64 - y as f64;
            let dx = zx as f64 - x as f64;
            best = best.min(dy * dy + dx * dx);
        }
        best.sqrt() as f32
    })
}

/// Direction and coherence of a structure tensor with exact `atan2` and eigenvalues.
pub fn direction_coherence(t: &super::StructureTensor) -> (GrayF32, GrayF32) {
    let (h, w) = t.jxx.dim();
    let mut dir = Array2::zeros((h, w));
    let mut coh = Array2::zeros((h, w));
    for y in 0..h {
        for x in 0..w {
            let (a, b, c) = (
                t.jxx[[y, x]] as f64,
                t.jxy[[y, x]] as f64,
                t.jyy[[y, x]] as f64,
            );
            let tr = a + c;
            if tr as f32 > super::tensor::FLAT_TRACE {
                let disc = ((a - c) * (a - c) + 4.0 * b * b).sqrt();
                let (l1, l2) = ((tr + disc) / 2.0, (tr - disc) / 2.0);
                coh[[y, x]] = ((l1 - l2) / (l1 + l2)).min(1.0) as f32;
                dir[[y, x]] = (0.5 * (2.0 * b).atan2(a - c)) as f32;
            }
        }
    }
    (dir, coh)
}

/// Plain adaptive Canny: 2D Gaussian, 3x3 Sobel, the gradient angle by `atan2` quantized to four
/// sectors, the same threshold formula and tie rule (`>` before, `>=` after along the gradient),
/// hysteresis by breadth-first search, then the shared thinning pass.
pub fn canny(img: &GrayF32, opts: &super::StrokeOptions) -> (Array2<u8>, super::CannyThresholds) {
    let (h, w) = img.dim();
    let s = gaussian_blur(img, opts.gaussian_sigma);
    let (gx, gy) = sobel(&s);
    let m = Array2::from_shape_fn((h, w), |(y, x)| {
        (gx[[y, x]].powi(2) + gy[[y, x]].powi(2)).sqrt()
    });
    let n = (w * h).max(1) as f64;
    let mean = m.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = m.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let th = super::CannyThresholds::from_stats(mean as f32, var.sqrt() as f32, opts);
    let at = |y: isize, x: isize| m[[clamp_idx(y, h), clamp_idx(x, w)]];
    let mut class = Array2::<u8>::zeros((h, w));
    for y in 0..h as isize {
        for x in 0..w as isize {
            let v = m[[y as usize, x as usize]];
            if v <= th.low {
                continue;
            }
            // Angle of the gradient in [0, 180) degrees, y down.
            let a = (gy[[y as usize, x as usize]] as f64)
                .atan2(gx[[y as usize, x as usize]] as f64)
                .to_degrees()
                .rem_euclid(180.0);
            let (dx, dy) = if !(22.5..157.5).contains(&a) {
                (1, 0)
            } else if (67.5..112.5).contains(&a) {
                (0, 1)
            } else if a < 90.0 {
                (1, 1)
            } else {
                (-1, 1)
            };
            if v > at(y - dy, x - dx) && v >= at(y + dy, x + dx) {
                class[[y as usize, x as usize]] = if v > th.high { 2 } else { 1 };
            }
        }
    }
    let mut keep = Array2::<u8>::zeros((h, w));
    let mut queue = std::collections::VecDeque::new();
    for ((y, x), &c) in class.indexed_iter() {
        if c == 2 {
            keep[[y, x]] = 1;
            queue.push_back((y, x));
        }
    }
    while let Some((y, x)) = queue.pop_front() {
        for ny in y.saturating_sub(1)..(y + 2).min(h) {
            for nx in x.saturating_sub(1)..(x + 2).min(w) {
                if class[[ny, nx]] != 0 && keep[[ny, nx]] == 0 {
                    keep[[ny, nx]] = 1;
                    queue.push_back((ny, nx));
                }
            }
        }
    }
    let mut flat: Vec<u8> = keep.iter().copied().collect();
    super::canny::thin(&mut flat, w, h);
    (
        Array2::from_shape_vec((h, w), flat).expect("shape matches"),
        th,
    )
}
