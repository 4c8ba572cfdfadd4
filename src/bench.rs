//! `brushflow bench`: latency and throughput of the streaming pipeline on this machine.
//!
//! Takes a source (any input `open_source` reads), loads it once, and feeds it to the pipeline
//! looped back and forth (0, 1, .., n-1, n-2, .., 1, 0, 1, ..: the loop adds no cut), either paced
//! at `--fps-in` (`--realtime`: frame k arrives at k / R seconds, and its latency counts from then
//! even when back pressure hands it over later) or as fast as possible, until `--duration`
//! seconds have passed. The method is the quality [`Ladder`]: under the latency controller, or
//! pinned to one `--level`. Gives a [`Summary`]: per-stage and end-to-end p50/p95/p99/max, busy
//! time per stage against wall time (the overlap), output fps, deadline misses, in-betweens per
//! level, RSS every 10 s; as a table on stderr and as JSON (`--json`). `--serial` runs the same
//! hooks one after another on one thread instead, the baseline of the overlap gain. The pieces
//! shared with `brushflow live` are in [`crate::realtime::pacing`]. No paper equation lives
//! here.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use crate::frame::{Frame, Rational};
use crate::io::{open_source, Source, SourceOptions};
use crate::method::{Keyframe, Method, Pair, StreamState};
use crate::os::lock_memory;
use crate::pipeline::timing::Timing;
use crate::pipeline::{self, RunOptions, StopFlag};
use crate::realtime::capture::{capture_capacity, Capture};
use crate::realtime::controller::{Clock, MonotonicClock};
use crate::realtime::ladder::Ladder;
use crate::realtime::pacing::{
    guard_of, interval_of, ladder_options, LoopedClip, MeasuredSink, Paced, RssSampler,
};
use crate::realtime::stats::{Recorder, Summary};
use crate::{Error, Result};

/// Source frames one bench keeps in memory at most.
pub const MAX_CLIP_FRAMES: usize = 600;

/// What `brushflow bench` measures (see the module docs); `Default` as the command line.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Source: an image folder, a .y4m file or a video (loaded once, then looped back and forth).
    pub input: PathBuf,
    /// Pace the source: frames arrive at --fps-in.
    pub realtime: bool,
    /// Input frame rate (default: the source's).
    pub fps_in: Option<Rational>,
    /// End-to-end latency budget in milliseconds (enables the controller unless --level).
    pub budget_ms: Option<f64>,
    /// Output frames per source interval.
    pub factor: u32,
    /// Seconds to run.
    pub duration: f64,
    /// Pin one quality level (composite-balanced, composite-fast,
    /// composite-half, repeat): no controller.
    pub level: Option<String>,
    /// Run the stages one after another on one thread (the overlap baseline).
    pub serial: bool,
    /// Under a budget, do not replace frames that are late for their deadline by their
    /// stand-ins (for comparisons: late frames then go out late and count as misses).
    pub no_stand_ins: bool,
    /// Use only the first N source frames.
    pub max_frames: Option<usize>,
    /// Frame rate of an image-folder input.
    pub input_fps: Rational,
    /// Frames in flight between two stages (smaller: lower latency).
    pub queue: usize,
    /// Write the JSON report here (`-`: stdout).
    pub json: Option<PathBuf>,
    /// Compute backend of the composite levels. Default [`Backend::Cpu`](crate::gpu::Backend).
    pub backend: crate::gpu::Backend,
    /// Print the controller's steps with their reasons to stderr.
    pub trace: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            input: PathBuf::new(),
            realtime: false,
            fps_in: None,
            budget_ms: None,
            factor: 2,
            duration: 30.0,
            level: None,
            serial: false,
            no_stand_ins: false,
            max_frames: None,
            input_fps: Rational::from_int(24),
            queue: 1,
            json: None,
            backend: crate::gpu::Backend::Cpu,
            trace: false,
        }
    }
}

/// Reads up to `max` frames of `input`.
pub fn load_clip(
    input: &std::path::Path,
    opts: &SourceOptions,
    max: usize,
) -> Result<(Vec<Frame>, Rational)> {
    let source = open_source(input, opts)?;
    let rate = source.info().rate;
    let frames = source.take(max).collect::<Result<Vec<_>>>()?;
    if frames.is_empty() {
        return Err(Error::format(input.display().to_string(), "no frames"));
    }
    Ok((frames, rate))
}

