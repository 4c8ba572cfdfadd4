//! `brushflow interp`: its arguments, their translation into the library's options, and the
//! file-to-file run with its progress bar.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use brushflow::frame::Frame;
use brushflow::frame::{f32_to_rgb8, rgb8_to_f32, Chroma, Matrix, Range, Rational};
use brushflow::interp::{interpolate_pair, InterpOptions, Timing, METHODS};
use brushflow::io::images::{read_image, IMAGE_EXTENSIONS};
use brushflow::io::{self, open_sink, open_source, Limits, SinkOptions, Source, SourceOptions};
use brushflow::methods::{interpolate_pair_with_strokes, StrokeRecorder};
use brushflow::pipeline::{self, memory, RunOptions, StopFlag};
use brushflow::synth::StrokeTargetOptions;
use brushflow::{Error, Result};
use clap::builder::PossibleValue;
use clap::{Args, ValueEnum};

use crate::args::{parse_backend, parse_rate, DedupArg, QualityArg};
use crate::term;

/// y4m colour matrix names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ColorspaceArg {
    /// ITU-R BT.601.
    Bt601,
    /// ITU-R BT.709.
    Bt709,
}

/// y4m code range names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RangeArg {
    /// Limited (TV) range, 16-235.
    Limited,
    /// Full (PC) range, 0-255.
    Full,
}

/// y4m output chroma layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ChromaArg {
    /// 4:4:4.
    #[value(name = "444")]
    C444,
    /// 4:2:2.
    #[value(name = "422")]
    C422,
    /// 4:2:0, JPEG siting.
    #[value(name = "420jpeg")]
    C420Jpeg,
    /// 4:2:0, MPEG-2 siting.
    #[value(name = "420mpeg2")]
    C420Mpeg2,
    /// 4:2:0, PAL-DV siting.
    #[value(name = "420paldv")]
    C420PalDv,
    /// Luma only.
    Mono,
}

fn method_parser() -> clap::builder::PossibleValuesParser {
    METHODS
        .iter()
        .map(|m| PossibleValue::new(m.name).help(m.help))
        .collect::<Vec<_>>()
        .into()
}

/// `brushflow interp`: file to file (or pipe to pipe) interpolation.
#[derive(Debug, Args)]
pub struct InterpArgs {
    /// Input: an image folder, a .y4m file, `-` (y4m on stdin) or any video ffmpeg reads.
    /// Without it (and without --pair) the bundled demo clip is used.
    #[arg(short, long, value_name = "PATH|-", conflicts_with = "pair")]
    pub input: Option<PathBuf>,

    /// Output: a folder (PNG frames), a .y4m file, `-` (y4m on stdout) or a video file
    /// (.mp4, .mkv, .webm, ... encoded by ffmpeg). Default: out/<input name> (out/demo for the
    /// demo, stdout for stdin). With --pair: the image file to write.
    #[arg(short, long, value_name = "PATH|-")]
    pub output: Option<PathBuf>,

    /// Interpolate one pair of images and write the single in-between to --output.
    #[arg(long, num_args = 2, value_names = ["A", "B"], requires = "output")]
    pub pair: Option<Vec<PathBuf>>,

    /// With --pair: the time of the in-between, 0 = A, 1 = B.
    #[arg(long, default_value_t = 0.5, requires = "pair")]
    pub t: f64,

    /// Output frames per source frame interval (2 doubles the frame rate). Default 2.
    #[arg(long, value_name = "N", conflicts_with = "fps")]
    pub factor: Option<u32>,

    /// Target frame rate instead of a factor: N, N/D or decimal (e.g. 60, 24000/1001).
    #[arg(long, value_name = "R", value_parser = parse_rate)]
    pub fps: Option<Rational>,

    /// Interpolation method.
    #[arg(long, default_value = "composite", value_parser = method_parser())]
    pub method: String,

    /// ONNX file of `--method learned` (default: models/brushflow-refine-v1.onnx).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,

