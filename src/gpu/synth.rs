//! The whole GPU in-between of the `composite` method: per pair the keyframes and their
//! per-pixel data are uploaded once; per t the CPU computes the splats and flows at t (the
//! same code as [`crate::synth::synthesize`]) and the device runs the candidates, the weight
//! smoothing, the output pass with temporal rigidity and the stream's hold rule, then
//! anti-aliasing and histogram matching, and one download through the staging pair. The frame
//! stays on the device between those kernels.

use super::device::{Gpu, Staging, Timer};
use super::kernels::{self, HistBuffers, HistLayout};
use super::shaders;
use crate::error::{Error, Result};
use crate::frame::RgbF32;
use crate::post::PostOptions;
use crate::synth::gpu_bridge::{keyframe_at, pair_view, time_view};
use crate::synth::{Kernel, PairContext, SynthOptions, TemporalState};
use std::sync::{Arc, Mutex};

fn f(v: f32) -> u32 {
    v.to_bits()
}

/// Buffers that depend only on the frame size (rebuilt when it changes).
struct SizeBuffers {
    w: usize,
    h: usize,
    tflow: wgpu::Buffer,
    tconf: wgpu::Buffer,
    tmisc: wgpu::Buffer,
    cand: wgpu::Buffer,
    wt: wgpu::Buffer,
    wtmp: wgpu::Buffer,
    out: wgpu::Buffer,
    aa: wgpu::Buffer,
    hm: wgpu::Buffer,
    hist: Option<HistBuffers>,
}

impl SizeBuffers {
    fn new(gpu: &Gpu, w: usize, h: usize) -> Result<Self> {
        let n = (w * h) as u64;
        Ok(SizeBuffers {
            w,
            h,
            tflow: gpu.storage("t flows", n * 16)?,
            tconf: gpu.storage("t confidences", n * 16)?,
            tmisc: gpu.storage("t misc", n * 8)?,
            cand: gpu.storage("candidates", n * 24)?,
            wt: gpu.storage("weight", n * 4)?,
            wtmp: gpu.storage("weight tmp", n * 4)?,
            out: gpu.storage("frame", n * 12)?,
            aa: gpu.storage("frame aa", n * 12)?,
            hm: gpu.storage("frame hm", n * 12)?,
            hist: None,
        })
    }
}

/// A pair's uploaded data, keyed by the context's address and its keyframes (kept alive here,
/// so the key cannot be reused by another pair while cached).
struct PairBuffers {
    key: (usize, Arc<RgbF32>, Arc<RgbF32>, SynthOptions),
    keys: wgpu::Buffer,
    paux: wgpu::Buffer,
    has_rigid: bool,
}

struct State {
    size: Option<SizeBuffers>,
    pair: Option<PairBuffers>,
    staging: Staging,
    /// Timestamp queries around the in-between (None where the adapter has none).
    timer: Option<Timer>,
}

/// The stream state of the GPU path: the previous emitted frame (before post-processing) on
/// the device, for the hold rule of [`TemporalState`].
pub struct GpuStream {
    prev: Option<(usize, usize, wgpu::Buffer)>,
    /// Largest change a rigid pixel suppresses (as [`TemporalState::hold`]).
    pub hold: f32,
    /// The CPU path's state, used after a fallback.
    pub cpu: TemporalState,
    /// The pair the state belongs to: rigidity restarts at every pair, seeded with its first
    /// keyframe, exactly as the CPU method does (bounded state, see `pipeline::timeline`).
    pub(crate) pair: Option<(u64, u64)>,
    /// A keyframe to load into the previous-frame buffer before the next in-between.
    pub(crate) seed: Option<std::sync::Arc<crate::frame::RgbF32>>,
}

impl Default for GpuStream {
    fn default() -> Self {
        GpuStream {
            prev: None,
            hold: TemporalState::default().hold,
            cpu: TemporalState::default(),
            pair: None,
            seed: None,
        }
    }
}

