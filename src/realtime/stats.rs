//! Run statistics of a streaming pipeline: per-stage service times, end-to-end latency, deadline
//! misses, frames per quality level, and resident memory over time.
//!
//! Takes timings from the instrumented stages ([`Recorder::stage`]), emitted frames
//! ([`Recorder::emitted`]) and RSS samples ([`rss_mb`], read from `/proc/self/status`); gives a
//! [`Summary`] whose JSON layout is the stable `brushflow bench` layout. Latencies are kept in
//! HDR histograms (microsecond resolution, 3 significant digits); per-stage busy time is the sum
//! of the stage's service times, so busy time above wall time across stages shows the overlap.
//! No paper equation lives here.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Duration;

use crossbeam_channel::{unbounded, Receiver, Sender};
use hdrhistogram::Histogram;
use serde::Serialize;

use super::controller::Level;
use crate::pipeline::STAGES;

fn histogram() -> Histogram<u64> {
    // 1 us .. 1 h, 3 significant digits; `saturating_record` keeps anything larger at the top.
    Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid histogram bounds")
}

/// Percentiles of a latency distribution, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Percentiles {
        if h.is_empty() {
            return Percentiles::default();
        }
        let ms = |us: u64| us as f64 / 1000.0;
        Percentiles {
            p50: ms(h.value_at_quantile(0.50)),
            p95: ms(h.value_at_quantile(0.95)),
            p99: ms(h.value_at_quantile(0.99)),
            max: ms(h.max()),
        }
    }
}

/// One stage in the [`Summary`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StageSummary {
    /// Median service time (ms).
    pub p50: f64,
    /// 95th percentile (ms).
    pub p95: f64,
    /// 99th percentile (ms).
    pub p99: f64,
    /// Largest (ms).
    pub max: f64,
    /// Total time the stage spent working (s).
    pub busy_s: f64,
    /// Items the stage handled.
    pub items: u64,
}

/// RSS in the [`Summary`].
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RssSummary {
    /// Peak resident set (MB), from `VmHWM`.
    pub peak: f64,
    /// Resident set every 10 s (MB).
    pub samples: Vec<f64>,
}

/// Controller activity in the [`Summary`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepSummary {
    /// Steps down the ladder.
    pub down: u64,
    /// Steps up the ladder.
    pub up: u64,
    /// In-betweens replaced by `repeat` at the last moment because they would have missed
    /// (before synthesis, or at the deadline by the stand-in of the `encode` stage).
    pub fallbacks: u64,
    /// Output frames (in-betweens and source frames) that were not ready by their deadline and
    /// went out as their stand-in instead (the late frame was dropped).
    pub late_replaced: u64,
}

/// The bench report; its JSON is the stable `brushflow bench --json` layout.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    /// Output frames over their deadline.
    pub deadline_misses: u64,
    /// Output frames written.
    pub frames_out: u64,
    /// Output frames per second of wall time.
    pub output_fps: f64,
    /// End-to-end latency (ms).
    pub end_to_end_ms: Percentiles,
    /// Per stage, by the names of `DESIGN.md`.
    pub stages: BTreeMap<String, StageSummary>,
    /// In-betweens made at each quality level.
    pub levels: BTreeMap<String, u64>,
    /// Resident memory.
    pub rss_mb: RssSummary,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Controller steps.
    pub steps: StepSummary,
    /// The budget (ms), 0 when none.
    pub budget_ms: f64,
}

struct StageRec {
    hist: Histogram<u64>,
    busy: Duration,
}

struct Inner {
    stages: BTreeMap<&'static str, StageRec>,
    e2e: Histogram<u64>,
    levels: BTreeMap<&'static str, u64>,
    misses: u64,
    frames_out: u64,
    fallbacks: u64,
    late_replaced: u64,
    rss: Vec<f64>,
}

