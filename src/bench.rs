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
//! ([`ClipLoop`], [`MeasuredSink`]) are shared with `brushflow live`. No paper equation lives
//! here.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::frame::{Frame, Rational};
use crate::io::{open_source, Sink, Source, SourceOptions, StreamInfo};
use crate::method::{Keyframe, Method, Pair, StreamState};
use crate::pipeline::controller::{Clock, Level, MonotonicClock};
use crate::pipeline::ladder::{Ladder, LadderOptions};
use crate::pipeline::stats::{rss_mb, Recorder, Summary};
use crate::pipeline::timing::Timing;
use crate::pipeline::{self, RunOptions, StopFlag};
use crate::{Error, Result};

/// Source frames one bench keeps in memory at most.
pub const MAX_CLIP_FRAMES: usize = 600;

/// A preloaded clip played back and forth, optionally paced, for a fixed duration.
pub struct ClipLoop {
    frames: Vec<Frame>,
    info: StreamInfo,
    rate: Rational,
    realtime: bool,
    duration: Duration,
    ladder: Arc<Ladder>,
    stop: StopFlag,
    k: u64,
    start: Option<Duration>,
}

impl ClipLoop {
    /// Plays `frames` at `rate` (frame k stamped k / rate) for `duration`, recording arrivals in
    /// `ladder`; `realtime` sleeps until each frame's arrival time.
    pub fn new(
        frames: Vec<Frame>,
        rate: Rational,
        realtime: bool,
        duration: Duration,
        ladder: Arc<Ladder>,
        stop: StopFlag,
    ) -> Result<ClipLoop> {
        let first = frames
            .first()
            .ok_or_else(|| Error::format("bench source", "no frames"))?;
        if rate.is_zero() {
            return Err(Error::format(
                "bench source",
                "input frame rate 0 is invalid (expected > 0)",
            ));
        }
        let info = StreamInfo {
            width: first.width(),
            height: first.height(),
            rate,
            aspect: None,
            yuv: None,
            frames: None,
            name: "bench loop".into(),
        };
        Ok(ClipLoop {
            frames,
            info,
            rate,
            realtime,
            duration,
            ladder,
            stop,
            k: 0,
            start: None,
        })
    }

    /// Clip index of loop position `k` (back and forth).
    pub fn position(n: usize, k: u64) -> usize {
        if n <= 1 {
            return 0;
        }
        let period = 2 * (n as u64 - 1);
        let p = k % period;
        if p < n as u64 {
            p as usize
        } else {
            (period - p) as usize
        }
    }
}

impl Iterator for ClipLoop {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        let clock = self.ladder.clock().clone();
        let start = *self.start.get_or_insert_with(|| clock.now());
        let due = start + Duration::from_secs_f64(self.k as f64 / self.rate.to_f64());
        if self.stop.is_stopped() || due.saturating_sub(start) >= self.duration {
            return None;
        }
        if self.realtime {
            let now = clock.now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let t0 = clock.now();
        let src = &self.frames[Self::position(self.frames.len(), self.k)];
        let pts = Rational::from_int(self.k).checked_div(self.rate)?;
        let mut f = src.clone();
        f.index = self.k;
        f.pts = pts;
        // The source's own work (a decode would happen here); not the pacing sleep.
        self.ladder
            .recorder()
            .stage("decode", clock.now().saturating_sub(t0));
        self.ladder.keep_frame(&f);
        self.ladder
            .arrived(self.k, if self.realtime { due } else { t0 });
        self.k += 1;
        Some(Ok(f))
    }
}

impl Source for ClipLoop {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}

/// A sink that times the inner sink's writes as the `encode` stage and reports each emission to
/// the ladder (latency, deadline, controller feedback). Without an inner sink frames are
/// dropped after accounting.
pub struct MeasuredSink {
    inner: Option<Box<dyn Sink>>,
    ladder: Arc<Ladder>,
}

impl MeasuredSink {
    /// Wraps `inner` (None: discard).
    pub fn new(inner: Option<Box<dyn Sink>>, ladder: Arc<Ladder>) -> MeasuredSink {
        MeasuredSink { inner, ladder }
    }
}

