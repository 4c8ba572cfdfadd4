//! The staged pipeline: `decode` -> `analyse` -> `flow` -> `synth` -> `post` -> `encode`.
//!
//! Takes a [`Source`], a [`Sink`], a [`Method`] and a [`Timing`] and gives the output stream.
//! Each stage is a named thread; stages are joined by bounded crossbeam channels, so a slow
//! stage holds the others back (back pressure) and at most `queue` items wait between two
//! stages. Stages work in order on one item at a time, so output order is the input order;
//! data-parallel work inside a stage uses rayon. The stages and the method hooks they call:
//!
//! - `decode`: reads source frames (only in [`run`]; an [`Interpolator`](crate::interp::Interpolator)
//!   caller plays this part by pushing);
//! - `analyse` (stage A): [`Method::analyse`] once per keyframe;
//! - `flow` (stage B): plans the output times between consecutive keyframes ([`Planner`]) and runs
//!   [`Method::flow`] once per pair that has in-betweens; source frames at output times pass
//!   through untouched;
//! - `synth` (stages C-E): [`Method::synth`] per output time, with the stream's [`StreamState`];
//! - `post` (stage F): [`Method::post`], then quantization to 8 bits;
//! - `encode`: writes to the sink (only in [`run`]).
//!
//! An error (or a panic inside a hook) travels down the channels in order as an
//! [`Error::Stage`] naming the stage and the frame, after every output before it; the stages
//! then stop. A [`StopFlag`] (set by Ctrl-C / SIGTERM in the command line) stops intake: frames
//! already past `decode` are finished and written, the sink is completed, and [`run`] returns
//! [`Error::Interrupted`]. No paper equation lives here.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender};

use crate::frame::{Frame, GrayF32, Rational, RgbF32};
use crate::io::{Sink, Source};
use crate::method::{Keyframe, Method, Pair, StreamState};
use crate::{Error, Result};
use timing::{Planner, Slot, Timing};

pub mod memory;
pub mod timeline;
pub mod timing;

pub use timeline::{DedupOptions, Span};

/// How source frames map to output times beyond the [`Timing`]: held frames, timestamp cuts
/// and segments (see [`timeline`]). `Default`: none of them (every frame distinct, no cut, the
/// whole stream).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timeline {
    /// Held-frame detection (`--dedup auto`); `None` treats every source frame as distinct.
    pub dedup: Option<DedupOptions>,
    /// The largest step between consecutive source timestamps that is not a cut (seconds);
    /// across a larger one nothing is interpolated (each output time shows the nearer source
    /// frame). `None`: no timestamp cuts.
    pub gap: Option<Rational>,
    /// Emit only this part of the source (the caller, or [`run`], feeds it the frames
    /// [`Span::first_read`] ..= [`Span::last_read`]).
    pub segment: Option<Span>,
}

impl Timeline {
    /// The validated plan of a held-frame test, a cut at timestamp steps over `gap_cut` nominal
    /// frame intervals of `rate` (0 = no cut) and an optional segment.
    pub fn of(
        dedup: Option<DedupOptions>,
        gap_cut: u64,
        segment: Option<Span>,
        rate: Rational,
    ) -> Result<Timeline> {
        let plan = Timeline {
            dedup,
            gap: (gap_cut > 0)
                .then(|| Timeline::gap_for(rate, gap_cut))
                .flatten(),
            segment,
        };
        plan.validate()?;
        Ok(plan)
    }

    /// The gap limit for a stream of nominal rate `rate`: `intervals` frame intervals.
    pub fn gap_for(rate: Rational, intervals: u64) -> Option<Rational> {
        rate.recip()
            .and_then(|d| d.checked_mul(Rational::from_int(intervals)))
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if let Some(d) = &self.dedup {
            d.validate()?;
        }
        if let Some(s) = &self.segment {
            s.validate()?;
        }
        if self.gap.is_some_and(|g| g.is_zero()) {
            return Err(Error::bad_option("timestamp gap limit", "0 s is invalid"));
        }
        Ok(())
    }

    fn emits(&self, source_index: u64) -> bool {
        self.segment.is_none_or(|s| s.emits(source_index))
    }
}

/// The stage names, in order.
pub const STAGES: [&str; 6] = ["decode", "analyse", "flow", "synth", "post", "encode"];

/// A shared flag that asks a running pipeline to stop taking input.
#[derive(Clone, Debug, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Asks the pipeline to stop intake.
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// True once [`StopFlag::stop`] was called.
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Per-stage counters: hook calls (or frames read / written) and the time spent in them.
#[derive(Debug, Default)]
pub struct StageStats {
    calls: [AtomicU64; 6],
    busy_ns: [AtomicU64; 6],
    held: AtomicU64,
    cuts: AtomicU64,
}

/// One stage's totals (see [`StageStats::snapshot`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StageTime {
    /// Stage name (one of [`STAGES`]).
    pub stage: &'static str,
    /// Work items done (hook calls; frames read for `decode`, written for `encode`).
    pub calls: u64,
    /// Time spent doing them.
    pub busy: Duration,
}

