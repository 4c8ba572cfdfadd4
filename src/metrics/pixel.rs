//! Pixel metrics on 8-bit RGB frames: PSNR and the Sobel sharpness ratio.
//!
//! - PSNR = 10 log10(255^2 / MSE), MSE over every pixel and channel of the 8-bit images (float64),
//!   capped at [`PSNR_CAP`] = 100 dB; identical images give exactly 100 and `identical = true`.
//! - Sharpness ratio = G(pred) / G(truth), G(I) = mean over pixels of |Sobel 3x3 (Y)| where
//!   Y = 0.299 R + 0.587 G + 0.114 B in float32 on the 0..255 scale, the Sobel gradients
//!   gx, gy are float32 with reflect-101 borders (`c b | a b c | b a`, OpenCV's default) and
//!   |g| = sqrt(gx^2 + gy^2); the mean is float64. 1.0 = as much edge energy as the truth, < 1
//!   blurred, > 1.05 doubled edges or ringing. `None` when the truth has no gradient at all.
//!
//! These are the definitions of ../shared/peers/score.py (`psnr`, `grad_energy`).

use crate::error::{Error, Result};
use rayon::prelude::*;

/// The PSNR reported for identical images (and the cap for all others), in dB.
pub const PSNR_CAP: f64 = 100.0;

/// PSNR result: the value in dB (<= [`PSNR_CAP`]) and whether the images are identical.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Psnr {
    /// 10 log10(255^2 / MSE), capped at 100 dB.
    pub db: f64,
    /// True when every byte is equal (MSE = 0).
    pub identical: bool,
}

/// The error of two images that must have one size and do not (`what`: the metric).
pub(crate) fn same_dimensions(what: &str, a: &image::RgbImage, b: &image::RgbImage) -> Result<()> {
    if a.dimensions() == b.dimensions() {
        return Ok(());
    }
    Err(Error::mismatch(
        what,
        format!(
            "image sizes differ ({}x{} vs {}x{})",
            a.width(),
            a.height(),
            b.width(),
            b.height()
        ),
    ))
}

/// [`same_dimensions`], and not empty.
pub(crate) fn same_size(what: &str, a: &image::RgbImage, b: &image::RgbImage) -> Result<()> {
    same_dimensions(what, a, b)?;
    if a.width() == 0 || a.height() == 0 {
        return Err(Error::frame_size(
            what,
            a.width() as usize,
            a.height() as usize,
            "is empty",
        ));
    }
    Ok(())
}

/// PSNR of two 8-bit RGB images of the same size.
pub fn psnr_rgb8(truth: &image::RgbImage, pred: &image::RgbImage) -> Result<Psnr> {
    same_size("PSNR", truth, pred)?;
    let sse: u64 = truth
        .as_raw()
        .par_chunks(1 << 16)
        .zip(pred.as_raw().par_chunks(1 << 16))
        .map(|(a, b)| {
            a.iter()
                .zip(b)
                .map(|(&p, &q)| {
                    let d = p as i64 - q as i64;
                    (d * d) as u64
                })
                .sum::<u64>()
        })
        .sum();
    if sse == 0 {
        return Ok(Psnr {
            db: PSNR_CAP,
            identical: true,
        });
    }
    let mse = sse as f64 / truth.as_raw().len() as f64;
    Ok(Psnr {
        db: (10.0 * (255.0f64 * 255.0 / mse).log10()).min(PSNR_CAP),
        identical: false,
    })
}

/// BT.601 luma in float32 on the 0..255 scale, computed as numpy does it on float32 arrays
/// (`0.299 * R + 0.587 * G + 0.114 * B`, left to right). Row-major, `w * h` values.
pub fn luma601_f32(img: &image::RgbImage) -> Vec<f32> {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| 0.299f32 * p[0] as f32 + 0.587f32 * p[1] as f32 + 0.114f32 * p[2] as f32)
        .collect()
}

/// OpenCV BORDER_REFLECT_101 index.
#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as isize;
    let j = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    j.clamp(0, n - 1) as usize
}

