//! YUV4MPEG2 (y4m) reading and writing, and the YCbCr <-> RGB conversions.
//!
//! Takes a y4m byte stream (file or stdin) and gives [`Frame`]s whose RGB pixels are converted
//! with the stream's matrix and range and whose original planes are kept ([`Frame::yuv`]);
//! takes frames and writes a y4m stream, copying a frame's kept planes byte-exact when they
//! match the output format and converting from RGB otherwise.
//!
//! Header: `YUV4MPEG2 W<w> H<h> F<n>:<d> [I<p|?>] [A<n>:<d>] [C<fmt>] [X<key>=<value>]...`.
//! `W`, `H` and `F` are required; interlaced streams (`It`, `Ib`, `Im`) are refused. Chroma:
//! `444`, `422`, `420jpeg` (also plain `420`, the default), `420mpeg2`, `420paldv`, `mono`, all
//! 8-bit. Range from `XCOLORRANGE=FULL|LIMITED` (ffmpeg writes it), matrix from
//! `XCOLORMATRIX=BT601|BT709` (brushflow's own tag), each overridable; defaults BT.601 and
//! limited range.
//!
//! Conversion (ITU-R BT.601 / BT.709): `Y = Kr R + Kg G + Kb B`, `Cb = (B - Y) / (2 (1 - Kb))`,
//! `Cr = (R - Y) / (2 (1 - Kr))`; limited range codes `16 + 219 Y`, `128 + 224 C`, full range
//! `255 Y`, `128 + 255 C`. Chroma is upsampled bilinearly at its true siting (sample `i` of a
//! half-resolution axis sits at luma position `2 i + s`, `s` = 0.5 centred, 0 co-sited, 1 for
//! PAL-DV Cb) and downsampled with the matching box (`s` = 0.5) or [1 2 1] (integer `s`) filter.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{Limits, Sink, SinkOptions, Source, SourceOptions, StreamInfo, TempFile};
use crate::frame::{
    Chroma, DeepPlanes, Frame, Matrix, Range, Rational, Rgb16Image, YuvFormat, YuvPlanes,
};
use crate::{Error, Result};

/// A parsed y4m stream header.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Layout, matrix and range of every frame.
    pub format: YuvFormat,
    /// Frames per second.
    pub rate: Rational,
    /// Pixel aspect ratio, when stated and not `0:0`.
    pub aspect: Option<(u64, u64)>,
}

/// Reads one `\n`-terminated line of at most `max` bytes (without the `\n`). `Ok(None)` at a
/// clean end of stream (no byte read).
fn read_line(r: &mut impl BufRead, max: usize, what: &str) -> Result<Option<Vec<u8>>> {
    let mut line = Vec::new();
    let n = r
        .take(max as u64 + 1)
        .read_until(b'\n', &mut line)
        .map_err(|e| Error::io(what, e))?;
    if n == 0 {
        return Ok(None);
    }
    if line.last() != Some(&b'\n') {
        if line.len() > max {
            return Err(Error::format(
                what,
                format!("y4m header line longer than {max} bytes (no newline found)"),
            ));
        }
        return Err(Error::format(
            what,
            format!(
                "y4m stream ends inside a header line ({} bytes, no newline)",
                line.len()
            ),
        ));
    }
    line.pop();
    Ok(Some(line))
}

fn parse_ratio(v: &str) -> Option<(u64, u64)> {
    let (a, b) = v.split_once(':')?;
    Some((a.parse().ok()?, b.parse().ok()?))
}

/// Parses a stream header line (without the newline). `matrix` / `range` override the tags.
pub fn parse_header(
    line: &[u8],
    what: &str,
    limits: &Limits,
    matrix: Option<Matrix>,
    range: Option<Range>,
) -> Result<Header> {
    let (h, depth) = parse_header_deep(line, what, limits, matrix, range)?;
    if depth != 8 {
        return Err(Error::format(
            what,
            format!("{depth}-bit y4m where 8-bit was expected"),
        ));
    }
    Ok(h)
}

