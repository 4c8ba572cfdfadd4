//! The implementation of `brushflowinterp`.
//!
//! One sink and one source pad; the work runs on the streaming thread of the sink pad and on
//! the Interpolator's own stage threads. Per input buffer: the buffer becomes a
//! [`brushflow::frame::Frame`] (kept too, so a source frame goes out as the very same bytes),
//! is pushed into the Interpolator, and the outputs owed by the frames before it are pulled
//! (waiting at most until their deadlines under a budget); the newest pair stays in flight
//! while the next frame comes. A source frame's own output is held until the next input
//! arrives, so at EOS (or before a discontinuity) it can take the duration that keeps the
//! stream as long as the input. Buffers and events go downstream only after the state lock
//! is released (a QoS event from downstream may come back on the same thread).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{LazyLock, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use brushflow::frame::{Frame, Rational};
use brushflow::interp::{
    FrameStats, InterpOptions, InterpStats, Interpolator, LiveControl, MethodKind, MethodSpec,
    Push, Timing,
};
use brushflow::pipeline::{DedupOptions, Timeline};
use gst::glib;
use gst::prelude::*;
use gst::subclass::prelude::*;

use super::pixels::{self, Format, FORMATS};
use super::{Backend, Level, Method, Quality};

static CAT: LazyLock<gst::DebugCategory> = LazyLock::new(|| {
    gst::DebugCategory::new(
        "brushflowinterp",
        gst::DebugColorFlags::empty(),
        Some("brushflow frame interpolation"),
    )
});

/// A timestamp step over this many nominal source intervals restarts the interpolation (as
/// `--gap-cut 3` in `interp` makes a cut; here nothing is filled across it).
const GAP_INTERVALS: u64 = 3;
/// Input buffers kept for bit-exact pass-through (outputs wait for at most a few of them).
const KEPT_INPUTS: usize = 16;
/// With a budget, the part of a source interval a buffer's chain call waits for the newest
/// pair's outputs (the rest is left for the buffers going downstream and the next arrival).
const LIVE_WAIT: f64 = 0.75;

fn interval_of(r: Rational) -> Option<Duration> {
    brushflow::realtime::pacing::interval_of(r)
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Settings {
    method: Method,
    quality: Quality,
    backend: Backend,
    factor: u32,
    budget_ms: u32,
    level: Level,
    dedup: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            method: Method::Composite,
            quality: Quality::Balanced,
            backend: Backend::Cpu,
            factor: 2,
            budget_ms: 0,
            level: Level::Auto,
            dedup: true,
        }
    }
}

impl Settings {
    /// The library's options for a stream timed by `timing`.
    fn options(&self, timing: Timing) -> InterpOptions {
        let kind = match self.method {
            Method::Composite => MethodKind::Composite,
            Method::Warp => MethodKind::Warp,
            Method::Blend => MethodKind::Blend,
            Method::Learned => MethodKind::Learned,
        };
        let quality = match self.quality {
            Quality::Fast => brushflow::Quality::Fast,
            Quality::Balanced => brushflow::Quality::Balanced,
        };
        let backend = match self.backend {
            Backend::Auto => brushflow::gpu::Backend::Auto,
            Backend::Cpu => brushflow::gpu::Backend::Cpu,
            Backend::Gpu => brushflow::gpu::Backend::Gpu,
        };
        InterpOptions {
            method: MethodSpec {
                quiet: true,
                ..MethodSpec::new(kind, quality).on(backend)
            },
            timing,
            timeline: Timeline {
                dedup: self.dedup.then(DedupOptions::default),
                ..Timeline::default()
            },
            live: (self.budget_ms > 0).then(|| LiveControl {
                budget: Duration::from_millis(self.budget_ms as u64),
                level: self.level.pinned(),
                // The controller's steps and their reasons on stderr (as `live --trace`).
                trace: std::env::var_os("BRUSHFLOW_TRACE_CONTROLLER").is_some_and(|v| v != "0"),
                ..LiveControl::default()
            }),
            ..InterpOptions::default()
        }
    }
}

/// What the caps fixed.
#[derive(Clone)]
struct Negotiated {
    in_caps: gst::Caps,
    in_info: gst_video::VideoInfo,
    out_info: gst_video::VideoInfo,
    format: Format,
    /// Source rate (None: variable, timed by PTS).
    in_rate: Option<Rational>,
    /// Output frame duration at a fixed output rate.
    out_duration: Option<gst::ClockTime>,
    timing: Timing,
    /// The factor property the timing was made from.
    factor: u32,
    passthrough: bool,
}

/// Totals of interpolators already replaced (a settings change), added to the current one's.
#[derive(Default)]
struct Retired {
    misses: u64,
    stand_ins: u64,
    fallbacks: u64,
    steps_down: u64,
    steps_up: u64,
    late_hints: u64,
    levels: BTreeMap<String, u64>,
    /// Latency percentiles of the last one (ms).
    p50_ms: f64,
    p99_ms: f64,
}