/// Mean Sobel gradient magnitude of a float32 image (`w` x `h`, row-major), reflect-101
/// borders, float64 mean. Rows run in parallel.
pub fn sobel_energy(y: &[f32], w: usize, h: usize) -> f64 {
    if w == 0 || h == 0 || y.len() != w * h {
        return 0.0;
    }
    // Row sums in parallel, added in row order: a parallel `sum` would group them by how the
    // work was split, and the last bit of the result would change from run to run.
    let rows: Vec<f64> = (0..h)
        .into_par_iter()
        .map(|r| {
            let up = &y[reflect101(r as isize - 1, h) * w..][..w];
            let mid = &y[r * w..][..w];
            let dn = &y[reflect101(r as isize + 1, h) * w..][..w];
            let mut acc = 0.0f64;
            for x in 0..w {
                let l = reflect101(x as isize - 1, w);
                let rr = reflect101(x as isize + 1, w);
                let gx = (up[rr] - up[l]) + 2.0 * (mid[rr] - mid[l]) + (dn[rr] - dn[l]);
                let gy = (dn[l] - up[l]) + 2.0 * (dn[x] - up[x]) + (dn[rr] - up[rr]);
                acc += (gx * gx + gy * gy).sqrt() as f64;
            }
            acc
        })
        .collect();
    rows.iter().sum::<f64>() / (w * h) as f64
}

/// Plain reference for [`sobel_energy`]: the two 3x3 kernels applied tap by tap.
pub fn sobel_energy_reference(y: &[f32], w: usize, h: usize) -> f64 {
    const KX: [[f32; 3]; 3] = [[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]];
    let mut sum = 0.0f64;
    for r in 0..h {
        for c in 0..w {
            let (mut gx, mut gy) = (0.0f32, 0.0f32);
            for (i, krow) in KX.iter().enumerate() {
                for (j, &k) in krow.iter().enumerate() {
                    let sr = reflect101(r as isize + i as isize - 1, h);
                    let sc = reflect101(c as isize + j as isize - 1, w);
                    let v = y[sr * w + sc];
                    gx += k * v;
                    gy += KX[j][i] * v; // transposed kernel
                }
            }
            sum += (gx * gx + gy * gy).sqrt() as f64;
        }
    }
    sum / (w * h).max(1) as f64
}

/// Sobel gradient energy of an 8-bit RGB image (see the module docs).
pub fn grad_energy_rgb8(img: &image::RgbImage) -> f64 {
    sobel_energy(
        &luma601_f32(img),
        img.width() as usize,
        img.height() as usize,
    )
}

/// Sharpness ratio G(pred) / G(truth); `None` when the truth has zero gradient energy.
pub fn sharpness_ratio(truth: &image::RgbImage, pred: &image::RgbImage) -> Result<Option<f64>> {
    same_size("sharpness", truth, pred)?;
    let g = grad_energy_rgb8(truth);
    Ok((g > 0.0).then(|| grad_energy_rgb8(pred) / g))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: u32, h: u32, f: impl Fn(u32, u32, usize) -> u8) -> image::RgbImage {
        image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([f(x, y, 0), f(x, y, 1), f(x, y, 2)])
        })
    }

    #[test]
    fn psnr_identical_and_known_value() {
        let a = img(7, 5, |x, y, c| (x * 30 + y * 7 + c as u32 * 50) as u8);
        assert_eq!(
            psnr_rgb8(&a, &a).unwrap(),
            Psnr {
                db: 100.0,
                identical: true
            }
        );
        let mut b = a.clone();
        b.get_pixel_mut(0, 0).0[0] ^= 1; // one value off by 1: MSE = 1 / 105
        let p = psnr_rgb8(&a, &b).unwrap();
        let want = 10.0 * (255.0f64 * 255.0 * 105.0).log10();
        assert!(!p.identical && (p.db - want.min(100.0)).abs() < 1e-12);
        assert!(psnr_rgb8(&a, &img(5, 7, |_, _, _| 0)).is_err());
        assert!(psnr_rgb8(&img(0, 0, |_, _, _| 0), &img(0, 0, |_, _, _| 0)).is_err());
    }

    #[test]
    fn sobel_fast_equals_reference() {
        for (w, h) in [(1, 1), (1, 5), (6, 1), (2, 2), (17, 9)] {
            let y: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 23) as f32 * 3.7).collect();
            let f = sobel_energy(&y, w, h);
            let r = sobel_energy_reference(&y, w, h);
            assert!((f - r).abs() <= 1e-5 * r.max(1.0), "{w}x{h}: {f} vs {r}");
        }
    }

    #[test]
    fn flat_truth_has_no_sharpness() {
        let a = img(9, 9, |_, _, _| 77);
        assert_eq!(sharpness_ratio(&a, &a).unwrap(), None);
    }
}
