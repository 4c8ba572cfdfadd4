//! Frames and image working forms.
//!
//! Takes decoded pixels from [`crate::io`] and gives every later stage one [`Frame`] type: 8-bit
//! RGB storage, an index, a presentation time ([`Rational`] seconds, from the source's frame
//! rate) and, for y4m sources, the original YUV planes ([`YuvPlanes`]) so pass-through frames are
//! written back byte-exact; 16-bit pixels for high-bit-depth sources; a straight alpha (8 or 16
//! bits) for RGBA sources, which are interpolated premultiplied ([`Frame::to_f32_premultiplied`],
//! [`Frame::from_f32_rgba`]). The working form is `ndarray` f32: [`RgbF32`] of shape
//! (height, width, 3) with values in [0, 1], and [`GrayF32`] of shape (height, width).
//! No paper equation lives here; [`luma`] is the BT.601 weighting used by the stroke stages.

use std::sync::Arc;

use ndarray::{Array2, Array3};

/// RGB working image, shape (height, width, 3), values in [0, 1].
pub type RgbF32 = Array3<f32>;
/// 16-bit RGB pixels (0..=65535), the storage of high-bit-depth frames.
pub type Rgb16Image = image::ImageBuffer<image::Rgb<u16>, Vec<u16>>;
/// 16-bit alpha (0..=65535), the alpha of high-bit-depth RGBA frames.
pub type Gray16Image = image::ImageBuffer<image::Luma<u16>, Vec<u16>>;

/// Converts 16-bit RGB to the f32 working form (value / 65535).
pub fn rgb16_to_f32(img: &Rgb16Image) -> RgbF32 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data: Vec<f32> = img
        .as_raw()
        .iter()
        .map(|&v| v as f32 * (1.0 / 65535.0))
        .collect();
    Array3::from_shape_vec((h, w, 3), data).expect("buffer size matches shape")
}

/// Converts the f32 working form to 16 bits (clamped to [0, 1], rounded to nearest).
pub fn f32_to_rgb16(a: &RgbF32) -> Rgb16Image {
    let (h, w, c) = a.dim();
    assert_eq!(c, 3, "RgbF32 must have 3 channels");
    let data: Vec<u16> = a
        .iter()
        .map(|&v| (v * 65535.0 + 0.5).clamp(0.0, 65535.0) as u16)
        .collect();
    Rgb16Image::from_raw(w as u32, h as u32, data).expect("buffer size matches shape")
}

/// 16-bit RGB rounded to 8 bits.
pub fn rgb16_to_rgb8(img: &Rgb16Image) -> image::RgbImage {
    let data: Vec<u8> = img
        .as_raw()
        .iter()
        .map(|&v| ((v as u32 * 255 + 32767) / 65535) as u8)
        .collect();
    image::RgbImage::from_raw(img.width(), img.height(), data).expect("size matches")
}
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
    // Over the contiguous slice where there is one (the usual case), so the loop vectorizes.
    let data: Vec<u8> = match a.as_slice() {
        Some(s) => s.iter().map(|&v| quantize(v)).collect(),
        None => a.iter().map(|&v| quantize(v)).collect(),
    };
    image::RgbImage::from_raw(w as u32, h as u32, data).expect("buffer size matches shape")
}