/// [`parse_header`] that also accepts more than 8 bits per sample (`C420p10`, `C422p10`,
/// `C444p12`, `C444p16`, `Cmono16`, ...): the header and the bits per sample (8 to 16).
pub fn parse_header_deep(
    line: &[u8],
    what: &str,
    limits: &Limits,
    matrix: Option<Matrix>,
    range: Option<Range>,
) -> Result<(Header, u8)> {
    let text = std::str::from_utf8(line)
        .map_err(|_| Error::format(what, "y4m header is not ASCII text"))?;
    let mut tokens = text.split(' ').filter(|t| !t.is_empty());
    if tokens.next() != Some("YUV4MPEG2") {
        let shown: String = text.chars().take(16).collect();
        return Err(Error::format(
            what,
            format!("not a y4m stream (expected the signature `YUV4MPEG2`, found {shown:?})"),
        ));
    }
    let bad = |tag: &str| Error::format(what, format!("bad y4m header field `{tag}`"));
    let (mut w, mut h, mut rate) = (None, None, None);
    let mut aspect = None;
    let mut chroma = Chroma::C420Jpeg;
    let mut depth = 8u8;
    let (mut tag_matrix, mut tag_range) = (None, None);
    for tok in tokens {
        // The tag is the first character, which need not be one byte (fuzzing found `Ш4`).
        let split = tok.chars().next().map_or(0, char::len_utf8);
        let (key, val) = tok.split_at(split);
        match key {
            "W" => w = Some(val.parse::<usize>().map_err(|_| bad(tok))?),
            "H" => h = Some(val.parse::<usize>().map_err(|_| bad(tok))?),
            "F" => {
                let (n, d) = parse_ratio(val).ok_or_else(|| bad(tok))?;
                if n == 0 || d == 0 {
                    return Err(Error::format(what, format!(
                        "y4m frame rate `{tok}` is zero or undefined (expected F<num>:<den> with both > 0)"
                    )));
                }
                rate = Some(Rational::new(n, d).ok_or_else(|| bad(tok))?);
            }
            "I" => match val {
                "p" | "?" => {}
                "t" | "b" | "m" => {
                    return Err(Error::format(what, format!(
                        "interlaced y4m (`{tok}`) is not supported; deinterlace first (e.g. ffmpeg -vf yadif)"
                    )))
                }
                _ => return Err(bad(tok)),
            },
            "A" => {
                let (n, d) = parse_ratio(val).ok_or_else(|| bad(tok))?;
                aspect = (n != 0 && d != 0).then_some((n, d));
            }
            "C" => {
                // High bit depth: `420p10`, `444p16`, `mono12`, ...
                let (base, bits) = match val.find('p').or_else(|| {
                    val.strip_prefix("mono")
                        .filter(|d| !d.is_empty())
                        .map(|_| 4)
                }) {
                    Some(i) if val[i..].trim_start_matches('p').parse::<u8>().is_ok() => {
                        let b: u8 = val[i..].trim_start_matches('p').parse().unwrap_or(8);
                        (&val[..i], b)
                    }
                    _ => (val, 8),
                };
                if !(8..=16).contains(&bits) {
                    return Err(Error::format(what, format!(
                        "unsupported y4m sample depth in `{tok}` (expected 8 to 16 bits)"
                    )));
                }
                depth = bits;
                let val = base;
                chroma = match val {
                    "444" => Chroma::C444,
                    "422" => Chroma::C422,
                    "420" | "420jpeg" => Chroma::C420Jpeg,
                    "420mpeg2" => Chroma::C420Mpeg2,
                    "420paldv" => Chroma::C420PalDv,
                    "mono" => Chroma::Mono,
                    _ => {
                        return Err(Error::format(what, format!(
                            "unsupported y4m colour format `{tok}` (supported: C444, C422, C420jpeg, C420, C420mpeg2, C420paldv, Cmono, and C444p10, C422p10, C420p10, C420p12, C444p16, Cmono16, ... up to 16 bits)"
                        )))
                    }
                }
            }
            "X" => {
                if let Some((k, v)) = val.split_once('=') {
                    match (k.to_ascii_uppercase().as_str(), v.to_ascii_uppercase().as_str()) {
                        ("COLORRANGE", "FULL") => tag_range = Some(Range::Full),
                        ("COLORRANGE", "LIMITED") => tag_range = Some(Range::Limited),
                        ("COLORMATRIX", "BT709") => tag_matrix = Some(Matrix::Bt709),
                        ("COLORMATRIX", "BT601") => tag_matrix = Some(Matrix::Bt601),
                        _ => {}
                    }
                }
            }
            // Unknown tags are ignored, as the format asks of readers.
            _ => {}
        }
    }
    let missing = |f: &str| {
        Error::format(what, format!(
            "y4m header lacks the required field {f} (expected `YUV4MPEG2 W<width> H<height> F<num>:<den> ...`)"
        ))
    };
    let width = w.ok_or_else(|| missing("W (width)"))?;
    let height = h.ok_or_else(|| missing("H (height)"))?;
    let rate = rate.ok_or_else(|| missing("F (frame rate)"))?;
    limits.check(what, width, height)?;
    Ok((
        Header {
            format: YuvFormat {
                width,
                height,
                chroma,
                matrix: matrix.or(tag_matrix).unwrap_or_default(),
                range: range.or(tag_range).unwrap_or_default(),
            },
            rate,
            aspect,
        },
        depth,
    ))
}

/// The header line for `header` at `depth` bits per sample (8: as [`format_header`]).
pub fn format_header_deep(header: &Header, depth: u8) -> String {
    let line = format_header(header);
    if depth <= 8 {
        return line;
    }
    let tag = match header.format.chroma {
        Chroma::C444 => "444",
        Chroma::C422 => "422",
        Chroma::Mono => "mono",
        _ => "420",
    };
    let c8 = format!(" C{}", header.format.chroma.y4m_tag());
    let deep = if header.format.chroma == Chroma::Mono {
        format!(" Cmono{depth}")
    } else {
        format!(" C{tag}p{depth}")
    };
    line.replacen(&c8, &deep, 1)
}

/// The header line (with newline) for `header`.
pub fn format_header(header: &Header) -> String {
    let f = &header.format;
    let mut s = format!(
        "YUV4MPEG2 W{} H{} F{}:{} Ip",
        f.width,
        f.height,
        header.rate.num(),
        header.rate.den()
    );
    let (an, ad) = header.aspect.unwrap_or((1, 1));
    s += &format!(" A{an}:{ad} C{}", f.chroma.y4m_tag());
    s += match f.range {
        Range::Limited => " XCOLORRANGE=LIMITED",
        Range::Full => " XCOLORRANGE=FULL",
    };
    if f.matrix == Matrix::Bt709 {
        s += " XCOLORMATRIX=BT709";
    }
    s.push('\n');
    s
}

/// A y4m reader over any byte stream.
pub struct Y4mReader<R: BufRead> {
    reader: R,
    header: Header,
    depth: u8,
    what: String,
    max_header: usize,
    next_index: u64,
    done: bool,
    /// The last read ended in a truncated frame (the stream stopped inside its samples).
    truncated: bool,
}

impl<R: BufRead> Y4mReader<R> {
    /// Reads and checks the stream header; `what` names the stream in errors.
    pub fn new(mut reader: R, what: &str, opts: &SourceOptions) -> Result<Self> {
        let line = read_line(&mut reader, opts.limits.max_header_bytes, what)?
            .ok_or_else(|| Error::format(what, "empty stream (expected a y4m header)"))?;
        let (header, depth) =
            parse_header_deep(&line, what, &opts.limits, opts.matrix, opts.range)?;
        Ok(Y4mReader {
            reader,
            header,
            depth,
            what: what.to_string(),
            max_header: opts.limits.max_header_bytes,
            next_index: 0,
            done: false,
            truncated: false,
        })
    }

