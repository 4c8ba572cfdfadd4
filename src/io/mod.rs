//! Frame sources and sinks.
//!
//! Takes a path (or `-`) and gives a [`Source`]: an iterator of [`Frame`]s with the stream's
//! [`StreamInfo`] (size, frame rate, aspect, y4m format); takes an output path and gives a
//! [`Sink`] that writes frames and, on [`Sink::finish`], moves the complete output into place.
//!
//! - image-sequence folders ([`images`]): PNG, JPEG, BMP, TIFF, WebP, names in natural order;
//! - YUV4MPEG2 ([`y4m`]) files or stdin/stdout (`-`), all 8-bit chroma layouts, BT.601/BT.709,
//!   limited/full range, source planes kept for byte-exact pass-through;
//! - any other container through an `ffmpeg` child process ([`ffmpeg`]).
//!
//! Untrusted header values are checked against [`Limits`] before anything is allocated. Outputs
//! are all or nothing: files are written under a temporary name in the destination folder
//! ([`TempFile`]) and image folders into a temporary sibling folder ([`TempDir`]), renamed into
//! place when complete, so a failed or interrupted run leaves nothing under the output name; a
//! non-empty output folder is refused unless replaced ([`FolderMode`]), and an output never
//! replaces an input. No paper equation lives here.

pub mod demo;
pub mod ffmpeg;
pub mod images;
pub mod v4l2;
pub mod y4m;

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use crate::frame::{Chroma, Frame, Matrix, Range, Rational, YuvFormat};
use crate::{Error, Result};

/// Upper bounds on sizes read from untrusted headers, checked before any allocation.
///
/// `Default`: 16384 pixels per side and 134 217 728 pixels per frame (e.g. 16384 x 8192), and
/// 4096 bytes per y4m header line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted width.
    pub max_width: usize,
    /// Largest accepted height.
    pub max_height: usize,
    /// Largest accepted width x height.
    pub max_pixels: usize,
    /// Longest accepted y4m stream or frame header line, in bytes.
    pub max_header_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_width: 16384,
            max_height: 16384,
            max_pixels: 1 << 27,
            max_header_bytes: 4096,
        }
    }
}

impl Limits {
    /// Checks a frame size read from `what` (a file name or stream description).
    pub fn check(&self, what: &str, width: usize, height: usize) -> Result<()> {
        let bad = |problem: String| Error::FrameSize {
            what: what.to_string(),
            width,
            height,
            problem,
        };
        if width == 0 || height == 0 {
            return Err(bad("is empty (expected width and height >= 1)".into()));
        }
        if width > self.max_width || height > self.max_height {
            return Err(bad(format!(
                "is over the limit (expected width <= {}, height <= {})",
                self.max_width, self.max_height
            )));
        }
        if width.saturating_mul(height) > self.max_pixels {
            return Err(bad(format!(
                "is over the limit of {} pixels",
                self.max_pixels
            )));
        }
        Ok(())
    }
}

/// What a source knows about its stream.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamInfo {
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
    /// Frames per second.
    pub rate: Rational,
    /// Pixel aspect ratio (num, den), when the source states one.
    pub aspect: Option<(u64, u64)>,
    /// The YUV layout of a y4m source (frames carry these planes).
    pub yuv: Option<YuvFormat>,
    /// Number of frames, when known in advance.
    pub frames: Option<u64>,
    /// The source, in words (path or "stdin").
    pub name: String,
}

/// A stream of source frames: an iterator that yields frames in order, then `None`. After an
/// `Err` it yields `None`; frames before the error have been delivered.
pub trait Source: Iterator<Item = Result<Frame>> + Send {
    /// Size, rate and format of the stream.
    fn info(&self) -> &StreamInfo;

    /// Bits per sample of the source's own coding (8 unless it says more: y4m `C420p10`, ...).
    fn depth(&self) -> u8 {
        8
    }
}

/// A frame consumer. Frames arrive in output order; [`Sink::finish`] completes the output (and
/// renames it into place). Dropping a sink without `finish` discards any partial output.
pub trait Sink: Send {
    /// Writes one frame.
    fn write(&mut self, frame: &Frame) -> Result<()>;
    /// Completes the output; returns the number of frames written.
    fn finish(self: Box<Self>) -> Result<u64>;
}