#[derive(Default)]
struct State {
    neg: Option<Negotiated>,
    interp: Option<Interpolator>,
    built_with: Option<Settings>,
    /// Element push number of the current interpolator's source frame 0.
    interp_base: u64,
    /// PTS of the first frame since the last restart (output times are relative to it).
    base: Option<gst::ClockTime>,
    /// The last input: push number, PTS, end (PTS + duration when known).
    last_in: Option<(u64, gst::ClockTime, Option<gst::ClockTime>)>,
    /// Input buffers by push number.
    inputs: BTreeMap<u64, gst::Buffer>,
    /// Input buffers taken (the element's push numbers).
    pushes: u64,
    /// The newest output when it is a copy of the newest input (held until the next input).
    held: Option<gst::Buffer>,
    discont_next: bool,
    /// The output copy of this push number is dropped once (a settings change re-pushes the
    /// last frame into the new interpolator to start the next pair there).
    skip_source: Option<u64>,
    frames_in: u64,
    frames_out: u64,
    restarts: u64,
    retired: Retired,
    segment: Option<gst::FormattedSegment<gst::ClockTime>>,
}

/// Items to send downstream once the state lock is released, in order.
enum Out {
    Buffer(gst::Buffer),
    Event(gst::Event),
}

pub struct BrushflowInterp {
    sinkpad: gst::Pad,
    srcpad: gst::Pad,
    settings: Mutex<Settings>,
    state: Mutex<State>,
    /// Lateness (ns) reported by QoS events, not yet passed to the interpolator.
    late_ns: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn clock_to_rational(t: gst::ClockTime) -> Rational {
    Rational::new(t.nseconds(), 1_000_000_000).expect("non-zero denominator")
}

fn rational_to_clock(r: Rational) -> Option<gst::ClockTime> {
    let ns = (r.num() as u128 * 1_000_000_000 + r.den() as u128 / 2) / r.den() as u128;
    u64::try_from(ns).ok().map(gst::ClockTime::from_nseconds)
}

fn fraction_to_rational(f: gst::Fraction) -> Option<Rational> {
    if f.numer() <= 0 || f.denom() <= 0 {
        return None;
    }
    Rational::new(f.numer() as u64, f.denom() as u64)
}

/// `caps` with every structure's framerate widened to any rate.
fn any_rate(caps: &gst::Caps) -> gst::Caps {
    let mut caps = caps.clone();
    for s in caps.make_mut().iter_mut() {
        s.set(
            "framerate",
            gst::FractionRange::new(gst::Fraction::new(0, 1), gst::Fraction::new(i32::MAX, 1)),
        );
    }
    caps
}

impl BrushflowInterp {
    fn fail(&self, what: &str) -> gst::FlowError {
        gst::element_imp_error!(self, gst::StreamError::Failed, ("brushflow: {}", what));
        gst::FlowError::Error
    }

    /// Builds the interpolator for the current settings and caps.
    fn build(&self, st: &mut State, settings: &Settings) -> Result<(), gst::FlowError> {
        let neg = st.neg.as_ref().ok_or(gst::FlowError::NotNegotiated)?;
        let opts = settings.options(neg.timing);
        // A variable-rate stream is timed by its PTS; the rate only sizes the controller's
        // throughput test.
        let rate = neg.in_rate.unwrap_or(Rational::from_int(30));
        let interp = Interpolator::new(&opts, rate).map_err(|e| self.fail(&error_chain(&e)))?;
        st.interp = Some(interp);
        st.built_with = Some(*settings);
        st.interp_base = st.pushes;
        gst::debug!(CAT, imp = self, "interpolator built: {:?}", opts);
        Ok(())
    }

    fn retire(st: &mut State) {
        if let Some(i) = st.interp.take() {
            let s = i.stats();
            let r = &mut st.retired;
            r.misses += s.deadline_misses;
            r.stand_ins += s.stand_ins;
            r.fallbacks += s.fallbacks;
            r.steps_down += s.steps_down;
            r.steps_up += s.steps_up;
            r.late_hints += s.late_hints;
            for (k, v) in s.levels {
                *r.levels.entry(k).or_insert(0) += v;
            }
            r.p50_ms = s.p50_ms;
            r.p99_ms = s.p99_ms;
        }
    }

