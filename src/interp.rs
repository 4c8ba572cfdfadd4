//! The public interpolation API: [`Method`], the method registry, timing, and the push/pull
//! [`Interpolator`].
//!
//! Takes source [`Frame`]s in presentation order and gives output frames: every source frame
//! whose time is an output time passes through unchanged (bit-exact), and every other output
//! time `T` between source frames at `p0 < p1` is synthesized at `t = (T - p0) / (p1 - p0)` in
//! (0, 1), computed from the timestamps ([`Timing`]). The per-pair work is a [`Method`], whose
//! hooks the pipeline stages call: `analyse` (stage A, once per keyframe, cached: each keyframe
//! serves two pairs), `flow` (stage B, once per pair), `synth` (stages C-E, once per output
//! frame, with per-stream state for temporal rigidity) and `post` (stage F). The only method
//! implemented here is `blend`, a plain cross-fade `(1 - t) I0 + t I1`: a baseline for
//! comparisons, not the product; the paper's method plugs in through [`method_by_name`].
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

use std::any::Any;
use std::sync::Arc;

use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};

use crate::frame::{Frame, GrayF32, Rational, RgbF32};
use crate::pipeline::{self, Core};
use crate::{Error, Result};

/// Per-keyframe state made by [`Method::analyse`] (e.g. stroke fields), shared by two pairs.
pub type KeyState = Arc<dyn Any + Send + Sync>;
/// Per-pair state made by [`Method::flow`] (e.g. bidirectional flow and masks).
pub type PairState = Arc<dyn Any + Send + Sync>;

/// An analysed keyframe.
pub struct Keyframe {
    /// Source frame index.
    pub index: u64,
    /// Presentation time (seconds).
    pub pts: Rational,
    /// The f32 working form of the frame.
    pub image: Arc<RgbF32>,
    /// What [`Method::analyse`] returned for it.
    pub state: KeyState,
}

/// Two consecutive keyframes and what [`Method::flow`] computed for them.
pub struct Pair {
    /// The earlier keyframe (t = 0).
    pub k0: Arc<Keyframe>,
    /// The later keyframe (t = 1).
    pub k1: Arc<Keyframe>,
    /// What [`Method::flow`] returned.
    pub state: PairState,
}

/// Mutable state of one output stream, owned by the `synth` stage and handed to every
/// [`Method::synth`] call in output order (e.g. the previous output for temporal rigidity).
#[derive(Default)]
pub struct StreamState {
    slot: Option<Box<dyn Any + Send>>,
}

impl StreamState {
    /// The state of type `T`, created by `init` on first use (or when a different type was
    /// stored before).
    pub fn get_or_insert_with<T: Any + Send>(&mut self, init: impl FnOnce() -> T) -> &mut T {
        if !self.slot.as_ref().is_some_and(|s| s.is::<T>()) {
            self.slot = Some(Box::new(init()));
        }
        self.slot
            .as_mut()
            .and_then(|s| s.downcast_mut::<T>())
            .expect("slot holds T")
    }

    /// Forgets the stored state.
    pub fn clear(&mut self) {
        self.slot = None;
    }
}

/// An interpolation method: the per-keyframe, per-pair and per-frame work, called by the
/// pipeline stages of the same names. Implementations are shared between threads (`&self`
/// everywhere); each hook sees images of one size, shape (height, width, 3), values in [0, 1].
///
/// Call order for a stream: `analyse` for every keyframe in order; `flow(k0, k1)` for each
/// consecutive pair that has outputs between them; then `synth` and `post` for each output
/// time of that pair in increasing `t`, pairs in order. Errors are reported with the stage and
/// frame; a panic in a hook is caught and reported the same way.
pub trait Method: Send + Sync {
    /// The registry name (`blend`, ...).
    fn name(&self) -> &str;

