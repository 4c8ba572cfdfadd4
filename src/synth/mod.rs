//! Stages [C]-[E]: the model-free, stroke-preserving synthesis of in-between frames.
//!
//! Takes the two keyframes I0, I1 ([`RgbF32`]), the bidirectional flows V01, V10
//! ([`FlowField`]), the pair's masks ([`PairMasks`]: forward-backward error behind M_occ,
//! motion-boundary confidence M_edge, paper II.C) and optionally the keyframes'
//! [`StrokeFields`]; gives I_t for any t in [0, 1]. Everything that does not depend on t lives
//! in a [`PairContext`], built once per pair; [`synthesize`] then costs two splats, two warps and
//! one composite per t.
//!
//! Steps (paper equations as inference-time counterparts):
//! 1. flow to t by forward splatting with a soft fb-error z-buffer, the cracks a stretching flow
//!    leaves closed from their window (`splat_fill`), holes filled from the other direction,
//!    then push-pull; in the presets at half size, brought back by one bilinear step
//!    (`splat_scale`, `coarse_splat`);
//! 2. bicubic (Keys, a = -0.5) backward warp of both keyframes;
//! 3. compositing that blends agreeing candidates by (1 - t, t) and confidence and selects where
//!    they disagree (soft a^p selection, weight map box-smoothed);
//! 4. stroke targets (opt-in, `best`): keyframe edges / Bezier contour points carried to t
//!    (eq. 12) and rasterized into E_target, biasing the selection towards the candidate whose
//!    edges land on it (the compositor's own simpler form, without C0 <-> C1 correspondence;
//!    the paper's targets, matched contours interpolated to t with the affine / TPS guide for D*
//!    and T*, are [`stroke_targets`], used by `interp --strokes` and meant for the network);
//! 5. motion heatmap M_high_motion (eq. 21, tau = 5 px, k = 2): strong motion with occlusion makes
//!    the selection hard (the visible source alone); a pair whose flow supports too little of
//!    I0 degrades smoothly to the plain keyframe blend;
//! 6. temporal rigidity (eq. 18-19): in static (M_static = 1 - |V|/max|V|), low-entropy
//!    (w_style = 1 - H/H_max) regions where the keyframes agree over a 5x5 neighbourhood, and
//!    where nothing moving passes x at t, the in-between takes the keyframe-consistent value
//!    (1 - t) I0(x) + t I1(x) instead of a resampled one; [`TemporalState`] carries the last emitted frame across
//!    in-betweens and pairs so such pixels hold their value exactly;
//! 8. scene cuts: little flow support and different colour histograms -> the nearer keyframe
//!    ([`PairContext::scene_cut`]).
//!
//! Not done: a thin-plate-spline regularization of the compositor's flow along strokes (the
//! TPS of [`stroke_targets`] guides D* and T* only) and the patch-based fill
//! of regions visible in neither keyframe (such pixels take the push-pull filled flow).
//!
//! Speed: the pair context keeps the keyframes in a padded 4-lane layout for the samplers and
//! the t-independent splat weights; per-call temporaries come from a recycled pool (`scratch`),
//! so a `synthesize` call allocates only its output. The hot kernels (flows at t, candidates,
//! output pass, splat scatter, anti-aliasing) have AVX2 + FMA forms, chosen by
//! [`SynthOptions::cpu`] and [`PostOptions::cpu`](crate::post::PostOptions::cpu); the plain forms
//! are their references (`tests/api/synth_fastpath.rs` compares both on dev triplets).
//! Post-processing (eq. 23-25) is [`crate::post`].
//!
//! Use, per pair and per t:
//! ```no_run
//! # use brushflow::{synth::*, post::*, flow::FlowField, frame::RgbF32};
//! # fn f(i0: RgbF32, i1: RgbF32, v01: FlowField, v10: FlowField) -> brushflow::Result<()> {
//! let opts = SynthOptions::balanced();
//! let mut popts = PostOptions::default();
//! opts.ablate.apply_to_post(&mut popts);
//! let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &opts)?;
//! let mut state = TemporalState::default(); // one per output stream
//! for t in [0.25, 0.5, 0.75] {
//!     let it = synthesize(&ctx, t, &opts)?;
//!     let mut out = postprocess(&it, &i0, &i1, t, &popts)?;
//!     state.apply(&ctx, &mut out);
//! }
//! # Ok(()) }
//! ```

pub mod alpha;
pub mod standin;

mod coarse_splat;
mod composite;
mod context_simd;
pub(crate) mod gpu_bridge;
mod splat;
pub mod stroke_targets;
mod targets;
mod warp;

pub use stroke_targets::{
    stroke_targets, stroke_targets_reference, Guide, InterpStroke, StrokeTargetOptions,
    StrokeTargets,
};
pub(crate) use warp::sample_rgb;
pub use warp::{warp, warp_reference};

use crate::error::{Error, Result};
use crate::flow::FlowField;
use crate::frame::RgbF32;
use crate::scratch;
use crate::strokes::StrokeFields;
use ndarray::{Array2, Array3};
use rayon::prelude::*;
use std::sync::Arc;

/// Backward-warp interpolation kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// 2x2 bilinear.
    Bilinear,
    /// 4x4 Keys cubic convolution (parameter [`SynthOptions::bicubic_a`]), clamped to [0, 1].
    Bicubic,
}

/// Steps that can be switched off (`--ablate LIST`); `true` means OFF.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Ablate {
    /// No stroke targets (E_target bias of the selection).
    pub stroke_targets: bool,
    /// No candidate selection: plain confidence-weighted (1 - t, t) blending.
    pub select: bool,
    /// No post anti-aliasing (eq. 23-24).
    pub aa: bool,
    /// No local histogram matching (eq. 25).
    pub histmatch: bool,
    /// No temporal rigidity (eq. 18-19).
    pub rigidity: bool,
}

impl Ablate {
    /// Parses a comma-separated list of `stroke-targets`, `select`, `aa`, `histmatch`,
    /// `rigidity` (empty = nothing ablated).
    pub fn parse(list: &str) -> Result<Self> {
        let mut a = Ablate::default();
        for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match item {
                "stroke-targets" => a.stroke_targets = true,
                "select" => a.select = true,
                "aa" => a.aa = true,
                "histmatch" => a.histmatch = true,
                "rigidity" => a.rigidity = true,
                other => {
                    return Err(Error::UnknownName {
                        what: "ablation",
                        name: other.to_string(),
                        expected: "stroke-targets, select, aa, histmatch or rigidity".into(),
                    })
                }
            }
        }
        Ok(a)
    }

    /// Switches off the post steps named here (`aa`, `histmatch`) in `post`.
    pub fn apply_to_post(&self, post: &mut crate::post::PostOptions) {
        post.aa &= !self.aa;
        post.histmatch &= !self.histmatch;
    }
}

/// Options of the synthesis. Plain fields; [`SynthOptions::validate`] checks them.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    /// Warp kernel.
    pub kernel: Kernel,
    /// Keys parameter of the bicubic kernel (-0.5 = Catmull-Rom), in [-1, 0].
    pub bicubic_a: f32,
    /// fb error (px) above which a pixel counts as occluded (paper: 2 px).
    pub occ_threshold_px: f32,
    /// Error scale (px) of the splat's soft z-buffer: a splat weighs 1 / (1 + (e / scale)^4)
    /// for fb error e.
    pub splat_depth_px: f32,
    /// Confidence left to a candidate whose source pixel is fb-inconsistent (occluded in the
    /// other keyframe: still a valid view of the scene at t, its flow is just less sure), in
    /// [0, 1].
    pub occluded_weight: f32,
    /// Weight of M_edge in a candidate's confidence, in [0, 1].
    pub edge_weight: f32,
    /// Disagreement (max channel difference, [0, 1] units) below which candidates are blended.
    pub agree_lo: f32,
    /// Disagreement at which the selection is fully hard.
    pub agree_hi: f32,
    /// Exponent p of the hard selection a_i^p / sum a_j^p (rounded to an integer, 1 ..= 16).
    pub select_power: f32,
    /// Gate the selection by the contrast of the candidates' supports c_hi - c_lo, both the
    /// disagreement-driven one and the strong-motion one of eq. 21: two equally supported
    /// candidates that disagree are blended, not selected (default on).
    pub select_gated: bool,
    /// Smooth the flows at t with a 3x3 coverage-weighted mean (closes splat cracks).
    pub flow_smooth: bool,
    /// Box radius (px) over which the selection weight is smoothed (0 = none).
    pub select_smooth: usize,
    /// Radius (px) of the window that closes a splat's stretch cracks (0 = none; see
    /// `splat::fill_gaps`; half of it, rounded up, at half size).
    pub splat_fill: usize,
    /// Splat the flows to t at 1 / 2^`splat_scale` size (0 = per pixel, 1 = half, 2 = quarter:
    /// means of the flows and splat weights over 2x2 or 4x4 cells, the flows at t brought back
    /// by one bilinear step; `coarse_splat`). Both presets use 1: better on the dev and
    /// large-motion sets than per pixel, and cheaper. Meant for flows with no detail finer than
    /// that scale; exact flows with one-pixel steps lose up to 2 pixels at each motion edge
    /// (the `composite` method caps it at its flow's finest searched scale). 2 scored better
    /// still with `fast` but leaves a ghost with exact flows (docs/TUNING.md, "Coarse splat").
    /// Read when the [`PairContext`] is built.
    pub splat_scale: usize,
    /// Flow failure: below this fraction of flow-supported pixels the pair degrades fully to
    /// the plain keyframe blend (1 - t) I0 + t I1 ...
    pub fail_supported_lo: f32,
    /// ... and above this one not at all (smooth in between).
    pub fail_supported_hi: f32,
    /// Motion heatmap threshold tau (px per pair, eq. 21).
    pub motion_tau: f32,
    /// Motion heatmap steepness k (eq. 21).
    pub motion_k: f32,
    /// Gain of the stroke-target bias on the selection's log-odds.
    pub target_gain: f32,
    /// Motion at t (px) at which temporal rigidity is fully released (eq. 18-19: the rigid
    /// value only holds where nothing passes x at t); must stay below the motion that the
    /// neighbourhood test of `rigid_agree` can see (about 2 x 2 px).
    pub rigid_motion_px: f32,
    /// Keyframe difference (max channel over the 5x5 neighbourhood, [0, 1] units) at which a
    /// pixel stops counting as static.
    pub rigid_agree: f32,
    /// Scene cut: fraction of flow-supported pixels below which the flow counts as failed.
    pub cut_supported_min: f32,
    /// Scene cut: colour-histogram distance (0..1) above which the pair counts as a cut.
    pub cut_hist_min: f32,
    /// Use stroke targets (E_target bias of the selection, eq. 12). Off in the presets: on the
    /// dev triplets it lowers PSNR and raises LPIPS (see the synth report).
    pub stroke_targets: bool,
    /// Switched-off steps (override the fields above).
    pub ablate: Ablate,
    /// Which kernel forms run (default: the best this CPU has).
    pub cpu: crate::cpu::CpuLevel,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self::balanced()
    }
}