    /// True when the read that ended the stream found a truncated frame.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// The stream header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Bits per sample (8 to 16).
    pub fn depth(&self) -> u8 {
        self.depth
    }

    /// The next frame of a stream of more than 8 bits per sample (little-endian `u16`
    /// samples), `Ok(None)` at the end.
    pub fn read_deep(&mut self) -> Result<Option<DeepPlanes>> {
        if self.done {
            return Ok(None);
        }
        let n = self.next_index;
        let r = self.read_bytes(n, 2).map(|o| {
            o.map(|data| DeepPlanes {
                format: self.header.format,
                depth: self.depth,
                data: data
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect(),
            })
        });
        match &r {
            Ok(Some(_)) => self.next_index += 1,
            _ => self.done = true,
        }
        r
    }

    /// The next frame's planes, `Ok(None)` at the end of the stream.
    pub fn read_planes(&mut self) -> Result<Option<YuvPlanes>> {
        if self.done {
            return Ok(None);
        }
        let n = self.next_index;
        let r = self.read_planes_inner(n);
        match &r {
            Ok(Some(_)) => self.next_index += 1,
            _ => self.done = true,
        }
        r
    }

    fn read_planes_inner(&mut self, n: u64) -> Result<Option<YuvPlanes>> {
        if self.depth != 8 {
            return Err(Error::mismatch(
                &self.what,
                format!("{}-bit samples: read them with read_deep", self.depth),
            ));
        }
        let fmt = self.header.format;
        Ok(self
            .read_bytes(n, 1)?
            .map(|data| YuvPlanes { format: fmt, data }))
    }

    /// One frame's payload of `bytes` bytes per sample.
    fn read_bytes(&mut self, n: u64, bytes: usize) -> Result<Option<Vec<u8>>> {
        let what = format!("{}: frame {n} (0-based)", self.what);
        let Some(line) = read_line(&mut self.reader, self.max_header, &what)? else {
            return Ok(None);
        };
        if !line.starts_with(b"FRAME") || line.get(5).is_some_and(|&c| c != b' ') {
            let shown: String = String::from_utf8_lossy(&line).chars().take(16).collect();
            return Err(Error::format(
                &what,
                format!("expected a `FRAME` marker, found {shown:?}"),
            ));
        }
        let fmt = self.header.format;
        let size = fmt.chroma.frame_bytes(fmt.width, fmt.height) * bytes;
        // Grow with the data actually present: a lying header cannot force a huge allocation.
        let mut data = Vec::with_capacity(size.min(1 << 22));
        (&mut self.reader)
            .take(size as u64)
            .read_to_end(&mut data)
            .map_err(|e| Error::io(&self.what, e))?;
        if data.len() < size {
            self.truncated = true;
            return Err(Error::format(
                &what,
                format!(
                    "truncated y4m frame ({} of {size} bytes); frames before it were delivered",
                    data.len()
                ),
            ));
        }
        Ok(Some(data))
    }
}

/// A y4m [`Source`] (file or stdin).
pub struct Y4mSource {
    reader: Y4mReader<Box<dyn BufRead + Send>>,
    info: StreamInfo,
    keep_going: bool,
    warnings: bool,
    damaged: super::Damaged,
    /// The last frame read (held in place of a truncated last frame under `keep_going`).
    last: Option<Frame>,
}

impl Y4mSource {
    /// Opens a y4m file.
    pub fn open(path: &Path, opts: &SourceOptions) -> Result<Self> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map(|m| m.len()).ok();
        let mut s = Self::from_reader(
            Box::new(BufReader::with_capacity(1 << 20, file)),
            &path.display().to_string(),
            opts,
        )?;
        if let Some(len) = len {
            let f = s.reader.header.format;
            let bytes = if s.reader.depth() > 8 { 2 } else { 1 };
            let per = (f.chroma.frame_bytes(f.width, f.height) * bytes) as u64 + 6;
            s.info.frames = Some(len / per);
        }
        Ok(s)
    }

    /// Reads y4m from stdin.
    pub fn stdin(opts: &SourceOptions) -> Result<Self> {
        let stdin = std::io::stdin();
        Self::from_reader(
            Box::new(BufReader::with_capacity(1 << 20, stdin)),
            "stdin",
            opts,
        )
    }

    /// Reads y4m from any reader.
    pub fn from_reader(
        reader: Box<dyn BufRead + Send>,
        what: &str,
        opts: &SourceOptions,
    ) -> Result<Self> {
        let reader = Y4mReader::new(reader, what, opts)?;
        let h = reader.header().clone();
        let info = StreamInfo {
            width: h.format.width,
            height: h.format.height,
            rate: h.rate,
            aspect: h.aspect,
            yuv: Some(h.format),
            frames: None,
            name: what.to_string(),
        };
        Ok(Y4mSource {
            reader,
            info,
            keep_going: opts.keep_going,
            warnings: opts.warnings,
            damaged: opts.damaged.clone(),
            last: None,
        })
    }
}

impl Y4mSource {
    /// The end of the stream after `read` frames: an error when there were none (a stream
    /// header and no frame is a damaged or empty input, not an empty video).
    fn no_frames(&self, read: u64) -> Option<Result<Frame>> {
        (read == 0).then(|| {
            Err(Error::format(
                self.info.name.clone(),
                "has a stream header but no frames (expected at least one FRAME)",
            ))
        })
    }
}

impl Iterator for Y4mSource {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        let index = self.reader.next_index;
        let r = self.read_frame(index);
        match r {
            Some(Ok(f)) => {
                if self.keep_going {
                    self.last = Some(f.clone());
                }
                Some(Ok(f))
            }
            // --keep-going: a stream cut inside its last frame ends with that frame held.
            Some(Err(e)) if self.keep_going && self.reader.truncated() && self.last.is_some() => {
                let mut held = self.last.take()?;
                held.index = index;
                held.pts = match Rational::from_int(index).checked_div(self.info.rate) {
                    Some(p) => p,
                    None => return Some(Err(Error::Overflow("presentation time"))),
                };
                self.damaged.add();
                if self.warnings {
                    eprintln!("warning: {e}: held (the frame before it repeated, --keep-going)");
                }
                Some(Ok(held))
            }
            other => other,
        }
    }
}