    /// Stage A (`analyse`): per-keyframe analysis, cached for both pairs the keyframe is in.
    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        let _ = frame;
        Ok(Arc::new(()))
    }

    /// Stage B (`flow`): per-pair work (motion, masks).
    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let _ = (k0, k1);
        Ok(Arc::new(()))
    }

    /// Stages C-E (`synth`): the in-between at `t` in (0, 1).
    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32>;

    /// Stage F (`post`): post-processing of a synthesized frame.
    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        let _ = (pair, t);
        Ok(img)
    }

    /// Whether the method interpolates an alpha channel through the `*_alpha` hooks below
    /// (default `false`: RGBA sources then lose their alpha, with one warning). A method that
    /// does gets, for keyframes with alpha, the colour premultiplied by the alpha.
    fn interpolates_alpha(&self) -> bool {
        false
    }

    /// Stage A for a keyframe with alpha: `premultiplied` is colour x alpha, `alpha` the
    /// straight alpha in [0, 1], shape (height, width). Default: [`Method::analyse`] of the
    /// premultiplied colour (the alpha is not kept).
    fn analyse_alpha(&self, premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        let _ = alpha;
        self.analyse(premultiplied)
    }

    /// Stages C-E for a pair of which at least one keyframe has alpha (a keyframe without
    /// counts as opaque): the premultiplied in-between and its alpha at `t`. Default: an
    /// error (only called when [`Method::interpolates_alpha`] is true).
    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        let _ = (pair, t, stream);
        Err(Error::invalid(format!(
            "method `{}` does not interpolate alpha",
            self.name()
        )))
    }

    /// Stage F for an RGBA in-between (premultiplied colour and alpha). Default:
    /// [`Method::post`] on the colour, the alpha unchanged.
    fn post_alpha(
        &self,
        pair: &Pair,
        img: RgbF32,
        alpha: GrayF32,
        t: f64,
    ) -> Result<(RgbF32, GrayF32)> {
        Ok((self.post(pair, img, t)?, alpha))
    }
}

/// Quality preset passed to the method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Quality {
    /// Fastest settings.
    Fast,
    /// The default trade-off.
    #[default]
    Balanced,
    /// Best quality, slowest.
    Best,
}

/// A registered method: its name and one line of help.
#[derive(Clone, Copy, Debug)]
pub struct MethodInfo {
    /// Name used by `--method`.
    pub name: &'static str,
    /// One line for `--help`.
    pub help: &'static str,
}

/// Every method [`method_by_name`] knows, in `--help` order.
pub const METHODS: &[MethodInfo] = &[
    MethodInfo {
        name: "composite",
        help: "the default: stroke-preserving flow compositing with post-processing",
    },
    MethodInfo {
        name: "learned",
        help: "composite refined by the small learned network (models/brushflow-refine-v1.onnx, --model)",
    },
    MethodInfo {
        name: "warp",
        help: "plain flow blending (both keyframes warped to t, averaged): a baseline",
    },
    MethodInfo {
        name: "blend",
        help: "plain cross-fade (1-t)*I0 + t*I1: a baseline for comparison, not the product",
    },
];

/// Builds the method registered as `name` with the quality preset.
pub fn method_by_name(name: &str, quality: Quality) -> Result<Arc<dyn Method>> {
    method_by_name_with(name, quality, "")
}

/// [`method_by_name`] with an `--ablate` list for `composite` (comma-separated steps to switch
/// off: `stroke-targets`, `select`, `aa`, `histmatch`, `rigidity`).
pub fn method_by_name_with(name: &str, quality: Quality, ablate: &str) -> Result<Arc<dyn Method>> {
    method_by_name_full(name, quality, ablate, None, crate::gpu::process_backend())
}

/// [`method_by_name_with`] with the ONNX file of `learned` (`--model`; None = the shipped one).
pub fn method_by_name_model(
    name: &str,
    quality: Quality,
    ablate: &str,
    model: Option<&std::path::Path>,
) -> Result<Arc<dyn Method>> {
    method_by_name_full(name, quality, ablate, model, crate::gpu::process_backend())
}

/// [`method_by_name_with`] on an explicit compute backend (`--backend`; only `composite` and
/// `warp` have a GPU path, the other methods ignore it).
pub fn method_by_name_on(
    name: &str,
    quality: Quality,
    ablate: &str,
    backend: crate::gpu::Backend,
) -> Result<Arc<dyn Method>> {
    method_by_name_full(name, quality, ablate, None, backend)
}

