//! The learned generator (paper II.D, eq. 12-22): a small stroke-aware refinement network run by
//! tract-onnx on top of the model-free composite.
//!
//! Takes what the pipeline already has at time t — the pair's flows and masks, the keyframes and
//! the composite C (stages A-E of `composite`) — and gives the refined in-between: the network
//! ([`RefineNet`], an ONNX file of the interface in [`features`]) sees the half-resolution input
//! tensor of [`features::assemble`] and returns per-pixel selection weights between C and the
//! two warped keyframes plus a bounded residual; [`features::compose`] upsamples them edge-aware
//! and mixes the full-resolution candidates. Post-processing (eq. 23-25) is `composite`'s.
//! The losses the network was trained with (L_rec, L_geo, L_style, L_temp, L_remap, eq. 13-22)
//! live in `training/` (Python); `brushflow dataset` ([`crate::dataset`]) writes the tensors it
//! reads from this same code. The method that runs it is [`crate::methods::Learned`].
//!
//! One tract plan is built per padded network size on first use and cached; tract runs on a
//! multithreaded executor.
//!
//! [`prior`] is the motion prior (RIFE 4.2x IFNet as six tract pieces, the glue between them in
//! Rust): flows at t, a fusion mask and its in-between, for the `prior` method and as the
//! generator's input.

pub mod features;
pub mod prior;
pub mod unet;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use tract_onnx::prelude::*;

use crate::frame::RgbF32;
use crate::{Error, Result};

pub use features::{Inputs, IN_CHANNELS, OUT_CHANNELS};

/// File name of the shipped model in the models folder.
pub const DEFAULT_MODEL_FILE: &str = "brushflow-refine-v1.onnx";

/// The shipped model in the default models folder ([`default_models_dir`]).
pub fn default_model_path() -> PathBuf {
    default_models_dir().join(DEFAULT_MODEL_FILE)
}

/// The folder of the shipped networks: `models/` beside the executable's crate root when it
/// exists (`target/<profile>/brushflow` -> `<crate>/models`), else the crate's own `models/` at
/// build time. (The binary reads `$BRUSHFLOW_MODELS` and passes it on instead when it is set.)
pub fn default_models_dir() -> PathBuf {
    if let Ok(exe) = std::env::current_exe() {
        for anc in exe.ancestors().skip(1).take(4) {
            let m = anc.join("models");
            if m.join(LPIPS_ALEX_FILE).is_file() {
                return m;
            }
        }
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
}

/// File name of the LPIPS-alex network in the models folder (its presence marks the folder).
pub const LPIPS_ALEX_FILE: &str = "lpips_alex.onnx";

/// Whether the network refines the composite at `t` of the pair whose synthesis context is
/// `ctx`: not where the composite is final (identical keyframes, a scene cut, t at 0 or 1).
pub fn refines(ctx: &crate::synth::PairContext, i0: &RgbF32, i1: &RgbF32, t: f64) -> bool {
    !(t <= 0.0 || t >= 1.0 || ctx.scene_cut().is_some() || i0 == i1)
}

/// The shapes a network file must have: one input `x` of (1, `inputs`, H, W), H and W multiples
/// of `pad`, and one output of (1, `outputs`, H, W).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NetInterface {
    /// Input channels.
    pub inputs: usize,
    /// Output channels.
    pub outputs: usize,
    /// H and W of the input are multiples of this.
    pub pad: usize,
    /// The script that writes such files (for error messages).
    pub made_by: &'static str,
}

/// The refinement network v1 ([`features`]).
pub const REFINE_V1: NetInterface = NetInterface {
    inputs: IN_CHANNELS,
    outputs: OUT_CHANNELS,
    pad: features::PAD_MULTIPLE,
    made_by: "training/export.py",
};

/// The generator v2, the U-Net on the motion prior ([`unet`]).
pub const UNET_V2: NetInterface = NetInterface {
    inputs: unet::UNET_IN,
    outputs: unet::UNET_OUT,
    pad: unet::UNET_PAD,
    made_by: "training/export_unet.py",
};

/// The generator v3: the U-Net of v2 with the stroke targets as five more input channels
/// ([`unet::UNET_IN_V3`], [`unet::stroke_inputs`]).
pub const UNET_V3: NetInterface = NetInterface {
    inputs: unet::UNET_IN_V3,
    outputs: unet::UNET_OUT,
    pad: unet::UNET_PAD,
    made_by: "training/export_unet.py",
};

impl NetInterface {
    /// Whether this is one of the U-Net generators ([`UNET_V2`], [`UNET_V3`]), which run on
    /// the motion prior.
    pub fn is_unet(&self) -> bool {
        *self == UNET_V2 || *self == UNET_V3
    }

    fn describe(&self) -> String {
        format!(
            "expected one input `x` of shape 1x{}xHxW (H, W multiples of {}) and one output of \
             shape 1x{}xHxW ({})",
            self.inputs, self.pad, self.outputs, self.made_by
        )
    }
}

fn model_err(path: &Path, iface: &NetInterface, what: &str, e: impl std::fmt::Display) -> Error {
    Error::model(path, format!("{what}: {e}; {}", iface.describe()))
}

