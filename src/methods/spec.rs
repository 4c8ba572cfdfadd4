//! [`MethodSpec`]: what a caller asks for (the method's kind, its quality preset, the steps of
//! `composite` switched off, the model file of `learned`, the compute backend), checked before
//! any work, and [`MethodSpec::build`], the one place a [`Method`] is made from it.

use std::path::PathBuf;
use std::sync::Arc;

use crate::gpu::Backend;
use crate::method::{Method, Quality};
use crate::synth::Ablate;
use crate::{Error, Result};

/// The methods [`MethodSpec::build`] makes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum MethodKind {
    /// Stroke-preserving flow compositing with post-processing (the default).
    #[default]
    Composite,
    /// `composite` refined by the small learned network.
    Learned,
    /// The motion prior's own in-between (RIFE 4.2x IFNet pieces in tract).
    Prior,
    /// Plain flow blending: a baseline.
    Warp,
    /// Plain cross-fade: a baseline.
    Blend,
}

/// A method's name and one line of help.
#[derive(Clone, Copy, Debug)]
pub struct MethodInfo {
    /// Name used by `--method`.
    pub name: &'static str,
    /// One line for `--help`.
    pub help: &'static str,
    /// The kind this name builds.
    pub kind: MethodKind,
}

/// Every method, in `--help` order.
pub const METHODS: &[MethodInfo] = &[
    MethodInfo {
        name: "composite",
        help: "the default: stroke-preserving flow compositing with post-processing",
        kind: MethodKind::Composite,
    },
    MethodInfo {
        name: "learned",
        help: "composite refined by the small learned network (models/brushflow-refine-v1.onnx, --model)",
        kind: MethodKind::Learned,
    },
    MethodInfo {
        name: "prior",
        help: "the motion prior alone: RIFE 4.2x IFNet in tract (models/prior, built by training/prior/make_prior_onnx.sh)",
        kind: MethodKind::Prior,
    },
    MethodInfo {
        name: "warp",
        help: "plain flow blending (both keyframes warped to t, averaged): a baseline",
        kind: MethodKind::Warp,
    },
    MethodInfo {
        name: "blend",
        help: "plain cross-fade (1-t)*I0 + t*I1: a baseline for comparison, not the product",
        kind: MethodKind::Blend,
    },
];

impl MethodKind {
    /// The kind named `name` (one of [`METHODS`]).
    pub fn parse(name: &str) -> Result<MethodKind> {
        METHODS
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.kind)
            .ok_or_else(|| Error::UnknownName {
                what: "method",
                name: name.to_string(),
                expected: format!(
                    "one of: {}",
                    METHODS
                        .iter()
                        .map(|m| m.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })
    }

    /// The `--method` name.
    pub fn name(self) -> &'static str {
        METHODS
            .iter()
            .find(|m| m.kind == self)
            .map_or("composite", |m| m.name)
    }
}

/// What to build: the method, its settings and where it runs. `Default`: `composite` at
/// `balanced`, nothing ablated, on the CPU.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MethodSpec {
    /// Which method.
    pub kind: MethodKind,
    /// Quality preset (the cross-fade has none and ignores it).
    pub quality: Quality,
    /// Steps of `composite` switched off (`composite` only).
    pub ablate: Ablate,
    /// ONNX file of `learned` (`learned` only; None = the shipped model in `models_dir`).
    pub model: Option<PathBuf>,
    /// Folder of the shipped networks (None = the crate's `models/`).
    pub models_dir: Option<PathBuf>,
    /// Compute backend (`composite`, `warp` and `learned` have a GPU path).
    pub backend: Backend,
    /// No one-line notes on stderr (a GPU fallback, RGBA on the CPU path).
    pub quiet: bool,
}

impl MethodSpec {
    /// `kind` at `quality`, everything else default.
    pub fn new(kind: MethodKind, quality: Quality) -> MethodSpec {
        MethodSpec {
            kind,
            quality,
            ..MethodSpec::default()
        }
    }

    /// This spec on `backend`.
    pub fn on(self, backend: Backend) -> MethodSpec {
        MethodSpec { backend, ..self }
    }

    /// Checks that every setting applies to the method.
    pub fn validate(&self) -> Result<()> {
        let name = self.kind.name();
        if self.model.is_some() && self.kind != MethodKind::Learned {
            return Err(Error::NotApplicable {
                option: "--model",
                applies_to: "learned",
                method: name,
            });
        }
        if self.kind != MethodKind::Composite && self.ablate != Ablate::default() {
            return Err(Error::NotApplicable {
                option: "--ablate",
                applies_to: "composite",
                method: name,
            });
        }
        Ok(())
    }

    /// The method, validated; GPU devices and model files are opened here.
    pub fn build(&self) -> Result<Arc<dyn Method>> {
        self.validate()?;
        Ok(match self.kind {
            MethodKind::Composite => Arc::new(
                super::Composite::new(
                    super::CompositeOptions::preset(self.quality).with_ablate(self.ablate),
                )?
                .quiet(self.quiet)
                .with_backend(self.backend)?,
            ),
            MethodKind::Warp => Arc::new(
                super::Composite::warp(self.quality)?
                    .quiet(self.quiet)
                    .with_backend(self.backend)?,
            ),
            MethodKind::Learned => Arc::new(super::Learned::open(
                self.quality,
                Some(&self.model_path()),
                self.backend,
                self.quiet,
            )?),
            MethodKind::Prior => {
                Arc::new(super::PriorMethod::open(&self.prior_dir(), self.quality)?)
            }
            MethodKind::Blend => Arc::new(super::Blend),
        })
    }

    /// The folder of the motion prior's pieces `prior` loads (`<models>/prior`).
    pub fn prior_dir(&self) -> PathBuf {
        self.models_dir
            .clone()
            .unwrap_or_else(crate::model::default_models_dir)
            .join(crate::model::prior::PRIOR_DIR)
    }

    /// The ONNX file `learned` loads.
    pub fn model_path(&self) -> PathBuf {
        match &self.model {
            Some(p) => p.clone(),
            None => self
                .models_dir
                .clone()
                .unwrap_or_else(crate::model::default_models_dir)
                .join(crate::model::DEFAULT_MODEL_FILE),
        }
    }
}
