//! SSIM (Wang et al. 2004, the paper's eq. 29) computed exactly as scikit-image's
//! `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False)` does.
//!
//! What scikit-image does, and so what this module does, in float64:
//! - local means / (co)variances are Gaussian-weighted: `scipy.ndimage.gaussian_filter` with
//!   sigma 1.5 and truncate 3.5, i.e. a normalised 11-tap kernel (radius `int(3.5 * 1.5 + 0.5)`
//!   = 5), applied separably (rows axis first, then columns) with `mode='reflect'` borders
//!   (half-sample symmetric: `d c b a | a b c d`);
//! - population covariance (`vx = E[x^2] - E[x]^2`), C1 = (0.01 L)^2, C2 = (0.03 L)^2 for the
//!   data range L (255 for 8-bit images);
//! - the SSIM map is averaged after cropping a 5-pixel strip (the filter radius) on every side;
//! - for RGB (`channel_axis=-1`) each channel is scored on its own and the three means averaged.
//!
//! Images smaller than 11 x 11 are refused (scikit-image raises "win_size exceeds image
//! extent"). [`ssim_y`] is the same SSIM on BT.601 luma (0.299 R + 0.587 G + 0.114 B, unrounded,
//! float64, data range 255). [`ssim_map`] returns the per-pixel map for masked means (TCM,
//! SSIM-temporal in [`super::temporal`]).

use crate::error::{Error, Result};
use ndarray::{Array2, ArrayView2, Zip};
use rayon::prelude::*;

/// Gaussian standard deviation of the SSIM window.
pub const SIGMA: f64 = 1.5;
/// Filter truncation in standard deviations (scikit-image's choice for `gaussian_weights`).
pub const TRUNCATE: f64 = 3.5;
/// Window radius, `int(TRUNCATE * SIGMA + 0.5)` as in scipy.ndimage.
pub const RADIUS: usize = 5;
/// Window side (11): the smallest image side SSIM accepts.
pub const WIN: usize = 2 * RADIUS + 1;
const K1: f64 = 0.01;
const K2: f64 = 0.03;

/// The normalised 11-tap Gaussian of scipy.ndimage (`exp(-x^2 / (2 sigma^2))`, x = -5..=5).
pub fn gaussian_taps() -> [f64; WIN] {
    let mut t = [0.0; WIN];
    for (i, v) in t.iter_mut().enumerate() {
        let x = i as f64 - RADIUS as f64;
        *v = (-0.5 / (SIGMA * SIGMA) * x * x).exp();
    }
    let s: f64 = t.iter().sum();
    t.iter_mut().for_each(|v| *v /= s);
    t
}

/// scipy.ndimage `mode='reflect'` index (half-sample symmetric), valid for -n <= i < 2n.
#[inline]
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let j = if i < 0 {
        -i - 1
    } else if i >= n {
        2 * n - i - 1
    } else {
        i
    };
    j.clamp(0, n - 1) as usize
}

/// Separable Gaussian filter (rows axis first, then columns), float64, reflect borders.
fn gaussian_filter(img: &Array2<f64>) -> Array2<f64> {
    let taps = gaussian_taps();
    let (h, w) = img.dim();
    let src = img.as_slice().expect("standard layout");
    // axis 0 (down the columns)
    let mut tmp = vec![0.0f64; h * w];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (k, &t) in taps.iter().enumerate() {
            let sy = reflect(y as isize + k as isize - RADIUS as isize, h);
            let s = &src[sy * w..(sy + 1) * w];
            row.iter_mut().zip(s).for_each(|(o, &v)| *o += t * v);
        }
    });
    // axis 1 (along the rows)
    let mut out = vec![0.0f64; h * w];
    out.par_chunks_mut(w)
        .zip(tmp.par_chunks(w))
        .for_each(|(row, s)| {
            for (x, o) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (k, &t) in taps.iter().enumerate() {
                    acc += t * s[reflect(x as isize + k as isize - RADIUS as isize, w)];
                }
                *o = acc;
            }
        });
    Array2::from_shape_vec((h, w), out).expect("shape")
}