/// How sources are opened.
#[derive(Clone, Debug)]
pub struct SourceOptions {
    /// Header limits.
    pub limits: Limits,
    /// Frame rate of image sequences (which carry none). Default 25.
    pub sequence_rate: Rational,
    /// Colour matrix override for y4m (else the header's `XCOLORMATRIX=` tag, else BT.601).
    pub matrix: Option<Matrix>,
    /// Range override for y4m (else the header's `XCOLORRANGE=` tag, else limited).
    pub range: Option<Range>,
    /// The ffmpeg program (default `ffmpeg`, found on PATH); ffprobe is looked up beside it.
    pub ffmpeg: PathBuf,
    /// Print conversion warnings (gray, 16-bit, alpha) to stderr.
    pub warnings: bool,
    /// Per-frame decode errors do not end the run (`--keep-going`): a damaged image file or a
    /// truncated last y4m frame is replaced by the frame before it (a held frame; the next
    /// good one when no frame before it decoded), and an error ffmpeg reports while decoding a
    /// container is a warning; each is counted in [`SourceOptions::damaged`]. Off by default:
    /// damaged input is an error naming the file and the frame.
    pub keep_going: bool,
    /// The count of damaged frames the source went past under `keep_going` (shared: read it
    /// after the run).
    pub damaged: Damaged,
}

/// How many damaged frames a source went past ([`SourceOptions::keep_going`]); clones share
/// one count.
#[derive(Clone, Debug, Default)]
pub struct Damaged(std::sync::Arc<std::sync::atomic::AtomicU64>);

