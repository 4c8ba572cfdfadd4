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

use std::sync::Arc;

use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};

use crate::frame::{Frame, Rational};
use crate::pipeline::{self, Core};
use crate::{Error, Result};

pub use crate::method::{
    interpolate_pair, KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState,
};
pub use crate::methods::{MethodKind, MethodSpec, METHODS};
pub use crate::pipeline::timing::{Planner, Slot, Timing, MAX_FACTOR};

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
}

impl Default for InterpOptions {
    fn default() -> Self {
        InterpOptions {
            method: MethodSpec::default(),
            timing: Timing::default(),
            queue: 4,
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

    /// Preset: the best settings.
    pub fn best() -> Self {
        InterpOptions {
            method: MethodSpec::new(MethodKind::Composite, Quality::Best),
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
        self.method.validate()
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

/// The streaming interpolator: push source frames, pull output frames.
///
/// It runs the `analyse`, `flow`, `synth` and `post` stages on their own threads joined by
/// bounded channels. [`Interpolator::push`] never blocks for long: when the pipeline is full it
/// hands the frame back ([`Push::Full`]) and the caller pulls first. [`Interpolator::pull`]
/// blocks only while an output frame is owed for what was pushed, so a single-threaded
/// push-then-pull loop cannot deadlock. After [`Interpolator::finish`], pull drains the rest
/// and then returns `Ok(None)`. Output frames are numbered from 0 with their own times.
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
}

impl Interpolator {
    /// Validates `opts`, builds the method of `opts.method` and starts the stage threads.
    pub fn new(opts: &InterpOptions, source_rate: Rational) -> Result<Self> {
        opts.validate()?;
        let method = opts.method.build()?;
        Self::with_method(opts, method, source_rate)
    }

    /// Like [`Interpolator::new`] with a method object of the caller's (`opts.method` is
    /// ignored).
    pub fn with_method(
        opts: &InterpOptions,
        method: Arc<dyn Method>,
        source_rate: Rational,
    ) -> Result<Self> {
        opts.timing.validate()?;
        if source_rate.is_zero() {
            return Err(Error::bad_option("source frame rate", "0 is invalid"));
        }
        let output_rate = opts.timing.output_rate(source_rate)?;
        let (core, input, output) = pipeline::Core::spawn(
            method,
            opts.timing,
            opts.queue.clamp(1, 64),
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
        })
    }

    /// Frames per second of the output.
    pub fn output_rate(&self) -> Rational {
        self.output_rate
    }

    /// Work counts and busy time of the `analyse`, `flow`, `synth` and `post` stages so far
    /// (`decode` and `encode` are the caller's and stay at 0).
    pub fn stage_times(&self) -> Vec<pipeline::StageTime> {
        self.stats.snapshot()
    }

    /// Output frames owed for what was pushed and not yet pulled.
    pub fn owed(&self) -> u64 {
        self.owed
    }

    /// Pushes the next source frame (timestamps must increase). When a stage has failed the
    /// frame is dropped and the input ends; [`Interpolator::pull`] then returns the outputs
    /// before the failure and then the error.
    pub fn push(&mut self, frame: Frame) -> Result<Push> {
        let Some(input) = &self.input else {
            if self.input_failed {
                return Ok(Push::Accepted);
            }
            return Err(Error::Usage("push after finish"));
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
        let sent = if self.owed == 0 {
            // Nothing owed: every frame in flight drains without the caller, so blocking is safe.
            input.send(Ok(frame)).map_err(|_| ())
        } else {
            match input.try_send(Ok(frame)) {
                Ok(()) => Ok(()),
                Err(TrySendError::Full(Ok(f))) => return Ok(Push::Full(f)),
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
        self.planner = planner;
        self.last_pts = Some(pts);
        self.owed += new_owed;
        Ok(Push::Accepted)
    }

    /// Ends the input (every output is owed already: the last source frame's went with it).
    pub fn finish(&mut self) {
        self.input.take();
    }

    /// The next output frame: blocks while one is owed (or, after [`Interpolator::finish`],
    /// until the pipeline has drained); `Ok(None)` when more input is needed or all is done.
    pub fn pull(&mut self) -> Result<Option<Frame>> {
        if self.failed {
            return Ok(None);
        }
        let item = if self.owed > 0 || self.input.is_none() {
            self.output.recv().map_err(|_| TryRecvError::Disconnected)
        } else {
            self.output.try_recv()
        };
        self.take(item)
    }

    /// The next output frame if one is ready now, without blocking.
    pub fn try_pull(&mut self) -> Result<Option<Frame>> {
        if self.failed {
            return Ok(None);
        }
        let item = self.output.try_recv();
        self.take(item)
    }

    fn take(
        &mut self,
        item: std::result::Result<Result<Frame>, TryRecvError>,
    ) -> Result<Option<Frame>> {
        match item {
            Ok(Ok(f)) => {
                self.owed = self.owed.saturating_sub(1);
                Ok(Some(f))
            }
            Ok(Err(e)) => {
                self.failed = true;
                Err(e)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => {
                // All stages have ended (only after finish, or after an error).
                if let Some(core) = self.core.take() {
                    core.join();
                }
                Ok(None)
            }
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
