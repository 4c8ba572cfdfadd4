//! Options of the flow estimator and of the bidirectional masks, with the named quality presets
//! `fast` and `balanced` (the default) shared with `--quality` of `interp`. A third preset,
//! `best` (full-resolution search, weaker smoothness), was removed: on the dev set it scored
//! below `balanced` (docs/TUNING.md, "Why there is no `best`"); its parameters live on as
//! [`FlowOptions::dense`], the reference flow of `brushflow eval`'s flow-based metrics.

use crate::error::{Error, Result};

/// Named quality preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Quality {
    /// Work stops at quarter resolution (upsampled from there).
    Fast,
    /// Default: work stops at half resolution (upsampled from there).
    #[default]
    Balanced,
}

impl Quality {
    /// Parses `fast` or `balanced` (`best` is refused with the reason it went).
    pub fn from_name(name: &str) -> Result<Quality> {
        match name {
            "fast" => Ok(Quality::Fast),
            "balanced" => Ok(Quality::Balanced),
            "best" => Err(Error::UnknownName {
                what: "quality preset",
                name: "best".into(),
                expected: "fast or balanced (best was removed: it measured worse than balanced; \
                           see docs/TUNING.md)"
                    .into(),
            }),
            other => Err(Error::UnknownName {
                what: "quality preset",
                name: other.to_string(),
                expected: "fast or balanced".into(),
            }),
        }
    }
    /// The preset's name.
    pub fn name(self) -> &'static str {
        match self {
            Quality::Fast => "fast",
            Quality::Balanced => "balanced",
        }
    }
}

/// Parameters of the DIS-style estimator (Kroeger et al. 2016) and its variational refinement.
///
/// Intensities are BT.601 luma in [0, 1]; internally they are scaled to [0, 255] so that the
/// refinement weights (`alpha`, `delta`, `gamma`) and the densification weight
/// `1 / max(1, |I1(x + u) - I0(x)|)` have their usual meaning. Scale `s` of the pyramid is the
/// input downsampled by `2^s`.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowOptions {
    /// Side of the square patches of the inverse search (one of 4, 8, 12, 16).
    pub patch_size: usize,
    /// Distance between neighbouring patch origins (1..=patch_size).
    pub patch_stride: usize,
    /// Finest pyramid scale where patches are searched; the result is upsampled from there.
    pub finest_scale: usize,
    /// Coarsest scale; `None` picks it from the image size (coarsest side about 4 patches).
    pub coarsest_scale: Option<usize>,
    /// Gauss-Newton iterations of the inverse compositional search per patch and scale.
    pub gd_iterations: usize,
    /// Try the flow of the left/upper (then right/lower) neighbour patch as a start.
    pub spatial_propagation: bool,
    /// Fixed-point (outer) iterations of the variational refinement per scale (0 = off).
    pub var_iterations: usize,
    /// SOR sweeps per fixed-point iteration.
    pub sor_iterations: usize,
    /// SOR relaxation factor in (0, 2).
    pub sor_omega: f32,
    /// Smoothness weight of the refinement.
    pub alpha: f32,
    /// Brightness-constancy weight of the refinement.
    pub delta: f32,
    /// Gradient-constancy weight of the refinement.
    pub gamma: f32,
    /// Fixed-point iterations of an extra refinement at full resolution after upsampling
    /// from `finest_scale > 0` (0 = none).
    pub full_res_iterations: usize,
    /// Largest displacement (full-resolution pixels) the exhaustive search for badly fitting
    /// patches covers at its scale (`patch::wide_search`); 0 turns it off. Default 240: an
    /// object crossing a 640-pixel frame in three keyframes.
    pub wide_search: usize,
    /// Seed the patch search one scale finer than the wide search with sparse descriptor
    /// matches (`matches.rs`: steered BRIEF on Harris corners, mutual and ratio-tested) where
    /// at least `match_seeds_gate` of the patches stay badly explained; the matches reach as
    /// far as `wide_search` (0 turns both off). Finds layers moving farther than the pyramid
    /// sees.
    pub match_seeds: bool,
    /// Fraction of badly fitting patches at the seeded scale from which the seeds run, in
    /// [0, 1] (`balanced` 0.02, `fast` 0.1: pairs below it cost what they cost without).
    pub match_seeds_gate: f32,
    /// Which kernel forms run (default: the best this CPU has).
    pub cpu: crate::cpu::CpuLevel,
}

