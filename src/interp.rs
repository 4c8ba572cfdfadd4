//! The push/pull [`Interpolator`] and its [`InterpOptions`].
//!
//! Takes source [`Frame`]s in presentation order and gives output frames: every source frame
//! whose time is an output time passes through unchanged (bit-exact), and every other output
//! time `T` between source frames at `p0 < p1` is synthesized at `t = (T - p0) / (p1 - p0)` in
//! (0, 1), computed from the timestamps ([`Timing`]). The per-pair work is a [`Method`], whose
//! hooks the pipeline stages call: `analyse` (stage A, once per keyframe, cached: each keyframe
//! serves two pairs), `flow` (stage B, once per pair), `synth` (stages C-E, once per output
//! frame, with per-stream state for temporal rigidity) and `post` (stage F). The method is built
//! from the options' [`MethodSpec`].
//!
//! ```no_run
//! use brushflow::interp::{InterpOptions, Interpolator, Timing};
//! use brushflow::io::{open_source, SourceOptions};
//!
//! let source = open_source("frames/".as_ref(), &SourceOptions::default())?;
//! let opts = InterpOptions { timing: Timing::Factor(2), ..InterpOptions::default() };
//! let interp = Interpolator::new(&opts, source.info().rate)?;
//! for frame in interp.frames(source) {
//!     let frame = frame?;
//!     println!("frame {} at {} s", frame.index, frame.pts);
//! }
//! # Ok::<(), brushflow::Error>(())
//! ```

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, TrySendError};

use crate::frame::{Frame, Rational};
use crate::pipeline::{self, Core, GuardedOutput, Ready, Timeline};
use crate::realtime::controller::{Clock, Level, MonotonicClock};
use crate::realtime::ladder::{Ladder, LadderOptions};
use crate::realtime::pacing::interval_of;
use crate::realtime::stats::Recorder;
use crate::{Error, Result};

pub use crate::method::{
    interpolate_pair, KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState,
};
pub use crate::methods::{MethodKind, MethodSpec, METHODS};
pub use crate::pipeline::timing::{Planner, Slot, Timing, MAX_FACTOR};

/// Live operation of an [`Interpolator`]: a latency budget held by the controller and the
/// quality ladder of `brushflow live` ([`crate::realtime::ladder::Ladder`], the same one),
/// with stand-ins at the deadlines. The method must be `composite` (its quality is the top
/// of the ladder) and the timing `Timing::Factor`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveControl {
    /// End-to-end budget per output frame, from the push of the source frame it waits for
    /// (an in-between: the later keyframe) to its pull.
    pub budget: Duration,
    /// Pin one level (no controller, no stand-ins: late frames are counted misses).
    pub level: Option<Level>,
    /// Time the ladder's levels on the first pair pushed and start at the best that fits
    /// (as `live` does; the first push then waits for the second). Default true.
    pub calibrate: bool,
    /// Print the controller's steps with their reasons to stderr.
    pub trace: bool,
}

impl Default for LiveControl {
    fn default() -> Self {
        LiveControl {
            budget: Duration::from_millis(66),
            level: None,
            calibrate: true,
            trace: false,
        }
    }
}

/// Options of an [`Interpolator`]; checked by [`InterpOptions::validate`] before any work.
#[derive(Clone, Debug, PartialEq)]
pub struct InterpOptions {
    /// The method: kind, quality preset, ablations, model, backend. Default `composite` at
    /// `balanced` on the CPU.
    pub method: MethodSpec,
    /// Output times. Default `Factor(2)`.
    pub timing: Timing,
    /// Capacity of each channel between stages (frames in flight per stage), 1..=64. Default 4.
    pub queue: usize,
    /// Held frames and timestamp cuts (no segment). Default: none (every frame distinct).
    pub timeline: Timeline,
    /// A latency budget with the controller and ladder; None (default): every in-between at
    /// the method's quality, no deadlines.
    pub live: Option<LiveControl>,
}

impl Default for InterpOptions {
    fn default() -> Self {
        InterpOptions {
            method: MethodSpec::default(),
            timing: Timing::default(),
            queue: 4,
            timeline: Timeline::default(),
            live: None,
        }
    }
}

impl InterpOptions {
    /// Preset: the fastest settings.
    pub fn fast() -> Self {
        InterpOptions {
            method: MethodSpec::new(MethodKind::Composite, Quality::Fast),
            ..Default::default()
        }
    }

