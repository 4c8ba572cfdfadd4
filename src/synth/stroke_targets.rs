//! Stroke targets at t, as the paper defines them (eq. 11-13): matched Bezier contours of both
//! keyframes, their control points interpolated to t and rasterized into E_target, and the
//! direction / thickness targets D*, T* from the per-stroke affine guide (eq. 11), with a
//! thin-plate spline where the motion is not affine.
//!
//! Takes the [`StrokeFields`] of I0 and I1 and the pair's flows V01, V10; gives
//! [`StrokeTargets`] at t: the rasterized maps and the list of [`InterpStroke`]s behind them
//! (what `interp --strokes DIR` writes as SVG and what training supervises L_geo / L_remap
//! with). `docs/stroke-targets.md` is the definition both sides use; this text is the summary.
//!
//! 1. **Samples.** Every contour of C0 and C1 is resampled at `sample_spacing` px of arc length.
//! 2. **Matching (flow + shape).** The samples of a C0 contour are carried by V01; each carried
//!    point looks for the nearest C1 sample within `match_radius`. The C1 contour with most hits
//!    is the candidate; the overlap is the index range from the first to the last hit. It is
//!    accepted when the hits fill at least `min_coverage` of the overlap, the overlap has at least
//!    `min_samples` samples, and the shape score (tangent agreement x overlap-length ratio x
//!    thickness ratio x curvature similarity, each in [0, 1]) is at least `min_score`. The parts
//!    of the C0 contour left over are matched again (a contour split in two in I1 gives two
//!    matched strokes). Correspondence: a hit's P1 is the carried point projected onto the C1
//!    polyline; a sample of the overlap without a hit keeps its carried point.
//! 3. **Unmatched** samples (C0 samples outside every overlap, C1 samples no overlap covers) are
//!    carried by the flow alone (V01 for C0, V10 for C1), in runs cut wherever the flow fails
//!    the forward-backward check (`occlusion_px`, the paper's 2 px), with weight
//!    `unmatched_weight`; matched strokes weigh 0.5 + 0.5 score.
//! 4. **Control points at t (eq. 12).** A stroke's samples are cut into groups of at most
//!    `segment_samples`; each group gets one cubic per keyframe, fitted by least squares with the
//!    end points fixed and the *same* chord-length parameters on both sides (the I0-side
//!    parameterisation), so the two control polygons correspond point for point; the curve at t
//!    is P_mid = (1 - tau) P_src + tau P_dst (tau = t for strokes from C0, 1 - t from C1).
//! 5. **Guide (eq. 11).** Per stroke, a least-squares affine map q = A p + c (ridge 1e-3 towards
//!    A = I) of the flow at the stroke's samples and at samples `band_px` to both sides of it.
//!    Where its RMS residual exceeds `tps_residual_px` the motion is called non-rigid and a
//!    thin-plate spline through (a subset of at most `tps_max_points` of) the correspondences and
//!    the band's flow pairs is fitted; it replaces the affine map when its RMS residual against
//!    the same flow samples (most of them not its control points) is lower. The Jacobian J of the
//!    chosen map gives the map to t, M_tau = (1 - tau) I + tau J (the Jacobian of eq. 12's
//!    interpolation); a stroke normal n (the keyframe's D, eq. 5) goes to M_tau^-T n and a
//!    width w across it to w / |M_tau^-T n|. This is eq. 11 with the rotation and the stretch
//!    taken from M_tau (its polar decomposition R S; the paper's diag(1 + u_x, 1 + v_y) is S for
//!    an axis-aligned stretch). Matched strokes blend the two keyframes' measurements, weights
//!    1 - tau and tau, so t = 0 and t = 1 give each keyframe's own values.
//! 6. **Raster.** E_target = max over strokes of max(0, 1 - d / `line_radius`), d the distance
//!    (px) from the pixel centre to the curve at t; D*, T*, weight come from the stroke that set
//!    the pixel's E (the first in stroke order on ties); all are 0 where E is 0.
//!
//! Deterministic: the per-contour work runs in parallel (rayon) but each result depends only on
//! its inputs and they are collected in order; the raster is sequential.
//! [`stroke_targets_reference`] runs the same steps on one thread (the test compares the bits).

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::flow::FlowField;
use crate::frame::GrayF32;
use crate::strokes::{Contour, CubicBezier, StrokeFields};
use ndarray::Array2;

type P = [f32; 2];

/// Parameters of [`stroke_targets`]; [`Default`] is what the product and training use.
#[derive(Clone, Debug, PartialEq)]
pub struct StrokeTargetOptions {
    /// Arc-length spacing of the contour samples, px. Default 1.0 (one sample per pixel of
    /// outline, the raster's own resolution).
    pub sample_spacing: f32,
    /// A carried C0 sample hits a C1 sample at most this far away, px. Default 3.0: above the
    /// flow's typical error on strokes (about 1 px), below the gap between the two outlines
    /// of a 4 px brush stroke.
    pub match_radius: f32,
    /// Smallest fraction of an overlap's samples with a hit. Default 0.5.
    pub min_coverage: f32,
    /// Smallest shape score of a match, in [0, 1]. Default 0.4.
    pub min_score: f32,
    /// Weight of strokes carried by the flow alone, in [0, 0.5). Default 0.35 (matched strokes
    /// weigh 0.5 + 0.5 score >= 0.7 with the default `min_score`).
    pub unmatched_weight: f32,
    /// Forward-backward flow error above which an unmatched sample is dropped as occluded, px.
    /// Default 2.0 (the paper's occlusion threshold).
    pub occlusion_px: f32,
    /// Samples per cubic segment of an interpolated stroke, >= 4. Default 12.
    pub segment_samples: usize,
    /// Distance of the guide's flow samples to both sides of a stroke, px. Default 2.0 (makes
    /// the affine fit well posed on straight strokes).
    pub band_px: f32,
    /// RMS residual of the affine guide above which the motion counts as non-rigid and a TPS is
    /// fitted, px. Default 0.5 (half a pixel: what a rigid motion of a well-fitted stroke with
    /// a sub-pixel flow leaves).
    pub tps_residual_px: f32,
    /// Most control points of a TPS, >= 4. Default 40 (a 43x43 solve per stroke).
    pub tps_max_points: usize,
    /// Smoothing of the TPS (its lambda, in coordinates normalised by the stroke's extent).
    /// Default 1e-4.
    pub tps_smoothing: f32,
    /// Fewest samples of a stroke (shorter runs are dropped), >= 2. Default 5.
    pub min_samples: usize,
    /// Farthest the thickness probe walks across a stroke, px. Default 12.
    pub max_probe_px: f32,
    /// Half-width of E_target's tent profile, px. Default 1.0 (full width at half maximum 1 px).
    pub line_radius: f32,
    /// Largest accepted frame (width * height). Default 2^25.
    pub max_pixels: usize,
}

impl Default for StrokeTargetOptions {
    fn default() -> Self {
        StrokeTargetOptions {
            sample_spacing: 1.0,
            match_radius: 3.0,
            min_coverage: 0.5,
            min_score: 0.4,
            unmatched_weight: 0.35,
            occlusion_px: 2.0,
            segment_samples: 12,
            band_px: 2.0,
            tps_residual_px: 0.5,
            tps_max_points: 40,
            tps_smoothing: 1e-4,
            min_samples: 5,
            max_probe_px: 12.0,
            line_radius: 1.0,
            max_pixels: 1 << 25,
        }
    }
}

