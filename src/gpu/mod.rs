//! The GPU backend: wgpu compute kernels for the `composite` method's per-t work and
//! the post-processing, with the CPU implementations as their references.
//!
//! Takes what the CPU stages give (keyframes, flows, masks, a [`PairContext`]), gives the same
//! in-between frames as the CPU path within float rounding (tests: max 1 grey level, mean below
//! 0.1 grey levels on the dev images). [`Backend`] picks the path (`--backend auto|cpu|gpu`):
//! `auto` takes a hardware adapter when one exists, else the CPU path with one line saying so;
//! software adapters (Mesa's lavapipe / llvmpipe, device type Cpu) only with `gpu`. No
//! adapter, a lost device or an out-of-memory allocation is an [`Error`](crate::Error) or a
//! logged fallback to the CPU path, never a panic.
//!
//! Kernels (WGSL, `src/gpu/shaders/`), each beside its CPU reference:
//! - backward warp with the synthesis' bilinear / Keys bicubic kernel ([`crate::synth::warp`]);
//! - the compositor's candidates, confidences and soft a^p selection (eq. 21 motion heatmap),
//!   the separable box smoothing of the weight, and the output pass with the flow-failure
//!   blend, temporal rigidity (eq. 18-19) and the stream's hold rule;
//! - edge-direction adaptive anti-aliasing (eq. 23-24, [`crate::post::antialias`]);
//! - local histogram matching (eq. 25, [`crate::post::histogram_match`]): tile histograms with
//!   workgroup atomics, the per-tile CDF mappings, and their bilinear application;
//! - the refinement network's layers ([`nn`]): depthwise and pointwise convolution, LeakyReLU,
//!   nearest upsampling, ConvTranspose, concatenation, channel slices, softmax, tanh and
//!   scaling, weights read from the same ONNX file that tract runs;
//! - the `learned` method's input assembly and edge-aware recombination ([`GpuLearned`], with
//!   [`crate::model::features`] as the reference), so its whole in-between runs on the device
//!   between the CPU splats and the one download.
//!
//! Where the adapter has timestamp queries, each in-between's kernel time is measured on the
//! device ([`GpuTimings::gpu`]); `brushflow bench` shows it as the `gpu` row beside the
//! pipeline's stages ([`take_device_times`]).
//!
//! The splats and flows at t stay on the CPU (scattered writes with a soft z-buffer; the same
//! code as the CPU path via `synth::gpu_bridge`): per t the device receives them, runs every
//! kernel above on buffers that stay on the device, and one download returns the final frame
//! through a reusable double-buffered staging pair.

mod backend;
mod device;
mod kernels;
mod learned;
pub mod nn;
mod synth;

pub use backend::GpuBackend;
pub use device::{list_adapters, shared, take_device_times, AdapterSummary, Backend, Gpu};
pub use kernels::{antialias_image, box_smooth_values, histogram_match_image, warp_image};
pub use learned::GpuLearned;
pub use synth::{GpuComposite, GpuStream, GpuTimings};

#[allow(unused_imports)]
use crate::synth::PairContext;

/// The WGSL sources.
pub(crate) mod shaders {
    pub const COMMON: &str = include_str!("shaders/common.wgsl");
    pub const SAMPLE: &str = include_str!("shaders/sample.wgsl");
    pub const WARP: &str = include_str!("shaders/warp.wgsl");
    pub const CANDIDATES: &str = include_str!("shaders/candidates.wgsl");
    pub const BOX: &str = include_str!("shaders/box.wgsl");
    pub const COMPOSE: &str = include_str!("shaders/compose.wgsl");
    pub const ANTIALIAS: &str = include_str!("shaders/antialias.wgsl");
    pub const HIST: &str = include_str!("shaders/hist.wgsl");
    pub const HISTMAP: &str = include_str!("shaders/histmap.wgsl");
    pub const HISTAPPLY: &str = include_str!("shaders/histapply.wgsl");
    pub const NN: &str = include_str!("shaders/nn.wgsl");
    pub const LEARNED: &str = include_str!("shaders/learned.wgsl");

    /// `kernel` with the RGB samplers (which read the kernel's `img` binding) appended.
    pub fn with_sampler(kernel: &str) -> String {
        format!("{kernel}\n{SAMPLE}")
    }
}