fn check(a: ArrayView2<f64>, b: ArrayView2<f64>, range: f64) -> Result<()> {
    if a.dim() != b.dim() {
        return Err(Error::mismatch(
            "SSIM",
            format!(
                "image sizes differ ({}x{} vs {}x{})",
                a.ncols(),
                a.nrows(),
                b.ncols(),
                b.nrows()
            ),
        ));
    }
    if a.nrows() < WIN || a.ncols() < WIN {
        return Err(Error::frame_size(
            "SSIM",
            a.ncols(),
            a.nrows(),
            format!("is too small (expected at least {WIN}x{WIN} pixels)"),
        ));
    }
    if !(range.is_finite() && range > 0.0) {
        return Err(Error::bad_option(
            "SSIM data range",
            format!("must be > 0, got {range}"),
        ));
    }
    Ok(())
}

/// Per-pixel SSIM map of two single-channel images (same size, >= 11 x 11) with data range
/// `range` (no border crop; see [`crop_mean`]).
pub fn ssim_map(a: ArrayView2<f64>, b: ArrayView2<f64>, range: f64) -> Result<Array2<f64>> {
    check(a, b, range)?;
    let a = a.to_owned();
    let b = b.to_owned();
    let ux = gaussian_filter(&a);
    let uy = gaussian_filter(&b);
    let uxx = gaussian_filter(&(&a * &a));
    let uyy = gaussian_filter(&(&b * &b));
    let uxy = gaussian_filter(&(&a * &b));
    let c1 = (K1 * range).powi(2);
    let c2 = (K2 * range).powi(2);
    let mut s = Array2::<f64>::zeros(a.dim());
    Zip::from(&mut s)
        .and(&ux)
        .and(&uy)
        .and(&uxx)
        .and(&uyy)
        .and(&uxy)
        .for_each(|s, &ux, &uy, &uxx, &uyy, &uxy| {
            let vx = uxx - ux * ux;
            let vy = uyy - uy * uy;
            let vxy = uxy - ux * uy;
            let a1 = 2.0 * ux * uy + c1;
            let a2 = 2.0 * vxy + c2;
            let b1 = ux * ux + uy * uy + c1;
            let b2 = vx + vy + c2;
            *s = (a1 * a2) / (b1 * b2);
        });
    Ok(s)
}

/// Mean of an SSIM map after cropping the window radius on every side (scikit-image's `crop`).
pub fn crop_mean(map: &Array2<f64>) -> f64 {
    let (h, w) = map.dim();
    let inner = map.slice(ndarray::s![RADIUS..h - RADIUS, RADIUS..w - RADIUS]);
    inner.iter().sum::<f64>() / inner.len() as f64
}

/// Mean SSIM of two single-channel images (scikit-image semantics, see the module docs).
pub fn ssim_gray(a: ArrayView2<f64>, b: ArrayView2<f64>, range: f64) -> Result<f64> {
    Ok(crop_mean(&ssim_map(a, b, range)?))
}

/// One channel of an 8-bit RGB image as float64.
fn channel(img: &image::RgbImage, c: usize) -> Array2<f64> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    Array2::from_shape_fn((h, w), |(y, x)| raw[(y * w + x) * 3 + c] as f64)
}

/// BT.601 luma of an 8-bit RGB image, float64, 0..255 scale, unrounded.
pub fn luma601_f64(img: &image::RgbImage) -> Array2<f64> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let p = &raw[(y * w + x) * 3..(y * w + x) * 3 + 3];
        0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
    })
}

fn check_rgb(a: &image::RgbImage, b: &image::RgbImage) -> Result<()> {
    super::pixel::same_dimensions("SSIM", a, b)?;
    Ok(())
}