/// One recorded fact, queued until the recorder's tables are free.
enum Event {
    Stage(&'static str, Duration),
    Emitted(Duration, bool),
    Level(Level, bool),
    Relevel(Level, Level),
    Superseded(bool),
    Rss(f64),
}

impl Inner {
    fn apply(&mut self, e: Event) {
        match e {
            Event::Stage(stage, d) => {
                let rec = self.stages.entry(stage).or_insert_with(|| StageRec {
                    hist: histogram(),
                    busy: Duration::ZERO,
                });
                rec.hist.saturating_record((d.as_micros() as u64).max(1));
                rec.busy += d;
            }
            Event::Emitted(latency, missed) => {
                self.e2e
                    .saturating_record((latency.as_micros() as u64).max(1));
                self.frames_out += 1;
                self.misses += missed as u64;
            }
            Event::Level(level, fallback) => {
                *self.levels.entry(level.name()).or_insert(0) += 1;
                self.fallbacks += fallback as u64;
            }
            Event::Relevel(from, to) => {
                if let Some(n) = self.levels.get_mut(from.name()) {
                    *n = n.saturating_sub(1);
                }
                *self.levels.entry(to.name()).or_insert(0) += 1;
            }
            Event::Superseded(in_between) => {
                if in_between {
                    self.fallbacks += 1;
                }
                self.late_replaced += 1;
            }
            Event::Rss(mb) => self.rss.push(mb),
        }
    }
}

/// Thread-safe collector of run statistics. Recording never waits: a fact goes into a queue
/// and into the tables when they are free (the `encode` stage records under deadlines, and a
/// compute thread preempted while holding the tables must not hold it up); every reading
/// method takes the queue in first.
pub struct Recorder {
    inner: Mutex<Inner>,
    queue_tx: Sender<Event>,
    queue_rx: Receiver<Event>,
}

impl Default for Recorder {
    fn default() -> Self {
        Recorder::new()
    }
}

impl Recorder {
    /// An empty recorder with every stage of [`STAGES`] present.
    pub fn new() -> Recorder {
        let stages = STAGES
            .iter()
            .map(|&s| {
                (
                    s,
                    StageRec {
                        hist: histogram(),
                        busy: Duration::ZERO,
                    },
                )
            })
            .collect();
        let (queue_tx, queue_rx) = unbounded();
        Recorder {
            queue_tx,
            queue_rx,
            inner: Mutex::new(Inner {
                stages,
                e2e: histogram(),
                levels: BTreeMap::new(),
                misses: 0,
                frames_out: 0,
                fallbacks: 0,
                late_replaced: 0,
                rss: Vec::new(),
            }),
        }
    }

    /// The tables, with everything queued applied.
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        while let Ok(e) = self.queue_rx.try_recv() {
            g.apply(e);
        }
        g
    }

    /// Queues `e` and applies the queue if the tables are free; never waits for them.
    fn post(&self, e: Event) {
        let _ = self.queue_tx.send(e);
        let g = match self.inner.try_lock() {
            Ok(g) => Some(g),
            Err(std::sync::TryLockError::Poisoned(p)) => Some(p.into_inner()),
            Err(std::sync::TryLockError::WouldBlock) => None,
        };
        if let Some(mut g) = g {
            while let Ok(e) = self.queue_rx.try_recv() {
                g.apply(e);
            }
        }
    }

    /// Records one item of work of `stage` that took `d`.
    pub fn stage(&self, stage: &'static str, d: Duration) {
        self.post(Event::Stage(stage, d));
    }

    /// Records one emitted output frame with its end-to-end latency.
    pub fn emitted(&self, latency: Duration, missed: bool) {
        self.post(Event::Emitted(latency, missed));
    }

    /// Records one in-between made at `level`; `fallback` when it was a last-moment repeat.
    pub fn level(&self, level: Level, fallback: bool) {
        self.post(Event::Level(level, fallback));
    }

    /// Moves one in-between's count from `from` to `to` (a late frame replaced by its
    /// stand-in).
    pub fn relevel(&self, from: Level, to: Level) {
        self.post(Event::Relevel(from, to));
    }

    /// Records that a late output frame was replaced by its stand-in at its deadline (an
    /// in-between: a `repeat` fallback; a source frame: the same picture, only counted).
    pub fn superseded(&self, in_between: bool) {
        self.post(Event::Superseded(in_between));
    }

    /// Records one RSS sample (MB).
    pub fn rss_sample(&self, mb: f64) {
        self.post(Event::Rss(mb));
    }

    /// Output frames so far.
    pub fn frames_out(&self) -> u64 {
        self.lock().frames_out
    }

    /// The summary of everything recorded, for a run of `wall` with the given controller steps.
    pub fn summary(
        &self,
        wall: Duration,
        steps_down: u64,
        steps_up: u64,
        budget: Duration,
    ) -> Summary {
        let g = self.lock();
        let wall_s = wall.as_secs_f64();
        Summary {
            deadline_misses: g.misses,
            frames_out: g.frames_out,
            output_fps: if wall_s > 0.0 {
                g.frames_out as f64 / wall_s
            } else {
                0.0
            },
            end_to_end_ms: Percentiles::of(&g.e2e),
            stages: g
                .stages
                .iter()
                .map(|(name, r)| {
                    let p = Percentiles::of(&r.hist);
                    (
                        name.to_string(),
                        StageSummary {
                            p50: p.p50,
                            p95: p.p95,
                            p99: p.p99,
                            max: p.max,
                            busy_s: r.busy.as_secs_f64(),
                            items: r.hist.len(),
                        },
                    )
                })
                .collect(),
            levels: g.levels.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            rss_mb: RssSummary {
                peak: peak_rss_mb().unwrap_or(0.0),
                samples: g.rss.clone(),
            },
            wall_s,
            steps: StepSummary {
                down: steps_down,
                up: steps_up,
                fallbacks: g.fallbacks,
                late_replaced: g.late_replaced,
            },
            budget_ms: budget.as_secs_f64() * 1000.0,
        }
    }
}

fn status_kb(field: &str) -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line[field.len()..]
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb)
}