impl Default for FlowOptions {
    fn default() -> Self {
        FlowOptions::preset(Quality::Balanced)
    }
}

impl FlowOptions {
    /// The parameters of a named preset.
    ///
    /// | preset   | patch | stride | finest scale | GN iters | propagation | refinement (outer x SOR) | alpha, delta, gamma | full-res | match seeds |
    /// |----------|-------|--------|--------------|----------|-------------|--------------------------|---------------------|----------|-------------|
    /// | fast     | 8     | 4      | 2            | 2        | yes         | 5 x 4                    | 30, 5, 5            | 0        | >= 10% poor |
    /// | balanced | 8     | 3      | 1            | 2        | yes         | 4 x 5                    | 30, 5, 5            | 0        | >= 2% poor  |
    ///
    /// `fast` and `balanced` stop at quarter and half resolution like OpenCV's DIS FAST and
    /// MEDIUM and are brought to full resolution by one bilinear step. Few Gauss-Newton
    /// iterations suffice where each scale is initialized from the refined coarser one, and the
    /// variational refinement does most of the fine work; spatial propagation stays on for the
    /// flow at a moving layer's edge and the occlusion mask (`tests/api/flow_motion.rs`). The
    /// measurements behind the choice are in `docs/TUNING.md`.
    pub fn preset(q: Quality) -> FlowOptions {
        let base = FlowOptions {
            patch_size: 8,
            patch_stride: 3,
            finest_scale: 1,
            coarsest_scale: None,
            gd_iterations: 2,
            spatial_propagation: true,
            var_iterations: 4,
            sor_iterations: 5,
            sor_omega: 1.6,
            alpha: 30.0,
            delta: 5.0,
            gamma: 5.0,
            full_res_iterations: 0,
            wide_search: 240,
            match_seeds: true,
            match_seeds_gate: 0.02,
            cpu: crate::cpu::CpuLevel::detect(),
        };
        match q {
            Quality::Balanced => base,
            Quality::Fast => FlowOptions {
                patch_stride: 4,
                finest_scale: 2,
                var_iterations: 5,
                sor_iterations: 4,
                // Only where a tenth of the patches fit badly: on every pair they cost 3.2 ms of a
                // 10.5 ms bidirectional flow at 640x360, too much for the live preset
                // (docs/TUNING.md, "Sparse-match seeds").
                match_seeds_gate: 0.1,
                ..base
            },
        }
    }

    /// Dense full-resolution settings (stride 2, search down to scale 0, 25 Gauss-Newton
    /// iterations, refinement 5 x 5 with alpha 20, gamma 10, no match seeds): the reference flow of `brushflow
    /// eval`'s flow-based temporal metrics, and once the `best` preset (removed: its
    /// weaker smoothness speckles occlusions, and on the dev set the composite on it scored
    /// below `balanced`; docs/TUNING.md).
    pub fn dense() -> FlowOptions {
        FlowOptions {
            patch_stride: 2,
            var_iterations: 5,
            finest_scale: 0,
            gd_iterations: 25,
            alpha: 20.0,
            gamma: 10.0,
            // A reference for metrics stays as it was measured against (the seeds came later).
            match_seeds: false,
            ..FlowOptions::preset(Quality::Balanced)
        }
    }

    /// The preset named `fast` or `balanced`.
    pub fn from_name(name: &str) -> Result<FlowOptions> {
        Quality::from_name(name).map(FlowOptions::preset)
    }