    /// The output buffer of one pulled frame, or None when it is dropped.
    fn output_buffer(
        &self,
        st: &mut State,
        f: &Frame,
        fs: Option<FrameStats>,
    ) -> Result<Option<gst::Buffer>, gst::FlowError> {
        let neg = st.neg.as_ref().ok_or(gst::FlowError::NotNegotiated)?;
        let source = fs.and_then(|s| s.source).map(|s| s + st.interp_base);
        if source.is_some() && st.skip_source == source {
            st.skip_source = None;
            return Ok(None);
        }
        let mut buffer = match source.and_then(|s| st.inputs.get(&s)) {
            // A source frame (or the stand-in of a late one): the input's own bytes.
            Some(input) => input.copy(),
            None => pixels::from_frame(f, &neg.out_info, &neg.format).map_err(|e| self.fail(&e))?,
        };
        let base = st.base.unwrap_or(gst::ClockTime::ZERO);
        let pts = rational_to_clock(f.pts).map(|p| base + p);
        {
            let b = buffer.make_mut();
            b.set_pts(pts);
            b.set_dts(gst::ClockTime::NONE);
            b.set_duration(neg.out_duration.or_else(|| {
                // Variable rate: a source interval shared by the factor.
                let (_, p, end) = st.last_in?;
                let d = end?.checked_sub(p)?;
                Some(d / neg.factor.max(1) as u64)
            }));
            b.set_offset(st.frames_out);
            b.set_offset_end(st.frames_out + 1);
            if st.discont_next {
                b.set_flags(gst::BufferFlags::DISCONT);
                st.discont_next = false;
            } else {
                b.unset_flags(gst::BufferFlags::DISCONT);
            }
        }
        st.frames_out += 1;
        Ok(Some(buffer))
    }

    /// Turns pulled frames into output items: a copy of the newest input is held back.
    fn emit(
        &self,
        st: &mut State,
        f: Frame,
        fs: Option<FrameStats>,
        out: &mut Vec<Out>,
    ) -> Result<(), gst::FlowError> {
        let newest = st.pushes.checked_sub(1);
        let is_newest = fs
            .and_then(|s| s.source)
            .map(|s| s + st.interp_base)
            .is_some_and(|s| Some(s) == newest);
        let Some(buffer) = self.output_buffer(st, &f, fs)? else {
            return Ok(());
        };
        if let Some(h) = st.held.take() {
            out.push(Out::Buffer(h));
        }
        if is_newest {
            st.held = Some(buffer);
        } else {
            out.push(Out::Buffer(buffer));
        }
        Ok(())
    }

    /// Passes on QoS lateness reported since the last call.
    fn take_lateness(&self, st: &mut State) {
        let late = self.late_ns.swap(0, Ordering::Relaxed);
        if late > 0 {
            if let Some(i) = &mut st.interp {
                i.downstream_late(Duration::from_nanos(late));
            }
        }
    }

    /// Pulls what is owed by all but the newest `keep` pushes (and whatever else is ready).
    fn pull_some(
        &self,
        st: &mut State,
        keep: usize,
        out: &mut Vec<Out>,
    ) -> Result<(), gst::FlowError> {
        self.pull_some_until(st, keep, None, out)
    }

    /// [`Self::pull_some`] that also waits for the newest pushes' outputs until `until`.
    fn pull_some_until(
        &self,
        st: &mut State,
        keep: usize,
        until: Option<Instant>,
        out: &mut Vec<Out>,
    ) -> Result<(), gst::FlowError> {
        loop {
            let Some(interp) = st.interp.as_mut() else {
                return Ok(());
            };
            let next = interp
                .pull_until(keep, until)
                .map_err(|e| self.fail(&error_chain(&e)))?;
            let Some(f) = next else { return Ok(()) };
            let fs = interp.last_frame();
            self.emit(st, f, fs, out)?;
        }
    }

    /// Ends the current stream: every frame in flight is made and sent, and the last output
    /// keeps the duration that ends where the last input ended. The interpolator stays, reset.
    fn drain(&self, st: &mut State, out: &mut Vec<Out>) -> Result<(), gst::FlowError> {
        if let Some(i) = st.interp.as_mut() {
            i.finish();
        }
        self.pull_some(st, 0, out)?;
        if let Some(mut h) = st.held.take() {
            if let Some((_, _, Some(end))) = st.last_in {
                let b = h.make_mut();
                if let Some(p) = b.pts() {
                    b.set_duration(end.checked_sub(p));
                }
            }
            out.push(Out::Buffer(h));
        }
        if let Some(i) = st.interp.as_mut() {
            i.reset().map_err(|e| self.fail(&error_chain(&e)))?;
        }
        st.base = None;
        st.last_in = None;
        st.discont_next = true;
        st.restarts += 1;
        Ok(())
    }

    /// Drops everything in flight (FLUSH): nothing is sent.
    fn drop_in_flight(&self, st: &mut State) {
        if let Some(i) = st.interp.as_mut() {
            if let Err(e) = i.reset() {
                gst::warning!(CAT, imp = self, "reset failed: {}", e);
                st.interp = None;
            }
        }
        st.held = None;
        st.inputs.clear();
        st.base = None;
        st.last_in = None;
        st.discont_next = true;
        st.skip_source = None;
    }

    fn send(&self, out: Vec<Out>) -> Result<gst::FlowSuccess, gst::FlowError> {
        for item in out {
            match item {
                Out::Buffer(b) => {
                    if let Err(e) = self.srcpad.push(b) {
                        gst::debug!(CAT, imp = self, "downstream refused a buffer: {:?}", e);
                        return Err(e);
                    }
                }
                Out::Event(e) => {
                    self.srcpad.push_event(e);
                }
            }
        }
        Ok(gst::FlowSuccess::Ok)
    }