    /// Steps of `composite` to switch off, comma-separated: stroke-targets, select, aa,
    /// histmatch, rigidity (for ablations and debugging a clip).
    #[arg(long, value_name = "LIST", default_value = "")]
    pub ablate: String,

    /// Quality preset passed to the method (`best` was removed: it measured worse than
    /// `balanced`; docs/TUNING.md).
    #[arg(long, value_enum, default_value_t = QualityArg::Balanced)]
    pub quality: QualityArg,

    /// Frame rate of an image-folder input (folders carry none).
    #[arg(long, value_name = "R", default_value = "25", value_parser = parse_rate)]
    pub input_fps: Rational,

    /// y4m input colour matrix (overrides the header's XCOLORMATRIX tag; default BT.601).
    #[arg(long, value_enum)]
    pub colorspace: Option<ColorspaceArg>,

    /// y4m input range (overrides the header's XCOLORRANGE tag; default limited).
    #[arg(long, value_enum)]
    pub range: Option<RangeArg>,

    /// y4m output chroma layout (default: the y4m input's, else 444).
    #[arg(long, value_enum)]
    pub chroma: Option<ChromaArg>,

    /// Held frames (animation on twos / threes, repeated frames): `auto` finds runs of held
    /// source frames and interpolates between the distinct drawings at their true times (the
    /// first frame of a run passes through, its repeats are replaced); `off` treats every
    /// source frame as distinct.
    #[arg(long, value_enum, default_value_t = DedupArg::Auto)]
    pub dedup: DedupArg,

    /// A timestamp step larger than this many nominal frame intervals is a cut (nothing is
    /// interpolated across it; 0 = never).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub gap_cut: u64,

    /// Segment: the first source frame to emit (0-based). With --frames M it emits source
    /// frames N..N+M-1 and every in-between up to frame N+M, so consecutive segments
    /// concatenate to the whole run bit for bit.
    #[arg(long, value_name = "N", requires = "frames")]
    pub start: Option<u64>,

    /// Segment: the number of source frames (and their intervals) to emit.
    #[arg(long, value_name = "M")]
    pub frames: Option<u64>,

    /// Container in and out: drop the audio (by default the source's audio is carried over).
    #[arg(long)]
    pub no_audio: bool,

    /// Output bits per sample: 8, 10, 12 or 16 for y4m; above 8, mkv / mp4 / mov are encoded
    /// at 10 bits and webm at 10 or 12 (default: the input's, e.g. 10 for a yuv420p10le mkv;
    /// 8 for 8-bit sources).
    #[arg(long, value_name = "BITS", value_parser = clap::value_parser!(u8).range(8..=16))]
    pub depth: Option<u8>,

    /// Also write each in-between's interpolated strokes (the Bezier curves behind E_target,
    /// eq. 12) as DIR/<frame name>.svg: one `path` per stroke, `stroke-width` = thickness (px),
    /// `data-direction` (radians), `data-from0` / `data-from1` (matched contour ids).
    #[arg(long, value_name = "DIR")]
    pub strokes: Option<PathBuf>,

    /// Frames in flight between two pipeline stages.
    #[arg(long, default_value_t = 4, hide = true)]
    pub queue: usize,

    /// Compute backend: auto (a hardware GPU when there is one, else the CPU), cpu, or gpu
    /// (any adapter, software ones such as lavapipe included; an error without one).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    pub backend: brushflow::gpu::Backend,

    /// No progress bar and no warnings.
    #[arg(short, long)]
    pub quiet: bool,

    /// Folder output: replace an existing non-empty folder (the finished folder is swapped in
    /// by rename at the end; a failed run leaves the old one as it was). Segments
    /// (--start/--frames) add their frames to the folder without it.
    #[arg(long)]
    pub overwrite: bool,

    /// Damaged input frames do not stop the run: a frame that does not decode (a damaged image
    /// file, a truncated last y4m frame) is replaced by the frame before it (a held frame), an
    /// error ffmpeg reports while decoding a container is a warning; each is named in a warning
    /// and counted in the summary. Off by default: damaged input is an error.
    #[arg(long)]
    pub keep_going: bool,
}

