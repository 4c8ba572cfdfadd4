//! Image files: folder sources, PNG sequence sinks and single-image reading / writing.
//!
//! Takes a folder of PNG, JPEG, BMP, TIFF or WebP files (as the `image` crate decodes them),
//! sorted in natural order (`0002 < 0010`, `2 < 10`), and gives RGB [`Frame`]s; gray images are
//! converted with a warning; an alpha channel is kept aside in [`Frame::alpha`] (and
//! [`Frame::alpha16`] for 16-bit files) and interpolated with the colour; 16-bit images keep
//! their 16-bit pixels ([`Frame::rgb16`]). Every frame must have the first frame's size. The PNG
//! sink writes `000001.png`, ... (named by output index; 16-bit PNG for 16-bit frames, RGBA PNG
//! for frames with alpha) into a temporary sibling folder that is renamed into place when the
//! run is complete. No paper equation lives here.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::{DynamicImage, ImageReader};

use super::{FolderMode, Limits, Sink, Source, SourceOptions, StreamInfo, TempDir, TempFile};
use crate::frame::{Frame, Rational};
use crate::{Error, Result};

/// File extensions read from a folder (case-insensitive).
pub const IMAGE_EXTENSIONS: &[&str] = &["png", "jpg", "jpeg", "bmp", "tif", "tiff", "webp"];

/// An image after conversion to 8-bit RGB.
pub struct Decoded {
    /// The RGB pixels.
    pub rgb: image::RgbImage,
    /// The alpha channel (straight, 8 bits; the rounding of `alpha16` for a 16-bit file), if
    /// the file had one.
    pub alpha: Option<image::GrayImage>,
    /// The 16-bit alpha of a 16-bit file with an alpha channel.
    pub alpha16: Option<crate::frame::Gray16Image>,
    /// The 16-bit pixels of a file with more than 8 bits per channel (`rgb` is their
    /// rounding).
    pub rgb16: Option<crate::frame::Rgb16Image>,
    /// What was converted, in words (empty when the file was 8-bit RGB already).
    pub converted: Vec<&'static str>,
}

/// Reads one image file and converts it to 8-bit RGB (errors name the file).
pub fn read_image(path: &Path, limits: &Limits) -> Result<Decoded> {
    Ok(to_rgb(decode_image(path, limits)?))
}

/// Decodes one image file under `limits`: the size its header claims is checked before any
/// pixel is allocated, and a JPEG or PNG that ends before its end marker is an error (errors
/// name the file).
pub fn decode_image(path: &Path, limits: &Limits) -> Result<DynamicImage> {
    let image_err = |e| Error::Image {
        path: path.to_path_buf(),
        source: e,
    };
    let reader = || -> Result<ImageReader<std::io::BufReader<std::fs::File>>> {
        let mut reader = ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))?;
        let mut il = image::Limits::default();
        il.max_image_width = Some(limits.max_width.min(u32::MAX as usize) as u32);
        il.max_image_height = Some(limits.max_height.min(u32::MAX as usize) as u32);
        il.max_alloc = Some((limits.max_pixels as u64).saturating_mul(16));
        reader.limits(il);
        Ok(reader)
    };
    // The header alone first: a frame over `limits` is refused before its pixels exist.
    let (w, h) = reader()?.into_dimensions().map_err(image_err)?;
    limits.check(&path.display().to_string(), w as usize, h as usize)?;
    let reader = reader()?;
    let format = reader.format();
    let img = reader.decode().map_err(image_err)?;
    check_complete(path, format)?;
    limits.check(
        &path.display().to_string(),
        img.width() as usize,
        img.height() as usize,
    )?;
    Ok(img)
}

/// Bytes at the end of a file searched for its format's end marker (trailing padding after the
/// marker is accepted).
const TAIL_BYTES: u64 = 64;

/// Errors when a JPEG or PNG file stops before its end marker (JPEG `FF D9`, PNG `IEND`): the
/// `image` crate's JPEG decoder fills a truncated scan with grey instead of failing.
fn check_complete(path: &Path, format: Option<image::ImageFormat>) -> Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let (marker, what): (&[u8], &str) = match format {
        Some(image::ImageFormat::Jpeg) => (
            &[0xFF, 0xD9],
            "JPEG data ends before its end-of-image marker (FF D9)",
        ),
        Some(image::ImageFormat::Png) => (b"IEND", "PNG data ends before its IEND chunk"),
        _ => return Ok(()),
    };
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(TAIL_BYTES)))
        .map_err(|e| Error::io(path, e))?;
    let mut tail = Vec::with_capacity(TAIL_BYTES as usize);
    f.read_to_end(&mut tail).map_err(|e| Error::io(path, e))?;
    if tail.windows(marker.len()).any(|w| w == marker) {
        Ok(())
    } else {
        Err(Error::format(
            path.display().to_string(),
            format!("{what}: the file is truncated or damaged"),
        ))
    }
}