    fn sink_chain(
        &self,
        _pad: &gst::Pad,
        buffer: gst::Buffer,
    ) -> Result<gst::FlowSuccess, gst::FlowError> {
        let settings = *lock(&self.settings);
        let arrived = Instant::now();
        let mut out = Vec::new();
        {
            let mut st = lock(&self.state);
            let Some(neg) = st.neg.clone() else {
                gst::element_imp_error!(
                    self,
                    gst::CoreError::Negotiation,
                    ("brushflow: a buffer came before the caps")
                );
                return Err(gst::FlowError::NotNegotiated);
            };
            if settings.factor != neg.factor {
                // A new factor is a new output rate: finish this stream, then tell downstream.
                self.drain(&mut st, &mut out)?;
                Self::retire(&mut st);
                let caps = neg.in_caps.clone();
                drop(st);
                self.send(std::mem::take(&mut out))?;
                if !self.set_caps(&caps) {
                    return Err(gst::FlowError::NotNegotiated);
                }
                st = lock(&self.state);
            }
            let neg = st.neg.clone().ok_or(gst::FlowError::NotNegotiated)?;
            if neg.passthrough {
                drop(st);
                return self.srcpad.push(buffer);
            }
            let Some(pts) = buffer.pts() else {
                return Err(self.fail("an input buffer has no timestamp (PTS)"));
            };
            self.take_lateness(&mut st);
            // Restart instead of blending across a discontinuity, a gap or a step back.
            if let Some((_, last, _)) = st.last_in {
                let gap = neg.in_rate.and_then(|r| {
                    let iv = rational_to_clock(r.recip()?)?;
                    Some(pts.saturating_sub(last) > iv * GAP_INTERVALS)
                });
                if buffer.flags().contains(gst::BufferFlags::DISCONT)
                    || gap == Some(true)
                    || pts <= last
                {
                    gst::debug!(CAT, imp = self, "restart at {} (after {})", pts, last);
                    self.drain(&mut st, &mut out)?;
                }
            }
            // A settings change starts at the next pair: the new interpolator gets the last
            // frame again (its copy is not sent twice) and then this one.
            if st.interp.is_some() && st.built_with != Some(settings) {
                if let Some(i) = st.interp.as_mut() {
                    i.finish();
                }
                self.pull_some(&mut st, 0, &mut out)?;
                let last = st.last_in;
                Self::retire(&mut st);
                self.build(&mut st, &settings)?;
                if let Some((n, _, _)) = last {
                    if let Some(input) = st.inputs.get(&n).cloned() {
                        st.interp_base = n;
                        st.skip_source = Some(n);
                        let base = st.base.unwrap_or(gst::ClockTime::ZERO);
                        let frame = self.frame_of(&st, &input, base, 0)?;
                        self.push_frame(&mut st, frame, &mut out)?;
                    }
                }
            }
            if st.interp.is_none() {
                self.build(&mut st, &settings)?;
            }
            let base = *st.base.get_or_insert(pts);
            let n = st.pushes;
            let local = n - st.interp_base;
            let frame = self.frame_of(&st, &buffer, base, local)?;
            let end = buffer.duration().map(|d| pts + d).or_else(|| {
                neg.in_rate
                    .and_then(|r| rational_to_clock(r.recip()?))
                    .map(|d| pts + d)
            });
            st.inputs.insert(n, buffer);
            while st.inputs.len() > KEPT_INPUTS {
                st.inputs.pop_first();
            }
            st.pushes += 1;
            st.frames_in += 1;
            st.last_in = Some((n, pts, end));
            self.push_frame(&mut st, frame, &mut out)?;
            // The newest input is here: the held copy of the one before is not the last.
            if let Some(h) = st.held.take() {
                out.push(Out::Buffer(h));
            }
            // Live (a budget): the next frame is due one interval after this one; until just
            // before then, outputs leave as soon as they are made. Otherwise only what is
            // ready now (a file source is not held up).
            let until = neg
                .in_rate
                .and_then(|r| interval_of(r))
                .filter(|_| settings.budget_ms > 0)
                .map(|iv| arrived + iv.mul_f64(LIVE_WAIT));
            self.pull_some_until(&mut st, 1, until, &mut out)?;
        }
        self.send(out)
    }

    fn frame_of(
        &self,
        st: &State,
        buffer: &gst::Buffer,
        base: gst::ClockTime,
        index: u64,
    ) -> Result<Frame, gst::FlowError> {
        let neg = st.neg.as_ref().ok_or(gst::FlowError::NotNegotiated)?;
        let pts = buffer
            .pts()
            .ok_or_else(|| self.fail("an input buffer has no timestamp (PTS)"))?;
        let rel = clock_to_rational(pts.saturating_sub(base));
        pixels::to_frame(buffer.as_ref(), &neg.in_info, &neg.format, index, rel)
            .map_err(|e| self.fail(&e))
    }