impl InterpArgs {
    /// The validated interpolation options.
    pub fn options(&self) -> Result<InterpOptions> {
        let timing = match (self.factor, self.fps) {
            (_, Some(r)) => Timing::Fps(r),
            (Some(n), None) => Timing::Factor(n),
            (None, None) => Timing::Factor(2),
        };
        let opts = InterpOptions {
            method: crate::args::method_spec(
                &self.method,
                self.quality.into(),
                &self.ablate,
                self.model.as_deref(),
                self.backend,
                self.quiet,
            )?,
            timing,
            queue: self.queue,
            // Held frames and cuts go into the run's own timeline (`RunOptions::timeline`); no live
            // control in `interp`.
            ..InterpOptions::default()
        };
        opts.validate()?;
        Ok(opts)
    }

    fn source_options(&self) -> SourceOptions {
        SourceOptions {
            sequence_rate: self.input_fps,
            matrix: self.colorspace.map(|c| match c {
                ColorspaceArg::Bt601 => Matrix::Bt601,
                ColorspaceArg::Bt709 => Matrix::Bt709,
            }),
            range: self.range.map(|r| match r {
                RangeArg::Limited => Range::Limited,
                RangeArg::Full => Range::Full,
            }),
            warnings: !self.quiet,
            keep_going: self.keep_going,
            ..SourceOptions::default()
        }
    }
}