    /// Checks every field; the error names the field and the allowed values.
    pub fn validate(&self) -> Result<()> {
        self.timing.validate()?;
        if !(1..=64).contains(&self.queue) {
            return Err(Error::OutOfRange {
                what: "queue",
                value: self.queue.to_string(),
                min: "1".into(),
                max: "64".into(),
            });
        }
        self.timeline.validate()?;
        if self.timeline.segment.is_some() {
            return Err(Error::bad_option(
                "interpolator timeline",
                "segments are for batch runs (expected none)",
            ));
        }
        if let Some(live) = &self.live {
            if live.budget.is_zero() {
                return Err(Error::bad_option(
                    "latency budget",
                    "0 ms is invalid (expected > 0; no budget: no live control)",
                ));
            }
            if self.method.kind != MethodKind::Composite {
                return Err(Error::bad_option(
                    "latency budget",
                    format!(
                        "needs method composite (the quality ladder's levels), got {}",
                        self.method.kind.name()
                    ),
                ));
            }
            if !matches!(self.timing, Timing::Factor(_)) {
                return Err(Error::bad_option(
                    "latency budget",
                    "needs a whole factor of output frames per source frame (not a target rate)",
                ));
            }
        }
        self.method.validate()
    }
}

/// The ladder rung of a composite quality preset (the top of a live ladder).
pub fn level_of_quality(q: Quality) -> Level {
    match q {
        Quality::Balanced => Level::CompositeBalanced,
        Quality::Fast => Level::CompositeFast,
    }
}

/// What [`Interpolator::push`] did with a frame.
#[must_use]
#[derive(Debug)]
pub enum Push {
    /// The frame is in the pipeline.
    Accepted,
    /// The pipeline is full: pull output frames, then push this frame again.
    Full(Frame),
}

/// What happened to one pulled output frame ([`Interpolator::last_frame`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameStats {
    /// Its output index.
    pub index: u64,
    /// The source frame it is a bit-exact copy of (push order, from 0 over the whole life of
    /// the interpolator, resets included): a source frame passing through, or the stand-in of
    /// a late frame. None for a synthesized in-between.
    pub source: Option<u64>,
    /// From the push of the source frame it waited for to its pull (with `Timing::Factor`;
    /// zero otherwise).
    pub latency: Duration,
    /// Over the live budget.
    pub missed: bool,
    /// Not ready by its deadline: this is its stand-in (live control only).
    pub stand_in: bool,
    /// The ladder level of its pair, for an in-between under live control.
    pub level: Option<Level>,
}

/// Totals of an [`Interpolator`] so far ([`Interpolator::stats`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InterpStats {
    /// Source frames pushed.
    pub frames_in: u64,
    /// Output frames pulled.
    pub frames_out: u64,
    /// Output frames pulled after their deadline (live control).
    pub deadline_misses: u64,
    /// Output frames that went out as their stand-in at the deadline.
    pub stand_ins: u64,
    /// In-betweens made by `repeat` at the last moment (stand-ins included).
    pub fallbacks: u64,
    /// In-betweens per ladder level (live control), by level name.
    pub levels: BTreeMap<String, u64>,
    /// The level the next pair would get (live control).
    pub level: Option<Level>,
    /// Controller steps down and up.
    pub steps_down: u64,
    /// See `steps_down`.
    pub steps_up: u64,
    /// Downstream-late hints received ([`Interpolator::downstream_late`]).
    pub late_hints: u64,
    /// Median push-to-pull latency (ms).
    pub p50_ms: f64,
    /// 99th percentile push-to-pull latency (ms).
    pub p99_ms: f64,
    /// Restarts ([`Interpolator::reset`]).
    pub resets: u64,
}

/// Source frames remembered for [`FrameStats::source`] (outputs wait for at most 3 later source
/// frames with dedup; a stand-in uses the two around it).
const KEPT: usize = 16;

