//! Tests of the library API, one module per stage or area (flow, strokes, synth, post, metrics,
//! the learned model, the GPU kernels, the pipeline and `Interpolator`, io). One test binary, so
//! the library (with wgpu and tract) is linked once.

#[macro_use]
#[path = "../support/mod.rs"]
mod support;

mod flow_api;
mod flow_eval;
mod flow_motion;
mod fuzz_regressions;
mod gpu_composite;
mod gpu_kernels;
mod gpu_learned;
mod gpu_nn;
mod io_ffmpeg;
mod io_images;
mod io_y4m;
mod metrics_eval;
mod metrics_properties;
mod metrics_reference;
mod model_learned;
mod model_prior;
mod model_unet;
mod pipeline_interp;
mod post_basic;
mod strokes_cli;
mod strokes_fields;
mod strokes_geometry;
mod synth_basic;
mod synth_fastpath;
mod synth_rigidity;
mod synth_stroke_targets;
