//! `brushflow live` and `brushflow devices`: live upsampling under a latency budget.
//!
//! Takes a V4L2 capture device (`--input /dev/videoN`, see [`crate::io::v4l2`]) or any file /
//! y4m stream, paced at its own frame rate with `--realtime` to stand in for a camera; gives the
//! interpolated stream on a sink (y4m on stdout by default, to pipe into mpv or ffplay, or any
//! file `open_sink` writes), made by the quality [`Ladder`] under the latency controller. Ctrl-C
//! stops intake, finishes the frames in flight and prints the run summary; a consumer that goes
//! away (broken pipe) ends the run quietly with the summary. No paper equation lives here.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, Subcommand};

use crate::bench::{ladder_options, parse_rate, BenchArgs, MeasuredSink};
use crate::frame::{Frame, Rational};
use crate::interp::Timing;
use crate::io::v4l2;
use crate::io::{open_sink, open_source, SinkOptions, Source, SourceOptions, StreamInfo};
use crate::pipeline::controller::{Clock, MonotonicClock};
use crate::pipeline::ladder::Ladder;
use crate::pipeline::stats::Recorder;
use crate::pipeline::{self, RunOptions, StopFlag};
use crate::{Error, Result};

/// The streaming subcommands.
#[derive(Debug, Subcommand)]
pub enum StreamCommand {
    /// Live upsampling: V4L2 capture or a paced file to y4m on stdout (or a file) under a
    /// latency budget.
    Live(LiveArgs),
    /// Latency and throughput of the pipeline on this machine (per stage, end to end, levels,
    /// RSS), as a table and JSON.
    Bench(BenchCmd),
    /// List V4L2 capture devices and GPU adapters.
    Devices,
}

/// Runs a streaming subcommand.
pub fn run(cmd: StreamCommand) -> Result<()> {
    match cmd {
        StreamCommand::Live(a) => run_live(&a),
        StreamCommand::Bench(a) => {
            crate::gpu::set_process_backend(a.backend);
            crate::bench::run_bench(&a.args).map(|_| ())
        }
        StreamCommand::Devices => {
            let devs = v4l2::list_devices()?;
            if devs.is_empty() {
                eprintln!("no V4L2 devices (/dev/video*) on this machine");
            }
            for d in devs {
                println!("{}\t{}", d.path.display(), d.name);
            }
            let adapters = crate::gpu::list_adapters();
            if adapters.is_empty() {
                eprintln!("no GPU adapters (no Vulkan, Metal or DX12 driver found)");
            }
            for a in adapters {
                println!("gpu\t{a}");
            }
            Ok(())
        }
    }
}

/// `brushflow bench`: the bench arguments and the compute backend.
#[derive(Debug, Args)]
pub struct BenchCmd {
    #[command(flatten)]
    pub args: BenchArgs,
    /// Compute backend of the composite levels: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = crate::gpu::Backend::parse)]
    pub backend: crate::gpu::Backend,
}