impl StrokeTargetOptions {
    /// Checks every field; the error names the field, its value and the allowed range.
    pub fn validate(&self) -> Result<()> {
        fn check(ok: bool, name: &str, value: String, range: &str) -> Result<()> {
            if ok {
                Ok(())
            } else {
                Err(Error::bad_option(
                    "stroke target options",
                    format!("invalid {name} {value} (expected {range})"),
                ))
            }
        }
        let pos = |v: f32, max: f32| v.is_finite() && v > 0.0 && v <= max;
        check(
            pos(self.sample_spacing, 8.0) && self.sample_spacing >= 0.125,
            "sample_spacing",
            self.sample_spacing.to_string(),
            ">= 0.125, <= 8",
        )?;
        check(
            pos(self.match_radius, 64.0),
            "match_radius",
            self.match_radius.to_string(),
            "> 0, <= 64",
        )?;
        check(
            pos(self.min_coverage, 1.0),
            "min_coverage",
            self.min_coverage.to_string(),
            "> 0, <= 1",
        )?;
        check(
            self.min_score.is_finite() && (0.0..=1.0).contains(&self.min_score),
            "min_score",
            self.min_score.to_string(),
            ">= 0, <= 1",
        )?;
        check(
            self.unmatched_weight.is_finite()
                && self.unmatched_weight > 0.0
                && self.unmatched_weight < 0.5,
            "unmatched_weight",
            self.unmatched_weight.to_string(),
            "> 0, < 0.5 (below every matched stroke's 0.5 + 0.5 score)",
        )?;
        check(
            pos(self.occlusion_px, 1e4),
            "occlusion_px",
            self.occlusion_px.to_string(),
            "> 0",
        )?;
        check(
            (4..=256).contains(&self.segment_samples),
            "segment_samples",
            self.segment_samples.to_string(),
            ">= 4, <= 256",
        )?;
        check(
            pos(self.band_px, 32.0),
            "band_px",
            self.band_px.to_string(),
            "> 0, <= 32",
        )?;
        check(
            self.tps_residual_px.is_finite() && self.tps_residual_px >= 0.0,
            "tps_residual_px",
            self.tps_residual_px.to_string(),
            ">= 0, finite",
        )?;
        check(
            (4..=200).contains(&self.tps_max_points),
            "tps_max_points",
            self.tps_max_points.to_string(),
            ">= 4, <= 200",
        )?;
        check(
            self.tps_smoothing.is_finite() && self.tps_smoothing >= 0.0,
            "tps_smoothing",
            self.tps_smoothing.to_string(),
            ">= 0, finite",
        )?;
        check(
            self.min_samples >= 2,
            "min_samples",
            self.min_samples.to_string(),
            ">= 2",
        )?;
        check(
            pos(self.max_probe_px, 256.0),
            "max_probe_px",
            self.max_probe_px.to_string(),
            "> 0, <= 256",
        )?;
        check(
            pos(self.line_radius, 8.0) && self.line_radius >= 0.25,
            "line_radius",
            self.line_radius.to_string(),
            ">= 0.25, <= 8",
        )?;
        check(
            self.max_pixels >= 1,
            "max_pixels",
            self.max_pixels.to_string(),
            ">= 1",
        )?;
        Ok(())
    }
}

/// Which deformation model gave a stroke's D* and T*.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guide {
    /// The least-squares affine map (eq. 11).
    Affine,
    /// A thin-plate spline through the stroke's point pairs (non-rigid motion).
    Tps,
}

impl Guide {
    /// `affine` or `tps`.
    pub fn name(self) -> &'static str {
        match self {
            Guide::Affine => "affine",
            Guide::Tps => "tps",
        }
    }
}

/// One stroke at t: its curve and attributes.
#[derive(Clone, Debug, PartialEq)]
pub struct InterpStroke {
    /// The curve at t: eq. 12 applied to `curve0` and `curve1`, segment by segment.
    pub curve: Vec<CubicBezier>,
    /// The stroke on I0 (for strokes from C0: the fit of the contour's samples; from C1: where
    /// V10 carries them), same parameterisation as `curve1`.
    pub curve0: Vec<CubicBezier>,
    /// The stroke on I1 (for matched strokes: the corresponding points on the C1 contour).
    pub curve1: Vec<CubicBezier>,
    /// T*: full width (px) of the stroke this outline bounds, at t (median over the samples):
    /// twice the ridge of the keyframe's EDT thickness field across the outline, on the
    /// narrower side, transformed by the guide.
    pub thickness: f32,
    /// D*: the stroke-crossing orientation at t, radians in (-pi/2, pi/2], the convention of
    /// [`StrokeFields::direction`] (x right, y down): the doubled-angle mean over the samples.
    pub direction: f32,
    /// Confidence in (0, 1]: 0.5 + 0.5 `score` when matched, `unmatched_weight` otherwise.
    pub weight: f32,
    /// Shape score of the match in [0, 1] (0 when unmatched).
    pub score: f32,
    /// Index of the C0 contour (`StrokeFields::contours` of I0) it comes from, if any.
    pub from0: Option<usize>,
    /// Index of the matched C1 contour, if any.
    pub from1: Option<usize>,
    /// The keyframe the stroke's samples were taken from: 0 (C0, matched or not) or 1 (an
    /// unmatched part of C1).
    pub source: u8,
    /// The guide's affine map from the source keyframe to the other: q = A p + c as
    /// [[a00, a01, c0], [a10, a11, c1]], pixels.
    pub affine: [[f32; 3]; 2],
    /// Rotation of `affine`'s linear part (polar decomposition), radians, x towards y.
    pub rotation: f32,
    /// Singular values of `affine`'s linear part (largest first): the stretch.
    pub scale: [f32; 2],
    /// RMS residual of the affine map over the guide's point pairs, px.
    pub affine_residual: f32,
    /// RMS residual of the TPS over the same pairs (most are not its control points), px;
    /// None when none was fitted (the affine residual was below `tps_residual_px`).
    pub tps_residual: Option<f32>,
    /// The model that gave D* and T*.
    pub guide: Guide,
}

impl InterpStroke {
    /// Whether the stroke joins a C0 and a C1 contour.
    pub fn matched(&self) -> bool {
        self.from0.is_some() && self.from1.is_some()
    }
}

/// The stroke targets at t. Maps are (height, width).
#[derive(Clone, Debug, PartialEq)]
pub struct StrokeTargets {
    /// E_target in [0, 1]: a tent of half-width `line_radius` px around every curve at t.
    pub edges: GrayF32,
    /// D* as (cos 2 theta, sin 2 theta) of the stroke-crossing orientation theta (doubled angle,
    /// so theta and theta + pi agree); 0 where E_target is 0.
    pub direction: [GrayF32; 2],
    /// T*: stroke width in px; 0 where E_target is 0.
    pub thickness: GrayF32,
    /// Confidence of the stroke that set each pixel; 0 where E_target is 0.
    pub weight: GrayF32,
    /// The strokes behind the maps, matched ones first (in C0 order), then unmatched parts of
    /// C0, then unmatched parts of C1.
    pub strokes: Vec<InterpStroke>,
}

impl StrokeTargets {
    /// Number of matched strokes.
    pub fn matched_count(&self) -> usize {
        self.strokes.iter().filter(|s| s.matched()).count()
    }