impl StageStats {
    fn timed<T>(&self, stage: usize, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let r = f();
        let ns = start.elapsed().as_nanos().min(u64::MAX as u128) as u64;
        self.calls[stage].fetch_add(1, Ordering::Relaxed);
        self.busy_ns[stage].fetch_add(ns, Ordering::Relaxed);
        r
    }

    /// Held source frames replaced by in-betweens so far (in the emitted range).
    pub fn held(&self) -> u64 {
        self.held.load(Ordering::Relaxed)
    }

    /// Timestamp cuts met so far (in the emitted range).
    pub fn cuts(&self) -> u64 {
        self.cuts.load(Ordering::Relaxed)
    }

    /// The totals so far, in [`STAGES`] order.
    pub fn snapshot(&self) -> Vec<StageTime> {
        STAGES
            .iter()
            .enumerate()
            .map(|(i, &stage)| StageTime {
                stage,
                calls: self.calls[i].load(Ordering::Relaxed),
                busy: Duration::from_nanos(self.busy_ns[i].load(Ordering::Relaxed)),
            })
            .collect()
    }
}

const DECODE: usize = 0;
const ANALYSE: usize = 1;
const FLOW: usize = 2;
const SYNTH: usize = 3;
const POST: usize = 4;
const ENCODE: usize = 5;

/// Runs a method hook, turning a panic into an error.
fn guarded<T>(f: impl FnOnce() -> Result<T>) -> Result<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => Err(Error::Panicked {
            what: "the method",
            message: panic_message(p.as_ref()),
        }),
    }
}

/// The message of a caught panic (its `&str` or `String` payload).
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

fn stage_err(stage: &'static str, at: String, e: Error) -> Error {
    match e {
        // Keep the innermost stage: an error passing through is not re-wrapped.
        e @ Error::Stage { .. } => e,
        e => Error::Stage {
            stage,
            at,
            source: Box::new(e),
        },
    }
}

/// A source frame on its way from `analyse` to `flow`: the frame and, for a distinct drawing,
/// its analysis (`None`: a held repeat, see [`timeline`]).
struct Analysed {
    frame: Frame,
    key: Option<Arc<Keyframe>>,
    cut_before: bool,
}

/// Work items between `flow`, `synth` and `post`.
enum Work {
    /// A source frame passing through as output frame `slot.index`.
    Pass(Frame),
    /// An in-between to synthesize (`deep`: written at 16 bits, the keyframes were; `alpha`:
    /// with an alpha channel, a keyframe had one).
    Synth {
        pair: Arc<Pair>,
        slot: Slot,
        deep: bool,
        alpha: bool,
    },
    /// A synthesized in-between to post-process (`img` premultiplied when `alpha` is there).
    Post {
        pair: Arc<Pair>,
        slot: Slot,
        img: RgbF32,
        alpha: Option<GrayF32>,
        deep: bool,
    },
}

fn describe(pair: &Pair, slot: &Slot) -> String {
    format!(
        "output frame {} (t = {:.4} between source frames {} and {})",
        slot.index, slot.t, pair.k0.index, pair.k1.index
    )
}

/// The running `analyse`, `flow`, `synth` and `post` threads.
pub struct Core {
    threads: Vec<JoinHandle<()>>,
    stats: Arc<StageStats>,
}

impl Core {
    /// Starts the four inner stages. Send source frames (or a source error) into the returned
    /// sender and drop it at the end; output frames (or one error) come out of the receiver,
    /// which closes when all is done.
    #[allow(clippy::type_complexity)]
    pub fn spawn(
        method: Arc<dyn Method>,
        timing: Timing,
        queue: usize,
        stop: StopFlag,
    ) -> Result<(Core, Sender<Result<Frame>>, Receiver<Result<Frame>>)> {
        Self::spawn_plan(method, timing, Timeline::default(), queue, stop)
    }