/// `brushflow live`.
#[derive(Debug, Args)]
pub struct LiveArgs {
    /// Source: /dev/videoN (V4L2 capture), a .y4m file, `-` (y4m on stdin), an image folder or a
    /// video ffmpeg reads.
    #[arg(short, long, value_name = "PATH|-")]
    pub input: PathBuf,
    /// Sink: `-` (y4m on stdout), a .y4m file, a folder, or a video file.
    #[arg(short, long, value_name = "PATH|-", default_value = "-")]
    pub output: PathBuf,
    /// Pace a file source at its frame rate (stands in for a camera).
    #[arg(long)]
    pub realtime: bool,
    /// End-to-end latency budget (ms).
    #[arg(long, value_name = "MS", default_value_t = 66.0)]
    pub budget_ms: f64,
    /// Output frames per source interval.
    #[arg(long, default_value_t = 2)]
    pub factor: u32,
    /// Pin one quality level (no controller).
    #[arg(long, value_name = "NAME")]
    pub level: Option<String>,
    /// V4L2 capture size, WxH (e.g. 640x480).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// V4L2 pixel format: YUYV, NV12, RGB3 (RGB24) or MJPG.
    #[arg(long, value_name = "FOURCC")]
    pub format: Option<String>,
    /// Frame rate of an image-folder input.
    #[arg(long, value_name = "R", default_value = "24", value_parser = parse_rate)]
    pub input_fps: Rational,
    /// Held frames: `auto` interpolates through repeated drawings (their outputs wait for the
    /// next drawing, at most 3 source frames), `off` treats every frame as distinct.
    #[arg(long, value_enum, default_value_t = crate::io::cli::DedupArg::Auto)]
    pub dedup: crate::io::cli::DedupArg,
    /// A timestamp step larger than this many nominal frame intervals is a cut (0 = never).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub gap_cut: u64,
    /// No summary.
    #[arg(short, long)]
    pub quiet: bool,
    /// Compute backend of the composite levels: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = crate::gpu::Backend::parse)]
    pub backend: crate::gpu::Backend,
}

/// A source paced at its frame rate (frame k handed over at k / rate from the start), its
/// arrivals recorded in the ladder and its `next` timed as the `decode` stage.
pub struct Paced {
    inner: Box<dyn Source>,
    ladder: Arc<Ladder>,
    realtime: bool,
    start: Option<Duration>,
    k: u64,
}

impl Paced {
    /// Wraps `inner`.
    pub fn new(inner: Box<dyn Source>, ladder: Arc<Ladder>, realtime: bool) -> Paced {
        Paced {
            inner,
            ladder,
            realtime,
            start: None,
            k: 0,
        }
    }
}

impl Iterator for Paced {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        let clock = self.ladder.clock().clone();
        let t0 = clock.now();
        let item = self.inner.next()?;
        self.ladder
            .recorder()
            .stage("decode", clock.now().saturating_sub(t0));
        let start = *self.start.get_or_insert(t0);
        let mut at = clock.now();
        if let Ok(f) = &item {
            if self.realtime {
                let due = start + Duration::from_secs_f64(f.pts.to_f64());
                if due > at {
                    std::thread::sleep(due - at);
                }
                at = due.max(t0);
            }
            self.ladder.keep_frame(f);
            self.ladder.arrived(f.index, at);
        }
        self.k += 1;
        Some(item)
    }
}

impl Source for Paced {
    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }
}

/// A source that hands out frames already read from `inner` before the rest of it.
struct Prepend {
    first: std::vec::IntoIter<Frame>,
    inner: Box<dyn Source>,
}

impl Iterator for Prepend {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        match self.first.next() {
            Some(f) => Some(Ok(f)),
            None => self.inner.next(),
        }
    }
}

impl Source for Prepend {
    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }
}

