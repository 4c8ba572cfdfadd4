//! The quality ladder as one [`Method`]: every level of `DESIGN.md` behind the pipeline's hooks,
//! chosen per keyframe pair by the latency [`Controller`] (or pinned to one level), with every
//! hook timed into a [`Recorder`].
//!
//! Takes the budget, the output factor, a [`Clock`] and the arrival time of each source frame
//! ([`Ladder::arrived`], called by the source side); gives in-betweens at the level the
//! controller picked, and, for each emitted output frame ([`Ladder::emitted`], called by the sink
//! side), its end-to-end latency: from the arrival of the pair's later keyframe (source frames:
//! their own arrival) to emission. A pair whose work at its level would end after its
//! in-betweens' deadline (a backlog) is made at the best lower level whose measured cost ends in
//! time, or by `repeat` when none does; a frame whose level would miss its deadline by the
//! level's recent synthesis time is made by `repeat` instead (both counted as fallbacks of the
//! level to the controller, the repeats also as last-moment repeats). [`HalfRes`] runs a
//! method at half the working resolution (2x2 box downscale, bilinear upscale). No paper
//! equation lives here.

use std::collections::{BTreeMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use crossbeam_channel::{unbounded, Receiver, Sender};

use super::controller::{Clock, Controller, ControllerOptions, Level};
use super::stats::Recorder;
use crate::frame::{Frame, Rational, RgbF32};
use crate::gpu::Backend;
use crate::method::{KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState};
use crate::methods::{MethodKind, MethodSpec};
use crate::pipeline::{guard_margin, DeadlineGuard, GUARD_MARGIN};
use crate::{Error, Result};

/// Factor on a level's cost estimate each time it turns a frame into a last-moment repeat.
const FALLBACK_DISCOUNT: f64 = 0.8;

/// Values by source index in a fixed ring of atomics, without a lock: one writer per index at
/// a time, readers anywhere (the `encode` stage reads arrivals under deadlines, and must not
/// wait for a compute thread preempted while holding a lock). Index `k` lives in slot
/// `k % RING_SLOTS` until `k + RING_SLOTS` is written.
struct Ring {
    tags: Box<[AtomicU64]>,
    values: Box<[AtomicU64]>,
}

/// Slots of a [`Ring`]: 2 minutes of source frames at 30 fps.
const RING_SLOTS: usize = 4096;

impl Ring {
    fn new() -> Ring {
        let slots = || (0..RING_SLOTS).map(|_| AtomicU64::new(0)).collect();
        Ring {
            tags: slots(),
            values: slots(),
        }
    }

    fn set(&self, k: u64, v: u64) {
        let i = (k % RING_SLOTS as u64) as usize;
        // The tag is cleared while the value changes, so a reader never pairs a new tag with
        // an old value.
        self.tags[i].store(0, Ordering::Release);
        self.values[i].store(v, Ordering::Release);
        self.tags[i].store(k.wrapping_add(1), Ordering::Release);
    }

    fn get(&self, k: u64) -> Option<u64> {
        let i = (k % RING_SLOTS as u64) as usize;
        let tag = k.wrapping_add(1);
        if self.tags[i].load(Ordering::Acquire) != tag {
            return None;
        }
        let v = self.values[i].load(Ordering::Acquire);
        (self.tags[i].load(Ordering::Acquire) == tag).then_some(v)
    }
}

/// Halves an image with 2x2 box averaging (odd edges average what exists); 1-pixel sides stay 1.
/// Rows in parallel over the contiguous samples; equals [`downscale2_reference`].
pub fn downscale2(img: &RgbF32) -> RgbF32 {
    use rayon::prelude::*;
    let (h, w, c) = img.dim();
    let Some(src) = img.as_slice() else {
        return downscale2_reference(img);
    };
    let (sh, sw) = (h.div_ceil(2).max(1), w.div_ceil(2).max(1));
    let mut out = RgbF32::zeros((sh, sw, c));
    if h == 0 || w == 0 {
        return out;
    }
    let dst = out.as_slice_mut().expect("fresh array is contiguous");
    dst.par_chunks_mut(sw * c).enumerate().for_each(|(y, row)| {
        let ya = 2 * y;
        let yb = (2 * y + 1).min(h - 1);
        let ny = if yb == ya { 1.0 } else { 2.0 };
        let (ra, rb) = (
            &src[ya * w * c..(ya + 1) * w * c],
            &src[yb * w * c..(yb + 1) * w * c],
        );
        for x in 0..sw {
            let xa = 2 * x;
            let xb = (2 * x + 1).min(w - 1);
            let nx = if xb == xa { 1.0 } else { 2.0 };
            let k = 1.0 / (nx * ny);
            for ch in 0..c {
                let mut sum = ra[xa * c + ch];
                if xb != xa {
                    sum += ra[xb * c + ch];
                }
                if yb != ya {
                    sum += rb[xa * c + ch];
                    if xb != xa {
                        sum += rb[xb * c + ch];
                    }
                }
                row[x * c + ch] = sum * k;
            }
        }
    });
    out
}

/// Plain reference of [`downscale2`]: every output sample averaged through indexing.
pub fn downscale2_reference(img: &RgbF32) -> RgbF32 {
    let (h, w, c) = img.dim();
    let (sh, sw) = (h.div_ceil(2).max(1), w.div_ceil(2).max(1));
    let mut out = RgbF32::zeros((sh, sw, c));
    for y in 0..sh {
        for x in 0..sw {
            for ch in 0..c {
                let (mut sum, mut n) = (0.0f32, 0.0f32);
                for yy in (2 * y)..(2 * y + 2).min(h) {
                    for xx in (2 * x)..(2 * x + 2).min(w) {
                        sum += img[[yy, xx, ch]];
                        n += 1.0;
                    }
                }
                out[[y, x, ch]] = if n > 0.0 { sum / n } else { 0.0 };
            }
        }
    }
    out
}

/// Resizes to (h, w) by bilinear interpolation with pixel-centre alignment. Rows in parallel
/// over the contiguous samples, column taps computed once; equals [`upscale_to_reference`].
pub fn upscale_to(img: &RgbF32, h: usize, w: usize) -> RgbF32 {
    use rayon::prelude::*;
    let (sh, sw, c) = img.dim();
    let Some(src) = img.as_slice() else {
        return upscale_to_reference(img, h, w);
    };
    let mut out = RgbF32::zeros((h, w, c));
    if sh == 0 || sw == 0 || h == 0 || w == 0 {
        return out;
    }
    let (fy, fx) = (sh as f32 / h as f32, sw as f32 / w as f32);
    let taps: Vec<(usize, usize, f32)> = (0..w)
        .map(|x| {
            let sx = ((x as f32 + 0.5) * fx - 0.5).clamp(0.0, (sw - 1) as f32);
            let x0 = sx.floor() as usize;
            (x0, (x0 + 1).min(sw - 1), sx - sx.floor())
        })
        .collect();
    let dst = out.as_slice_mut().expect("fresh array is contiguous");
    dst.par_chunks_mut(w * c).enumerate().for_each(|(y, row)| {
        let sy = ((y as f32 + 0.5) * fy - 0.5).clamp(0.0, (sh - 1) as f32);
        let (y0, ay) = (sy.floor() as usize, sy - sy.floor());
        let y1 = (y0 + 1).min(sh - 1);
        let (r0, r1) = (
            &src[y0 * sw * c..(y0 + 1) * sw * c],
            &src[y1 * sw * c..(y1 + 1) * sw * c],
        );
        for (x, &(x0, x1, ax)) in taps.iter().enumerate() {
            for ch in 0..c {
                let top = r0[x0 * c + ch] * (1.0 - ax) + r0[x1 * c + ch] * ax;
                let bot = r1[x0 * c + ch] * (1.0 - ax) + r1[x1 * c + ch] * ax;
                row[x * c + ch] = top * (1.0 - ay) + bot * ay;
            }
        }
    });
    out
}

/// Plain reference of [`upscale_to`]: every output sample interpolated through indexing.
pub fn upscale_to_reference(img: &RgbF32, h: usize, w: usize) -> RgbF32 {
    let (sh, sw, c) = img.dim();
    let mut out = RgbF32::zeros((h, w, c));
    if sh == 0 || sw == 0 {
        return out;
    }
    let (fy, fx) = (sh as f32 / h as f32, sw as f32 / w as f32);
    for y in 0..h {
        let sy = ((y as f32 + 0.5) * fy - 0.5).clamp(0.0, (sh - 1) as f32);
        let (y0, ay) = (sy.floor() as usize, sy - sy.floor());
        let y1 = (y0 + 1).min(sh - 1);
        for x in 0..w {
            let sx = ((x as f32 + 0.5) * fx - 0.5).clamp(0.0, (sw - 1) as f32);
            let (x0, ax) = (sx.floor() as usize, sx - sx.floor());
            let x1 = (x0 + 1).min(sw - 1);
            for ch in 0..c {
                let top = img[[y0, x0, ch]] * (1.0 - ax) + img[[y0, x1, ch]] * ax;
                let bot = img[[y1, x0, ch]] * (1.0 - ax) + img[[y1, x1, ch]] * ax;
                out[[y, x, ch]] = top * (1.0 - ay) + bot * ay;
            }
        }
    }
    out
}

/// A method run at half resolution: keyframes are halved before `analyse`, the in-between is
/// synthesized and post-processed small, then upscaled to the input size.
pub struct HalfRes {
    inner: Arc<dyn Method>,
    name: String,
}

impl HalfRes {
    /// Wraps `inner`.
    pub fn new(inner: Arc<dyn Method>) -> HalfRes {
        let name = format!("{}-half", inner.name());
        HalfRes { inner, name }
    }
}

struct HalfKey {
    small: Arc<RgbF32>,
    state: KeyState,
}

fn small_key(k: &Keyframe) -> Result<Arc<Keyframe>> {
    let hk = k
        .state
        .downcast_ref::<HalfKey>()
        .ok_or_else(|| Error::Usage("keyframe was not analysed at half resolution"))?;
    Ok(Arc::new(Keyframe {
        index: k.index,
        pts: k.pts,
        image: hk.small.clone(),
        state: hk.state.clone(),
    }))
}

impl Method for HalfRes {
    fn name(&self) -> &str {
        &self.name
    }

    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        let small = Arc::new(downscale2(frame));
        let state = self.inner.analyse(&small)?;
        Ok(Arc::new(HalfKey { small, state }))
    }

    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let (s0, s1) = (small_key(k0)?, small_key(k1)?);
        let state = self.inner.flow(&s0, &s1)?;
        Ok(Arc::new(Pair {
            k0: s0,
            k1: s1,
            state,
        }))
    }

    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let small = pair
            .state
            .downcast_ref::<Pair>()
            .ok_or_else(|| Error::Usage("pair was not prepared at half resolution"))?;
        let img = self.inner.synth(small, t, stream)?;
        let img = self.inner.post(small, img, t)?;
        let (h, w, _) = pair.k0.image.dim();
        Ok(upscale_to(&img, h, w))
    }
}