    /// [`Core::spawn`] with a [`Timeline`] (held frames, timestamp cuts, a segment). With dedup
    /// on, outputs can wait for up to `max_hold` later source frames.
    #[allow(clippy::type_complexity)]
    pub fn spawn_plan(
        method: Arc<dyn Method>,
        timing: Timing,
        plan: Timeline,
        queue: usize,
        stop: StopFlag,
    ) -> Result<(Core, Sender<Result<Frame>>, Receiver<Result<Frame>>)> {
        timing.validate()?;
        plan.validate()?;
        let (in_tx, in_rx) = bounded::<Result<Frame>>(queue);
        let (a_tx, a_rx) = bounded::<Result<Analysed>>(queue);
        let (f_tx, f_rx) = bounded::<Result<Work>>(queue);
        let (s_tx, s_rx) = bounded::<Result<Work>>(queue);
        let (out_tx, out_rx) = bounded::<Result<Frame>>(queue);
        let mut threads = Vec::new();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|e| Error::io(format!("thread {name}"), e))
        };
        let stats = Arc::new(StageStats::default());
        let (m, st) = (method.clone(), stats.clone());
        threads.push(spawn(
            "analyse",
            Box::new(move || analyse_stage(&*m, &st, plan, in_rx, a_tx, stop)),
        )?);
        let (m, st) = (method.clone(), stats.clone());
        threads.push(spawn(
            "flow",
            Box::new(move || flow_stage(&*m, &st, timing, plan, a_rx, f_tx)),
        )?);
        let (m, st) = (method.clone(), stats.clone());
        threads.push(spawn(
            "synth",
            Box::new(move || synth_stage(&*m, &st, f_rx, s_tx)),
        )?);
        let (m, st) = (method, stats.clone());
        threads.push(spawn(
            "post",
            Box::new(move || post_stage(&*m, &st, s_rx, out_tx)),
        )?);
        Ok((Core { threads, stats }, in_tx, out_rx))
    }

    /// The per-stage counters (shared; they keep counting while the stages run).
    pub fn stats(&self) -> Arc<StageStats> {
        self.stats.clone()
    }

    /// Waits for the stage threads (they end once their input ends or their output closes).
    pub fn join(self) {
        for t in self.threads {
            let _ = t.join();
        }
    }
}

fn analyse_stage(
    method: &dyn Method,
    stats: &StageStats,
    plan: Timeline,
    rx: Receiver<Result<Frame>>,
    tx: Sender<Result<Analysed>>,
    stop: StopFlag,
) {
    let mut size: Option<(usize, usize)> = None;
    let mut classifier = timeline::Classifier::new(plan.dedup, plan.gap);
    let alpha_dropped = AtomicBool::new(false);
    // Analyses the frames the classifier resolved and sends them on; false when done.
    let deliver = |resolved: Vec<(Frame, timeline::Role)>| -> bool {
        for (mut frame, role) in resolved {
            if frame.has_alpha() && !method.interpolates_alpha() {
                // The method cannot carry alpha: the whole stream goes out as RGB.
                if !alpha_dropped.swap(true, Ordering::Relaxed) {
                    eprintln!(
                        "warning: method `{}` does not interpolate alpha: the output is RGB",
                        method.name()
                    );
                }
                frame.alpha = None;
                frame.alpha16 = None;
            }
            let out = match role {
                timeline::Role::Held => Ok(Analysed {
                    frame,
                    key: None,
                    cut_before: false,
                }),
                timeline::Role::Distinct { cut_before } => {
                    let at = format!("source frame {}", frame.index);
                    // Frames with alpha are analysed (and interpolated) premultiplied.
                    let alpha = frame.alpha_f32().map(Arc::new);
                    let image = Arc::new(frame.to_f32_premultiplied());
                    stats
                        .timed(ANALYSE, || {
                            guarded(|| match &alpha {
                                Some(a) => method.analyse_alpha(&image, a.clone()),
                                None => method.analyse(&image),
                            })
                        })
                        .map_err(|e| stage_err("analyse", at, e))
                        .map(|state| Analysed {
                            key: Some(Arc::new(Keyframe {
                                index: frame.index,
                                pts: frame.pts,
                                image,
                                state,
                            })),
                            frame,
                            cut_before,
                        })
                }
            };
            let failed = out.is_err();
            if tx.send(out).is_err() || failed {
                return false;
            }
        }
        true
    };
    loop {
        if stop.is_stopped() {
            // Frames past decode are finished: repeats still waiting stay as they are.
            deliver(classifier.finish());
            return;
        }
        let item = match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(item) => item,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => {
                deliver(classifier.finish());
                return;
            }
        };
        let checked = item.and_then(|frame| {
            let (w, h) = frame.size();
            if let Some((w0, h0)) = size {
                if (w, h) != (w0, h0) {
                    return Err(stage_err(
                        "analyse",
                        format!("source frame {}", frame.index),
                        Error::mismatch("source", format!(
                            "frame is {w}x{h} but the stream is {w0}x{h0} (every frame must have the first frame's size)"
                        )),
                    ));
                }
            }
            size = Some((w, h));
            Ok(frame)
        });
        match checked {
            Ok(frame) => {
                if !deliver(classifier.push(frame)) {
                    return;
                }
            }
            Err(e) => {
                // Frames before the error are delivered first, in order.
                if deliver(classifier.finish()) {
                    let _ = tx.send(Err(e));
                }
                return;
            }
        }
    }
}

/// A source frame re-stamped as an output frame.
fn as_output(frame: &Frame, slot: &Slot) -> Frame {
    let mut f = frame.clone();
    f.index = slot.index;
    f.pts = slot.pts;
    f
}

/// The planner of a stream whose first frame (after any segment warm-up) is `first`.
fn start_planner(timing: Timing, plan: &Timeline, first: &Frame) -> Planner {
    match plan.segment {
        None => Planner::new(timing),
        // A segment continues the whole run's numbering (source times start at 0).
        Some(_) => Planner::resume(timing, first.index, first.pts),
    }
}