/// The streaming interpolator: push source frames, pull output frames.
///
/// It runs the `analyse`, `flow`, `synth` and `post` stages on their own threads joined by
/// bounded channels. [`Interpolator::push`] never blocks for long: when the pipeline is full it
/// hands the frame back ([`Push::Full`]) and the caller pulls first. [`Interpolator::pull`]
/// blocks only while an output frame is owed for what was pushed, so a single-threaded
/// push-then-pull loop cannot deadlock. After [`Interpolator::finish`], pull drains the rest
/// and then returns `Ok(None)`. Output frames are numbered from 0 with their own times;
/// source frames are numbered by push order (the indices they carry are replaced).
///
/// With [`InterpOptions::live`] the method is the quality ladder of `brushflow live` under its
/// latency controller: a push is a frame's arrival, a pull its emission; a pull waits for an
/// owed frame only until its deadline and then returns its stand-in (the source frame, or the
/// nearer keyframe at the in-between's time; the late frame is dropped when it comes).
/// [`Interpolator::downstream_late`] passes on a consumer's lateness (a QoS event), and
/// [`Interpolator::reset`] restarts the stream at a discontinuity, keeping the controller.
pub struct Interpolator {
    input: Option<Sender<Result<Frame>>>,
    output: Receiver<Result<Frame>>,
    core: Option<Core>,
    planner: Planner,
    last_pts: Option<Rational>,
    owed: u64,
    output_rate: Rational,
    failed: bool,
    input_failed: bool,
    stats: Arc<pipeline::StageStats>,
    // What a restart needs.
    method: Arc<dyn Method>,
    timing: Timing,
    timeline: Timeline,
    queue: usize,
    // Numbering: the pipeline's source and output indices start at 0 per stream (restart);
    // the caller sees source numbers and output indices over the whole life.
    next_source: u64,
    source_base: u64,
    out_base: u64,
    last_out: Option<u64>,
    // Live control and statistics.
    ladder: Option<Arc<Ladder>>,
    clock: Arc<dyn Clock>,
    recorder: Arc<Recorder>,
    guarded: GuardedOutput,
    arrivals: VecDeque<(u64, Duration, Arc<image::RgbImage>)>,
    calibrate_with: Option<Vec<Frame>>,
    frames_in: u64,
    resets: u64,
    last_frame: Option<FrameStats>,
    budget: Option<Duration>,
    quiet: bool,
    /// Outputs owed by each of the last pushes, newest last.
    recent: VecDeque<u64>,
}

impl Interpolator {
    /// Validates `opts`, builds the method of `opts.method` (or, with [`InterpOptions::live`],
    /// the ladder topped by it) and starts the stage threads.
    pub fn new(opts: &InterpOptions, source_rate: Rational) -> Result<Self> {
        opts.validate()?;
        match &opts.live {
            None => {
                let method = opts.method.build()?;
                Self::with_method(opts, method, source_rate)
            }
            Some(live) => {
                let Timing::Factor(factor) = opts.timing else {
                    unreachable!("validated")
                };
                let mut lopts = LadderOptions {
                    factor,
                    budget: Some(live.budget),
                    pinned: live.level,
                    backend: opts.method.backend,
                    quiet: opts.method.quiet,
                    ..LadderOptions::default()
                };
                lopts.controller.top = level_of_quality(opts.method.quality);
                lopts.controller.interval = interval_of(source_rate);
                lopts.controller.trace = live.trace;
                let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
                let recorder = Arc::new(Recorder::new());
                let ladder = Arc::new(Ladder::new(lopts, clock.clone(), recorder.clone())?);
                let mut me = Self::start(
                    opts,
                    ladder.clone() as Arc<dyn Method>,
                    source_rate,
                    clock,
                    recorder,
                )?;
                if ladder.is_controlled() {
                    me.guarded = GuardedOutput::new(Some(
                        ladder.clone() as Arc<dyn pipeline::DeadlineGuard>
                    ));
                    if live.calibrate {
                        me.calibrate_with = Some(Vec::new());
                    }
                }
                me.budget = Some(live.budget);
                me.ladder = Some(ladder);
                Ok(me)
            }
        }
    }

    /// Like [`Interpolator::new`] with a method object of the caller's (`opts.method` and
    /// `opts.live` are ignored).
    pub fn with_method(
        opts: &InterpOptions,
        method: Arc<dyn Method>,
        source_rate: Rational,
    ) -> Result<Self> {
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        Self::start(opts, method, source_rate, clock, Arc::new(Recorder::new()))
    }

