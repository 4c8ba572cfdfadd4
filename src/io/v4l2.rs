//! V4L2 capture: device listing, pixel-format decoding, and opening a capture device.
//!
//! Takes a device path (`/dev/videoN`) and capture options (size, FourCC); gives device names
//! (from sysfs, for `brushflow devices`) and RGB frames decoded from the four formats cameras
//! deliver: YUYV (packed 4:2:2), NV12 (planar Y + interleaved CbCr 4:2:0), RGB24 (`RGB3`) and
//! MJPEG (`MJPG`, decoded by the image crate's JPEG decoder). YUV is BT.601 limited range (the
//! V4L2 default colorspace of these formats, SMPTE 170M): R = 1.164 (Y - 16) + 1.596 (V - 128),
//! G = 1.164 (Y - 16) - 0.392 (U - 128) - 0.813 (V - 128), B = 1.164 (Y - 16) + 2.017 (U - 128).
//! A missing device is an [`Error::Io`] naming the path. Capture ([`open_capture`]) uses the
//! `v4l` crate's mmap streaming on a dedicated thread; when the pipeline falls behind, the
//! oldest waiting frame is dropped so live output follows the newest picture. No paper
//! equation lives here.

use std::path::{Path, PathBuf};

use image::RgbImage;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use super::{Source, StreamInfo};
use crate::frame::{Frame, Rational};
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
            other => Err(Error::UnknownName {
                what: "V4L2 pixel format",
                name: other.to_string(),
                expected: "YUYV, NV12, RGB3 or MJPG".into(),
            }),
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
        return Err(Error::frame_size(what, w, h, "is empty"));
    }
    if got < want {
        return Err(Error::format(
            what,
            format!("frame of {w}x{h} needs {want} bytes, the buffer has {got}"),
        ));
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
        .ok_or_else(|| Error::format("RGB24", "buffer does not match the frame size"))
}

/// Decodes one MJPEG buffer (a JPEG image); its size must be `width` x `height` when given.
pub fn mjpeg_to_rgb(data: &[u8], size: Option<(usize, usize)>) -> Result<RgbImage> {
    let bad = |e| Error::format("MJPEG frame", format!("not a decodable JPEG ({e})"));
    let reader =
        || image::ImageReader::with_format(std::io::Cursor::new(data), image::ImageFormat::Jpeg);
    // The size its header claims is checked before the pixels are allocated.
    let (w, h) = reader().into_dimensions().map_err(bad)?;
    crate::io::Limits::default().check("MJPEG frame", w as usize, h as usize)?;
    if let Some((ew, eh)) = size {
        if (w as usize, h as usize) != (ew, eh) {
            return Err(Error::mismatch(
                "MJPEG frame",
                format!("{w}x{h}, the stream is {ew}x{eh}"),
            ));
        }
    }
    let img = reader().decode().map_err(bad)?.to_rgb8();
    if let Some((w, h)) = size {
        if (img.width() as usize, img.height() as usize) != (w, h) {
            return Err(Error::mismatch(
                "MJPEG frame",
                format!("{}x{}, the stream is {w}x{h}", img.width(), img.height()),
            ));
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
                    Error::bad_option(format!("--size `{s}`"), "expected WxH, e.g. 640x480")
                })?;
                let p = |v: &str| -> Result<usize> {
                    v.trim()
                        .parse::<usize>()
                        .ok()
                        .filter(|&n| n > 0 && n <= 16384)
                        .ok_or_else(|| {
                            Error::bad_option(
                                format!("--size `{s}`"),
                                "expected WxH with sides 1..16384",
                            )
                        })
                };
                Ok((p(w)?, p(h)?))
            })
            .transpose()?;
        let format = format.map(PixelFormat::from_fourcc).transpose()?;
        Ok(CaptureOptions { size, format })
    }
}

/// The FourCC bytes of a pixel format, as V4L2 names it.
pub fn fourcc_bytes(format: PixelFormat) -> [u8; 4] {
    match format {
        PixelFormat::Yuyv => *b"YUYV",
        PixelFormat::Nv12 => *b"NV12",
        PixelFormat::Rgb24 => *b"RGB3",
        PixelFormat::Mjpeg => *b"MJPG",
    }
}