/// What one planned output slot becomes.
enum Act {
    /// A source frame passes through (a keyframe, or the nearer one across a cut).
    Pass(Frame),
    /// An in-between at the slot's `t` (relative to the pair of distinct drawings).
    Synth,
}

fn flow_stage(
    method: &dyn Method,
    stats: &StageStats,
    timing: Timing,
    plan: Timeline,
    rx: Receiver<Result<Analysed>>,
    tx: Sender<Result<Work>>,
) {
    let mut planner: Option<Planner> = None;
    // The last distinct drawing, and the held repeats after it.
    let mut prev: Option<Analysed> = None;
    let mut held: Vec<Frame> = Vec::new();
    let send = |w: Result<Work>| -> bool {
        let failed = w.is_err();
        tx.send(w).is_ok() && !failed
    };
    let last = |planner: &mut Option<Planner>, p: &Analysed| -> Option<Work> {
        let slot = planner.as_mut()?.last(p.frame.pts)?;
        plan.emits(p.frame.index)
            .then(|| Work::Pass(as_output(&p.frame, &slot)))
    };
    for item in rx.iter() {
        let cur = match item {
            Ok(a) => a,
            Err(e) => {
                // Everything before the error is out (each drawing went out as it came).
                send(Err(e));
                return;
            }
        };
        let pl = planner.get_or_insert_with(|| start_planner(timing, &plan, &cur.frame));
        if cur.key.is_none() {
            if prev.is_none() {
                send(Err(stage_err(
                    "flow",
                    format!("source frame {}", cur.frame.index),
                    Error::Internal("a held frame before any drawing"),
                )));
                return;
            }
            held.push(cur.frame);
            continue;
        }
        if let Some(p) = prev.take() {
            if !flow_span(method, stats, pl, &plan, &p, &held, &cur, &send) {
                return;
            }
            held.clear();
        }
        // The drawing's own output goes out now, right after the in-betweens before it: its
        // latency does not wait for the next source frame.
        if let Some(w) = last(&mut planner, &cur) {
            if !send(Ok(w)) {
                return;
            }
        }
        prev = Some(cur);
    }
}

/// Plans and sends the outputs between the distinct drawings `p` and `cur` (with the held
/// repeats of `p` between them); false when the stage must stop.
#[allow(clippy::too_many_arguments)]
fn flow_span(
    method: &dyn Method,
    stats: &StageStats,
    planner: &mut Planner,
    plan: &Timeline,
    p: &Analysed,
    held: &[Frame],
    cur: &Analysed,
    send: &dyn Fn(Result<Work>) -> bool,
) -> bool {
    let (k0, k1) = match (&p.key, &cur.key) {
        (Some(a), Some(b)) => (a, b),
        _ => unreachable!("flow_span is called with two drawings"),
    };
    let at = || format!("source frames {} and {}", p.frame.index, cur.frame.index);
    let (pa, pb) = (p.frame.pts, cur.frame.pts);
    let span = match pb.checked_sub(pa).filter(|s| !s.is_zero()) {
        Some(s) => s,
        None => {
            return send(Err(stage_err(
                "flow",
                at(),
                Error::format(
                    "source",
                    format!("timestamps must increase (got {pb} s after {pa} s)"),
                ),
            )))
        }
    };
    // Every source interval from p through its repeats to cur keeps its planned slots; their
    // times are placed between the two drawings.
    let starts: Vec<&Frame> = std::iter::once(&p.frame).chain(held.iter()).collect();
    let mut acts: Vec<(Slot, Act)> = Vec::new();
    for (j, q0) in starts.iter().enumerate() {
        let q1 = starts.get(j + 1).map_or(pb, |f| f.pts);
        // The drawing's own slot went out when it arrived (`flow_stage`); its repeats' slots
        // are in-betweens.
        let slots = match planner.interval_from(q0.pts, q1, j == 0) {
            Ok(s) => s,
            Err(e) => return send(Err(stage_err("flow", at(), e))),
        };
        if !plan.emits(q0.index) {
            continue;
        }
        if j > 0 {
            stats.held.fetch_add(1, Ordering::Relaxed);
        }
        for mut slot in slots {
            if j == 0 && slot.pass {
                acts.push((slot, Act::Pass(as_output(&p.frame, &slot))));
                continue;
            }
            let t = slot
                .pts
                .checked_sub(pa)
                .and_then(|o| o.checked_div(span))
                .map(|t| t.to_f64());
            let Some(t) = t else {
                return send(Err(stage_err(
                    "flow",
                    at(),
                    Error::Overflow("timestamp arithmetic"),
                )));
            };
            slot.t = t;
            slot.pass = false;
            if cur.cut_before {
                let near = if t < 0.5 { &p.frame } else { &cur.frame };
                acts.push((slot, Act::Pass(as_output(near, &slot))));
            } else {
                acts.push((slot, Act::Synth));
            }
        }
    }
    if cur.cut_before && plan.emits(p.frame.index) {
        stats.cuts.fetch_add(1, Ordering::Relaxed);
    }
    // Source frames before the first in-between go out before the pair's flow is computed, so
    // their latency does not include it.
    let lead = acts
        .iter()
        .take_while(|(_, a)| matches!(a, Act::Pass(_)))
        .count();
    let mut acts = acts.into_iter();
    for (_, act) in acts.by_ref().take(lead) {
        if let Act::Pass(f) = act {
            if !send(Ok(Work::Pass(f))) {
                return false;
            }
        }
    }
    let rest: Vec<(Slot, Act)> = acts.collect();
    if rest.is_empty() {
        return true;
    }
    let needs_pair = rest.iter().any(|(_, a)| matches!(a, Act::Synth));
    let pair = if needs_pair {
        match stats.timed(FLOW, || guarded(|| method.flow(k0, k1))) {
            Ok(state) => Some(Arc::new(Pair {
                k0: k0.clone(),
                k1: k1.clone(),
                state,
            })),
            Err(e) => return send(Err(stage_err("flow", at(), e))),
        }
    } else {
        None
    };
    for (slot, act) in rest {
        let w = match act {
            Act::Pass(f) => Work::Pass(f),
            Act::Synth => Work::Synth {
                pair: pair.clone().expect("pair made when needed"),
                slot,
                deep: p.frame.is_deep(),
                alpha: p.frame.has_alpha() || cur.frame.has_alpha(),
            },
        };
        if !send(Ok(w)) {
            return false;
        }
    }
    true
}