/// Resident set size of this process now (MB), from `/proc/self/status` (`VmRSS`); None where
/// that file does not exist.
pub fn rss_mb() -> Option<f64> {
    status_kb("VmRSS:").map(|kb| kb / 1024.0)
}

/// Peak resident set size of this process (MB), `VmHWM`.
pub fn peak_rss_mb() -> Option<f64> {
    status_kb("VmHWM:").map(|kb| kb / 1024.0)
}

impl Summary {
    /// A human-readable table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "{:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}\n",
            "stage", "p50 ms", "p95 ms", "p99 ms", "max ms", "busy s", "items"
        ));
        for name in STAGES {
            if let Some(st) = self.stages.get(name) {
                s.push_str(&format!(
                    "{:<10} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>8}\n",
                    name, st.p50, st.p95, st.p99, st.max, st.busy_s, st.items
                ));
            }
        }
        // Rows outside the pipeline's stages (`gpu`: the device's share of `synth`).
        for (name, st) in self
            .stages
            .iter()
            .filter(|(n, _)| !STAGES.contains(&n.as_str()))
        {
            s.push_str(&format!(
                "{:<10} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>8}\n",
                name, st.p50, st.p95, st.p99, st.max, st.busy_s, st.items
            ));
        }
        let e = &self.end_to_end_ms;
        s.push_str(&format!(
            "{:<10} {:>9.2} {:>9.2} {:>9.2} {:>9.2}\n",
            "end-to-end", e.p50, e.p95, e.p99, e.max
        ));
        // Busy time of the pipeline's own stages (a `gpu` row is part of `synth`'s).
        let busy: f64 = self
            .stages
            .iter()
            .filter(|(n, _)| STAGES.contains(&n.as_str()))
            .map(|(_, s)| s.busy_s)
            .sum();
        s.push_str(&format!(
            "wall {:.2} s, stage busy total {:.2} s (overlap {:.2}x), {} frames out, {:.2} fps\n",
            self.wall_s,
            busy,
            if self.wall_s > 0.0 {
                busy / self.wall_s
            } else {
                0.0
            },
            self.frames_out,
            self.output_fps
        ));
        if self.budget_ms > 0.0 {
            s.push_str(&format!(
                "budget {:.1} ms: {} deadline misses; steps down {}, up {}, last-moment repeats {} \
                 (late frames replaced at their deadline {})\n",
                self.budget_ms,
                self.deadline_misses,
                self.steps.down,
                self.steps.up,
                self.steps.fallbacks,
                self.steps.late_replaced
            ));
        }
        let total: u64 = self.levels.values().sum();
        for l in Level::ALL {
            let n = self.levels.get(l.name()).copied().unwrap_or(0);
            if n > 0 {
                s.push_str(&format!(
                    "level {:<19} {:>7} in-betweens ({:.1}%)\n",
                    l.name(),
                    n,
                    100.0 * n as f64 / total.max(1) as f64
                ));
            }
        }
        s.push_str(&format!(
            "rss peak {:.1} MB, samples {:?}\n",
            self.rss_mb.peak,
            self.rss_mb
                .samples
                .iter()
                .map(|v| (v * 10.0).round() / 10.0)
                .collect::<Vec<_>>()
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_has_every_stage_and_correct_percentiles() {
        let r = Recorder::new();
        for ms in 1..=100u64 {
            r.stage("synth", Duration::from_millis(ms));
            r.emitted(Duration::from_millis(ms), ms > 66);
        }
        r.level(Level::CompositeFast, false);
        r.level(Level::Repeat, true);
        let s = r.summary(Duration::from_secs(2), 1, 0, Duration::from_millis(66));
        for st in STAGES {
            assert!(s.stages.contains_key(st), "{st}");
        }
        assert_eq!(s.deadline_misses, 34);
        assert_eq!(s.frames_out, 100);
        assert!((s.output_fps - 50.0).abs() < 1e-9);
        let syn = s.stages["synth"];
        assert!((syn.p50 - 50.0).abs() < 0.1, "{}", syn.p50);
        assert!((syn.p99 - 99.0).abs() < 0.1, "{}", syn.p99);
        assert!((syn.max - 100.0).abs() < 0.1);
        assert!((syn.busy_s - 5.05).abs() < 1e-6);
        assert_eq!(s.levels["repeat"], 1);
        assert_eq!(s.steps.fallbacks, 1);
        let json = serde_json::to_value(&s).unwrap();
        for key in [
            "deadline_misses",
            "frames_out",
            "output_fps",
            "end_to_end_ms",
            "stages",
            "levels",
            "rss_mb",
            "wall_s",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json["end_to_end_ms"]["p99"].is_number());
        assert!(json["rss_mb"]["samples"].is_array());
    }

    #[test]
    fn rss_is_read_on_linux() {
        if std::path::Path::new("/proc/self/status").exists() {
            let v = rss_mb().unwrap();
            assert!(v > 0.0 && v < 1.0e6);
        }
    }
}
