//! Evaluation: quality metrics of predicted frames against ground truth, temporal metrics of
//! reconstructed sequences, and the `brushflow eval` driver.
//!
//! Takes 8-bit RGB frames (`image::RgbImage`: what a file holds, so any program's output is
//! scored on the same bytes), ground-truth or estimated flow fields, and optional stroke masks;
//! gives per-frame [`FrameScores`], per-sequence [`temporal::TemporalScores`], and the per-item /
//! per-category / overall tables of [`eval`].
//!
//! Per-frame metrics (the definitions of ../shared/peers/baseline/dev.json -> `scorer`, so that
//! brushflow and ../shared/peers/score.py agree to 1e-4, LPIPS to 1e-3):
//! - [`pixel`]: PSNR (RGB 8-bit, whole frame, capped at 100 dB, `identical` flag) and the Sobel
//!   sharpness ratio;
//! - [`ssim`]: SSIM (the paper's eq. 29) exactly as scikit-image computes it (`ssim` = mean of
//!   R, G, B; `ssim_y` = BT.601 luma);
//! - [`nets`]: LPIPS-alex v0.1 and the VGG-16 Gram style distance (eqs. 9, 15, 16) run by tract;
//! - [`motion`]: AEE and angular error (eqs. 26-27), backward warping, occlusion masks.
//!
//! [`temporal`] defines E_warp, tLP, TCM, SSIM-temporal and LPIPS-T exactly in its docs.

pub mod eval;
pub mod motion;
pub mod nets;
pub mod pixel;
pub mod ssim;
pub mod strokes;
pub mod temporal;

pub use eval::{run_eval, EvalHooks, EvalOptions, EvalReport, FlowFn, MaskFn, PredictFn};
pub use nets::{LpipsAlex, NetOptions, VggStyle};
pub use pixel::{psnr_rgb8, sharpness_ratio, Psnr, PSNR_CAP};
pub use ssim::{ssim_rgb8, ssim_y8};
pub use strokes::{stroke_fidelity, StrokeFidelity};
pub use temporal::{temporal_scores, PairFlow, TemporalScores};

use crate::error::Result;
use serde::Serialize;

/// Which per-frame metrics a [`Scorer`] computes and where its networks come from.
#[derive(Clone, Debug)]
pub struct ScorerOptions {
    /// Compute LPIPS-alex (needs `lpips_alex.onnx`).
    pub lpips: bool,
    /// Compute the VGG-16 style distance (needs `vgg16_gram.onnx`).
    pub style: bool,
    /// Model folder and threads.
    pub nets: NetOptions,
}

impl Default for ScorerOptions {
    fn default() -> Self {
        ScorerOptions {
            lpips: true,
            style: true,
            nets: NetOptions::default(),
        }
    }
}

impl ScorerOptions {
    /// Only the pixel metrics (PSNR, SSIM, sharpness): no network is loaded.
    pub fn pixel_only() -> Self {
        ScorerOptions {
            lpips: false,
            style: false,
            ..Default::default()
        }
    }
}

/// The per-frame metrics of one prediction against its truth.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameScores {
    /// PSNR in dB (capped at 100).
    pub psnr: f64,
    /// True when prediction and truth are byte-identical.
    pub identical: bool,
    /// SSIM, mean of the R, G, B channels.
    pub ssim: f64,
    /// SSIM of BT.601 luma.
    pub ssim_y: f64,
    /// LPIPS-alex distance (lower = closer); `None` when not computed.
    pub lpips: Option<f64>,
    /// Sobel energy ratio pred / truth; `None` when the truth is flat.
    pub sharpness: Option<f64>,
    /// VGG-16 Gram style distance at longer side 256 px; `None` when not computed.
    pub style: Option<f64>,
    /// Stroke fidelity: boundary precision, recall and F against the truth
    /// ([`strokes::stroke_fidelity`]).
    pub strokes: StrokeFidelity,
}

/// A truth frame with what every prediction against it reuses (gradient energy, LPIPS taps,
/// Gram matrices).
pub struct Truth {
    /// The frame.
    pub image: image::RgbImage,
    grad: f64,
    taps: Option<nets::LpipsTaps>,
    grams: Option<nets::StyleGrams>,
}

/// Per-frame scorer: holds the loaded networks (built once, shared across frames).
pub struct Scorer {
    lpips: Option<LpipsAlex>,
    style: Option<VggStyle>,
}

impl Scorer {
    /// Loads the networks `opts` asks for.
    pub fn new(opts: &ScorerOptions) -> Result<Self> {
        Ok(Scorer {
            lpips: opts
                .lpips
                .then(|| LpipsAlex::load(&opts.nets))
                .transpose()?,
            style: opts.style.then(|| VggStyle::load(&opts.nets)).transpose()?,
        })
    }

    /// The LPIPS network, when loaded.
    pub fn lpips(&self) -> Option<&LpipsAlex> {
        self.lpips.as_ref()
    }

    /// Prepares a truth frame (computes its cached parts).
    pub fn truth(&self, image: image::RgbImage) -> Result<Truth> {
        let grad = pixel::grad_energy_rgb8(&image);
        let taps = self.lpips.as_ref().map(|l| l.taps(&image)).transpose()?;
        let grams = self.style.as_ref().map(|s| s.grams(&image)).transpose()?;
        Ok(Truth {
            image,
            grad,
            taps,
            grams,
        })
    }

    /// Scores `pred` against a prepared truth.
    pub fn score(&self, truth: &Truth, pred: &image::RgbImage) -> Result<FrameScores> {
        let p = psnr_rgb8(&truth.image, pred)?;
        let ssim = ssim_rgb8(&truth.image, pred)?;
        let ssim_y = ssim_y8(&truth.image, pred)?;
        let sharpness = (truth.grad > 0.0).then(|| pixel::grad_energy_rgb8(pred) / truth.grad);
        let lpips = match (&self.lpips, &truth.taps) {
            (Some(l), Some(t)) => Some(nets::lpips_from_taps(t, &l.taps(pred)?)?),
            _ => None,
        };
        let style = match (&self.style, &truth.grams) {
            (Some(s), Some(g)) => Some(nets::style_distance(g, &s.grams(pred)?)),
            _ => None,
        };
        let strokes = stroke_fidelity(&truth.image, pred)?;
        Ok(FrameScores {
            psnr: p.db,
            identical: p.identical,
            ssim,
            ssim_y,
            lpips,
            sharpness,
            style,
            strokes,
        })
    }

    /// Scores `pred` against `truth` in one call.
    pub fn score_pair(
        &self,
        truth: &image::RgbImage,
        pred: &image::RgbImage,
    ) -> Result<FrameScores> {
        self.score(&self.truth(truth.clone())?, pred)
    }
}