    fn start(
        opts: &InterpOptions,
        method: Arc<dyn Method>,
        source_rate: Rational,
        clock: Arc<dyn Clock>,
        recorder: Arc<Recorder>,
    ) -> Result<Self> {
        opts.timing.validate()?;
        opts.timeline.validate()?;
        if source_rate.is_zero() {
            return Err(Error::bad_option("source frame rate", "0 is invalid"));
        }
        let output_rate = opts.timing.output_rate(source_rate)?;
        let queue = opts.queue.clamp(1, 64);
        let timeline = Timeline {
            segment: None,
            ..opts.timeline
        };
        let (core, input, output) = pipeline::Core::spawn_plan(
            method.clone(),
            opts.timing,
            timeline,
            queue,
            pipeline::StopFlag::default(),
        )?;
        Ok(Interpolator {
            stats: core.stats(),
            input: Some(input),
            output,
            core: Some(core),
            planner: Planner::new(opts.timing),
            last_pts: None,
            owed: 0,
            output_rate,
            failed: false,
            input_failed: false,
            method,
            timing: opts.timing,
            timeline,
            queue,
            next_source: 0,
            source_base: 0,
            out_base: 0,
            last_out: None,
            ladder: None,
            clock,
            recorder,
            guarded: GuardedOutput::new(None),
            arrivals: VecDeque::new(),
            calibrate_with: None,
            frames_in: 0,
            resets: 0,
            last_frame: None,
            budget: None,
            quiet: opts.method.quiet,
            recent: VecDeque::new(),
        })
    }

    /// Frames per second of the output.
    pub fn output_rate(&self) -> Rational {
        self.output_rate
    }

    /// Work counts and busy time of the `analyse`, `flow`, `synth` and `post` stages so far
    /// (`decode` and `encode` are the caller's and stay at 0; since the last reset).
    pub fn stage_times(&self) -> Vec<pipeline::StageTime> {
        self.stats.snapshot()
    }

    /// Output frames owed for what was pushed and not yet pulled.
    pub fn owed(&self) -> u64 {
        self.owed
    }

    /// The level the next pair would get, under live control.
    pub fn level(&self) -> Option<Level> {
        self.ladder.as_ref().map(|l| l.current())
    }

    /// What happened to the frame the last pull returned.
    pub fn last_frame(&self) -> Option<FrameStats> {
        self.last_frame
    }

    /// The totals so far.
    pub fn stats(&self) -> InterpStats {
        let (down, up) = self.ladder.as_ref().map_or((0, 0), |l| l.steps());
        let s = self
            .recorder
            .summary(Duration::ZERO, down, up, self.budget.unwrap_or_default());
        InterpStats {
            frames_in: self.frames_in,
            frames_out: s.frames_out,
            deadline_misses: s.deadline_misses,
            stand_ins: s.steps.late_replaced,
            fallbacks: s.steps.fallbacks,
            levels: s.levels,
            level: self.level(),
            steps_down: down,
            steps_up: up,
            late_hints: self.ladder.as_ref().map_or(0, |l| l.late_hints()),
            p50_ms: s.end_to_end_ms.p50,
            p99_ms: s.end_to_end_ms.p99,
            resets: self.resets,
        }
    }

    /// Downstream reports that the frames it gets are `late` after their due time (a
    /// GStreamer QoS event, a player's dropped frames): under live control the next pair
    /// steps down the ladder, as after a miss. Otherwise nothing.
    pub fn downstream_late(&mut self, late: Duration) {
        if let Some(l) = &self.ladder {
            l.downstream_late(late);
        }
    }

    /// Restarts the stream (a discontinuity, a seek, a flush): what is in flight is dropped,
    /// the stage threads are restarted, and the next frame pushed starts a new stream (no
    /// in-between across the restart; its timestamps may start anywhere). Numbering, the
    /// controller, its costs and the statistics continue. To keep the frames in flight,
    /// [`Interpolator::finish`] and pull them all first.
    pub fn reset(&mut self) -> Result<()> {
        self.input = None;
        self.output = crossbeam_channel::never();
        if let Some(core) = self.core.take() {
            core.join();
        }
        let (core, input, output) = pipeline::Core::spawn_plan(
            self.method.clone(),
            self.timing,
            self.timeline,
            self.queue,
            pipeline::StopFlag::default(),
        )?;
        self.stats = core.stats();
        self.core = Some(core);
        self.input = Some(input);
        self.output = output;
        self.planner = Planner::new(self.timing);
        self.last_pts = None;
        self.owed = 0;
        self.failed = false;
        self.input_failed = false;
        self.source_base += self.next_source;
        self.next_source = 0;
        self.out_base += self.last_out.map_or(0, |l| l + 1);
        self.last_out = None;
        let guard = self.guarded.is_guarded();
        self.guarded = GuardedOutput::new(
            guard
                .then(|| self.ladder.clone())
                .flatten()
                .map(|l| l as Arc<dyn pipeline::DeadlineGuard>),
        );
        self.arrivals.clear();
        self.recent.clear();
        if let Some(l) = &self.ladder {
            l.restart_stream();
        }
        if let Some(c) = &mut self.calibrate_with {
            c.clear();
        }
        self.resets += 1;
        Ok(())
    }