impl Y4mSource {
    fn read_frame(&mut self, index: u64) -> Option<Result<Frame>> {
        if self.reader.depth() > 8 {
            return match self.reader.read_deep() {
                Ok(None) => self.no_frames(index),
                Err(e) => Some(Err(e)),
                Ok(Some(planes)) => {
                    let pts = match Rational::from_int(index).checked_div(self.info.rate) {
                        Some(p) => p,
                        None => return Some(Err(Error::Overflow("presentation time"))),
                    };
                    let mut f = Frame::new16(index, pts, deep_to_rgb16(&planes));
                    f.yuv16 = Some(Arc::new(planes));
                    Some(Ok(f))
                }
            };
        }
        match self.reader.read_planes() {
            Ok(None) => self.no_frames(index),
            Err(e) => Some(Err(e)),
            Ok(Some(planes)) => {
                let rgb = yuv_to_rgb(&planes);
                let pts = match Rational::from_int(index).checked_div(self.info.rate) {
                    Some(p) => p,
                    None => return Some(Err(Error::Overflow("presentation time"))),
                };
                let mut f = Frame::new(index, pts, rgb);
                f.yuv = Some(Arc::new(planes));
                Some(Ok(f))
            }
        }
    }
}

impl Source for Y4mSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn depth(&self) -> u8 {
        self.reader.depth()
    }
}

/// Writes a y4m stream.
pub struct Y4mWriter<W: Write> {
    writer: W,
    format: YuvFormat,
    depth: u8,
    frames: u64,
}

impl<W: Write> Y4mWriter<W> {
    /// Writes the stream header.
    pub fn new(writer: W, header: &Header) -> std::io::Result<Self> {
        Self::new_deep(writer, header, 8)
    }

    /// Writes the stream header for `depth` bits per sample (8 to 16).
    pub fn new_deep(mut writer: W, header: &Header, depth: u8) -> std::io::Result<Self> {
        writer.write_all(format_header_deep(header, depth).as_bytes())?;
        Ok(Y4mWriter {
            writer,
            format: header.format,
            depth: depth.clamp(8, 16),
            frames: 0,
        })
    }

    /// Writes one frame: its kept planes when they have this stream's exact format, else the
    /// conversion of its RGB pixels.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<()> {
        if frame.size() != (self.format.width, self.format.height) {
            return Err(Error::mismatch(
                "y4m output",
                format!(
                    "frame {} is {}x{} but the y4m stream is {}x{}",
                    frame.index,
                    frame.width(),
                    frame.height(),
                    self.format.width,
                    self.format.height
                ),
            ));
        }
        if self.depth > 8 {
            let converted;
            let planes = match &frame.yuv16 {
                Some(p) if p.format == self.format && p.depth == self.depth => p.as_ref(),
                _ => {
                    let rgb16 = match &frame.rgb16 {
                        Some(d) => d.as_ref().clone(),
                        None => {
                            Rgb16Image::from_fn(frame.rgb.width(), frame.rgb.height(), |x, y| {
                                let p = frame.rgb.get_pixel(x, y);
                                image::Rgb([
                                    p[0] as u16 * 257,
                                    p[1] as u16 * 257,
                                    p[2] as u16 * 257,
                                ])
                            })
                        }
                    };
                    converted = rgb16_to_deep(&rgb16, self.format, self.depth);
                    &converted
                }
            };
            let mut bytes = Vec::with_capacity(planes.data.len() * 2 + 6);
            bytes.extend_from_slice(b"FRAME\n");
            for v in &planes.data {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            self.writer
                .write_all(&bytes)
                .map_err(|e| Error::io("y4m output", e))?;
            self.frames += 1;
            return Ok(());
        }
        let converted;
        let planes = match &frame.yuv {
            Some(p) if p.format == self.format => p.as_ref(),
            _ => {
                converted = rgb_to_yuv(&frame.rgb, self.format);
                &converted
            }
        };
        self.write_planes(planes)
            .map_err(|e| Error::io("y4m output", e))
    }

    /// Writes one frame's planes (their format must be the stream's).
    pub fn write_planes(&mut self, planes: &YuvPlanes) -> std::io::Result<()> {
        debug_assert_eq!(planes.format, self.format);
        self.writer.write_all(b"FRAME\n")?;
        self.writer.write_all(&planes.data)?;
        self.frames += 1;
        Ok(())
    }

    /// Flushes and returns the writer.
    pub fn into_inner(mut self) -> std::io::Result<W> {
        self.writer.flush()?;
        Ok(self.writer)
    }
}

/// A y4m [`Sink`]: a file (temporary name, renamed on finish) or stdout.
pub struct Y4mSink {
    writer: Option<Y4mWriter<Box<dyn Write + Send>>>,
    temp: Option<TempFile>,
    name: PathBuf,
}

impl Y4mSink {
    fn header(format: YuvFormat, opts: &SinkOptions) -> Header {
        Header {
            format,
            rate: opts.rate,
            aspect: opts.aspect,
        }
    }

    /// A y4m file at `path`, written as `.<name>.partial.y4m` until finished.
    pub fn create(path: &Path, format: YuvFormat, opts: &SinkOptions) -> Result<Self> {
        super::ensure_parent(path)?;
        let temp = TempFile::for_dest(path);
        let file = File::create(temp.path()).map_err(|e| Error::io(temp.path(), e))?;
        let w: Box<dyn Write + Send> = Box::new(BufWriter::with_capacity(1 << 20, file));
        let writer = Y4mWriter::new_deep(w, &Self::header(format, opts), opts.depth)
            .map_err(|e| Error::io(path, e))?;
        Ok(Y4mSink {
            writer: Some(writer),
            temp: Some(temp),
            name: path.to_path_buf(),
        })
    }