    /// The strokes as an SVG document of the given size: one `path` (M + C commands) per stroke,
    /// `stroke-width` = thickness, `data-direction` (radians), `data-from0` / `data-from1` (the
    /// contour ids or `none`), `data-weight`, `data-guide`, class `matched` or `unmatched`.
    pub fn to_svg(&self, width: usize, height: usize) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}">"#
        );
        let id = |v: Option<usize>| v.map_or("none".to_string(), |v| v.to_string());
        for (k, st) in self.strokes.iter().enumerate() {
            let Some(first) = st.curve.first() else {
                continue;
            };
            let mut d = format!("M {:.3} {:.3}", first.p[0][0], first.p[0][1]);
            for seg in &st.curve {
                let _ = write!(
                    d,
                    " C {:.3} {:.3} {:.3} {:.3} {:.3} {:.3}",
                    seg.p[1][0], seg.p[1][1], seg.p[2][0], seg.p[2][1], seg.p[3][0], seg.p[3][1]
                );
            }
            let _ = writeln!(
                s,
                r#"  <path id="s{k}" class="{}" d="{d}" fill="none" stroke="black" stroke-width="{:.3}" data-direction="{:.5}" data-from0="{}" data-from1="{}" data-weight="{:.4}" data-guide="{}"/>"#,
                if st.matched() { "matched" } else { "unmatched" },
                st.thickness,
                st.direction,
                id(st.from0),
                id(st.from1),
                st.weight,
                st.guide.name(),
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

/// The stroke targets of a pair at `t` in [0, 1] (see the module text). `f01` carries I0's
/// pixels into I1, `f10` the reverse; all four inputs must have the same size.
pub fn stroke_targets(
    i0: &StrokeFields,
    i1: &StrokeFields,
    f01: &FlowField,
    f10: &FlowField,
    t: f32,
    opts: &StrokeTargetOptions,
) -> Result<StrokeTargets> {
    run(i0, i1, f01, f10, t, opts, true)
}

/// [`stroke_targets`] on the calling thread only (the reference of the parallel form; the
/// results are bit-identical).
pub fn stroke_targets_reference(
    i0: &StrokeFields,
    i1: &StrokeFields,
    f01: &FlowField,
    f10: &FlowField,
    t: f32,
    opts: &StrokeTargetOptions,
) -> Result<StrokeTargets> {
    run(i0, i1, f01, f10, t, opts, false)
}

/// Maps `f` over `0..n`, in parallel or not; results in index order either way.
fn map_indexed<T: Send>(n: usize, par: bool, f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    if par {
        (0..n).into_par_iter().map(f).collect()
    } else {
        (0..n).map(f).collect()
    }
}

/// A dense plane with bilinear, edge-clamped sampling.
struct Plane<'a> {
    data: std::borrow::Cow<'a, [f32]>,
    w: usize,
    h: usize,
}

impl<'a> Plane<'a> {
    fn new(a: &'a Array2<f32>) -> Self {
        let (h, w) = a.dim();
        let data = match a.as_slice() {
            Some(s) => std::borrow::Cow::Borrowed(s),
            None => std::borrow::Cow::Owned(a.iter().copied().collect()),
        };
        Plane { data, w, h }
    }
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }
    fn nearest(&self, p: P) -> f32 {
        let x = (p[0].round().max(0.0) as usize).min(self.w - 1);
        let y = (p[1].round().max(0.0) as usize).min(self.h - 1);
        self.at(x, y)
    }
    fn bilinear(&self, p: P) -> f32 {
        let x = p[0].clamp(0.0, (self.w - 1) as f32);
        let y = p[1].clamp(0.0, (self.h - 1) as f32);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bot = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        top * (1.0 - fy) + bot * fy
    }
}

struct Flow<'a> {
    u: Plane<'a>,
    v: Plane<'a>,
}

impl<'a> Flow<'a> {
    fn new(f: &'a FlowField) -> Self {
        Flow {
            u: Plane::new(&f.u),
            v: Plane::new(&f.v),
        }
    }
    fn carry(&self, p: P) -> P {
        [p[0] + self.u.bilinear(p), p[1] + self.v.bilinear(p)]
    }
}

/// What one keyframe contributes: its fields' planes and its resampled contours.
struct Side<'a> {
    direction: Plane<'a>,
    coherence: Plane<'a>,
    chains: Vec<Chain>,
}

/// A contour resampled at equal arc length.
struct Chain {
    pts: Vec<P>,
    tan: Vec<P>,
    /// Stroke width (px) at each sample.
    width: Vec<f32>,
    /// Mean absolute turning, radians per px.
    curvature: f32,
}

#[inline]
fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
fn add(a: P, b: P) -> P {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
fn scl(a: P, s: f32) -> P {
    [a[0] * s, a[1] * s]
}
#[inline]
fn dot(a: P, b: P) -> f32 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
fn norm(a: P) -> f32 {
    dot(a, a).sqrt()
}
#[inline]
fn lerp(a: P, b: P, s: f32) -> P {
    [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]
}
fn unit_or(a: P, fallback: P) -> P {
    let l = norm(a);
    if l > 1e-9 && l.is_finite() {
        scl(a, 1.0 / l)
    } else {
        fallback
    }
}

/// The contour's points at `spacing` px of arc length (both ends included).
fn resample(c: &Contour, spacing: f32) -> Vec<P> {
    let mut dense: Vec<P> = Vec::new();
    for seg in &c.segments {
        let m = ((seg.control_length() * 2.0).ceil() as usize).clamp(1, 1 << 14);
        let start = if dense.is_empty() { 0 } else { 1 };
        for j in start..=m {
            dense.push(seg.eval(j as f32 / m as f32));
        }
    }
    let mut out = Vec::new();
    let Some(&first) = dense.first() else {
        return out;
    };
    out.push(first);
    let mut carry = 0.0f32; // arc length since the last output point
    for w in dense.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = norm(sub(b, a));
        if len <= 0.0 {
            continue;
        }
        let mut s = spacing - carry; // distance along this piece to the next output
        while s <= len {
            out.push(lerp(a, b, s / len));
            s += spacing;
        }
        carry = len - (s - spacing);
    }
    let last = *dense.last().expect("non-empty");
    if carry > 0.25 * spacing || out.len() == 1 {
        out.push(last);
    }
    out
}

fn tangents(pts: &[P]) -> Vec<P> {
    let n = pts.len();
    (0..n)
        .map(|i| {
            let a = pts[i.saturating_sub(1)];
            let b = pts[(i + 1).min(n - 1)];
            unit_or(sub(b, a), [1.0, 0.0])
        })
        .collect()
}

/// Stroke width at `p` across the unit normal `n`: on each side, twice the ridge (first
/// maximum) of the EDT thickness field along the normal, up to `max_probe`; the narrower side.
fn probe_width(thick: &Plane, p: P, n: P, max_probe: f32) -> f32 {
    let steps = (max_probe / 0.5).ceil() as usize;
    let mut best_side = f32::INFINITY;
    for side in [1.0f32, -1.0] {
        let mut best = thick.bilinear(p);
        for k in 1..=steps {
            let d = (k as f32 * 0.5).min(max_probe);
            let v = thick.bilinear(add(p, scl(n, side * d)));
            if v + 0.25 < best {
                break;
            }
            best = best.max(v);
        }
        best_side = best_side.min(2.0 * best.min(max_probe));
    }
    best_side
}

fn chain_of(c: &Contour, thick: &Plane, opts: &StrokeTargetOptions) -> Chain {
    let pts = resample(c, opts.sample_spacing);
    let tan = tangents(&pts);
    let width = pts
        .iter()
        .zip(&tan)
        .map(|(&p, &t)| probe_width(thick, p, [-t[1], t[0]], opts.max_probe_px))
        .collect();
    let mut turn = 0.0f32;
    for w in tan.windows(2) {
        let c = (w[0][0] * w[1][1] - w[0][1] * w[1][0]).clamp(-1.0, 1.0);
        turn += c.asin().abs();
    }
    let len = (pts.len().max(2) - 1) as f32 * opts.sample_spacing;
    Chain {
        pts,
        tan,
        width,
        curvature: turn / len,
    }
}