/// Every method option at once: `--ablate`, `--model` and `--backend`.
pub fn method_by_name_full(
    name: &str,
    quality: Quality,
    ablate: &str,
    model: Option<&std::path::Path>,
    backend: crate::gpu::Backend,
) -> Result<Arc<dyn Method>> {
    if model.is_some() && name != "learned" {
        return Err(Error::invalid(format!(
            "--model applies to the learned method only, not `{name}`"
        )));
    }
    if name != "composite" && !ablate.is_empty() {
        return Err(Error::invalid(format!(
            "--ablate applies to the composite method only, not `{name}`"
        )));
    }
    match name {
        "composite" | "warp" => crate::methods::build_with_backend(name, quality, ablate, backend),
        "learned" => crate::model::build_with_backend(quality, model, backend),
        "blend" => {
            let _ = quality; // the cross-fade has no settings
            Ok(Arc::new(Blend))
        }
        _ => Err(Error::invalid(format!(
            "unknown method `{name}` (expected one of: {})",
            METHODS
                .iter()
                .map(|m| m.name)
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// The cross-fade baseline: `I_t = (1 - t) I0 + t I1`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Blend;

impl Method for Blend {
    fn name(&self) -> &str {
        "blend"
    }

    fn synth(&self, pair: &Pair, t: f64, _stream: &mut StreamState) -> Result<RgbF32> {
        let t = t as f32;
        let (a, b) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
        if a.dim() != b.dim() {
            return Err(Error::invalid(format!(
                "blend: keyframes differ in shape ({:?} vs {:?})",
                a.dim(),
                b.dim()
            )));
        }
        Ok(ndarray::Zip::from(a)
            .and(b)
            .map_collect(|&x, &y| (1.0 - t) * x + t * y))
    }

    fn interpolates_alpha(&self) -> bool {
        true
    }

    fn analyse_alpha(&self, _premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        Ok(alpha)
    }

    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        // The premultiplied colour and the alpha cross-faded alike; no alpha = opaque.
        let img = self.synth(pair, t, stream)?;
        let (h, w, _) = pair.k0.image.dim();
        let alpha_of = |k: &Keyframe| {
            k.state
                .downcast_ref::<GrayF32>()
                .cloned()
                .unwrap_or_else(|| GrayF32::ones((h, w)))
        };
        let (a0, a1) = (alpha_of(&pair.k0), alpha_of(&pair.k1));
        let t = t as f32;
        let a = ndarray::Zip::from(&a0)
            .and(&a1)
            .map_collect(|&x, &y| (1.0 - t) * x + t * y);
        Ok((img, a))
    }
}

/// Runs one pair through a method directly (no threads): analyse both, flow, synth, post.
pub fn interpolate_pair(method: &dyn Method, a: &RgbF32, b: &RgbF32, t: f64) -> Result<RgbF32> {
    if a.dim() != b.dim() {
        return Err(Error::invalid(format!(
            "the two frames differ in size: {}x{} and {}x{}",
            a.dim().1,
            a.dim().0,
            b.dim().1,
            b.dim().0
        )));
    }
    if !(0.0..=1.0).contains(&t) || !t.is_finite() {
        return Err(Error::invalid(format!("t = {t} is outside [0, 1]")));
    }
    let key = |index: u64, img: &RgbF32| -> Result<Arc<Keyframe>> {
        Ok(Arc::new(Keyframe {
            index,
            pts: Rational::from_int(index),
            image: Arc::new(img.clone()),
            state: method.analyse(img)?,
        }))
    };
    let (k0, k1) = (key(0, a)?, key(1, b)?);
    let state = method.flow(&k0, &k1)?;
    let pair = Pair { k0, k1, state };
    let img = method.synth(&pair, t, &mut StreamState::default())?;
    method.post(&pair, img, t)
}

// ---------------------------------------------------------------------------------------------
// Timing
// ---------------------------------------------------------------------------------------------

/// Largest accepted `--factor`.
pub const MAX_FACTOR: u32 = 1024;

/// How output times are chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Timing {
    /// `N` outputs per source interval: the source frame and `N - 1` in-betweens at `k / N`.
    Factor(u32),
    /// A target rate `R`: outputs at `first_pts + n / R`, for every such time up to the last
    /// source frame.
    Fps(Rational),
}

impl Default for Timing {
    fn default() -> Self {
        Timing::Factor(2)
    }
}

impl Timing {
    /// Checks the values (factor in 1..=[`MAX_FACTOR`], rate > 0).
    pub fn validate(&self) -> Result<()> {
        match *self {
            Timing::Factor(n) if n == 0 || n > MAX_FACTOR => Err(Error::invalid(format!(
                "factor {n} is out of range (expected 1 to {MAX_FACTOR})"
            ))),
            Timing::Fps(r) if r.is_zero() => Err(Error::invalid(
                "target frame rate 0 is invalid (expected > 0)",
            )),
            _ => Ok(()),
        }
    }

    /// The output frame rate for a source rate.
    pub fn output_rate(&self, source_rate: Rational) -> Result<Rational> {
        match *self {
            Timing::Factor(n) => source_rate
                .checked_mul(Rational::from_int(n as u64))
                .ok_or_else(|| Error::invalid("output frame rate overflows")),
            Timing::Fps(r) => Ok(r),
        }
    }
}

/// One output frame planned between two source frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    /// Output index (0-based).
    pub index: u64,
    /// Output presentation time.
    pub pts: Rational,
    /// Position between the two source frames; exactly 0 for a pass-through of the earlier one.
    pub t: f64,
    /// True when this output is the earlier source frame itself.
    pub pass: bool,
}

/// Turns source timestamps into output slots (see [`Timing`]).
#[derive(Clone, Debug)]
pub struct Planner {
    timing: Timing,
    first: Option<Rational>,
    next: u64,
}

impl Planner {
    /// A planner for a validated timing.
    pub fn new(timing: Timing) -> Planner {
        Planner {
            timing,
            first: None,
            next: 0,
        }
    }

    /// A planner that continues a whole run's numbering at source frame `index` (time `pts`),
    /// for a stream whose source times start at 0: output `n` is at `n / R` (`Fps(R)`), and
    /// `Factor(n)` numbers `n` outputs per source interval before it.
    pub fn resume(timing: Timing, index: u64, pts: Rational) -> Planner {
        let next = match timing {
            Timing::Factor(n) => index.saturating_mul(n as u64),
            Timing::Fps(rate) => pts.checked_mul(rate).map_or(0, |v| v.ceil()),
        };
        Planner {
            timing,
            first: Some(Rational::ZERO),
            next,
        }
    }

    /// Output slots with times in `[p0, p1)`, for consecutive source frames at `p0 < p1`.
    pub fn interval(&mut self, p0: Rational, p1: Rational) -> Result<Vec<Slot>> {
        self.interval_from(p0, p1, false)
    }

    /// [`Planner::interval`], where `passed` says that the slot at `p0` itself (if it is an
    /// output time) was already taken by [`Planner::last`] (a stream that emits each source
    /// frame as it arrives): the slots are then those in `(p0, p1)`. (`Fps` numbering has
    /// already moved past the slot at `p0` then; `Factor` skips its first slot.)
    pub fn interval_from(&mut self, p0: Rational, p1: Rational, passed: bool) -> Result<Vec<Slot>> {
        if p1 <= p0 {
            return Err(Error::invalid(format!(
                "source timestamps must increase (got {p1} s after {p0} s)"
            )));
        }
        let first = *self.first.get_or_insert(p0);
        let span = p1.checked_sub(p0).expect("p1 > p0");
        let overflow = || Error::invalid("timestamp arithmetic overflows");
        let mut slots = Vec::new();
        match self.timing {
            Timing::Factor(n) => {
                for k in (passed as u64)..n as u64 {
                    let frac = Rational::new(k, n as u64).expect("n > 0");
                    let pts = p0
                        .checked_add(span.checked_mul(frac).ok_or_else(overflow)?)
                        .ok_or_else(overflow)?;
                    slots.push(Slot {
                        index: self.next,
                        pts,
                        t: frac.to_f64(),
                        pass: k == 0,
                    });
                    self.next += 1;
                }
            }
            Timing::Fps(rate) => loop {
                let pts = first
                    .checked_add(
                        Rational::from_int(self.next)
                            .checked_div(rate)
                            .ok_or_else(overflow)?,
                    )
                    .ok_or_else(overflow)?;
                if pts >= p1 {
                    break;
                }

                // Times before p0 cannot happen: intervals are contiguous from `first`.
                let off = pts.checked_sub(p0).ok_or_else(overflow)?;
                let t = off.checked_div(span).ok_or_else(overflow)?;
                slots.push(Slot {
                    index: self.next,
                    pts,
                    t: t.to_f64(),
                    pass: t.is_zero(),
                });
                self.next += 1;
            },
        }
        Ok(slots)
    }

    /// The slot of the source frame at `p_last` itself, when it is an output time: the last
    /// source frame of a stream, or (with [`Planner::interval_from`]) each one as it arrives.
    pub fn last(&mut self, p_last: Rational) -> Option<Slot> {
        let first = *self.first.get_or_insert(p_last);
        let hit = match self.timing {
            Timing::Factor(_) => Some(p_last),
            Timing::Fps(rate) => Rational::from_int(self.next)
                .checked_div(rate)
                .and_then(|d| first.checked_add(d))
                .filter(|&pts| pts == p_last),
        };
        hit.map(|pts| {
            let s = Slot {
                index: self.next,
                pts,
                t: 0.0,
                pass: true,
            };
            self.next += 1;
            s
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Options and the Interpolator
// ---------------------------------------------------------------------------------------------

/// Options of an [`Interpolator`]; checked by [`InterpOptions::validate`] before any work.
#[derive(Clone, Debug, PartialEq)]
pub struct InterpOptions {
    /// Registry name of the method (see [`METHODS`]). Default `composite`.
    pub method: String,
    /// Quality preset handed to the method. Default `balanced`.
    pub quality: Quality,
    /// Steps of `composite` switched off (`--ablate`), comma-separated; empty = none.
    pub ablate: String,
    /// Output times. Default `Factor(2)`.
    pub timing: Timing,
    /// Capacity of each channel between stages (frames in flight per stage), 1..=64. Default 4.
    pub queue: usize,
    /// Compute backend of `composite` / `warp` (`--backend`). Default [`Backend::Cpu`](crate::gpu::Backend).
    pub backend: crate::gpu::Backend,
}

impl Default for InterpOptions {
    fn default() -> Self {
        InterpOptions {
            method: "composite".into(),
            quality: Quality::Balanced,
            ablate: String::new(),
            timing: Timing::default(),
            queue: 4,
            backend: crate::gpu::Backend::Cpu,
        }
    }
}

impl InterpOptions {
    /// Preset: the fastest settings.
    pub fn fast() -> Self {
        InterpOptions {
            quality: Quality::Fast,
            ..Default::default()
        }
    }

    /// Preset: the best settings.
    pub fn best() -> Self {
        InterpOptions {
            quality: Quality::Best,
            ..Default::default()
        }
    }

    /// Checks every field; the error names the field and the allowed values.
    pub fn validate(&self) -> Result<()> {
        self.timing.validate()?;
        if !(1..=64).contains(&self.queue) {
            return Err(Error::invalid(format!(
                "queue {} is out of range (expected 1 to 64)",
                self.queue
            )));
        }
        if !METHODS.iter().any(|m| m.name == self.method) {
            method_by_name_with(&self.method, self.quality, &self.ablate)?;
        }
        Ok(())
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
    /// Validates `opts`, builds the method from the registry and starts the stage threads.
    pub fn new(opts: &InterpOptions, source_rate: Rational) -> Result<Self> {
        opts.validate()?;
        let method = method_by_name_on(&opts.method, opts.quality, &opts.ablate, opts.backend)?;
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
            return Err(Error::invalid("source frame rate 0 is invalid"));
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
            return Err(Error::invalid("push after finish"));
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
