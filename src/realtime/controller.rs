//! The latency controller: picks a quality level per keyframe pair so that output frames meet
//! their deadlines, and says so every time it changes its mind.
//!
//! Takes a latency budget, the quality ladder of `DESIGN.md` ([`Level`]: `composite-balanced`
//! -> `composite-fast` -> `composite-half` -> `repeat`; DESIGN.md's `composite-best` went with
//! the `best` preset) and, after each
//! emitted in-between, the end-to-end latency it had (from the arrival of the pair's later
//! keyframe to emission). Gives the level for the next pair. It steps down one level when the
//! current level's recent latency (an exponentially weighted mean, plus any miss) says the next
//! frame would miss, and steps back up only after `up_after` consecutive frames with latency
//! under `up_fraction` of the budget (hysteresis), and only when the level above was not seen to
//! be too slow recently, nor predicted to miss (the running latency scaled by the ratio of the two
//! levels' measured per-pair costs), nor predicted not to keep up with the source (the running
//! level's live cost times that ratio over [`INTERVAL_FIT`] of the source interval); a skipped
//! probe waits for another good streak. A level that has been keeping up with room to spare (its
//! floor cost within [`RIDE_FIT`] of the limit) rides out one isolated stall (a miss, a last-moment repeat or a slow mean) without a step:
//! its running mean starts over, the stall lasts until an in-between of the level comes out
//! quick again (at most [`STALL_LONGEST`] observations), and a second stall within `memory`
//! observations steps down; a downstream-late hint always does. The last rung above `repeat` is left only when its cost
//! does not fit, not for misses or a slow mean alone: a stall must not stop the interpolation.
//! Every step and every missed deadline is counted ([`ControllerCounts`]).
//! Time is read through the [`Clock`] trait so tests drive it with a [`ManualClock`]. No paper
//! equation lives here.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::{Error, Result};

/// A source of monotonic time, as a duration since some fixed start.
pub trait Clock: Send + Sync {
    /// Time now since the clock's start.
    fn now(&self) -> Duration;
}

/// The real monotonic clock, started at construction.
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock(Instant);

impl MonotonicClock {
    /// A clock that reads zero now.
    pub fn new() -> Self {
        MonotonicClock(Instant::now())
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
}

/// A clock that moves only when told to (for deterministic tests).
#[derive(Debug, Default)]
pub struct ManualClock(AtomicU64);

impl ManualClock {
    /// A clock at zero.
    pub fn new() -> Self {
        ManualClock(AtomicU64::new(0))
    }

    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.0.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.0.load(Ordering::SeqCst))
    }
}

/// One rung of the quality ladder, best first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// `composite` with the `balanced` preset.
    CompositeBalanced,
    /// `composite` with the `fast` preset.
    CompositeFast,
    /// `composite` (fast preset) run at half the working resolution, then upscaled.
    CompositeHalf,
    /// The nearest keyframe, repeated.
    Repeat,
}

impl Level {
    /// Every level, best first.
    pub const ALL: [Level; 4] = [
        Level::CompositeBalanced,
        Level::CompositeFast,
        Level::CompositeHalf,
        Level::Repeat,
    ];

    /// The name used everywhere (`--level`, bench JSON).
    pub fn name(self) -> &'static str {
        match self {
            Level::CompositeBalanced => "composite-balanced",
            Level::CompositeFast => "composite-fast",
            Level::CompositeHalf => "composite-half",
            Level::Repeat => "repeat",
        }
    }

    /// The level named `name`.
    pub fn from_name(name: &str) -> Result<Level> {
        Level::ALL
            .into_iter()
            .find(|l| l.name() == name)
            .ok_or_else(|| Error::UnknownName {
                what: "quality level",
                name: name.to_string(),
                expected: format!("one of: {}", Level::ALL.map(|l| l.name()).join(", ")),
            })
    }

    /// Position on the ladder (0 = best).
    pub fn rank(self) -> usize {
        Level::ALL.iter().position(|&l| l == self).expect("listed")
    }
}

/// Settings of the [`Controller`]; checked by [`ControllerOptions::validate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerOptions {
    /// End-to-end latency budget per frame.
    pub budget: Duration,
    /// Step down when the recent latency passes this fraction of the budget. Default 0.85.
    pub down_fraction: f64,
    /// Frames under `up_fraction` of the budget needed before a step up. Default 0.5.
    pub up_fraction: f64,
    /// Consecutive good frames before a step up (hysteresis). Default 12.
    pub up_after: u32,
    /// Weight of a new observation in the running latency mean, in (0, 1]. Default 0.3.
    pub smoothing: f64,
    /// Observations after which a level's "too slow" verdict is forgotten. Default 120.
    pub memory: u64,
    /// Interval between source frames, when known: a level whose per-pair stage cost exceeds
    /// it cannot keep up with the source (its stages share the cores, so their times add up),
    /// however short each frame's own latency looks. Default None.
    pub interval: Option<Duration>,
    /// Highest (best) level the controller may use. Default `composite-balanced`.
    pub top: Level,
    /// Print each step, miss and calibration to stderr with its reason (`--trace`, for users
    /// finding out why a stream degrades). Default off.
    pub trace: bool,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        ControllerOptions {
            budget: Duration::from_millis(66),
            down_fraction: 0.85,
            up_fraction: 0.5,
            up_after: 12,
            smoothing: 0.3,
            memory: 120,
            interval: None,
            top: Level::CompositeBalanced,
            trace: false,
        }
    }
}