fn side<'a>(s: &'a StrokeFields, opts: &StrokeTargetOptions, par: bool) -> Side<'a> {
    let thickness = Plane::new(&s.thickness);
    let chains = map_indexed(s.contours.len(), par, |i| {
        chain_of(&s.contours[i], &thickness, opts)
    });
    Side {
        direction: Plane::new(&s.direction),
        coherence: Plane::new(&s.coherence),
        chains,
    }
}

/// Buckets of C1 samples for the nearest-sample query.
struct Grid {
    cell: f32,
    gw: usize,
    gh: usize,
    cells: Vec<Vec<(u32, u32)>>,
}

impl Grid {
    fn new(chains: &[Chain], w: usize, h: usize, cell: f32) -> Self {
        let gw = (w as f32 / cell).ceil() as usize + 1;
        let gh = (h as f32 / cell).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); gw * gh];
        let g = Grid {
            cell,
            gw,
            gh,
            cells: Vec::new(),
        };
        for (ci, c) in chains.iter().enumerate() {
            for (j, &p) in c.pts.iter().enumerate() {
                if let Some(k) = g.cell_of(p) {
                    cells[k].push((ci as u32, j as u32));
                }
            }
        }
        Grid { cells, ..g }
    }
    fn cell_of(&self, p: P) -> Option<usize> {
        let (cx, cy) = ((p[0] / self.cell).floor(), (p[1] / self.cell).floor());
        if cx < 0.0 || cy < 0.0 || cx >= self.gw as f32 || cy >= self.gh as f32 {
            return None;
        }
        Some(cy as usize * self.gw + cx as usize)
    }
    /// Nearest sample within `r` of `p` (restricted to chain `only` when given); ties go to the
    /// lower (chain, index).
    fn nearest(&self, chains: &[Chain], p: P, r: f32, only: Option<u32>) -> Option<(u32, u32)> {
        let (cx, cy) = ((p[0] / self.cell).floor(), (p[1] / self.cell).floor());
        let reach = (r / self.cell).ceil() as i64;
        let mut best: Option<(f32, u32, u32)> = None;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                if x < 0 || y < 0 || x >= self.gw as i64 || y >= self.gh as i64 {
                    continue;
                }
                for &(ci, j) in &self.cells[y as usize * self.gw + x as usize] {
                    if only.is_some_and(|o| o != ci) {
                        continue;
                    }
                    let d = norm(sub(chains[ci as usize].pts[j as usize], p));
                    if d > r {
                        continue;
                    }
                    let better = match best {
                        None => true,
                        Some((bd, bc, bj)) => d < bd || (d == bd && (ci, j) < (bc, bj)),
                    };
                    if better {
                        best = Some((d, ci, j));
                    }
                }
            }
        }
        best.map(|(_, c, j)| (c, j))
    }
}

/// An accepted match of a range of a C0 chain with a C1 chain.
struct Match {
    b: usize,
    lo: usize,
    hi: usize,
    /// P1 of each sample of lo..=hi.
    dst: Vec<P>,
    /// The C1 sample index standing for each sample of lo..=hi (its hit or the last before).
    dst_index: Vec<usize>,
    /// Range of C1 samples the match covers.
    b_lo: usize,
    b_hi: usize,
    score: f32,
}

/// Projection of `q` onto the polyline of `chain` next to sample `j`.
fn project(chain: &Chain, j: usize, q: P) -> P {
    let mut best = chain.pts[j];
    let mut bd = norm(sub(best, q));
    for (a, b) in [
        (j.saturating_sub(1), j),
        (j, (j + 1).min(chain.pts.len() - 1)),
    ] {
        if a == b {
            continue;
        }
        let (pa, pb) = (chain.pts[a], chain.pts[b]);
        let d = sub(pb, pa);
        let l2 = dot(d, d);
        if l2 <= 0.0 {
            continue;
        }
        let s = (dot(sub(q, pa), d) / l2).clamp(0.0, 1.0);
        let x = lerp(pa, pb, s);
        let dx = norm(sub(x, q));
        if dx < bd {
            bd = dx;
            best = x;
        }
    }
    best
}

fn median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median of each window of `v[i - r..=i + r]` (clipped at the ends).
fn running_median(v: &[f32], r: usize) -> Vec<f32> {
    (0..v.len())
        .map(|i| median(&mut v[i.saturating_sub(r)..(i + r + 1).min(v.len())].to_vec()))
        .collect()
}

fn ratio(a: f32, b: f32) -> f32 {
    let (lo, hi) = (a.min(b), a.max(b));
    if hi <= 0.0 {
        1.0
    } else {
        lo / hi
    }
}

/// Tries to match samples lo..=hi of chain `a` (C0) with one C1 chain.
fn match_range(
    a: &Chain,
    carried: &[P],
    lo: usize,
    hi: usize,
    c1: &[Chain],
    grid: &Grid,
    opts: &StrokeTargetOptions,
) -> Option<Match> {
    let r = opts.match_radius;
    // Votes: the chain of each carried sample's nearest C1 sample.
    let mut votes: std::collections::BTreeMap<u32, usize> = Default::default();
    let nearest: Vec<Option<(u32, u32)>> = carried[lo..=hi]
        .iter()
        .map(|q| grid.nearest(c1, *q, r, None))
        .collect();
    for (ci, _) in nearest.iter().flatten() {
        *votes.entry(*ci).or_default() += 1;
    }
    let (&b, _) = votes
        .iter()
        .max_by(|x, y| x.1.cmp(y.1).then(y.0.cmp(x.0)))?;
    let bc = &c1[b as usize];
    let hits: Vec<Option<usize>> = (lo..=hi)
        .map(|i| match nearest[i - lo] {
            Some((ci, j)) if ci == b => Some(j as usize),
            _ => grid
                .nearest(c1, carried[i], r, Some(b))
                .map(|(_, j)| j as usize),
        })
        .collect();
    let first = hits.iter().position(|h| h.is_some())?;
    let last = hits.iter().rposition(|h| h.is_some())?;
    let (m_lo, m_hi) = (lo + first, lo + last);
    let n = m_hi - m_lo + 1;
    let nhits = hits[first..=last].iter().filter(|h| h.is_some()).count();
    if n < opts.min_samples || (nhits as f32) < opts.min_coverage * n as f32 {
        return None;
    }
    // Shape: tangent agreement of the carried samples with the C1 tangents, overlap lengths,
    // thickness, curvature.
    let mut agree = 0.0f32;
    let (mut b_lo, mut b_hi) = (usize::MAX, 0usize);
    for (k, h) in hits[first..=last].iter().enumerate() {
        if let Some(j) = *h {
            let i = m_lo + k;
            let tq = unit_or(
                sub(
                    carried[(i + 1).min(a.pts.len() - 1)],
                    carried[i.saturating_sub(1)],
                ),
                a.tan[i],
            );
            agree += dot(tq, bc.tan[j]).abs();
            b_lo = b_lo.min(j);
            b_hi = b_hi.max(j);
        }
    }
    let s_dir = agree / nhits as f32;
    let s_len = ratio(n as f32, (b_hi - b_lo + 1) as f32);
    let wa = median(&mut a.width[m_lo..=m_hi].to_vec());
    let wb = median(&mut bc.width[b_lo..=b_hi].to_vec());
    let s_thick = ratio(wa, wb).sqrt();
    let s_curv = 1.0 / (1.0 + (a.curvature - bc.curvature).abs() / 0.05);
    let score = s_dir * s_len * s_thick * s_curv;
    if score < opts.min_score {
        return None;
    }
    let dst = (m_lo..=m_hi)
        .map(|i| match hits[i - lo] {
            Some(j) => project(bc, j, carried[i]),
            None => carried[i],
        })
        .collect();
    // The C1 sample of each overlap sample: its hit, else the last hit before it.
    let mut last_j = hits[first].expect("first hit");
    let dst_index = hits[first..=last]
        .iter()
        .map(|h| {
            if let Some(j) = *h {
                last_j = j;
            }
            last_j
        })
        .collect();
    Some(Match {
        b: b as usize,
        lo: m_lo,
        hi: m_hi,
        dst,
        dst_index,
        b_lo,
        b_hi,
        score,
    })
}