/// Where the time of the last in-between went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpuTimings {
    /// CPU: splats and flows at t (the inputs the device receives).
    pub cpu_prep: std::time::Duration,
    /// From the submission (uploads of the per-t inputs, every kernel, the copy into staging)
    /// to the downloaded frame, measured on the host.
    pub device: std::time::Duration,
    /// The kernels' own time on the device, from timestamp queries written before the first
    /// and after the last kernel of the in-between; None where the adapter has no timestamp
    /// queries.
    pub gpu: Option<std::time::Duration>,
}

/// A step recorded between the composite's output pass and the post-processing (the learned
/// method's network and recombination): it reads the composite on the device and gives the
/// buffer holding the frame that the post steps then process.
pub(crate) trait Refine {
    /// Records the step into `enc`; `keys` holds I0 then I1 (interleaved RGB), `comp` the
    /// composite C of the pair's size.
    fn record(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        ctx: &PairContext,
        t: f32,
        keys: &wgpu::Buffer,
        comp: &wgpu::Buffer,
    ) -> Result<wgpu::Buffer>;
}

/// The GPU in-between of `composite` (synthesis + temporal hold + post-processing).
pub struct GpuComposite {
    gpu: Arc<Gpu>,
    state: Mutex<State>,
    last: Mutex<GpuTimings>,
}

impl GpuComposite {
    /// Compiles the kernels on `gpu` (so a broken driver fails here, not mid-stream).
    pub fn new(gpu: Arc<Gpu>) -> Result<Self> {
        gpu.pipeline(
            "candidates",
            &shaders::with_sampler(shaders::CANDIDATES),
            "main",
        )?;
        gpu.pipeline("compose", shaders::COMPOSE, "main")?;
        gpu.pipeline("box_h", shaders::BOX, "horizontal")?;
        gpu.pipeline("box_v", shaders::BOX, "vertical")?;
        gpu.pipeline(
            "antialias",
            &shaders::with_sampler(shaders::ANTIALIAS),
            "main",
        )?;
        gpu.pipeline("hist_count", shaders::HIST, "count")?;
        gpu.pipeline("hist_ref", shaders::HIST, "refcount")?;
        gpu.pipeline("hist_map", shaders::HISTMAP, "main")?;
        gpu.pipeline("hist_apply", shaders::HISTAPPLY, "main")?;
        gpu.check("building the kernels")?;
        let timer = Timer::new(&gpu);
        Ok(GpuComposite {
            gpu,
            state: Mutex::new(State {
                size: None,
                pair: None,
                staging: Staging::new(),
                timer,
            }),
            last: Mutex::new(GpuTimings::default()),
        })
    }

    /// The device in use.
    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// Timings of the last [`GpuComposite::synthesize`] call.
    pub fn last_timings(&self) -> GpuTimings {
        self.last.lock().map(|g| *g).unwrap_or_default()
    }

    /// I_t of the pair, with the stream's hold rule (when rigidity is on) and the post steps
    /// of `popts`: equal to [`crate::synth::synthesize`], [`TemporalState::apply`] and
    /// [`crate::post::postprocess`] within float rounding.
    pub fn synthesize(
        &self,
        ctx: &PairContext,
        t: f32,
        sopts: &SynthOptions,
        popts: &PostOptions,
        stream: &mut GpuStream,
    ) -> Result<RgbF32> {
        self.synthesize_with(ctx, t, sopts, popts, stream, None)
    }