impl ControllerOptions {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if self.budget.is_zero() {
            return Err(Error::bad_option(
                "latency budget",
                "0 ms is invalid (expected > 0)",
            ));
        }
        let frac = |v: f64| v.is_finite() && v > 0.0 && v <= 1.0;
        if !frac(self.down_fraction) || !frac(self.up_fraction) || !frac(self.smoothing) {
            return Err(Error::bad_option(
                "controller fractions",
                "must be in (0, 1] (down_fraction, up_fraction, smoothing)",
            ));
        }
        if self.up_fraction >= self.down_fraction {
            return Err(Error::bad_option(
                "controller",
                format!(
                    "up_fraction {} must be below down_fraction {} (hysteresis)",
                    self.up_fraction, self.down_fraction
                ),
            ));
        }
        if self.up_after == 0 {
            return Err(Error::bad_option("up_after", "must be at least 1"));
        }
        Ok(())
    }
}

/// What the controller did, counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ControllerCounts {
    /// Steps down the ladder.
    pub steps_down: u64,
    /// Steps up the ladder.
    pub steps_up: u64,
    /// Observed frames over the budget.
    pub misses: u64,
    /// Observed frames.
    pub observed: u64,
    /// Step-ups not tried because the level above was predicted to miss.
    pub probes_skipped: u64,
    /// Downstream-late hints received ([`Controller::downstream_late`]).
    pub late_hints: u64,
    /// Slow decisions ridden out at the level as one isolated stall ([`STALL_LONGEST`]).
    pub stalls_ridden: u64,
}

/// Good streaks (of `up_after` frames each) `repeat` waits before trying the last rung again
/// after it was found too slow.
pub const REPEAT_PROBE_STREAKS: u64 = 2;

/// A level keeps up with the source only when its per-pair cost stays under this fraction of
/// the source interval: the stages of a pair share the cores with decoding, encoding and the
/// next pair's analysis, and a level at the interval itself builds a backlog at every noise
/// peak (its frames then go out as last-moment repeats, or late).
pub const INTERVAL_FIT: f64 = 0.85;

/// Factor on a level's calibrated (isolated) cost before it may start a stream: calibration
/// runs one pair alone on all cores, while in the stream the stages of consecutive pairs
/// overlap on the same cores, and a level measured there costs more.
pub const START_HEADROOM: f64 = 2.0;

/// Observations, in units of `memory`, after which a level's cost ratio no longer blocks its
/// probe (a ratio measured in a stall must not block a level for ever). The ratio follows the
/// machine's speed through the running level's live cost, so the re-try is rare: each probe of
/// a level that does not keep up turns a few frames into stand-ins and grows the buffer pools
/// by that level's working set.
pub const RATIO_STALE: u64 = 256;

/// Observations a stall ridden out at a level (see [`Controller::decide`]) may last: until an
/// in-between of the level comes out under `up_fraction` of the budget again, further slow
/// decisions are the same stall (the frames that waited behind it drain, or are skipped as
/// late); one lasting longer than this is no stall, and the level steps down.
pub const STALL_LONGEST: u64 = 24;

/// A level rides out a stall only when its floor cost is within this fraction of the cost that
/// keeps up (see [`Controller::decide`]): a backlog drains by the interval less the cost per
/// pair, and a level near the limit drains so slowly that one stall becomes many late frames
/// (measured on the dev Sintel clip live at 30 -> 60 fps: riding out at balanced's 0.7-0.9 of the
/// limit gave 3-4% of in-betweens as repeats, against 1-2% stepping down).
pub const RIDE_FIT: f64 = 0.7;

/// The latency controller (see the module docs).
#[derive(Clone, Debug)]
pub struct Controller {
    opts: ControllerOptions,
    current: Level,
    /// Running latency mean of the current level (seconds), None until observed.
    mean: Option<f64>,
    /// A miss was observed since the last decision.
    missed: bool,
    good_streak: u32,
    /// Frames of the current level observed since it was set.
    at_level: u32,
    /// Per level: the observation count at which it was last found too slow.
    too_slow_at: [Option<u64>; 5],
    /// Per level: how many times in a row it was found too slow after a step up to it (each
    /// doubles the wait before the next try, up to 64 x `memory`).
    failures: [u32; 5],
    /// Per level: its last measured per-pair cost (seconds) and the observation count then.
    cost: [Option<(f64, u64)>; 5],
    /// `ratio[r]`: the cost of level `r` over that of level `r + 1`, from two costs measured
    /// close together (in calibration, or a probe right after the level below ran). A ratio
    /// holds across machine load where a cost does not: it predicts a level's cost from the
    /// running level's live one.
    ratio: [Option<f64>; 4],
    /// Per level: the lowest recent per-pair cost (seconds), creeping up 2% a noted pair.
    floor: [Option<f64>; 5],
    /// The observation count at which the running level last rode out a stall (None since it
    /// was set).
    stall_at: Option<u64>,
    /// That stall still lasts: no in-between of the level under `up_fraction` of the budget
    /// since.
    stall_open: bool,
    /// A downstream-late hint arrived since the last decision (it always steps down).
    late_hint: bool,
    counts: ControllerCounts,
}

impl Controller {
    /// A controller starting at `opts.top`.
    pub fn new(opts: ControllerOptions) -> Result<Controller> {
        opts.validate()?;
        Ok(Controller {
            opts,
            current: opts.top,
            mean: None,
            missed: false,
            good_streak: 0,
            at_level: 0,
            too_slow_at: [None; 5],
            failures: [0; 5],
            cost: [None; 5],
            ratio: [None; 4],
            floor: [None; 5],
            stall_at: None,
            stall_open: false,
            late_hint: false,
            counts: ControllerCounts::default(),
        })
    }