/// SSIM of two 8-bit RGB images: the mean over R, G, B of each channel's SSIM, data range 255
/// (scikit-image `channel_axis=-1`).
pub fn ssim_rgb8(a: &image::RgbImage, b: &image::RgbImage) -> Result<f64> {
    check_rgb(a, b)?;
    let mut sum = 0.0;
    for c in 0..3 {
        sum += ssim_gray(channel(a, c).view(), channel(b, c).view(), 255.0)?;
    }
    Ok(sum / 3.0)
}

/// SSIM of the BT.601 luma of two 8-bit RGB images (data range 255).
pub fn ssim_y8(a: &image::RgbImage, b: &image::RgbImage) -> Result<f64> {
    check_rgb(a, b)?;
    ssim_gray(luma601_f64(a).view(), luma601_f64(b).view(), 255.0)
}

/// Plain reference SSIM map: every pixel's 11 x 11 weighted window summed directly (2-D
/// weights = outer product of the taps, reflect borders). Slow; used by tests to check
/// [`ssim_map`].
pub fn ssim_map_reference(
    a: ArrayView2<f64>,
    b: ArrayView2<f64>,
    range: f64,
) -> Result<Array2<f64>> {
    check(a, b, range)?;
    let taps = gaussian_taps();
    let (h, w) = a.dim();
    let c1 = (K1 * range).powi(2);
    let c2 = (K2 * range).powi(2);
    Ok(Array2::from_shape_fn((h, w), |(y, x)| {
        let (mut mx, mut my, mut mxx, mut myy, mut mxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (i, &ti) in taps.iter().enumerate() {
            let sy = reflect(y as isize + i as isize - RADIUS as isize, h);
            for (j, &tj) in taps.iter().enumerate() {
                let sx = reflect(x as isize + j as isize - RADIUS as isize, w);
                let wgt = ti * tj;
                let (p, q) = (a[[sy, sx]], b[[sy, sx]]);
                mx += wgt * p;
                my += wgt * q;
                mxx += wgt * p * p;
                myy += wgt * q * q;
                mxy += wgt * p * q;
            }
        }
        let (vx, vy, vxy) = (mxx - mx * mx, myy - my * my, mxy - mx * my);
        ((2.0 * mx * my + c1) * (2.0 * vxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_match_scipy_radius_and_sum() {
        let t = gaussian_taps();
        assert_eq!(t.len(), 11);
        assert!((t.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        assert!(
            (t[5] - 0.266_011_724_861_6).abs() < 1e-9,
            "centre tap {}",
            t[5]
        );
    }

    #[test]
    fn reflect_is_half_sample_symmetric() {
        assert_eq!(reflect(-1, 5), 0);
        assert_eq!(reflect(-2, 5), 1);
        assert_eq!(reflect(5, 5), 4);
        assert_eq!(reflect(6, 5), 3);
    }

    #[test]
    fn fast_map_equals_reference() {
        let a = Array2::from_shape_fn((23, 31), |(y, x)| ((x * 7 + y * 13) % 29) as f64 * 8.0);
        let b = Array2::from_shape_fn((23, 31), |(y, x)| ((x * 5 + y * 3) % 17) as f64 * 14.0);
        let f = ssim_map(a.view(), b.view(), 255.0).unwrap();
        let r = ssim_map_reference(a.view(), b.view(), 255.0).unwrap();
        let md = f
            .iter()
            .zip(r.iter())
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        assert!(md < 1e-12, "max diff {md}");
    }

    #[test]
    fn identical_is_one_and_small_is_refused() {
        let a = Array2::from_shape_fn((12, 12), |(y, x)| (x * y) as f64);
        assert!((ssim_gray(a.view(), a.view(), 255.0).unwrap() - 1.0).abs() < 1e-12);
        let s = Array2::<f64>::zeros((10, 40));
        assert!(ssim_gray(s.view(), s.view(), 255.0).is_err());
        let c = Array2::<f64>::zeros((11, 11));
        assert!(ssim_gray(c.view(), a.slice(ndarray::s![..11, ..11]), 255.0).is_ok());
        assert!(ssim_gray(a.view(), c.view(), 255.0).is_err());
    }
}
