//! Segment plans: splitting one long conversion into frame-exact pieces for many processes or
//! machines (`brushflow plan`, used by the Ray runner in `integrations/ray/`).
//!
//! Takes a source (any [`Source`]) and a target segment length; gives a [`SegmentPlan`]: consecutive
//! segments that together cover every source frame once, each listing the `--start N --frames M`
//! that `brushflow interp` runs it with, the source frames it reads (its K =
//! [`Span::warmup`](crate::pipeline::Span::warmup) warm-up frames before N and the frames
//! from N+M to N+M+[`lookahead`](crate::pipeline::Span::lookahead), which it reads but does
//! not emit) and the output frames it produces. The output ranges come from the
//! interpolator's own [`Planner`], so they are exactly the output indices of one whole run and
//! the merge is a plain concatenation in segment order. Borders are put at scene cuts where one
//! lies near the ideal border: a cut is where carried state is reset anyway and where a border
//! costs nothing. Timestamp jumps that `interp --gap-cut` treats as cuts count as cuts here too.
//! The scene-cut test is the synthesis module's ([`PairContext::scene_cut`], DESIGN.md
//! step 8: little flow support and different colour histograms), run with the `composite`
//! method's own flow; since its histogram half does not depend on the flow, pairs whose colour
//! histograms are close are ruled out first without computing a flow. No paper equation lives
//! here.

use serde::Serialize;

use crate::flow::FlowField;
use crate::frame::Rational;
use crate::io::Source;
use crate::method::{Keyframe, Method, Quality};
use crate::methods::{Composite, CompositeOptions, PairAnalysis};
use crate::pipeline::timing::{Planner, Timing};
use crate::pipeline::{DedupOptions, Span};
use crate::synth::{Ablate, Kernel, PairContext, SynthOptions};
use crate::{Error, Result};

/// Options of a plan; checked by [`PlanOptions::validate`] before any frame is read.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOptions {
    /// Target source frames per segment (a border may move by up to `cut_window` times this to
    /// land on a scene cut). Default 300.
    pub segment_frames: u64,
    /// Look for scene cuts (else borders fall every `segment_frames` frames). Default true.
    pub cuts: bool,
    /// How far (fraction of `segment_frames`, 0 ..= 0.5) a border may move to reach a cut.
    /// Default 0.5.
    pub cut_window: f64,
    /// Quality preset of the flow the cut test uses (the `interp` default: balanced).
    pub quality: Quality,
    /// Output times of the run the plan is for (`--factor` / `--fps`). Default factor 2.
    pub timing: Timing,
    /// Held-frame detection of that run (`--dedup`; sets the warm-up and look-ahead).
    /// Default: on, with the default options.
    pub dedup: Option<DedupOptions>,
    /// Timestamp steps above this many nominal frame intervals are cuts (`--gap-cut`; 0 =
    /// never). Default 3.
    pub gap_cut: u64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            segment_frames: 300,
            cuts: true,
            cut_window: 0.5,
            quality: Quality::Balanced,
            timing: Timing::default(),
            dedup: Some(DedupOptions::default()),
            gap_cut: 3,
        }
    }
}

impl PlanOptions {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        if self.segment_frames < 2 {
            return Err(Error::bad_option(
                "segment length",
                format!(
                    "{} source frames is too short (expected >= 2)",
                    self.segment_frames
                ),
            ));
        }
        if !(0.0..=0.5).contains(&self.cut_window) {
            return Err(Error::bad_option(
                "cut window",
                format!(
                    "{} is out of range (expected 0 ..= 0.5 of the segment length)",
                    self.cut_window
                ),
            ));
        }
        if let Some(d) = &self.dedup {
            d.validate()?;
        }
        self.timing.validate()
    }
}

