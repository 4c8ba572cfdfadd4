//! Containers (mp4, mkv, webm, avi, gif, mov, ...) through `ffmpeg` child processes.
//!
//! Takes a video path and gives RGB [`Frame`]s: `ffprobe` reads the first video stream's size,
//! frame rate, pixel format and colour tags, `ffmpeg` decodes it to raw `rgb24` (`rgba` with
//! alpha; `rgb48le` / `rgba64le` for pixel formats above 8 bits, which become 16-bit frames) over
//! a pipe (ffmpeg does the YUV -> RGB conversion with the stream's own colour tags). The sink
//! pipes raw `rgb24` (`rgb48le` at `--depth` above 8, encoded as `yuv420p10le` for mkv / mp4 /
//! mov, 10 or 12 bits for webm) into an `ffmpeg` encoder, converting RGB -> YUV with the matrix
//! and range it tags the output with, and writes `.<name>.partial.<ext>` (the extension picks
//! the container), renamed when ffmpeg has finished cleanly. Children run in their own process group, so a terminal's Ctrl-C
//! reaches only brushflow, which then finishes the output itself. Errors carry the tail of
//! ffmpeg's stderr. No paper equation lives here.

use std::io::{Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use super::{Sink, SinkOptions, Source, SourceOptions, StreamInfo, TempFile};
use crate::frame::{Frame, Rational};
use crate::{Error, Result};

/// How many bytes of a child's stderr are kept for error messages.
const STDERR_TAIL: usize = 2000;

fn not_found(program: &Path, path: &Path) -> Error {
    Error::tool(path.display().to_string(), format!(
        "reading or writing this format needs ffmpeg, but `{}` was not found on PATH; install ffmpeg (Debian/Ubuntu: apt-get install ffmpeg) or use a y4m file or an image folder",
        program.display()
    ))
}

/// `ffprobe` beside the given `ffmpeg` program.
fn ffprobe_for(ffmpeg: &Path) -> PathBuf {
    match ffmpeg.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.join("ffprobe"),
        _ => PathBuf::from("ffprobe"),
    }
}

fn spawn(cmd: &mut Command, program: &Path, path: &Path) -> Result<Child> {
    cmd.process_group(0).spawn().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            not_found(program, path)
        } else {
            Error::io(program, e)
        }
    })
}

/// Collects the last [`STDERR_TAIL`] bytes of a child's stderr on a thread, and its lines as
/// they come (at most [`STDERR_LINES`] waiting to be taken).
struct StderrTail {
    buf: Arc<Mutex<Vec<u8>>>,
    lines: Arc<Mutex<Vec<String>>>,
    thread: Option<JoinHandle<()>>,
}

/// Lines of a child's stderr kept until [`StderrTail::take_lines`] takes them.
const STDERR_LINES: usize = 64;

impl StderrTail {
    fn new(child: &mut Child) -> StderrTail {
        let buf = Arc::new(Mutex::new(Vec::new()));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let mut err = child.stderr.take();
        let (b, l) = (buf.clone(), lines.clone());
        let thread = std::thread::Builder::new()
            .name("ffmpeg-stderr".into())
            .spawn(move || {
                let Some(e) = err.as_mut() else {
                    return;
                };
                let mut chunk = [0u8; 4096];
                let mut line = Vec::new();
                while let Ok(n) = e.read(&mut chunk) {
                    if n == 0 {
                        break;
                    }
                    let mut v = b.lock().unwrap_or_else(|p| p.into_inner());
                    v.extend_from_slice(&chunk[..n]);
                    if v.len() > 4 * STDERR_TAIL {
                        let cut = v.len() - STDERR_TAIL;
                        v.drain(..cut);
                    }
                    drop(v);
                    for &c in &chunk[..n] {
                        if c == b'\n' || c == b'\r' {
                            push_line(&l, &mut line);
                        } else if line.len() < 1000 {
                            line.push(c);
                        }
                    }
                }
                push_line(&l, &mut line);
            })
            .ok();
        StderrTail { buf, lines, thread }
    }