/// All matches of chain `a`: the best match of the whole chain, then of what is left on each
/// side of it, and so on.
fn match_chain(
    a: &Chain,
    flow: &Flow,
    c1: &[Chain],
    grid: &Grid,
    opts: &StrokeTargetOptions,
) -> Vec<Match> {
    let carried: Vec<P> = a.pts.iter().map(|&p| flow.carry(p)).collect();
    let mut out = Vec::new();
    if a.pts.len() < opts.min_samples {
        return out;
    }
    let mut todo = vec![(0usize, a.pts.len() - 1)];
    while let Some((lo, hi)) = todo.pop() {
        if hi + 1 - lo < opts.min_samples || out.len() >= 16 {
            continue;
        }
        if let Some(m) = match_range(a, &carried, lo, hi, c1, grid, opts) {
            if m.lo > lo {
                todo.push((lo, m.lo - 1));
            }
            if m.hi < hi {
                todo.push((m.hi + 1, hi));
            }
            out.push(m);
        }
    }
    out.sort_by_key(|m| m.lo);
    out
}

/// Runs of indices in `0..n` where `keep` holds, at least `min` long.
fn runs(n: usize, min: usize, keep: impl Fn(usize) -> bool) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        if !keep(i) {
            i += 1;
            continue;
        }
        let s = i;
        while i < n && keep(i) {
            i += 1;
        }
        if i - s >= min {
            out.push((s, i - 1));
        }
    }
    out
}

/// The cubic through `pts` with fixed end points and parameters `u`, least squares for the
/// two inner control points (the end tangents are free).
fn fit_fixed(pts: &[P], u: &[f32]) -> CubicBezier {
    let (p0, p3) = (pts[0], pts[pts.len() - 1]);
    let (mut c11, mut c12, mut c22) = (0.0f64, 0.0f64, 0.0f64);
    let (mut x1, mut x2) = ([0.0f64; 2], [0.0f64; 2]);
    for (&p, &t) in pts.iter().zip(u) {
        let (t, s) = (t as f64, 1.0 - t as f64);
        let (b0, b1, b2, b3) = (s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t);
        c11 += b1 * b1;
        c12 += b1 * b2;
        c22 += b2 * b2;
        for k in 0..2 {
            let r = p[k] as f64 - b0 * p0[k] as f64 - b3 * p3[k] as f64;
            x1[k] += b1 * r;
            x2[k] += b2 * r;
        }
    }
    let det = c11 * c22 - c12 * c12;
    let third = |a: P, b: P, s: f32| lerp(a, b, s);
    if pts.len() < 4 || det.abs() < 1e-9 * (c11 * c22).max(1e-30) {
        return CubicBezier {
            p: [p0, third(p0, p3, 1.0 / 3.0), third(p0, p3, 2.0 / 3.0), p3],
        };
    }
    let mut p1 = [0.0f32; 2];
    let mut p2 = [0.0f32; 2];
    for k in 0..2 {
        p1[k] = ((c22 * x1[k] - c12 * x2[k]) / det) as f32;
        p2[k] = ((c11 * x2[k] - c12 * x1[k]) / det) as f32;
    }
    CubicBezier {
        p: [p0, p1, p2, p3],
    }
}

/// Group boundaries of a stroke of `n` samples: [(start, end)] inclusive, shared ends.
fn groups(n: usize, per: usize) -> Vec<(usize, usize)> {
    let k = (n - 1).div_ceil(per - 1).max(1);
    (0..k)
        .map(|g| ((g * (n - 1)) / k, ((g + 1) * (n - 1)) / k))
        .collect()
}

/// A 2x2 matrix [[a, b], [c, d]].
type M2 = [[f32; 2]; 2];

fn mul(m: M2, n: M2) -> M2 {
    [
        [
            m[0][0] * n[0][0] + m[0][1] * n[1][0],
            m[0][0] * n[0][1] + m[0][1] * n[1][1],
        ],
        [
            m[1][0] * n[0][0] + m[1][1] * n[1][0],
            m[1][0] * n[0][1] + m[1][1] * n[1][1],
        ],
    ]
}
fn inv(m: M2) -> Option<M2> {
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    // Also refuses a NaN determinant.
    if det.is_nan() || det.abs() <= 1e-6 {
        return None;
    }
    Some([
        [m[1][1] / det, -m[0][1] / det],
        [-m[1][0] / det, m[0][0] / det],
    ])
}
/// M^-T n.
fn inv_t_apply(m: M2, n: P) -> P {
    match inv(m) {
        Some(i) => [
            i[0][0] * n[0] + i[1][0] * n[1],
            i[0][1] * n[0] + i[1][1] * n[1],
        ],
        None => n,
    }
}

/// Least-squares affine map q = A p + c over the pairs, ridge `lambda` per pair towards A = I.
fn fit_affine(src: &[P], dst: &[P]) -> (M2, P) {
    let n = src.len() as f64;
    let mean = |v: &[P]| {
        let (mut x, mut y) = (0.0f64, 0.0f64);
        for p in v {
            x += p[0] as f64;
            y += p[1] as f64;
        }
        [x / n, y / n]
    };
    let (mp, mq) = (mean(src), mean(dst));
    let lambda = 1e-3 * n;
    let (mut pp, mut qp) = (
        [[lambda, 0.0], [0.0, lambda]],
        [[lambda, 0.0], [0.0, lambda]],
    );
    for (p, q) in src.iter().zip(dst) {
        let pc = [p[0] as f64 - mp[0], p[1] as f64 - mp[1]];
        let qc = [q[0] as f64 - mq[0], q[1] as f64 - mq[1]];
        for r in 0..2 {
            for c in 0..2 {
                pp[r][c] += pc[r] * pc[c];
                qp[r][c] += qc[r] * pc[c];
            }
        }
    }
    let det = pp[0][0] * pp[1][1] - pp[0][1] * pp[1][0];
    let ip = [
        [pp[1][1] / det, -pp[0][1] / det],
        [-pp[1][0] / det, pp[0][0] / det],
    ];
    let mut a = [[0.0f32; 2]; 2];
    for r in 0..2 {
        for c in 0..2 {
            a[r][c] = (qp[r][0] * ip[0][c] + qp[r][1] * ip[1][c]) as f32;
        }
    }
    let c = [
        (mq[0] - a[0][0] as f64 * mp[0] - a[0][1] as f64 * mp[1]) as f32,
        (mq[1] - a[1][0] as f64 * mp[0] - a[1][1] as f64 * mp[1]) as f32,
    ];
    (a, c)
}

