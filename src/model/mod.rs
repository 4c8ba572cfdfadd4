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
//! live in `training/` (Python); `brushflow dataset` ([`dataset`]) writes the tensors it reads
//! from this same code.
//!
//! One tract plan is built per padded network size on first use and cached; tract runs on a
//! multithreaded executor.

pub mod dataset;
pub mod features;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use tract_onnx::prelude::*;

use crate::frame::RgbF32;
use crate::interp::{KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState};
use crate::methods::{Composite, CompositeOptions, PairAnalysis};
use crate::{Error, Result};

pub use features::{Inputs, IN_CHANNELS, OUT_CHANNELS};

/// File name of the shipped model in the models folder.
pub const DEFAULT_MODEL_FILE: &str = "brushflow-refine-v1.onnx";

/// The shipped model: `$BRUSHFLOW_MODELS/brushflow-refine-v1.onnx`, else the models folder the
/// metric networks are found in.
pub fn default_model_path() -> PathBuf {
    crate::metrics::nets::default_models_dir().join(DEFAULT_MODEL_FILE)
}

fn interface() -> String {
    format!(
        "expected one input `x` of shape 1x{IN_CHANNELS}xHxW (H, W multiples of {}) and one \
         output of shape 1x{OUT_CHANNELS}xHxW (training/export.py)",
        features::PAD_MULTIPLE
    )
}

fn model_err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::invalid(format!("{}: {what}: {e}; {}", path.display(), interface()))
}

type Plan = Arc<TypedRunnableModel>;

/// The refinement network: a parsed ONNX model with one optimized plan per input size.
pub struct RefineNet {
    path: PathBuf,
    model: InferenceModel,
    plans: Mutex<HashMap<(usize, usize), Plan>>,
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
        if !path.is_file() {
            return Err(Error::invalid(format!(
                "{}: refinement model not found; {}",
                path.display(),
                interface()
            )));
        }
        let model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| model_err(path, "cannot parse the ONNX model", e))?;
        let (ni, no) = (model.inputs.len(), model.outputs.len());
        if ni != 1 || no != 1 {
            return Err(Error::invalid(format!(
                "{}: the model has {ni} inputs and {no} outputs; {}",
                path.display(),
                interface()
            )));
        }
        let net = RefineNet {
            path: path.to_path_buf(),
            model,
            plans: Mutex::new(HashMap::new()),
            executor: executor(),
        };
        // A probe at the smallest size checks the channel counts now rather than per frame.
        let probe = ndarray::Array4::<f32>::zeros((
            1,
            IN_CHANNELS,
            features::PAD_MULTIPLE,
            features::PAD_MULTIPLE,
        ));
        net.run(probe)?;
        Ok(net)
    }

    /// The file this network was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn plan(&self, h: usize, w: usize) -> Result<Plan> {
        if let Some(p) = self.plans.lock().unwrap().get(&(h, w)) {
            return Ok(p.clone());
        }
        let plan = self
            .model
            .clone()
            .with_input_fact(0, f32::fact([1, IN_CHANNELS, h, w]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| model_err(&self.path, &format!("cannot plan for {w}x{h}"), e))?;
        self.plans.lock().unwrap().insert((h, w), plan.clone());
        Ok(plan)
    }

    /// Runs the network on a (1, IN_CHANNELS, Hp, Wp) input; the output is checked to be
    /// (1, OUT_CHANNELS, Hp, Wp).
    pub fn run(&self, x: ndarray::Array4<f32>) -> Result<ndarray::ArrayD<f32>> {
        let (_, c, h, w) = x.dim();
        if c != IN_CHANNELS {
            return Err(Error::invalid(format!(
                "learned: input has {c} channels, expected {IN_CHANNELS}"
            )));
        }
        let plan = self.plan(h, w)?;
        let outs =
            tract_linalg::multithread::multithread_tract_scope(self.executor.clone(), || {
                plan.run(tvec!(Tensor::from(x).into()))
            })
            .map_err(|e| model_err(&self.path, &format!("inference failed at {w}x{h}"), e))?;
        let y = outs[0]
            .to_plain_array_view::<f32>()
            .map_err(|e| model_err(&self.path, "output is not f32", e))?
            .to_owned();
        if y.shape() != [1, OUT_CHANNELS, h, w] {
            return Err(Error::invalid(format!(
                "{}: output shape {:?} for a {w}x{h} input; {}",
                self.path.display(),
                y.shape(),
                interface()
            )));
        }
        Ok(y)
    }
}

/// `learned`: `composite` refined by the network, then `composite`'s post-processing.
pub struct Learned {
    composite: Composite,
    net: RefineNet,
    /// Input buffers reused across in-betweens (one per concurrent caller).
    pool: Mutex<Vec<features::Workspace>>,
    /// The GPU in-between (`--backend`), which then also runs the post steps.
    gpu: Option<crate::gpu::GpuLearned>,
}

impl Learned {
    /// Builds the method with a quality preset and a model file (None = [`default_model_path`]),
    /// on the CPU.
    pub fn new(quality: Quality, model: Option<&Path>) -> Result<Self> {
        Self::with_backend(quality, model, crate::gpu::Backend::Cpu)
    }

    /// [`Learned::new`] on a compute backend (`--backend`): with a device, every per-t step
    /// after the composite's splats (the composite's kernels, the input assembly, the network
    /// from the same ONNX file, the recombination and the post steps) runs there
    /// ([`crate::gpu::GpuLearned`]); `Cpu`, or `Auto` without a hardware adapter, keeps tract.
    pub fn with_backend(
        quality: Quality,
        model: Option<&Path>,
        backend: crate::gpu::Backend,
    ) -> Result<Self> {
        let path = model.map_or_else(default_model_path, Path::to_path_buf);
        let net = RefineNet::load(&path)?;
        let composite = Composite::new(CompositeOptions::preset(quality))?;
        let gpu = crate::gpu::GpuLearned::open(backend, &path)?;
        Ok(Learned {
            composite,
            net,
            pool: Mutex::new(Vec::new()),
            gpu,
        })
    }