/// Rounds a [0, 1] value to the nearest 8-bit code (clamped).
#[inline]
pub fn quantize(v: f32) -> u8 {
    (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// BT.601 luma (0.299 R + 0.587 G + 0.114 B) of a working image.
pub fn luma(a: &RgbF32) -> GrayF32 {
    let (h, w, c) = a.dim();
    if let (Some(s), 3) = (a.as_slice(), c) {
        // The same expression over the contiguous pixels (no per-element index arithmetic).
        let v: Vec<f32> = s
            .chunks_exact(3)
            .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
            .collect();
        return Array2::from_shape_vec((h, w), v).expect("h w pixels");
    }
    Array2::from_shape_fn((h, w), |(y, x)| {
        0.299 * a[[y, x, 0]] + 0.587 * a[[y, x, 1]] + 0.114 * a[[y, x, 2]]
    })
}

// ---------------------------------------------------------------------------------------------
// Time
// ---------------------------------------------------------------------------------------------

/// A non-negative rational number `num / den` in lowest terms, used for frame rates and
/// presentation times (seconds). `den` is never 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Rational {
    num: u64,
    den: u64,
}

fn gcd(mut a: u128, mut b: u128) -> u128 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

impl Rational {
    /// Zero.
    pub const ZERO: Rational = Rational { num: 0, den: 1 };

    /// `num / den` reduced to lowest terms, or `None` when `den == 0` or the reduced value does
    /// not fit 64-bit terms.
    pub fn new(num: u64, den: u64) -> Option<Rational> {
        Self::from_u128(num as u128, den as u128)
    }

    fn from_u128(num: u128, den: u128) -> Option<Rational> {
        if den == 0 {
            return None;
        }
        let g = gcd(num, den).max(1);
        let (n, d) = (num / g, den / g);
        Some(Rational {
            num: u64::try_from(n).ok()?,
            den: u64::try_from(d).ok()?,
        })
    }

    /// The integer `n`.
    pub fn from_int(n: u64) -> Rational {
        Rational { num: n, den: 1 }
    }

    /// Numerator (lowest terms).
    pub fn num(self) -> u64 {
        self.num
    }

    /// Denominator (lowest terms, never 0).
    pub fn den(self) -> u64 {
        self.den
    }

    /// True for 0.
    pub fn is_zero(self) -> bool {
        self.num == 0
    }

    /// The value as f64.
    pub fn to_f64(self) -> f64 {
        self.num as f64 / self.den as f64
    }

    /// `1 / self`, `None` for 0.
    pub fn recip(self) -> Option<Rational> {
        Rational::new(self.den, self.num)
    }

    /// `self + o`, `None` on overflow.
    pub fn checked_add(self, o: Rational) -> Option<Rational> {
        let n = self.num as u128 * o.den as u128 + o.num as u128 * self.den as u128;
        Self::from_u128(n, self.den as u128 * o.den as u128)
    }

    /// `self - o`, `None` when negative or on overflow.
    pub fn checked_sub(self, o: Rational) -> Option<Rational> {
        let a = self.num as u128 * o.den as u128;
        let b = o.num as u128 * self.den as u128;
        Self::from_u128(a.checked_sub(b)?, self.den as u128 * o.den as u128)
    }

    /// `self * o`, `None` on overflow.
    pub fn checked_mul(self, o: Rational) -> Option<Rational> {
        Self::from_u128(
            self.num as u128 * o.num as u128,
            self.den as u128 * o.den as u128,
        )
    }

    /// `self / o`, `None` when `o` is 0 or on overflow.
    pub fn checked_div(self, o: Rational) -> Option<Rational> {
        Self::from_u128(
            self.num as u128 * o.den as u128,
            self.den as u128 * o.num as u128,
        )
    }

    /// `floor(self)`.
    pub fn floor(self) -> u64 {
        self.num / self.den
    }

    /// `ceil(self)`.
    pub fn ceil(self) -> u64 {
        self.num.div_ceil(self.den)
    }

    /// Parses `N`, `N/D`, `N:D` or a decimal such as `29.97` (taken exactly: 2997/100).
    pub fn parse(s: &str) -> Option<Rational> {
        let s = s.trim();
        if let Some((a, b)) = s.split_once(['/', ':']) {
            return Rational::new(a.trim().parse().ok()?, b.trim().parse().ok()?);
        }
        if let Some((int, frac)) = s.split_once('.') {
            if frac.len() > 9 || !frac.bytes().all(|c| c.is_ascii_digit()) {
                return None;
            }
            let den = 10u64.pow(frac.len() as u32);
            let int: u64 = if int.is_empty() { 0 } else { int.parse().ok()? };
            let frac: u64 = if frac.is_empty() {
                0
            } else {
                frac.parse().ok()?
            };
            return Rational::new(int.checked_mul(den)?.checked_add(frac)?, den);
        }
        Some(Rational::from_int(s.parse().ok()?))
    }
}

impl PartialOrd for Rational {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

impl Ord for Rational {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.num as u128 * o.den as u128).cmp(&(o.num as u128 * self.den as u128))
    }
}

