//! Output times: [`Timing`] (a factor or a target rate) and the [`Planner`] that turns source
//! timestamps into the output slots between them, `t = (T - p0) / (p1 - p0)` for an output time
//! `T` between source frames at `p0 < p1`.

use crate::frame::Rational;
use crate::{Error, Result};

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
            Timing::Factor(n) if n == 0 || n > MAX_FACTOR => Err(Error::OutOfRange {
                what: "factor",
                value: n.to_string(),
                min: "1".into(),
                max: MAX_FACTOR.to_string(),
            }),
            Timing::Fps(r) if r.is_zero() => Err(Error::bad_option(
                "target frame rate",
                "0 is invalid (expected > 0)",
            )),
            _ => Ok(()),
        }
    }

    /// The output frame rate for a source rate.
    pub fn output_rate(&self, source_rate: Rational) -> Result<Rational> {
        match *self {
            Timing::Factor(n) => source_rate
                .checked_mul(Rational::from_int(n as u64))
                .ok_or_else(|| Error::Overflow("output frame rate")),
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
            return Err(Error::format(
                "source",
                format!("timestamps must increase (got {p1} s after {p0} s)"),
            ));
        }
        let first = *self.first.get_or_insert(p0);
        let span = p1.checked_sub(p0).expect("p1 > p0");
        let overflow = || Error::Overflow("timestamp arithmetic");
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