fn synth_stage(
    method: &dyn Method,
    stats: &StageStats,
    rx: Receiver<Result<Work>>,
    tx: Sender<Result<Work>>,
) {
    let mut stream = StreamState::default();
    for item in rx.iter() {
        let out = match item {
            Ok(Work::Synth {
                pair,
                slot,
                deep,
                alpha,
            }) => match stats.timed(SYNTH, || {
                guarded(|| {
                    if alpha {
                        let (img, a) = method.synth_alpha(&pair, slot.t, &mut stream)?;
                        Ok((img, Some(a)))
                    } else {
                        Ok((method.synth(&pair, slot.t, &mut stream)?, None))
                    }
                })
            }) {
                Ok((img, alpha)) => check_shape(&pair, img)
                    .and_then(|img| Ok((img, check_alpha(&pair, alpha)?)))
                    .map(|(img, alpha)| Work::Post {
                        pair,
                        slot,
                        img,
                        alpha,
                        deep,
                    }),
                Err(e) => Err(e),
            }
            .map_err(|e| stage_err("synth", describe_slot(&slot), e)),
            other => other,
        };
        let failed = out.is_err();
        if tx.send(out).is_err() || failed {
            return;
        }
    }
}

fn describe_slot(slot: &Slot) -> String {
    format!("output frame {} (t = {:.4})", slot.index, slot.t)
}

fn check_alpha(pair: &Pair, alpha: Option<GrayF32>) -> Result<Option<GrayF32>> {
    let (h, w, _) = pair.k0.image.dim();
    match alpha {
        Some(a) if a.dim() != (h, w) => Err(Error::mismatch(
            "synth",
            format!(
                "the method returned an alpha of shape {:?}, expected {:?}",
                a.dim(),
                (h, w)
            ),
        )),
        other => Ok(other),
    }
}

fn check_shape(pair: &Pair, img: RgbF32) -> Result<RgbF32> {
    if img.dim() != pair.k0.image.dim() {
        return Err(Error::mismatch(
            "synth",
            format!(
                "the method returned an image of shape {:?}, expected {:?}",
                img.dim(),
                pair.k0.image.dim()
            ),
        ));
    }
    Ok(img)
}

fn post_stage(
    method: &dyn Method,
    stats: &StageStats,
    rx: Receiver<Result<Work>>,
    tx: Sender<Result<Frame>>,
) {
    for item in rx.iter() {
        let out = match item {
            Ok(Work::Post {
                pair,
                slot,
                img,
                alpha: None,
                deep,
            }) => stats
                .timed(POST, || guarded(|| method.post(&pair, img, slot.t)))
                .and_then(|img| check_shape(&pair, img))
                .map(|img| {
                    if deep {
                        Frame::from_f32_deep(slot.index, slot.pts, &img)
                    } else {
                        Frame::from_f32(slot.index, slot.pts, &img)
                    }
                })
                .map_err(|e| stage_err("post", describe(&pair, &slot), e)),
            Ok(Work::Post {
                pair,
                slot,
                img,
                alpha: Some(a),
                deep,
            }) => stats
                .timed(POST, || {
                    guarded(|| method.post_alpha(&pair, img, a, slot.t))
                })
                .and_then(|(img, a)| Ok((check_shape(&pair, img)?, a)))
                .and_then(|(img, a)| Ok((img, check_alpha(&pair, Some(a))?.expect("some"))))
                // Un-premultiplied and quantized with its alpha.
                .map(|(img, a)| Frame::from_f32_rgba(slot.index, slot.pts, &img, &a, deep))
                .map_err(|e| stage_err("post", describe(&pair, &slot), e)),
            Ok(Work::Pass(f)) => Ok(f),
            Ok(Work::Synth { slot, .. }) => Err(stage_err(
                "post",
                describe_slot(&slot),
                Error::Internal("unsynthesized work reached post"),
            )),
            Err(e) => Err(e),
        };
        let failed = out.is_err();
        if tx.send(out).is_err() || failed {
            return;
        }
    }
}