    fn push_frame(
        &self,
        st: &mut State,
        mut frame: Frame,
        out: &mut Vec<Out>,
    ) -> Result<(), gst::FlowError> {
        loop {
            let interp = st.interp.as_mut().ok_or(gst::FlowError::Error)?;
            match interp
                .push(frame)
                .map_err(|e| self.fail(&error_chain(&e)))?
            {
                Push::Accepted => return Ok(()),
                Push::Full(f) => {
                    frame = f;
                    let got = interp.pull().map_err(|e| self.fail(&error_chain(&e)))?;
                    if let Some(g) = got {
                        let fs = interp.last_frame();
                        self.emit(st, g, fs, out)?;
                    }
                }
            }
        }
    }

    /// Fixes the output caps for input `caps` and sends them downstream; false when refused.
    fn set_caps(&self, caps: &gst::Caps) -> bool {
        let settings = *lock(&self.settings);
        let in_info = match gst_video::VideoInfo::from_caps(caps) {
            Ok(i) => i,
            Err(e) => {
                gst::element_imp_error!(
                    self,
                    gst::CoreError::Negotiation,
                    ("brushflow: caps {} are not raw video: {}", caps, e)
                );
                return false;
            }
        };
        let format = match pixels::format_of(&in_info) {
            Ok(f) => f,
            Err(e) => {
                gst::element_imp_error!(self, gst::StreamError::Format, ("brushflow: {}", e));
                return false;
            }
        };
        let in_rate = fraction_to_rational(in_info.fps());
        let want = match in_rate {
            None => gst::Fraction::new(0, 1),
            Some(r) => {
                let n = r.num() as i64 * settings.factor as i64;
                match i32::try_from(n) {
                    Ok(n) => gst::Fraction::new(n, r.den() as i32),
                    Err(_) => {
                        gst::element_imp_error!(
                            self,
                            gst::CoreError::Negotiation,
                            (
                                "brushflow: output rate {} x {} overflows",
                                r,
                                settings.factor
                            )
                        );
                        return false;
                    }
                }
            }
        };
        let wide = any_rate(caps);
        let peer = self.srcpad.peer_query_caps(Some(&wide));
        let mut out_caps = peer.intersect(&wide);
        if out_caps.is_empty() {
            gst::element_imp_error!(
                self,
                gst::CoreError::Negotiation,
                ("brushflow: downstream accepts none of {}", wide)
            );
            return false;
        }
        out_caps.truncate();
        {
            let c = out_caps.make_mut();
            if let Some(s) = c.structure_mut(0) {
                if in_rate.is_none() {
                    s.set("framerate", gst::Fraction::new(0, 1));
                } else {
                    s.fixate_field_nearest_fraction("framerate", want);
                }
            }
        }
        out_caps.fixate();
        let out_info = match gst_video::VideoInfo::from_caps(&out_caps) {
            Ok(i) => i,
            Err(e) => {
                gst::element_imp_error!(
                    self,
                    gst::CoreError::Negotiation,
                    ("brushflow: output caps {}: {}", out_caps, e)
                );
                return false;
            }
        };
        let out_rate = fraction_to_rational(out_info.fps());
        let timing = match (in_rate, out_rate) {
            (Some(i), Some(o)) => match o.checked_div(i) {
                Some(q) if q.den() == 1 && q.num() >= 1 => Timing::Factor(q.num() as u32),
                _ => Timing::Fps(o),
            },
            _ => Timing::Factor(settings.factor),
        };
        let out_duration = out_rate.and_then(|r| rational_to_clock(r.recip()?));
        gst::info!(CAT, imp = self, "{} -> {} ({:?})", caps, out_caps, timing);
        {
            let mut st = lock(&self.state);
            if st.interp.is_some() {
                // New caps mid-stream: the stream before them is finished by `drain` in the
                // event handler; a new interpolator starts with the next buffer.
                Self::retire(&mut st);
            }
            st.neg = Some(Negotiated {
                in_caps: caps.clone(),
                in_info,
                out_info,
                format,
                in_rate,
                out_duration,
                timing,
                factor: settings.factor,
                passthrough: timing == Timing::Factor(1),
            });
            st.inputs.clear();
            st.base = None;
            st.last_in = None;
        }
        self.srcpad.push_event(gst::event::Caps::new(&out_caps))
    }