    /// y4m on stdout.
    pub fn stdout(format: YuvFormat, opts: &SinkOptions) -> Result<Self> {
        let w: Box<dyn Write + Send> =
            Box::new(BufWriter::with_capacity(1 << 20, std::io::stdout()));
        let writer = Y4mWriter::new_deep(w, &Self::header(format, opts), opts.depth)
            .map_err(|e| Error::io("stdout", e))?;
        Ok(Y4mSink {
            writer: Some(writer),
            temp: None,
            name: PathBuf::from("stdout"),
        })
    }
}

impl Sink for Y4mSink {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        let w = self.writer.as_mut().expect("writer present until finish");
        w.write_frame(frame).map_err(|e| match e {
            Error::Io { source, .. } => Error::io(&self.name, source),
            other => other,
        })
    }

    fn finish(mut self: Box<Self>) -> Result<u64> {
        let w = self.writer.take().expect("writer present until finish");
        let frames = w.frames;
        let inner = w.into_inner().map_err(|e| Error::io(&self.name, e))?;
        drop(inner);
        if let Some(t) = self.temp.take() {
            t.commit()?;
        }
        Ok(frames)
    }
}

// ---------------------------------------------------------------------------------------------
// Colour conversion
// ---------------------------------------------------------------------------------------------

/// Siting offset `s` of chroma sample `i` at luma position `2 i + s` along one half-resolution
/// axis; `None` for a full-resolution axis.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Siting {
    Full,
    Half(f32),
}

/// (horizontal, vertical Cb, vertical Cr) siting of a layout.
fn sitings(chroma: Chroma) -> (Siting, Siting, Siting) {
    use Siting::*;
    match chroma {
        Chroma::C444 | Chroma::Mono => (Full, Full, Full),
        Chroma::C422 => (Half(0.0), Full, Full),
        Chroma::C420Jpeg => (Half(0.5), Half(0.5), Half(0.5)),
        Chroma::C420Mpeg2 => (Half(0.0), Half(0.5), Half(0.5)),
        Chroma::C420PalDv => (Half(0.0), Half(1.0), Half(0.0)),
    }
}

/// Per luma position: (first chroma index, second chroma index, weight of the second).
fn upsample_taps(n: usize, cn: usize, s: Siting) -> Vec<(usize, usize, f32)> {
    (0..n)
        .map(|x| match s {
            Siting::Full => (x, x, 0.0),
            Siting::Half(off) => {
                let c = ((x as f32 - off) / 2.0).clamp(0.0, (cn - 1) as f32);
                let i0 = c.floor() as usize;
                let i1 = (i0 + 1).min(cn - 1);
                (i0, i1, c - i0 as f32)
            }
        })
        .collect()
}

/// Per chroma position: luma taps with weights (normalised, clamped at the edges).
fn downsample_taps(n: usize, cn: usize, s: Siting) -> Vec<Vec<(usize, f32)>> {
    (0..cn)
        .map(|i| match s {
            Siting::Full => vec![(i, 1.0)],
            Siting::Half(0.5) => {
                let a = 2 * i;
                let b = (2 * i + 1).min(n - 1);
                vec![(a, 0.5), (b, 0.5)]
            }
            Siting::Half(off) => {
                let c = 2 * i + off as usize;
                let c = c.min(n - 1);
                let l = c.saturating_sub(1);
                let r = (c + 1).min(n - 1);
                vec![(l, 0.25), (c, 0.5), (r, 0.25)]
            }
        })
        .collect()
}

fn upsample_plane(
    plane: &[u8],
    cw: usize,
    ch: usize,
    w: usize,
    h: usize,
    sx: Siting,
    sy: Siting,
) -> Vec<f32> {
    let tx = upsample_taps(w, cw, sx);
    let ty = upsample_taps(h, ch, sy);
    let mut out = vec![0f32; w * h];
    for (y, &(y0, y1, wy)) in ty.iter().enumerate() {
        let r0 = &plane[y0 * cw..(y0 + 1) * cw];
        let r1 = &plane[y1 * cw..(y1 + 1) * cw];
        let row = &mut out[y * w..(y + 1) * w];
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(&tx) {
            let a = r0[x0] as f32 * (1.0 - wx) + r0[x1] as f32 * wx;
            let b = r1[x0] as f32 * (1.0 - wx) + r1[x1] as f32 * wx;
            *o = a * (1.0 - wy) + b * wy;
        }
    }
    out
}

/// (luma offset, luma span, chroma centre, chroma span) in codes of `depth` bits.
fn deep_scale(range: Range, depth: u8) -> (f32, f32, f32, f32) {
    let m = (1u32 << (depth - 8)) as f32;
    let top = ((1u32 << depth) - 1) as f32;
    match range {
        Range::Limited => (16.0 * m, 219.0 * m, 128.0 * m, 224.0 * m),
        Range::Full => (0.0, top, 128.0 * m, top),
    }
}