    fn text(&mut self) -> String {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let v = self.buf.lock().unwrap_or_else(|p| p.into_inner());
        let start = v.len().saturating_sub(STDERR_TAIL);
        String::from_utf8_lossy(&v[start..]).trim().to_string()
    }

    /// The lines printed since the last call (all of them once `wait_end`: after the child
    /// has exited, the reading thread is joined first).
    fn take_lines(&mut self, wait_end: bool) -> Vec<String> {
        if wait_end {
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
        std::mem::take(&mut *self.lines.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

fn push_line(lines: &Mutex<Vec<String>>, line: &mut Vec<u8>) {
    let text = String::from_utf8_lossy(line).trim().to_string();
    line.clear();
    if text.is_empty() {
        return;
    }
    let mut l = lines.lock().unwrap_or_else(|p| p.into_inner());
    if l.len() < STDERR_LINES {
        l.push(text);
    }
}

/// ffmpeg or ffprobe `doing` something to `what` (a file) ended with `status`.
fn failed(
    what: impl Into<String>,
    doing: &str,
    status: Option<std::process::ExitStatus>,
    tail: String,
) -> Error {
    let status = status.map(|s| s.to_string()).unwrap_or_default();
    Error::tool(
        what,
        format!(
            "{doing} failed ({status}); ffmpeg said: {}",
            if tail.is_empty() { "(nothing)" } else { &tail }
        ),
    )
}

/// The colour tags of `path`'s first video stream (`colorspace`, `color_range`,
/// `color_primaries`, `color_trc`) as ffmpeg output options; unknown or unset tags are left
/// out. Empty when ffprobe fails.
pub fn probe_colour(path: &Path, ffmpeg: &Path) -> Vec<(String, String)> {
    let program = ffprobe_for(ffmpeg);
    let Ok(out) = Command::new(&program)
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args([
            "stream=color_space,color_range,color_primaries,color_transfer",
            "-of",
            "default=noprint_wrappers=1",
        ])
        .arg(path)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
    else {
        return Vec::new();
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let mut tags = Vec::new();
    for line in text.lines() {
        let Some((k, v)) = line.trim().split_once('=') else {
            continue;
        };
        if v.is_empty() || v == "unknown" || v == "unspecified" {
            continue;
        }
        let opt = match k {
            "color_space" => "colorspace",
            "color_range" => "color_range",
            "color_primaries" => "color_primaries",
            "color_transfer" => "color_trc",
            _ => continue,
        };
        tags.push((opt.to_string(), v.to_string()));
    }
    tags
}

/// Bits per sample of an ffmpeg pixel format, from its name (`yuv420p10le` 10, `p010le` 10,
/// `rgb48le` 16, `gray12le` 12, `yuv420p`, `nv12`, `rgb24` 8); 8 when the name says nothing
/// else.
pub fn pix_fmt_depth(pix_fmt: &str) -> u8 {
    let name = pix_fmt.trim().to_ascii_lowercase();
    if ["rgb48", "bgr48", "rgba64", "bgra64"]
        .iter()
        .any(|p| name.starts_with(p))
    {
        return 16;
    }
    let base = name
        .strip_suffix("le")
        .or_else(|| name.strip_suffix("be"))
        .unwrap_or(&name);
    // Semi-planar formats: nv12 / nv16 / nv21 / nv24 are 8-bit, p010 / p016 / p210 name depth.
    if base.starts_with("nv") {
        return if base == "nv20" { 10 } else { 8 };
    }
    if let Some(d) = base.strip_prefix('p').filter(|d| d.len() == 3) {
        return match &d[1..] {
            "10" => 10,
            "12" => 12,
            "16" => 16,
            _ => 8,
        };
    }
    let digits: String = base
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    match digits.parse::<u8>() {
        Ok(d @ (9 | 10 | 12 | 14 | 16)) => d,
        _ => 8,
    }
}

/// The y4m matrix and range of container colour tags ([`probe_colour`]'s options): BT.709 for
/// `colorspace bt709`, else BT.601; full range for `color_range pc`, else limited.
pub fn y4m_colour(tags: &[(String, String)]) -> (crate::frame::Matrix, crate::frame::Range) {
    use crate::frame::{Matrix, Range};
    let get = |k: &str| {
        tags.iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.as_str())
    };
    let matrix = match get("colorspace") {
        Some("bt709") => Matrix::Bt709,
        _ => Matrix::Bt601,
    };
    let range = match get("color_range") {
        Some("pc") | Some("jpeg") => Range::Full,
        _ => Range::Limited,
    };
    (matrix, range)
}

/// Stream facts from ffprobe.
struct Probe {
    width: usize,
    height: usize,
    rate: Rational,
    aspect: Option<(u64, u64)>,
    frames: Option<u64>,
    alpha: bool,
    /// Bits per sample of the stream's pixel format.
    depth: u8,
}

fn probe(path: &Path, opts: &SourceOptions) -> Result<Probe> {
    let program = ffprobe_for(&opts.ffmpeg);
    let mut cmd = Command::new(&program);
    cmd.args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg(
            "stream=width,height,r_frame_rate,avg_frame_rate,sample_aspect_ratio,nb_frames,pix_fmt",
        )
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = spawn(&mut cmd, &program, path)?;
    let out = child
        .wait_with_output()
        .map_err(|e| Error::io(&program, e))?;
    if !out.status.success() {
        return Err(failed(
            path.display().to_string(),
            "probing with ffprobe",
            Some(out.status),
            tail_of(&String::from_utf8_lossy(&out.stderr)),
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let get = |k: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix('=')))
            .map(str::trim)
    };
    let (Some(w), Some(h)) = (
        get("width").and_then(|v| v.parse::<usize>().ok()),
        get("height").and_then(|v| v.parse::<usize>().ok()),
    ) else {
        return Err(Error::format(
            path.display().to_string(),
            format!(
                "no video stream found (ffprobe said: {})",
                tail_of(&String::from_utf8_lossy(&out.stderr))
            ),
        ));
    };
    opts.limits.check(&path.display().to_string(), w, h)?;
    let rate = ["r_frame_rate", "avg_frame_rate"]
        .iter()
        .filter_map(|k| get(k).and_then(Rational::parse))
        .find(|r| !r.is_zero())
        .unwrap_or(Rational::from_int(25));
    let aspect = get("sample_aspect_ratio").and_then(|v| {
        let (a, b) = v.split_once(':')?;
        let (a, b) = (a.parse().ok()?, b.parse().ok()?);
        (a != 0 && b != 0).then_some((a, b))
    });
    let frames = get("nb_frames").and_then(|v| v.parse().ok());
    let pix = get("pix_fmt").unwrap_or("");
    let alpha = pix.starts_with("yuva")
        || pix.starts_with("rgba")
        || pix.starts_with("bgra")
        || pix.starts_with("argb")
        || pix.starts_with("abgr")
        || pix.starts_with("gbrap")
        || pix.starts_with("ya");
    Ok(Probe {
        width: w,
        height: h,
        rate,
        aspect,
        frames,
        alpha,
        depth: pix_fmt_depth(pix),
    })
}

fn tail_of(s: &str) -> String {
    let s = s.trim();
    let start = s.len().saturating_sub(STDERR_TAIL);
    let mut start = start;
    while !s.is_char_boundary(start) {
        start += 1;
    }
    s[start..].to_string()
}

/// A container decoded by an ffmpeg child process.
pub struct FfmpegSource {
    child: Child,
    stdout: ChildStdout,
    stderr: StderrTail,
    info: StreamInfo,
    alpha: bool,
    warn_alpha: bool,
    /// Bits per sample of the stream; above 8 frames are decoded as 16-bit RGB (`rgb48le`).
    depth: u8,
    next: u64,
    done: bool,
    path: PathBuf,
    /// Presentation times of a variable-frame-rate stream (from 0), in frame order; `None`
    /// for a constant rate (times are index / rate).
    times: Option<Vec<Rational>>,
    warn_decode: bool,
    keep_going: bool,
    damaged: super::Damaged,
}

/// The presentation times of the first video stream's packets, sorted and made relative to
/// the first (exact: integer pts times the stream's time base); `None` when the stream is at a
/// constant rate (`index / rate` then), when ffprobe gives nothing usable, or on overflow.
fn probe_times(path: &Path, opts: &SourceOptions, rate: Rational) -> Option<Vec<Rational>> {
    let program = ffprobe_for(&opts.ffmpeg);
    let out = Command::new(&program)
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args(["stream=time_base:packet=pts", "-of", "csv=p=0"])
        .arg(path)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    let text = String::from_utf8_lossy(&out.stdout);
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    // The stream line (time base) comes first or last depending on the ffprobe version.
    let mut tb = None;
    let mut pts: Vec<i64> = Vec::new();
    for l in lines.by_ref() {
        let l = l.trim_end_matches(',');
        if l.contains('/') {
            tb = Rational::parse(l);
        } else if let Ok(v) = l.parse::<i64>() {
            pts.push(v);
        }
    }
    let tb = tb?;
    pts.sort_unstable();
    let first = *pts.first()?;
    let times: Option<Vec<Rational>> = pts
        .iter()
        .map(|&p| Rational::from_int((p - first) as u64).checked_mul(tb))
        .collect();
    let times = times?;
    // Constant rate: every time is k / rate up to the rounding to one time-base tick (a 12 fps
    // clip in a 1/1000 time base says 0.083 for 1/12).
    let (step, tick) = (rate.recip()?.to_f64(), tb.to_f64());
    let constant = times
        .iter()
        .enumerate()
        .all(|(k, t)| (t.to_f64() - k as f64 * step).abs() <= tick * 1.001);
    (!constant && times.windows(2).all(|w| w[1] > w[0])).then_some(times)
}

impl FfmpegSource {
    /// Probes `path` and starts decoding its first video stream.
    pub fn open(path: &Path, opts: &SourceOptions) -> Result<Self> {
        let p = probe(path, opts)?;
        let mut cmd = Command::new(&opts.ffmpeg);
        cmd.args(["-nostdin", "-v", "error", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-vsync", "passthrough", "-f", "rawvideo"])
            .args(["-pix_fmt", raw_pix_fmt(p.alpha, p.depth > 8), "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = spawn(&mut cmd, &opts.ffmpeg, path)?;
        let stderr = StderrTail::new(&mut child);
        let stdout = child.stdout.take().expect("stdout was piped");
        Ok(FfmpegSource {
            child,
            stdout,
            stderr,
            info: StreamInfo {
                width: p.width,
                height: p.height,
                rate: p.rate,
                aspect: p.aspect,
                yuv: None,
                frames: p.frames,
                name: path.display().to_string(),
            },
            alpha: p.alpha,
            warn_alpha: opts.warnings,
            depth: p.depth,
            next: 0,
            done: false,
            path: path.to_path_buf(),
            times: probe_times(path, opts, p.rate),
            warn_decode: opts.warnings,
            keep_going: opts.keep_going,
            damaged: opts.damaged.clone(),
        })
    }

    /// What ffmpeg printed while decoding up to now (it runs at `-v error`, so every line is
    /// an error it met: a damaged packet, a broken container): an error naming the file and
    /// the frame being read, or under `--keep-going` one warning per frame, counted.
    /// `at_end`: the stream has ended (ffmpeg has exited).
    fn check_decoder_errors(&mut self, at_end: bool) -> Result<()> {
        let lines = self.stderr.take_lines(at_end);
        if lines.is_empty() {
            return Ok(());
        }
        // ffmpeg decodes a little ahead of the frames read from its pipe: the error belongs to
        // this frame or one of the next few.
        let at = if at_end {
            format!("after frame {} (the last)", self.next.saturating_sub(1))
        } else {
            format!("around frame {}", self.next.saturating_sub(1))
        };
        let said = lines.join(" | ");
        if self.keep_going {
            self.damaged.add();
            if self.warn_decode {
                eprintln!(
                    "warning: {}: {at} (0-based): ffmpeg reported a decoding error: {said}; going on with what ffmpeg decoded (a frame it could not decode at all is missing; --keep-going)",
                    self.path.display()
                );
            }
            return Ok(());
        }
        Err(Error::format(
            self.path.display().to_string(),
            format!(
                "{at} (0-based): ffmpeg reported a decoding error: {said} (the input is damaged; --keep-going goes on with a warning)"
            ),
        ))
    }

    fn read_frame(&mut self) -> Result<Option<Frame>> {
        let (w, h) = (self.info.width, self.info.height);
        let ch = if self.alpha { 4 } else { 3 };
        let bytes = if self.depth > 8 { 2 } else { 1 };
        let size = w * h * ch * bytes;
        let mut buf = Vec::with_capacity(size);
        (&mut self.stdout)
            .take(size as u64)
            .read_to_end(&mut buf)
            .map_err(|e| Error::io(&self.path, e))?;
        if buf.is_empty() {
            let status = self.child.wait().ok();
            if status.is_some_and(|s| s.success()) {
                self.check_decoder_errors(true)?;
                if self.next == 0 {
                    return Err(Error::format(
                        self.path.display().to_string(),
                        "holds no video frames (ffmpeg decoded none)",
                    ));
                }
                return Ok(None);
            }
            return Err(failed(
                self.path.display().to_string(),
                "decoding with ffmpeg",
                status,
                self.stderr.text(),
            ));
        }
        if buf.len() < size {
            let status = self.child.wait().ok();
            return Err(failed(
                self.path.display().to_string(),
                &format!(
                    "decoding frame {} with ffmpeg (got {} of {size} bytes)",
                    self.next,
                    buf.len()
                ),
                status,
                self.stderr.text(),
            ));
        }
        let index = self.next;
        // A variable-rate stream is timed by its own timestamps, a constant one by its rate
        // (also past the probed list, should ffmpeg deliver more frames than packets).
        let pts = match self.times.as_ref().and_then(|t| t.get(index as usize)) {
            Some(&t) => t,
            None => Rational::from_int(index)
                .checked_div(self.info.rate)
                .ok_or_else(|| Error::Overflow("presentation time"))?,
        };
        let frame = if self.depth > 8 {
            // 16-bit little-endian samples (rgb48le / rgba64le).
            let v: Vec<u16> = buf
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect();
            let img = if self.alpha {
                let rgba = image::ImageBuffer::<image::Rgba<u16>, Vec<u16>>::from_raw(
                    w as u32, h as u32, v,
                )
                .expect("size");
                image::DynamicImage::ImageRgba16(rgba)
            } else {
                let rgb = crate::frame::Rgb16Image::from_raw(w as u32, h as u32, v).expect("size");
                image::DynamicImage::ImageRgb16(rgb)
            };
            let d = super::images::to_rgb(img);
            let mut f = Frame::new16(index, pts, d.rgb16.expect("16-bit decode"));
            f.alpha = d.alpha.map(Arc::new);
            f.alpha16 = d.alpha16.map(Arc::new);
            f
        } else if self.alpha {
            let rgba = image::RgbaImage::from_raw(w as u32, h as u32, buf).expect("size");
            let d = super::images::to_rgb(image::DynamicImage::ImageRgba8(rgba));
            if d.alpha.is_some() && self.warn_alpha {
                // Said once, and only when some pixel is not opaque.
                eprintln!(
                    "warning: {}: alpha channel kept aside and interpolated with the colour (premultiplied)",
                    self.path.display()
                );
                self.warn_alpha = false;
            }
            let mut f = Frame::new(index, pts, d.rgb);
            f.alpha = d.alpha.map(Arc::new);
            f
        } else {
            Frame::new(
                index,
                pts,
                image::RgbImage::from_raw(w as u32, h as u32, buf).expect("size"),
            )
        };
        self.next += 1;
        self.check_decoder_errors(false)?;
        Ok(Some(frame))
    }
}

impl Iterator for FfmpegSource {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        if self.done {
            return None;
        }
        match self.read_frame() {
            Ok(Some(f)) => Some(Ok(f)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

impl Source for FfmpegSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn depth(&self) -> u8 {
        self.depth
    }
}

/// The raw pixel format frames travel in between ffmpeg and brushflow.
fn raw_pix_fmt(alpha: bool, deep: bool) -> &'static str {
    match (alpha, deep) {
        (false, false) => "rgb24",
        (true, false) => "rgba",
        (false, true) => "rgb48le",
        (true, true) => "rgba64le",
    }
}

/// The swscale `out_color_matrix` for an ffprobe `color_space` value (`None`: not one
/// swscale converts with, the default conversion stays).
fn swscale_matrix(space: &str) -> Option<&'static str> {
    Some(match space {
        "bt709" => "bt709",
        "smpte170m" => "smpte170m",
        "bt470bg" => "bt470",
        "bt2020nc" | "bt2020c" => "bt2020",
        "fcc" => "fcc",
        "smpte240m" => "smpte240m",
        _ => return None,
    })
}

/// The encoder pixel format of a container output at `depth` bits (`None`: the container
/// or its default encoder has no deeper format than 8 bits: gif, avi, ...).
fn deep_pix_fmt(ext: &str, depth: u8) -> Option<&'static str> {
    if depth <= 8 {
        return None;
    }
    match ext {
        // libx264 (mkv, mp4, mov) encodes 10 bits at most; libvpx-vp9 (webm) 10 and 12.
        "mkv" | "mp4" | "mov" | "m4v" => Some("yuv420p10le"),
        "webm" if depth >= 12 => Some("yuv420p12le"),
        "webm" => Some("yuv420p10le"),
        _ => None,
    }
}

impl Drop for FfmpegSource {
    fn drop(&mut self) {
        if !self.done {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A container encoded by an ffmpeg child process.
pub struct FfmpegSink {
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: StderrTail,
    temp: Option<TempFile>,
    size: (usize, usize),
    written: u64,
    /// Frames are piped as 16-bit RGB (`rgb48le`) and encoded above 8 bits.
    deep: bool,
}

impl FfmpegSink {
    /// Starts an ffmpeg encoder writing `path` (under a temporary name until finished).
    pub fn create(path: &Path, width: usize, height: usize, opts: &SinkOptions) -> Result<Self> {
        super::ensure_parent(path)?;
        let temp = TempFile::for_dest(path);
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        let enc_pix = deep_pix_fmt(&ext, opts.depth);
        let deep = enc_pix.is_some();
        let mut cmd = Command::new(&opts.ffmpeg);
        cmd.args(["-nostdin", "-v", "error", "-y", "-f", "rawvideo"])
            .args(["-pix_fmt", raw_pix_fmt(false, deep), "-video_size"])
            .arg(format!("{width}x{height}"))
            .arg("-framerate")
            .arg(format!("{}/{}", opts.rate.num(), opts.rate.den()))
            .args(["-i", "pipe:0"]);
        if let Some(a) = &opts.audio_from {
            // The source's audio streams, copied in sync (encoded again where the container
            // needs it); `?`: a source without audio is fine.
            cmd.arg("-i").arg(a).args(["-map", "0:v:0", "-map", "1:a?"]);
            let codec = match ext.as_str() {
                "webm" => "libopus",
                "gif" => "none",
                _ => "aac",
            };
            if codec == "none" {
                cmd.arg("-an");
            } else {
                cmd.args(["-c:a", codec]);
            }
        }
        for (k, v) in &opts.colour {
            cmd.arg(format!("-{k}")).arg(v);
        }
        if ext != "gif" {
            // yuv420p plays everywhere (yuv420p10le / 12le above 8 bits); 4:2:0 encoders need
            // even sizes. The RGB -> YUV conversion uses the matrix and range the output is
            // tagged with (swscale's default would be BT.601 limited whatever the tags say).
            let tag = |k: &str| {
                opts.colour
                    .iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.as_str())
            };
            let full = matches!(tag("color_range"), Some("pc") | Some("jpeg"));
            // ffmpeg 5's swscale carries 8-bit full range only as the `yuvj` formats (with
            // `yuv420p` it writes limited-range codes whatever `out_range` says).
            let pix = match enc_pix {
                Some(p) => p,
                None if full => "yuvj420p",
                None => "yuv420p",
            };
            let mut scale = Vec::new();
            if let Some(m) = tag("colorspace").and_then(swscale_matrix) {
                scale.push(format!("out_color_matrix={m}"));
            }
            match tag("color_range") {
                Some("pc") | Some("jpeg") => scale.push("out_range=pc".into()),
                Some("tv") | Some("mpeg") => scale.push("out_range=tv".into()),
                _ => {}
            }
            let mut vf = Vec::new();
            if !scale.is_empty() {
                vf.push(format!("scale={}", scale.join(":")));
            }
            if width % 2 == 1 || height % 2 == 1 {
                vf.push("pad=ceil(iw/2)*2:ceil(ih/2)*2".into());
            }
            if !vf.is_empty() {
                vf.push(format!("format={pix}"));
                cmd.arg("-vf").arg(vf.join(","));
            }
            cmd.args(["-pix_fmt", pix]);
        }
        cmd.arg(temp.path())
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = spawn(&mut cmd, &opts.ffmpeg, path)?;
        let stderr = StderrTail::new(&mut child);
        let stdin = child.stdin.take();
        Ok(FfmpegSink {
            child,
            stdin,
            stderr,
            temp: Some(temp),
            size: (width, height),
            written: 0,
            deep,
        })
    }

    fn dest(&self) -> String {
        self.temp
            .as_ref()
            .map(|t| t.dest().display().to_string())
            .unwrap_or_default()
    }
}

impl Sink for FfmpegSink {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        super::check_output_size("ffmpeg output", frame, self.size)?;
        let stdin = self.stdin.as_mut().expect("stdin present until finish");
        let bytes: std::borrow::Cow<[u8]> = if self.deep {
            // rgb48le: the 16-bit pixels, or the 8-bit ones widened exactly (v * 257).
            let v: Vec<u8> = match &frame.rgb16 {
                Some(d) => d.as_raw().iter().flat_map(|v| v.to_le_bytes()).collect(),
                None => frame
                    .rgb
                    .as_raw()
                    .iter()
                    .flat_map(|&v| (v as u16 * 257).to_le_bytes())
                    .collect(),
            };
            v.into()
        } else {
            frame.rgb.as_raw().as_slice().into()
        };
        if stdin.write_all(&bytes).is_err() {
            // ffmpeg went away: that is its failure, not a closed output of ours.
            self.stdin = None;
            let status = self.child.wait().ok();
            let what = self.dest();
            return Err(failed(
                what,
                "encoding with ffmpeg",
                status,
                self.stderr.text(),
            ));
        }
        self.written += 1;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<u64> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|e| Error::io("ffmpeg", e))?;
        if !status.success() {
            let what = self.dest();
            return Err(failed(
                what,
                "encoding with ffmpeg",
                Some(status),
                self.stderr.text(),
            ));
        }
        self.temp.take().expect("temp present").commit()?;
        Ok(self.written)
    }
}

impl Drop for FfmpegSink {
    fn drop(&mut self) {
        if self.temp.is_some() {
            // Not finished: stop the encoder before the temporary file is removed.
            drop(self.stdin.take());
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}