/// The nearest keyframe (`repeat`): I0 for t < 0.5, else I1.
pub fn repeat(pair: &Pair, t: f64) -> RgbF32 {
    if t < 0.5 {
        pair.k0.image.as_ref().clone()
    } else {
        pair.k1.image.as_ref().clone()
    }
}

/// Builds the method of one level on `backend` (`None` for `repeat`, which needs none);
/// `quiet`: no notes on stderr.
pub fn level_method(
    level: Level,
    backend: Backend,
    quiet: bool,
) -> Result<Option<Arc<dyn Method>>> {
    let composite = |quality| {
        MethodSpec {
            quiet,
            ..MethodSpec::new(MethodKind::Composite, quality).on(backend)
        }
        .build()
    };
    Ok(match level {
        Level::CompositeBalanced => Some(composite(Quality::Balanced)?),
        Level::CompositeFast => Some(composite(Quality::Fast)?),
        Level::CompositeHalf => Some(Arc::new(HalfRes::new(composite(Quality::Fast)?))),
        Level::Repeat => None,
    })
}

enum Mode {
    Pinned(Level),
    Control(Controller),
}

/// Per-keyframe state: the analysis of each level that needed it.
#[derive(Default)]
struct LadderKey {
    per: [OnceLock<KeyState>; 4],
    /// Seconds (f64 bits) the `analyse` stage spent on each level's analysis; 0 where the
    /// analysis was made later, inside a pair's `flow` (whose time then includes it).
    secs: [AtomicU64; 4],
}

