//! The stroke skeleton of every in-between (`interp --strokes DIR`): [`StrokeRecorder`] wraps a
//! method, leaves its frames untouched, and at each synthesized t also computes the pair's
//! [`stroke_targets`](crate::synth::stroke_targets) from the stroke fields and flows the method
//! already has (`composite` at `best` analyses strokes; otherwise the recorder analyses them,
//! and a method without flows gets the `composite` flows of the same quality), keyed by the
//! output time. The caller takes each record when the frame is written
//! ([`StrokeRecorder::take`]) and writes [`strokes_svg`] of it.

use std::sync::{Arc, Mutex};

use crate::flow::{FlowField, FlowOptions};
use crate::frame::{luma, GrayF32, Rational, RgbF32};
use crate::method::{KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState};
use crate::strokes::{self, StrokeFields, StrokeOptions};
use crate::synth::{stroke_targets, InterpStroke, StrokeTargetOptions, StrokeTargets};
use crate::{Error, Result};

use super::{KeyAnalysis, KeyAnalysisAlpha, PairAnalysis};

/// The strokes of one synthesized frame.
#[derive(Clone, Debug)]
pub struct StrokeRecord {
    /// Source indices of the pair's keyframes.
    pub k0: u64,
    pub k1: u64,
    /// Time of the in-between within the pair, (0, 1).
    pub t: f64,
    /// Output time in seconds (k0's pts + t (k1's - k0's)).
    pub seconds: f64,
    /// Frame size.
    pub width: usize,
    pub height: usize,
    /// The interpolated strokes (see [`StrokeTargets::strokes`]).
    pub strokes: Vec<InterpStroke>,
}

impl StrokeRecord {
    /// The record as an SVG document ([`strokes_svg`]).
    pub fn svg(&self) -> String {
        strokes_svg(&self.strokes, self.width, self.height)
    }
}

/// The strokes as an SVG document (see [`StrokeTargets::to_svg`]).
pub fn strokes_svg(strokes: &[InterpStroke], width: usize, height: usize) -> String {
    StrokeTargets {
        edges: GrayF32::zeros((0, 0)),
        direction: [GrayF32::zeros((0, 0)), GrayF32::zeros((0, 0))],
        thickness: GrayF32::zeros((0, 0)),
        weight: GrayF32::zeros((0, 0)),
        strokes: strokes.to_vec(),
    }
    .to_svg(width, height)
}

/// Most records kept before the oldest is dropped (a caller that never takes them).
const MAX_RECORDS: usize = 256;

/// A method that also records the stroke targets of every in-between (see the module text).
pub struct StrokeRecorder {
    inner: Arc<dyn Method>,
    strokes: StrokeOptions,
    targets: StrokeTargetOptions,
    flow: FlowOptions,
    records: Mutex<Vec<StrokeRecord>>,
}

struct RecKey {
    inner: KeyState,
    /// Stroke fields when the inner method has none.
    own: Option<StrokeFields>,
}

impl RecKey {
    fn fields(&self) -> Option<&StrokeFields> {
        self.own.as_ref().or_else(|| inner_strokes(&self.inner))
    }
}

struct RecPair {
    inner: Pair,
    /// Flows when the inner method has none.
    own: Option<(FlowField, FlowField)>,
}

fn inner_strokes(s: &KeyState) -> Option<&StrokeFields> {
    if let Some(k) = s.downcast_ref::<KeyAnalysis>() {
        return k.strokes.as_ref();
    }
    s.downcast_ref::<KeyAnalysisAlpha>()
        .and_then(|k| k.key.strokes.as_ref())
}

fn rec_key(k: &Keyframe) -> Result<&RecKey> {
    k.state.downcast_ref::<RecKey>().ok_or(Error::Usage(
        "keyframe was not analysed by the stroke recorder",
    ))
}

fn rec_pair(p: &Pair) -> Result<&RecPair> {
    p.state
        .downcast_ref::<RecPair>()
        .ok_or(Error::Usage("pair was not prepared by the stroke recorder"))
}

impl StrokeRecorder {
    /// Wraps `inner`; `quality` picks the flow preset used when `inner` has no flows.
    pub fn new(inner: Arc<dyn Method>, quality: Quality, targets: StrokeTargetOptions) -> Self {
        let name = match quality {
            Quality::Fast => "fast",
            Quality::Balanced => "balanced",
        };
        StrokeRecorder {
            inner,
            strokes: StrokeOptions::default(),
            targets,
            flow: FlowOptions::from_name(name).expect("preset names are valid"),
            records: Mutex::new(Vec::new()),
        }
    }