impl SynthOptions {
    /// The default preset.
    pub fn balanced() -> Self {
        SynthOptions {
            kernel: Kernel::Bicubic,
            bicubic_a: -0.5,
            occ_threshold_px: 2.0,
            splat_depth_px: 0.5,
            occluded_weight: 0.1,
            edge_weight: 0.5,
            agree_lo: 0.04,
            agree_hi: 0.15,
            select_power: 4.0,
            select_smooth: 2,
            splat_fill: 2,
            splat_scale: 1,
            select_gated: true,
            flow_smooth: false,
            fail_supported_lo: 0.1,
            fail_supported_hi: 0.3,
            motion_tau: 5.0,
            motion_k: 2.0,
            target_gain: 1.0,
            rigid_motion_px: 4.0,
            rigid_agree: 4.0 / 255.0,
            cut_supported_min: 0.15,
            cut_hist_min: 0.5,
            stroke_targets: false,
            ablate: Ablate::default(),
            cpu: crate::cpu::CpuLevel::detect(),
        }
    }
    /// Cheapest preset: no selection smoothing. The warp stays bicubic as in `balanced`: a
    /// bilinear one cost 0.6 ms less per in-between at 640x360 (6.91 against 7.58 ms over 13
    /// dev pairs) but blurred texture, dev LPIPS 0.0911 against 0.0786 (the pans 0.041 against
    /// 0.017; docs/TUNING.md "The fast preset's warp").
    pub fn fast() -> Self {
        SynthOptions {
            select_smooth: 0,
            ..Self::balanced()
        }
    }
    /// Whether the stroke-target step runs with these options.
    pub fn uses_stroke_targets(&self) -> bool {
        self.stroke_targets && !self.ablate.stroke_targets && !self.ablate.select
    }
    /// `balanced` plus the stroke targets and the flow smoothing at t: the synthesis of the
    /// removed `best` preset (together on the dev triplets with stand-in flows: LPIPS -0.0003,
    /// PSNR -0.02 dB against `balanced`; see the synth report), for experiments and ablations.
    pub fn with_stroke_targets() -> Self {
        SynthOptions {
            stroke_targets: true,
            flow_smooth: true,
            ..Self::balanced()
        }
    }
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let chk = |ok: bool, what: &str| {
            if ok {
                Ok(())
            } else {
                Err(Error::bad_option("synthesis option", what))
            }
        };
        chk(
            (-1.0..=0.0).contains(&self.bicubic_a),
            "bicubic_a (expected -1 ..= 0)",
        )?;
        chk(
            self.occ_threshold_px > 0.0 && self.occ_threshold_px.is_finite(),
            "occ_threshold_px (expected > 0)",
        )?;
        chk(
            self.splat_depth_px > 0.0 && self.splat_depth_px.is_finite(),
            "splat_depth_px (expected > 0)",
        )?;
        chk(
            (0.0..=1.0).contains(&self.occluded_weight),
            "occluded_weight (expected 0 ..= 1)",
        )?;
        chk(
            (0.0..=1.0).contains(&self.edge_weight),
            "edge_weight (expected 0 ..= 1)",
        )?;
        chk(
            self.agree_lo >= 0.0 && self.agree_hi > self.agree_lo && self.agree_hi.is_finite(),
            "agree_lo / agree_hi (expected 0 <= lo < hi)",
        )?;
        chk(
            self.select_power >= 1.0 && self.select_power <= 16.0,
            "select_power (expected 1 ..= 16)",
        )?;
        chk(self.select_smooth <= 8, "select_smooth (expected 0 ..= 8)")?;
        chk(
            self.splat_fill <= splat::GAP_MAX_R,
            "splat_fill (expected 0 ..= 4)",
        )?;
        chk(self.splat_scale <= 2, "splat_scale (expected 0 ..= 2)")?;
        chk(
            (0.0..=1.0).contains(&self.fail_supported_lo)
                && self.fail_supported_hi >= self.fail_supported_lo
                && self.fail_supported_hi <= 1.0,
            "fail_supported_lo <= fail_supported_hi in 0 ..= 1",
        )?;
        chk(
            self.motion_tau >= 0.0 && self.motion_k > 0.0 && self.motion_tau.is_finite(),
            "motion_tau >= 0, motion_k > 0",
        )?;
        chk(
            self.target_gain >= 0.0 && self.target_gain <= 10.0,
            "target_gain (expected 0 ..= 10)",
        )?;
        chk(
            self.rigid_motion_px >= 0.0 && self.rigid_agree >= 0.0,
            "rigid_motion_px, rigid_agree (expected >= 0)",
        )?;
        chk(
            (0.0..=1.0).contains(&self.cut_supported_min)
                && (0.0..=1.0).contains(&self.cut_hist_min),
            "cut_supported_min, cut_hist_min (expected 0 ..= 1)",
        )
    }
}

/// The masks of one pair that the synthesis reads, each of shape (height, width).
///
/// Copied from the flow stage's `FlowPair` (or computed by [`standin::pair_masks`] from bare flows).
#[derive(Clone, Debug)]
pub struct PairMasks {
    /// Forward-backward error of I0's pixels, px: |V01(x) + V10(x + V01(x))|.
    pub fb_err0: Array2<f32>,
    /// Forward-backward error of I1's pixels, px.
    pub fb_err1: Array2<f32>,
    /// Motion-boundary confidence M_edge of V01 in [0, 1] (1 = smooth flow).
    pub m_edge0: Array2<f32>,
    /// Motion-boundary confidence M_edge of V10.
    pub m_edge1: Array2<f32>,
}

/// Everything about a pair (I0, I1) that does not depend on t.
pub struct PairContext {
    w: usize,
    h: usize,
    i0: Arc<RgbF32>,
    i1: Arc<RgbF32>,
    v01: FlowField,
    v10: FlowField,
    masks: PairMasks,
    /// Temporal-rigidity weight per pixel (eq. 18-19), 0 when rigidity is ablated.
    rigid: Vec<f32>,
    targets: Option<targets::PairTargets>,
    /// What the context needs of each keyframe alone (its sampling layout, luma, histogram):
    /// shared with the neighbouring pair in a stream.
    k0: Arc<KeyParts>,
    k1: Arc<KeyParts>,
    /// The t-independent splat weights of each keyframe's pixels (`splat::source_weights`), at
    /// the splat's size with [`SynthOptions::splat_scale`] (`coarse_splat::coarse_sources`).
    src0: Vec<[f32; 4]>,
    src1: Vec<[f32; 4]>,
    /// The keyframes' flows at the splat's size where it runs coarser than per pixel.
    coarse: Option<coarse_splat::CoarseFlows>,
    identical: bool,
    cut_stats: SceneCut,
    cut: Option<SceneCut>,
}

/// Why a pair was judged a scene cut.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneCut {
    /// Fraction of I0's pixels with a consistent, photometrically supported flow.
    pub supported: f32,
    /// Colour-histogram distance of I0 and I1 (0 = same, 1 = disjoint).
    pub hist_distance: f32,
}

/// What a [`PairContext`] needs of one keyframe alone: the keyframe in the samplers' padded
/// four-lane layout, its BT.601 luma (the same expression as [`crate::frame::luma`]) and its
/// 16-bin colour histograms (the scene-cut test). In a stream every keyframe belongs to two
/// pairs; computed once per keyframe (the composite method does it in its `analyse` stage) and
/// shared, they are not recomputed per pair. [`PairContext::from_owned`] computes them itself.
pub struct KeyParts {
    w: usize,
    h: usize,
    rgba: Vec<[f32; 4]>,
    luma: Arc<Array2<f32>>,
    hist: [[f32; HIST_BINS]; 3],
}

impl KeyParts {
    /// The parts of keyframe `img` (an RGB image, any layout), with the kernel forms of `cpu`.
    pub fn new(img: &RgbF32, cpu: crate::cpu::CpuLevel) -> Result<KeyParts> {
        let (h, w, c) = img.dim();
        if c != 3 || w == 0 || h == 0 {
            return Err(Error::mismatch(
                "synthesis",
                format!("keyframe is {w}x{h}x{c}, expected a non-empty RGB image"),
            ));
        }
        let std = img.as_standard_layout();
        let a = std.as_slice().expect("standard layout");
        let (rgba, (luma, hist)) = rayon::join(
            || warp::to_rgba(a),
            || {
                rayon::join(
                    || {
                        let mut l = vec![0f32; w * h];
                        l.par_chunks_mut(w)
                            .zip(a.par_chunks_exact(3 * w))
                            .for_each(|(o, row)| {
                                for (o, p) in o.iter_mut().zip(row.chunks_exact(3)) {
                                    *o = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
                                }
                            });
                        Array2::from_shape_vec((h, w), l).expect("h w pixels")
                    },
                    || histogram(a, cpu),
                )
            },
        );
        Ok(KeyParts {
            w,
            h,
            rgba,
            luma: Arc::new(luma),
            hist,
        })
    }

    /// The keyframe's BT.601 luma (bit for bit [`crate::frame::luma`] of it), shared.
    pub fn luma(&self) -> &Arc<Array2<f32>> {
        &self.luma
    }
}

impl Drop for KeyParts {
    /// The sampling layout goes back to the scratch pool for the next keyframe.
    fn drop(&mut self) {
        scratch::F4.give(std::mem::take(&mut self.rgba));
    }
}