    /// Pushes the next source frame (timestamps must increase). When a stage has failed the
    /// frame is dropped and the input ends; [`Interpolator::pull`] then returns the outputs
    /// before the failure and then the error.
    pub fn push(&mut self, frame: Frame) -> Result<Push> {
        if self.input.is_none() {
            if self.input_failed {
                return Ok(Push::Accepted);
            }
            return Err(Error::Usage("push after finish"));
        }
        if let Some(first) = &mut self.calibrate_with {
            // Live: the first pair times the ladder's levels before it streams (the frames
            // arrive when calibration is done).
            if let Some(f0) = first.last() {
                if frame.pts <= f0.pts {
                    return Err(Error::format(
                        "source",
                        format!(
                            "timestamps must increase (got {} s after {} s)",
                            frame.pts, f0.pts
                        ),
                    ));
                }
            }
            first.push(frame);
            if first.len() < 2 {
                return Ok(Push::Accepted);
            }
            let frames = std::mem::take(first);
            self.calibrate_with = None;
            if let Some(l) = &self.ladder {
                let start = l.calibrate(&frames[0].to_f32(), &frames[1].to_f32())?;
                if !self.quiet {
                    eprintln!("brushflow: calibrated, starting at {}", start.name());
                }
            }
            let mut frames = frames.into_iter();
            let f0 = frames.next().expect("two frames");
            let f1 = frames.next().expect("two frames");
            return match self.push_now(f0)? {
                Push::Accepted => self.push_now(f1),
                Push::Full(_) => Err(Error::Internal("a first frame met a full pipeline")),
            };
        }
        self.push_now(frame)
    }

    fn push_now(&mut self, mut frame: Frame) -> Result<Push> {
        let Some(input) = &self.input else {
            return Ok(Push::Accepted);
        };
        let mut planner = self.planner.clone();
        // The in-betweens after the previous frame, and this frame's own output: the pipeline
        // emits each source frame as soon as it arrives.
        let mut new_owed = match self.last_pts {
            Some(p0) => planner.interval_from(p0, frame.pts, true)?.len() as u64,
            None => 0,
        };
        new_owed += planner.last(frame.pts).is_some() as u64;
        let pts = frame.pts;
        let index = self.next_source;
        let original_index = frame.index;
        frame.index = index;
        let now = self.clock.now();
        // Recorded before the frame goes in: its outputs' deadlines start here.
        if let Some(l) = &self.ladder {
            l.keep_frame(&frame);
            l.arrived(index, now);
        }
        let rgb = frame.rgb.clone();
        let sent = if self.owed == 0 {
            // Nothing owed: every frame in flight drains without the caller, so blocking is safe.
            input.send(Ok(frame)).map_err(|_| ())
        } else {
            match input.try_send(Ok(frame)) {
                Ok(()) => Ok(()),
                Err(TrySendError::Full(Ok(mut f))) => {
                    f.index = original_index;
                    return Ok(Push::Full(f));
                }
                Err(_) => Err(()),
            }
        };
        if sent.is_err() {
            // A stage has failed and closed the input. Its error is queued behind the outputs
            // before it, so end the input here and let `pull` deliver both in order.
            self.input = None;
            self.input_failed = true;
            return Ok(Push::Accepted);
        }
        self.arrivals.push_back((index, now, rgb));
        while self.arrivals.len() > KEPT {
            self.arrivals.pop_front();
        }
        self.recent.push_back(new_owed);
        while self.recent.len() > 64 {
            self.recent.pop_front();
        }
        self.next_source += 1;
        self.frames_in += 1;
        self.planner = planner;
        self.last_pts = Some(pts);
        self.owed += new_owed;
        Ok(Push::Accepted)
    }