    /// Takes the record of the in-between at `pts` (seconds; within 1 microsecond), if any.
    pub fn take(&self, pts: Rational) -> Option<StrokeRecord> {
        let want = pts.to_f64();
        let mut recs = self.records.lock().unwrap_or_else(|e| e.into_inner());
        let k = recs.iter().position(|r| (r.seconds - want).abs() <= 1e-6)?;
        Some(recs.remove(k))
    }

    /// Takes every record left, in the order they were made.
    pub fn take_all(&self) -> Vec<StrokeRecord> {
        std::mem::take(&mut *self.records.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn analyse_with(&self, inner: KeyState, frame: &RgbF32) -> Result<KeyState> {
        let own = if inner_strokes(&inner).is_some() {
            None
        } else {
            Some(strokes::analyze(frame, &self.strokes)?)
        };
        Ok(Arc::new(RecKey { inner, own }))
    }

    fn record(&self, pair: &Pair, t: f64) -> Result<()> {
        let rp = rec_pair(pair)?;
        let (s0, s1) = (rec_key(&pair.k0)?.fields(), rec_key(&pair.k1)?.fields());
        let (Some(s0), Some(s1)) = (s0, s1) else {
            return Err(Error::Usage(
                "stroke recorder: keyframe without stroke fields",
            ));
        };
        let (f01, f10) = match &rp.own {
            Some((a, b)) => (a, b),
            None => rp
                .inner
                .state
                .downcast_ref::<PairAnalysis>()
                .map(|p| p.ctx.flows())
                .ok_or(Error::Usage("stroke recorder: pair without flows"))?,
        };
        let tg = stroke_targets(s0, s1, f01, f10, t as f32, &self.targets)?;
        let (p0, p1) = (pair.k0.pts.to_f64(), pair.k1.pts.to_f64());
        let rec = StrokeRecord {
            k0: pair.k0.index,
            k1: pair.k1.index,
            t,
            seconds: p0 + t * (p1 - p0),
            width: s0.width,
            height: s0.height,
            strokes: tg.strokes,
        };
        let mut recs = self.records.lock().unwrap_or_else(|e| e.into_inner());
        if recs.len() >= MAX_RECORDS {
            recs.remove(0);
        }
        recs.push(rec);
        Ok(())
    }
}

fn inner_key(k: &Keyframe) -> Result<Keyframe> {
    Ok(Keyframe {
        index: k.index,
        pts: k.pts,
        image: k.image.clone(),
        state: rec_key(k)?.inner.clone(),
    })
}

impl Method for StrokeRecorder {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        let inner = self.inner.analyse(frame)?;
        self.analyse_with(inner, frame)
    }

    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let (i0, i1) = (inner_key(k0)?, inner_key(k1)?);
        let state = self.inner.flow(&i0, &i1)?;
        let own = if state.downcast_ref::<PairAnalysis>().is_some() {
            None
        } else {
            let fp = super::composite::pair_flows(&luma(&k0.image), &luma(&k1.image), &self.flow)?;
            Some((fp.forward, fp.backward))
        };
        let inner = Pair {
            k0: Arc::new(i0),
            k1: Arc::new(i1),
            state,
        };
        Ok(Arc::new(RecPair { inner, own }))
    }

    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let img = self.inner.synth(&rec_pair(pair)?.inner, t, stream)?;
        self.record(pair, t)?;
        Ok(img)
    }

    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        self.inner.post(&rec_pair(pair)?.inner, img, t)
    }

    fn interpolates_alpha(&self) -> bool {
        self.inner.interpolates_alpha()
    }

    fn analyse_alpha(&self, premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        let inner = self.inner.analyse_alpha(premultiplied, alpha)?;
        self.analyse_with(inner, premultiplied)
    }

    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        let out = self.inner.synth_alpha(&rec_pair(pair)?.inner, t, stream)?;
        self.record(pair, t)?;
        Ok(out)
    }

    fn post_alpha(
        &self,
        pair: &Pair,
        img: RgbF32,
        alpha: GrayF32,
        t: f64,
    ) -> Result<(RgbF32, GrayF32)> {
        self.inner.post_alpha(&rec_pair(pair)?.inner, img, alpha, t)
    }
}

/// One pair through `method` (as [`crate::method::interpolate_pair`]) with its strokes at `t`:
/// what `interp --pair A B --strokes DIR` writes.
pub fn interpolate_pair_with_strokes(
    method: Arc<dyn Method>,
    quality: Quality,
    a: &RgbF32,
    b: &RgbF32,
    t: f64,
    opts: &StrokeTargetOptions,
) -> Result<(RgbF32, StrokeRecord)> {
    opts.validate()?;
    let rec = StrokeRecorder::new(method, quality, opts.clone());
    let img = crate::method::interpolate_pair(&rec, a, b, t)?;
    let record = rec
        .take_all()
        .pop()
        .ok_or(Error::Usage("stroke recorder: the pair made no in-between"))?;
    Ok((img, record))
}
