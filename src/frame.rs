//! Frames and image working forms.
//!
//! Storage is 8-bit RGB; the working form is `ndarray` f32: [`RgbF32`] of shape (height, width, 3)
//! with values in [0, 1], and [`GrayF32`] of shape (height, width).

use ndarray::{Array2, Array3};

/// RGB working image, shape (height, width, 3), values in [0, 1].
pub type RgbF32 = Array3<f32>;
/// Single-channel working image, shape (height, width).
pub type GrayF32 = Array2<f32>;

/// Converts an 8-bit RGB image to the f32 working form (value / 255).
pub fn rgb8_to_f32(img: &image::RgbImage) -> RgbF32 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data: Vec<f32> = img
        .as_raw()
        .iter()
        .map(|&v| v as f32 * (1.0 / 255.0))
        .collect();
    Array3::from_shape_vec((h, w, 3), data).expect("buffer size matches shape")
}

/// Converts the f32 working form back to 8 bits (clamped to [0, 1], rounded to nearest).
pub fn f32_to_rgb8(a: &RgbF32) -> image::RgbImage {
    let (h, w, c) = a.dim();
    assert_eq!(c, 3, "RgbF32 must have 3 channels");
    let data: Vec<u8> = a.iter().map(|&v| quantize(v)).collect();
    image::RgbImage::from_raw(w as u32, h as u32, data).expect("buffer size matches shape")
}

/// Rounds a [0, 1] value to the nearest 8-bit code (clamped).
#[inline]
pub fn quantize(v: f32) -> u8 {
    (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// BT.601 luma (0.299 R + 0.587 G + 0.114 B) of a working image.
pub fn luma(a: &RgbF32) -> GrayF32 {
    let (h, w, _) = a.dim();
    Array2::from_shape_fn((h, w), |(y, x)| {
        0.299 * a[[y, x, 0]] + 0.587 * a[[y, x, 1]] + 0.114 * a[[y, x, 2]]
    })
}