    /// Ends the input (every output is owed already: the last source frame's went with it).
    /// A live interpolator still waiting for its second frame to calibrate pushes the first
    /// uncalibrated.
    pub fn finish(&mut self) {
        if let Some(first) = self.calibrate_with.take() {
            for f in first {
                // One frame, nothing owed: it cannot meet a full pipeline.
                let _ = self.push_now(f);
            }
        }
        self.input.take();
    }

    /// The next output frame: blocks while one is owed (or, after [`Interpolator::finish`],
    /// until the pipeline has drained); `Ok(None)` when more input is needed or all is done.
    /// Under live control an owed frame is waited for until its deadline, then its stand-in
    /// is returned. With held-frame detection ([`InterpOptions::timeline`]), outputs owed by
    /// the last `max_hold + 1` pushes may wait for later frames: pull does not block for those.
    pub fn pull(&mut self) -> Result<Option<Frame>> {
        self.pull_behind(0)
    }

    /// [`Interpolator::pull`] that blocks only for outputs owed by pushes before the last
    /// `recent` ones (those of the last `recent` pushes are returned when ready, without
    /// waiting): a live caller keeps the newest pairs in flight while it waits for the older
    /// ones (`pull_behind(1)` after each push: one pair computing while the next frame comes).
    pub fn pull_behind(&mut self, recent: usize) -> Result<Option<Frame>> {
        self.pull_until(recent, None)
    }

    /// [`Interpolator::pull_behind`] that also waits for the outputs of the last `recent`
    /// pushes, but no later than `until` (`Ok(None)` then): a live caller that is called again
    /// at the next frame's arrival waits until just before it, so an in-between leaves as soon
    /// as it is made.
    pub fn pull_until(
        &mut self,
        recent: usize,
        until: Option<std::time::Instant>,
    ) -> Result<Option<Frame>> {
        // Held-frame outputs wait for the next drawing: without deadlines, waiting for them
        // could wait for input that only the caller can give. Under a deadline guard a wait
        // ends at the frame's deadline (its stand-in), so nothing is exempt.
        let held = match (self.timeline.dedup, self.guarded.is_guarded()) {
            (Some(d), false) => d.max_hold.saturating_add(1),
            _ => 0,
        };
        let window = recent + held;
        loop {
            if self.failed {
                return Ok(None);
            }
            let young: u64 = self.recent.iter().rev().take(window).sum();
            let firm = self.owed > young;
            let next = self.last_out.map_or(0, |l| l + 1);
            let item = if firm || self.input.is_none() {
                match self
                    .guarded
                    .next(&self.output, (self.owed > 0).then_some(next))
                {
                    Some((item, stand_in)) => Ready::Item(item, stand_in),
                    None => Ready::Done,
                }
            } else if let (Some(u), true) = (until, self.owed > 0) {
                self.guarded.next_until(&self.output, Some(next), u)
            } else {
                self.guarded
                    .try_next(&self.output, (self.owed > 0).then_some(next))
            };
            match self.take(item)? {
                Taken::Frame(f) => return Ok(Some(f)),
                Taken::Nothing => return Ok(None),
                Taken::Again => continue,
            }
        }
    }

    /// The next output frame if one is ready now (or an owed frame's deadline has come: its
    /// stand-in), without blocking.
    pub fn try_pull(&mut self) -> Result<Option<Frame>> {
        loop {
            if self.failed {
                return Ok(None);
            }
            let next = (self.owed > 0).then(|| self.last_out.map_or(0, |l| l + 1));
            let item = self.guarded.try_next(&self.output, next);
            match self.take(item)? {
                Taken::Frame(f) => return Ok(Some(f)),
                Taken::Nothing => return Ok(None),
                Taken::Again => continue,
            }
        }
    }

    fn take(&mut self, item: Ready) -> Result<Taken> {
        match item {
            Ready::Item(Ok(mut f), stand_in) => {
                if self.owed == 0 {
                    // Nothing is owed: a frame that is not one (cannot happen) is not returned.
                    return Ok(Taken::Again);
                }
                self.owed -= 1;
                self.last_out = Some(f.index);
                let stats = self.account(&f, stand_in);
                f.index += self.out_base;
                self.last_frame = Some(FrameStats {
                    index: f.index,
                    ..stats
                });
                Ok(Taken::Frame(f))
            }
            Ready::Item(Err(e), _) => {
                self.failed = true;
                Err(e)
            }
            Ready::Empty => Ok(Taken::Nothing),
            Ready::Done => {
                // All stages have ended (only after finish, or after an error).
                if let Some(core) = self.core.take() {
                    core.join();
                }
                Ok(Taken::Nothing)
            }
        }
    }