    /// Where the time of the last GPU in-between went (None on the CPU path).
    pub fn gpu_timings(&self) -> Option<crate::gpu::GpuTimings> {
        self.gpu.as_ref().map(|g| g.last_timings())
    }

    /// The adapter the GPU path runs on (None on the CPU path).
    pub fn gpu_adapter(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.adapter_name())
    }

    /// The CPU in-between before post-processing: composite, inputs, tract, recombination.
    fn cpu_synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let c = self.composite.synth(pair, t, stream)?;
        let Some(ctx) = refined_context(pair, t)? else {
            return Ok(c);
        };
        // The same assembly as `inputs_for` (and `brushflow dataset`), into reused buffers.
        let mut ws = self
            .pool
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default();
        let (i0, i1) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
        let r = features::assemble_into(&mut ws, i0, i1, ctx.flows(), ctx.masks(), &c, t as f32)
            .and_then(|()| {
                let inputs = ws.inputs().expect("assembled");
                let y = self.net.run(inputs.x.clone())?;
                features::compose(inputs, &y.view())
            });
        if let Ok(mut p) = self.pool.lock() {
            p.push(ws);
        }
        r
    }

    /// The CPU post steps (none for identical keyframes: the in-between is the keyframe).
    fn cpu_post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        if pair.k0.image == pair.k1.image {
            return Ok(img);
        }
        self.composite.post(pair, img, t)
    }

    /// The network in use.
    pub fn net(&self) -> &RefineNet {
        &self.net
    }

    /// The composite at t and the network inputs built from it (what `dataset` writes).
    pub fn inputs(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, Option<Inputs>)> {
        inputs_for(&self.composite, pair, t, stream)
    }
}

/// The composite at `t` and, unless the composite's output is final there (identical keyframes,
/// a scene cut, t at 0 or 1), the network inputs assembled from it.
pub fn inputs_for(
    composite: &Composite,
    pair: &Pair,
    t: f64,
    stream: &mut StreamState,
) -> Result<(RgbF32, Option<Inputs>)> {
    let c = composite.synth(pair, t, stream)?;
    let Some(ctx) = refined_context(pair, t)? else {
        return Ok((c, None));
    };
    let (i0, i1) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
    let inputs = features::assemble(i0, i1, ctx.flows(), ctx.masks(), &c, t as f32)?;
    Ok((c, Some(inputs)))
}

/// The pair's synthesis context when the network refines the composite at `t`; None where the
/// composite is final (identical keyframes, a scene cut, t at 0 or 1).
pub fn refined_context(pair: &Pair, t: f64) -> Result<Option<&crate::synth::PairContext>> {
    let pa = pair
        .state
        .downcast_ref::<PairAnalysis>()
        .ok_or_else(|| Error::invalid("learned: pair was not prepared by this method"))?;
    let (i0, i1) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
    if t <= 0.0 || t >= 1.0 || pa.ctx.scene_cut().is_some() || i0 == i1 {
        return Ok(None);
    }
    Ok(Some(&pa.ctx))
}

impl Method for Learned {
    fn name(&self) -> &str {
        "learned"
    }

    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        self.composite.analyse(frame)
    }

    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        self.composite.flow(k0, k1)
    }

    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let Some(g) = &self.gpu else {
            return self.cpu_synth(pair, t, stream);
        };
        if !g.fell_back() {
            let pa = pair
                .state
                .downcast_ref::<PairAnalysis>()
                .ok_or_else(|| Error::invalid("learned: pair was not prepared by this method"))?;
            let o = self.composite.options();
            match g.synth(&pa.ctx, pair, t, &o.synth, &o.post, stream) {
                Ok(f) => return Ok(f),
                // Bad input is the caller's error, whichever backend runs.
                Err(e) if !matches!(e, Error::Gpu(_)) => return Err(e),
                Err(e) => {
                    eprintln!("brushflow: {e}; learned falls back to the CPU path");
                    g.mark_failed();
                }
            }
        }
        // The GPU path post-processes inside synth; so does its fallback.
        let img = self.cpu_synth(pair, t, stream)?;
        self.cpu_post(pair, img, t)
    }

    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        if self.gpu.is_some() {
            return Ok(img);
        }
        self.cpu_post(pair, img, t)
    }
}

/// Builds `learned` for the registry, on the process backend (`--backend`, see
/// [`crate::gpu::set_process_backend`]).
pub fn build(quality: Quality, model: Option<&Path>) -> Result<Arc<dyn Method>> {
    build_with_backend(quality, model, crate::gpu::process_backend())
}

/// [`build`] on an explicit compute backend.
pub fn build_with_backend(
    quality: Quality,
    model: Option<&Path>,
    backend: crate::gpu::Backend,
) -> Result<Arc<dyn Method>> {
    Ok(Arc::new(Learned::with_backend(quality, model, backend)?))
}

/// For a caller whose user did not choose a method: `learned` when its model loads, else
/// `composite` with the reason, to be printed once.
pub fn learned_or_composite(
    quality: Quality,
    model: Option<&Path>,
) -> Result<(Arc<dyn Method>, Option<String>)> {
    match build(quality, model) {
        Ok(m) => Ok((m, None)),
        Err(e) => {
            let c = crate::methods::build("composite", quality, "")?;
            Ok((
                c,
                Some(format!("learned model unavailable ({e}); using composite")),
            ))
        }
    }
}