/// Runs `brushflow bench` and returns its summary (also printed / written as asked).
pub fn run_bench(args: &BenchOptions) -> Result<Summary> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        return Err(Error::bad_option(
            "--duration",
            format!("{} is invalid (expected seconds > 0)", args.duration),
        ));
    }
    Timing::Factor(args.factor).validate()?;
    let lopts = ladder_options(
        args.budget_ms,
        args.level.as_deref(),
        args.factor,
        args.backend,
    )?;
    let sopts = SourceOptions {
        sequence_rate: args.input_fps,
        warnings: false,
        ..SourceOptions::default()
    };
    let max = args
        .max_frames
        .unwrap_or(MAX_CLIP_FRAMES)
        .clamp(1, MAX_CLIP_FRAMES);
    let (frames, src_rate) = load_clip(&args.input, &sopts, max)?;
    let rate = args.fps_in.unwrap_or(src_rate);
    let mut lopts = lopts;
    lopts.controller.interval = interval_of(rate);
    lopts.controller.trace = args.trace;
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let recorder = Arc::new(Recorder::new());
    let ladder = Arc::new(Ladder::new(lopts, clock.clone(), recorder.clone())?);
    if lopts.budget.is_some() && !lock_memory() {
        eprintln!(
            "brushflow bench: memory not locked (mlockall refused, RLIMIT_MEMLOCK): pages the \
             kernel reclaims would be read back in under deadlines"
        );
    }
    if lopts.pinned.is_none() && lopts.budget.is_some() {
        let b = &frames[1.min(frames.len() - 1)];
        let start = ladder.calibrate(&frames[0].to_f32(), &b.to_f32())?;
        eprintln!("brushflow bench: calibrated, starting at {}", start.name());
    }
    let duration = Duration::from_secs_f64(args.duration);
    // GPU in-betweens log their device time; count only this run's.
    let _ = crate::gpu::take_device_times();
    let sampler = RssSampler::start(recorder.clone(), Duration::from_secs(10));
    let stop = StopFlag::default();
    let t0 = clock.now();
    let source = Paced::new(
        Box::new(LoopedClip::new(frames, rate, duration, stop.clone())?),
        ladder.clone(),
        args.realtime,
    );
    if args.serial {
        run_serial(source, &ladder, args.factor)?;
    } else {
        let sink = MeasuredSink::new(None, ladder.clone());
        let guard = guard_of(&ladder, &lopts).filter(|_| !args.no_stand_ins);
        // Paced frames under deadlines arrive whether or not the pipeline is ready for them.
        let source: Box<dyn Source> = if args.realtime && guard.is_some() {
            let cap = capture_capacity(source.info());
            Box::new(Capture::spawn(Box::new(source), cap, stop.clone())?)
        } else {
            Box::new(source)
        };
        let opts = RunOptions {
            timing: Timing::Factor(args.factor),
            stop,
            queue: args.queue.clamp(1, 64),
            guard,
            ..RunOptions::default()
        };
        pipeline::run(source, Box::new(sink), ladder.clone(), &opts)?;
    }
    let wall = clock.now().saturating_sub(t0);
    drop(sampler);
    // The device's share of `synth`: kernel time from timestamp queries where the adapter has
    // them, else the host-measured submit-to-download time.
    let gpu_times = crate::gpu::take_device_times();
    let stamped = gpu_times.iter().filter(|t| t.gpu.is_some()).count();
    for t in &gpu_times {
        recorder.stage("gpu", t.gpu.unwrap_or(t.device));
    }
    if !gpu_times.is_empty() {
        eprintln!(
            "brushflow bench: gpu row = {} in-betweens, {}",
            gpu_times.len(),
            if stamped == gpu_times.len() {
                "kernel time from timestamp queries".to_string()
            } else {
                format!(
                    "{stamped} timed by timestamp queries, the rest host-measured                      (submit to download; the adapter has no timestamp queries)"
                )
            }
        );
    }
    let (down, up) = ladder.steps();
    let summary = recorder.summary(wall, down, up, lopts.budget.unwrap_or_default());
    eprint!("{}", summary.table());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| Error::format("JSON", e.to_string()))?;
        if path.as_os_str() == "-" {
            println!("{text}");
        } else {
            std::fs::write(path, text + "\n").map_err(|e| Error::io(path, e))?;
        }
    }
    Ok(summary)
}

/// The same hooks as the pipeline, one after another on this thread: analyse, flow, then synth
/// and post of each in-between, then "encode" (accounting) of every output in order.
pub fn run_serial(source: Paced, ladder: &Arc<Ladder>, factor: u32) -> Result<()> {
    let mut prev: Option<Arc<Keyframe>> = None;
    let mut stream = StreamState::default();
    let mut out = 0u64;
    let emit = |index: u64| ladder.emitted(index);
    for frame in source {
        let frame = frame?;
        let image = Arc::new(frame.to_f32());
        let state = ladder.analyse(&image)?;
        let key = Arc::new(Keyframe {
            index: frame.index,
            pts: frame.pts,
            image,
            state,
        });
        if let Some(k0) = prev.take() {
            emit(out);
            out += 1;
            let pstate = ladder.flow(&k0, &key)?;
            let pair = Pair {
                k0,
                k1: key.clone(),
                state: pstate,
            };
            for j in 1..factor {
                let t = j as f64 / factor as f64;
                let img = ladder.synth(&pair, t, &mut stream)?;
                let img = ladder.post(&pair, img, t)?;
                let _ = Frame::from_f32(out, frame.pts, &img);
                emit(out);
                out += 1;
            }
        }
        prev = Some(key);
    }
    if prev.is_some() {
        emit(out);
    }
    Ok(())
}