/// Converts any decoded image to 8-bit RGB, keeping its alpha aside.
pub fn to_rgb(img: DynamicImage) -> Decoded {
    let mut converted = Vec::new();
    let color = img.color();
    if color.channel_count() < 3 {
        converted.push("gray converted to RGB");
    }
    let deep = color.bytes_per_pixel() / color.channel_count() > 1;
    let rgb16 = deep.then(|| img.to_rgb16());
    // The alpha is kept whenever the file has an alpha channel (an opaque one too, so RGBA in
    // gives RGBA out); 16-bit files keep it at 16 bits.
    let (alpha, alpha16) = if color.has_alpha() {
        converted.push("alpha channel kept aside and interpolated with the colour (premultiplied)");
        if deep {
            let la = img.to_luma_alpha16();
            let a16 = crate::frame::Gray16Image::from_fn(la.width(), la.height(), |x, y| {
                image::Luma([la.get_pixel(x, y)[1]])
            });
            (Some(crate::frame::gray16_to_gray8(&a16)), Some(a16))
        } else {
            let la = img.to_luma_alpha8();
            let a = image::GrayImage::from_fn(la.width(), la.height(), |x, y| {
                image::Luma([la.get_pixel(x, y)[1]])
            });
            (Some(a), None)
        }
    } else {
        (None, None)
    };
    let rgb = match (&rgb16, img) {
        (Some(d), _) => crate::frame::rgb16_to_rgb8(d),
        (None, DynamicImage::ImageRgb8(rgb)) => rgb,
        (None, other) => other.to_rgb8(),
    };
    Decoded {
        rgb,
        alpha,
        alpha16,
        rgb16,
        converted,
    }
}

/// Writes an RGB image as PNG under a temporary name, renamed to `path` when complete.
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    super::ensure_parent(path)?;
    let temp = TempFile::for_dest(path);
    let file = std::fs::File::create(temp.path()).map_err(|e| Error::io(temp.path(), e))?;
    let w = std::io::BufWriter::new(file);
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        w,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    );
    img.write_with_encoder(enc).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        source: e,
    })?;
    temp.commit()
}

/// Writes a 16-bit RGB image as PNG (temporary name, renamed when complete).
pub fn write_png16(path: &Path, img: &crate::frame::Rgb16Image) -> Result<()> {
    super::ensure_parent(path)?;
    let temp = TempFile::for_dest(path);
    let file = std::fs::File::create(temp.path()).map_err(|e| Error::io(temp.path(), e))?;
    let w = std::io::BufWriter::new(file);
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        w,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    );
    img.write_with_encoder(enc).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        source: e,
    })?;
    temp.commit()
}

/// 8-bit RGB and alpha as one RGBA image.
pub fn rgba8_of(rgb: &image::RgbImage, alpha: &image::GrayImage) -> image::RgbaImage {
    image::RgbaImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        image::Rgba([p[0], p[1], p[2], alpha.get_pixel(x, y)[0]])
    })
}

/// 16-bit RGB and alpha as one RGBA image.
pub fn rgba16_of(
    rgb: &crate::frame::Rgb16Image,
    alpha: &crate::frame::Gray16Image,
) -> image::ImageBuffer<image::Rgba<u16>, Vec<u16>> {
    image::ImageBuffer::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        image::Rgba([p[0], p[1], p[2], alpha.get_pixel(x, y)[0]])
    })
}

/// Writes any encodable image (RGBA 8 or 16 bit) as PNG (temporary name, renamed when
/// complete).
pub fn write_png_any<P, C>(path: &Path, img: &image::ImageBuffer<P, C>) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    super::ensure_parent(path)?;
    let temp = TempFile::for_dest(path);
    let file = std::fs::File::create(temp.path()).map_err(|e| Error::io(temp.path(), e))?;
    let w = std::io::BufWriter::new(file);
    let enc = image::codecs::png::PngEncoder::new_with_quality(
        w,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    );
    img.write_with_encoder(enc).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        source: e,
    })?;
    temp.commit()
}