    /// The level now in use.
    pub fn level(&self) -> Level {
        self.current
    }

    /// The counts so far.
    pub fn counts(&self) -> ControllerCounts {
        self.counts
    }

    /// The budget.
    pub fn budget(&self) -> Duration {
        self.opts.budget
    }

    /// Records one emitted frame made at `level` with end-to-end `latency`. Returns true when it
    /// missed its deadline.
    pub fn observe(&mut self, level: Level, latency: Duration) -> bool {
        self.counts.observed += 1;
        let budget = self.opts.budget.as_secs_f64();
        let l = latency.as_secs_f64();
        let miss = latency > self.opts.budget;
        if miss {
            self.counts.misses += 1;
        }
        if level != self.current {
            // A frame of an earlier decision still in flight: it tells about that level only.
            if miss || l > self.opts.down_fraction * budget {
                self.too_slow_at[level.rank()] = Some(self.counts.observed);
            }
            return miss;
        }
        let a = self.opts.smoothing;
        self.at_level = self.at_level.saturating_add(1);
        self.mean = Some(match self.mean {
            Some(m) => (1.0 - a) * m + a * l,
            None => l,
        });
        self.missed |= miss;
        if l < self.opts.up_fraction * budget {
            self.stall_open = false;
            self.good_streak += 1;
            // A level whose per-pair cost exceeds the source interval has good streaks only
            // while its backlog builds up: they do not clear its failures (its backoff keeps
            // doubling, so it is probed ever more rarely).
            if self.good_streak >= self.opts.up_after && !self.over_interval(level) {
                self.failures[level.rank()] = 0;
            }
        } else {
            self.good_streak = 0;
        }
        miss
    }

    /// Records that a frame of `level` was made by `repeat` at the last moment because the
    /// level would have missed its deadline: as slow as a miss for the decisions (the frame's
    /// own latency, that of the quick repeat, says nothing about the level), though not
    /// counted as one.
    pub fn fell_back(&mut self, level: Level) {
        // The verdict rests on a cost the skipped work cannot renew: discount it (see
        // `decide`'s probe discount), so a stale cost does not block the level for ever.
        if let Some((c, at)) = self.cost[level.rank()] {
            self.cost[level.rank()] = Some((c * 0.8, at));
        }
        if level == self.current {
            self.missed = true;
            self.good_streak = 0;
        } else {
            self.too_slow_at[level.rank()] = Some(self.counts.observed);
        }
    }

    /// Records that downstream reports its frames `late` after their due time (a GStreamer QoS
    /// event, a player's dropped frames): the next decision treats the running level as after
    /// a miss (a step down, the level marked too slow for its backoff wait), without counting
    /// one. A zero `late` is ignored. Counted in [`ControllerCounts::late_hints`].
    pub fn downstream_late(&mut self, late: Duration) {
        if late.is_zero() {
            return;
        }
        self.counts.late_hints += 1;
        self.missed = true;
        self.late_hint = true;
        self.good_streak = 0;
        if self.opts.trace {
            eprintln!(
                "controller: downstream late by {:.1} ms at {} (observation {})",
                late.as_secs_f64() * 1e3,
                self.current.name(),
                self.counts.observed
            );
        }
    }