/// One segment of a plan.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Segment {
    /// Position in the plan (0-based); outputs concatenate in this order.
    pub index: usize,
    /// First emitted source frame (`--start`).
    pub start: u64,
    /// Emitted source frames (`--frames`): `start .. start + frames - 1`, and every
    /// in-between up to source frame `start + frames`.
    pub frames: u64,
    /// The segment starts at a scene cut (between source frames `start - 1` and `start`).
    pub at_cut: bool,
    /// First source frame read (the warm-up: `start - K`, at least 0).
    pub read_start: u64,
    /// Last source frame read (`start + frames` plus the look-ahead, at most the last frame).
    pub read_end: u64,
    /// First output frame the segment produces (0-based index of the whole run's output).
    pub output_start: u64,
    /// Output frames it produces.
    pub output_frames: u64,
    /// The `brushflow interp` arguments that select it.
    pub args: Vec<String>,
}

/// A whole plan (written as JSON by `brushflow plan --json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SegmentPlan {
    /// Format version of the JSON (1).
    pub version: u32,
    /// The source, in words.
    pub source: String,
    /// Source frames.
    pub source_frames: u64,
    /// Source frame rate (`num/den`).
    pub rate: String,
    /// Output frame rate (`num/den`).
    pub output_rate: String,
    /// Output frames of the whole run (the sum over segments).
    pub output_frames: u64,
    /// `--factor N` or `--fps R` the plan was made for.
    pub timing: String,
    /// The requested segment length.
    pub segment_frames: u64,
    /// K, the warm-up frames a segment reads before its start.
    pub warmup_frames: u64,
    /// Frames a segment reads past `start + frames`.
    pub lookahead_frames: u64,
    /// Source frames that start a new scene (the pair `c - 1, c` is a cut), in order.
    pub cuts: Vec<u64>,
    /// The segments, in order.
    pub segments: Vec<Segment>,
}

impl SegmentPlan {
    /// The plan as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("plans serialize")
    }
}

/// What a pass over the source gave: timestamps and scene cuts.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceScan {
    /// The source, in words.
    pub name: String,
    /// Source frame rate.
    pub rate: Rational,
    /// Presentation time of each source frame.
    pub pts: Vec<Rational>,
    /// Source frames that start a new scene, increasing.
    pub cuts: Vec<u64>,
}

/// Synthesis options of the histogram pre-test: no rigidity, no stroke targets, bilinear
/// kernel (so the context computes only what the cut test reads).
fn pretest_options(base: &SynthOptions) -> SynthOptions {
    SynthOptions {
        kernel: Kernel::Bilinear,
        stroke_targets: false,
        ablate: Ablate {
            rigidity: true,
            ..base.ablate
        },
        ..base.clone()
    }
}

/// The scene-cut test of the synthesis module on one pair, with the `composite` method's flow.
struct CutTest {
    method: Composite,
    pretest: SynthOptions,
}

impl CutTest {
    fn new(quality: Quality) -> Result<Self> {
        let opts = CompositeOptions::preset(quality);
        let pretest = pretest_options(&opts.synth);
        Ok(CutTest {
            method: Composite::new(opts)?,
            pretest,
        })
    }

    /// Whether the pair (`a`, `b`) is a scene cut (source indices `ia`, `ib` for errors).
    fn is_cut(&self, a: &crate::frame::Frame, b: &crate::frame::Frame) -> Result<bool> {
        let (i0, i1) = (a.to_f32(), b.to_f32());
        let (h, w, _) = i0.dim();
        let zero = FlowField {
            u: ndarray::Array2::zeros((h, w)),
            v: ndarray::Array2::zeros((h, w)),
        };
        // The histogram distance does not depend on the flow: a pair below the threshold is
        // no cut whatever the flow says.
        let pre = PairContext::new(&i0, &i1, &zero, &zero, None, &self.pretest)?;
        if pre.cut_stats().hist_distance <= self.pretest.cut_hist_min {
            return Ok(false);
        }
        let key = |f: &crate::frame::Frame, img: crate::frame::RgbF32| -> Result<Keyframe> {
            let state = self.method.analyse(&img)?;
            Ok(Keyframe {
                index: f.index,
                pts: f.pts,
                image: std::sync::Arc::new(img),
                state,
            })
        };
        let (k0, k1) = (key(a, i0)?, key(b, i1)?);
        let state = self.method.flow(&k0, &k1)?;
        let pa = state.downcast_ref::<PairAnalysis>().ok_or_else(|| {
            Error::Internal("composite's flow stage returned an unexpected pair state")
        })?;
        Ok(pa.ctx.scene_cut().is_some())
    }
}