impl std::fmt::Display for Rational {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.den == 1 {
            write!(f, "{}", self.num)
        } else {
            write!(f, "{}/{}", self.num, self.den)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Original YUV planes (y4m pass-through)
// ---------------------------------------------------------------------------------------------

/// Chroma subsampling and siting of a YUV frame, as the y4m `C` header tag names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Chroma {
    /// 4:4:4, no subsampling (`C444`).
    C444,
    /// 4:2:2, horizontal half resolution, chroma co-sited with even luma columns (`C422`).
    C422,
    /// 4:2:0, chroma centred between the 2x2 luma samples (`C420jpeg`, also plain `C420`).
    C420Jpeg,
    /// 4:2:0, chroma co-sited with even luma columns, centred vertically (`C420mpeg2`).
    C420Mpeg2,
    /// 4:2:0 PAL-DV: co-sited horizontally, Cr on the top and Cb on the bottom luma line of
    /// each pair (`C420paldv`).
    C420PalDv,
    /// Luma only (`Cmono`).
    Mono,
}

impl Chroma {
    /// Chroma plane size for a luma size (odd sizes round up). Mono: (0, 0).
    pub fn chroma_size(self, width: usize, height: usize) -> (usize, usize) {
        match self {
            Chroma::C444 => (width, height),
            Chroma::C422 => (width.div_ceil(2), height),
            Chroma::C420Jpeg | Chroma::C420Mpeg2 | Chroma::C420PalDv => {
                (width.div_ceil(2), height.div_ceil(2))
            }
            Chroma::Mono => (0, 0),
        }
    }

    /// Bytes of one frame's payload (all planes).
    pub fn frame_bytes(self, width: usize, height: usize) -> usize {
        let (cw, ch) = self.chroma_size(width, height);
        width * height + 2 * cw * ch
    }

    /// The y4m header tag (`444`, `422`, `420jpeg`, `420mpeg2`, `420paldv`, `mono`).
    pub fn y4m_tag(self) -> &'static str {
        match self {
            Chroma::C444 => "444",
            Chroma::C422 => "422",
            Chroma::C420Jpeg => "420jpeg",
            Chroma::C420Mpeg2 => "420mpeg2",
            Chroma::C420PalDv => "420paldv",
            Chroma::Mono => "mono",
        }
    }
}

/// The YCbCr colour matrix.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Matrix {
    /// ITU-R BT.601 (Kr 0.299, Kb 0.114), the default.
    #[default]
    Bt601,
    /// ITU-R BT.709 (Kr 0.2126, Kb 0.0722).
    Bt709,
}

impl Matrix {
    /// (Kr, Kb).
    pub fn coefficients(self) -> (f32, f32) {
        match self {
            Matrix::Bt601 => (0.299, 0.114),
            Matrix::Bt709 => (0.2126, 0.0722),
        }
    }
}

/// The YCbCr code range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Range {
    /// Limited ("TV") range: Y in 16..=235, Cb/Cr in 16..=240, the default.
    #[default]
    Limited,
    /// Full ("PC", JPEG) range: all codes 0..=255.
    Full,
}

/// How a YUV frame is laid out and how it maps to RGB.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct YuvFormat {
    /// Luma width.
    pub width: usize,
    /// Luma height.
    pub height: usize,
    /// Subsampling and siting.
    pub chroma: Chroma,
    /// Colour matrix.
    pub matrix: Matrix,
    /// Code range.
    pub range: Range,
}

/// A frame's original YUV planes, stored as one y4m payload: Y plane, then Cb, then Cr (each
/// row-major, no padding). Kept so that a y4m -> y4m run writes source frames byte-exact.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct YuvPlanes {
    /// The layout of `data`.
    pub format: YuvFormat,
    /// `format.chroma.frame_bytes(width, height)` bytes.
    pub data: Vec<u8>,
}