/// Per-pair state: the level, the inner pair, the times that fell back to `repeat`.
struct LadderPair {
    level: Level,
    /// Seconds the pair's flow took.
    flow_s: f64,
    /// Seconds the `analyse` stage spent on the later keyframe at this level (one keyframe
    /// analysis per pair in a stream), part of the pair's cost.
    analyse_s: f64,
    inner: Option<Pair>,
    /// The pair came too late for its level and every lower one (a backlog): its in-betweens
    /// are `repeat` fallbacks, counted as last-moment repeats.
    late: bool,
    fallback: Mutex<HashSet<u64>>,
}

#[derive(Default)]
struct LadderStreams {
    per: [StreamState; 4],
}

/// Options of a [`Ladder`].
#[derive(Clone, Copy, Debug)]
pub struct LadderOptions {
    /// Output frames per source interval (the timing must be `Timing::Factor(factor)`).
    pub factor: u32,
    /// Latency budget; `None` runs without deadlines.
    pub budget: Option<Duration>,
    /// Pin one level (no controller).
    pub pinned: Option<Level>,
    /// Controller settings (its budget is replaced by `budget`).
    pub controller: ControllerOptions,
    /// Compute backend of the composite levels. Default [`Backend::Cpu`].
    pub backend: Backend,
    /// No notes on stderr from the levels' methods.
    pub quiet: bool,
}

impl Default for LadderOptions {
    fn default() -> Self {
        LadderOptions {
            factor: 2,
            budget: Some(Duration::from_millis(66)),
            pinned: None,
            controller: ControllerOptions::default(),
            backend: Backend::Cpu,
            quiet: false,
        }
    }
}