    /// [`GpuComposite::synthesize`] with `refine` recorded between the composite and the post
    /// steps wherever the composite is not final (not at a keyframe time, no cut, keyframes
    /// differ).
    pub(crate) fn synthesize_with(
        &self,
        ctx: &PairContext,
        t: f32,
        sopts: &SynthOptions,
        popts: &PostOptions,
        stream: &mut GpuStream,
        refine: Option<&mut dyn Refine>,
    ) -> Result<RgbF32> {
        sopts.validate()?;
        popts.validate()?;
        if !(0.0..=1.0).contains(&t) {
            return Err(Error::out_of_range("t", t, 0, 1));
        }
        let gpu = &*self.gpu;
        gpu.check("the previous in-between")?;
        let mut st = self
            .state
            .lock()
            .map_err(|_| Error::Gpu("state poisoned by an earlier failure".into()))?;
        let st = &mut *st;
        let pv = pair_view(ctx);
        let (w, h) = (pv.w, pv.h);
        let n = w * h;
        // A new size rebuilds every size-dependent buffer (and drops the pair and the stream's
        // previous frame of the old size).
        if !matches!(&st.size, Some(s) if (s.w, s.h) == (w, h)) {
            st.size = None;
            st.pair = None;
            st.size = Some(SizeBuffers::new(gpu, w, h)?);
        }
        let key = (
            ctx as *const PairContext as usize,
            pv.i0.clone(),
            pv.i1.clone(),
            sopts.clone(),
        );
        let same_pair = matches!(&st.pair, Some(p) if p.key.0 == key.0
            && Arc::ptr_eq(&p.key.1, &key.1) && Arc::ptr_eq(&p.key.2, &key.2) && p.key.3 == key.3);
        if !same_pair {
            st.pair = None;
            let i0 = pv.i0.as_slice().expect("standard layout");
            let i1 = pv.i1.as_slice().expect("standard layout");
            let keys = gpu.storage("keyframes", (n * 24) as u64)?;
            gpu.write(&keys, 0, i0);
            gpu.write(&keys, (n * 12) as u64, i1);
            let has_rigid = !pv.rigid.is_empty() && !sopts.ablate.rigidity;
            let paux: Vec<[f32; 4]> = (0..n)
                .map(|i| {
                    let fl = pv.flat0.get(i).map_or(0, |&b| b as u32)
                        | (pv.flat1.get(i).map_or(0, |&b| b as u32) << 1);
                    [
                        pv.medge0[i],
                        pv.medge1[i],
                        if has_rigid { pv.rigid[i] } else { 0.0 },
                        fl as f32,
                    ]
                })
                .collect();
            st.pair = Some(PairBuffers {
                key,
                keys,
                paux: gpu.upload("pair aux", &paux)?,
                has_rigid,
            });
        }
        let sb = st.size.as_mut().expect("set above");
        let pb = st.pair.as_mut().expect("set above");
        let mut enc = gpu.encoder();
        if let Some(ts) = &st.timer {
            ts.begin(&mut enc);
        }
        let early = keyframe_at(ctx, t);
        let mut fail = 0.0;
        let t_prep = std::time::Instant::now();
        let mut cpu_prep = std::time::Duration::ZERO;
        if early.is_none() {
            let tv = time_view(ctx, t, sopts);
            cpu_prep = t_prep.elapsed();
            fail = tv.fail;
            gpu.write(&sb.tflow, 0, &tv.flows);
            gpu.write(&sb.tconf, 0, &tv.conf);
            gpu.write(&sb.tmisc, 0, &tv.misc);
            let select = !sopts.ablate.select;
            let pmax = sopts.select_power.round().clamp(1.0, 16.0) as i32;
            let params = gpu.uniform(&[
                w as u32,
                h as u32,
                match sopts.kernel {
                    Kernel::Bilinear => 0,
                    Kernel::Bicubic => 1,
                },
                select as u32,
                f(t),
                f(sopts.bicubic_a),
                f(sopts.edge_weight),
                f(sopts.occluded_weight),
                f(sopts.agree_lo),
                f(sopts.agree_hi),
                pmax as u32,
                sopts.select_gated as u32,
                f(sopts.motion_k),
                f(sopts.motion_tau),
                f(sopts.target_gain),
                tv.has_bias as u32,
            ]);
            let pipe = gpu.pipeline(
                "candidates",
                &shaders::with_sampler(shaders::CANDIDATES),
                "main",
            )?;
            gpu.dispatch(
                &mut enc,
                &pipe,
                &[
                    &params, &pb.keys, &pb.paux, &sb.tflow, &sb.tconf, &sb.tmisc, &sb.cand, &sb.wt,
                ],
                kernels::groups2(w, h),
            );
            let r = if select { sopts.select_smooth } else { 0 };
            if r > 0 {
                kernels::rec_box(gpu, &mut enc, &sb.wt, &sb.wtmp, (w, h), r)?;
            }
        }
        // The stream's previous frame: kept only at this size; the hold applies only with
        // rigidity on (as in the CPU method).
        if !matches!(&stream.prev, Some((pw, ph, _)) if (*pw, *ph) == (w, h)) {
            stream.prev = None;
        }
        let mut has_prev = stream.prev.is_some() && pb.has_rigid;
        if stream.prev.is_none() {
            stream.prev = Some((w, h, gpu.storage("previous frame", (n * 12) as u64)?));
        }
        let prev = &stream.prev.as_ref().expect("set above").2;
        if let Some(seed) = stream.seed.take() {
            if seed.dim() == (h, w, 3) {
                let std = seed.as_standard_layout();
                gpu.write(prev, 0, std.as_slice().expect("standard layout"));
                has_prev = pb.has_rigid;
            }
        }
        let mode = match early {
            None => 0u32,
            Some(true) => 1,
            Some(false) => 2,
        };
        let params = gpu.uniform(&[
            w as u32,
            h as u32,
            mode,
            pb.has_rigid as u32,
            f(t),
            f(fail),
            f(stream.hold),
            has_prev as u32,
            f(1.0 / sopts.rigid_motion_px.max(1e-6)),
            0,
            0,
            0,
        ]);
        let pipe = gpu.pipeline("compose", shaders::COMPOSE, "main")?;
        gpu.dispatch(
            &mut enc,
            &pipe,
            &[
                &params, &pb.keys, &pb.paux, &sb.cand, &sb.wt, prev, &sb.out, &sb.tmisc,
            ],
            kernels::groups2(w, h),
        );
        let mut result = sb.out.clone();
        if early.is_none() {
            if let Some(r) = refine {
                result = r.record(gpu, &mut enc, ctx, t, &pb.keys, &sb.out)?;
            }
        }
        if popts.aa {
            kernels::rec_antialias(gpu, &mut enc, &result, &sb.aa, (w, h), popts)?;
            result = sb.aa.clone();
        }
        if popts.histmatch {
            let layout = HistLayout::new(w, h, popts);
            if !matches!(&sb.hist, Some(hb) if hb.layout == layout) {
                sb.hist = Some(HistBuffers::new(gpu, layout.clone())?);
            }
            let hb = sb.hist.as_ref().expect("set above");
            kernels::rec_hist_match(
                gpu,
                &mut enc,
                hb,
                &result,
                &pb.keys,
                &sb.hm,
                t,
                popts.hist_strength,
            )?;
            result = sb.hm.clone();
        }
        if let Some(ts) = &st.timer {
            ts.end(&mut enc);
        }
        let slot = st
            .staging
            .copy_from(gpu, &mut enc, &result, (n * 12) as u64);
        let t_dev = std::time::Instant::now();
        gpu.queue.submit([enc.finish()]);
        let mut out = vec![0f32; n * 3];
        st.staging.read(gpu, slot, &mut out)?;
        let device = t_dev.elapsed();
        let gpu_time = match &st.timer {
            Some(ts) => ts.read(gpu)?,
            None => None,
        };
        let timings = GpuTimings {
            cpu_prep,
            device,
            gpu: gpu_time,
        };
        super::device::record_device_time(timings);
        if let Ok(mut g) = self.last.lock() {
            *g = timings;
        }
        Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
    }
}