    /// Decides the level for the next pair (stepping at most one rung) and returns it.
    pub fn decide(&mut self) -> Level {
        let budget = self.opts.budget.as_secs_f64();
        let slow = self.missed
            || self
                .mean
                .is_some_and(|m| m > self.opts.down_fraction * budget);
        let rank = self.current.rank();
        // The last rung above `repeat` is left only when its measured cost does not fit (it
        // cannot keep up): a miss or a slow running mean with a cost that fits comes from a
        // stall or a backlog, which `repeat` would not escape (its frames wait the same) and
        // the ladder's per-frame fallback already covers; leaving would only stop the
        // interpolation for the length of the probe wait.
        let last_rung = rank + 2 == Level::ALL.len();
        let slow = if last_rung {
            // Its first frames after a step down wait behind the level above's backlog: their
            // latency says nothing about this level yet.
            let mean_slow = self.at_level >= self.opts.up_after
                && self
                    .mean
                    .is_some_and(|m| m > self.opts.down_fraction * budget);
            (mean_slow || self.missed) && self.known_too_slow(self.current)
        } else {
            slow
        };
        if slow && !last_rung && rank + 1 < Level::ALL.len() && self.rides_out_stall() {
            // One stall at a level that keeps up: its frames that could not be made went out
            // as their stand-ins; stepping down would cost the level for its whole probe wait
            // and gain nothing once the stall has passed. The running mean starts over, so a
            // level that really got too slow shows again within a few frames.
            if !self.stall_open {
                if self.opts.trace {
                    eprintln!(
                        "controller: {} rides out a stall at observation {} (mean {:.1} ms, missed {}, floor {:.1} ms)",
                        self.current.name(),
                        self.counts.observed,
                        self.mean.unwrap_or(0.0) * 1e3,
                        self.missed,
                        self.floor[rank].unwrap_or(0.0) * 1e3
                    );
                }
                self.stall_at = Some(self.counts.observed);
                self.stall_open = true;
                self.counts.stalls_ridden += 1;
            }
            self.mean = None;
            self.good_streak = 0;
        } else if slow && rank + 1 < Level::ALL.len() {
            self.too_slow_at[rank] = Some(self.counts.observed);
            self.failures[rank] = (self.failures[rank] + 1).min(7);
            // One rung, or past the rungs below whose measured cost is known not to fit.
            let mut to = rank + 1;
            while to + 1 < Level::ALL.len() && self.known_too_slow(Level::ALL[to]) {
                to += 1;
            }
            if self.opts.trace {
                eprintln!(
                    "controller: {} -> {} at observation {} (mean {:.1} ms, missed {}, cost {:.1} ms)",
                    self.current.name(),
                    Level::ALL[to].name(),
                    self.counts.observed,
                    self.mean.unwrap_or(0.0) * 1e3,
                    self.missed,
                    self.last_cost(self.current).unwrap_or(0.0) * 1e3
                );
            }
            self.set(Level::ALL[to]);
            self.counts.steps_down += (to - rank) as u64;
        } else if !slow && self.good_streak >= self.opts.up_after && rank > self.opts.top.rank() {
            let up = Level::ALL[rank - 1];
            // Leaving `repeat` risks nothing: a frame the last rung makes late goes out as its
            // stand-in, which is the frame `repeat` gives. So that probe waits only
            // `REPEAT_PROBE_STREAKS` good streaks, not the level's backoff.
            let wait = if self.current == Level::Repeat {
                REPEAT_PROBE_STREAKS * self.opts.up_after as u64
            } else {
                self.opts.memory << self.failures[up.rank()].saturating_sub(1).min(6)
            };
            let recently_slow = self.too_slow_at[up.rank()]
                .is_some_and(|at| self.counts.observed.saturating_sub(at) < wait);
            if !recently_slow && !self.known_too_slow_within(up, Some(wait)) {
                if self.predicts_overrun(up) {
                    // The level above would not keep up with the source at today's speed (its
                    // cost, predicted from the running level's by their measured ratio): no
                    // probe, which would only turn frames into last-moment repeats.
                    self.good_streak = 0;
                    self.counts.probes_skipped += 1;
                } else if self.predicts_miss(up) {
                    // The level above would not fit at today's latency: no probe now (it would
                    // miss); wait for another good streak, and discount its stale cost a little
                    // so that a cost measured under a passing load does not block it for ever.
                    if let Some((c, at)) = self.cost[up.rank()] {
                        self.cost[up.rank()] = Some((c * 0.9, at));
                    }
                    self.good_streak = 0;
                    self.counts.probes_skipped += 1;
                } else {
                    if self.opts.trace {
                        eprintln!(
                            "controller: {} -> {} at observation {} (mean {:.1} ms)",
                            self.current.name(),
                            up.name(),
                            self.counts.observed,
                            self.mean.unwrap_or(0.0) * 1e3
                        );
                    }
                    self.set(up);
                    self.counts.steps_up += 1;
                }
            }
        }
        self.missed = false;
        self.late_hint = false;
        self.current
    }

    /// Whether a slow decision at the running level (not the last rung above `repeat`) is an
    /// isolated stall to ride out rather than a reason to step down: no downstream-late hint
    /// (downstream's word always steps down), the level run for `up_after` frames or more since
    /// it was set (a level just stepped to has shown nothing yet), its recent floor cost within
    /// [`RIDE_FIT`] of the limit of [`Controller::known_too_slow`] (the level keeps up with room
    /// to drain a backlog when nothing stalls),
    /// and either the stall ridden out last still lasting, for at most [`STALL_LONGEST`]
    /// observations, or no stall at the level within `memory` observations. A second stall
    /// within `memory` steps down.
    fn rides_out_stall(&self) -> bool {
        if self.late_hint || self.at_level < self.opts.up_after {
            return false;
        }
        let Some(floor) = self.floor[self.current.rank()] else {
            return false;
        };
        if floor > RIDE_FIT * self.fit_limit() {
            return false;
        }
        match self.stall_at {
            None => true,
            Some(at) => {
                let since = self.counts.observed.saturating_sub(at);
                if self.stall_open {
                    since <= STALL_LONGEST
                } else {
                    since >= self.opts.memory
                }
            }
        }
    }

    /// The per-pair cost a level may have and still keep up: `down_fraction` of the budget, or
    /// [`INTERVAL_FIT`] of the source interval when that is less.
    fn fit_limit(&self) -> f64 {
        let mut limit = self.opts.down_fraction * self.opts.budget.as_secs_f64();
        if let Some(iv) = self.opts.interval {
            limit = limit.min(INTERVAL_FIT * iv.as_secs_f64());
        }
        limit
    }

    /// True when stepping up to `up` is predicted to miss: the current running mean latency,
    /// scaled by the ratio of the two levels' last measured per-pair costs (a ratio holds across
    /// machine load, a cost does not), passes `down_fraction` of the budget. Unknown costs
    /// predict nothing.
    fn predicts_miss(&self, up: Level) -> bool {
        let budget = self.opts.budget.as_secs_f64();
        match (
            self.mean,
            self.cost[up.rank()],
            self.cost[self.current.rank()],
        ) {
            (Some(m), Some((cu, _)), Some((cc, _))) if cc > 0.0 => {
                m * (cu / cc).max(1.0) > self.opts.down_fraction * budget
            }
            _ => false,
        }
    }