/// `a` itself when it is in standard layout, else a standard-layout copy.
fn standard2(a: Array2<f32>) -> Array2<f32> {
    if a.is_standard_layout() {
        a
    } else {
        a.as_standard_layout().into_owned()
    }
}

/// `a` itself (shared) when it is in standard layout, else a standard-layout copy.
fn standard3(a: Arc<RgbF32>) -> Arc<RgbF32> {
    if a.is_standard_layout() {
        a
    } else {
        Arc::new(a.as_standard_layout().into_owned())
    }
}

/// Both keyframes non-empty RGB images of one size.
fn check_keyframes(i0: &RgbF32, i1: &RgbF32) -> Result<()> {
    let (h, w, c) = i0.dim();
    if c != 3 || w == 0 || h == 0 {
        return Err(Error::mismatch(
            "synthesis",
            format!("keyframe I0 is {w}x{h}x{c}, expected a non-empty RGB image"),
        ));
    }
    if i1.dim() != (h, w, 3) {
        let (h1, w1, c1) = i1.dim();
        return Err(Error::mismatch(
            "synthesis",
            format!("keyframe I1 is {w1}x{h1}x{c1}, expected {w}x{h}x3 like I0"),
        ));
    }
    Ok(())
}

fn check_flow(name: &str, f: &FlowField, w: usize, h: usize) -> Result<()> {
    if f.width() != w || f.height() != h {
        return Err(Error::mismatch(
            "synthesis",
            format!(
                "flow {name} is {}x{}, expected {w}x{h} like the keyframes",
                f.width(),
                f.height()
            ),
        ));
    }
    // Per chunk an OR over "all exponent bits set" (infinite or NaN): no early exit, so the
    // loop vectorizes.
    let non_finite = |c: &[f32]| {
        c.iter().fold(0u32, |m, v| {
            m | ((v.to_bits() & 0x7f80_0000) == 0x7f80_0000) as u32
        }) != 0
    };
    let finite = |a: &Array2<f32>| match a.as_slice() {
        Some(s) => !s.par_chunks(16384).any(non_finite),
        None => a.iter().all(|v| v.is_finite()),
    };
    // The common case (all finite) is checked in parallel; the position only on failure.
    let (fu, fv) = rayon::join(|| finite(&f.u), || finite(&f.v));
    if fu && fv {
        return Ok(());
    }
    if let Some(i) =
        f.u.iter()
            .zip(f.v.iter())
            .position(|(a, b)| !a.is_finite() || !b.is_finite())
    {
        return Err(Error::format(
            "synthesis",
            format!(
                "flow {name} has a non-finite value at x={}, y={}",
                i % w,
                i / w
            ),
        ));
    }
    Ok(())
}

impl PairContext {
    /// Builds the context with the stand-in masks computed from the flows.
    pub fn new(
        i0: &RgbF32,
        i1: &RgbF32,
        v01: &FlowField,
        v10: &FlowField,
        strokes: Option<(&StrokeFields, &StrokeFields)>,
        opts: &SynthOptions,
    ) -> Result<Self> {
        let (h, w, c) = i0.dim();
        if c != 3 || w == 0 || h == 0 {
            return Err(Error::mismatch(
                "synthesis",
                format!("keyframe I0 is {w}x{h}x{c}, expected a non-empty RGB image"),
            ));
        }
        check_flow("V01", v01, w, h)?;
        check_flow("V10", v10, w, h)?;
        let masks = standin::pair_masks(v01, v10)?;
        Self::with_masks(i0, i1, v01, v10, masks, strokes, opts)
    }

    /// Builds the context from explicit masks (those of `crate::flow`), copying the keyframes
    /// and flows; [`PairContext::from_owned`] takes them without a copy.
    pub fn with_masks(
        i0: &RgbF32,
        i1: &RgbF32,
        v01: &FlowField,
        v10: &FlowField,
        masks: PairMasks,
        strokes: Option<(&StrokeFields, &StrokeFields)>,
        opts: &SynthOptions,
    ) -> Result<Self> {
        Self::from_owned(
            Arc::new(i0.clone()),
            Arc::new(i1.clone()),
            v01.clone(),
            v10.clone(),
            masks,
            strokes,
            opts,
        )
    }

    /// Builds the context from shared keyframes and owned flows and masks (nothing is copied
    /// when they are in standard layout).
    pub fn from_owned(
        i0: Arc<RgbF32>,
        i1: Arc<RgbF32>,
        v01: FlowField,
        v10: FlowField,
        masks: PairMasks,
        strokes: Option<(&StrokeFields, &StrokeFields)>,
        opts: &SynthOptions,
    ) -> Result<Self> {
        opts.validate()?;
        // The keyframes named in the error before their parts are made.
        check_keyframes(&i0, &i1)?;
        let (k0, k1) = if Arc::ptr_eq(&i0, &i1) {
            let k = Arc::new(KeyParts::new(&i0, opts.cpu)?);
            (k.clone(), k)
        } else {
            let (k0, k1) = rayon::join(
                || KeyParts::new(&i0, opts.cpu),
                || KeyParts::new(&i1, opts.cpu),
            );
            (Arc::new(k0?), Arc::new(k1?))
        };
        Self::from_parts(i0, i1, k0, k1, v01, v10, masks, strokes, opts)
    }

    /// [`PairContext::from_owned`] with the keyframes' [`KeyParts`] computed before (the
    /// stream's path: each keyframe's once, shared by its two pairs). `k0` and `k1` must be
    /// the parts of `i0` and `i1`.
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        i0: Arc<RgbF32>,
        i1: Arc<RgbF32>,
        k0: Arc<KeyParts>,
        k1: Arc<KeyParts>,
        v01: FlowField,
        v10: FlowField,
        masks: PairMasks,
        strokes: Option<(&StrokeFields, &StrokeFields)>,
        opts: &SynthOptions,
    ) -> Result<Self> {
        opts.validate()?;
        check_keyframes(&i0, &i1)?;
        let (h, w, _) = i0.dim();
        for (name, k) in [("I0", &k0), ("I1", &k1)] {
            if (k.w, k.h) != (w, h) {
                return Err(Error::mismatch(
                    "synthesis",
                    format!(
                        "the parts of keyframe {name} are {}x{}, expected {w}x{h}",
                        k.w, k.h
                    ),
                ));
            }
        }
        check_flow("V01", &v01, w, h)?;
        check_flow("V10", &v10, w, h)?;
        for (name, m) in [
            ("fb_err0", &masks.fb_err0),
            ("fb_err1", &masks.fb_err1),
            ("m_edge0", &masks.m_edge0),
            ("m_edge1", &masks.m_edge1),
        ] {
            if m.dim() != (h, w) {
                return Err(Error::mismatch(
                    "synthesis",
                    format!(
                        "mask {name} is {}x{}, expected {w}x{h}",
                        m.ncols(),
                        m.nrows()
                    ),
                ));
            }
        }
        if let Some((s0, s1)) = strokes {
            for (name, s) in [("I0", s0), ("I1", s1)] {
                if (s.width, s.height) != (w, h) || s.edges.dim() != (h, w) {
                    return Err(Error::mismatch(
                        "synthesis",
                        format!(
                            "stroke fields of {name} are {}x{}, expected {w}x{h}",
                            s.width, s.height
                        ),
                    ));
                }
            }
        }
        let v01 = FlowField {
            u: standard2(v01.u),
            v: standard2(v01.v),
        };
        let v10 = FlowField {
            u: standard2(v10.u),
            v: standard2(v10.v),
        };
        let masks = PairMasks {
            fb_err0: standard2(masks.fb_err0),
            fb_err1: standard2(masks.fb_err1),
            m_edge0: standard2(masks.m_edge0),
            m_edge1: standard2(masks.m_edge1),
        };
        let (i0, i1) = (standard3(i0), standard3(i1));
        let (a0, a1) = (i0.as_slice().unwrap(), i1.as_slice().unwrap());
        let identical = Arc::ptr_eq(&i0, &i1) || a0 == a1;
        let cut_stats = cut_stats((&k0, &k1), w, h, &v01, &masks, opts);
        let cut = (cut_stats.supported < opts.cut_supported_min
            && cut_stats.hist_distance > opts.cut_hist_min)
            .then_some(cut_stats);
        let rigid = if opts.ablate.rigidity {
            Vec::new()
        } else {
            rigidity_weights(a0, a1, w, h, &v01, &v10, strokes, opts)
        };
        let (depth, thr) = (opts.splat_depth_px, opts.occ_threshold_px);
        let f = 1usize << opts.splat_scale;
        let (src0, src1, coarse) = if f > 1 && w >= 2 && h >= 2 {
            let sh = |fl: &FlowField, e: &Array2<f32>| {
                coarse_splat::coarse_sources(fl, e, (w, h), f, (depth, thr))
            };
            let ((u0, v0, src0), (u1, v1, src1)) =
                rayon::join(|| sh(&v01, &masks.fb_err0), || sh(&v10, &masks.fb_err1));
            let (w2, h2) = (coarse_splat::coarse(w, f), coarse_splat::coarse(h, f));
            let hf = coarse_splat::CoarseFlows {
                w2,
                h2,
                f,
                u0,
                v0,
                u1,
                v1,
            };
            (src0, src1, Some(hf))
        } else {
            let sw = |f: &FlowField, e: &Array2<f32>| {
                splat::source_weights(
                    f.u.as_slice().unwrap(),
                    f.v.as_slice().unwrap(),
                    e.as_slice().unwrap(),
                    depth,
                    thr,
                )
            };
            let (s0, s1) = rayon::join(|| sw(&v01, &masks.fb_err0), || sw(&v10, &masks.fb_err1));
            (s0, s1, None)
        };
        let targets = if !opts.uses_stroke_targets() {
            None
        } else {
            Some(targets::PairTargets::new(a0, a1, w, h, strokes))
        };
        Ok(PairContext {
            w,
            h,
            i0,
            i1,
            v01,
            v10,
            masks,
            rigid,
            targets,
            k0,
            k1,
            src0,
            src1,
            coarse,
            identical,
            cut_stats,
            cut,
        })
    }

    /// Width of the pair's frames.
    pub fn width(&self) -> usize {
        self.w
    }
    /// Height of the pair's frames.
    pub fn height(&self) -> usize {
        self.h
    }
    /// `Some` when the pair was judged a scene cut (in-betweens repeat the nearer keyframe).
    pub fn scene_cut(&self) -> Option<SceneCut> {
        self.cut
    }
    /// The scene-cut measures of the pair, cut or not.
    pub fn cut_stats(&self) -> SceneCut {
        self.cut_stats
    }
    /// The pair's masks.
    pub fn masks(&self) -> &PairMasks {
        &self.masks
    }
    /// The pair's flows V01, V10 (standard layout).
    pub fn flows(&self) -> (&FlowField, &FlowField) {
        (&self.v01, &self.v10)
    }
    fn keyframe(&self, first: bool) -> RgbF32 {
        let d = if first { &self.i0 } else { &self.i1 };
        d.as_ref().clone()
    }
    fn img0(&self) -> &[f32] {
        self.i0.as_slice().expect("standard layout")
    }
    fn img1(&self) -> &[f32] {
        self.i1.as_slice().expect("standard layout")
    }
}