impl YuvPlanes {
    /// The Y plane.
    pub fn y(&self) -> &[u8] {
        &self.data[..self.format.width * self.format.height]
    }

    /// The Cb plane (empty for mono).
    pub fn cb(&self) -> &[u8] {
        let (cw, ch) = self
            .format
            .chroma
            .chroma_size(self.format.width, self.format.height);
        let y = self.format.width * self.format.height;
        &self.data[y..y + cw * ch]
    }

    /// The Cr plane (empty for mono).
    pub fn cr(&self) -> &[u8] {
        let (cw, ch) = self
            .format
            .chroma
            .chroma_size(self.format.width, self.format.height);
        let y = self.format.width * self.format.height;
        &self.data[y + cw * ch..y + 2 * cw * ch]
    }
}

/// A frame's original YUV planes at more than 8 bits per sample (y4m `C420p10` and the like):
/// Y, then Cb, then Cr, one `u16` per sample (values below `2^depth`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeepPlanes {
    /// The layout.
    pub format: YuvFormat,
    /// Bits per sample: 9 to 16.
    pub depth: u8,
    /// `format.chroma.frame_bytes(width, height)` samples.
    pub data: Vec<u16>,
}

// ---------------------------------------------------------------------------------------------
// Frame
// ---------------------------------------------------------------------------------------------

/// One video frame: 8-bit RGB storage plus where it sits in time.
///
/// Source frames read from y4m also keep their original planes ([`Frame::yuv`]) so a y4m sink
/// with the same format writes them back byte-exact; frames read with an alpha channel keep it
/// aside in [`Frame::alpha`]. Clones are cheap (the pixel buffers are shared).
#[derive(Clone, Debug)]
pub struct Frame {
    /// Position in its stream (source frames: 0-based source index; output frames: 0-based
    /// output index).
    pub index: u64,
    /// Presentation time in seconds from the stream start.
    pub pts: Rational,
    /// The 8-bit RGB pixels.
    pub rgb: Arc<image::RgbImage>,
    /// Original YUV planes, when the frame came from y4m unchanged.
    pub yuv: Option<Arc<YuvPlanes>>,
    /// Straight (not premultiplied) alpha of a frame that has one (RGBA sources and their
    /// in-betweens); `rgb` is then straight colour. With [`Frame::alpha16`] this is its
    /// rounding to 8 bits.
    pub alpha: Option<Arc<image::GrayImage>>,
    /// The 16-bit alpha of a high-bit-depth RGBA frame (16-bit RGBA PNG, or an in-between of
    /// such frames).
    pub alpha16: Option<Arc<Gray16Image>>,
    /// The 16-bit pixels of a high-bit-depth frame (16-bit PNG, y4m above 8 bits, or an
    /// in-between of such frames); `rgb` then holds them rounded to 8 bits.
    pub rgb16: Option<Arc<Rgb16Image>>,
    /// Original planes of a y4m source frame with more than 8 bits per sample.
    pub yuv16: Option<Arc<DeepPlanes>>,
}

impl Frame {
    /// A frame from 8-bit RGB pixels.
    pub fn new(index: u64, pts: Rational, rgb: image::RgbImage) -> Frame {
        Frame {
            index,
            pts,
            rgb: Arc::new(rgb),
            yuv: None,
            alpha: None,
            alpha16: None,
            rgb16: None,
            yuv16: None,
        }
    }

    /// A high-bit-depth frame from 16-bit RGB (`rgb` is the 8-bit rounding).
    pub fn new16(index: u64, pts: Rational, rgb16: Rgb16Image) -> Frame {
        let mut f = Frame::new(index, pts, rgb16_to_rgb8(&rgb16));
        f.rgb16 = Some(Arc::new(rgb16));
        f
    }

    /// A high-bit-depth frame from the f32 working form (quantized to 16 bits).
    pub fn from_f32_deep(index: u64, pts: Rational, img: &RgbF32) -> Frame {
        Frame::new16(index, pts, f32_to_rgb16(img))
    }