    /// True when the source interval is known and `up`'s per-pair cost, predicted as the
    /// running level's latest cost times the measured ratio of the two levels' costs, passes
    /// [`INTERVAL_FIT`] of it. Without a ratio, a cost of the running level or an interval it
    /// predicts nothing; after [`RATIO_STALE`] x `memory` observations without a try of `up`
    /// (17 minutes of in-betweens at 30 a second with the default `memory`) it predicts
    /// nothing either (a ratio measured in a stall must not block a level for ever).
    fn predicts_overrun(&self, up: Level) -> bool {
        let (Some(iv), Some(ratio)) = (self.opts.interval, self.ratio_over(up, self.current))
        else {
            return false;
        };
        let Some((live, _)) = self.cost[self.current.rank()] else {
            return false;
        };
        let stale = self.cost[up.rank()].is_none_or(|(_, at)| {
            self.counts.observed.saturating_sub(at) >= RATIO_STALE * self.opts.memory
        });
        !stale && live * ratio > INTERVAL_FIT * iv.as_secs_f64()
    }

    /// The measured cost ratio of level `hi` over the lower level `lo` (the product of the
    /// rung ratios between them), if each is known.
    fn ratio_over(&self, hi: Level, lo: Level) -> Option<f64> {
        (hi.rank()..lo.rank().min(self.ratio.len()))
            .try_fold(1.0, |acc, r| self.ratio[r].map(|q| acc * q))
            .filter(|_| hi.rank() < lo.rank())
    }

    /// Whether `level`'s last measured per-pair cost exceeds [`INTERVAL_FIT`] of the source
    /// interval (when known).
    fn over_interval(&self, level: Level) -> bool {
        match (self.opts.interval, self.cost[level.rank()]) {
            (Some(iv), Some((c, _))) => c > INTERVAL_FIT * iv.as_secs_f64(),
            _ => false,
        }
    }

    /// The last measured per-pair cost of `level` (seconds), if any.
    pub fn last_cost(&self, level: Level) -> Option<f64> {
        self.cost[level.rank()].map(|(c, _)| c)
    }

    /// Records that one pair at `level` cost `secs` of stage time (flow + synth + post).
    /// Costs noted within `up_after` observations of the level's previous one are smoothed
    /// (0.6 old + 0.4 new: one slow pair is not a verdict), except into calibration's. A neighbouring rung's cost noted
    /// within `up_after` observations makes the two rungs' cost ratio (calibration measures the
    /// rungs one after another; a probe runs right after the level below, a step down right
    /// after the level above), the lower rung counted at its recent floor: the first pairs after
    /// a step down still wait behind the level above and cost more than the level does; at a
    /// step down the level above is counted at its floor as well (its last cost holds the stall
    /// that made the step).
    pub fn note_cost(&mut self, level: Level, secs: f64) {
        let r = level.rank();
        let now = self.counts.observed;
        let window = self.opts.up_after as u64;
        let fresh = |c: Option<(f64, u64)>| {
            c.filter(|&(v, at)| v > 0.0 && now.saturating_sub(at) <= window)
                .map(|(v, _)| v)
        };
        // Calibration's isolated costs (noted before any frame, at observation 0) are of
        // another kind than the stream's: they are not smoothed into.
        let cost = match self.cost[r] {
            Some((old, at)) if at > 0 && fresh(self.cost[r]).is_some() => 0.6 * old + 0.4 * secs,
            _ => secs,
        };
        // The floor creeps up 2% a pair, so it follows a machine that got slower.
        self.floor[r] = Some(self.floor[r].map_or(secs, |f| (f * 1.02).min(secs)));
        if secs > 0.0 {
            if r < self.ratio.len() {
                if let (Some(_), Some(below)) = (fresh(self.cost[r + 1]), self.floor[r + 1]) {
                    self.ratio[r] = Some(secs / below.max(1e-9));
                }
            }
            if r > 0 {
                // A step down: the level above at its floor too, not at its last (smoothed)
                // cost, which holds the stall or miss that made the step: one transient stall
                // must not make the ratio predict an overrun for `RATIO_STALE` x `memory`
                // observations (a real slowdown still shows when the probe measures it).
                if let (Some(_), Some(above), Some(f)) =
                    (fresh(self.cost[r - 1]), self.floor[r - 1], self.floor[r])
                {
                    self.ratio[r - 1] = Some(above / f.max(1e-9));
                }
            }
        }
        self.cost[r] = Some((cost, now));
    }

    /// True when `level`'s last measured cost exceeds `down_fraction` of the budget (or the
    /// source interval, when known: the level could not keep up) and was
    /// measured recently: within the level's backoff wait (`memory` doubled per failure), or,
    /// for a hopeless cost over 4 x the budget, within 64 x `memory` observations. After that
    /// it may be tried again.
    pub fn known_too_slow(&self, level: Level) -> bool {
        self.known_too_slow_within(level, None)
    }

    /// [`Controller::known_too_slow`] with the backoff wait replaced by `wait` observations
    /// when given (a hopeless cost keeps its long wait).
    fn known_too_slow_within(&self, level: Level, wait: Option<u64>) -> bool {
        let budget = self.opts.budget.as_secs_f64();
        let limit = self.fit_limit();
        let backoff = wait
            .unwrap_or(self.opts.memory << self.failures[level.rank()].saturating_sub(1).min(6));
        self.cost[level.rank()].is_some_and(|(c, at)| {
            let wait = if c > 4.0 * budget {
                64 * self.opts.memory
            } else {
                backoff
            };
            c > limit && self.counts.observed.saturating_sub(at) < wait
        })
    }