impl Drop for PairContext {
    /// The per-pixel buffers go back to the scratch pool for the next pair.
    fn drop(&mut self) {
        for b in [
            std::mem::take(&mut self.src0),
            std::mem::take(&mut self.src1),
        ] {
            scratch::F4.give(b);
        }
        if let Some(hf) = self.coarse.take() {
            hf.recycle();
        }
    }
}

/// Colour histogram distance (mean over R, G, B of half the L1 distance of 16-bin histograms).
#[cfg(test)]
fn hist_distance(a: &[f32], b: &[f32], cpu: crate::cpu::CpuLevel) -> f32 {
    let (ha, hb) = rayon::join(|| histogram(a, cpu), || histogram(b, cpu));
    hist_distance_of(&ha, &hb, a.len() / 3)
}

/// [`hist_distance`] of the histograms `ha`, `hb` of two images of `n` pixels.
fn hist_distance_of(ha: &[[f32; HIST_BINS]; 3], hb: &[[f32; HIST_BINS]; 3], n: usize) -> f32 {
    let n = n.max(1) as f32;
    let mut d = 0.0;
    for c in 0..3 {
        for k in 0..HIST_BINS {
            d += (ha[c][k] - hb[c][k]).abs() / n;
        }
    }
    d / 6.0
}

/// Bins per channel of the scene-cut histograms.
const HIST_BINS: usize = 16;

/// The histogram bin of a sample: `((v.clamp(0, 1) * 16) as u32).min(15)` (`as u32` saturates
/// and maps NaN to 0 as `as usize` does).
#[inline(always)]
fn hist_bin(v: f32) -> u8 {
    ((v.clamp(0.0, 1.0) * HIST_BINS as f32) as u32).min(HIST_BINS as u32 - 1) as u8
}

/// The 16-bin histogram of each channel of interleaved RGB `img`, as float counts.
fn histogram(img: &[f32], cpu: crate::cpu::CpuLevel) -> [[f32; HIST_BINS]; 3] {
    // Integer counts in four interleaved copies (no chain of dependent increments of one bin
    // in flat areas), summed at the end: the same counts as adding 1.0 per pixel (exact in f32
    // below 2^24 pixels per bin). The bins of 256 pixels at a time first (AVX2 where the level
    // allows: `context_simd::hist_bins_avx2`, the same bins), then the increments.
    // Rows of chunks in parallel, their integer counts summed (exact in any order).
    let cnt = img
        .par_chunks(768 * 64)
        .map(|part| histogram_counts(part, cpu))
        .reduce(
            || [[[0u32; HIST_BINS]; 3]; 4],
            |mut a, b| {
                for (a, b) in a
                    .iter_mut()
                    .flatten()
                    .flatten()
                    .zip(b.iter().flatten().flatten())
                {
                    *a += b;
                }
                a
            },
        );
    let mut hst = [[0f32; HIST_BINS]; 3];
    for c in 0..3 {
        for b in 0..HIST_BINS {
            hst[c][b] = (cnt[0][c][b] + cnt[1][c][b] + cnt[2][c][b] + cnt[3][c][b]) as f32;
        }
    }
    hst
}

/// The integer counts of [`histogram`] over `img` (a multiple of 768 samples long, or the
/// image's last part), in four interleaved copies.
fn histogram_counts(img: &[f32], cpu: crate::cpu::CpuLevel) -> [[[u32; HIST_BINS]; 3]; 4] {
    let mut cnt = [[[0u32; HIST_BINS]; 3]; 4];
    let mut idx = [0u8; 768];
    for chunk in img.chunks(768) {
        let bins = &mut idx[..chunk.len()];
        #[cfg(target_arch = "x86_64")]
        if cpu.avx2() {
            // SAFETY: `avx2()` checked the CPU; `bins` is as long as `chunk`.
            unsafe { context_simd::hist_bins_avx2(chunk, bins) };
        } else {
            bins.iter_mut()
                .zip(chunk)
                .for_each(|(d, &v)| *d = hist_bin(v));
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = cpu;
            bins.iter_mut()
                .zip(chunk)
                .for_each(|(d, &v)| *d = hist_bin(v));
        }
        for (k, p) in bins.chunks_exact(3).enumerate() {
            let h = &mut cnt[k & 3];
            for c in 0..3 {
                h[c][p[c] as usize & (HIST_BINS - 1)] += 1;
            }
        }
    }
    cnt
}

/// The support count of row `y` from pixel `x0` on (even pixels only when `x0` is even): pixels
/// whose forward-backward error is below `occ` and whose luma `l0` differs by less than 0.1
/// from `l1` sampled at `(x + u, y + v)`. Row slices: `u, v, e0, l0` of row `y`.
fn supported_row(
    l1: &[f32],
    w: usize,
    h: usize,
    y: usize,
    x0: usize,
    (u, v, e0, l0): (&[f32], &[f32], &[f32], &[f32]),
    occ: f32,
) -> usize {
    let mut s = 0;
    for x in (x0..w).step_by(2) {
        let (sx, sy) = (x as f32 + u[x], y as f32 + v[x]);
        if e0[x] < occ && (standin::sample_clamped(l1, w, h, sx, sy) - l0[x]).abs() < 0.1 {
            s += 1;
        }
    }
    s
}

fn cut_stats(
    (k0, k1): (&KeyParts, &KeyParts),
    w: usize,
    h: usize,
    v01: &FlowField,
    masks: &PairMasks,
    opts: &SynthOptions,
) -> SceneCut {
    let (u, v) = (v01.u.as_slice().unwrap(), v01.v.as_slice().unwrap());
    let e0 = masks.fb_err0.as_slice().unwrap();
    let (l0, l1) = (
        k0.luma.as_slice().expect("standard layout"),
        k1.luma.as_slice().expect("standard layout"),
    );
    // Every other row and column suffices for a fraction.
    let (rows, cols) = (h.div_ceil(2), w.div_ceil(2));
    let occ = opts.occ_threshold_px;
    let supported: usize = (0..rows)
        .into_par_iter()
        .map(|yr| {
            let y = yr * 2;
            let r = y * w..y * w + w;
            let rows = (&u[r.clone()], &v[r.clone()], &e0[r.clone()], &l0[r]);
            #[cfg(target_arch = "x86_64")]
            if opts.cpu.avx2() && w * h < (1 << 31) {
                // SAFETY: `avx2()` checked the CPU; the rows hold w values, l1 w * h; the
                // flows are finite (`check_flow`).
                return unsafe { context_simd::supported_row_avx2(l1, w, h, y, rows, occ) };
            }
            supported_row(l1, w, h, y, 0, rows, occ)
        })
        .sum();
    let supported = supported as f32 / (rows * cols) as f32;
    SceneCut {
        supported,
        hist_distance: hist_distance_of(&k0.hist, &k1.hist, w * h),
    }
}

/// Radius of the neighbourhood over which the keyframes must agree for a pixel to be static.
const RIGID_RADIUS: usize = 2;

/// Max filter of radius `r` (square window, clipped at the borders), rows in parallel.
fn max_filter(d: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &d[y * w..y * w + w];
        let window = |x: usize| {
            src[x.saturating_sub(r)..=(x + r).min(w - 1)]
                .iter()
                .fold(0f32, |a, &b| a.max(b))
        };
        if w <= 2 * r + 1 {
            for (x, o) in row.iter_mut().enumerate() {
                *o = window(x);
            }
            return;
        }
        // Interior windows as shifted slices (the same fold order: from 0, left to right),
        // so the loop vectorizes; the r columns at each border clipped as above.
        let n = w - 2 * r;
        let out = &mut row[r..r + n];
        out.fill(0.0);
        for k in 0..=2 * r {
            for (o, &v) in out.iter_mut().zip(&src[k..k + n]) {
                *o = o.max(v);
            }
        }
        for x in (0..r).chain(w - r..w) {
            row[x] = window(x);
        }
    });
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
            for (o, &v) in row.iter_mut().zip(&tmp[yy * w..yy * w + w]) {
                *o = o.max(v);
            }
        }
    });
    out
}

/// One row of the rigidity inputs: `mag` the larger flow magnitude of the two directions
/// (`flows`: u, v of V01, then of V10), `diff` the largest absolute difference of the
/// interleaved RGB rows `i0`, `i1` over the channels (folded from 0).
#[inline(always)]
fn rigid_inputs_row(flows: [&[f32]; 4], i0: &[f32], i1: &[f32], mag: &mut [f32], diff: &mut [f32]) {
    let n = mag.len();
    let [u0, w0, u1, w1] = flows.map(|f| &f[..n]);
    let diff = &mut diff[..n];
    for x in 0..n {
        mag[x] = (u0[x] * u0[x] + w0[x] * w0[x])
            .max(u1[x] * u1[x] + w1[x] * w1[x])
            .sqrt();
    }
    for ((d, a), b) in diff
        .iter_mut()
        .zip(i0.chunks_exact(3))
        .zip(i1.chunks_exact(3))
    {
        *d = 0f32
            .max((a[0] - b[0]).abs())
            .max((a[1] - b[1]).abs())
            .max((a[2] - b[2]).abs());
    }
}