/// Converts YUV planes of more than 8 bits per sample to 16-bit RGB (bilinear chroma
/// upsampling at the layout's siting, the arithmetic of [`yuv_to_rgb_reference`]).
pub fn deep_to_rgb16(p: &DeepPlanes) -> Rgb16Image {
    let f = p.format;
    let (w, h) = (f.width, f.height);
    let (kr, kb) = f.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cc, cs) = deep_scale(f.range, p.depth);
    let n = w * h;
    let c16 = |v: f32| (v * 65535.0 + 0.5).clamp(0.0, 65535.0) as u16;
    let mut out = vec![0u16; n * 3];
    let yplane = &p.data[..n];
    if f.chroma == Chroma::Mono {
        for (o, &y) in out.chunks_exact_mut(3).zip(yplane) {
            let v = c16((y as f32 - yo) / ys);
            o.copy_from_slice(&[v, v, v]);
        }
        return Rgb16Image::from_raw(w as u32, h as u32, out).expect("size matches");
    }
    let (cw, ch) = f.chroma.chroma_size(w, h);
    let (sx, sy_cb, sy_cr) = sitings(f.chroma);
    let plane = |k: usize| -> Vec<f32> {
        p.data[n + k * cw * ch..n + (k + 1) * cw * ch]
            .iter()
            .map(|&v| v as f32)
            .collect()
    };
    let cb = upsample_plane_f32(&plane(0), cw, ch, w, h, sx, sy_cb);
    let cr = upsample_plane_f32(&plane(1), cw, ch, w, h, sx, sy_cr);
    for i in 0..n {
        let yn = (yplane[i] as f32 - yo) / ys;
        let cbn = (cb[i] - cc) / cs;
        let crn = (cr[i] - cc) / cs;
        let r = yn + 2.0 * (1.0 - kr) * crn;
        let b = yn + 2.0 * (1.0 - kb) * cbn;
        let g = (yn - kr * r - kb * b) / kg;
        out[3 * i] = c16(r);
        out[3 * i + 1] = c16(g);
        out[3 * i + 2] = c16(b);
    }
    Rgb16Image::from_raw(w as u32, h as u32, out).expect("size matches")
}

/// Converts 16-bit RGB to YUV planes of `format` at `depth` bits per sample (9 to 16), the
/// arithmetic of [`rgb_to_yuv_reference`].
pub fn rgb16_to_deep(img: &Rgb16Image, format: YuvFormat, depth: u8) -> DeepPlanes {
    let (w, h) = (format.width, format.height);
    assert_eq!((img.width() as usize, img.height() as usize), (w, h));
    let (kr, kb) = format.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cc, cs) = deep_scale(format.range, depth);
    let top = ((1u32 << depth) - 1) as f32;
    let code = |v: f32| (v + 0.5).clamp(0.0, top) as u16;
    let n = w * h;
    let (cw, ch) = format.chroma.chroma_size(w, h);
    let mut data = vec![0u16; format.chroma.frame_bytes(w, h)];
    let mono = format.chroma == Chroma::Mono;
    let mut cbf = vec![0f32; if mono { 0 } else { n }];
    let mut crf = cbf.clone();
    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
        let (r, g, b) = (
            px[0] as f32 / 65535.0,
            px[1] as f32 / 65535.0,
            px[2] as f32 / 65535.0,
        );
        let y = kr * r + kg * g + kb * b;
        data[i] = code(yo + ys * y);
        if !mono {
            cbf[i] = (b - y) / (2.0 * (1.0 - kb));
            crf[i] = (r - y) / (2.0 * (1.0 - kr));
        }
    }
    if !mono {
        let (sx, sy_cb, sy_cr) = sitings(format.chroma);
        let tx = downsample_taps(w, cw, sx);
        for (plane, full, sy) in [(0usize, &cbf, sy_cb), (1, &crf, sy_cr)] {
            let ty = downsample_taps(h, ch, sy);
            let base = n + plane * cw * ch;
            for (cy, ytaps) in ty.iter().enumerate() {
                for (cx, xtaps) in tx.iter().enumerate() {
                    let mut acc = 0.0;
                    for &(yy, wy) in ytaps {
                        for &(xx, wx) in xtaps {
                            acc += wy * wx * full[yy * w + xx];
                        }
                    }
                    data[base + cy * cw + cx] = code(cc + cs * acc);
                }
            }
        }
    }
    DeepPlanes {
        format,
        depth,
        data,
    }
}

fn upsample_plane_f32(
    plane: &[f32],
    cw: usize,
    ch: usize,
    w: usize,
    h: usize,
    sx: Siting,
    sy: Siting,
) -> Vec<f32> {
    let tx = upsample_taps(w, cw, sx);
    let ty = upsample_taps(h, ch, sy);
    let mut out = vec![0f32; w * h];
    for (y, &(y0, y1, wy)) in ty.iter().enumerate() {
        let r0 = &plane[y0 * cw..(y0 + 1) * cw];
        let r1 = &plane[y1 * cw..(y1 + 1) * cw];
        let row = &mut out[y * w..(y + 1) * w];
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(&tx) {
            let a = r0[x0] * (1.0 - wx) + r0[x1] * wx;
            let b = r1[x0] * (1.0 - wx) + r1[x1] * wx;
            *o = a * (1.0 - wy) + b * wy;
        }
    }
    out
}

fn range_scale(range: Range) -> (f32, f32, f32) {
    // (luma offset, luma span, chroma span) in 8-bit codes.
    match range {
        Range::Limited => (16.0, 219.0, 224.0),
        Range::Full => (0.0, 255.0, 255.0),
    }
}

#[inline]
fn code(v: f32) -> u8 {
    (v + 0.5).clamp(0.0, 255.0) as u8
}