    /// Moves from the top to the best level whose measured cost fits with [`START_HEADROOM`]
    /// (after calibration with [`Controller::note_cost`]), at worst the last rung above
    /// `repeat`; the rungs skipped count as steps down. Returns the level. A level that fits
    /// without the headroom is reached by a probe.
    pub fn start_at_fitting(&mut self) -> Level {
        let mut to = self.current.rank();
        // Never below the last rung: one pair timed at the start (cold caches, a passing
        // load) is no grounds to stop interpolating; if the rung cannot keep up, its frames
        // go out as stand-ins and the running controller steps down to `repeat`.
        let last_rung = Level::ALL.len() - 2;
        while to < last_rung && !self.fits_start(Level::ALL[to]) {
            to += 1;
        }
        self.counts.steps_down += (to - self.current.rank()) as u64;
        self.set(Level::ALL[to]);
        self.current
    }

    /// Whether `level` may start a stream: its cost measured (an unmeasured level is reached by
    /// probes), not known too slow, and that cost times [`START_HEADROOM`] within
    /// [`INTERVAL_FIT`] of the source interval (when known).
    fn fits_start(&self, level: Level) -> bool {
        let Some((c, _)) = self.cost[level.rank()] else {
            return false;
        };
        let headroom = self
            .opts
            .interval
            .is_none_or(|iv| START_HEADROOM * c <= INTERVAL_FIT * iv.as_secs_f64());
        headroom && !self.known_too_slow(level)
    }

    fn set(&mut self, level: Level) {
        self.current = level;
        self.mean = None;
        self.good_streak = 0;
        self.at_level = 0;
        self.stall_at = None;
        self.stall_open = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_names_round_trip_and_order() {
        for (i, l) in Level::ALL.into_iter().enumerate() {
            assert_eq!(Level::from_name(l.name()).unwrap(), l);
            assert_eq!(l.rank(), i);
        }
        let e = Level::from_name("learned").unwrap_err().to_string();
        assert!(e.contains("composite-half"), "{e}");
    }

    #[test]
    fn options_are_validated() {
        let bad = ControllerOptions {
            up_fraction: 0.9,
            ..ControllerOptions::default()
        };
        assert!(Controller::new(bad).is_err());
        let zero = ControllerOptions {
            budget: Duration::ZERO,
            ..ControllerOptions::default()
        };
        assert!(Controller::new(zero).is_err());
    }

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn a_single_miss_on_the_last_rung_does_not_park_at_repeat() {
        let mut c = Controller::new(ControllerOptions {
            top: Level::CompositeHalf,
            ..ControllerOptions::default()
        })
        .unwrap();
        c.note_cost(Level::CompositeHalf, 0.020);
        for _ in 0..20 {
            c.observe(Level::CompositeHalf, ms(30));
            assert_eq!(c.decide(), Level::CompositeHalf);
        }
        // One hiccup over the budget: counted, but the level stays.
        assert!(c.observe(Level::CompositeHalf, ms(100)));
        assert_eq!(c.decide(), Level::CompositeHalf);
        assert_eq!(c.counts().misses, 1);
        // A stall: a running mean over the budget while the level's cost fits keeps it.
        for _ in 0..20 {
            c.observe(Level::CompositeHalf, ms(90));
            assert_eq!(c.decide(), Level::CompositeHalf);
        }
        // A cost that no longer fits (over 0.85 x 66 ms) does step down.
        c.note_cost(Level::CompositeHalf, 0.070);
        c.observe(Level::CompositeHalf, ms(90));
        assert_eq!(c.decide(), Level::Repeat);
        // A level above the last rung still steps down on a single miss.
        let mut c = Controller::new(ControllerOptions {
            top: Level::CompositeFast,
            ..ControllerOptions::default()
        })
        .unwrap();
        c.observe(Level::CompositeFast, ms(30));
        c.decide();
        c.observe(Level::CompositeFast, ms(120));
        assert_eq!(c.decide(), Level::CompositeHalf);
    }

    #[test]
    fn a_step_up_predicted_to_miss_is_skipped_and_retried_later() {
        let opts = ControllerOptions {
            top: Level::CompositeFast,
            memory: 10,
            up_after: 3,
            ..ControllerOptions::default()
        };
        let mut c = Controller::new(opts).unwrap();
        // composite-fast was measured at 80 ms a pair (too slow for 66 ms), half at 15 ms.
        c.note_cost(Level::CompositeFast, 0.080);
        c.note_cost(Level::CompositeHalf, 0.015);
        c.observe(Level::CompositeFast, ms(90));
        assert_eq!(c.decide(), Level::CompositeHalf);
        let mut ups = 0;
        for _ in 0..400 {
            c.observe(Level::CompositeHalf, ms(25));
            if c.decide() == Level::CompositeFast {
                ups += 1;
                break;
            }
        }
        // Skipped while 25 ms x (80 / 15) predicts a miss; tried once the stale cost has been
        // discounted enough (25 ms x 0.080 x 0.9^k / 0.015 <= 56.1 ms).
        assert!(c.counts().probes_skipped >= 2, "{:?}", c.counts());
        assert_eq!(ups, 1, "{:?}", c.counts());
        assert_eq!(c.counts().misses, 1);
    }

    #[test]
    fn last_moment_repeats_step_down_although_their_latency_is_low() {
        let mut c = Controller::new(ControllerOptions {
            top: Level::CompositeBalanced,
            ..ControllerOptions::default()
        })
        .unwrap();
        for _ in 0..20 {
            c.observe(Level::CompositeBalanced, ms(20));
            assert_eq!(c.decide(), Level::CompositeBalanced);
        }
        // The level's frames come out as quick repeats: low latency, but it could not make them.
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(3));
        assert_eq!(c.decide(), Level::CompositeFast);
        assert_eq!(c.counts().misses, 0);
    }

