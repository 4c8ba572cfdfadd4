//! V4L2 capture: device listing, pixel-format decoding, and opening a capture device.
//!
//! Takes a device path (`/dev/videoN`) and capture options (size, FourCC); gives device names
//! (from sysfs, for `brushflow devices`) and RGB frames decoded from the four formats cameras
//! deliver: YUYV (packed 4:2:2), NV12 (planar Y + interleaved CbCr 4:2:0), RGB24 (`RGB3`) and
//! MJPEG (`MJPG`, decoded by the image crate's JPEG decoder). YUV is BT.601 limited range (the
//! V4L2 default colorspace of these formats, SMPTE 170M): R = 1.164 (Y - 16) + 1.596 (V - 128),
//! G = 1.164 (Y - 16) - 0.392 (U - 128) - 0.813 (V - 128), B = 1.164 (Y - 16) + 2.017 (U - 128).
//! A missing device is an [`Error::Io`] naming the path. Streaming capture itself needs the
//! kernel's V4L2 ioctls, which this build does not bind (see [`open_capture`]). No paper
//! equation lives here.

use std::path::{Path, PathBuf};

use image::RgbImage;

use super::Source;
use crate::{Error, Result};

/// A V4L2 device found on this machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Device {
    /// `/dev/videoN`.
    pub path: PathBuf,
    /// The driver's card name (sysfs `name`), or "" when unreadable.
    pub name: String,
}

/// The V4L2 devices (`/dev/video*`), sorted by number; empty when there are none.
pub fn list_devices() -> Result<Vec<Device>> {
    let dir = Path::new("/dev");
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(dir, e)),
    };
    let mut devs: Vec<(u32, Device)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n: u32 = name.strip_prefix("video")?.parse().ok()?;
            let card = std::fs::read_to_string(format!("/sys/class/video4linux/{name}/name"))
                .map(|s| s.trim().to_string())
                .unwrap_or_default();
            Some((
                n,
                Device {
                    path: e.path(),
                    name: card,
                },
            ))
        })
        .collect();
    devs.sort_by_key(|(n, _)| *n);
    Ok(devs.into_iter().map(|(_, d)| d).collect())
}

/// True for paths naming a V4L2 device node (`/dev/video*`).
pub fn is_device_path(p: &Path) -> bool {
    p.to_str().is_some_and(|s| s.starts_with("/dev/video"))
}

/// The capture pixel formats decoded here.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// Packed 4:2:2, Y0 U Y1 V.
    Yuyv,
    /// Y plane then interleaved Cb Cr at half width and height.
    Nv12,
    /// Packed R G B bytes (`RGB3`).
    Rgb24,
    /// Motion JPEG: every buffer is a JPEG image.
    Mjpeg,
}

impl PixelFormat {
    /// The format of a FourCC (`YUYV`, `NV12`, `RGB3`, `MJPG`; case-insensitive).
    pub fn from_fourcc(s: &str) -> Result<PixelFormat> {
        match s.to_ascii_uppercase().as_str() {
            "YUYV" | "YUY2" => Ok(PixelFormat::Yuyv),
            "NV12" => Ok(PixelFormat::Nv12),
            "RGB3" | "RGB24" => Ok(PixelFormat::Rgb24),
            "MJPG" | "MJPEG" => Ok(PixelFormat::Mjpeg),
            other => Err(Error::invalid(format!(
                "unsupported V4L2 pixel format `{other}` (expected YUYV, NV12, RGB3 or MJPG)"
            ))),
        }
    }

    /// Bytes of one uncompressed frame (None for MJPEG, whose size varies).
    pub fn frame_bytes(self, width: usize, height: usize) -> Option<usize> {
        match self {
            PixelFormat::Yuyv => Some(width.div_ceil(2) * 4 * height),
            PixelFormat::Nv12 => Some(width * height + 2 * width.div_ceil(2) * height.div_ceil(2)),
            PixelFormat::Rgb24 => Some(width * height * 3),
            PixelFormat::Mjpeg => None,
        }
    }
}

#[inline]
fn clamp8(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// BT.601 limited-range YCbCr to RGB (the formula in the module docs).
#[inline]
pub fn ycbcr_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let (y, u, v) = (
        1.164 * (y as f32 - 16.0),
        u as f32 - 128.0,
        v as f32 - 128.0,
    );
    [
        clamp8(y + 1.596 * v),
        clamp8(y - 0.392 * u - 0.813 * v),
        clamp8(y + 2.017 * u),
    ]
}

fn check_len(what: &str, got: usize, want: usize, w: usize, h: usize) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(Error::invalid(format!(
            "{what}: frame size {w}x{h} is empty"
        )));
    }
    if got < want {
        return Err(Error::invalid(format!(
            "{what} frame of {w}x{h} needs {want} bytes, the buffer has {got}"
        )));
    }
    Ok(())
}

/// Decodes a YUYV buffer of `width` x `height` (rows of `width.div_ceil(2) * 4` bytes).
pub fn yuyv_to_rgb(data: &[u8], width: usize, height: usize) -> Result<RgbImage> {
    let stride = width.div_ceil(2) * 4;
    check_len("YUYV", data.len(), stride * height, width, height)?;
    let mut out = RgbImage::new(width as u32, height as u32);
    for y in 0..height {
        let row = &data[y * stride..(y + 1) * stride];
        for x in 0..width {
            let m = &row[(x / 2) * 4..(x / 2) * 4 + 4];
            let luma = if x % 2 == 0 { m[0] } else { m[2] };
            out.put_pixel(
                x as u32,
                y as u32,
                image::Rgb(ycbcr_to_rgb(luma, m[1], m[3])),
            );
        }
    }
    Ok(out)
}