impl Damaged {
    /// Damaged frames so far.
    pub fn count(&self) -> u64 {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Counts one more.
    pub fn add(&self) {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Default for SourceOptions {
    fn default() -> Self {
        SourceOptions {
            limits: Limits::default(),
            sequence_rate: Rational::from_int(25),
            matrix: None,
            range: None,
            ffmpeg: PathBuf::from("ffmpeg"),
            warnings: true,
            keep_going: false,
            damaged: Damaged::default(),
        }
    }
}

/// How sinks are opened.
#[derive(Clone, Debug)]
pub struct SinkOptions {
    /// Output frame rate (goes into the y4m header / ffmpeg's input rate).
    pub rate: Rational,
    /// y4m output layout; `None`: the source's y4m format, else 4:4:4 BT.601 limited range.
    pub y4m_format: Option<(Chroma, Matrix, Range)>,
    /// Pixel aspect ratio to write, if known.
    pub aspect: Option<(u64, u64)>,
    /// The ffmpeg program.
    pub ffmpeg: PathBuf,
    /// Paths that must never be written (the inputs).
    pub protect: Vec<PathBuf>,
    /// y4m output bits per sample (8, or 9 to 16 for `C420p10` and the like). Default 8.
    pub depth: u8,
    /// Container output: carry the audio streams of this container input over (in sync: the
    /// video keeps its duration). `None`: no audio.
    pub audio_from: Option<PathBuf>,
    /// Container output: colour tags as ffmpeg output options (`-colorspace bt709`, ...),
    /// read from the source by [`ffmpeg::probe_colour`].
    pub colour: Vec<(String, String)>,
    /// Image-folder output: what happens to an existing folder (default [`FolderMode::New`]:
    /// a non-empty one is refused).
    pub folder: FolderMode,
}

/// How an image-folder output treats the folder it is given. In every mode the frames are
/// written into a temporary sibling folder (`.<name>.partial-<pid>`) and appear under the
/// output name only when the run succeeds; a failed or interrupted run removes them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FolderMode {
    /// The folder must be missing or empty; the finished folder is renamed into place.
    #[default]
    New,
    /// An existing folder is replaced, by rename, by the finished one at the end of the run.
    Overwrite,
    /// The frames are moved into the folder beside the ones already there, replacing those of
    /// the same name (segments of one run, named by their whole-run output index).
    Merge,
}

impl Default for SinkOptions {
    fn default() -> Self {
        SinkOptions {
            rate: Rational::from_int(25),
            y4m_format: None,
            aspect: None,
            ffmpeg: PathBuf::from("ffmpeg"),
            protect: Vec::new(),
            depth: 8,
            audio_from: None,
            colour: Vec::new(),
            folder: FolderMode::New,
        }
    }
}

/// The kind of an input or output path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// y4m on stdin / stdout (`-`).
    Stdio,
    /// A folder of images.
    Images,
    /// A `.y4m` file.
    Y4m,
    /// Anything else, through ffmpeg.
    Ffmpeg,
}

/// Decides how `path` is read: `-` stdin, a folder an image sequence, `.y4m` y4m, else ffmpeg.
pub fn input_kind(path: &Path) -> Kind {
    if path.as_os_str() == "-" {
        Kind::Stdio
    } else if path.is_dir() {
        Kind::Images
    } else if has_ext(path, "y4m") {
        Kind::Y4m
    } else {
        Kind::Ffmpeg
    }
}

/// Decides how `path` is written: `-` stdout, `.y4m` y4m, a folder or a path without extension
/// a PNG sequence, any other extension a container through ffmpeg.
pub fn output_kind(path: &Path) -> Kind {
    if path.as_os_str() == "-" {
        Kind::Stdio
    } else if has_ext(path, "y4m") {
        Kind::Y4m
    } else if path.is_dir() || path.extension().is_none() {
        Kind::Images
    } else {
        Kind::Ffmpeg
    }
}

fn has_ext(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// Opens `path` as a source (see [`input_kind`]).
pub fn open_source(path: &Path, opts: &SourceOptions) -> Result<Box<dyn Source>> {
    match input_kind(path) {
        Kind::Stdio => Ok(Box::new(y4m::Y4mSource::stdin(opts)?)),
        Kind::Images => Ok(Box::new(images::ImageSequence::open(path, opts)?)),
        Kind::Y4m => Ok(Box::new(y4m::Y4mSource::open(path, opts)?)),
        Kind::Ffmpeg => {
            if !path.exists() {
                return Err(Error::io(
                    path,
                    std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
                ));
            }
            Ok(Box::new(ffmpeg::FfmpegSource::open(path, opts)?))
        }
    }
}

/// Opens `path` as a sink for frames of `width` x `height` (see [`output_kind`]). Refuses a
/// path that is (or is inside, for folders) one of `opts.protect`.
pub fn open_sink(
    path: &Path,
    width: usize,
    height: usize,
    source_yuv: Option<YuvFormat>,
    opts: &SinkOptions,
) -> Result<Box<dyn Sink>> {
    let kind = output_kind(path);
    if kind != Kind::Stdio {
        check_not_input(path, &opts.protect)?;
    }
    if kind == Kind::Images && opts.folder == FolderMode::Overwrite {
        check_not_containing_input(path, &opts.protect)?;
    }
    if kind == Kind::Ffmpeg && !path.is_dir() {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if images::IMAGE_EXTENSIONS.contains(&ext.as_str()) {
            return Err(Error::bad_option(path.display().to_string(), "is one image file name, but a stream of frames is written to a folder of PNG files: give a folder path (e.g. out/frames)"));
        }
    }
    let yuv = match opts.y4m_format {
        Some((chroma, matrix, range)) => YuvFormat {
            width,
            height,
            chroma,
            matrix,
            range,
        },
        None => source_yuv
            .filter(|f| f.width == width && f.height == height)
            .unwrap_or(YuvFormat {
                width,
                height,
                chroma: Chroma::C444,
                matrix: Matrix::Bt601,
                range: Range::Limited,
            }),
    };
    match kind {
        Kind::Stdio => Ok(Box::new(y4m::Y4mSink::stdout(yuv, opts)?)),
        Kind::Y4m => Ok(Box::new(y4m::Y4mSink::create(path, yuv, opts)?)),
        Kind::Images => Ok(Box::new(images::PngSequence::create_with(
            path,
            width,
            height,
            opts.folder,
        )?)),
        Kind::Ffmpeg => Ok(Box::new(ffmpeg::FfmpegSink::create(
            path, width, height, opts,
        )?)),
    }
}

/// Errors when `out` is one of `inputs` or, for an input folder, inside it or equal to it.
pub fn check_not_input(out: &Path, inputs: &[PathBuf]) -> Result<()> {
    let out_abs = absolute(out);
    for input in inputs {
        if input.as_os_str() == "-" {
            continue;
        }
        let in_abs = absolute(input);
        let clash = if in_abs.is_dir() {
            out_abs.starts_with(&in_abs)
        } else {
            out_abs == in_abs
        };
        if clash {
            return Err(Error::bad_option(
                "output",
                format!(
                    "{} would overwrite the input {}: choose another output path",
                    out.display(),
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Errors when the folder `out`, which is to be replaced, holds one of `inputs`.
pub fn check_not_containing_input(out: &Path, inputs: &[PathBuf]) -> Result<()> {
    let out_abs = absolute(out);
    for input in inputs.iter().filter(|i| i.as_os_str() != "-") {
        if absolute(input).starts_with(&out_abs) {
            return Err(Error::bad_option(
                "--overwrite",
                format!(
                    "{} holds the input {}: replacing it would delete the input",
                    out.display(),
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

/// `path` made absolute and canonical as far as it exists (the missing tail appended).
fn absolute(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(path))
            .unwrap_or_else(|_| path.to_path_buf())
    };
    let mut existing = abs.clone();
    let mut tail = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            let mut out = c;
            for t in tail.iter().rev() {
                out.push(t);
            }
            return out;
        }
        match (
            existing.file_name().map(|n| n.to_owned()),
            existing.parent(),
        ) {
            (Some(name), Some(parent)) => {
                tail.push(name);
                existing = parent.to_path_buf();
            }
            _ => return abs,
        }
    }
}

/// Natural order of file names: runs of digits compare by value (`2.png < 10.png`,
/// `0002 < 0010`), the rest byte-wise; ties by the plain string.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let si = i;
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            let sj = j;
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            let da = trim_zeros(&ab[si..i]);
            let db = trim_zeros(&bb[sj..j]);
            let ord = da.len().cmp(&db.len()).then_with(|| da.cmp(db));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            let ord = ab[i].cmp(&bb[j]);
            if ord != Ordering::Equal {
                return ord;
            }
            i += 1;
            j += 1;
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let k = d.iter().take_while(|&&c| c == b'0').count();
    &d[k..]
}

/// A file being written under a temporary name beside its destination; [`TempFile::commit`]
/// renames it into place, dropping it uncommitted removes it.
pub struct TempFile {
    tmp: PathBuf,
    dest: PathBuf,
    done: bool,
}

impl TempFile {
    /// The temporary path for `dest`: `.<name>.partial` in the same folder (the extension is
    /// kept last, `.<stem>.partial.<ext>`, so tools that pick a format by extension still can).
    pub fn for_dest(dest: &Path) -> TempFile {
        let name = dest
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp_name = match dest.extension() {
            Some(ext) => format!(".{name}.partial.{}", ext.to_string_lossy()),
            None => format!(".{name}.partial"),
        };
        let tmp = dest.with_file_name(tmp_name);
        register_partial(&tmp);
        TempFile {
            tmp,
            dest: dest.to_path_buf(),
            done: false,
        }
    }

    /// The temporary path (write here).
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// The final path.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Renames the temporary file to its destination.
    pub fn commit(mut self) -> Result<()> {
        std::fs::rename(&self.tmp, &self.dest).map_err(|e| Error::io(&self.dest, e))?;
        self.done = true;
        unregister_partial(&self.tmp);
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.tmp);
            unregister_partial(&self.tmp);
        }
    }
}

/// Temporary outputs of this process still being written (files and folders).
static PARTIALS: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

fn register_partial(path: &Path) {
    if let Ok(mut p) = PARTIALS.lock() {
        p.push(path.to_path_buf());
    }
}

fn unregister_partial(path: &Path) {
    if let Ok(mut p) = PARTIALS.lock() {
        if let Some(i) = p.iter().rposition(|q| q == path) {
            p.swap_remove(i);
        }
    }
}

/// Removes every temporary output of this process still being written. For an exit that skips
/// destructors (the binary's second Ctrl-C): the outputs' own drops do this otherwise.
pub fn remove_partial_outputs() {
    let paths = match PARTIALS.lock() {
        Ok(mut p) => std::mem::take(&mut *p),
        Err(_) => return,
    };
    for p in paths {
        if p.is_dir() {
            // Other threads may still be writing frames into it: move it away first, so their
            // next file cannot be created in it while it is being removed.
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            let gone = p.with_file_name(format!("{name}.removing"));
            let target = if std::fs::rename(&p, &gone).is_ok() {
                gone
            } else {
                p
            };
            for _ in 0..3 {
                if std::fs::remove_dir_all(&target).is_ok() || !target.exists() {
                    break;
                }
            }
        } else {
            let _ = std::fs::remove_file(&p);
        }
    }
}

/// A folder being filled under a temporary sibling name, `.<name>.partial-<pid>`; one of the
/// `commit_*` methods moves it into place, dropping it uncommitted removes it. Temporary
/// folders left by a process that no longer runs (killed) are removed when the next one for
/// the same destination is made.
pub struct TempDir {
    tmp: PathBuf,
    dest: PathBuf,
    created: bool,
    done: bool,
}

impl TempDir {
    /// The temporary folder for `dest` (created by [`TempDir::create`]).
    pub fn for_dest(dest: &Path) -> Result<TempDir> {
        let name = dest.file_name().ok_or_else(|| {
            Error::bad_option(
                "output",
                format!(
                    "{} names no folder (give a folder name, e.g. out/frames)",
                    dest.display()
                ),
            )
        })?;
        let name = name.to_string_lossy().into_owned();
        let tmp = dest.with_file_name(format!(".{name}.partial-{}", std::process::id()));
        remove_stale(dest, &name);
        Ok(TempDir {
            tmp,
            dest: dest.to_path_buf(),
            created: false,
            done: false,
        })
    }

    /// The temporary folder (write here).
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// The final folder.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Creates the temporary folder (and the destination's parent) if not done yet.
    pub fn create(&mut self) -> Result<()> {
        if !self.created {
            ensure_parent(&self.dest)?;
            if self.tmp.exists() {
                // Ours from an earlier sink of this process that was not cleaned: start over.
                let _ = std::fs::remove_dir_all(&self.tmp);
            }
            std::fs::create_dir(&self.tmp).map_err(|e| Error::io(&self.tmp, e))?;
            register_partial(&self.tmp);
            self.created = true;
        }
        Ok(())
    }

    /// Renames the folder to its destination, which must be missing or empty unless
    /// `overwrite`: then an existing destination is moved aside, the finished folder renamed
    /// in, and the old one removed.
    pub fn commit_new(mut self, overwrite: bool) -> Result<()> {
        self.create()?;
        if self.dest.is_dir() && dir_is_empty(&self.dest)? {
            std::fs::remove_dir(&self.dest).map_err(|e| Error::io(&self.dest, e))?;
        }
        if self.dest.exists() {
            if !overwrite {
                return Err(not_empty(&self.dest));
            }
            let name = self.dest.file_name().unwrap_or_default().to_string_lossy();
            let old = self
                .dest
                .with_file_name(format!(".{name}.old-{}", std::process::id()));
            std::fs::rename(&self.dest, &old).map_err(|e| Error::io(&self.dest, e))?;
            if let Err(e) = std::fs::rename(&self.tmp, &self.dest) {
                // Put the old folder back: the run fails, nothing changed.
                let _ = std::fs::rename(&old, &self.dest);
                return Err(Error::io(&self.dest, e));
            }
            self.done = true;
            unregister_partial(&self.tmp);
            remove_path(&old);
            return Ok(());
        }
        std::fs::rename(&self.tmp, &self.dest).map_err(|e| Error::io(&self.dest, e))?;
        self.done = true;
        unregister_partial(&self.tmp);
        Ok(())
    }

    /// Moves the files of the folder into the destination (created when missing), replacing
    /// files of the same name, then removes the temporary folder.
    pub fn commit_merge(mut self) -> Result<()> {
        self.create()?;
        if !self.dest.is_dir() {
            std::fs::create_dir_all(&self.dest).map_err(|e| Error::io(&self.dest, e))?;
        }
        let entries = std::fs::read_dir(&self.tmp).map_err(|e| Error::io(&self.tmp, e))?;
        let mut names = Vec::new();
        for entry in entries {
            names.push(entry.map_err(|e| Error::io(&self.tmp, e))?.file_name());
        }
        names.sort();
        for n in names {
            let to = self.dest.join(&n);
            std::fs::rename(self.tmp.join(&n), &to).map_err(|e| Error::io(&to, e))?;
        }
        std::fs::remove_dir(&self.tmp).map_err(|e| Error::io(&self.tmp, e))?;
        self.done = true;
        unregister_partial(&self.tmp);
        Ok(())
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if self.created && !self.done {
            let _ = std::fs::remove_dir_all(&self.tmp);
            unregister_partial(&self.tmp);
        }
    }
}

/// The refusal of a non-empty output folder.
pub fn not_empty(dir: &Path) -> Error {
    Error::bad_option(
        "output",
        format!(
            "{} exists and is not empty: give another folder, remove it, or pass --overwrite to \
             replace it when the run succeeds",
            dir.display()
        ),
    )
}

/// True when the folder `dir` holds no entry.
pub fn dir_is_empty(dir: &Path) -> Result<bool> {
    let mut rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    Ok(rd.next().is_none())
}

fn remove_path(p: &Path) {
    if p.is_dir() {
        let _ = std::fs::remove_dir_all(p);
    } else {
        let _ = std::fs::remove_file(p);
    }
}

/// Removes `.<name>.partial-<pid>` and `.<name>.old-<pid>` siblings of `dest` whose process is
/// gone (Linux: no `/proc/<pid>`), left by a killed run.
fn remove_stale(dest: &Path, name: &str) {
    if !cfg!(target_os = "linux") {
        return;
    }
    let parent = match dest.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let Ok(rd) = std::fs::read_dir(&parent) else {
        return;
    };
    let prefixes = [format!(".{name}.partial-"), format!(".{name}.old-")];
    for entry in rd.flatten() {
        let n = entry.file_name().to_string_lossy().into_owned();
        for pre in &prefixes {
            let Some(rest) = n.strip_prefix(pre.as_str()) else {
                continue;
            };
            // `<pid>`, or `<pid>.removing` (an exit that did not get to remove it).
            let pid = rest.split('.').next().unwrap_or_default();
            let Ok(pid) = pid.parse::<u32>() else {
                continue;
            };
            let alive =
                pid == std::process::id() || Path::new("/proc").join(pid.to_string()).exists();
            if !alive {
                remove_path(&entry.path());
            }
        }
    }
}

/// Writes `bytes` to `path` under a temporary name, renamed when complete.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    ensure_parent(path)?;
    let temp = TempFile::for_dest(path);
    std::fs::write(temp.path(), bytes).map_err(|e| Error::io(path, e))?;
    temp.commit()
}

/// Creates the parent folder of `path` when missing.
pub fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() && !parent.is_dir() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut names = vec!["10.png", "2.png", "0010.png", "0002.png", "a1.png", "1.png"];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            ["1.png", "0002.png", "2.png", "0010.png", "10.png", "a1.png"]
        );
    }

    #[test]
    fn limits_reject_zero_and_huge() {
        let l = Limits::default();
        assert!(l.check("x", 0, 10).is_err());
        assert!(l.check("x", 10, 0).is_err());
        assert!(l.check("x", 100_000, 10).is_err());
        assert!(l.check("x", 16384, 16384).is_err());
        assert!(l.check("x", 1, 1).is_ok());
    }
}

/// A sink's check that `frame` has the output's `size` (width, height); `sink` names the sink.
pub(crate) fn check_output_size(sink: &str, frame: &Frame, size: (usize, usize)) -> Result<()> {
    if frame.size() == size {
        return Ok(());
    }
    Err(Error::mismatch(
        sink,
        format!(
            "frame {} is {}x{} but the output is {}x{}",
            frame.index,
            frame.width(),
            frame.height(),
            size.0,
            size.1
        ),
    ))
}