/// What a finished [`run`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunReport {
    /// Source frames read.
    pub source_frames: u64,
    /// Output frames written.
    pub written: u64,
    /// Per-stage work counts and busy time, in [`STAGES`] order.
    pub stages: Vec<StageTime>,
    /// Held source frames whose output times were synthesized between drawings (dedup).
    pub held: u64,
    /// Timestamp jumps treated as cuts.
    pub cuts: u64,
}

/// Options of [`run`].
#[derive(Clone)]
pub struct RunOptions {
    /// Output times.
    pub timing: Timing,
    /// Channel capacity between stages (1..=64).
    pub queue: usize,
    /// Set to stop intake (Ctrl-C).
    pub stop: StopFlag,
    /// Called by `encode` after each written frame with the number written so far.
    pub on_frame: Option<Arc<dyn Fn(u64) + Send + Sync>>,
    /// Held frames, timestamp cuts and the segment (default: none). With a segment, [`run`]
    /// reads only the frames the segment needs from the source.
    pub timeline: Timeline,
    /// Emission deadlines (live streams under a latency budget): `encode` emits a stand-in for
    /// an output frame that is not ready by its deadline and drops the real one when it comes.
    pub guard: Option<Arc<dyn DeadlineGuard>>,
    /// On a stop by [`RunOptions::stop`], discard the output (the sink is dropped, not
    /// finished, so its temporary file or folder is removed) and return [`Error::Cancelled`]
    /// instead of completing it: the all-or-nothing outputs of `interp`. Default false (a live
    /// run's recording is complete up to the stop).
    pub discard_on_stop: bool,
}

/// Deadlines of the output frames of a live stream, for the `encode` stage (see
/// [`RunOptions::guard`]). Output frames are expected in index order, one index after another.
pub trait DeadlineGuard: Send + Sync {
    /// Time left until output frame `index` is due, or None while its deadline is not known
    /// (the source frames it waits for have not arrived).
    fn time_left(&self, index: u64) -> Option<Duration>;
    /// The frame to emit in place of `index` when it is not ready in time (None: wait for it).
    fn stand_in(&self, index: u64) -> Option<Frame>;
    /// The real frame `index` came after its stand-in was emitted; it is dropped.
    fn superseded(&self, index: u64);
    /// Index of the first output frame (guarded like the rest).
    fn first_index(&self) -> u64 {
        0
    }
    /// How early before a deadline `encode` gives up waiting and emits the stand-in (on top of
    /// the longest recent sink write). Default [`GUARD_MARGIN`].
    fn margin(&self) -> Duration {
        GUARD_MARGIN
    }
}

/// The guard margin for a latency budget: a quarter of it, between [`GUARD_MARGIN`] and
/// [`GUARD_MARGIN_MAX`]: room for the `encode` thread's wake-up when the machine itself stalls
/// (see `docs/TUNING.md`).
pub fn guard_margin(budget: Duration) -> Duration {
    (budget / 4).clamp(GUARD_MARGIN, GUARD_MARGIN_MAX)
}

/// Upper bound of [`guard_margin`].
pub const GUARD_MARGIN_MAX: Duration = Duration::from_millis(16);

/// How early before a deadline `encode` gives up waiting and emits the stand-in, on top of the
/// longest recent sink write (which the stand-in's emission also takes): room for the thread's
/// wake-up on a busy or virtualized machine (a 300 s run with 3 ms had one frame 0.6 ms late).
pub const GUARD_MARGIN: Duration = Duration::from_millis(6);
/// How often `encode` looks again while the next frame's deadline is not known.
const GUARD_POLL: Duration = Duration::from_millis(4);

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            timing: Timing::default(),
            queue: 4,
            stop: StopFlag::default(),
            on_frame: None,
            timeline: Timeline::default(),
            guard: None,
            discard_on_stop: false,
        }
    }
}

