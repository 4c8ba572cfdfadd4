//! The `composite` method's GPU executor with its CPU fallback.

use super::device::{shared, Backend};
use super::synth::{GpuComposite, GpuStream};
use crate::error::Result;
use crate::frame::RgbF32;
use crate::method::{Pair, StreamState};
use crate::post::{self, PostOptions};
use crate::synth::{self, PairContext, SynthOptions};
use std::sync::atomic::{AtomicBool, Ordering};

/// The GPU in-between of a method, falling back to the CPU path (with one line on stderr) when
/// the device fails mid-stream: lost, out of memory, a frame too large for it.
pub struct GpuBackend {
    comp: GpuComposite,
    failed: AtomicBool,
}

impl GpuBackend {
    /// The executor on the device of `backend`: `None` for `Cpu` and for `Auto` without a
    /// hardware adapter (or whose kernels fail to build: logged); an error for `Gpu` without
    /// a usable adapter. `quiet`: no note on stderr when `Auto` finds none.
    pub fn open(backend: Backend, quiet: bool) -> Result<Option<Self>> {
        let Some(gpu) = shared(backend, quiet)? else {
            return Ok(None);
        };
        match GpuComposite::new(gpu) {
            Ok(comp) => Ok(Some(GpuBackend {
                comp,
                failed: AtomicBool::new(false),
            })),
            Err(e) if backend == Backend::Auto => {
                eprintln!("brushflow: backend auto: {e}; using the CPU path");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// The adapter's name.
    pub fn adapter_name(&self) -> &str {
        &self.comp.gpu().adapter().name
    }

    /// True once the device failed and the CPU path took over.
    pub fn fell_back(&self) -> bool {
        self.failed.load(Ordering::SeqCst)
    }

    /// One in-between, post-processed (the method's `post` then passes it through).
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
        let t = t as f32;
        let key = (pair.k0.index, pair.k1.index);
        if st.pair != Some(key) {
            // As the CPU method: the state restarts at every pair, seeded with its first keyframe.
            st.pair = Some(key);
            st.seed = Some(std::sync::Arc::new((*pair.k0.image).clone()));
            st.cpu.reset();
            let mut seed = (*pair.k0.image).clone();
            st.cpu.apply(ctx, &mut seed);
        }
        if !self.failed.load(Ordering::SeqCst) {
            match self.comp.synthesize(ctx, t, sopts, popts, st) {
                Ok(f) => return Ok(f),
                // Bad input is the caller's error, whichever backend runs.
                Err(e) if !matches!(e, crate::Error::Gpu(_)) => return Err(e),
                Err(e) => {
                    eprintln!("brushflow: {e}; falling back to the CPU path");
                    self.failed.store(true, Ordering::SeqCst);
                }
            }
        }
        let mut out = synth::synthesize(ctx, t, sopts)?;
        if !sopts.ablate.rigidity {
            st.cpu.apply(ctx, &mut out);
        }
        if popts.aa || popts.histmatch {
            out = post::postprocess(&out, &pair.k0.image, &pair.k1.image, t, popts)?;
        }
        Ok(out)
    }
}