/// The quality ladder behind the [`Method`] hooks (see the module docs).
pub struct Ladder {
    methods: Vec<Option<Arc<dyn Method>>>,
    mode: Mutex<Mode>,
    clock: Arc<dyn Clock>,
    recorder: Arc<Recorder>,
    opts: LadderOptions,
    /// Arrival time (ns) per source frame.
    arrivals: Ring,
    /// Source frames kept for stand-ins ([`Ladder::keep_frame`]), pruned as frames go out.
    frames: Mutex<BTreeMap<u64, Frame>>,
    /// Level (rank) per pair, by the index of its earlier keyframe.
    pair_levels: Ring,
    /// Latencies for the controller from the `encode` side, taken in whenever the controller
    /// is locked ([`Ladder::control`]).
    observed_tx: Sender<(Level, Duration)>,
    observed_rx: Receiver<(Level, Duration)>,
    /// Recent synth + post seconds per level.
    cost: Mutex<[Option<f64>; 5]>,
}

impl Ladder {
    /// A ladder whose levels are the built-in ones ([`level_method`]).
    pub fn new(
        opts: LadderOptions,
        clock: Arc<dyn Clock>,
        recorder: Arc<Recorder>,
    ) -> Result<Ladder> {
        let methods = Level::ALL
            .into_iter()
            .map(|l| {
                let needed = opts.pinned.is_none_or(|p| p == l);
                if needed {
                    level_method(l, opts.backend, opts.quiet)
                } else {
                    Ok(None)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        Ladder::with_methods(opts, methods, clock, recorder)
    }

    /// A ladder with given level methods (index = [`Level::rank`]; `repeat`'s entry is unused;
    /// tests put slowed methods here).
    pub fn with_methods(
        opts: LadderOptions,
        methods: Vec<Option<Arc<dyn Method>>>,
        clock: Arc<dyn Clock>,
        recorder: Arc<Recorder>,
    ) -> Result<Ladder> {
        if opts.factor == 0 {
            return Err(Error::bad_option(
                "ladder",
                "factor 0 is invalid (expected >= 1)",
            ));
        }
        if methods.len() != Level::ALL.len() {
            return Err(Error::bad_option(
                "ladder",
                format!(
                    "needs {} level methods, got {}",
                    Level::ALL.len(),
                    methods.len()
                ),
            ));
        }
        let mode = match (opts.pinned, opts.budget) {
            (Some(l), _) => Mode::Pinned(l),
            (None, None) => Mode::Pinned(opts.controller.top),
            (None, Some(b)) => Mode::Control(Controller::new(ControllerOptions {
                budget: b,
                ..opts.controller
            })?),
        };
        for l in Level::ALL {
            let usable = match &mode {
                Mode::Pinned(p) => *p == l,
                Mode::Control(_) => true,
            };
            if usable && l != Level::Repeat && methods[l.rank()].is_none() {
                return Err(Error::bad_option(
                    "ladder",
                    format!("level {} has no method", l.name()),
                ));
            }
        }
        let (observed_tx, observed_rx) = unbounded();
        Ok(Ladder {
            methods,
            mode: Mutex::new(mode),
            clock,
            recorder,
            opts,
            arrivals: Ring::new(),
            frames: Mutex::new(BTreeMap::new()),
            pair_levels: Ring::new(),
            observed_tx,
            observed_rx,
            cost: Mutex::new([None; 5]),
        })
    }

    /// The recorder the hooks write to.
    pub fn recorder(&self) -> &Arc<Recorder> {
        &self.recorder
    }

    /// The clock.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    /// (steps down, steps up) of the controller so far (0, 0 when pinned).
    pub fn steps(&self) -> (u64, u64) {
        match &*self.control() {
            Mode::Control(c) => (c.counts().steps_down, c.counts().steps_up),
            Mode::Pinned(_) => (0, 0),
        }
    }

    /// The level the next pair would get.
    pub fn current(&self) -> Level {
        match &*self.control() {
            Mode::Control(c) => c.level(),
            Mode::Pinned(l) => *l,
        }
    }

    /// Downstream reports its frames arrive `late` after their due time (a QoS event): passed
    /// to the controller ([`Controller::downstream_late`]), so the next pair steps down. Does
    /// nothing when pinned.
    pub fn downstream_late(&self, late: Duration) {
        if let Mode::Control(c) = &mut *self.control() {
            c.downstream_late(late);
        }
    }

    /// Downstream-late hints the controller has received (0 when pinned).
    pub fn late_hints(&self) -> u64 {
        match &*self.control() {
            Mode::Control(c) => c.counts().late_hints,
            Mode::Pinned(_) => 0,
        }
    }

    /// Forgets the source frames kept for stand-ins: the stream restarts (a discontinuity)
    /// and its frames are numbered from 0 again. The controller, its costs and the statistics
    /// stay.
    pub fn restart_stream(&self) {
        lock(&self.frames).clear();
    }

    /// The level of the pair that output frame `index` (an in-between) belongs to, once that
    /// pair's level is decided; None for a source frame's own output.
    pub fn level_of(&self, index: u64) -> Option<Level> {
        let (k, j, _) = self.deadline_ref(index);
        if j == 0 {
            return None;
        }
        self.pair_level(k)
    }

    /// Whether the controller runs (a budget and no pinned level): then the ladder is the
    /// deadline guard of the output ([`DeadlineGuard`]).
    pub fn is_controlled(&self) -> bool {
        self.controlled()
    }

    /// Records that source frame `index` arrived at `at` (clock time).
    pub fn arrived(&self, index: u64, at: Duration) {
        self.arrivals
            .set(index, at.as_nanos().min(u64::MAX as u128) as u64);
    }

    /// Whether a controller runs (fixed at construction: no budget or a pinned level, none).
    fn controlled(&self) -> bool {
        self.opts.budget.is_some() && self.opts.pinned.is_none()
    }

    fn arrival(&self, index: u64) -> Option<Duration> {
        self.arrivals.get(index).map(Duration::from_nanos)
    }

    fn pair_level(&self, k0: u64) -> Option<Level> {
        self.pair_levels
            .get(k0)
            .and_then(|r| Level::ALL.get(r as usize).copied())
    }

    /// The controller (or the pinned level), with the latencies queued by the `encode` side
    /// taken in first.
    fn control(&self) -> std::sync::MutexGuard<'_, Mode> {
        let mut g = lock(&self.mode);
        if let Mode::Control(c) = &mut *g {
            while let Ok((level, latency)) = self.observed_rx.try_recv() {
                c.observe(level, latency);
            }
        }
        g
    }

    /// Queues one latency for the controller and takes the queue in if the controller is
    /// free; never waits for it (the caller is the `encode` stage, under deadlines).
    fn observe_later(&self, level: Level, latency: Duration) {
        let _ = self.observed_tx.send((level, latency));
        let g = match self.mode.try_lock() {
            Ok(g) => Some(g),
            Err(std::sync::TryLockError::Poisoned(p)) => Some(p.into_inner()),
            Err(std::sync::TryLockError::WouldBlock) => None,
        };
        if let Some(mut g) = g {
            if let Mode::Control(c) = &mut *g {
                while let Ok((level, latency)) = self.observed_rx.try_recv() {
                    c.observe(level, latency);
                }
            }
        }
    }

    /// Keeps source frame `frame` (its index is the source index) for the stand-ins of
    /// [`DeadlineGuard`]: the frame itself, and the nearer keyframe for the in-betweens next
    /// to it.
    pub fn keep_frame(&self, frame: &Frame) {
        lock(&self.frames).insert(frame.index, frame.clone());
    }

    /// Source index, position in the interval and the source frame whose arrival starts the
    /// deadline of output frame `index`.
    fn deadline_ref(&self, index: u64) -> (u64, u64, u64) {
        let n = self.opts.factor as u64;
        let (k, j) = (index / n, index % n);
        (k, j, if j == 0 { k } else { k + 1 })
    }

    /// Records the emission of output frame `index` now: its latency goes into the recorder and,
    /// for an in-between, into the controller. Returns the latency.
    pub fn emitted(&self, index: u64) -> Duration {
        let now = self.clock.now();
        let n = self.opts.factor as u64;
        let (k, j) = (index / n, index % n);
        let reference = if j == 0 { k } else { k + 1 };
        let arrival = self.arrival(reference);
        let latency = arrival.map(|a| now.saturating_sub(a)).unwrap_or_default();
        let missed = self.opts.budget.is_some_and(|b| latency > b);
        if missed && self.opts.controller.trace {
            eprintln!(
                "miss: output {index} latency {:.1} ms at {:.3} s",
                latency.as_secs_f64() * 1e3,
                now.as_secs_f64()
            );
        }
        self.recorder.emitted(latency, missed);
        if j == 0 {
            // Earlier source frames are no longer needed for stand-ins.
            let mut f = lock(&self.frames);
            *f = f.split_off(&k);
        } else if let Some(level) = self.pair_level(k) {
            if self.controlled() {
                self.observe_later(level, latency);
            }
        }
        latency
    }

    /// Measures the composite levels bottom-up on one pair (`a`, `b`), up to the first that
    /// does not fit (those above cost more), so the controller knows their costs and the cost
    /// ratios of neighbouring rungs, and starts the controller at the best level that fits with
    /// headroom ([`Controller::start_at_fitting`]; the rungs skipped count as steps down). Does
    /// nothing when pinned. Returns the starting level.
    pub fn calibrate(&self, a: &RgbF32, b: &RgbF32) -> Result<Level> {
        if let Mode::Pinned(l) = &*self.control() {
            return Ok(*l);
        }
        for level in Level::ALL.into_iter().rev() {
            if level == Level::Repeat {
                continue;
            }
            let Some(m) = &self.methods[level.rank()] else {
                continue;
            };
            let measure = || -> Result<Duration> {
                let t0 = self.clock.now();
                let key = |index: u64, img: &RgbF32| -> Result<Arc<Keyframe>> {
                    Ok(Arc::new(Keyframe {
                        index,
                        pts: crate::frame::Rational::from_int(index),
                        image: Arc::new(img.clone()),
                        state: m.analyse(img)?,
                    }))
                };
                let k0 = key(0, a)?;
                let t1 = self.clock.now();
                let k1 = key(1, b)?;
                let t2 = self.clock.now();
                let state = m.flow(&k0, &k1)?;
                let pair = Pair { k0, k1, state };
                let img = m.synth(&pair, 0.5, &mut StreamState::default())?;
                m.post(&pair, img, 0.5)?;
                // One keyframe analysis per pair, plus the pair's own work.
                Ok((t1 - t0) + self.clock.now().saturating_sub(t2))
            };
            let mut cost = measure()?;
            // A first run pays for buffers of sizes not seen before; a level that may fit is
            // measured again warm (the cost ratios of the rungs, which predict a level's cost
            // from the running one's, must not carry the cold start).
            if self.opts.budget.is_some_and(|b| cost < b) {
                cost = cost.min(measure()?);
            }
            if self.opts.controller.trace {
                eprintln!(
                    "controller: calibration {} {:.1} ms a pair",
                    level.name(),
                    cost.as_secs_f64() * 1e3
                );
            }
            let fits = match &mut *self.control() {
                Mode::Control(c) => {
                    c.note_cost(level, cost.as_secs_f64());
                    !c.known_too_slow(level)
                }
                Mode::Pinned(_) => true,
            };
            if !fits {
                break;
            }
        }
        Ok(match &mut *self.control() {
            Mode::Control(c) => c.start_at_fitting(),
            Mode::Pinned(l) => *l,
        })
    }

    fn method(&self, level: Level) -> Result<&Arc<dyn Method>> {
        self.methods[level.rank()].as_ref().ok_or_else(|| {
            Error::bad_option("ladder", format!("level {} has no method", level.name()))
        })
    }

    fn key_state(&self, k: &Keyframe, level: Level) -> Result<KeyState> {
        let lk = k
            .state
            .downcast_ref::<LadderKey>()
            .ok_or_else(|| Error::Usage("keyframe was not analysed by the ladder"))?;
        let cell = &lk.per[level.rank()];
        if let Some(s) = cell.get() {
            return Ok(s.clone());
        }
        let s = self.method(level)?.analyse(&k.image)?;
        let _ = cell.set(s.clone());
        Ok(s)
    }

    /// True when a pair whose later keyframe is `k1` and whose work starts at `now` would,
    /// at `level`'s last measured per-pair cost, end after its in-betweens' deadline (the
    /// arrival of `k1` plus the budget, less the smallest guard margin [`GUARD_MARGIN`]:
    /// a pair that ends between the stand-in's emission and the deadline is dropped anyway,
    /// but one skipped on a stale cost never renews it). False without a budget, a
    /// controller, the arrival or a measured cost.
    fn behind(&self, k1: u64, level: Level, now: Duration) -> bool {
        let Some(budget) = self.opts.budget else {
            return false;
        };
        let cost = match &*self.control() {
            Mode::Control(c) => c.last_cost(level),
            Mode::Pinned(_) => None,
        };
        let arrival = self.arrival(k1);
        match (cost, arrival) {
            (Some(c), Some(a)) => now + Duration::from_secs_f64(c) + GUARD_MARGIN > a + budget,
            _ => false,
        }
    }

    /// The best level below `level` (not `repeat`) with a method and a measured per-pair cost
    /// at which a pair whose later keyframe is `k1` and whose work starts at `now` ends in time
    /// (not [`Ladder::behind`]); None when there is none.
    fn in_time_below(&self, k1: u64, level: Level, now: Duration) -> Option<Level> {
        Level::ALL[level.rank() + 1..]
            .iter()
            .copied()
            .filter(|&l| l != Level::Repeat && self.methods[l.rank()].is_some())
            .find(|&l| {
                let known = match &*self.control() {
                    Mode::Control(c) => c.last_cost(l).is_some(),
                    Mode::Pinned(_) => false,
                };
                known && !self.behind(k1, l, now)
            })
    }

    fn timed<T>(&self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let t0 = self.clock.now();
        let out = f();
        self.recorder
            .stage(stage, self.clock.now().saturating_sub(t0));
        out
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn ladder_pair(p: &Pair) -> Result<&LadderPair> {
    p.state
        .downcast_ref::<LadderPair>()
        .ok_or_else(|| Error::Usage("pair was not prepared by the ladder"))
}

impl Method for Ladder {
    fn name(&self) -> &str {
        "ladder"
    }

    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        self.timed("analyse", || {
            let key = LadderKey::default();
            let level = self.current();
            if level != Level::Repeat {
                let t0 = self.clock.now();
                let s = self.method(level)?.analyse(frame)?;
                let _ = key.per[level.rank()].set(s);
                let d = self.clock.now().saturating_sub(t0).as_secs_f64();
                key.secs[level.rank()].store(d.to_bits(), Ordering::Relaxed);
            }
            Ok(Arc::new(key) as KeyState)
        })
    }

    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let t0 = self.clock.now();
        self.timed("flow", || {
            let decided = match &mut *self.control() {
                Mode::Control(c) => c.decide(),
                Mode::Pinned(l) => *l,
            };
            // Behind the stream (a backlog after a stall): when this pair's work at its level
            // would end after its in-betweens' deadline, it is made at the best lower level
            // whose measured cost ends in time (which also drains the backlog), or skipped when
            // none does; the deadline guard has their stand-ins out already, or will, and the
            // pipeline catches up instead of computing frames nobody will see.
            let mut level = decided;
            let mut late = level != Level::Repeat && self.behind(k1.index, level, t0);
            if late {
                if let Some(lower) = self.in_time_below(k1.index, level, t0) {
                    if self.opts.controller.trace {
                        eprintln!(
                            "ladder: pair {} behind at {}, made at {}",
                            k0.index,
                            level.name(),
                            lower.name()
                        );
                    }
                    // The decided level could not make the pair: the controller hears it as
                    // it hears a last-moment repeat.
                    if let Mode::Control(c) = &mut *self.control() {
                        c.fell_back(level);
                    }
                    level = lower;
                    late = false;
                }
            }
            self.pair_levels.set(k0.index, level.rank() as u64);
            let inner = if level == Level::Repeat || late {
                None
            } else {
                let key = |k: &Keyframe| -> Result<Arc<Keyframe>> {
                    Ok(Arc::new(Keyframe {
                        index: k.index,
                        pts: k.pts,
                        image: k.image.clone(),
                        state: self.key_state(k, level)?,
                    }))
                };
                let (i0, i1) = (key(k0)?, key(k1)?);
                let state = self.method(level)?.flow(&i0, &i1)?;
                Some(Pair {
                    k0: i0,
                    k1: i1,
                    state,
                })
            };
            let analyse_s = match k1.state.downcast_ref::<LadderKey>() {
                Some(lk) if level != Level::Repeat => {
                    f64::from_bits(lk.secs[level.rank()].load(Ordering::Relaxed))
                }
                _ => 0.0,
            };
            Ok(Arc::new(LadderPair {
                level,
                flow_s: self.clock.now().saturating_sub(t0).as_secs_f64(),
                analyse_s,
                inner,
                late,
                fallback: Mutex::new(HashSet::new()),
            }) as PairState)
        })
    }

    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let t0 = self.clock.now();
        let lp = ladder_pair(pair)?;
        let would_miss = match (&lp.inner, self.opts.budget, &*self.control()) {
            (Some(_), Some(budget), Mode::Control(_)) => {
                let cost = lock(&self.cost)[lp.level.rank()];
                let arrival = self.arrival(pair.k1.index);
                match (cost, arrival) {
                    (Some(c), Some(a)) => t0 + Duration::from_secs_f64(c) > a + budget,
                    _ => false,
                }
            }
            _ => false,
        };
        let out = match &lp.inner {
            Some(inner) if !would_miss => {
                let streams = stream.get_or_insert_with(LadderStreams::default);
                let img =
                    self.method(lp.level)?
                        .synth(inner, t, &mut streams.per[lp.level.rank()])?;
                self.recorder.level(lp.level, false);
                img
            }
            _ => {
                if would_miss {
                    lock(&lp.fallback).insert(t.to_bits());
                }
                self.recorder.level(Level::Repeat, would_miss || lp.late);
                if would_miss || lp.late {
                    // The level could not make this frame in time: the controller must hear
                    // it, or the quick repeat's latency would make the level look fine.
                    if let Mode::Control(c) = &mut *self.control() {
                        c.fell_back(lp.level);
                    }
                    // The verdict came from a cost estimate that the skipped work cannot
                    // renew: discount it, so a cost measured in a passing stall does not keep
                    // the level from running for ever (a real run measures it again).
                    if let Some(c) = &mut lock(&self.cost)[lp.level.rank()] {
                        *c *= FALLBACK_DISCOUNT;
                    }
                }
                repeat(pair, t)
            }
        };
        let d = self.clock.now().saturating_sub(t0);
        self.recorder.stage("synth", d);
        if lp.inner.is_some() && !would_miss {
            if let Mode::Control(c) = &mut *self.control() {
                c.note_cost(lp.level, lp.analyse_s + lp.flow_s + d.as_secs_f64());
            }
            let mut c = lock(&self.cost);
            let slot = &mut c[lp.level.rank()];
            *slot = Some(match *slot {
                Some(m) => 0.7 * m + 0.3 * d.as_secs_f64(),
                None => d.as_secs_f64(),
            });
        }
        Ok(out)
    }

    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        self.timed("post", || {
            let lp = ladder_pair(pair)?;
            match &lp.inner {
                Some(inner) if !lock(&lp.fallback).contains(&t.to_bits()) => {
                    self.method(lp.level)?.post(inner, img, t)
                }
                _ => Ok(img),
            }
        })
    }
}