/// Runs the whole pipeline from `source` to `sink` on six named threads. Returns when the sink
/// is complete; the first error (by stream order) comes back as [`Error::Stage`]; a stop by
/// [`RunOptions::stop`] completes the sink with the frames in flight and returns
/// [`Error::Interrupted`] (with [`RunOptions::discard_on_stop`]: drops the sink and returns
/// [`Error::Cancelled`]).
pub fn run(
    source: Box<dyn Source>,
    sink: Box<dyn Sink>,
    method: Arc<dyn Method>,
    opts: &RunOptions,
) -> Result<RunReport> {
    let (core, in_tx, out_rx) = Core::spawn_plan(
        method,
        opts.timing,
        opts.timeline,
        opts.queue.clamp(1, 64),
        opts.stop.clone(),
    )?;
    let source: Box<dyn Source> = match &opts.timeline.segment {
        Some(seg) => Box::new(timeline::SegmentSource::new(
            source,
            seg,
            opts.timeline.dedup.as_ref(),
        )),
        None => source,
    };
    let stop = opts.stop.clone();
    let stats = core.stats();
    let st = stats.clone();
    let decode = std::thread::Builder::new()
        .name("decode".into())
        .spawn(move || decode_stage(source, &st, in_tx, stop))
        .map_err(|e| Error::io("thread decode", e))?;
    let on_frame = opts.on_frame.clone();
    let guard = opts.guard.clone();
    let discard = opts.discard_on_stop.then(|| opts.stop.clone());
    let encode = std::thread::Builder::new()
        .name("encode".into())
        .spawn({
            let st = stats.clone();
            move || encode_stage(sink, &st, out_rx, on_frame, guard, discard)
        })
        .map_err(|e| Error::io("thread encode", e))?;
    let written = encode.join().unwrap_or_else(|p| {
        Err(Error::Panicked {
            what: "the encode stage",
            message: panic_message(p.as_ref()),
        })
    });
    // On an error, upstream stages may be waiting on a source that blocks (an idle pipe);
    // they end on their next channel operation. Do not wait for them.
    let written = written?;
    core.join();
    let source_frames = if opts.stop.is_stopped() && !decode.is_finished() {
        // The decoder may be blocked reading a pipe; it ends with the process.
        None
    } else {
        decode.join().ok()
    };
    if opts.stop.is_stopped() {
        if opts.discard_on_stop {
            return Err(Error::Cancelled { written });
        }
        return Err(Error::Interrupted { written });
    }
    Ok(RunReport {
        source_frames: source_frames.unwrap_or(0),
        written,
        stages: stats.snapshot(),
        held: stats.held(),
        cuts: stats.cuts(),
    })
}

fn decode_stage(
    mut source: Box<dyn Source>,
    stats: &StageStats,
    tx: Sender<Result<Frame>>,
    stop: StopFlag,
) -> u64 {
    let mut n = 0;
    while !stop.is_stopped() {
        let next = stats.timed(DECODE, || guarded(|| Ok(source.next())));
        let Some(item) = next.unwrap_or_else(|e| Some(Err(e))) else {
            break;
        };
        let item = item.map_err(|e| stage_err("decode", format!("source frame {n}"), e));
        let failed = item.is_err();
        if tx.send(item).is_err() || failed {
            break;
        }
        n += 1;
    }
    n
}

/// The deadline-guarded receiving end of the pipeline's output, shared by the `encode` stage of
/// [`run`] and [`Interpolator::pull`](crate::interp::Interpolator::pull): with a
/// [`DeadlineGuard`], waiting for output frame `next` ends at its deadline less the guard's
/// margin (and the longest recent write, [`GuardedOutput::wrote`]) with its stand-in, and the
/// real frame, when it comes, is dropped ([`DeadlineGuard::superseded`]). Without a guard it
/// is a plain receive.
pub struct GuardedOutput {
    guard: Option<Arc<dyn DeadlineGuard>>,
    /// Indices emitted as stand-ins whose real frames are still to come (and be dropped).
    replaced: std::collections::BTreeSet<u64>,
    /// The longest recent write of an emitted frame, decaying (a stand-in takes one too
    /// before its deadline).
    write_max: Duration,
}

/// What [`GuardedOutput::try_next`] found.
pub enum Ready {
    /// An output frame (or the stream's error); `true` when it is a stand-in.
    Item(Result<Frame>, bool),
    /// Nothing yet.
    Empty,
    /// The upstream stages are done.
    Done,
}

impl GuardedOutput {
    /// The output side under `guard` (None: no deadlines).
    pub fn new(guard: Option<Arc<dyn DeadlineGuard>>) -> GuardedOutput {
        GuardedOutput {
            guard,
            replaced: Default::default(),
            write_max: Duration::ZERO,
        }
    }

    /// Whether a guard is set.
    pub fn is_guarded(&self) -> bool {
        self.guard.is_some()
    }

    fn margin(&self) -> Duration {
        self.guard.as_ref().map_or(GUARD_MARGIN, |g| g.margin()) + self.write_max
    }

    /// Records that emitting a frame took `took` (it widens the margin for a while).
    pub fn wrote(&mut self, took: Duration) {
        self.write_max = took
            .max(self.write_max.mul_f64(0.95))
            .min(Duration::from_millis(20));
    }

    /// True (and the real frame then dropped) for a real frame whose stand-in went out.
    fn superseded(&mut self, item: &Result<Frame>, stand_in: bool) -> bool {
        match item {
            Ok(f) if !stand_in && self.replaced.remove(&f.index) => {
                if let Some(g) = &self.guard {
                    g.superseded(f.index);
                }
                true
            }
            Ok(f) if stand_in => {
                self.replaced.insert(f.index);
                false
            }
            _ => false,
        }
    }