    /// Latency, deadline and level of the output frame `f` (stream-local index) as it leaves.
    fn account(&mut self, f: &Frame, stand_in: bool) -> FrameStats {
        let emitted = self.guarded.is_guarded() || self.ladder.is_some();
        let t0 = self.clock.now();
        let (latency, missed, level) = match &self.ladder {
            Some(l) => {
                let latency = l.emitted(f.index);
                let missed = self.budget.is_some_and(|b| latency > b);
                (latency, missed, l.level_of(f.index))
            }
            None => {
                let latency = match self.timing {
                    Timing::Factor(n) => {
                        let (k, j) = (f.index / n as u64, f.index % n as u64);
                        let reference = if j == 0 { k } else { k + 1 };
                        self.arrivals
                            .iter()
                            .find(|(i, _, _)| *i == reference)
                            .map(|(_, at, _)| t0.saturating_sub(*at))
                            .unwrap_or_default()
                    }
                    Timing::Fps(_) => Duration::ZERO,
                };
                self.recorder.emitted(latency, false);
                (latency, false, None)
            }
        };
        if emitted {
            self.guarded.wrote(self.clock.now().saturating_sub(t0));
        }
        let source = self
            .arrivals
            .iter()
            .find(|(_, _, rgb)| Arc::ptr_eq(rgb, &f.rgb))
            .map(|(i, _, _)| self.source_base + i);
        FrameStats {
            index: f.index,
            source,
            latency,
            missed,
            stand_in,
            level,
        }
    }

    /// An iterator of output frames over a source of frames (it pushes and pulls for you).
    /// A source error is returned after the outputs of the frames before it.
    pub fn frames<I>(self, source: I) -> Frames<I>
    where
        I: Iterator<Item = Result<Frame>>,
    {
        Frames {
            interp: self,
            source,
            pending: None,
            source_error: None,
            source_done: false,
            done: false,
        }
    }
}

/// What one received item became.
enum Taken {
    Frame(Frame),
    Nothing,
    Again,
}

impl Drop for Interpolator {
    fn drop(&mut self) {
        // Closing both ends makes every stage thread return: the first one waiting on input
        // sees the end, any one waiting to send sees the closed output.
        self.input = None;
        self.output = crossbeam_channel::never();
        if let Some(core) = self.core.take() {
            core.join();
        }
    }
}

/// Iterator returned by [`Interpolator::frames`].
pub struct Frames<I> {
    interp: Interpolator,
    source: I,
    pending: Option<Frame>,
    source_error: Option<Error>,
    source_done: bool,
    done: bool,
}

impl<I: Iterator<Item = Result<Frame>>> Frames<I> {
    fn fail(&mut self, e: Error) -> Option<Result<Frame>> {
        self.done = true;
        Some(Err(e))
    }
}

impl<I: Iterator<Item = Result<Frame>>> Iterator for Frames<I> {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        if self.done {
            return None;
        }
        loop {
            if let Some(f) = self.pending.take() {
                match self.interp.push(f) {
                    Ok(Push::Accepted) => {
                        if self.interp.input.is_none() {
                            // A stage failed: stop reading, drain, then report.
                            self.source_done = true;
                        }
                    }
                    Ok(Push::Full(f)) => {
                        // Full only happens while outputs are owed: pull one first.
                        self.pending = Some(f);
                        match self.interp.pull() {
                            Ok(Some(out)) => return Some(Ok(out)),
                            Ok(None) => continue,
                            Err(e) => return self.fail(e),
                        }
                    }
                    Err(e) => return self.fail(e),
                }
            }
            // Deliver what is ready before reading more.
            match self.interp.try_pull() {
                Ok(Some(out)) => return Some(Ok(out)),
                Ok(None) => {}
                Err(e) => return self.fail(e),
            }
            if self.source_done {
                self.interp.finish();
                return match self.interp.pull() {
                    Ok(Some(out)) => Some(Ok(out)),
                    Ok(None) => {
                        self.done = true;
                        self.source_error.take().map(Err)
                    }
                    Err(e) => self.fail(e),
                };
            }
            match self.source.next() {
                Some(Ok(f)) => self.pending = Some(f),
                Some(Err(e)) => {
                    self.source_error = Some(e);
                    self.source_done = true;
                }
                None => self.source_done = true,
            }
        }
    }
}