/// Temporal-rigidity weight r(x) = M_static(x) w_style(x) still(x) (inference form of eq. 19):
/// M_static = 1 - |V|/max|V| of the pair's flows at x (eq. 18), w_style = 1 - H/H_max (entropy of
/// the stroke fields; 1 without them), still = 1 - D/rigid_agree (clamped) with D the largest
/// keyframe difference over the 5x5 neighbourhood of x: the keyframe-consistent value is only
/// right where the keyframes agree around x, and the photometric test holds in flat and static
/// areas where the flow itself is noisy. The motion that passes x at t gates it further in
/// [`synthesize`] (`rigid_motion_px`), for content that moves further than the neighbourhood.
#[allow(clippy::too_many_arguments)]
fn rigidity_weights(
    i0: &[f32],
    i1: &[f32],
    w: usize,
    h: usize,
    v01: &FlowField,
    v10: &FlowField,
    strokes: Option<(&StrokeFields, &StrokeFields)>,
    opts: &SynthOptions,
) -> Vec<f32> {
    let (u0, w0) = (v01.u.as_slice().unwrap(), v01.v.as_slice().unwrap());
    let (u1, w1) = (v10.u.as_slice().unwrap(), v10.v.as_slice().unwrap());
    let (mut mag, mut diff) = (vec![0f32; w * h], vec![0f32; w * h]);
    mag.par_chunks_mut(w)
        .zip(diff.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (rm, rd))| {
            let (r, c) = (y * w..y * w + w, y * w * 3..(y + 1) * w * 3);
            let flows = [&u0[r.clone()], &w0[r.clone()], &u1[r.clone()], &w1[r]];
            let (a, b) = (&i0[c.clone()], &i1[c]);
            #[cfg(target_arch = "x86_64")]
            if opts.cpu.avx2() {
                // SAFETY: `avx2()` checked the CPU.
                return unsafe { context_simd::rigid_inputs_row_avx2(flows, a, b, rm, rd) };
            }
            rigid_inputs_row(flows, a, b, rm, rd);
        });
    // The largest magnitude, eight running maxima per row (max is exact in any order, and
    // the magnitudes are finite and >= 0): the same value as one fold from 0.
    let vmax = mag
        .par_chunks(w)
        .map(|r| {
            let mut m = [0f32; 8];
            let mut it = r.chunks_exact(8);
            for c in it.by_ref() {
                for k in 0..8 {
                    m[k] = m[k].max(c[k]);
                }
            }
            it.remainder().iter().chain(&m).fold(0f32, |a, &b| a.max(b))
        })
        .reduce(|| 0f32, f32::max)
        .max(1e-6);
    let diff = max_filter(&diff, w, h, RIGID_RADIUS);
    let style: Option<(Vec<f32>, Vec<f32>)> = strokes.map(|(s0, s1)| {
        let norm = |s: &StrokeFields| {
            let e = s.entropy.as_standard_layout();
            let hmax = e.iter().fold(0f32, |a, &b| a.max(b)).max(1e-6);
            e.iter().map(|&x| 1.0 - x / hmax).collect::<Vec<f32>>()
        };
        (norm(s0), norm(s1))
    });
    let agree = opts.rigid_agree.max(1e-6);
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let r = y * w..y * w + w;
        let (m, d) = (&mag[r.clone()], &diff[r.clone()]);
        let weight = |ms: f32, d: f32, ws: f32| {
            let still = (1.0 - d / agree).clamp(0.0, 1.0);
            (ms * still * ws).clamp(0.0, 1.0)
        };
        match &style {
            // Per row over slices (vectorizes); the same expression per pixel.
            None => {
                for ((o, &m), &d) in row.iter_mut().zip(m).zip(d) {
                    *o = weight(1.0 - m / vmax, d, 1.0);
                }
            }
            Some((a, b)) => {
                for (x, o) in row.iter_mut().enumerate() {
                    let ws = a[y * w + x].min(b[y * w + x]);
                    *o = weight(1.0 - m[x] / vmax, d[x], ws);
                }
            }
        }
    });
    out
}

/// Temporal rigidity at one pixel (eq. 18-19, inference form): with weight r >= 1/2 the
/// in-between takes the keyframe-consistent value (1 - t) I0(x) + t I1(x) exactly, the value
/// that minimizes the squared temporal change I0 -> I_t -> I1 where nothing moves (a static
/// pixel whose keyframes agree is bit-identical to them and cannot shimmer, and no flow noise
/// resamples it); below 1/2 it moves towards that value by 2 r. (The nearer keyframe's value,
/// tried first, put the whole keyframe difference into one step: on the dev sequences E_warp
/// 1.1521574e-2 against 1.1521464e-2 with the blend and 1.1521479e-2 without rigidity.)
#[inline]
fn rigid_value(out: &mut [f32], p0: &[f32], p1: &[f32], r: f32, t: f32) {
    let g = (2.0 * r).min(1.0);
    for c in 0..3 {
        let near = (1.0 - t) * p0[c] + t * p1[c];
        out[c] = if g >= 1.0 {
            near
        } else {
            (1.0 - g) * out[c] + g * near
        };
    }
}

/// The per-t inputs of the compositor: backward flows at t to each keyframe, both splats, the
/// motion magnitude and the optional stroke-target bias (shared by [`synthesize`] and the GPU
/// backend, which runs everything after this step on the device).
pub(crate) struct TimeInputs {
    pub ft0: Vec<[f32; 2]>,
    pub ft1: Vec<[f32; 2]>,
    pub s0: splat::Splat,
    pub s1: splat::Splat,
    pub vmag: Vec<f32>,
    pub bias: Option<Vec<f32>>,
}

/// Everything the output pass of one t needs, shared by [`synthesize`] and
/// [`alpha::synthesize_alpha`] so the colour and the alpha are composed from the same flows,
/// candidates and weights.
pub(crate) struct TimeCandidates<'a> {
    /// Flows at t, splats, motion magnitude, stroke-target bias.
    pub inputs: TimeInputs,
    /// The two warped candidates and the weight of W0.
    pub cand: composite::Candidates,
    /// Flow-failure weight of the pair (towards the plain blend).
    pub fail: f32,
    /// Temporal-rigidity weights (empty when rigidity is ablated).
    pub rigid: &'a [f32],
    /// 1 / `rigid_motion_px`: the motion at which rigidity is fully released.
    pub release: f32,
}

/// Steps 1-5 at one t up to the output pass: [`time_inputs`], both candidates with their
/// selection weight, the flow-failure weight and the rigidity weights.
pub(crate) fn time_candidates<'a>(
    ctx: &'a PairContext,
    t: f32,
    opts: &SynthOptions,
) -> TimeCandidates<'a> {
    let (w, h) = (ctx.w, ctx.h);
    let inputs = time_inputs(ctx, t, opts);
    let tf = composite::TimeFlows {
        ft0: &inputs.ft0,
        ft1: &inputs.ft1,
        s0: &inputs.s0,
        s1: &inputs.s1,
        medge0: ctx.masks.m_edge0.as_slice().unwrap(),
        medge1: ctx.masks.m_edge1.as_slice().unwrap(),
        vmag: &inputs.vmag,
        target_bias: inputs.bias.as_deref(),
    };
    let cand = composite::candidates(
        &ctx.k0.rgba,
        &ctx.k1.rgba,
        w,
        h,
        t,
        &tf,
        opts,
        !opts.ablate.select,
    );
    // Flow failure (too little of I0 supported by a consistent flow): degrade towards the plain
    // blend instead of compositing from wrong correspondences.
    let fail = fail_weight(ctx, opts);
    let rigid: &[f32] = if opts.ablate.rigidity {
        &[]
    } else {
        &ctx.rigid
    };
    TimeCandidates {
        inputs,
        cand,
        fail,
        rigid,
        release: 1.0 / opts.rigid_motion_px.max(1e-6),
    }
}

/// Steps 1 and 4 of the synthesis at one t (splats, flows at t, stroke-target bias).
pub(crate) fn time_inputs(ctx: &PairContext, t: f32, opts: &SynthOptions) -> TimeInputs {
    let (w, h) = (ctx.w, ctx.h);
    let ((mut ft0, mut ft1), (s0, s1), vmag) = match &ctx.coarse {
        Some(hf) => coarse_splat::flows_at_t_coarse(ctx, hf, t, opts),
        None => {
            fn uv(f: &FlowField) -> (&[f32], &[f32]) {
                (f.u.as_slice().unwrap(), f.v.as_slice().unwrap())
            }
            flows_at_t(
                (uv(&ctx.v01), &ctx.src0),
                (uv(&ctx.v10), &ctx.src1),
                (w, h),
                opts.splat_fill,
                t,
                opts,
            )
        }
    };
    if opts.flow_smooth {
        ft0 = splat::smooth3(&ft0, &s0, w, h);
        ft1 = splat::smooth3(&ft1, &s1, w, h);
    }
    let thr = opts.occ_threshold_px;
    let bias = ctx
        .targets
        .as_ref()
        .filter(|_| opts.uses_stroke_targets())
        .map(|tg| {
            tg.bias(
                [
                    (
                        ctx.v01.u.as_slice().unwrap(),
                        ctx.v01.v.as_slice().unwrap(),
                        ctx.masks.fb_err0.as_slice().unwrap(),
                    ),
                    (
                        ctx.v10.u.as_slice().unwrap(),
                        ctx.v10.v.as_slice().unwrap(),
                        ctx.masks.fb_err1.as_slice().unwrap(),
                    ),
                ],
                w,
                h,
                t,
                &ft0,
                &ft1,
                thr,
            )
        });
    TimeInputs {
        ft0,
        ft1,
        s0,
        s1,
        vmag,
        bias,
    }
}

