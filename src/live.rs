//! `brushflow live`: live upsampling under a latency budget.
//!
//! Takes a V4L2 capture device (`--input /dev/videoN`, see [`crate::io::v4l2`]) or any file /
//! y4m stream, paced at its own frame rate with `--realtime` to stand in for a camera; gives the
//! interpolated stream on a sink (y4m on stdout by default, to pipe into mpv or ffplay, or any
//! file `open_sink` writes), made by the quality [`Ladder`] under the latency controller. The stop
//! flag ([`LiveOptions::stop`], Ctrl-C in the binary) stops intake, finishes the frames in flight and prints the run summary; a consumer that goes
//! away (broken pipe) ends the run quietly with the summary. No paper equation lives here.

use std::path::PathBuf;
use std::sync::Arc;

use crate::frame::Rational;
use crate::io::v4l2;
use crate::io::{open_sink, open_source, SinkOptions, Source, SourceOptions};
use crate::os::lock_memory;
use crate::pipeline::timing::Timing;
use crate::pipeline::{self, memory, RunOptions, StopFlag};
use crate::realtime::capture::{capture_capacity, Capture};
use crate::realtime::controller::{Clock, MonotonicClock};
use crate::realtime::ladder::Ladder;
use crate::realtime::pacing::{
    guard_of, interval_of, ladder_options, MeasuredSink, Paced, Prepend,
};
use crate::realtime::stats::Recorder;
use crate::{Error, Result};

/// What `brushflow live` runs.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    /// Source: /dev/videoN (V4L2 capture), a .y4m file, `-` (y4m on stdin), an image folder or a
    /// video ffmpeg reads.
    pub input: PathBuf,
    /// Sink: `-` (y4m on stdout), a .y4m file, a folder, or a video file.
    pub output: PathBuf,
    /// Pace a file source at its frame rate (stands in for a camera).
    pub realtime: bool,
    /// End-to-end latency budget (ms).
    pub budget_ms: f64,
    /// Output frames per source interval.
    pub factor: u32,
    /// Pin one quality level (no controller).
    pub level: Option<String>,
    /// V4L2 capture size, WxH (e.g. 640x480).
    pub size: Option<String>,
    /// V4L2 pixel format: YUYV, NV12, RGB3 (RGB24) or MJPG.
    pub format: Option<String>,
    /// Frame rate of an image-folder input.
    pub input_fps: Rational,
    /// Held frames: `auto` interpolates through repeated drawings (their outputs wait for the
    /// next drawing, at most 3 source frames), `off` treats every frame as distinct.
    pub dedup: Option<crate::pipeline::DedupOptions>,
    /// A timestamp step larger than this many nominal frame intervals is a cut (0 = never).
    pub gap_cut: u64,
    /// No summary.
    pub quiet: bool,
    /// Compute backend of the composite levels: auto, cpu or gpu (see `brushflow interp --help`).
    pub backend: crate::gpu::Backend,
    /// Print the controller's steps with their reasons to stderr.
    pub trace: bool,
    /// Folder output: replace an existing non-empty folder at the end (else it is refused).
    pub overwrite: bool,
    /// Damaged input frames are held (or kept as ffmpeg decoded them) with a warning instead
    /// of ending the stream ([`SourceOptions::keep_going`]); counted in the summary.
    pub keep_going: bool,
    /// Stops intake when set (the binary sets it on Ctrl-C); the frames in flight are finished.
    pub stop: StopFlag,
}

/// Runs `brushflow live`.
pub fn run_live(args: &LiveOptions) -> Result<()> {
    Timing::Factor(args.factor).validate()?;
    let mut lopts = ladder_options(
        Some(args.budget_ms),
        args.level.as_deref(),
        args.factor,
        args.backend,
    )?;
    lopts.quiet = args.quiet;
    lopts.controller.trace = args.trace;
    let sopts = SourceOptions {
        sequence_rate: args.input_fps,
        warnings: !args.quiet,
        keep_going: args.keep_going,
        ..SourceOptions::default()
    };
    let source: Box<dyn Source> = if v4l2::is_device_path(&args.input) {
        let copts = v4l2::CaptureOptions::parse(args.size.as_deref(), args.format.as_deref())?;
        v4l2::open_capture(&args.input, &copts)?
    } else {
        open_source(&args.input, &sopts)?
    };
    let info = source.info().clone();
    // Before anything frame-sized exists: the ladder's calibration runs the best level, so
    // its working set must fit the memory limits.
    memory::check(
        &info.name,
        info.width,
        info.height,
        memory::working_set(
            info.width,
            info.height,
            memory::PER_PIXEL_BEST,
            source.depth() > 8,
        ),
    )?;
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
            folder: if args.overwrite {
                crate::io::FolderMode::Overwrite
            } else {
                crate::io::FolderMode::New
            },
            ..SinkOptions::default()
        },
    )?;
    lopts.controller.interval = interval_of(info.rate);
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let recorder = Arc::new(Recorder::new());
    let ladder = Arc::new(Ladder::new(lopts, clock.clone(), recorder.clone())?);
    let stop = args.stop.clone();
    // Calibrate the ladder on the first two frames (as `bench` does), so a live stream starts at
    // a level that fits the budget instead of finding it out by missing; the frames are then
    // handed on first.
    let mut source = source;
    let mut first = Vec::new();
    if !lock_memory() && !args.quiet {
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
    let source: Box<dyn Source> = Box::new(Prepend::new(first, source));
    let t0 = clock.now();
    let device = v4l2::is_device_path(&args.input);
    let source: Box<dyn Source> = Box::new(Paced::new(source, ladder.clone(), args.realtime));
    let sink = MeasuredSink::new(Some(sink), ladder.clone());
    let guard = guard_of(&ladder, &lopts);
    // A camera (or a file standing in for one) delivers frames whether or not the pipeline is
    // ready for them: read it on its own thread, so that deadlines are known on time.
    let source: Box<dyn Source> = if (args.realtime || device) && guard.is_some() {
        let cap = capture_capacity(source.info());
        Box::new(Capture::spawn(source, cap, stop.clone())?)
    } else {
        source
    };
    let opts = RunOptions {
        timing: Timing::Factor(args.factor),
        stop: stop.clone(),
        timeline: crate::pipeline::Timeline::of(args.dedup, args.gap_cut, None, info.rate)?,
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
            if !args.quiet && args.keep_going {
                eprintln!(
                    "damaged frames: {} (held or kept as decoded, --keep-going)",
                    sopts.damaged.count()
                );
            }
            Ok(())
        }
        // The consumer went away or Ctrl-C: a normal end of a live run.
        Err(e) if e.is_broken_pipe() => Ok(()),
        Err(Error::Interrupted { .. }) => Ok(()),
        Err(e) => Err(e),
    }
}