    /// A frame from the f32 working form (quantized to 8 bits).
    pub fn from_f32(index: u64, pts: Rational, img: &RgbF32) -> Frame {
        Frame::new(index, pts, f32_to_rgb8(img))
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.rgb.width() as usize
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.rgb.height() as usize
    }

    /// (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.width(), self.height())
    }

    /// The f32 working form (from the 16-bit pixels when the frame has them).
    pub fn to_f32(&self) -> RgbF32 {
        match &self.rgb16 {
            Some(d) => rgb16_to_f32(d),
            None => rgb8_to_f32(&self.rgb),
        }
    }

    /// True for a high-bit-depth frame.
    pub fn is_deep(&self) -> bool {
        self.rgb16.is_some()
    }

    /// True when the frame has an alpha channel.
    pub fn has_alpha(&self) -> bool {
        self.alpha.is_some() || self.alpha16.is_some()
    }

    /// The alpha in [0, 1] (from the 16-bit alpha when there is one); `None` without alpha.
    pub fn alpha_f32(&self) -> Option<GrayF32> {
        let (w, h) = (self.width(), self.height());
        let data: Vec<f32> = match (&self.alpha16, &self.alpha) {
            (Some(a), _) => a.as_raw().iter().map(|&v| v as f32 / 65535.0).collect(),
            (None, Some(a)) => a.as_raw().iter().map(|&v| v as f32 / 255.0).collect(),
            (None, None) => return None,
        };
        Some(Array2::from_shape_vec((h, w), data).expect("alpha matches the frame size"))
    }

    /// The working form premultiplied by the alpha (colour x alpha; the frame's colour
    /// unchanged when it has no alpha): the form in which RGBA frames are interpolated, so
    /// that the colour under transparent pixels never bleeds into visible ones.
    pub fn to_f32_premultiplied(&self) -> RgbF32 {
        let mut img = self.to_f32();
        if let Some(a) = self.alpha_f32() {
            premultiply(&mut img, &a);
        }
        img
    }

    /// An RGBA frame from premultiplied colour and alpha (the output of an RGBA
    /// interpolation): the colour is un-premultiplied ([`unpremultiply`]) and both are
    /// quantized to 8 bits, or to 16 bits when `deep`.
    pub fn from_f32_rgba(
        index: u64,
        pts: Rational,
        premultiplied: &RgbF32,
        alpha: &GrayF32,
        deep: bool,
    ) -> Frame {
        let straight = unpremultiply(premultiplied, alpha);
        let (h, w) = alpha.dim();
        if deep {
            let mut f = Frame::from_f32_deep(index, pts, &straight);
            let a16: Vec<u16> = alpha
                .iter()
                .map(|&v| (v * 65535.0 + 0.5).clamp(0.0, 65535.0) as u16)
                .collect();
            let a16 = Gray16Image::from_raw(w as u32, h as u32, a16).expect("size");
            f.alpha = Some(Arc::new(gray16_to_gray8(&a16)));
            f.alpha16 = Some(Arc::new(a16));
            f
        } else {
            let mut f = Frame::from_f32(index, pts, &straight);
            let a8: Vec<u8> = alpha.iter().map(|&v| quantize(v)).collect();
            f.alpha = Some(Arc::new(
                image::GrayImage::from_raw(w as u32, h as u32, a8).expect("size"),
            ));
            f
        }
    }
}

/// Multiplies each pixel's colour by its alpha, in place (`alpha` of the image's size).
pub fn premultiply(img: &mut RgbF32, alpha: &GrayF32) {
    for ((y, x, _), v) in img.indexed_iter_mut() {
        *v *= alpha[[y, x]];
    }
}

/// Alpha below which a pixel counts as fully transparent when un-premultiplying (its colour
/// becomes 0): half a 16-bit code.
pub const ALPHA_EPS: f32 = 0.5 / 65535.0;

/// Straight colour from premultiplied colour: `P / A`, clamped to [0, 1]; 0 where the alpha is
/// below [`ALPHA_EPS`].
pub fn unpremultiply(premultiplied: &RgbF32, alpha: &GrayF32) -> RgbF32 {
    let mut out = premultiplied.clone();
    for ((y, x, _), v) in out.indexed_iter_mut() {
        let a = alpha[[y, x]];
        *v = if a < ALPHA_EPS {
            0.0
        } else {
            (*v / a).clamp(0.0, 1.0)
        };
    }
    out
}