fn apply_affine(a: M2, c: P, p: P) -> P {
    [
        a[0][0] * p[0] + a[0][1] * p[1] + c[0],
        a[1][0] * p[0] + a[1][1] * p[1] + c[1],
    ]
}

/// Rotation (radians) of the polar decomposition and the singular values of a 2x2 matrix.
fn polar(m: M2) -> (f32, [f32; 2]) {
    let rot = (m[1][0] - m[0][1]).atan2(m[0][0] + m[1][1]);
    let (a, b, c, d) = (m[0][0], m[0][1], m[1][0], m[1][1]);
    let s1 = ((a + d).powi(2) + (c - b).powi(2)).sqrt();
    let s2 = ((a - d).powi(2) + (c + b).powi(2)).sqrt();
    (rot, [(s1 + s2) / 2.0, (s1 - s2).abs() / 2.0])
}

/// A thin-plate spline p -> q in coordinates normalised by (centre, scale).
struct Tps {
    ctrl: Vec<[f64; 2]>,
    /// Kernel weights per control point, for x and y.
    w: Vec<[f64; 2]>,
    /// Affine part [1, x, y] for x and y.
    a: [[f64; 2]; 3],
    centre: [f64; 2],
    scale: f64,
}

fn tps_u(r2: f64) -> f64 {
    if r2 <= 1e-300 {
        0.0
    } else {
        r2 * r2.ln()
    }
}

impl Tps {
    fn fit(src: &[P], dst: &[P], smoothing: f64) -> Option<Tps> {
        let n = src.len();
        if n < 4 {
            return None;
        }
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for p in src {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let scale = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
        let nz = |p: &P| {
            [
                (p[0] as f64 - centre[0]) / scale,
                (p[1] as f64 - centre[1]) / scale,
            ]
        };
        let ctrl: Vec<[f64; 2]> = src.iter().map(nz).collect();
        let val: Vec<[f64; 2]> = dst.iter().map(nz).collect();
        let m = n + 3;
        let mut a = vec![0.0f64; m * (m + 2)];
        let cols = m + 2;
        for i in 0..n {
            for j in 0..n {
                let d = [ctrl[i][0] - ctrl[j][0], ctrl[i][1] - ctrl[j][1]];
                a[i * cols + j] = tps_u(d[0] * d[0] + d[1] * d[1]);
            }
            a[i * cols + i] += smoothing;
            let pr = [1.0, ctrl[i][0], ctrl[i][1]];
            for k in 0..3 {
                a[i * cols + n + k] = pr[k];
                a[(n + k) * cols + i] = pr[k];
            }
            a[i * cols + m] = val[i][0];
            a[i * cols + m + 1] = val[i][1];
        }
        // Gaussian elimination with partial pivoting.
        for col in 0..m {
            let piv = (col..m).max_by(|&x, &y| {
                a[x * cols + col]
                    .abs()
                    .total_cmp(&a[y * cols + col].abs())
                    .then(y.cmp(&x))
            })?;
            if a[piv * cols + col].abs() < 1e-12 {
                return None;
            }
            if piv != col {
                for k in 0..cols {
                    a.swap(piv * cols + k, col * cols + k);
                }
            }
            let d = a[col * cols + col];
            for r in col + 1..m {
                let f = a[r * cols + col] / d;
                if f != 0.0 {
                    for k in col..cols {
                        a[r * cols + k] -= f * a[col * cols + k];
                    }
                }
            }
        }
        let mut x = vec![[0.0f64; 2]; m];
        for r in (0..m).rev() {
            for c in 0..2 {
                let mut s = a[r * cols + m + c];
                for k in r + 1..m {
                    s -= a[r * cols + k] * x[k][c];
                }
                x[r][c] = s / a[r * cols + r];
            }
        }
        if x.iter().any(|v| !v[0].is_finite() || !v[1].is_finite()) {
            return None;
        }
        Some(Tps {
            ctrl,
            w: x[..n].to_vec(),
            a: [x[n], x[n + 1], x[n + 2]],
            centre,
            scale,
        })
    }

    /// The mapped point and the Jacobian at `p`.
    fn eval(&self, p: P) -> (P, M2) {
        let x = [
            (p[0] as f64 - self.centre[0]) / self.scale,
            (p[1] as f64 - self.centre[1]) / self.scale,
        ];
        let mut f = [
            self.a[0][0] + self.a[1][0] * x[0] + self.a[2][0] * x[1],
            self.a[0][1] + self.a[1][1] * x[0] + self.a[2][1] * x[1],
        ];
        let mut j = [[self.a[1][0], self.a[2][0]], [self.a[1][1], self.a[2][1]]];
        for (c, w) in self.ctrl.iter().zip(&self.w) {
            let d = [x[0] - c[0], x[1] - c[1]];
            let r2 = d[0] * d[0] + d[1] * d[1];
            if r2 <= 1e-300 {
                continue;
            }
            let u = r2 * r2.ln();
            let g = 2.0 * (r2.ln() + 1.0);
            for k in 0..2 {
                f[k] += w[k] * u;
                j[k][0] += w[k] * g * d[0];
                j[k][1] += w[k] * g * d[1];
            }
        }
        (
            [
                (f[0] * self.scale + self.centre[0]) as f32,
                (f[1] * self.scale + self.centre[1]) as f32,
            ],
            [
                [j[0][0] as f32, j[0][1] as f32],
                [j[1][0] as f32, j[1][1] as f32],
            ],
        )
    }
}

fn rms(res: impl Iterator<Item = f32>) -> f32 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for r in res {
        s += (r as f64) * (r as f64);
        n += 1;
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt() as f32
    }
}

/// A stroke before its guide: samples on the source keyframe and their partners on the other.
struct Raw {
    src: Vec<P>,
    dst: Vec<P>,
    /// Width (px) measured at each source sample, and for matched strokes at its C1 partner.
    src_width: Vec<f32>,
    dst_width: Vec<f32>,
    /// Tangent at each C1 partner (matched strokes).
    dst_tan: Vec<P>,
    source: u8,
    from0: Option<usize>,
    from1: Option<usize>,
    weight: f32,
    score: f32,
}

/// Orientation (mod pi) measured on a keyframe at `p`: its D where coherent, else the normal of
/// the curve.
fn measured_normal(s: &Side, p: P, tangent: P) -> P {
    if s.coherence.nearest(p) >= 0.05 {
        let th = s.direction.nearest(p);
        [th.cos(), th.sin()]
    } else {
        [-tangent[1], tangent[0]]
    }
}

/// Doubled-angle accumulation of orientation `n` (unit) with weight `w`.
fn acc2(acc: &mut [f32; 2], n: P, w: f32) {
    let th = n[1].atan2(n[0]);
    acc[0] += w * (2.0 * th).cos();
    acc[1] += w * (2.0 * th).sin();
}

/// Orientation angle in (-pi/2, pi/2] of a doubled-angle sum.
fn half_angle(acc: [f32; 2]) -> f32 {
    let th = 0.5 * acc[1].atan2(acc[0]);
    if th <= -std::f32::consts::FRAC_PI_2 {
        th + std::f32::consts::PI
    } else {
        th
    }
}

/// Per-sample results of a built stroke (for the raster).
struct Built {
    stroke: InterpStroke,
    /// Sample ranges of the curve's segments.
    groups: Vec<(usize, usize)>,
    /// D* (radians) and T* (px) per sample.
    dir: Vec<f32>,
    width: Vec<f32>,
}

