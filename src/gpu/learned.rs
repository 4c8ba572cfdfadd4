//! The `learned` method's GPU in-between (paper II.D with the post-processing of eq. 23-25):
//! the composite's kernels, then the network's input assembly, the refinement network itself
//! ([`super::nn`], weights from the same ONNX file that tract runs) and the edge-aware
//! recombination, then anti-aliasing and histogram matching, all on buffers that stay on the
//! device, with one download per in-between.
//!
//! Takes a pair's [`PairContext`] (keyframes, flows, masks), t and the method's options; gives
//! the frame the CPU `learned` method gives ([`crate::methods::Learned`]: `composite`, then
//! [`crate::model::features::assemble`], tract, [`crate::model::features::compose`], then
//! `composite`'s post steps) within float rounding. The kernels are in `shaders/learned.wgsl`
//! with `src/model/features.rs` as their reference.

use super::device::{shared, Backend, Gpu};
use super::kernels::groups2;
use super::nn::{GpuNetwork, Network};
use super::shaders;
use super::synth::{GpuComposite, GpuStream, GpuTimings, Refine};
use crate::error::{Error, Result};
use crate::frame::RgbF32;
use crate::method::{Pair, StreamState};
use crate::model::features::{
    padded_net_size, GUIDE_SIGMA, IN_CHANNELS, MOTION_K, MOTION_TAU, NET_SCALE, OUT_CHANNELS,
};
use crate::post::PostOptions;
use crate::synth::gpu_bridge::pair_view;
use crate::synth::{PairContext, SynthOptions};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Buffers of one frame size.
struct SizeBuffers {
    w: usize,
    h: usize,
    /// W0 then W1 (interleaved RGB).
    wc: wgpu::Buffer,
    /// Eight planar full-resolution channels (see the shader).
    aux: wgpu::Buffer,
    /// Network input (IN_CHANNELS x Hp x Wp).
    xin: wgpu::Buffer,
    /// Downsampled guide (hn x wn).
    gl: wgpu::Buffer,
    /// The refined frame.
    out: wgpu::Buffer,
}

/// A pair's flows and masks on the device, keyed like the composite's pair data.
struct PairBuffers {
    key: (usize, Arc<RgbF32>, Arc<RgbF32>),
    flow: wgpu::Buffer,
    mask: wgpu::Buffer,
}

/// The network and its buffers: the [`Refine`] step of the composite executor.
struct Stage {
    net: GpuNetwork,
    size: Option<SizeBuffers>,
    pair: Option<PairBuffers>,
}

fn f(v: f32) -> u32 {
    v.to_bits()
}

impl Refine for Stage {
    fn record(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        ctx: &PairContext,
        t: f32,
        keys: &wgpu::Buffer,
        comp: &wgpu::Buffer,
    ) -> Result<wgpu::Buffer> {
        let pv = pair_view(ctx);
        let (w, h) = (pv.w, pv.h);
        let n = w * h;
        let (hn, wn) = (h.div_ceil(NET_SCALE), w.div_ceil(NET_SCALE));
        let (hp, wp) = padded_net_size(h, w);
        if !matches!(&self.size, Some(s) if (s.w, s.h) == (w, h)) {
            self.size = None;
            self.size = Some(SizeBuffers {
                w,
                h,
                wc: gpu.storage("learned candidates", (n * 24) as u64)?,
                aux: gpu.storage("learned channels", (n * 32) as u64)?,
                xin: gpu.storage("network input", (IN_CHANNELS * hp * wp * 4) as u64)?,
                gl: gpu.storage("downsampled guide", (hn * wn * 4) as u64)?,
                out: gpu.storage("learned frame", (n * 12) as u64)?,
            });
        }
        let key = (
            ctx as *const PairContext as usize,
            pv.i0.clone(),
            pv.i1.clone(),
        );
        let same = matches!(&self.pair, Some(p) if p.key.0 == key.0
            && Arc::ptr_eq(&p.key.1, &key.1) && Arc::ptr_eq(&p.key.2, &key.2));
        if !same {
            self.pair = None;
            let (v01, v10) = ctx.flows();
            let m = ctx.masks();
            let flow: Vec<[f32; 4]> = v01
                .u
                .iter()
                .zip(v01.v.iter())
                .zip(v10.u.iter().zip(v10.v.iter()))
                .map(|((&a, &b), (&c, &d))| [a, b, c, d])
                .collect();
            let mask: Vec<[f32; 4]> = m
                .fb_err0
                .iter()
                .zip(m.fb_err1.iter())
                .zip(m.m_edge0.iter().zip(m.m_edge1.iter()))
                .map(|((&a, &b), (&c, &d))| [a, b, c, d])
                .collect();
            if flow.len() != n || mask.len() != n {
                return Err(Error::mismatch(
                    "learned (GPU)",
                    format!("flows or masks are not {w}x{h} like the frames"),
                ));
            }
            self.pair = Some(PairBuffers {
                key,
                flow: gpu.upload("learned flows", &flow)?,
                mask: gpu.upload("learned masks", &mask)?,
            });
        }
        let sb = self.size.as_ref().expect("set above");
        let pb = self.pair.as_ref().expect("set above");
        let s = 1.0 - t;
        let params = gpu.uniform(&[
            w as u32,
            h as u32,
            hn as u32,
            wn as u32,
            hp as u32,
            wp as u32,
            f(t),
            f(1.0 / (2.0 * GUIDE_SIGMA * GUIDE_SIGMA)),
            f(-s * t),
            f(t * t),
            f(s * s),
            f(-t * s),
            f(MOTION_TAU),
            f(MOTION_K),
            0,
            0,
        ]);
        let src = shaders::with_sampler(shaders::LEARNED);
        let pf = gpu.pipeline("learned_features", &src, "features")?;
        gpu.dispatch_at(
            enc,
            &pf,
            &[
                (0, &params),
                (1, keys),
                (2, &pb.flow),
                (3, &pb.mask),
                (4, comp),
                (5, &sb.wc),
                (6, &sb.aux),
            ],
            groups2(w, h),
        );
        let pd = gpu.pipeline("learned_downsample", &src, "downsample")?;
        gpu.dispatch_at(
            enc,
            &pd,
            &[
                (0, &params),
                (4, comp),
                (5, &sb.wc),
                (6, &sb.aux),
                (7, &sb.xin),
                (8, &sb.gl),
            ],
            groups2(wp, hp),
        );
        let (oshape, y) = self.net.record(enc, &sb.xin, [IN_CHANNELS, hp, wp])?;
        if oshape != [OUT_CHANNELS, hp, wp] {
            return Err(Error::mismatch(
                "learned (GPU)",
                format!(
                    "network output {oshape:?} for a {wp}x{hp} input, expected \
                 [{OUT_CHANNELS}, {hp}, {wp}]"
                ),
            ));
        }
        let pc = gpu.pipeline("learned_compose", &src, "compose")?;
        gpu.dispatch_at(
            enc,
            &pc,
            &[
                (0, &params),
                (4, comp),
                (5, &sb.wc),
                (8, &sb.gl),
                (9, &y),
                (10, &sb.out),
            ],
            groups2(w, h),
        );
        Ok(sb.out.clone())
    }
}