impl Sink for MeasuredSink {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        let clock = self.ladder.clock().clone();
        let t0 = clock.now();
        if let Some(s) = &mut self.inner {
            s.write(frame)?;
        }
        self.ladder
            .recorder()
            .stage("encode", clock.now().saturating_sub(t0));
        self.ladder.emitted(frame.index);
        Ok(())
    }

    fn finish(self: Box<Self>) -> Result<u64> {
        let n = self.ladder.recorder().frames_out();
        match self.inner {
            Some(s) => s.finish(),
            None => Ok(n),
        }
    }
}

/// Samples RSS every `every` into the recorder until dropped.
pub struct RssSampler {
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RssSampler {
    /// Starts sampling.
    pub fn start(recorder: Arc<Recorder>, every: Duration) -> RssSampler {
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let thread = std::thread::Builder::new()
            .name("rss".into())
            .spawn(move || {
                let tick = Duration::from_millis(50);
                let mut waited = Duration::ZERO;
                while !d.load(Ordering::SeqCst) {
                    std::thread::sleep(tick);
                    waited += tick;
                    if waited >= every {
                        waited = Duration::ZERO;
                        if let Some(mb) = rss_mb() {
                            recorder.rss_sample(mb);
                        }
                    }
                }
            })
            .ok();
        RssSampler { done, thread }
    }
}

impl Drop for RssSampler {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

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
    /// Pin one quality level (composite-best, composite-balanced, composite-fast,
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

/// The ladder options of a budget / level / factor triple.
pub fn ladder_options(
    budget_ms: Option<f64>,
    level: Option<&str>,
    factor: u32,
    backend: crate::gpu::Backend,
) -> Result<LadderOptions> {
    let budget = match budget_ms {
        Some(b) if !(b.is_finite() && b > 0.0) => {
            return Err(Error::bad_option(
                "--budget-ms",
                format!("{b} is invalid (expected a positive number of milliseconds)"),
            ))
        }
        Some(b) => Some(Duration::from_secs_f64(b / 1000.0)),
        None => None,
    };
    Ok(LadderOptions {
        factor,
        budget,
        pinned: level.map(Level::from_name).transpose()?,
        backend,
        ..LadderOptions::default()
    })
}

/// The interval between source frames at `rate`, for the controller's throughput test.
pub fn interval_of(rate: Rational) -> Option<Duration> {
    let r = rate.to_f64();
    (r.is_finite() && r > 0.0).then(|| Duration::from_secs_f64(1.0 / r))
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
    if lopts.budget.is_some() && !crate::pipeline::capture::lock_memory() {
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
    let source = ClipLoop::new(
        frames,
        rate,
        args.realtime,
        duration,
        ladder.clone(),
        stop.clone(),
    )?;
    if args.serial {
        run_serial(source, &ladder, args.factor)?;
    } else {
        let sink = MeasuredSink::new(None, ladder.clone());
        let guard = guard_of(&ladder, &lopts).filter(|_| !args.no_stand_ins);
        // Paced frames under deadlines arrive whether or not the pipeline is ready for them.
        let source: Box<dyn Source> = if args.realtime && guard.is_some() {
            let cap = pipeline::capture::capture_capacity(source.info());
            Box::new(pipeline::capture::Capture::spawn(
                Box::new(source),
                cap,
                stop.clone(),
            )?)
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

/// The ladder as the `encode` stage's deadline guard when a budget is set and the controller
/// runs (a pinned level is measured as it is: late frames then count as misses).
pub fn guard_of(
    ladder: &Arc<Ladder>,
    lopts: &crate::pipeline::ladder::LadderOptions,
) -> Option<Arc<dyn crate::pipeline::DeadlineGuard>> {
    (lopts.budget.is_some() && lopts.pinned.is_none())
        .then(|| ladder.clone() as Arc<dyn crate::pipeline::DeadlineGuard>)
}

/// The same hooks as the pipeline, one after another on this thread: analyse, flow, then synth
/// and post of each in-between, then "encode" (accounting) of every output in order.
pub fn run_serial(source: ClipLoop, ladder: &Arc<Ladder>, factor: u32) -> Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_goes_back_and_forth_without_a_cut() {
        let seq: Vec<usize> = (0..10).map(|k| ClipLoop::position(4, k)).collect();
        assert_eq!(seq, vec![0, 1, 2, 3, 2, 1, 0, 1, 2, 3]);
        assert_eq!(ClipLoop::position(1, 7), 0);
        for k in 0..50u64 {
            let (a, b) = (ClipLoop::position(5, k), ClipLoop::position(5, k + 1));
            assert_eq!((a as i64 - b as i64).abs(), 1);
        }
    }
}