/// The image files of `dir` in natural order (hidden files skipped).
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut files: Vec<(String, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let ext_ok = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)));
        if ext_ok && !name.starts_with('.') && path.is_file() {
            files.push((name, path));
        }
    }
    files.sort_by(|a, b| super::natural_cmp(&a.0, &b.0));
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// A folder of images as a [`Source`].
pub struct ImageSequence {
    files: Vec<PathBuf>,
    next: usize,
    info: StreamInfo,
    limits: Limits,
    /// The file the stream's size was read from.
    size_from: PathBuf,
    warnings: bool,
    warned: Vec<&'static str>,
    failed: bool,
    keep_going: bool,
    damaged: super::Damaged,
    /// The last frame that decoded (held in place of a damaged one under `keep_going`).
    last_good: Option<Frame>,
    /// A good frame read ahead (index, frame) to stand in for damaged frames before it.
    ahead: Option<(usize, Frame)>,
}

impl ImageSequence {
    /// Lists `dir`; errors when it is missing or holds no image. The size is read from the
    /// first file.
    pub fn open(dir: &Path, opts: &SourceOptions) -> Result<Self> {
        if !dir.exists() {
            return Err(Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        let files = list_images(dir)?;
        if files.is_empty() {
            return Err(Error::format(
                dir.display().to_string(),
                format!(
                    "no image files in the folder (expected {})",
                    IMAGE_EXTENSIONS.join(", ")
                ),
            ));
        }
        // The size is the first file's (under --keep-going the first whose header reads).
        let dims = |f: &PathBuf| -> Result<(u32, u32)> {
            let (w, h) = image::image_dimensions(f).map_err(|e| Error::Image {
                path: f.clone(),
                source: e,
            })?;
            opts.limits
                .check(&f.display().to_string(), w as usize, h as usize)?;
            Ok((w, h))
        };
        let (w, h, size_from) = match dims(&files[0]) {
            Ok((w, h)) => (w, h, files[0].clone()),
            Err(e) if opts.keep_going => files[1..]
                .iter()
                .find_map(|f| dims(f).ok().map(|(w, h)| (w, h, f.clone())))
                .ok_or(e)?,
            Err(e) => return Err(e),
        };
        let info = StreamInfo {
            width: w as usize,
            height: h as usize,
            rate: opts.sequence_rate,
            aspect: None,
            yuv: None,
            frames: Some(files.len() as u64),
            name: dir.display().to_string(),
        };
        Ok(ImageSequence {
            files,
            next: 0,
            info,
            limits: opts.limits,
            size_from,
            warnings: opts.warnings,
            warned: Vec::new(),
            failed: false,
            keep_going: opts.keep_going,
            damaged: opts.damaged.clone(),
            last_good: None,
            ahead: None,
        })
    }

    /// The files, in the order they are read.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    fn read(&mut self, i: usize) -> Result<Frame> {
        let path = &self.files[i];
        let d = read_image(path, &self.limits)?;
        let (w, h) = d.rgb.dimensions();
        let (w0, h0) = (self.info.width, self.info.height);
        if (w0, h0) != (w as usize, h as usize) {
            return Err(Error::mismatch(
                "frame size mismatch",
                format!(
                    "{} is {w0}x{h0} but {} is {w}x{h} (every frame must have the first frame's size)",
                    self.size_from.display(),
                    path.display()
                ),
            ));
        }
        for c in &d.converted {
            if self.warnings && !self.warned.contains(c) {
                eprintln!("warning: {}: {c}", path.display());
                self.warned.push(c);
            }
        }
        let pts = Rational::from_int(i as u64)
            .checked_div(self.info.rate)
            .ok_or_else(|| Error::Overflow("presentation time"))?;
        let mut f = match d.rgb16 {
            // 16-bit files stay 16-bit through the f32 working form.
            Some(deep) => Frame::new16(i as u64, pts, deep),
            None => Frame::new(i as u64, pts, d.rgb),
        };
        f.alpha = d.alpha.map(Arc::new);
        f.alpha16 = d.alpha16.map(Arc::new);
        Ok(f)
    }
}

impl ImageSequence {
    /// Frame `i`: the one read ahead, or read now.
    fn read_or_ahead(&mut self, i: usize) -> Result<Frame> {
        match self.ahead.take() {
            Some((j, f)) if j == i => Ok(f),
            other => {
                self.ahead = other;
                self.read(i)
            }
        }
    }