    /// Checks every field; the message names the field and its allowed range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::bad_option("flow options", m));
        if ![4, 8, 12, 16].contains(&self.patch_size) {
            return bad(format!(
                "patch_size {} (expected 4, 8, 12 or 16)",
                self.patch_size
            ));
        }
        if self.patch_stride == 0 || self.patch_stride > self.patch_size {
            return bad(format!(
                "patch_stride {} (expected 1..={})",
                self.patch_stride, self.patch_size
            ));
        }
        if self.finest_scale > 10 {
            return bad(format!(
                "finest_scale {} (expected 0..=10)",
                self.finest_scale
            ));
        }
        if let Some(c) = self.coarsest_scale {
            if c < self.finest_scale || c > 12 {
                return bad(format!(
                    "coarsest_scale {c} (expected finest_scale {}..=12)",
                    self.finest_scale
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.match_seeds_gate) {
            return bad(format!(
                "match_seeds_gate {} (expected 0..=1)",
                self.match_seeds_gate
            ));
        }
        if self.wide_search > 4096 {
            return bad(format!(
                "wide_search {} (expected 0..=4096 pixels)",
                self.wide_search
            ));
        }
        if self.gd_iterations > 1000 {
            return bad(format!(
                "gd_iterations {} (expected 0..=1000)",
                self.gd_iterations
            ));
        }
        if self.var_iterations > 100 || self.full_res_iterations > 100 {
            return bad("var_iterations / full_res_iterations (expected 0..=100)".into());
        }
        if self.sor_iterations == 0 || self.sor_iterations > 100 {
            return bad(format!(
                "sor_iterations {} (expected 1..=100)",
                self.sor_iterations
            ));
        }
        if !(self.sor_omega > 0.0 && self.sor_omega < 2.0) {
            return bad(format!("sor_omega {} (expected in (0, 2))", self.sor_omega));
        }
        for (name, v) in [
            ("alpha", self.alpha),
            ("delta", self.delta),
            ("gamma", self.gamma),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} {v} (expected finite, >= 0)"));
            }
        }
        Ok(())
    }
}

/// Parameters of the masks computed by [`bidirectional`](super::bidirectional).
#[derive(Clone, Debug, PartialEq)]
pub struct MaskOptions {
    /// Forward-backward error (px) above which a pixel is occluded (the paper: 2 px).
    pub occlusion_threshold: f32,
    /// Scale (px) of the soft occlusion confidence `exp(-(e / occlusion_sigma)^2)`.
    pub occlusion_sigma: f32,
    /// `sigma_v` of `M_edge = exp(-|grad V| / sigma_v)` (|grad V| in px per px).
    pub sigma_v: f32,
    /// `tau` of eq. 21 (px/frame).
    pub tau: f32,
    /// `k` of eq. 21.
    pub k: f32,
    /// Which masks [`super::bidirectional_with`] computes (default: all).
    pub set: MaskSet,
    /// Which kernel forms run (default: the best this CPU has).
    pub cpu: crate::cpu::CpuLevel,
}

/// Which masks of [`super::FlowMasks`] a bidirectional run computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MaskSet {
    /// Every mask.
    #[default]
    All,
    /// Only `fb_error` and `edge` (what the `composite` synthesis reads); the other masks are
    /// left 0 x 0, and their work is not done.
    FbAndEdge,
}

impl Default for MaskOptions {
    fn default() -> Self {
        MaskOptions {
            occlusion_threshold: 2.0,
            occlusion_sigma: 2.0,
            sigma_v: 1.0,
            tau: 5.0,
            k: 2.0,
            set: MaskSet::All,
            cpu: crate::cpu::CpuLevel::detect(),
        }
    }
}

impl MaskOptions {
    /// Checks that every scale is finite and positive.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("occlusion_threshold", self.occlusion_threshold),
            ("occlusion_sigma", self.occlusion_sigma),
            ("sigma_v", self.sigma_v),
            ("k", self.k),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::bad_option(
                    "mask options",
                    format!("{name} {v} (expected finite, > 0)"),
                ));
            }
        }
        if !self.tau.is_finite() {
            return Err(Error::bad_option("mask options", "tau must be finite"));
        }
        Ok(())
    }
}