/// Converts YUV planes to 8-bit RGB (bilinear chroma upsampling at the layout's siting).
///
/// The plain reference: whole chroma planes upsampled first, then one pixel at a time.
/// [`yuv_to_rgb`] is the fast path and is tested against it.
pub fn yuv_to_rgb_reference(p: &YuvPlanes) -> image::RgbImage {
    let f = p.format;
    let (w, h) = (f.width, f.height);
    let (kr, kb) = f.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cs) = range_scale(f.range);
    let mut out = vec![0u8; w * h * 3];
    let yplane = p.y();
    if f.chroma == Chroma::Mono {
        for (o, &y) in out.chunks_exact_mut(3).zip(yplane) {
            let v = code((y as f32 - yo) / ys * 255.0);
            o.copy_from_slice(&[v, v, v]);
        }
        return image::RgbImage::from_raw(w as u32, h as u32, out).expect("size matches");
    }
    let (cw, ch) = f.chroma.chroma_size(w, h);
    let (sx, sy_cb, sy_cr) = sitings(f.chroma);
    let cb = upsample_plane(p.cb(), cw, ch, w, h, sx, sy_cb);
    let cr = upsample_plane(p.cr(), cw, ch, w, h, sx, sy_cr);
    for i in 0..w * h {
        let yn = (yplane[i] as f32 - yo) / ys;
        let cbn = (cb[i] - 128.0) / cs;
        let crn = (cr[i] - 128.0) / cs;
        let r = yn + 2.0 * (1.0 - kr) * crn;
        let b = yn + 2.0 * (1.0 - kb) * cbn;
        let g = (yn - kr * r - kb * b) / kg;
        out[3 * i] = code(r * 255.0);
        out[3 * i + 1] = code(g * 255.0);
        out[3 * i + 2] = code(b * 255.0);
    }
    image::RgbImage::from_raw(w as u32, h as u32, out).expect("size matches")
}

/// Converts 8-bit RGB to YUV planes of `format` (its width and height must be the image's).
///
/// The plain reference, one pixel at a time; [`rgb_to_yuv`] is the fast path.
pub fn rgb_to_yuv_reference(img: &image::RgbImage, format: YuvFormat) -> YuvPlanes {
    let (w, h) = (format.width, format.height);
    assert_eq!((img.width() as usize, img.height() as usize), (w, h));
    let (kr, kb) = format.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cs) = range_scale(format.range);
    let n = w * h;
    let (cw, ch) = format.chroma.chroma_size(w, h);
    let mut data = vec![0u8; format.chroma.frame_bytes(w, h)];
    let mut cbf = vec![0f32; if format.chroma == Chroma::Mono { 0 } else { n }];
    let mut crf = cbf.clone();
    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
        let (r, g, b) = (
            px[0] as f32 / 255.0,
            px[1] as f32 / 255.0,
            px[2] as f32 / 255.0,
        );
        let y = kr * r + kg * g + kb * b;
        data[i] = code(yo + ys * y);
        if !cbf.is_empty() {
            cbf[i] = (b - y) / (2.0 * (1.0 - kb));
            crf[i] = (r - y) / (2.0 * (1.0 - kr));
        }
    }
    if format.chroma != Chroma::Mono {
        let (sx, sy_cb, sy_cr) = sitings(format.chroma);
        let tx = downsample_taps(w, cw, sx);
        for (plane, full, sy) in [(0usize, &cbf, sy_cb), (1, &crf, sy_cr)] {
            let ty = downsample_taps(h, ch, sy);
            let base = n + plane * cw * ch;
            for (cy, ytaps) in ty.iter().enumerate() {
                for (cx, xtaps) in tx.iter().enumerate() {
                    let mut acc = 0.0;
                    for &(yy, wy) in ytaps {
                        for &(xx, wx) in xtaps {
                            acc += wy * wx * full[yy * w + xx];
                        }
                    }
                    data[base + cy * cw + cx] = code(128.0 + cs * acc);
                }
            }
        }
    }
    YuvPlanes { format, data }
}

// ---------------------------------------------------------------------------------------------
// Fast paths: the same arithmetic, rows in parallel (rayon), chroma upsampled row by row and
// divisions replaced by precomputed factors. Tested against the references above.
// ---------------------------------------------------------------------------------------------

/// Converts YUV planes to 8-bit RGB: the fast path of [`yuv_to_rgb_reference`] (rows in
/// parallel; results within 1 code of the reference).
pub fn yuv_to_rgb(p: &YuvPlanes) -> image::RgbImage {
    use rayon::prelude::*;
    let f = p.format;
    let (w, h) = (f.width, f.height);
    if f.chroma == Chroma::Mono {
        return yuv_to_rgb_reference(p);
    }
    let (kr, kb) = f.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cs) = range_scale(f.range);
    // RGB codes straight from codes: R = a (Y - yo) + cr_r (Cr - 128), and so on.
    let ya = 255.0 / ys;
    let cr_r = 255.0 * 2.0 * (1.0 - kr) / cs;
    let cb_b = 255.0 * 2.0 * (1.0 - kb) / cs;
    let cr_g = -kr * cr_r / kg;
    let cb_g = -kb * cb_b / kg;
    let (cw, ch) = f.chroma.chroma_size(w, h);
    let (sx, sy_cb, sy_cr) = sitings(f.chroma);
    let tx = upsample_taps(w, cw, sx);
    let ty_cb = upsample_taps(h, ch, sy_cb);
    let ty_cr = upsample_taps(h, ch, sy_cr);
    let (yplane, cbp, crp) = (p.y(), p.cb(), p.cr());
    let mut out = vec![0u8; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        let vrow = |plane: &[u8], (y0, y1, wy): (usize, usize, f32), buf: &mut Vec<f32>| {
            let (r0, r1) = (
                &plane[y0 * cw..(y0 + 1) * cw],
                &plane[y1 * cw..(y1 + 1) * cw],
            );
            buf.clear();
            buf.extend(
                r0.iter()
                    .zip(r1)
                    .map(|(&a, &b)| a as f32 * (1.0 - wy) + b as f32 * wy - 128.0),
            );
        };
        let (mut cbr, mut crr) = (Vec::with_capacity(cw), Vec::with_capacity(cw));
        vrow(cbp, ty_cb[y], &mut cbr);
        vrow(crp, ty_cr[y], &mut crr);
        let yrow = &yplane[y * w..(y + 1) * w];
        for (x, (px, &(x0, x1, wx))) in row.chunks_exact_mut(3).zip(&tx).enumerate() {
            let cb = cbr[x0] * (1.0 - wx) + cbr[x1] * wx;
            let cr = crr[x0] * (1.0 - wx) + crr[x1] * wx;
            let yv = (yrow[x] as f32 - yo) * ya;
            px[0] = code(yv + cr_r * cr);
            px[1] = code(yv + cb_g * cb + cr_g * cr);
            px[2] = code(yv + cb_b * cb);
        }
    });
    image::RgbImage::from_raw(w as u32, h as u32, out).expect("size matches")
}