/// 16-bit alpha rounded to 8 bits.
pub fn gray16_to_gray8(img: &Gray16Image) -> image::GrayImage {
    let data: Vec<u8> = img
        .as_raw()
        .iter()
        .map(|&v| ((v as u32 * 255 + 32767) / 65535) as u8)
        .collect();
    image::GrayImage::from_raw(img.width(), img.height(), data).expect("size matches")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The contiguous fast forms of `luma` and `f32_to_rgb8` equal their per-index forms (the
    /// same expressions): a standard-layout image against the same values in a strided view.
    #[test]
    fn contiguous_luma_and_quantize_equal_the_indexed_forms() {
        let (h, w) = (7, 11);
        let img = RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
            ((y * 131 + x * 17 + c * 7) % 97) as f32 / 80.0 - 0.1
        });
        // The same pixels in every other column of a wider image: not contiguous.
        let wide = RgbF32::from_shape_fn((h, 2 * w, 3), |(y, x, c)| {
            if x % 2 == 0 {
                img[[y, x / 2, c]]
            } else {
                f32::NAN
            }
        });
        let view = wide.slice(ndarray::s![.., ..;2, ..]);
        assert!(view.as_slice().is_none());
        let lv = Array2::from_shape_fn((h, w), |(y, x)| {
            0.299 * view[[y, x, 0]] + 0.587 * view[[y, x, 1]] + 0.114 * view[[y, x, 2]]
        });
        let l = luma(&img);
        assert!(l
            .iter()
            .zip(lv.iter())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        // Column-major storage takes the indexed forms of both functions.
        use ndarray::ShapeBuilder;
        let fortran = RgbF32::from_shape_fn((h, w, 3).f(), |i| img[i]);
        assert!(fortran.as_slice().is_none());
        assert!(luma(&fortran)
            .iter()
            .zip(lv.iter())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let qi: Vec<u8> = view.iter().map(|&v| quantize(v)).collect();
        assert_eq!(f32_to_rgb8(&img).as_raw(), &qi);
        assert_eq!(f32_to_rgb8(&fortran).as_raw(), &qi);
    }

    #[test]
    fn rationals_parse_reduce_and_compare() {
        let r = |s| Rational::parse(s).unwrap();
        assert_eq!(r("24000/1001"), Rational::new(24000, 1001).unwrap());
        assert_eq!(r("30:1"), Rational::from_int(30));
        assert_eq!(r("29.97"), Rational::new(2997, 100).unwrap());
        assert_eq!(r("50/2"), Rational::from_int(25));
        assert_eq!(r(" 60 "), Rational::from_int(60));
        for bad in ["", "abc", "1/0", "1.2.3", "-5", "1.x"] {
            assert!(Rational::parse(bad).is_none(), "{bad}");
        }
        let a = Rational::new(1, 3).unwrap();
        let b = Rational::new(1, 6).unwrap();
        assert_eq!(a.checked_add(b), Rational::new(1, 2));
        assert_eq!(a.checked_sub(b), Some(b));
        assert_eq!(b.checked_sub(a), None);
        assert_eq!(a.checked_mul(b), Rational::new(1, 18));
        assert_eq!(a.checked_div(b), Some(Rational::from_int(2)));
        assert_eq!(a.checked_div(Rational::ZERO), None);
        assert!(b < a && a > Rational::ZERO);
        assert_eq!(Rational::new(7, 2).unwrap().floor(), 3);
        assert_eq!(Rational::new(7, 2).unwrap().ceil(), 4);
        assert_eq!(format!("{}", Rational::new(3, 6).unwrap()), "1/2");
        // Big terms stay exact through u128 intermediates.
        let big = Rational::new(u64::MAX - 1, u64::MAX).unwrap();
        assert!(big < Rational::from_int(1));
    }
}
