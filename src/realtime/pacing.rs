//! What `live` and `bench` share around the pipeline: sources paced at their frame rate (a
//! camera's arrivals, a preloaded clip looped for a fixed time), the sink that reports each
//! emission to the ladder, the RSS sampler, and the ladder's options from a budget and a level.
//! No paper equation lives here.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::controller::Level;
use super::ladder::{Ladder, LadderOptions};
use super::stats::{rss_mb, Recorder};
use crate::frame::{Frame, Rational};
use crate::io::{Sink, Source, StreamInfo};
use crate::pipeline::{DeadlineGuard, StopFlag};
use crate::{Error, Result};

/// A preloaded clip played back and forth (0, 1, .., n-1, n-2, .., 1, 0, 1, ..: the loop adds
/// no cut), frame k stamped k / rate, until `duration` of stream time or the stop flag. Pace it
/// with [`Paced`].
pub struct LoopedClip {
    frames: Vec<Frame>,
    info: StreamInfo,
    rate: Rational,
    duration: Duration,
    stop: StopFlag,
    k: u64,
}

impl LoopedClip {
    /// Plays `frames` at `rate` for `duration`.
    pub fn new(
        frames: Vec<Frame>,
        rate: Rational,
        duration: Duration,
        stop: StopFlag,
    ) -> Result<LoopedClip> {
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
        Ok(LoopedClip {
            frames,
            info,
            rate,
            duration,
            stop,
            k: 0,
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

impl Iterator for LoopedClip {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        let at = Duration::from_secs_f64(self.k as f64 / self.rate.to_f64());
        if self.stop.is_stopped() || at >= self.duration {
            return None;
        }
        let src = &self.frames[Self::position(self.frames.len(), self.k)];
        let pts = Rational::from_int(self.k).checked_div(self.rate)?;
        let mut f = src.clone();
        f.index = self.k;
        f.pts = pts;
        self.k += 1;
        Some(Ok(f))
    }
}

impl Source for LoopedClip {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}

/// A source paced at its frame rate (frame k handed over at k / rate from the start), its
/// arrivals recorded in the ladder and its `next` timed as the `decode` stage.
pub struct Paced {
    inner: Box<dyn Source>,
    ladder: Arc<Ladder>,
    realtime: bool,
    start: Option<Duration>,
}

impl Paced {
    /// Wraps `inner`.
    pub fn new(inner: Box<dyn Source>, ladder: Arc<Ladder>, realtime: bool) -> Paced {
        Paced {
            inner,
            ladder,
            realtime,
            start: None,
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
        Some(item)
    }
}

impl Source for Paced {
    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }
}

/// A source that hands out frames already read from `inner` before the rest of it.
pub struct Prepend {
    first: std::vec::IntoIter<Frame>,
    inner: Box<dyn Source>,
}

impl Prepend {
    /// Hands out `first`, then the rest of `inner`.
    pub fn new(first: Vec<Frame>, inner: Box<dyn Source>) -> Prepend {
        Prepend {
            first: first.into_iter(),
            inner,
        }
    }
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

/// The ladder as the `encode` stage's deadline guard when a budget is set and the controller
/// runs (a pinned level is measured as it is: late frames then count as misses).
pub fn guard_of(ladder: &Arc<Ladder>, lopts: &LadderOptions) -> Option<Arc<dyn DeadlineGuard>> {
    (lopts.budget.is_some() && lopts.pinned.is_none())
        .then(|| ladder.clone() as Arc<dyn DeadlineGuard>)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_goes_back_and_forth_without_a_jump() {
        let seq: Vec<usize> = (0..10).map(|k| LoopedClip::position(4, k)).collect();
        assert_eq!(seq, vec![0, 1, 2, 3, 2, 1, 0, 1, 2, 3]);
        assert_eq!(LoopedClip::position(1, 7), 0);
        for k in 0..50 {
            let (a, b) = (LoopedClip::position(5, k), LoopedClip::position(5, k + 1));
            assert_eq!(a.abs_diff(b), 1);
        }
    }
}