/// Copies a strided frame (rows `stride` bytes apart, `stride >= row`) into a tight buffer of
/// `row`-byte rows, as the decoders above expect. Planar NV12 has `height` luma rows followed
/// by `ceil(height / 2)` chroma rows of the same stride.
pub fn unstride(
    format: PixelFormat,
    data: &[u8],
    width: usize,
    height: usize,
    stride: usize,
) -> Result<Vec<u8>> {
    let (row, rows) = match format {
        PixelFormat::Yuyv => (width.div_ceil(2) * 4, height),
        PixelFormat::Rgb24 => (width * 3, height),
        PixelFormat::Nv12 => (width, height + height.div_ceil(2)),
        PixelFormat::Mjpeg => return Ok(data.to_vec()),
    };
    let (row, stride) = match format {
        // NV12 chroma rows are `2 * ceil(w / 2)` bytes; with odd widths that is one more than
        // the luma row, so copy the wider of the two.
        PixelFormat::Nv12 => (row.max(2 * width.div_ceil(2)), stride.max(row)),
        _ => (row, stride.max(row)),
    };
    let need = stride * (rows - 1) + row;
    if rows == 0 || data.len() < need {
        return Err(Error::format(
            "V4L2 frame",
            format!(
                "{width}x{height} with stride {stride} needs {need} bytes, the buffer has {}",
                data.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(row * rows);
    for r in 0..rows {
        out.extend_from_slice(&data[r * stride..r * stride + row]);
    }
    if format == PixelFormat::Nv12 && row != width {
        // Re-pack: luma rows are `width` wide, chroma rows `2 * ceil(w / 2)`.
        let cw = 2 * width.div_ceil(2);
        let mut packed = Vec::with_capacity(width * height + cw * height.div_ceil(2));
        for r in 0..rows {
            let take = if r < height { width } else { cw };
            packed.extend_from_slice(&out[r * row..r * row + take]);
        }
        return Ok(packed);
    }
    Ok(out)
}

/// What the capture thread hands the pipeline.
type Captured = Result<(image::RgbImage, Rational)>;

/// A V4L2 capture device as a [`Source`]: a named thread owns the device and its mmap buffer
/// queue, decodes each dequeued buffer to RGB and hands it over a small channel. When the
/// pipeline falls behind, the capture thread drops the OLDEST waiting frame, so live output
/// always works on the newest picture (the count of dropped frames is logged at the end).
pub struct V4l2Source {
    info: StreamInfo,
    rx: crossbeam_channel::Receiver<Captured>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
    next_index: u64,
}

impl Iterator for V4l2Source {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        let item = self.rx.recv().ok()?;
        Some(item.map(|(rgb, pts)| {
            let f = Frame::new(self.next_index, pts, rgb);
            self.next_index += 1;
            f
        }))
    }
}

impl Source for V4l2Source {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Unblock a capture thread waiting on a full channel.
        while self.rx.try_recv().is_ok() {}
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let d = self.dropped.load(Ordering::SeqCst);
        if d > 0 {
            eprintln!(
                "brushflow: {}: dropped {d} captured frame(s) the pipeline could not keep up with",
                self.info.name
            );
        }
    }
}

/// Opens a V4L2 capture device as a [`Source`] (mmap streaming, 4 buffers). A missing device is
/// an [`Error::Io`] naming the path (with the devices that do exist); a device that is present
/// but cannot be opened (busy, no permission) is the open error naming it; a device that is not
/// a capture device, or whose format is none of YUYV, NV12, RGB3, MJPG (after asking for the
/// requested one), is an [`Error::Device`] naming the device and what it offers.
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
    start_capture(path, opts)
}

fn v4l_err(path: &Path, what: &str, e: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(e.kind(), format!("V4L2 {what}: {e}")),
    }
}