/// Flows at t of one frame size (full, or half for `coarse_splat`): both splats (each keyframe's
/// flow `(u, v)` with its source weights), their cracks closed (window radius `fill`), the
/// backward flows at t to each keyframe with push-pull filled holes, both normalized splats
/// and the motion magnitude.
#[allow(clippy::type_complexity)]
pub(crate) fn flows_at_t(
    ((u0, v0), src0): ((&[f32], &[f32]), &[[f32; 4]]),
    ((u1, v1), src1): ((&[f32], &[f32]), &[[f32; 4]]),
    (w, h): (usize, usize),
    fill: usize,
    t: f32,
    opts: &SynthOptions,
) -> (
    (Vec<[f32; 2]>, Vec<[f32; 2]>),
    (splat::Splat, splat::Splat),
    Vec<f32>,
) {
    let n = w * h;
    // Each splat with its cracks closed (the second splat's scatter overlaps the first's fill).
    let splat = |u: &[f32], v: &[f32], src: &[[f32; 4]], s: f32| {
        let mut raw = splat::splat_raw(u, v, src, w, h, s, opts.cpu);
        splat::fill_gaps(&mut raw, w, h, fill);
        raw
    };
    let (raw0, raw1) = rayon::join(|| splat(u0, v0, src0, t), || splat(u1, v1, src1, 1.0 - t));
    // Backward flows at t to each keyframe: each from its own splat, else from the other's
    // (linear motion: F_t0 = t V10, F_t1 = (1 - t) V01 of the pixel passing x), else push-pull.
    // Every element of these four is written below (holes get zeros), so no zero fill. The
    // splats are normalized in the same pass (in place of their sums).
    let mut ft0 = scratch::F2.take_dirty(n);
    let mut ft1 = scratch::F2.take_dirty(n);
    let mut wt = scratch::F1.take_dirty(n);
    let mut vmag = scratch::F1.take_dirty(n);
    let (mut sp0, mut sp1) = (scratch::F4.take_dirty(n), scratch::F4.take_dirty(n));
    ft0.par_chunks_mut(w)
        .zip(ft1.par_chunks_mut(w))
        .zip(wt.par_chunks_mut(w))
        .zip(vmag.par_chunks_mut(w))
        .zip(sp0.par_chunks_mut(w).zip(sp1.par_chunks_mut(w)))
        .enumerate()
        .for_each(|(y, ((((ft0, ft1), wt), vmag), (sp0, sp1)))| {
            let out = splat::FlowsRow {
                ft0,
                ft1,
                wt,
                vmag,
                sp0,
                sp1,
            };
            splat::flows_at_t_row((&raw0, &raw1), t, y, out, opts.cpu);
        });
    for r in [raw0, raw1] {
        scratch::F4.give(r.acc);
        scratch::F1.give(r.cov);
    }
    let (s0, s1) = (splat::Splat { px: sp0 }, splat::Splat { px: sp1 });
    splat::push_pull_fill(&mut ft0, &wt, w, h);
    splat::push_pull_fill(&mut ft1, &wt, w, h);
    scratch::F1.give(wt);
    ((ft0, ft1), (s0, s1), vmag)
}

/// Flow-failure weight of the pair: 1 = the plain keyframe blend, 0 = the composite.
pub(crate) fn fail_weight(ctx: &PairContext, opts: &SynthOptions) -> f32 {
    let (lo, hi) = (opts.fail_supported_lo, opts.fail_supported_hi);
    let s = if hi > lo {
        ((ctx.cut_stats.supported - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        (ctx.cut_stats.supported >= hi) as u8 as f32
    };
    1.0 - s * s * (3.0 - 2.0 * s)
}

/// Synthesizes I_t from a pair's context; `t` in [0, 1].
pub fn synthesize(ctx: &PairContext, t: f32, opts: &SynthOptions) -> Result<RgbF32> {
    opts.validate()?;
    if !(0.0..=1.0).contains(&t) {
        return Err(Error::out_of_range("t", t, 0, 1));
    }
    if ctx.identical || t == 0.0 || (ctx.cut.is_some() && t <= 0.5) {
        return Ok(ctx.keyframe(true));
    }
    if t == 1.0 || ctx.cut.is_some() {
        return Ok(ctx.keyframe(false));
    }
    let (w, h) = (ctx.w, ctx.h);
    let n = w * h;
    let TimeCandidates {
        inputs:
            TimeInputs {
                ft0,
                ft1,
                s0,
                s1,
                vmag,
                ..
            },
        cand,
        fail,
        rigid,
        release,
    } = time_candidates(ctx, t, opts);
    let (i0, i1) = (ctx.img0(), ctx.img1());
    let inp = OutInputs {
        w,
        t,
        fail,
        release,
        wt: &cand.wt,
        w0: &cand.w0,
        w1: &cand.w1,
        i0,
        i1,
        rgba0: &ctx.k0.rgba,
        rgba1: &ctx.k1.rgba,
        rigid,
        vmag: &vmag,
    };
    // Output: the weighted candidates, then the flow-failure blend, then temporal rigidity
    // (released by the motion passing x at t; one fused pass).
    // Every element is written below, so the buffer is not zero-filled first.
    let mut out: Vec<f32> = Vec::with_capacity(n * 3);
    out.spare_capacity_mut()[..n * 3]
        .par_chunks_mut(w * 3)
        .enumerate()
        .for_each(|(y, ro)| {
            #[cfg(target_arch = "x86_64")]
            if opts.cpu.fma() {
                // SAFETY: `fma()` checked that the CPU supports AVX2 and FMA.
                unsafe { output_row_fma(&inp, y, ro) };
                return;
            }
            output_pixels(&inp, y, 0..w, ro)
        });
    // SAFETY: the rows above wrote all n * 3 elements.
    unsafe { out.set_len(n * 3) };
    for b in [s0.px, s1.px, cand.w0, cand.w1] {
        scratch::F4.give(b);
    }
    for b in [ft0, ft1] {
        scratch::F2.give(b);
    }
    for b in [vmag, cand.wt] {
        scratch::F1.give(b);
    }
    Ok(Array3::from_shape_vec((h, w, 3), out).expect("shape"))
}

/// The per-pixel inputs of the output pass of [`synthesize`] (frame-sized slices; `rigid`
/// empty when rigidity is ablated).
struct OutInputs<'a> {
    w: usize,
    t: f32,
    fail: f32,
    release: f32,
    wt: &'a [f32],
    w0: &'a [[f32; 4]],
    w1: &'a [[f32; 4]],
    i0: &'a [f32],
    i1: &'a [f32],
    /// The keyframes in the sampling layout (the same values as `i0`, `i1`).
    rgba0: &'a [[f32; 4]],
    rgba1: &'a [[f32; 4]],
    rigid: &'a [f32],
    vmag: &'a [f32],
}

/// Pixels `xs` of output row `y` (`ro`: the row's w * 3 values): the weighted candidates, the
/// flow-failure blend, temporal rigidity.
#[inline(always)]
fn output_pixels(
    o: &OutInputs<'_>,
    y: usize,
    xs: std::ops::Range<usize>,
    ro: &mut [std::mem::MaybeUninit<f32>],
) {
    let (w, t, fail) = (o.w, o.t, o.fail);
    let (i0, i1) = (o.i0, o.i1);
    for x in xs {
        let i = y * w + x;
        let k = i * 3;
        let wt0 = o.wt[i];
        let (q0, q1) = (&o.w0[i], &o.w1[i]);
        let mut v = [0f32; 3];
        for c in 0..3 {
            v[c] = wt0 * q0[c] + (1.0 - wt0) * q1[c];
        }
        if fail > 0.0 {
            for c in 0..3 {
                let b = (1.0 - t) * i0[k + c] + t * i1[k + c];
                v[c] = (1.0 - fail) * v[c] + fail * b;
            }
        }
        // (r > 0 first: r = 0 stays 0 below, so the test only saves the product.)
        if let Some(&r) = o.rigid.get(i).filter(|&&r| r > 0.0) {
            let r = r * (1.0 - o.vmag[i] * o.release).clamp(0.0, 1.0);
            if r > 0.0 {
                rigid_value(&mut v, &i0[k..k + 3], &i1[k..k + 3], r, t);
            }
        }
        for c in 0..3 {
            ro[x * 3 + c].write(v[c]);
        }
    }
}

/// [`output_pixels`] for a whole row with AVX2, eight pixels per register (the same
/// operations in the same order, masks for the branches, so bit-identical: unit test); the
/// last `w % 8` pixels take the scalar form.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn output_row_fma(o: &OutInputs<'_>, y: usize, ro: &mut [std::mem::MaybeUninit<f32>]) {
    use std::arch::x86_64::*;
    let (w, t, fail) = (o.w, o.t, o.fail);
    let full = w / 8 * 8;
    let one = _mm256_set1_ps(1.0);
    let zero = _mm256_setzero_ps();
    let (tv, ut) = (_mm256_set1_ps(t), _mm256_set1_ps(1.0 - t));
    let (fv, uf) = (_mm256_set1_ps(fail), _mm256_set1_ps(1.0 - fail));
    let rel = _mm256_set1_ps(o.release);
    let mut x = 0;
    while x < full {
        let i = y * w + x;
        // SAFETY: pixels i .. i + 8 of every frame-sized slice exist (x + 8 <= w); the stores
        // write floats x 3 .. x 3 + 24 of the row (the last pixel's three lanes alone).
        unsafe {
            let wt0 = _mm256_loadu_ps(o.wt[i..i + 8].as_ptr());
            let q0 = crate::simd::load_aos4(o.w0[i..i + 8].as_ptr());
            let q1 = crate::simd::load_aos4(o.w1[i..i + 8].as_ptr());
            let uw = _mm256_sub_ps(one, wt0);
            let mut v = [zero; 3];
            for c in 0..3 {
                v[c] = _mm256_add_ps(_mm256_mul_ps(wt0, q0[c]), _mm256_mul_ps(uw, q1[c]));
            }
            if fail > 0.0 {
                let p0 = crate::simd::load_aos4(o.rgba0[i..i + 8].as_ptr());
                let p1 = crate::simd::load_aos4(o.rgba1[i..i + 8].as_ptr());
                for c in 0..3 {
                    let b = _mm256_add_ps(_mm256_mul_ps(ut, p0[c]), _mm256_mul_ps(tv, p1[c]));
                    v[c] = _mm256_add_ps(_mm256_mul_ps(uf, v[c]), _mm256_mul_ps(fv, b));
                }
            }
            if !o.rigid.is_empty() {
                let r = _mm256_loadu_ps(o.rigid[i..i + 8].as_ptr());
                if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(r, zero)) != 0 {
                    let vm = _mm256_loadu_ps(o.vmag[i..i + 8].as_ptr());
                    let rl = _mm256_min_ps(
                        _mm256_max_ps(_mm256_sub_ps(one, _mm256_mul_ps(vm, rel)), zero),
                        one,
                    );
                    let r2 = _mm256_mul_ps(r, rl);
                    let apply = _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GT_OQ>(r, zero),
                        _mm256_cmp_ps::<_CMP_GT_OQ>(r2, zero),
                    );
                    if _mm256_movemask_ps(apply) != 0 {
                        let g = _mm256_min_ps(_mm256_mul_ps(_mm256_set1_ps(2.0), r2), one);
                        let hard = _mm256_cmp_ps::<_CMP_GE_OQ>(g, one);
                        // The keyframe-consistent value (1 - t) I0 + t I1 of `rigid_value`.
                        let p0 = crate::simd::load_aos4(o.rgba0[i..i + 8].as_ptr());
                        let p1 = crate::simd::load_aos4(o.rgba1[i..i + 8].as_ptr());
                        let mut nr = [zero; 3];
                        for c in 0..3 {
                            nr[c] =
                                _mm256_add_ps(_mm256_mul_ps(ut, p0[c]), _mm256_mul_ps(tv, p1[c]));
                        }
                        let ug = _mm256_sub_ps(one, g);
                        for c in 0..3 {
                            let soft =
                                _mm256_add_ps(_mm256_mul_ps(ug, v[c]), _mm256_mul_ps(g, nr[c]));
                            let rv = _mm256_blendv_ps(soft, nr[c], hard);
                            v[c] = _mm256_blendv_ps(v[c], rv, apply);
                        }
                    }
                }
            }
            let px = crate::simd::soa3_to_pixels(v);
            let dst = ro[x * 3..x * 3 + 24].as_mut_ptr() as *mut f32;
            for (j, p) in px.iter().enumerate().take(7) {
                // Four lanes: the fourth is overwritten by the next pixel's first.
                _mm_storeu_ps(dst.add(j * 3), *p);
            }
            let mut last = [0f32; 4];
            _mm_storeu_ps(last.as_mut_ptr(), px[7]);
            for (c, &v) in last[..3].iter().enumerate() {
                *dst.add(21 + c) = v;
            }
        }
        x += 8;
    }
    output_pixels(o, y, full..w, ro);
}