/// The ladder as the deadline guard of the `encode` stage: frame `index` is due at the arrival
/// of its reference source frame plus the budget; its stand-in is the frame `repeat` would give
/// (a source frame: itself, bit-exact; an in-between: the nearer keyframe), at the in-between's
/// own timestamp. A superseded in-between counts as a `repeat` fallback instead of its level,
/// and its real latency still reaches the controller (so the level steps down).
impl DeadlineGuard for Ladder {
    fn time_left(&self, index: u64) -> Option<Duration> {
        let budget = self.opts.budget?;
        let (_, _, reference) = self.deadline_ref(index);
        let arrival = self.arrival(reference)?;
        Some((arrival + budget).saturating_sub(self.clock.now()))
    }

    fn margin(&self) -> Duration {
        self.opts.budget.map_or(GUARD_MARGIN, guard_margin)
    }

    fn stand_in(&self, index: u64) -> Option<Frame> {
        let (k, j, _) = self.deadline_ref(index);
        let frames = lock(&self.frames);
        let f0 = frames.get(&k)?;
        let mut out = if j == 0 {
            f0.clone()
        } else {
            let f1 = frames.get(&(k + 1))?;
            let n = self.opts.factor as u64;
            let near = if 2 * j < n { f0 } else { f1 };
            let mut f = near.clone();
            f.pts = f1
                .pts
                .checked_sub(f0.pts)
                .and_then(|d| d.checked_mul(Rational::new(j, n)?))
                .and_then(|d| f0.pts.checked_add(d))
                .unwrap_or(f0.pts);
            f
        };
        out.index = index;
        Some(out)
    }