    fn sink_event(&self, pad: &gst::Pad, event: gst::Event) -> bool {
        use gst::EventView;
        gst::log!(CAT, obj = pad, "event {:?}", event);
        match event.view() {
            EventView::Caps(c) => {
                let caps = c.caps_owned();
                let mut out = Vec::new();
                let drained = {
                    let mut st = lock(&self.state);
                    if st.interp.is_some() && st.last_in.is_some() {
                        self.drain(&mut st, &mut out)
                    } else {
                        Ok(())
                    }
                };
                if drained.is_err() || self.send(out).is_err() {
                    return false;
                }
                self.set_caps(&caps)
            }
            EventView::Segment(s) => {
                let mut out = Vec::new();
                {
                    let mut st = lock(&self.state);
                    if st.interp.is_some()
                        && st.last_in.is_some()
                        && self.drain(&mut st, &mut out).is_err()
                    {
                        return false;
                    }
                    st.segment = s.segment().clone().downcast::<gst::ClockTime>().ok();
                }
                out.push(Out::Event(event));
                self.send(out).is_ok()
            }
            EventView::Gap(_) | EventView::Eos(_) => {
                let mut out = Vec::new();
                {
                    let mut st = lock(&self.state);
                    let passthrough = st.neg.as_ref().is_some_and(|n| n.passthrough);
                    if !passthrough
                        && st.interp.is_some()
                        && st.last_in.is_some()
                        && self.drain(&mut st, &mut out).is_err()
                    {
                        return false;
                    }
                }
                let is_eos = event.type_() == gst::EventType::Eos;
                gst::debug!(
                    CAT,
                    imp = self,
                    "{} after {} outputs",
                    event.type_(),
                    out.len()
                );
                if self.send(out).is_err() {
                    return false;
                }
                if is_eos {
                    // The totals on the bus (`gst-launch-1.0 -m` prints them), before the EOS
                    // that ends the pipeline (and gst-launch) reaches the sink.
                    let stats = self.stats();
                    gst::info!(CAT, imp = self, "at EOS: {}", stats);
                    let msg = gst::message::Element::builder(stats)
                        .src(&*self.obj())
                        .build();
                    let _ = self.obj().post_message(msg);
                }
                self.srcpad.push_event(event)
            }
            EventView::FlushStop(_) => {
                self.drop_in_flight(&mut lock(&self.state));
                self.srcpad.push_event(event)
            }
            _ => gst::Pad::event_default(pad, Some(&*self.obj()), event),
        }
    }

    fn src_event(&self, pad: &gst::Pad, event: gst::Event) -> bool {
        if let gst::EventView::Qos(q) = event.view() {
            let (_, _, diff, _) = q.get();
            if diff > 0 {
                gst::debug!(CAT, imp = self, "downstream late by {} ns", diff);
                self.late_ns.fetch_max(diff as u64, Ordering::Relaxed);
            }
        }
        gst::Pad::event_default(pad, Some(&*self.obj()), event)
    }

    /// Our caps on `pad` given what the other side's peer accepts (any rate on our side).
    fn caps_through(&self, pad: &gst::Pad, filter: Option<&gst::Caps>) -> gst::Caps {
        let other = if pad == &self.srcpad {
            &self.sinkpad
        } else {
            &self.srcpad
        };
        let templ = pad.pad_template_caps();
        let peer = other.peer_query_caps(filter.map(any_rate).as_ref());
        let mut caps = any_rate(&peer).intersect(&templ);
        if let Some(f) = filter {
            caps = f.intersect_with_mode(&caps, gst::CapsIntersectMode::First);
        }
        caps
    }

    fn query(&self, pad: &gst::Pad, query: &mut gst::QueryRef) -> bool {
        use gst::QueryViewMut;
        match query.view_mut() {
            QueryViewMut::Caps(q) => {
                let caps = self.caps_through(pad, q.filter_owned().as_ref());
                q.set_result(&caps);
                true
            }
            QueryViewMut::Latency(q) if pad == &self.srcpad => {
                let mut upstream = gst::query::Latency::new();
                if !self.sinkpad.peer_query(&mut upstream) {
                    return false;
                }
                let (live, min, max) = upstream.result();
                let ours = self.added_latency();
                gst::debug!(CAT, imp = self, "latency: upstream {} + ours {}", min, ours);
                q.set(live, min + ours, max.map(|m| m + ours));
                true
            }
            _ => gst::Pad::query_default(pad, Some(&*self.obj()), query),
        }
    }

    /// One source interval (an in-between waits for the frame after it) plus the budget.
    fn added_latency(&self) -> gst::ClockTime {
        let budget = gst::ClockTime::from_mseconds(lock(&self.settings).budget_ms as u64);
        let st = lock(&self.state);
        let Some(neg) = &st.neg else {
            return budget;
        };
        if neg.passthrough {
            return gst::ClockTime::ZERO;
        }
        let interval = neg
            .in_rate
            .and_then(|r| rational_to_clock(r.recip()?))
            .unwrap_or(gst::ClockTime::ZERO);
        interval + budget
    }