/// Stream state for temporal rigidity across in-betweens and consecutive pairs (eq. 18-19).
///
/// The caller keeps one per output stream and passes every emitted frame (keyframes included,
/// in display order) through [`TemporalState::apply`] with the context of the pair it belongs
/// to: where the pair's rigidity weight is above one half and the new value differs from the
/// previously emitted one by less than `hold` in every channel, the previous value is kept
/// exactly, so static low-entropy regions cannot shimmer by re-quantization. A new size resets
/// the state.
#[derive(Clone, Debug)]
pub struct TemporalState {
    /// The last emitted frame's buffer (kept across [`TemporalState::reset`], so a stream that
    /// restarts the state per pair does not allocate a frame per pair).
    prev: Option<RgbF32>,
    /// Whether `prev` holds the last emitted frame (false after a reset).
    live: bool,
    /// Largest change (in [0, 1] units) that a rigid pixel suppresses; default 1.5 / 255.
    pub hold: f32,
}

impl Default for TemporalState {
    fn default() -> Self {
        TemporalState {
            prev: None,
            live: false,
            hold: 1.5 / 255.0,
        }
    }
}

impl TemporalState {
    /// Applies the hold rule to `frame` (in place) and remembers it as the last emitted frame.
    pub fn apply(&mut self, ctx: &PairContext, frame: &mut RgbF32) {
        let (h, w, _) = frame.dim();
        if let Some(prev) = self.prev.as_ref().filter(|_| self.live) {
            if prev.dim() == frame.dim() && (w, h) == (ctx.w, ctx.h) && !ctx.rigid.is_empty() {
                let hold = self.hold;
                let apply = |f: &mut [f32], p: &[f32]| {
                    for ((fp, pp), &r) in
                        f.chunks_exact_mut(3).zip(p.chunks_exact(3)).zip(&ctx.rigid)
                    {
                        if r > 0.5 {
                            for (v, &q) in fp.iter_mut().zip(pp) {
                                if (*v - q).abs() < hold {
                                    *v = q;
                                }
                            }
                        }
                    }
                };
                match (frame.as_slice_mut(), prev.as_slice()) {
                    (Some(f), Some(p)) => apply(f, p),
                    _ => {
                        let p = prev.as_standard_layout().into_owned();
                        let mut f = frame.as_standard_layout().into_owned();
                        apply(f.as_slice_mut().unwrap(), p.as_slice().unwrap());
                        *frame = f;
                    }
                }
            }
        }
        self.remember(frame);
    }
    /// Forgets the last frame (e.g. after a seek or a scene cut).
    pub fn reset(&mut self) {
        self.live = false;
    }
    /// Forgets the last frame and remembers `frame` as emitted: what [`TemporalState::reset`]
    /// and then [`TemporalState::apply`] on a copy of `frame` do (with no last frame the hold
    /// rule changes nothing), without the copy.
    pub fn seed(&mut self, frame: &RgbF32) {
        self.remember(frame);
    }
    /// Keeps `frame` as the last emitted one, in the previous buffer where the size allows (no
    /// allocation per frame).
    fn remember(&mut self, frame: &RgbF32) {
        match &mut self.prev {
            Some(p) if p.dim() == frame.dim() => p.assign(frame),
            _ => self.prev = Some(frame.clone()),
        }
        self.live = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 output row is bit-identical to the portable pixels: with and without the
    /// flow-failure blend and rigidity, both halves of t, widths around the group of eight.
    #[test]
    fn output_row_fma_matches_portable_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::CpuLevel::detect().fma() {
            let f = |i: usize, m: usize| ((i * 7919 + m * 104729) % 1000) as f32 / 1000.0;
            for w in [3usize, 8, 13, 37] {
                let h = 2;
                let n = w * h;
                let px = |m: usize| -> Vec<[f32; 4]> {
                    (0..n)
                        .map(|i| [f(i, m), f(i, m + 1), f(i, m + 2), 0.0])
                        .collect()
                };
                let (w0, w1, rgba0, rgba1) = (px(1), px(4), px(7), px(10));
                let flat = |p: &[[f32; 4]]| {
                    p.iter()
                        .flat_map(|q| [q[0], q[1], q[2]])
                        .collect::<Vec<_>>()
                };
                let (i0, i1) = (flat(&rgba0), flat(&rgba1));
                let wt: Vec<f32> = (0..n).map(|i| f(i, 13)).collect();
                // Zero, small and large rigidity weights; motion from none to past the release.
                let rig: Vec<f32> = (0..n).map(|i| [0.0, 0.2, 0.9, f(i, 14)][i % 4]).collect();
                let vmag: Vec<f32> = (0..n).map(|i| 6.0 * f(i, 15)).collect();
                for (t, fail, with_rigid) in [(0.3, 0.0, true), (0.7, 0.4, true), (0.5, 0.0, false)]
                {
                    let inp = OutInputs {
                        w,
                        t,
                        fail,
                        release: 0.25,
                        wt: &wt,
                        w0: &w0,
                        w1: &w1,
                        i0: &i0,
                        i1: &i1,
                        rgba0: &rgba0,
                        rgba1: &rgba1,
                        rigid: if with_rigid { &rig } else { &[] },
                        vmag: &vmag,
                    };
                    for y in 0..h {
                        let mut a = vec![std::mem::MaybeUninit::new(9f32); w * 3];
                        let mut b = a.clone();
                        output_pixels(&inp, y, 0..w, &mut a);
                        // SAFETY: AVX2 and FMA checked above.
                        unsafe { output_row_fma(&inp, y, &mut b) };
                        // SAFETY: both rows were initialized with 9.0 and then overwritten.
                        let bits = |v: &[std::mem::MaybeUninit<f32>]| {
                            v.iter()
                                .map(|x| unsafe { x.assume_init() }.to_bits())
                                .collect::<Vec<_>>()
                        };
                        assert_eq!(bits(&a), bits(&b), "w={w} t={t} fail={fail} y={y}");
                    }
                }
            }
        }
    }