    fn superseded(&self, index: u64) {
        let (k, j, reference) = self.deadline_ref(index);
        self.recorder.superseded(j != 0);
        if j == 0 {
            return;
        }
        if let Some(level) = self.pair_level(k) {
            self.recorder.relevel(level, Level::Repeat);
            if let (Some(a), true) = (self.arrival(reference), self.controlled()) {
                self.observe_later(level, self.clock.now().saturating_sub(a));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_resizes_equal_their_references() {
        for (h, w) in [(9, 13), (1, 1), (1, 7), (6, 1), (360, 640), (17, 4)] {
            let img = RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
                (((y * 31 + x * 17 + c * 7) % 23) as f32 / 23.0).sin().abs()
            });
            let small = downscale2(&img);
            let small_ref = downscale2_reference(&img);
            assert_eq!(small.dim(), small_ref.dim());
            for (a, b) in small.iter().zip(small_ref.iter()) {
                assert!((a - b).abs() <= 1e-6, "{h}x{w} down: {a} vs {b}");
            }
            for (th, tw) in [(h, w), (2 * h + 1, 2 * w), (3, 5)] {
                let up = upscale_to(&small, th, tw);
                let up_ref = upscale_to_reference(&small, th, tw);
                assert_eq!(up.dim(), up_ref.dim());
                for (a, b) in up.iter().zip(up_ref.iter()) {
                    assert!((a - b).abs() <= 1e-6, "{h}x{w} -> {th}x{tw}: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn downscale_then_upscale_keeps_smooth_content() {
        let img = RgbF32::from_shape_fn((9, 13, 3), |(y, x, c)| {
            (0.05 * x as f32 + 0.03 * y as f32 + 0.1 * c as f32).min(1.0)
        });
        let small = downscale2(&img);
        assert_eq!(small.dim(), (5, 7, 3));
        let back = upscale_to(&small, 9, 13);
        assert_eq!(back.dim(), img.dim());
        let err = (&back - &img)
            .mapv(f32::abs)
            .iter()
            .cloned()
            .fold(0.0, f32::max);
        // A linear ramp survives box-down / bilinear-up up to edge effects of one step.
        assert!(err < 0.06, "max error {err}");
        let one = RgbF32::from_elem((1, 1, 3), 0.5);
        assert_eq!(downscale2(&one).dim(), (1, 1, 3));
        assert_eq!(upscale_to(&downscale2(&one), 1, 1)[[0, 0, 1]], 0.5);
    }
}