fn build(
    raw: Raw,
    sides: [&Side; 2],
    flows: [&Flow; 2],
    t: f32,
    opts: &StrokeTargetOptions,
) -> Built {
    let (s_src, s_dst) = if raw.source == 0 {
        (sides[0], sides[1])
    } else {
        (sides[1], sides[0])
    };
    let flow = flows[raw.source as usize];
    let tau = if raw.source == 0 { t } else { 1.0 - t };
    let n = raw.src.len();
    // Eq. 12 on control points fitted with one parameterisation for both keyframes.
    let gr = groups(n, opts.segment_samples);
    let mut c_src = Vec::with_capacity(gr.len());
    let mut c_dst = Vec::with_capacity(gr.len());
    for &(a, b) in &gr {
        let ps = &raw.src[a..=b];
        let mut u = vec![0.0f32; ps.len()];
        for k in 1..ps.len() {
            u[k] = u[k - 1] + norm(sub(ps[k], ps[k - 1]));
        }
        let total = u[ps.len() - 1];
        if total > 0.0 {
            u.iter_mut().for_each(|v| *v /= total);
        } else {
            let m = (ps.len() - 1).max(1) as f32;
            u.iter_mut()
                .enumerate()
                .for_each(|(k, v)| *v = k as f32 / m);
        }
        c_src.push(fit_fixed(ps, &u));
        c_dst.push(fit_fixed(&raw.dst[a..=b], &u));
    }
    let curve: Vec<CubicBezier> = c_src
        .iter()
        .zip(&c_dst)
        .map(|(a, b)| CubicBezier {
            p: std::array::from_fn(|k| lerp(a.p[k], b.p[k], tau)),
        })
        .collect();
    // The guide's point pairs: the correspondences and flow samples to both sides.
    // The affine map fits the flow there; the TPS goes through the correspondences (the
    // matched control-point pairs) and the band's flow samples; both residuals are measured
    // against the flow samples.
    let tan = tangents(&raw.src);
    let mut gs = raw.src.clone();
    let mut gd: Vec<P> = raw.src.iter().map(|&p| flow.carry(p)).collect();
    let mut gc = raw.dst.clone();
    for i in (0..n).step_by(2) {
        let nrm = [-tan[i][1], tan[i][0]];
        for sgn in [1.0f32, -1.0] {
            let p = add(raw.src[i], scl(nrm, sgn * opts.band_px));
            let q = flow.carry(p);
            gs.push(p);
            gd.push(q);
            gc.push(q);
        }
    }
    let (a, c) = fit_affine(&gs, &gd);
    let affine_residual = rms(gs
        .iter()
        .zip(&gd)
        .map(|(&p, &q)| norm(sub(apply_affine(a, c, p), q))));
    let mut tps = None;
    let mut tps_residual = None;
    if affine_residual > opts.tps_residual_px && gs.len() >= 8 {
        let step = gs.len().div_ceil(opts.tps_max_points).max(1);
        // Control points: every step-th pair, the centre samples and the band alternating.
        let (cs, cd): (Vec<P>, Vec<P>) =
            (0..gs.len()).step_by(step).map(|i| (gs[i], gc[i])).unzip();
        if let Some(sp) = Tps::fit(&cs, &cd, opts.tps_smoothing as f64) {
            let r = rms(gs
                .iter()
                .zip(&gd)
                .map(|(&p, &q)| norm(sub(sp.eval(p).0, q))));
            tps_residual = Some(r);
            if r < affine_residual {
                tps = Some(sp);
            }
        }
    }
    let guide = if tps.is_some() {
        Guide::Tps
    } else {
        Guide::Affine
    };
    let matched = raw.from0.is_some() && raw.from1.is_some();
    let tau_dst = if matched { tau } else { 0.0 };
    let mut dir = Vec::with_capacity(n);
    let mut acc = [0.0f32; 2];
    // Widths measured on each keyframe, carried to t.
    let (mut ws, mut wd) = (Vec::with_capacity(n), Vec::with_capacity(n));
    #[allow(clippy::needless_range_loop)] // indexes five per-sample arrays in step
    for i in 0..n {
        let j = match &tps {
            Some(sp) => sp.eval(raw.src[i]).1,
            None => a,
        };
        let m_tau = [
            [1.0 - tau + tau * j[0][0], tau * j[0][1]],
            [tau * j[1][0], 1.0 - tau + tau * j[1][1]],
        ];
        let n0 = measured_normal(s_src, raw.src[i], tan[i]);
        let w0 = raw.src_width[i];
        let k0 = inv_t_apply(m_tau, n0);
        let l0 = norm(k0).max(1e-6);
        let mut a2 = [0.0f32; 2];
        acc2(&mut a2, scl(k0, 1.0 / l0), 1.0 - tau_dst);
        ws.push(w0 / l0);
        if matched {
            // The other keyframe's own measurement, carried from there to t: M_tau J^-1.
            let back = inv(j).map(|ji| mul(m_tau, ji)).unwrap_or(m_tau);
            let n1 = measured_normal(s_dst, raw.dst[i], raw.dst_tan[i]);
            let w1 = raw.dst_width[i];
            let k1 = inv_t_apply(back, n1);
            let l1 = norm(k1).max(1e-6);
            acc2(&mut a2, scl(k1, 1.0 / l1), tau);
            wd.push(w1 / l1);
        }
        let th = half_angle(a2);
        acc[0] += (2.0 * th).cos();
        acc[1] += (2.0 * th).sin();
        dir.push(th);
    }
    // Per-sample EDT ridges jump by pixels along an outline: T* per sample is the running
    // median over 9 samples, the stroke's T* the median, each blended between the keyframes.
    let (ms, md) = (running_median(&ws, 4), running_median(&wd, 4));
    let width: Vec<f32> = (0..n)
        .map(|i| (1.0 - tau_dst) * ms[i] + if matched { tau_dst * md[i] } else { 0.0 })
        .collect();
    let thickness = (1.0 - tau_dst) * median(&mut ws.clone())
        + if matched {
            tau_dst * median(&mut wd.clone())
        } else {
            0.0
        };
    let (rotation, scale) = polar(a);
    let stroke = InterpStroke {
        curve,
        curve0: if raw.source == 0 {
            c_src.clone()
        } else {
            c_dst.clone()
        },
        curve1: if raw.source == 0 { c_dst } else { c_src },
        thickness,
        direction: half_angle(acc),
        weight: raw.weight,
        score: raw.score,
        from0: raw.from0,
        from1: raw.from1,
        source: raw.source,
        affine: [[a[0][0], a[0][1], c[0]], [a[1][0], a[1][1], c[1]]],
        rotation,
        scale,
        affine_residual,
        tps_residual,
        guide,
    };
    Built {
        stroke,
        groups: gr,
        dir,
        width,
    }
}