/// Decodes an NV12 buffer of `width` x `height`.
pub fn nv12_to_rgb(data: &[u8], width: usize, height: usize) -> Result<RgbImage> {
    let want = PixelFormat::Nv12.frame_bytes(width, height).unwrap_or(0);
    check_len("NV12", data.len(), want, width, height)?;
    let (luma, chroma) = data.split_at(width * height);
    let cstride = 2 * width.div_ceil(2);
    let mut out = RgbImage::new(width as u32, height as u32);
    for y in 0..height {
        for x in 0..width {
            let c = (y / 2) * cstride + (x / 2) * 2;
            let px = ycbcr_to_rgb(luma[y * width + x], chroma[c], chroma[c + 1]);
            out.put_pixel(x as u32, y as u32, image::Rgb(px));
        }
    }
    Ok(out)
}

/// Copies an RGB24 buffer of `width` x `height`.
pub fn rgb24_to_rgb(data: &[u8], width: usize, height: usize) -> Result<RgbImage> {
    let want = width * height * 3;
    check_len("RGB24", data.len(), want, width, height)?;
    RgbImage::from_raw(width as u32, height as u32, data[..want].to_vec())
        .ok_or_else(|| Error::invalid("RGB24: buffer does not match the frame size"))
}

/// Decodes one MJPEG buffer (a JPEG image); its size must be `width` x `height` when given.
pub fn mjpeg_to_rgb(data: &[u8], size: Option<(usize, usize)>) -> Result<RgbImage> {
    let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
        .map_err(|e| Error::invalid(format!("MJPEG frame: not a decodable JPEG ({e})")))?
        .to_rgb8();
    if let Some((w, h)) = size {
        if (img.width() as usize, img.height() as usize) != (w, h) {
            return Err(Error::invalid(format!(
                "MJPEG frame is {}x{}, the stream is {w}x{h}",
                img.width(),
                img.height()
            )));
        }
    }
    Ok(img)
}

/// Decodes one capture buffer of `format`.
pub fn decode(format: PixelFormat, data: &[u8], width: usize, height: usize) -> Result<RgbImage> {
    match format {
        PixelFormat::Yuyv => yuyv_to_rgb(data, width, height),
        PixelFormat::Nv12 => nv12_to_rgb(data, width, height),
        PixelFormat::Rgb24 => rgb24_to_rgb(data, width, height),
        PixelFormat::Mjpeg => mjpeg_to_rgb(data, Some((width, height))),
    }
}

/// Capture settings of `brushflow live --input /dev/videoN`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CaptureOptions {
    /// Requested size (None: the device's current one).
    pub size: Option<(usize, usize)>,
    /// Requested pixel format (None: the device's current one).
    pub format: Option<PixelFormat>,
}

impl CaptureOptions {
    /// Parses `--size WxH` and `--format FOURCC`.
    pub fn parse(size: Option<&str>, format: Option<&str>) -> Result<CaptureOptions> {
        let size = size
            .map(|s| {
                let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| {
                    Error::invalid(format!("--size `{s}`: expected WxH, e.g. 640x480"))
                })?;
                let p = |v: &str| -> Result<usize> {
                    v.trim()
                        .parse::<usize>()
                        .ok()
                        .filter(|&n| n > 0 && n <= 16384)
                        .ok_or_else(|| {
                            Error::invalid(format!(
                                "--size `{s}`: expected WxH with sides 1..16384"
                            ))
                        })
                };
                Ok((p(w)?, p(h)?))
            })
            .transpose()?;
        let format = format.map(PixelFormat::from_fourcc).transpose()?;
        Ok(CaptureOptions { size, format })
    }
}

/// Opens a V4L2 capture device as a [`Source`]. A missing device is an [`Error::Io`] naming
/// it (with the devices that do exist); a device that is present but cannot be opened (busy,
/// no permission) is the open error naming it. This build has no V4L2 streaming ioctl binding,
/// so a present device gives an error saying so.
pub fn open_capture(path: &Path, opts: &CaptureOptions) -> Result<Box<dyn Source>> {
    let _ = opts;
    if let Err(e) = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
    {
        let others = list_devices()
            .unwrap_or_default()
            .into_iter()
            .map(|d| d.path.display().to_string())
            .collect::<Vec<_>>();
        let hint = if others.is_empty() {
            "no V4L2 devices exist on this machine (`brushflow devices`)".to_string()
        } else {
            format!("devices present: {}", others.join(", "))
        };
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(e.kind(), format!("cannot open V4L2 device: {e}; {hint}")),
        });
    }
    Err(Error::invalid(format!(
        "{}: V4L2 streaming capture is not built into this brushflow (no device binding); \
         pipe the camera in instead, e.g. `ffmpeg -f v4l2 -i {} -f yuv4mpegpipe - | brushflow live --input -`",
        path.display(),
        path.display()
    )))
}