    #[test]
    fn repeat_tries_the_last_rung_again_soon() {
        let opts = ControllerOptions {
            top: Level::CompositeHalf,
            interval: Some(ms(33)),
            ..ControllerOptions::default()
        };
        let mut c = Controller::new(opts).unwrap();
        // A stall: half's cost and latency blow up, down to repeat.
        c.note_cost(Level::CompositeHalf, 0.050);
        for _ in 0..4 {
            c.observe(Level::CompositeHalf, ms(90));
        }
        assert_eq!(c.decide(), Level::Repeat);
        let mut back = None;
        for i in 0..1000u64 {
            c.observe(Level::Repeat, ms(2));
            if c.decide() == Level::CompositeHalf {
                back = Some(i + 1);
                break;
            }
        }
        let back = back.expect("repeat never tried composite-half again");
        let wait = REPEAT_PROBE_STREAKS * opts.up_after as u64;
        // Not before the probe wait, and long before the level's backoff (memory = 120).
        assert!(back >= wait, "{back}");
        assert!(back <= wait + opts.up_after as u64, "{back}");
        assert!(back < opts.memory);
        // A hopeless cost (over 4 x the budget) still keeps repeat for long.
        let mut c = Controller::new(opts).unwrap();
        c.note_cost(Level::CompositeHalf, 0.400);
        for _ in 0..4 {
            c.observe(Level::CompositeHalf, ms(400));
        }
        assert_eq!(c.decide(), Level::Repeat);
        for _ in 0..1000 {
            c.observe(Level::Repeat, ms(2));
            assert_eq!(c.decide(), Level::Repeat);
        }
    }

    #[test]
    fn a_level_predicted_not_to_keep_up_is_not_probed() {
        let opts = ControllerOptions {
            top: Level::CompositeFast,
            interval: Some(ms(33)),
            memory: 10,
            up_after: 3,
            ..ControllerOptions::default()
        };
        // Calibration (no frames observed yet): fast 40 ms, half 10 ms a pair: ratio 4.
        let mut c = Controller::new(opts).unwrap();
        c.note_cost(Level::CompositeFast, 0.040);
        c.note_cost(Level::CompositeHalf, 0.010);
        assert_eq!(c.start_at_fitting(), Level::CompositeHalf);
        // The last rung starts whether it fits without the headroom or not at all.
        for (half, start) in [(0.020, Level::CompositeHalf), (0.030, Level::CompositeHalf)] {
            let mut d = Controller::new(opts).unwrap();
            d.note_cost(Level::CompositeFast, 0.040);
            d.note_cost(Level::CompositeHalf, half);
            assert_eq!(d.start_at_fitting(), start);
        }
        // Half runs at 9 ms a pair with low latency: fast would cost ~36 ms > 0.85 x 33 ms.
        for _ in 0..(10 * RATIO_STALE - 1) {
            c.note_cost(Level::CompositeHalf, 0.009);
            c.observe(Level::CompositeHalf, ms(12));
            assert_eq!(c.decide(), Level::CompositeHalf);
        }
        assert!(c.counts().probes_skipped > 100, "{:?}", c.counts());
        // The machine gets faster: half at 6 ms predicts fast at ~24 ms, which fits: probed.
        let mut up = false;
        for _ in 0..10 {
            c.note_cost(Level::CompositeHalf, 0.006);
            c.observe(Level::CompositeHalf, ms(8));
            if c.decide() == Level::CompositeFast {
                up = true;
                break;
            }
        }
        assert!(up, "{:?}", c.counts());
        // The probe measures fast at 50 ms a pair right after half's 6 ms: the ratio becomes
        // ~8.3 and fast is too slow; back at half, it is not probed again at half's 6 ms.
        c.note_cost(Level::CompositeFast, 0.050);
        c.observe(Level::CompositeFast, ms(60));
        assert_eq!(c.decide(), Level::CompositeHalf);
        for _ in 0..500 {
            c.note_cost(Level::CompositeHalf, 0.006);
            c.observe(Level::CompositeHalf, ms(8));
            assert_eq!(c.decide(), Level::CompositeHalf);
        }
        // Without a known interval nothing is predicted this way.
        let mut c = Controller::new(ControllerOptions {
            interval: None,
            ..opts
        })
        .unwrap();
        c.note_cost(Level::CompositeFast, 0.040);
        c.note_cost(Level::CompositeHalf, 0.010);
        c.observe(Level::CompositeFast, ms(90));
        assert_eq!(c.decide(), Level::CompositeHalf);
        assert!(c
            .ratio_over(Level::CompositeFast, Level::CompositeHalf)
            .is_some());
    }