    fn stats(&self) -> gst::Structure {
        let st = lock(&self.state);
        let live = st.interp.is_some();
        let cur: InterpStats = st.interp.as_ref().map(|i| i.stats()).unwrap_or_default();
        let r = &st.retired;
        let mut levels = r.levels.clone();
        for (k, v) in &cur.levels {
            *levels.entry(k.clone()).or_insert(0) += v;
        }
        let mut lv = gst::Structure::builder("levels");
        for (k, v) in &levels {
            lv = lv.field(k.as_str(), *v);
        }
        gst::Structure::builder("brushflow-stats")
            .field("frames-in", st.frames_in)
            .field("frames-out", st.frames_out)
            .field("deadline-misses", r.misses + cur.deadline_misses)
            .field("stand-ins", r.stand_ins + cur.stand_ins)
            .field("fallbacks", r.fallbacks + cur.fallbacks)
            .field("steps-down", r.steps_down + cur.steps_down)
            .field("steps-up", r.steps_up + cur.steps_up)
            .field("qos-hints", r.late_hints + cur.late_hints)
            .field("level", cur.level.map_or("none", |l| l.name()))
            .field("levels", lv.build())
            .field("latency-p50-ms", if live { cur.p50_ms } else { r.p50_ms })
            .field("latency-p99-ms", if live { cur.p99_ms } else { r.p99_ms })
            .field("restarts", st.restarts)
            .build()
    }
}

fn error_chain(e: &brushflow::Error) -> String {
    let mut s = e.to_string();
    let mut cur: Option<&dyn std::error::Error> = std::error::Error::source(e);
    while let Some(c) = cur {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cur = c.source();
    }
    s
}

#[glib::object_subclass]
impl ObjectSubclass for BrushflowInterp {
    const NAME: &'static str = "GstBrushflowInterp";
    type Type = super::BrushflowInterp;
    type ParentType = gst::Element;

    fn with_class(klass: &Self::Class) -> Self {
        let sinkpad = gst::Pad::builder_from_template(&klass.pad_template("sink").unwrap())
            .chain_function(|pad, parent, buffer| {
                BrushflowInterp::catch_panic_pad_function(
                    parent,
                    || Err(gst::FlowError::Error),
                    |imp| imp.sink_chain(pad, buffer),
                )
            })
            .event_function(|pad, parent, event| {
                BrushflowInterp::catch_panic_pad_function(
                    parent,
                    || false,
                    |imp| imp.sink_event(pad, event),
                )
            })
            .query_function(|pad, parent, query| {
                BrushflowInterp::catch_panic_pad_function(
                    parent,
                    || false,
                    |imp| imp.query(pad, query),
                )
            })
            .build();
        let srcpad = gst::Pad::builder_from_template(&klass.pad_template("src").unwrap())
            .event_function(|pad, parent, event| {
                BrushflowInterp::catch_panic_pad_function(
                    parent,
                    || false,
                    |imp| imp.src_event(pad, event),
                )
            })
            .query_function(|pad, parent, query| {
                BrushflowInterp::catch_panic_pad_function(
                    parent,
                    || false,
                    |imp| imp.query(pad, query),
                )
            })
            .build();
        BrushflowInterp {
            sinkpad,
            srcpad,
            settings: Mutex::new(Settings::default()),
            state: Mutex::new(State::default()),
            late_ns: AtomicU64::new(0),
        }
    }
}

impl ObjectImpl for BrushflowInterp {
    fn properties() -> &'static [glib::ParamSpec] {
        static PROPS: LazyLock<Vec<glib::ParamSpec>> = LazyLock::new(|| {
            let d = Settings::default();
            let live = glib::ParamFlags::READWRITE | gst::PARAM_FLAG_MUTABLE_PLAYING;
            vec![
                glib::ParamSpecEnum::builder_with_default("method", d.method)
                    .nick("Method")
                    .blurb("Interpolation method (with a budget: composite only)")
                    .flags(live)
                    .build(),
                glib::ParamSpecEnum::builder_with_default("quality", d.quality)
                    .nick("Quality")
                    .blurb("Quality preset; with a budget, the top of the quality ladder")
                    .flags(live)
                    .build(),
                glib::ParamSpecEnum::builder_with_default("backend", d.backend)
                    .nick("Backend")
                    .blurb("Compute backend of the composite method")
                    .flags(live)
                    .build(),
                glib::ParamSpecUInt::builder("factor")
                    .nick("Factor")
                    .blurb("Output frames per input frame when downstream does not fix the rate")
                    .minimum(1)
                    .maximum(brushflow::interp::MAX_FACTOR)
                    .default_value(d.factor)
                    .flags(live)
                    .build(),
                glib::ParamSpecUInt::builder("budget-ms")
                    .nick("Latency budget")
                    .blurb(
                        "End-to-end budget per output frame in ms under the latency controller \
                         and quality ladder (0 = no budget: every in-between at the chosen quality)",
                    )
                    .maximum(60_000)
                    .default_value(d.budget_ms)
                    .flags(live)
                    .build(),
                glib::ParamSpecEnum::builder_with_default("level", d.level)
                    .nick("Level")
                    .blurb(
                        "With a budget: auto (the latency controller chooses) or one ladder \
                         level pinned, as brushflow live --level",
                    )
                    .flags(live)
                    .build(),
                glib::ParamSpecBoolean::builder("dedup")
                    .nick("Held frames")
                    .blurb("Interpolate through held frames (animation on twos), as interp --dedup auto")
                    .default_value(d.dedup)
                    .flags(live)
                    .build(),
                glib::ParamSpecBoxed::builder::<gst::Structure>("stats")
                    .nick("Statistics")
                    .blurb(
                        "frames-in, frames-out, deadline-misses, stand-ins, fallbacks, steps-down, \
                         steps-up, qos-hints, level, levels (per level), latency-p50-ms, \
                         latency-p99-ms, restarts",
                    )
                    .read_only()
                    .build(),
            ]
        });
        PROPS.as_ref()
    }

