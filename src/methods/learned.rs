//! `learned`: `composite` refined by the network of [`crate::model`] (paper II.D, eq. 12-22),
//! then `composite`'s post-processing; on the CPU (tract) or, with a device, on the GPU
//! ([`crate::gpu::GpuLearned`]).

use std::path::Path;
use std::sync::Mutex;

use super::{Composite, CompositeOptions, PairAnalysis};
use crate::frame::RgbF32;
use crate::method::{KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState};
use crate::model::{self, features, Inputs, RefineNet};
use crate::{Error, Result};

/// `learned`: `composite` refined by the network, then `composite`'s post-processing; or, with
/// a U-Net model ([`model::UNET_V2`], or [`model::UNET_V3`] which also reads the stroke
/// targets), the motion prior refined by the U-Net from the prior's candidates and the
/// composite ([`model::unet`]).
pub struct Learned {
    composite: Composite,
    net: RefineNet,
    /// The motion prior and its scale, with a U-Net model.
    prior: Option<(model::prior::Prior, f64)>,
    /// Input buffers reused across in-betweens (one per concurrent caller).
    pool: Mutex<Vec<features::Workspace>>,
    /// The GPU in-between (`--backend`), which then also runs the post steps.
    gpu: Option<crate::gpu::GpuLearned>,
}

impl Learned {
    /// Builds the method with a quality preset and a model file (None =
    /// [`model::default_model_path`]),
    /// on the CPU.
    pub fn new(quality: Quality, model: Option<&Path>) -> Result<Self> {
        Self::with_backend(quality, model, crate::gpu::Backend::Cpu)
    }

    /// [`Learned::with_backend`] with the notes on stderr of a GPU left unused silenced
    /// (`quiet`).
    pub fn open(
        quality: Quality,
        model: Option<&Path>,
        backend: crate::gpu::Backend,
        quiet: bool,
    ) -> Result<Self> {
        let path = model.map_or_else(model::default_model_path, Path::to_path_buf);
        let net = RefineNet::load_any(&path)?;
        let composite = Composite::new(CompositeOptions::preset(quality))?;
        if net.interface().is_unet() {
            // The prior beside the model file, else in the default models folder.
            let beside = path.parent().map(|p| p.join(model::prior::PRIOR_DIR));
            let dir = beside
                .filter(|d| d.is_dir())
                .unwrap_or_else(|| model::default_models_dir().join(model::prior::PRIOR_DIR));
            let prior = model::prior::Prior::open(&dir)?;
            if !quiet
                && !matches!(
                    backend,
                    crate::gpu::Backend::Cpu | crate::gpu::Backend::Auto
                )
            {
                eprintln!("brushflow: the U-Net generator runs on the CPU (tract) only for now");
            }
            return Ok(Learned {
                composite,
                net,
                prior: Some((prior, super::PriorMethod::scale_for(quality))),
                pool: Mutex::new(Vec::new()),
                gpu: None,
            });
        }
        let gpu = crate::gpu::GpuLearned::open(backend, &path, quiet)?;
        Ok(Learned {
            composite,
            net,
            prior: None,
            pool: Mutex::new(Vec::new()),
            gpu,
        })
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
        Self::open(quality, model, backend, false)
    }

    /// Where the time of the last GPU in-between went (None on the CPU path).
    pub fn gpu_timings(&self) -> Option<crate::gpu::GpuTimings> {
        self.gpu.as_ref().map(|g| g.last_timings())
    }