/// Converts 8-bit RGB to YUV planes of `format`: the fast path of [`rgb_to_yuv_reference`]
/// (rows in parallel; results within 1 code of the reference).
pub fn rgb_to_yuv(img: &image::RgbImage, format: YuvFormat) -> YuvPlanes {
    use rayon::prelude::*;
    let (w, h) = (format.width, format.height);
    assert_eq!((img.width() as usize, img.height() as usize), (w, h));
    if format.chroma == Chroma::Mono {
        return rgb_to_yuv_reference(img, format);
    }
    let (kr, kb) = format.matrix.coefficients();
    let kg = 1.0 - kr - kb;
    let (yo, ys, cs) = range_scale(format.range);
    let inv = 1.0 / 255.0;
    let (cb_k, cr_k) = (1.0 / (2.0 * (1.0 - kb)), 1.0 / (2.0 * (1.0 - kr)));
    let n = w * h;
    let (cw, ch) = format.chroma.chroma_size(w, h);
    let mut data = vec![0u8; format.chroma.frame_bytes(w, h)];
    let mut cbf = vec![0f32; n];
    let mut crf = vec![0f32; n];
    let src = img.as_raw();
    {
        let (yplane, _) = data.split_at_mut(n);
        yplane
            .par_chunks_mut(w)
            .zip(cbf.par_chunks_mut(w))
            .zip(crf.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, ((yr, cbr), crr))| {
                let px = &src[y * w * 3..(y + 1) * w * 3];
                for x in 0..w {
                    let (r, g, b) = (
                        px[3 * x] as f32 * inv,
                        px[3 * x + 1] as f32 * inv,
                        px[3 * x + 2] as f32 * inv,
                    );
                    let l = kr * r + kg * g + kb * b;
                    yr[x] = code(yo + ys * l);
                    cbr[x] = (b - l) * cb_k;
                    crr[x] = (r - l) * cr_k;
                }
            });
    }
    let (sx, sy_cb, sy_cr) = sitings(format.chroma);
    let tx = downsample_taps(w, cw, sx);
    let (_, chroma) = data.split_at_mut(n);
    let (cb_out, cr_out) = chroma.split_at_mut(cw * ch);
    for (plane_out, full, sy) in [(cb_out, &cbf, sy_cb), (cr_out, &crf, sy_cr)] {
        if sx == Siting::Full && sy == Siting::Full {
            // 4:4:4: no filtering, one sample per pixel.
            plane_out
                .par_chunks_mut(w)
                .zip(full.par_chunks(w))
                .for_each(|(row, src)| {
                    for (o, &v) in row.iter_mut().zip(src) {
                        *o = code(128.0 + cs * v);
                    }
                });
            continue;
        }
        let ty = downsample_taps(h, ch, sy);
        plane_out
            .par_chunks_mut(cw)
            .zip(ty.par_iter())
            .for_each(|(row, ytaps)| {
                for (o, xtaps) in row.iter_mut().zip(&tx) {
                    let mut acc = 0.0;
                    for &(yy, wy) in ytaps {
                        let r = &full[yy * w..(yy + 1) * w];
                        for &(xx, wx) in xtaps {
                            acc += wy * wx * r[xx];
                        }
                    }
                    *o = code(128.0 + cs * acc);
                }
            });
    }
    YuvPlanes { format, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn picture(w: u32, h: u32) -> image::RgbImage {
        let png = include_bytes!("../../tests/data/demo/0003.png");
        let img = image::load_from_memory(png).unwrap().to_rgb8();
        image::imageops::crop_imm(&img, 7, 11, w, h).to_image()
    }

    fn compare(a: &[u8], b: &[u8]) -> (u8, usize) {
        assert_eq!(a.len(), b.len());
        let max = a
            .iter()
            .zip(b)
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap_or(0);
        let diff = a.iter().zip(b).filter(|(x, y)| x != y).count();
        (max, diff)
    }

    /// Fast and reference conversions agree within 1 code (float operation order differs),
    /// and on at least 99.5% of the samples exactly, for every layout, matrix, range and odd
    /// sizes, on a real picture.
    #[test]
    fn fast_conversions_match_the_references() {
        for (w, h) in [(64u32, 48u32), (33, 17), (1, 1), (2, 3)] {
            let img = picture(w, h);
            for chroma in [
                Chroma::C444,
                Chroma::C422,
                Chroma::C420Jpeg,
                Chroma::C420Mpeg2,
                Chroma::C420PalDv,
                Chroma::Mono,
            ] {
                for (matrix, range) in [
                    (Matrix::Bt601, Range::Limited),
                    (Matrix::Bt709, Range::Full),
                ] {
                    let fmt = YuvFormat {
                        width: w as usize,
                        height: h as usize,
                        chroma,
                        matrix,
                        range,
                    };
                    let (fast, reference) =
                        (rgb_to_yuv(&img, fmt), rgb_to_yuv_reference(&img, fmt));
                    let (max, diff) = compare(&fast.data, &reference.data);
                    assert!(max <= 1, "{chroma:?} {w}x{h}: rgb_to_yuv off by {max}");
                    assert!(
                        diff * 200 <= fast.data.len().max(200),
                        "{chroma:?}: {diff} differ"
                    );
                    let (fast, reference) =
                        (yuv_to_rgb(&reference), yuv_to_rgb_reference(&reference));
                    let (max, diff) = compare(fast.as_raw(), reference.as_raw());
                    assert!(max <= 1, "{chroma:?} {w}x{h}: yuv_to_rgb off by {max}");
                    assert!(
                        diff * 200 <= fast.as_raw().len().max(200),
                        "{chroma:?}: {diff} differ"
                    );
                }
            }
        }
    }
}