    fn set_property(&self, _id: usize, value: &glib::Value, pspec: &glib::ParamSpec) {
        let mut s = lock(&self.settings);
        match pspec.name() {
            "method" => s.method = value.get().expect("type checked upstream"),
            "quality" => s.quality = value.get().expect("type checked upstream"),
            "backend" => s.backend = value.get().expect("type checked upstream"),
            "factor" => s.factor = value.get().expect("type checked upstream"),
            "budget-ms" => s.budget_ms = value.get().expect("type checked upstream"),
            "level" => s.level = value.get().expect("type checked upstream"),
            "dedup" => s.dedup = value.get().expect("type checked upstream"),
            _ => unimplemented!("property {}", pspec.name()),
        }
        gst::debug!(CAT, imp = self, "settings now {:?}", *s);
    }

    fn property(&self, _id: usize, pspec: &glib::ParamSpec) -> glib::Value {
        match pspec.name() {
            "stats" => self.stats().to_value(),
            name => {
                let s = lock(&self.settings);
                match name {
                    "method" => s.method.to_value(),
                    "quality" => s.quality.to_value(),
                    "backend" => s.backend.to_value(),
                    "factor" => s.factor.to_value(),
                    "budget-ms" => s.budget_ms.to_value(),
                    "level" => s.level.to_value(),
                    "dedup" => s.dedup.to_value(),
                    _ => unimplemented!("property {}", name),
                }
            }
        }
    }

    fn constructed(&self) {
        self.parent_constructed();
        // As the `brushflow` binary does first thing: glibc keeps freed frame-sized blocks for
        // reuse instead of unmapping them, so the stages' planes are not faulted in page by
        // page for every pair (measured in gst-launch at composite-fast, 640x360, 15 s: 491k
        // minor faults without, 53k with). Process-wide, once; RSS then stays at its peak.
        static RETAIN: std::sync::Once = std::sync::Once::new();
        RETAIN.call_once(|| {
            let taken = brushflow::alloc::retain_freed_memory();
            gst::debug!(CAT, "allocator keeps freed memory: {}", taken);
        });
        let obj = self.obj();
        obj.add_pad(&self.sinkpad).unwrap();
        obj.add_pad(&self.srcpad).unwrap();
    }
}

impl GstObjectImpl for BrushflowInterp {}

impl ElementImpl for BrushflowInterp {
    fn metadata() -> Option<&'static gst::subclass::ElementMetadata> {
        static META: LazyLock<gst::subclass::ElementMetadata> = LazyLock::new(|| {
            gst::subclass::ElementMetadata::new(
                "brushflow frame interpolator",
                "Filter/Effect/Converter/Video",
                "Raises the frame rate of stylized video (paintings, illustration, anime) with \
                 brushflow, keeping strokes sharp; under a latency budget for live streams",
                "brushflow developers",
            )
        });
        Some(&*META)
    }

    fn pad_templates() -> &'static [gst::PadTemplate] {
        static TEMPLATES: LazyLock<Vec<gst::PadTemplate>> = LazyLock::new(|| {
            let caps = gst_video::VideoCapsBuilder::new()
                .format_list(FORMATS)
                .framerate_range(gst::Fraction::new(0, 1)..=gst::Fraction::new(i32::MAX, 1))
                .build();
            vec![
                gst::PadTemplate::new(
                    "sink",
                    gst::PadDirection::Sink,
                    gst::PadPresence::Always,
                    &caps,
                )
                .unwrap(),
                gst::PadTemplate::new(
                    "src",
                    gst::PadDirection::Src,
                    gst::PadPresence::Always,
                    &caps,
                )
                .unwrap(),
            ]
        });
        TEMPLATES.as_ref()
    }

    fn change_state(
        &self,
        transition: gst::StateChange,
    ) -> Result<gst::StateChangeSuccess, gst::StateChangeError> {
        if transition == gst::StateChange::ReadyToPaused {
            // Settings the library refuses (a budget with a method the ladder has no levels
            // of, ...) fail here, on the bus, before any data flows.
            let settings = *lock(&self.settings);
            if let Err(e) = settings.options(Timing::Factor(settings.factor)).validate() {
                gst::element_imp_error!(
                    self,
                    gst::LibraryError::Settings,
                    ("brushflow: {}", error_chain(&e))
                );
                return Err(gst::StateChangeError);
            }
            *lock(&self.state) = State::default();
        }
        let ret = self.parent_change_state(transition)?;
        if transition == gst::StateChange::PausedToReady {
            // Dropping the interpolator joins its stage threads.
            let mut st = lock(&self.state);
            Self::retire(&mut st);
            st.held = None;
            st.inputs.clear();
        }
        Ok(ret)
    }
}