    /// The adapter the GPU path runs on (None on the CPU path).
    pub fn gpu_adapter(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.adapter_name())
    }

    /// The U-Net's in-between: prior + composite inputs, tract, recombination (no post steps:
    /// the network was trained to give the truth itself). The composite where it is final.
    fn unet_synth(
        &self,
        prior: &model::prior::Prior,
        scale: f64,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<RgbF32> {
        let channels = self.net.interface().inputs;
        let Some(x) = unet_inputs_with(&self.composite, prior, scale, pair, t, stream, channels)?
        else {
            let c = self.composite.synth(pair, t, stream)?;
            return self.composite.post(pair, c, t);
        };
        let y = self.net.run(model::unet::pad_input(&x))?;
        let y = y
            .index_axis_move(ndarray::Axis(0), 0)
            .into_dimensionality::<ndarray::Ix3>()
            .map_err(|e| Error::model(self.net.path(), e.to_string()))?;
        model::unet::compose(&x, y.view())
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

/// The U-Net v2's input (UNET_IN, h, w) at `t` ([`model::unet::assemble`]): the composite at t
/// and its masks (as [`inputs_for`] makes them) beside the motion prior's output at `scale`.
/// None where the composite is final (identical keyframes, a scene cut, t at 0 or 1).
/// [`unet_inputs_with`] for [`model::unet::UNET_IN`] channels.
pub fn unet_inputs_for(
    composite: &Composite,
    prior: &model::prior::Prior,
    scale: f64,
    pair: &Pair,
    t: f64,
    stream: &mut StreamState,
) -> Result<Option<ndarray::Array3<f32>>> {
    unet_inputs_with(
        composite,
        prior,
        scale,
        pair,
        t,
        stream,
        model::unet::UNET_IN,
    )
}

/// The U-Net's input with `channels` channels: [`model::unet::UNET_IN`] (v2) or
/// [`model::unet::UNET_IN_V3`] (v2's and the stroke targets of [`model::unet::stroke_inputs`],
/// made from the prior's flows at t). The one assembly that `brushflow dataset --prior` and the
/// U-Net's inference both run.
pub fn unet_inputs_with(
    composite: &Composite,
    prior: &model::prior::Prior,
    scale: f64,
    pair: &Pair,
    t: f64,
    stream: &mut StreamState,
    channels: usize,
) -> Result<Option<ndarray::Array3<f32>>> {
    use model::unet::{UNET_IN, UNET_IN_V3};
    if channels != UNET_IN && channels != UNET_IN_V3 {
        return Err(Error::mismatch(
            "U-Net inputs",
            format!("{channels} channels asked, {UNET_IN} (v2) or {UNET_IN_V3} (v3) known"),
        ));
    }
    let (c, inputs) = inputs_for(composite, pair, t, stream)?;
    let Some(inp) = inputs else {
        return Ok(None);
    };
    let (i0, i1) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
    let po = prior.run(i0, i1, t, scale)?;
    let maps = model::unet::CompositeMaps {
        image: &c,
        masks: inp.masks.view(),
    };
    let x = model::unet::assemble(i0, i1, &po, &maps, t as f32)?;
    if channels == UNET_IN {
        return Ok(Some(x));
    }
    let st = model::unet::stroke_inputs(i0, i1, &po, t as f32)?;
    model::unet::append_strokes(x, &st).map(Some)
}

/// The pair's synthesis context when the network refines the composite at `t`; None where the
/// composite is final (identical keyframes, a scene cut, t at 0 or 1).
pub fn refined_context(pair: &Pair, t: f64) -> Result<Option<&crate::synth::PairContext>> {
    let pa = pair
        .state
        .downcast_ref::<PairAnalysis>()
        .ok_or_else(|| Error::Usage("learned: pair was not prepared by this method"))?;
    let (i0, i1) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
    Ok(model::refines(&pa.ctx, i0, i1, t).then_some(&pa.ctx))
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
        if let Some((prior, scale)) = &self.prior {
            return self.unet_synth(prior, *scale, pair, t, stream);
        }
        let Some(g) = &self.gpu else {
            return self.cpu_synth(pair, t, stream);
        };
        if !g.fell_back() {
            let pa = pair
                .state
                .downcast_ref::<PairAnalysis>()
                .ok_or_else(|| Error::Usage("learned: pair was not prepared by this method"))?;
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
        if self.gpu.is_some() || self.prior.is_some() {
            return Ok(img);
        }
        self.cpu_post(pair, img, t)
    }
}