    /// The next output item, waiting: with a guard and a known `next` index, only until that
    /// frame's deadline (minus the margin), then its stand-in. None: the upstream stages are
    /// done.
    pub fn next(
        &mut self,
        rx: &Receiver<Result<Frame>>,
        next: Option<u64>,
    ) -> Option<(Result<Frame>, bool)> {
        loop {
            let (item, stand_in) = match self.wait(rx, next, None) {
                Ready::Item(item, stand_in) => (item, stand_in),
                Ready::Empty | Ready::Done => return None,
            };
            if !self.superseded(&item, stand_in) {
                return Some((item, stand_in));
            }
        }
    }

    /// The next output item if one is ready now (or frame `next`'s deadline has come: its
    /// stand-in), without waiting.
    pub fn try_next(&mut self, rx: &Receiver<Result<Frame>>, next: Option<u64>) -> Ready {
        loop {
            let (item, stand_in) = match rx.try_recv() {
                Ok(item) => (item, false),
                Err(crossbeam_channel::TryRecvError::Disconnected) => return Ready::Done,
                Err(crossbeam_channel::TryRecvError::Empty) => match (&self.guard, next) {
                    (Some(g), Some(n)) => match g.time_left(n) {
                        Some(left) if left <= self.margin() => match g.stand_in(n) {
                            Some(f) => (Ok(f), true),
                            None => return Ready::Empty,
                        },
                        _ => return Ready::Empty,
                    },
                    _ => return Ready::Empty,
                },
            };
            if !self.superseded(&item, stand_in) {
                return Ready::Item(item, stand_in);
            }
        }
    }

    /// [`GuardedOutput::next`] that waits no later than `until` ([`Ready::Empty`] then).
    pub fn next_until(
        &mut self,
        rx: &Receiver<Result<Frame>>,
        next: Option<u64>,
        until: Instant,
    ) -> Ready {
        loop {
            match self.wait(rx, next, Some(until)) {
                Ready::Item(item, stand_in) => {
                    if !self.superseded(&item, stand_in) {
                        return Ready::Item(item, stand_in);
                    }
                }
                other => return other,
            }
        }
    }

    fn wait(
        &self,
        rx: &Receiver<Result<Frame>>,
        next: Option<u64>,
        until: Option<Instant>,
    ) -> Ready {
        let received = |r: std::result::Result<Result<Frame>, RecvTimeoutError>| match r {
            Ok(f) => Ready::Item(f, false),
            Err(RecvTimeoutError::Timeout) => Ready::Empty,
            Err(RecvTimeoutError::Disconnected) => Ready::Done,
        };
        // A plain receive, bounded by `until` when given.
        let plain = |rx: &Receiver<Result<Frame>>| match until {
            None => rx.recv().map_or(Ready::Done, |f| Ready::Item(f, false)),
            Some(u) => received(rx.recv_deadline(u)),
        };
        let (Some(g), Some(next)) = (&self.guard, next) else {
            return plain(rx);
        };
        let margin = self.margin();
        loop {
            let wait = match g.time_left(next) {
                Some(left) if left <= margin => match g.stand_in(next) {
                    Some(f) => return Ready::Item(Ok(f), true),
                    None => return plain(rx),
                },
                Some(left) => left - margin,
                None => GUARD_POLL,
            };
            let wait = match until {
                Some(u) => {
                    let rest = u.saturating_duration_since(Instant::now());
                    if rest.is_zero() {
                        return Ready::Empty;
                    }
                    wait.min(rest)
                }
                None => wait,
            };
            match rx.recv_timeout(wait) {
                Ok(f) => return Ready::Item(f, false),
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return Ready::Done,
            }
        }
    }
}

fn encode_stage(
    mut sink: Box<dyn Sink>,
    stats: &StageStats,
    rx: Receiver<Result<Frame>>,
    on_frame: Option<Arc<dyn Fn(u64) + Send + Sync>>,
    guard: Option<Arc<dyn DeadlineGuard>>,
    discard: Option<StopFlag>,
) -> Result<u64> {
    let mut written = 0u64;
    let mut last: Option<u64> = None;
    let first = guard.as_ref().map(|g| g.first_index());
    if guard.is_some() {
        // Deadlines: this thread must wake on time however busy the compute threads are.
        crate::os::raise_thread_priority();
    }
    let mut out = GuardedOutput::new(guard);
    while let Some((item, _)) = out.next(&rx, last.map(|l| l + 1).or(first)) {
        let frame = item?;
        let w0 = Instant::now();
        stats
            .timed(ENCODE, || guarded(|| sink.write(&frame)))
            .map_err(|e| stage_err("encode", format!("output frame {}", frame.index), e))?;
        out.wrote(w0.elapsed());
        last = Some(frame.index);
        written += 1;
        if let Some(f) = &on_frame {
            f(written);
        }
    }
    if discard.is_some_and(|s| s.is_stopped()) {
        // Stopped: the output is incomplete; dropping the sink removes it.
        drop(sink);
        return Ok(written);
    }
    sink.finish()
        .map_err(|e| stage_err("encode", "finishing the output".into(), e))
}