    /// Under `keep_going`, what stands in for the damaged frame `i`: the last good frame,
    /// else the next one that decodes (read ahead and kept).
    fn stand_in(&mut self, i: usize) -> Option<Frame> {
        if let Some(f) = &self.last_good {
            return Some(f.clone());
        }
        if let Some((_, f)) = &self.ahead {
            return Some(f.clone());
        }
        for j in i + 1..self.files.len() {
            if let Ok(f) = self.read(j) {
                self.ahead = Some((j, f.clone()));
                return Some(f);
            }
        }
        None
    }
}

impl Iterator for ImageSequence {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        if self.failed || self.next >= self.files.len() {
            return None;
        }
        let i = self.next;
        self.next += 1;
        match self.read_or_ahead(i) {
            Ok(f) => {
                if self.keep_going {
                    self.last_good = Some(f.clone());
                }
                Some(Ok(f))
            }
            Err(e) if self.keep_going => match self.stand_in(i) {
                Some(mut held) => {
                    held.index = i as u64;
                    held.pts = match Rational::from_int(i as u64).checked_div(self.info.rate) {
                        Some(p) => p,
                        None => return Some(Err(Error::Overflow("presentation time"))),
                    };
                    self.damaged.add();
                    if self.warnings {
                        eprintln!(
                            "warning: frame {i}: {e}: held (a neighbouring frame repeated, --keep-going)"
                        );
                    }
                    Some(Ok(held))
                }
                None => {
                    self.failed = true;
                    Some(Err(e))
                }
            },
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

impl Source for ImageSequence {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}

/// A folder of PNG files `000001.png`, `000002.png`, ... as a [`Sink`], written into a
/// temporary sibling folder and moved into place by [`Sink::finish`] (see [`FolderMode`]).
pub struct PngSequence {
    temp: TempDir,
    mode: FolderMode,
    size: (usize, usize),
    written: u64,
}

impl PngSequence {
    /// A sink writing a new folder `dir` ([`FolderMode::New`]: refused when `dir` holds
    /// files).
    pub fn create(dir: &Path, width: usize, height: usize) -> Result<Self> {
        Self::create_with(dir, width, height, FolderMode::New)
    }

    /// A sink writing `dir` in `mode`. Nothing appears under `dir` before
    /// [`Sink::finish`]; the temporary folder is made with the first frame.
    pub fn create_with(dir: &Path, width: usize, height: usize, mode: FolderMode) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            return Err(Error::bad_option(
                dir.display().to_string(),
                "exists and is not a folder (PNG output needs a folder)",
            ));
        }
        if mode == FolderMode::New && dir.is_dir() && !super::dir_is_empty(dir)? {
            return Err(super::not_empty(dir));
        }
        Ok(PngSequence {
            temp: TempDir::for_dest(dir)?,
            mode,
            size: (width, height),
            written: 0,
        })
    }

    /// The final path of output frame `n` (0-based output index; a whole run writes 0, 1,
    /// 2, ...).
    pub fn frame_path(&self, n: u64) -> PathBuf {
        self.temp.dest().join(frame_name(n))
    }
}

fn frame_name(n: u64) -> String {
    format!("{:06}.png", n + 1)
}

impl Sink for PngSequence {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        super::check_output_size("PNG output", frame, self.size)?;
        self.temp.create()?;
        // Named by the output index, so the segments of one run fill one folder.
        let path = self.temp.path().join(frame_name(frame.index));
        match (&frame.rgb16, &frame.alpha, &frame.alpha16) {
            // RGBA frames come out as RGBA PNG (16-bit when the colour or the alpha is).
            (Some(deep), _, Some(a16)) => write_png_any(&path, &rgba16_of(deep, a16))?,
            (Some(deep), Some(a8), None) => {
                let a16 = crate::frame::Gray16Image::from_fn(a8.width(), a8.height(), |x, y| {
                    image::Luma([a8.get_pixel(x, y)[0] as u16 * 257])
                });
                write_png_any(&path, &rgba16_of(deep, &a16))?
            }
            (None, Some(a8), _) => write_png_any(&path, &rgba8_of(&frame.rgb, a8))?,
            (Some(deep), None, None) => write_png16(&path, deep)?,
            (None, None, _) => write_png(&path, &frame.rgb)?,
        }
        self.written += 1;
        Ok(())
    }

    fn finish(self: Box<Self>) -> Result<u64> {
        let written = self.written;
        match self.mode {
            FolderMode::Merge => self.temp.commit_merge()?,
            FolderMode::New => self.temp.commit_new(false)?,
            FolderMode::Overwrite => self.temp.commit_new(true)?,
        }
        Ok(written)
    }
}