/// Reads the whole source once: timestamps, and scene cuts when `opts.cuts`.
pub fn scan_source(source: Box<dyn Source>, opts: &PlanOptions) -> Result<SourceScan> {
    opts.validate()?;
    let info = source.info().clone();
    let test = if opts.cuts {
        Some(CutTest::new(opts.quality)?)
    } else {
        None
    };
    let mut pts = Vec::new();
    let mut cuts = Vec::new();
    let gap = (opts.gap_cut > 0)
        .then(|| crate::pipeline::Timeline::gap_for(info.rate, opts.gap_cut))
        .flatten();
    let mut prev: Option<crate::frame::Frame> = None;
    for (n, frame) in source.enumerate() {
        let frame = frame?;
        let n = n as u64;
        if let Some(p) = pts.last() {
            if frame.pts <= *p {
                return Err(Error::format(
                    &info.name,
                    format!(
                        "source frame {n} is at {} s, not after frame {} at {} s",
                        frame.pts,
                        n - 1,
                        p
                    ),
                ));
            }
        }
        let jump = match (pts.last(), gap) {
            (Some(p), Some(g)) => frame.pts.checked_sub(*p).is_some_and(|step| step > g),
            _ => false,
        };
        pts.push(frame.pts);
        if jump {
            cuts.push(n);
        } else if let (Some(test), Some(p)) = (&test, &prev) {
            if test.is_cut(p, &frame).map_err(|e| Error::Stage {
                stage: "scene-cut test",
                at: format!("{}: source frames {} and {n}", info.name, n - 1),
                source: Box::new(e),
            })? {
                cuts.push(n);
            }
        }
        if test.is_some() {
            prev = Some(frame);
        }
    }
    if pts.is_empty() {
        return Err(Error::format(
            &info.name,
            "the source has no frames (expected at least 1)",
        ));
    }
    Ok(SourceScan {
        name: info.name,
        rate: info.rate,
        pts,
        cuts,
    })
}

/// Segment borders for `n` source frames: `(start, frames, at_cut)` per segment.
///
/// Greedy from the front: the next border is the scene cut nearest to `start +
/// segment_frames` within `cut_window * segment_frames` of it (the earlier one on a tie), else
/// `start + segment_frames`; a rest shorter than `segment_frames / 2` (or, with no cut in it,
/// shorter than `1.5 * segment_frames`) joins the last segment instead of making a short one.
pub fn borders(n: u64, cuts: &[u64], opts: &PlanOptions) -> Vec<(u64, u64, bool)> {
    let s = opts.segment_frames.max(1);
    let slack = (s as f64 * opts.cut_window).floor() as u64;
    let min_len = s.div_ceil(2).max(1);
    let mut out = Vec::new();
    let mut start = 0u64;
    let mut at_cut = false;
    while n - start > s {
        let ideal = start + s;
        let lo = (ideal - slack).max(start + min_len);
        let hi = (ideal + slack).min(n.saturating_sub(min_len));
        let cut = cuts
            .iter()
            .copied()
            .filter(|&c| c >= lo && c <= hi)
            .min_by_key(|&c| (c.abs_diff(ideal), c));
        let border = match cut {
            Some(c) => c,
            None if n - start >= s + min_len => ideal,
            None => break,
        };
        out.push((start, border - start, at_cut));
        at_cut = cut.is_some();
        start = border;
    }
    out.push((start, n - start, at_cut));
    out
}