/// The `learned` method's GPU in-between (composite, network, recombination, post steps).
pub struct GpuLearned {
    comp: GpuComposite,
    stage: Mutex<Stage>,
    failed: AtomicBool,
}

impl GpuLearned {
    /// The executor on the device of `backend` with the network of the ONNX file `model`:
    /// `None` for `Cpu` and for `Auto` without a hardware adapter (or whose kernels or model
    /// fail to build there: logged); an error for `Gpu` without a usable adapter, and for a
    /// model whose layers the GPU path does not have.
    pub fn open(backend: Backend, model: &Path, quiet: bool) -> Result<Option<Self>> {
        let Some(gpu) = shared(backend, quiet)? else {
            return Ok(None);
        };
        let built = Network::from_onnx(model).and_then(|net| {
            let net = GpuNetwork::new(gpu.clone(), net)?;
            let src = shaders::with_sampler(shaders::LEARNED);
            for e in ["features", "downsample", "compose"] {
                let name = match e {
                    "features" => "learned_features",
                    "downsample" => "learned_downsample",
                    _ => "learned_compose",
                };
                gpu.pipeline(name, &src, e)?;
            }
            let comp = GpuComposite::new(gpu.clone())?;
            Ok(GpuLearned {
                comp,
                stage: Mutex::new(Stage {
                    net,
                    size: None,
                    pair: None,
                }),
                failed: AtomicBool::new(false),
            })
        });
        match built {
            Ok(g) => Ok(Some(g)),
            Err(e) if backend == Backend::Auto => {
                eprintln!("brushflow: backend auto: {e}; learned uses the CPU path");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// The adapter's name.
    pub fn adapter_name(&self) -> &str {
        &self.comp.gpu().adapter().name
    }

    /// True once the device failed and the caller's CPU path took over.
    pub fn fell_back(&self) -> bool {
        self.failed.load(Ordering::SeqCst)
    }

    /// Marks the device as failed: later calls go to the CPU path.
    pub fn mark_failed(&self) {
        self.failed.store(true, Ordering::SeqCst);
    }

    /// Timings of the last in-between.
    pub fn last_timings(&self) -> GpuTimings {
        self.comp.last_timings()
    }

    /// One learned in-between at `t`, post-processed (the method's `post` then passes it
    /// through): where the composite is final (keyframe times, a cut, identical keyframes)
    /// the composite itself, as on the CPU (identical keyframes without post steps). Device
    /// failures are [`Error::Gpu`] for the caller to fall back on.
    pub fn synth(
        &self,
        ctx: &PairContext,
        pair: &Pair,
        t: f64,
        sopts: &SynthOptions,
        popts: &PostOptions,
        stream: &mut StreamState,
    ) -> Result<RgbF32> {
        let st = stream.get_or_insert_with(GpuStream::default);
        let key = (pair.k0.index, pair.k1.index);
        if st.pair != Some(key) {
            // As the CPU composite: rigidity restarts at every pair, seeded with its first
            // keyframe.
            st.pair = Some(key);
            st.seed = Some(Arc::new((*pair.k0.image).clone()));
        }
        let refine = crate::model::refines(ctx, &pair.k0.image, &pair.k1.image, t);
        let identical = pair.k0.image == pair.k1.image;
        let popts = if identical {
            PostOptions {
                aa: false,
                histmatch: false,
                ..popts.clone()
            }
        } else {
            popts.clone()
        };
        let mut stage = self
            .stage
            .lock()
            .map_err(|_| Error::Gpu("learned state poisoned by an earlier failure".into()))?;
        let r: Option<&mut dyn Refine> = if refine { Some(&mut *stage) } else { None };
        self.comp
            .synthesize_with(ctx, t as f32, sopts, &popts, st, r)
    }
}