/// Runs `brushflow live`.
pub fn run_live(args: &LiveArgs) -> Result<()> {
    crate::gpu::set_process_backend(args.backend);
    crate::gpu::set_quiet(args.quiet);
    Timing::Factor(args.factor).validate()?;
    let lopts = ladder_options(Some(args.budget_ms), args.level.as_deref(), args.factor)?;
    let source: Box<dyn Source> = if v4l2::is_device_path(&args.input) {
        let copts = v4l2::CaptureOptions::parse(args.size.as_deref(), args.format.as_deref())?;
        v4l2::open_capture(&args.input, &copts)?
    } else {
        if args.input.as_os_str() == "-" && std::io::stdin().is_terminal() {
            return Err(Error::invalid(
                "--input - reads y4m from stdin, but stdin is a terminal: pipe a stream in",
            ));
        }
        let sopts = SourceOptions {
            sequence_rate: args.input_fps,
            warnings: !args.quiet,
            ..SourceOptions::default()
        };
        open_source(&args.input, &sopts)?
    };
    if args.output.as_os_str() == "-" && std::io::stdout().is_terminal() {
        return Err(Error::invalid(
            "refusing to write y4m video to a terminal: pipe it (e.g. `| mpv -`) or give --output PATH",
        ));
    }
    let info = source.info().clone();
    let rate = Timing::Factor(args.factor).output_rate(info.rate)?;
    let sink = open_sink(
        &args.output,
        info.width,
        info.height,
        info.yuv,
        &SinkOptions {
            rate,
            aspect: info.aspect,
            protect: vec![args.input.clone()],
            ..SinkOptions::default()
        },
    )?;
    let mut lopts = lopts;
    lopts.controller.interval = crate::bench::interval_of(info.rate);
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let recorder = Arc::new(Recorder::new());
    let ladder = Arc::new(Ladder::new(lopts, clock.clone(), recorder.clone())?);
    let stop = StopFlag::default();
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || {
            if stop.is_stopped() {
                std::process::exit(130);
            }
            stop.stop();
        });
    }
    // Calibrate the ladder on the first two frames (as `bench` does), so a live stream starts at
    // a level that fits the budget instead of finding it out by missing; the frames are then
    // handed on first.
    let mut source = source;
    let mut first = Vec::new();
    if !crate::pipeline::capture::lock_memory() && !args.quiet {
        eprintln!(
            "brushflow live: memory not locked (mlockall refused, RLIMIT_MEMLOCK): pages the \
             kernel reclaims would be read back in under deadlines"
        );
    }
    if lopts.pinned.is_none() {
        for _ in 0..2 {
            match source.next() {
                Some(f) => first.push(f?),
                None => break,
            }
        }
        if first.len() == 2 {
            let start = ladder.calibrate(&first[0].to_f32(), &first[1].to_f32())?;
            if !args.quiet {
                eprintln!("brushflow live: calibrated, starting at {}", start.name());
            }
        }
    }
    let source: Box<dyn Source> = Box::new(Prepend {
        first: first.into_iter(),
        inner: source,
    });
    let t0 = clock.now();
    let device = v4l2::is_device_path(&args.input);
    let source: Box<dyn Source> = Box::new(Paced::new(source, ladder.clone(), args.realtime));
    let sink = MeasuredSink::new(Some(sink), ladder.clone());
    let guard = crate::bench::guard_of(&ladder, &lopts);
    // A camera (or a file standing in for one) delivers frames whether or not the pipeline is
    // ready for them: read it on its own thread, so that deadlines are known on time.
    let source: Box<dyn Source> = if (args.realtime || device) && guard.is_some() {
        let cap = pipeline::capture::capture_capacity(source.info());
        Box::new(pipeline::capture::Capture::spawn(
            source,
            cap,
            stop.clone(),
        )?)
    } else {
        source
    };
    let opts = RunOptions {
        timing: Timing::Factor(args.factor),
        stop: stop.clone(),
        plan: crate::io::cli::plan_of(args.dedup, args.gap_cut, None, None, info.rate)?,
        guard,
        ..RunOptions::default()
    };
    let result = pipeline::run(source, Box::new(sink), ladder.clone(), &opts);
    let (down, up) = ladder.steps();
    let summary = recorder.summary(
        clock.now().saturating_sub(t0),
        down,
        up,
        lopts.budget.unwrap_or_default(),
    );
    if !args.quiet {
        eprintln!(
            "brushflow live: {} ({})",
            info.name,
            info.width.to_string() + "x" + &info.height.to_string()
        );
        eprint!("{}", summary.table());
    }
    match result {
        Ok(r) => {
            if !args.quiet && (r.held > 0 || r.cuts > 0) {
                eprintln!("held source frames: {}, timestamp cuts: {}", r.held, r.cuts);
            }
            Ok(())
        }
        // The consumer went away or Ctrl-C: a normal end of a live run.
        Err(e) if e.is_broken_pipe() => Ok(()),
        Err(Error::Interrupted { .. }) => Ok(()),
        Err(e) => Err(e),
    }
}