    #[test]
    fn one_stall_at_a_step_down_does_not_keep_the_level_above_away() {
        // The default memory and streak; the source at 30 fps (0.85 x 33 ms = 28 ms fits).
        let opts = ControllerOptions {
            interval: Some(ms(33)),
            ..ControllerOptions::default()
        };
        let mut c = Controller::new(opts).unwrap();
        // Calibration: balanced 22 ms, fast 14, half 6 a pair; the stream starts at balanced.
        c.note_cost(Level::CompositeBalanced, 0.022);
        c.note_cost(Level::CompositeFast, 0.014);
        c.note_cost(Level::CompositeHalf, 0.006);
        c.set(Level::CompositeBalanced);
        for _ in 0..100 {
            c.note_cost(Level::CompositeBalanced, 0.022);
            c.observe(Level::CompositeBalanced, ms(25));
            assert_eq!(c.decide(), Level::CompositeBalanced);
        }
        // One stalled pair (45 ms, a miss) steps down: balanced's floor (22 ms) fits 0.85 x
        // 33 ms but leaves too little room to drain a backlog (over 0.7 of that).
        c.note_cost(Level::CompositeBalanced, 0.045);
        c.observe(Level::CompositeBalanced, ms(70));
        assert_eq!(c.decide(), Level::CompositeFast);
        assert_eq!(c.counts().stalls_ridden, 0);
        // Fast keeps its 14 ms; after the backoff (memory = 120 observations) balanced is
        // probed again: its floor (22 ms) over fast's predicts 22 ms, which fits. (Its last
        // smoothed cost, 31 ms, would have predicted an overrun for 256 x 120 observations.)
        let mut back = None;
        for k in 0..400 {
            c.note_cost(Level::CompositeFast, 0.014);
            c.observe(Level::CompositeFast, ms(16));
            if c.decide() == Level::CompositeBalanced {
                back = Some(k);
                break;
            }
        }
        let k = back.unwrap_or_else(|| panic!("never back at balanced: {:?}", c.counts()));
        assert!((100..=200).contains(&k), "back after {k} observations");
    }

    /// A controller at balanced on a 30 fps source whose levels cost 16 / 10 / 5 ms a pair,
    /// after `n` calm pairs.
    fn calm_at_balanced(n: usize) -> Controller {
        let mut c = Controller::new(ControllerOptions {
            interval: Some(ms(33)),
            ..ControllerOptions::default()
        })
        .unwrap();
        c.note_cost(Level::CompositeBalanced, 0.016);
        c.note_cost(Level::CompositeFast, 0.010);
        c.note_cost(Level::CompositeHalf, 0.005);
        c.set(Level::CompositeBalanced);
        for _ in 0..n {
            c.note_cost(Level::CompositeBalanced, 0.016);
            c.observe(Level::CompositeBalanced, ms(25));
            assert_eq!(c.decide(), Level::CompositeBalanced);
        }
        c
    }

    #[test]
    fn isolated_stalls_are_ridden_out_and_a_lasting_slowdown_steps_down() {
        let mut c = calm_at_balanced(30);
        // A stall: two frames made late went out as stand-ins, the next waited behind them.
        c.note_cost(Level::CompositeBalanced, 0.060);
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(64));
        assert_eq!(c.decide(), Level::CompositeBalanced);
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(60));
        assert_eq!(c.decide(), Level::CompositeBalanced);
        // The backlog drains: still the same stall until a frame comes out quick again.
        for _ in 0..8 {
            c.note_cost(Level::CompositeBalanced, 0.016);
            c.observe(Level::CompositeBalanced, ms(58));
            assert_eq!(c.decide(), Level::CompositeBalanced);
        }
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(50));
        assert_eq!(c.decide(), Level::CompositeBalanced);
        assert_eq!(c.counts().stalls_ridden, 1);
        assert_eq!(c.counts().steps_down, 0);
        // Calm for longer than `memory`: the next stall is isolated again.
        for _ in 0..130 {
            c.note_cost(Level::CompositeBalanced, 0.016);
            c.observe(Level::CompositeBalanced, ms(25));
            assert_eq!(c.decide(), Level::CompositeBalanced);
        }
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(30));
        assert_eq!(c.decide(), Level::CompositeBalanced);
        assert_eq!(c.counts().stalls_ridden, 2);
        // The machine gets slower for good: the latency stays high, the stall does not end,
        // and the level steps down after `STALL_LONGEST` frames.
        let mut down = None;
        for k in 0..40 {
            c.note_cost(Level::CompositeBalanced, 0.030);
            c.observe(Level::CompositeBalanced, ms(62));
            if c.decide() == Level::CompositeFast {
                down = Some(k);
                break;
            }
        }
        let k = down.unwrap_or_else(|| panic!("never stepped down: {:?}", c.counts()));
        assert!(
            k <= STALL_LONGEST as usize,
            "stepped down after {k} slow frames"
        );
        assert_eq!(c.counts().steps_down, 1);
    }

    #[test]
    fn a_level_that_does_not_keep_up_or_a_late_hint_steps_down_at_once() {
        // Balanced's floor cost over the interval's fit (0.85 x 33 ms): no stall to ride out
        // (one at 0.7-1 of it: `one_stall_at_a_step_down_does_not_keep_the_level_above_away`).
        let mut c = calm_at_balanced(0);
        for _ in 0..30 {
            c.note_cost(Level::CompositeBalanced, 0.031);
            c.observe(Level::CompositeBalanced, ms(40));
            c.decide();
        }
        assert_eq!(c.level(), Level::CompositeBalanced);
        c.fell_back(Level::CompositeBalanced);
        c.observe(Level::CompositeBalanced, ms(40));
        assert_eq!(c.decide(), Level::CompositeFast);
        assert_eq!(c.counts().stalls_ridden, 0);
        // Downstream's word always steps down, whatever the costs.
        let mut c = calm_at_balanced(30);
        c.downstream_late(ms(20));
        c.observe(Level::CompositeBalanced, ms(25));
        assert_eq!(c.decide(), Level::CompositeFast);
        assert_eq!(c.counts().stalls_ridden, 0);
    }

    #[test]
    fn manual_clock_moves_only_when_advanced() {
        let c = ManualClock::new();
        assert_eq!(c.now(), Duration::ZERO);
        c.advance(Duration::from_millis(5));
        assert_eq!(c.now(), Duration::from_millis(5));
    }
}