    /// Pseudo-random values in [lo, hi) (a fixed LCG: the tests are reproducible).
    fn noise(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
            })
            .collect()
    }

    /// The histogram distance counts in integers, with the bins from the AVX2 kernel where the
    /// CPU has it: the same value as adding 1.0 per pixel with the plain bin expression, also
    /// for NaN, infinite, negative and above-1 samples and lengths that are not whole vectors.
    #[test]
    fn hist_distance_matches_float_counting() {
        // More than one parallel part of 768 x 64 samples, the last one partial.
        let (w, h) = (211, 97);
        let img = |m: u64| -> Vec<f32> {
            let mut v = noise(w * h * 3, m, -0.08, 1.1);
            for (k, x) in v.iter_mut().enumerate().filter(|(k, _)| k % 97 == 0) {
                *x = [
                    f32::NAN,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                    -0.0,
                    1.0,
                    0.9375,
                ][k % 6];
            }
            v
        };
        let (a, b) = (img(1), img(2));
        let hist = |img: &[f32]| {
            let mut hst = [[0f32; 16]; 3];
            for p in img.chunks_exact(3) {
                for c in 0..3 {
                    hst[c][((p[c].clamp(0.0, 1.0) * 16.0) as usize).min(15)] += 1.0;
                }
            }
            hst
        };
        let (ha, hb) = (hist(&a), hist(&b));
        let n = (a.len() / 3) as f32;
        let mut d = 0.0;
        for c in 0..3 {
            for k in 0..16 {
                d += (ha[c][k] - hb[c][k]).abs() / n;
            }
        }
        for cpu in [
            crate::cpu::CpuLevel::Reference,
            crate::cpu::CpuLevel::detect(),
        ] {
            assert_eq!(hist_distance(&a, &b, cpu).to_bits(), (d / 6.0f32).to_bits());
            assert_eq!(hist_distance(&a, &a, cpu), 0.0);
            assert_eq!(histogram(&a, cpu), ha, "{cpu:?}");
        }
    }

    /// The flows' finiteness check finds one infinite or NaN value anywhere (past the first
    /// parallel chunk too) and says where; finite flows (large and negative values, -0.0,
    /// subnormals) pass.
    #[test]
    fn check_flow_finds_non_finite_values() {
        let (w, h) = (300, 200);
        let mut f = FlowField::zeros(w, h);
        f.u[[0, 1]] = -0.0;
        f.u[[5, 6]] = f32::MAX;
        f.v[[7, 8]] = -f32::MAX;
        f.v[[9, 9]] = f32::MIN_POSITIVE / 4.0;
        check_flow("V01", &f, w, h).unwrap();
        for (x, y) in [(0, 0), (299, 199), (123, 150)] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for comp in 0..2 {
                    let mut g = f.clone();
                    if comp == 0 {
                        g.u[[y, x]] = bad;
                    } else {
                        g.v[[y, x]] = bad;
                    }
                    let e = check_flow("V01", &g, w, h).unwrap_err().to_string();
                    assert!(e.contains(&format!("x={x}, y={y}")), "{e}");
                }
            }
        }
    }

    /// A context built from keyframe parts computed before (the stream's path) is the context
    /// `from_owned` builds: the parts' luma is `frame::luma` bit for bit, and both contexts
    /// give the same scene-cut measures and the same in-between, bit for bit.
    #[test]
    fn context_from_parts_equals_from_owned() {
        let (w, h) = (67, 41);
        let img = |s: u64| {
            Arc::new(Array3::from_shape_vec((h, w, 3), noise(w * h * 3, s, 0.0, 1.0)).unwrap())
        };
        let (i0, i1) = (img(3), img(4));
        let flow = |s: u64| FlowField {
            u: Array2::from_shape_vec((h, w), noise(w * h, s, -4.0, 4.0)).unwrap(),
            v: Array2::from_shape_vec((h, w), noise(w * h, s + 1, -4.0, 4.0)).unwrap(),
        };
        let (v01, v10) = (flow(5), flow(7));
        let masks = standin::pair_masks(&v01, &v10).unwrap();
        for opts in [SynthOptions::balanced(), SynthOptions::fast()] {
            let (k0, k1) = (
                Arc::new(KeyParts::new(&i0, opts.cpu).unwrap()),
                Arc::new(KeyParts::new(&i1, opts.cpu).unwrap()),
            );
            assert_eq!(**k0.luma(), crate::frame::luma(&i0));
            let a = PairContext::from_owned(
                i0.clone(),
                i1.clone(),
                v01.clone(),
                v10.clone(),
                masks.clone(),
                None,
                &opts,
            )
            .unwrap();
            let b = PairContext::from_parts(
                i0.clone(),
                i1.clone(),
                k0.clone(),
                k1.clone(),
                v01.clone(),
                v10.clone(),
                masks.clone(),
                None,
                &opts,
            )
            .unwrap();
            assert_eq!(a.cut_stats(), b.cut_stats());
            let (oa, ob) = (
                synthesize(&a, 0.4, &opts).unwrap(),
                synthesize(&b, 0.4, &opts).unwrap(),
            );
            assert!(oa
                .iter()
                .zip(ob.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits()));
            // A keyframe of another size is named as such (before any parts are made).
            let other = Arc::new(Array3::<f32>::zeros((h, w + 1, 3)));
            let e = PairContext::from_owned(
                i0.clone(),
                other,
                v01.clone(),
                v10.clone(),
                masks.clone(),
                None,
                &opts,
            )
            .err()
            .expect("refused")
            .to_string();
            assert!(e.contains("keyframe I1 is"), "{e}");
            // Parts of another size are refused.
            let small =
                Arc::new(KeyParts::new(&Arc::new(Array3::zeros((5, 5, 3))), opts.cpu).unwrap());
            assert!(PairContext::from_parts(
                i0.clone(),
                i1.clone(),
                small,
                k1,
                v01.clone(),
                v10.clone(),
                masks.clone(),
                None,
                &opts,
            )
            .is_err());
        }
    }

    /// The AVX2 support count equals the portable one on every row of random flows (some
    /// leaving the frame, so the clamps act), masks and luma, at widths around one 16-pixel
    /// step.
    #[test]
    fn supported_row_avx2_matches_portable() {
        let cpu = crate::cpu::CpuLevel::detect();
        if !cpu.avx2() {
            eprintln!("skipped: this CPU has no AVX2");
            return;
        }
        for (w, h) in [(16, 3), (17, 5), (47, 9), (64, 4), (5, 2)] {
            let u = noise(w * h, 3, -20.0, 20.0);
            let v = noise(w * h, 4, -6.0, 6.0);
            let e0 = noise(w * h, 5, 0.0, 4.0);
            let l0 = noise(w * h, 6, 0.0, 1.0);
            // l1 close to l0 in places, so both outcomes of the 0.1 test occur.
            let l1: Vec<f32> = noise(w * h, 7, -0.15, 0.15)
                .iter()
                .zip(&l0)
                .map(|(a, b)| a + b)
                .collect();
            let (mut hits, mut total) = (0, 0);
            for y in 0..h {
                let r = y * w..y * w + w;
                let rows = (&u[r.clone()], &v[r.clone()], &e0[r.clone()], &l0[r]);
                let plain = supported_row(&l1, w, h, y, 0, rows, 2.0);
                #[cfg(target_arch = "x86_64")]
                // SAFETY: AVX2 checked above; rows of w values, l1 of w * h.
                let fast = unsafe { context_simd::supported_row_avx2(&l1, w, h, y, rows, 2.0) };
                #[cfg(not(target_arch = "x86_64"))]
                let fast = plain;
                assert_eq!(fast, plain, "{w}x{h} row {y}");
                hits += plain;
                total += w.div_ceil(2);
            }
            assert!(hits > 0 && hits < total, "{w}x{h}: {hits} of {total}");
        }
    }

    /// The rigidity weights (row kernels at both levels, eight-lane maximum, per-row output
    /// pass) equal the plain per-pixel formula bit for bit, with and without stroke fields.
    #[test]
    fn rigidity_weights_match_plain_formula() {
        let (w, h) = (29, 11);
        let flow = |s: u64| FlowField {
            u: Array2::from_shape_vec((h, w), noise(w * h, s, -3.0, 3.0)).unwrap(),
            v: Array2::from_shape_vec((h, w), noise(w * h, s + 1, -3.0, 3.0)).unwrap(),
        };
        let (v01, v10) = (flow(11), flow(13));
        let i0 = noise(w * h * 3, 15, 0.0, 1.0);
        let mut i1 = i0.clone();
        // A few changed samples: the 5x5 maximum then covers part of the frame.
        for (k, x) in i1.iter_mut().enumerate().filter(|(k, _)| k % 151 == 0) {
            *x += 0.004 * (k % 5) as f32;
        }
        let fields = |s: u64| {
            let z = || Array2::<f32>::zeros((h, w));
            StrokeFields {
                width: w,
                height: h,
                edges: Array2::zeros((h, w)),
                contours: Vec::new(),
                direction: z(),
                coherence: z(),
                thickness: z(),
                variance: z(),
                entropy: Array2::from_shape_vec((h, w), noise(w * h, s, 0.0, 3.0)).unwrap(),
                alpha: z(),
                density: z(),
            }
        };
        let (f0, f1) = (fields(17), fields(19));
        let plain = |strokes: Option<(&StrokeFields, &StrokeFields)>, agree: f32| {
            let (u0, w0) = (v01.u.as_slice().unwrap(), v01.v.as_slice().unwrap());
            let (u1, w1) = (v10.u.as_slice().unwrap(), v10.v.as_slice().unwrap());
            let mag: Vec<f32> = (0..w * h)
                .map(|i| {
                    (u0[i] * u0[i] + w0[i] * w0[i])
                        .max(u1[i] * u1[i] + w1[i] * w1[i])
                        .sqrt()
                })
                .collect();
            let diff: Vec<f32> = (0..w * h)
                .map(|i| {
                    (0..3)
                        .map(|c| (i0[i * 3 + c] - i1[i * 3 + c]).abs())
                        .fold(0f32, f32::max)
                })
                .collect();
            let vmax = mag.iter().fold(0f32, |a, &b| a.max(b)).max(1e-6);
            let diff = max_filter(&diff, w, h, RIGID_RADIUS);
            let norm = |s: &StrokeFields| {
                let hmax = s.entropy.iter().fold(0f32, |a, &b| a.max(b)).max(1e-6);
                s.entropy
                    .iter()
                    .map(|&x| 1.0 - x / hmax)
                    .collect::<Vec<f32>>()
            };
            let style = strokes.map(|(a, b)| (norm(a), norm(b)));
            (0..w * h)
                .map(|i| {
                    let ms = 1.0 - mag[i] / vmax;
                    let still = (1.0 - diff[i] / agree).clamp(0.0, 1.0);
                    let ws = style.as_ref().map_or(1.0, |(a, b)| a[i].min(b[i]));
                    (ms * still * ws).clamp(0.0, 1.0)
                })
                .collect::<Vec<f32>>()
        };
        for cpu in [
            crate::cpu::CpuLevel::Reference,
            crate::cpu::CpuLevel::detect(),
        ] {
            let opts = SynthOptions {
                cpu,
                ..SynthOptions::balanced()
            };
            let agree = opts.rigid_agree.max(1e-6);
            for strokes in [None, Some((&f0, &f1))] {
                let got = rigidity_weights(&i0, &i1, w, h, &v01, &v10, strokes, &opts);
                let want = plain(strokes, agree);
                assert!(want.iter().any(|&r| r > 0.0 && r < 1.0), "a weak test");
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&got),
                    bits(&want),
                    "{cpu:?}, strokes {}",
                    strokes.is_some()
                );
            }
        }
    }

    #[test]
    fn max_filter_matches_brute_force() {
        // Widths below, at and above one window (2 r + 1), and negative values (the windows
        // fold from 0).
        for (w, h, r) in [
            (13, 7, 2),
            (1, 1, 2),
            (4, 9, 3),
            (30, 2, 1),
            (5, 3, 2),
            (6, 4, 2),
            (7, 5, 3),
            (41, 3, 2),
        ] {
            let d: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 89) as f32 / 89.0 - 0.2)
                .collect();
            let fast = max_filter(&d, w, h, r);
            for y in 0..h {
                for x in 0..w {
                    let mut m = 0f32;
                    for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                        for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                            m = m.max(d[yy * w + xx]);
                        }
                    }
                    assert_eq!(fast[y * w + x], m, "{w}x{h} r={r} at ({x}, {y})");
                }
            }
        }
    }
}