/// For each source frame, the index of the first output slot of its interval (`[pts[i],
/// pts[i + 1])`), and the number of outputs of the whole run, by the interpolator's
/// [`Planner`].
pub fn output_offsets(pts: &[Rational], timing: Timing) -> Result<(Vec<u64>, u64)> {
    timing.validate()?;
    let mut planner = Planner::new(timing);
    let mut first = Vec::with_capacity(pts.len());
    let mut count = 0u64;
    for w in pts.windows(2) {
        first.push(count);
        count += planner.interval(w[0], w[1])?.len() as u64;
    }
    if let Some(&last) = pts.last() {
        first.push(count);
        count += planner.last(last).is_some() as u64;
    }
    Ok((first, count))
}

fn timing_words(t: Timing) -> String {
    match t {
        Timing::Factor(n) => format!("--factor {n}"),
        Timing::Fps(r) => format!("--fps {}/{}", r.num(), r.den()),
    }
}

fn rate_words(r: Rational) -> String {
    format!("{}/{}", r.num(), r.den())
}

/// The plan of a scanned source.
pub fn plan_scan(scan: &SourceScan, opts: &PlanOptions) -> Result<SegmentPlan> {
    opts.validate()?;
    let n = scan.pts.len() as u64;
    if n == 0 {
        return Err(Error::format(
            &scan.name,
            "the source has no frames (expected at least 1)",
        ));
    }
    let (first, total) = output_offsets(&scan.pts, opts.timing)?;
    let dedup = opts.dedup.as_ref();
    let segments = borders(n, &scan.cuts, opts)
        .into_iter()
        .enumerate()
        .map(|(index, (start, frames, at_cut))| {
            let end = start + frames; // first source frame not emitted
            let output_start = first[start as usize];
            let output_end = if end < n { first[end as usize] } else { total };
            Segment {
                index,
                start,
                frames,
                at_cut,
                read_start: Span { start, frames }.first_read(dedup),
                read_end: Span { start, frames }.last_read(dedup).min(n - 1),
                output_start,
                output_frames: output_end - output_start,
                args: vec![
                    "--start".into(),
                    start.to_string(),
                    "--frames".into(),
                    frames.to_string(),
                ],
            }
        })
        .collect();
    Ok(SegmentPlan {
        version: 1,
        source: scan.name.clone(),
        source_frames: n,
        rate: rate_words(scan.rate),
        output_rate: rate_words(opts.timing.output_rate(scan.rate)?),
        output_frames: total,
        timing: timing_words(opts.timing),
        segment_frames: opts.segment_frames,
        warmup_frames: Span::warmup(dedup),
        lookahead_frames: Span::lookahead(dedup),
        cuts: scan.cuts.clone(),
        segments,
    })
}