fn check_inputs(
    i0: &StrokeFields,
    i1: &StrokeFields,
    f01: &FlowField,
    f10: &FlowField,
    t: f32,
    opts: &StrokeTargetOptions,
) -> Result<(usize, usize)> {
    opts.validate()?;
    if !(0.0..=1.0).contains(&t) {
        return Err(Error::bad_option(
            "stroke targets",
            format!("invalid t {t} (expected >= 0, <= 1)"),
        ));
    }
    let (w, h) = (i0.width, i0.height);
    let sizes = [
        ("stroke fields of I1", i1.width, i1.height),
        ("flow V01", f01.width(), f01.height()),
        ("flow V10", f10.width(), f10.height()),
        ("edges of I0", i0.edges.ncols(), i0.edges.nrows()),
        (
            "thickness of I0",
            i0.thickness.ncols(),
            i0.thickness.nrows(),
        ),
        (
            "thickness of I1",
            i1.thickness.ncols(),
            i1.thickness.nrows(),
        ),
        (
            "direction of I0",
            i0.direction.ncols(),
            i0.direction.nrows(),
        ),
        (
            "direction of I1",
            i1.direction.ncols(),
            i1.direction.nrows(),
        ),
        (
            "coherence of I0",
            i0.coherence.ncols(),
            i0.coherence.nrows(),
        ),
        (
            "coherence of I1",
            i1.coherence.ncols(),
            i1.coherence.nrows(),
        ),
    ];
    for (what, sw, sh) in sizes {
        if (sw, sh) != (w, h) {
            return Err(Error::mismatch(
                "stroke targets",
                format!("{what} is {sw}x{sh}, expected {w}x{h} like the stroke fields of I0"),
            ));
        }
    }
    if w.checked_mul(h).is_none_or(|n| n > opts.max_pixels) {
        return Err(Error::frame_size(
            "stroke targets",
            w,
            h,
            format!("is over the limit of {} pixels", opts.max_pixels),
        ));
    }
    Ok((w, h))
}

fn run(
    i0: &StrokeFields,
    i1: &StrokeFields,
    f01: &FlowField,
    f10: &FlowField,
    t: f32,
    opts: &StrokeTargetOptions,
    par: bool,
) -> Result<StrokeTargets> {
    let (w, h) = check_inputs(i0, i1, f01, f10, t, opts)?;
    let empty = || StrokeTargets {
        edges: Array2::zeros((h, w)),
        direction: [Array2::zeros((h, w)), Array2::zeros((h, w))],
        thickness: Array2::zeros((h, w)),
        weight: Array2::zeros((h, w)),
        strokes: Vec::new(),
    };
    if w == 0 || h == 0 {
        return Ok(empty());
    }
    let (fl01, fl10) = (Flow::new(f01), Flow::new(f10));
    let (s0, s1) = if par {
        rayon::join(|| side(i0, opts, par), || side(i1, opts, par))
    } else {
        (side(i0, opts, par), side(i1, opts, par))
    };
    let grid = Grid::new(&s1.chains, w, h, opts.match_radius.max(1.0));
    let matches = map_indexed(s0.chains.len(), par, |a| {
        match_chain(&s0.chains[a], &fl01, &s1.chains, &grid, opts)
    });
    // Raw strokes in a fixed order: matched (C0 order), unmatched C0 runs, unmatched C1 runs.
    let mut raws = Vec::new();
    let mut covered: Vec<Vec<bool>> = s1.chains.iter().map(|c| vec![false; c.pts.len()]).collect();
    for (a, ms) in matches.iter().enumerate() {
        for m in ms {
            let bc = &s1.chains[m.b];
            raws.push(Raw {
                src: s0.chains[a].pts[m.lo..=m.hi].to_vec(),
                dst: m.dst.clone(),
                src_width: s0.chains[a].width[m.lo..=m.hi].to_vec(),
                dst_width: m.dst_index.iter().map(|&j| bc.width[j]).collect(),
                dst_tan: m.dst_index.iter().map(|&j| bc.tan[j]).collect(),
                source: 0,
                from0: Some(a),
                from1: Some(m.b),
                weight: 0.5 + 0.5 * m.score,
                score: m.score,
            });
            covered[m.b][m.b_lo..=m.b_hi]
                .iter_mut()
                .for_each(|c| *c = true);
        }
    }
    let consistent = |p: P, there: &Flow, back: &Flow| -> Option<P> {
        let q = there.carry(p);
        let r = back.carry(q);
        (norm(sub(r, p)) <= opts.occlusion_px).then_some(q)
    };
    for (src_side, there, back, cov, source) in [
        (&s0, &fl01, &fl10, None, 0u8),
        (&s1, &fl10, &fl01, Some(&covered), 1u8),
    ] {
        for (ci, chain) in src_side.chains.iter().enumerate() {
            let in_match = |i: usize| match cov {
                None => matches[ci].iter().any(|m| (m.lo..=m.hi).contains(&i)),
                Some(c) => c[ci][i],
            };
            let carried: Vec<Option<P>> = chain
                .pts
                .iter()
                .map(|&p| consistent(p, there, back))
                .collect();
            for (lo, hi) in runs(chain.pts.len(), opts.min_samples, |i| {
                !in_match(i) && carried[i].is_some()
            }) {
                raws.push(Raw {
                    src: chain.pts[lo..=hi].to_vec(),
                    dst: carried[lo..=hi].iter().map(|q| q.expect("kept")).collect(),
                    src_width: chain.width[lo..=hi].to_vec(),
                    dst_width: Vec::new(),
                    dst_tan: Vec::new(),
                    source,
                    from0: (source == 0).then_some(ci),
                    from1: (source == 1).then_some(ci),
                    weight: opts.unmatched_weight,
                    score: 0.0,
                });
            }
        }
    }
    let built: Vec<Built> = if par {
        raws.into_par_iter()
            .map(|r| build(r, [&s0, &s1], [&fl01, &fl10], t, opts))
            .collect()
    } else {
        raws.into_iter()
            .map(|r| build(r, [&s0, &s1], [&fl01, &fl10], t, opts))
            .collect()
    };
    let mut out = empty();
    rasterize(&built, w, h, opts.line_radius, &mut out);
    out.strokes = built.into_iter().map(|b| b.stroke).collect();
    Ok(out)
}

/// Distance from `p` to the segment a-b.
fn seg_dist(p: P, a: P, b: P) -> f32 {
    let d = sub(b, a);
    let l2 = dot(d, d);
    let s = if l2 > 0.0 {
        (dot(sub(p, a), d) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    norm(sub(p, lerp(a, b, s)))
}

fn rasterize(built: &[Built], w: usize, h: usize, radius: f32, out: &mut StrokeTargets) {
    let reach = radius;
    for b in built {
        for (seg, &(g0, g1)) in b.stroke.curve.iter().zip(&b.groups) {
            let m = (seg.control_length().ceil() as usize).clamp(1, 1 << 14);
            let mut prev = seg.eval(0.0);
            for k in 1..=m {
                let u = k as f32 / m as f32;
                let cur = seg.eval(u);
                let idx = g0 + ((u - 0.5 / m as f32) * (g1 - g0) as f32).round() as usize;
                let idx = idx.min(g1);
                let (x0, x1) = (prev[0].min(cur[0]), prev[0].max(cur[0]));
                let (y0, y1) = (prev[1].min(cur[1]), prev[1].max(cur[1]));
                let xs = ((x0 - reach).ceil() as i64).max(0);
                let xe = ((x1 + reach).floor() as i64).min(w as i64 - 1);
                let ys = ((y0 - reach).ceil() as i64).max(0);
                let ye = ((y1 + reach).floor() as i64).min(h as i64 - 1);
                for y in ys..=ye {
                    for x in xs..=xe {
                        let d = seg_dist([x as f32, y as f32], prev, cur);
                        let e = 1.0 - d / radius;
                        let (xu, yu) = (x as usize, y as usize);
                        if e > 0.0 && e > out.edges[[yu, xu]] {
                            out.edges[[yu, xu]] = e;
                            let th = b.dir[idx];
                            out.direction[0][[yu, xu]] = (2.0 * th).cos();
                            out.direction[1][[yu, xu]] = (2.0 * th).sin();
                            out.thickness[[yu, xu]] = b.width[idx];
                            out.weight[[yu, xu]] = b.stroke.weight;
                        }
                    }
                }
                prev = cur;
            }
        }
    }
}