fn start_capture(path: &Path, opts: &CaptureOptions) -> Result<Box<dyn Source>> {
    use v4l::video::Capture;
    let dev = v4l::Device::with_path(path).map_err(|e| v4l_err(path, "open", e))?;
    let caps = dev
        .query_caps()
        .map_err(|e| v4l_err(path, "query capabilities", e))?;
    if !caps
        .capabilities
        .contains(v4l::capability::Flags::VIDEO_CAPTURE)
    {
        return Err(Error::device(
            path.display().to_string(),
            format!(
                "`{}` ({}) is not a single-planar video capture device",
                caps.card, caps.driver
            ),
        ));
    }
    let mut fmt = dev.format().map_err(|e| v4l_err(path, "get format", e))?;
    if opts.size.is_some() || opts.format.is_some() {
        if let Some((w, h)) = opts.size {
            fmt.width = w as u32;
            fmt.height = h as u32;
        }
        if let Some(f) = opts.format {
            fmt.fourcc = v4l::FourCC::new(&fourcc_bytes(f));
        }
        fmt = dev
            .set_format(&fmt)
            .map_err(|e| v4l_err(path, "set format", e))?;
    }
    let fourcc = fmt.fourcc.str().unwrap_or("????").to_string();
    let format = PixelFormat::from_fourcc(&fourcc).map_err(|_| {
        let offered = dev
            .enum_formats()
            .map(|v| {
                v.iter()
                    .map(|d| d.fourcc.str().unwrap_or("????").to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default();
        Error::device(
            path.display().to_string(),
            format!(
                "the device delivers `{fourcc}`, brushflow decodes YUYV, NV12, RGB3 and MJPG \
             (the device offers: {offered}); pick one with --format"
            ),
        )
    })?;
    if let Some(f) = opts.format {
        if f != format {
            return Err(Error::device(
                path.display().to_string(),
                format!("asked for {f:?}, the device gave `{fourcc}`"),
            ));
        }
    }
    let (width, height) = (fmt.width as usize, fmt.height as usize);
    if width == 0 || height == 0 {
        return Err(Error::device(
            path.display().to_string(),
            format!("the device reports an empty frame size {width}x{height}"),
        ));
    }
    crate::io::Limits::default().check(&path.display().to_string(), width, height)?;
    let stride = fmt.stride as usize;
    let rate = dev
        .params()
        .ok()
        .and_then(|p| Rational::new(p.interval.denominator as u64, p.interval.numerator as u64))
        .filter(|r| !r.is_zero())
        .unwrap_or_else(|| Rational::from_int(30));
    let name = format!("{} ({})", path.display(), caps.card);
    let info = StreamInfo {
        width,
        height,
        rate,
        aspect: None,
        yuv: None,
        frames: None,
        name: name.clone(),
    };

    let (tx, rx) = crossbeam_channel::bounded::<Captured>(2);
    let stop = Arc::new(AtomicBool::new(false));
    let dropped = Arc::new(AtomicU64::new(0));
    let (stop2, dropped2, rx2) = (stop.clone(), dropped.clone(), rx.clone());
    let dev_path = path.to_path_buf();
    // The mmap stream borrows the device: both live on the capture thread. Its setup result
    // comes back over a oneshot channel so that open errors surface here, not as frame errors.
    let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Result<()>>(1);
    let thread = std::thread::Builder::new()
        .name("capture".into())
        .spawn(move || {
            use v4l::io::traits::CaptureStream;
            let mut stream =
                match v4l::io::mmap::Stream::with_buffers(&dev, v4l::buffer::Type::VideoCapture, 4)
                {
                    Ok(s) => s,
                    Err(e) => {
                        let _ = ready_tx.send(Err(v4l_err(&dev_path, "request mmap buffers", e)));
                        return;
                    }
                };
            stream.set_timeout(std::time::Duration::from_millis(500));
            let _ = ready_tx.send(Ok(()));
            let mut t0: Option<u64> = None;
            while !stop2.load(Ordering::SeqCst) {
                let item: Captured = match stream.next() {
                    Ok((buf, meta)) => {
                        let used = (meta.bytesused as usize).min(buf.len());
                        let us = meta.timestamp.sec.max(0) as u64 * 1_000_000
                            + meta.timestamp.usec.max(0) as u64;
                        let first = *t0.get_or_insert(us);
                        let pts = Rational::new(us.saturating_sub(first), 1_000_000)
                            .unwrap_or_else(|| Rational::from_int(0));
                        unstride(format, &buf[..used], width, height, stride)
                            .and_then(|tight| decode(format, &tight, width, height))
                            .map(|rgb| (rgb, pts))
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                    Err(e) => Err(v4l_err(&dev_path, "dequeue buffer", e)),
                };
                let fatal = item.is_err();
                // Newest frame wins: make room by dropping the oldest waiting one.
                let mut item = item;
                loop {
                    match tx.try_send(item) {
                        Ok(()) => break,
                        Err(crossbeam_channel::TrySendError::Full(back)) => {
                            if rx2.try_recv().is_ok() {
                                dropped2.fetch_add(1, Ordering::SeqCst);
                            }
                            item = back;
                            if stop2.load(Ordering::SeqCst) {
                                return;
                            }
                        }
                        Err(crossbeam_channel::TrySendError::Disconnected(_)) => return,
                    }
                }
                if fatal {
                    return;
                }
            }
        })
        .map_err(|e| Error::io(path, e))?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = thread.join();
            return Err(e);
        }
        Err(_) => {
            let _ = thread.join();
            return Err(Error::device(
                path.display().to_string(),
                "the capture thread ended during setup",
            ));
        }
    }
    eprintln!(
        "brushflow: capturing {name}: {width}x{height} {fourcc} at {:.3} fps",
        rate.to_f64()
    );
    Ok(Box::new(V4l2Source {
        info,
        rx,
        stop,
        dropped,
        thread: Some(thread),
        next_index: 0,
    }))
}