/// Reads `source` once and plans it.
pub fn plan_source(source: Box<dyn Source>, opts: &PlanOptions) -> Result<SegmentPlan> {
    let scan = scan_source(source, opts)?;
    plan_scan(&scan, opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(s: u64) -> PlanOptions {
        PlanOptions {
            segment_frames: s,
            ..PlanOptions::default()
        }
    }

    fn check_cover(n: u64, b: &[(u64, u64, bool)]) {
        let mut next = 0;
        for &(start, frames, _) in b {
            assert_eq!(start, next, "{b:?}");
            assert!(frames > 0, "{b:?}");
            next = start + frames;
        }
        assert_eq!(next, n, "{b:?}");
    }

    #[test]
    fn borders_without_cuts_fall_every_segment() {
        let b = borders(1000, &[], &opts(300));
        check_cover(1000, &b);
        assert_eq!(
            b.iter().map(|s| s.1).collect::<Vec<_>>(),
            vec![300, 300, 400]
        );
        assert!(b.iter().all(|s| !s.2));
        // Short sources are one segment.
        assert_eq!(borders(1, &[], &opts(300)), vec![(0, 1, false)]);
        assert_eq!(borders(300, &[], &opts(300)), vec![(0, 300, false)]);
        // Just over: the rest is not a tiny segment.
        assert_eq!(borders(301, &[], &opts(300)), vec![(0, 301, false)]);
        assert_eq!(
            borders(450, &[], &opts(300)),
            vec![(0, 300, false), (300, 150, false)]
        );
    }

    #[test]
    fn borders_move_to_the_nearest_cut() {
        let b = borders(1000, &[40, 260, 620], &opts(300));
        check_cover(1000, &b);
        // 40 is too early for the first border (< 150); 260 is nearest to 300; from 260 the
        // ideal is 560 and 620 is within 150.
        assert_eq!(b[0], (0, 260, false));
        assert_eq!(b[1], (260, 360, true));
        assert_eq!(b[2].0, 620);
        assert!(b[2].2);
        // A cut at the edge of the window is still taken.
        let b = borders(1000, &[500], &opts(200));
        check_cover(1000, &b);
        assert!(b.iter().any(|s| s.0 == 500 && s.2), "{b:?}");
        // A cut in the rest splits it when both parts are long enough.
        let b = borders(400, &[250], &opts(300));
        assert_eq!(b, vec![(0, 250, false), (250, 150, true)]);
        // ... but not when the last part would be too short.
        let b = borders(400, &[380], &opts(300));
        assert_eq!(b, vec![(0, 400, false)]);
    }

    #[test]
    fn output_offsets_match_the_planner_for_factor_and_fps() {
        let pts: Vec<Rational> = (0..10).map(|i| Rational::new(i, 25).unwrap()).collect();
        let (first, total) = output_offsets(&pts, Timing::Factor(3)).unwrap();
        assert_eq!(total, 9 * 3 + 1);
        assert_eq!(first, (0..10).map(|i| i * 3).collect::<Vec<_>>());
        // 25 -> 60 fps over 9/25 s: outputs at n/60 <= 0.36 s, n = 0..=21.
        let (first, total) = output_offsets(&pts, Timing::Fps(Rational::from_int(60))).unwrap();
        assert_eq!(total, 22);
        for (i, &f) in first.iter().enumerate() {
            // First n with n / 60 >= i / 25.
            assert_eq!(f, (i as u64 * 60).div_ceil(25), "frame {i}");
        }
        assert!(output_offsets(&pts, Timing::Factor(0)).is_err());
    }

    #[test]
    fn segment_output_ranges_concatenate() {
        let pts: Vec<Rational> = (0..50).map(|i| Rational::new(i, 24).unwrap()).collect();
        let scan = SourceScan {
            name: "test".into(),
            rate: Rational::from_int(24),
            pts,
            cuts: vec![23],
        };
        for timing in [
            Timing::Factor(2),
            Timing::Fps(Rational::new(60000, 1001).unwrap()),
        ] {
            let plan = plan_scan(
                &scan,
                &PlanOptions {
                    segment_frames: 20,
                    timing,
                    ..PlanOptions::default()
                },
            )
            .unwrap();
            let mut next = 0;
            for s in &plan.segments {
                assert_eq!(s.output_start, next);
                next += s.output_frames;
                assert!(s.read_end < 50 && s.read_start <= s.start);
            }
            assert_eq!(next, plan.output_frames);
            assert!(plan.segments.iter().any(|s| s.start == 23 && s.at_cut));
        }
    }

    #[test]
    fn bad_options_are_refused() {
        assert!(opts(0).validate().is_err());
        assert!(opts(1).validate().is_err());
        let o = PlanOptions {
            cut_window: 0.9,
            ..PlanOptions::default()
        };
        assert!(o.validate().is_err());
        let scan = SourceScan {
            name: "empty".into(),
            rate: Rational::from_int(25),
            pts: vec![],
            cuts: vec![],
        };
        assert!(plan_scan(&scan, &PlanOptions::default()).is_err());
    }
}