type Runnable = Arc<TypedRunnableModel>;

/// A per-pixel network (the refinement network v1 or the U-Net v2): a parsed ONNX model of a
/// known [`NetInterface`] with one optimized plan per input size.
pub struct RefineNet {
    path: PathBuf,
    iface: NetInterface,
    model: InferenceModel,
    plans: Mutex<HashMap<(usize, usize), Runnable>>,
    executor: tract_linalg::multithread::Executor,
}

fn executor() -> tract_linalg::multithread::Executor {
    static POOL: OnceLock<tract_linalg::multithread::Executor> = OnceLock::new();
    POOL.get_or_init(|| {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        tract_linalg::multithread::Executor::multithread_with_name(n, "refine-tract")
    })
    .clone()
}

impl RefineNet {
    /// Loads and checks a model: a missing, unparsable or incompatible file (wrong number of
    /// inputs/outputs, wrong channel counts) is an error naming the file and the expected shapes.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_as(path, REFINE_V1)
    }

    /// Loads a network of any known interface, told apart by the input's channel count in the
    /// file ([`REFINE_V1`]: 17, [`UNET_V2`]: 24, [`UNET_V3`]: 29).
    pub fn load_any(path: &Path) -> Result<Self> {
        let channels = path
            .is_file()
            .then(|| tract_onnx::onnx().model_for_path(path).ok())
            .flatten()
            .and_then(|m| {
                let f = m.input_fact(0).ok()?;
                let c = tract_onnx::tract_hir::infer::Factoid::concretize(f.shape.dims().nth(1)?)?
                    .to_i64()
                    .ok()?;
                Some(c as usize)
            });
        match channels {
            Some(c) if c == UNET_V2.inputs => Self::load_as(path, UNET_V2),
            Some(c) if c == UNET_V3.inputs => Self::load_as(path, UNET_V3),
            _ => Self::load_as(path, REFINE_V1),
        }
    }

    /// [`RefineNet::load`] for a network of another interface (e.g. [`UNET_V2`]).
    pub fn load_as(path: &Path, iface: NetInterface) -> Result<Self> {
        if !path.is_file() {
            return Err(Error::model(
                path,
                format!("model not found; {}", iface.describe()),
            ));
        }
        let model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| model_err(path, &iface, "cannot parse the ONNX model", e))?;
        let (ni, no) = (model.inputs.len(), model.outputs.len());
        if ni != 1 || no != 1 {
            return Err(Error::model(
                path,
                format!(
                    "the model has {ni} inputs and {no} outputs; {}",
                    iface.describe()
                ),
            ));
        }
        let net = RefineNet {
            path: path.to_path_buf(),
            iface,
            model,
            plans: Mutex::new(HashMap::new()),
            executor: executor(),
        };
        // A probe at the smallest size checks the channel counts now rather than per frame.
        let probe = ndarray::Array4::<f32>::zeros((1, iface.inputs, iface.pad, iface.pad));
        net.run(probe)?;
        Ok(net)
    }

    /// The interface the network was loaded as.
    pub fn interface(&self) -> NetInterface {
        self.iface
    }

    /// The file this network was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn plan(&self, h: usize, w: usize) -> Result<Runnable> {
        if let Some(p) = self.plans.lock().unwrap().get(&(h, w)) {
            return Ok(p.clone());
        }
        let plan = self
            .model
            .clone()
            .with_input_fact(0, f32::fact([1, self.iface.inputs, h, w]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| {
                model_err(
                    &self.path,
                    &self.iface,
                    &format!("cannot plan for {w}x{h}"),
                    e,
                )
            })?;
        self.plans.lock().unwrap().insert((h, w), plan.clone());
        Ok(plan)
    }

    /// Runs the network on a (1, inputs, Hp, Wp) input; the output is checked to be
    /// (1, outputs, Hp, Wp).
    pub fn run(&self, x: ndarray::Array4<f32>) -> Result<ndarray::ArrayD<f32>> {
        let (_, c, h, w) = x.dim();
        let iface = self.iface;
        if c != iface.inputs {
            return Err(Error::mismatch(
                "learned",
                format!("input has {c} channels, expected {}", iface.inputs),
            ));
        }
        let plan = self.plan(h, w)?;
        let outs =
            tract_linalg::multithread::multithread_tract_scope(self.executor.clone(), || {
                plan.run(tvec!(Tensor::from(x).into()))
            })
            .map_err(|e| {
                model_err(
                    &self.path,
                    &iface,
                    &format!("inference failed at {w}x{h}"),
                    e,
                )
            })?;
        let y = outs[0]
            .to_plain_array_view::<f32>()
            .map_err(|e| model_err(&self.path, &iface, "output is not f32", e))?
            .to_owned();
        if y.shape() != [1, iface.outputs, h, w] {
            return Err(Error::model(
                &self.path,
                format!(
                    "output shape {:?} for a {w}x{h} input; {}",
                    y.shape(),
                    iface.describe()
                ),
            ));
        }
        Ok(y)
    }
}