/// Runs `brushflow interp`.
pub fn run_interp(args: &InterpArgs) -> Result<()> {
    let opts = args.options()?;
    if let Some(pair) = &args.pair {
        return run_pair(args, &opts, &pair[0], &pair[1]);
    }
    let sopts = args.source_options();
    let (source, output, inputs): (Box<dyn Source>, PathBuf, Vec<PathBuf>) = match &args.input {
        Some(input) => {
            term::refuse_terminal_stdin(
                input,
                " (e.g. `ffmpeg -i clip.mp4 -f yuv4mpegpipe - | brushflow interp -i - ...`)",
            )?;
            let source = open_source(input, &sopts)?;
            let output = match &args.output {
                Some(o) => o.clone(),
                None if input.as_os_str() == "-" => PathBuf::from("-"),
                None => {
                    let stem = input
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_else(|| "output".into());
                    PathBuf::from("out").join(stem)
                }
            };
            (source, output, vec![input.clone()])
        }
        None => (
            Box::new(io::demo::demo_source()?),
            args.output
                .clone()
                .unwrap_or_else(|| PathBuf::from("out/demo")),
            Vec::new(),
        ),
    };
    term::refuse_terminal_stdout(&output)?;
    let info = source.info().clone();
    // Before anything frame-sized exists: does the working set fit the memory limits?
    let per_pixel = memory::PER_PIXEL;
    memory::check(
        &info.name,
        info.width,
        info.height,
        memory::working_set(info.width, info.height, per_pixel, source.depth() > 8),
    )?;
    let rate = opts.timing.output_rate(info.rate)?;
    let plan =
        crate::args::timeline_plan(args.dedup, args.gap_cut, args.start, args.frames, info.rate)?;
    // Colour tags of a container input: written to a container output, and to a y4m output as
    // its matrix and range (with the samples converted by them).
    let container_colour = match &args.input {
        Some(i) if io::input_kind(i) == io::Kind::Ffmpeg => {
            io::ffmpeg::probe_colour(i, &sopts.ffmpeg)
        }
        _ => Vec::new(),
    };
    let y4m_out = matches!(io::output_kind(&output), io::Kind::Y4m | io::Kind::Stdio);
    let tagged = (y4m_out && !container_colour.is_empty())
        .then(|| io::ffmpeg::y4m_colour(&container_colour));
    let sink_opts = SinkOptions {
        rate,
        y4m_format: match (args.chroma, tagged) {
            (Some(c), _) => {
                let (matrix, range) = info
                    .yuv
                    .map(|f| (f.matrix, f.range))
                    .or(tagged)
                    .unwrap_or((Matrix::Bt601, Range::Limited));
                Some((chroma_of(c), matrix, range))
            }
            (None, Some((matrix, range))) => Some((Chroma::C444, matrix, range)),
            (None, None) => None,
        },
        aspect: info.aspect,
        protect: inputs,
        depth: args.depth.unwrap_or(source.depth()),
        // Audio and colour tags go from a container input to a container output; a segment
        // carries no audio (its video is only part of the whole).
        audio_from: args.input.clone().filter(|i| {
            !args.no_audio
                && plan.segment.is_none()
                && io::input_kind(i) == io::Kind::Ffmpeg
                && io::output_kind(&output) == io::Kind::Ffmpeg
        }),
        colour: if io::output_kind(&output) == io::Kind::Ffmpeg {
            container_colour.clone()
        } else {
            Vec::new()
        },
        // Segments fill one folder; a whole run makes (or replaces) it.
        folder: match (plan.segment.is_some(), args.overwrite) {
            (true, _) => io::FolderMode::Merge,
            (false, true) => io::FolderMode::Overwrite,
            (false, false) => io::FolderMode::New,
        },
        ..SinkOptions::default()
    };
    let sink = open_sink(&output, info.width, info.height, info.yuv, &sink_opts)?;
    let mut method = opts.method.build()?;
    let sink: Box<dyn io::Sink> = match &args.strokes {
        Some(dir) => {
            create_strokes_dir(dir)?;
            let rec = Arc::new(StrokeRecorder::new(
                method,
                opts.method.quality,
                StrokeTargetOptions::default(),
            ));
            method = rec.clone();
            Box::new(SvgSink {
                inner: sink,
                recorder: rec,
                dir: dir.clone(),
            })
        }
        None => sink,
    };

    let stop = StopFlag::default();
    let to_stdout = output.as_os_str() == "-";
    term::stop_on_ctrl_c(
        &stop,
        Some(if to_stdout {
            "brushflow: stopping: finishing the frames in flight (Ctrl-C again to quit now)"
        } else {
            "brushflow: stopping: the unfinished output will be removed (Ctrl-C again to quit now)"
        }),
    );
    let show_progress = !args.quiet && term::stderr_is_terminal();
    let bar = show_progress.then(|| {
        let expected = info
            .frames
            .map(|n| expected_outputs(n, &opts.timing, info.rate));
        let bar = match expected {
            Some(n) => indicatif::ProgressBar::new(n),
            None => indicatif::ProgressBar::new_spinner(),
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} frames, eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let on_frame: Option<Arc<dyn Fn(u64) + Send + Sync>> = bar
        .clone()
        .map(|b| Arc::new(move |n: u64| b.set_position(n)) as Arc<dyn Fn(u64) + Send + Sync>);
    let run_opts = RunOptions {
        timing: opts.timing,
        queue: opts.queue,
        stop,
        on_frame,
        timeline: plan,
        guard: None,
        // All or nothing: Ctrl-C removes an unfinished file or folder (a stream on stdout has
        // gone down the pipe already and ends complete up to the stop).
        discard_on_stop: !to_stdout,
    };
    let result = pipeline::run(source, sink, method, &run_opts);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let report = result?;
    if !args.quiet && output.as_os_str() != "-" {
        eprintln!(
            "brushflow: {} source frames ({} held, {} timestamp cuts) -> {} frames at {} fps in {}",
            report.source_frames,
            report.held,
            report.cuts,
            report.written,
            rate,
            output.display()
        );
    }
    if !args.quiet && args.keep_going {
        eprintln!(
            "brushflow: damaged frames: {} (held or kept as decoded, --keep-going)",
            sopts.damaged.count()
        );
    }
    Ok(())
}

/// Output frames a run of `n` source frames gives (for the progress bar).
fn expected_outputs(n: u64, timing: &Timing, rate: Rational) -> u64 {
    match *timing {
        Timing::Factor(k) => n.saturating_sub(1) * k as u64 + (n > 0) as u64,
        Timing::Fps(r) => {
            // Outputs at n' / r for n' / r <= (n - 1) / rate.
            let span = Rational::from_int(n.saturating_sub(1)).checked_div(rate);
            span.and_then(|s| s.checked_mul(r))
                .map(|v| v.floor() + 1)
                .unwrap_or(n)
        }
    }
}

fn chroma_of(c: ChromaArg) -> Chroma {
    match c {
        ChromaArg::C444 => Chroma::C444,
        ChromaArg::C422 => Chroma::C422,
        ChromaArg::C420Jpeg => Chroma::C420Jpeg,
        ChromaArg::C420Mpeg2 => Chroma::C420Mpeg2,
        ChromaArg::C420PalDv => Chroma::C420PalDv,
        ChromaArg::Mono => Chroma::Mono,
    }
}

fn run_pair(args: &InterpArgs, opts: &InterpOptions, a: &Path, b: &Path) -> Result<()> {
    let out = args
        .output
        .as_ref()
        .ok_or_else(|| Error::bad_option("--pair", "needs --output C.png"))?;
    let ext_ok = out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)));
    if !ext_ok {
        return Err(Error::bad_option(
            out.display().to_string(),
            format!(
                "--pair writes one image; give a file name ending in one of {}",
                IMAGE_EXTENSIONS.join(", ")
            ),
        ));
    }
    io::check_not_input(out, &[a.to_path_buf(), b.to_path_buf()])?;
    let limits = Limits::default();
    let (da, db) = (read_image(a, &limits)?, read_image(b, &limits)?);
    if da.rgb.dimensions() != db.rgb.dimensions() {
        return Err(Error::mismatch(
            "frame size mismatch",
            format!(
                "{} is {}x{} but {} is {}x{}",
                a.display(),
                da.rgb.width(),
                da.rgb.height(),
                b.display(),
                db.rgb.width(),
                db.rgb.height()
            ),
        ));
    }
    let method = opts.method.build()?;
    let (fa, fb) = (rgb8_to_f32(&da.rgb), rgb8_to_f32(&db.rgb));
    let img = match &args.strokes {
        Some(dir) => {
            create_strokes_dir(dir)?;
            let (img, record) = interpolate_pair_with_strokes(
                method,
                opts.method.quality,
                &fa,
                &fb,
                args.t,
                &StrokeTargetOptions::default(),
            )?;
            let stem = out
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "pair".into());
            write_svg(&dir.join(format!("{stem}.svg")), &record.svg())?;
            img
        }
        None => interpolate_pair(&*method, &fa, &fb, args.t)?,
    };
    let rgb = f32_to_rgb8(&img);
    io::ensure_parent(out)?;
    let temp = io::TempFile::for_dest(out);
    rgb.save(temp.path()).map_err(|e| Error::Image {
        path: out.clone(),
        source: e,
    })?;
    temp.commit()?;
    if !args.quiet {
        eprintln!("brushflow: wrote {} (t = {})", out.display(), args.t);
    }
    Ok(())
}

/// Makes the `--strokes` folder (and its parents).
fn create_strokes_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Io {
        path: dir.to_path_buf(),
        source: e,
    })
}

fn write_svg(path: &Path, svg: &str) -> Result<()> {
    std::fs::write(path, svg).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

/// The output sink plus `--strokes`: each in-between's recorded strokes go to
/// DIR/<output frame name>.svg (the PNG name's number, `000002.svg` for output frame 1) as the
/// frame is written; source frames pass through without one.
struct SvgSink {
    inner: Box<dyn io::Sink>,
    recorder: Arc<StrokeRecorder>,
    dir: PathBuf,
}

impl io::Sink for SvgSink {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        if let Some(rec) = self.recorder.take(frame.pts) {
            let path = self.dir.join(format!("{:06}.svg", frame.index + 1));
            write_svg(&path, &rec.svg())?;
        }
        self.inner.write(frame)
    }

    fn finish(self: Box<Self>) -> Result<u64> {
        self.inner.finish()
    }
}
