//! The product's interpolation methods, assembled from the stages: `composite` (the default:
//! stroke analysis [A], bidirectional flow and masks [B], stroke-aware compositing [C]-[E],
//! post-processing [F]) and `warp` (plain flow blending, a named baseline). They implement
//! [`Method`](crate::method::Method), so the pipeline, `interp --pair` and `eval` all run the same
//! code.

use std::sync::Arc;

use crate::flow::{self, FlowOptions, FlowPair};
use crate::frame::{GrayF32, RgbF32};
use crate::method::{KeyState, Keyframe, Method, Pair, PairState, Quality, StreamState};
use crate::post::{self, PostOptions};
use crate::strokes::{self, StrokeFields, StrokeOptions};
use crate::synth::{self, Ablate, KeyParts, PairContext, PairMasks, SynthOptions, TemporalState};
use crate::{Error, Result};

/// What `analyse` keeps per keyframe: its luma (for the flow) and its stroke fields.
pub struct KeyAnalysis {
    /// BT.601 luma in [0, 1] (the flow's input).
    pub gray: Arc<GrayF32>,
    /// Stroke fields (None when the method does not use them).
    pub strokes: Option<StrokeFields>,
    /// What the pair context needs of this keyframe alone, computed once for both of its
    /// pairs.
    parts: Arc<KeyParts>,
}

/// What `analyse_alpha` keeps per keyframe with alpha: the analysis of the premultiplied
/// colour (its `gray`, the flow's input, is (luma + alpha) / 2, so a sprite whose colour
/// matches the transparent background still shows its outline to the flow) and the alpha.
pub struct KeyAnalysisAlpha {
    /// The analysis of the premultiplied colour.
    pub key: KeyAnalysis,
    /// Straight alpha in [0, 1].
    pub alpha: Arc<GrayF32>,
}

/// What `flow` keeps per pair: the synthesis context, which owns the pair's flows and masks
/// ([`PairContext::flows`], [`PairContext::masks`]).
pub struct PairAnalysis {
    /// Everything the synthesis needs that does not depend on t.
    pub ctx: PairContext,
}

/// Options of the `composite` / `warp` methods.
#[derive(Clone, Debug)]
pub struct CompositeOptions {
    /// Flow preset.
    pub flow: FlowOptions,
    /// Stroke analysis options.
    pub strokes: StrokeOptions,
    /// Synthesis options (with the `--ablate` switches).
    pub synth: SynthOptions,
    /// Post-processing options.
    pub post: PostOptions,
    /// Compute stroke fields per keyframe (needed for stroke targets).
    pub use_strokes: bool,
}

impl CompositeOptions {
    /// The options of a quality preset with nothing ablated.
    pub fn preset(q: Quality) -> Self {
        let name = match q {
            Quality::Fast => "fast",
            Quality::Balanced => "balanced",
        };
        let flow = FlowOptions::from_name(name).expect("preset names are valid");
        let synth = match q {
            Quality::Fast => SynthOptions::fast(),
            Quality::Balanced => SynthOptions::balanced(),
        };
        let use_strokes = synth.uses_stroke_targets();
        // `fast` skips the anti-aliasing pass (about a fifth of synthesis + post).
        let post = PostOptions {
            aa: q != Quality::Fast,
            ..PostOptions::default()
        };
        CompositeOptions {
            flow,
            strokes: StrokeOptions::default(),
            synth,
            post,
            use_strokes,
        }
    }

    /// Applies an ablation set (`--ablate`).
    pub fn with_ablate(mut self, ablate: Ablate) -> Self {
        self.synth.ablate = ablate;
        ablate.apply_to_post(&mut self.post);
        self.use_strokes = self.synth.uses_stroke_targets();
        self
    }
}

/// Bidirectional flow of a pair; frames smaller than one flow patch (tiny sprites, 1-pixel
/// strips) have no measurable motion and get zero flow, so the compositor degrades to the
/// keyframe blend instead of failing.
pub(crate) fn pair_flows(a: &GrayF32, b: &GrayF32, opts: &FlowOptions) -> Result<FlowPair> {
    let (h, w) = a.dim();
    if w >= opts.patch_size && h >= opts.patch_size {
        // The synthesis reads the forward-backward error and M_edge only: the other masks are
        // not computed (left 0 x 0).
        let mopts = flow::MaskOptions {
            set: flow::MaskSet::FbAndEdge,
            cpu: opts.cpu,
            ..flow::MaskOptions::default()
        };
        return flow::bidirectional_with(a, b, opts, &mopts);
    }
    if b.dim() != a.dim() {
        return Err(Error::mismatch(
            "flow",
            format!(
                "frames differ in size ({}x{} vs {}x{})",
                w,
                h,
                b.ncols(),
                b.nrows()
            ),
        ));
    }
    let zero = flow::FlowField::zeros(w, h);
    let mopts = flow::MaskOptions::default();
    let forward_masks = flow::compute_masks(&zero, &zero, &mopts)?;
    let backward_masks = forward_masks.clone();
    Ok(FlowPair {
        forward: zero.clone(),
        backward: zero,
        forward_masks,
        backward_masks,
    })
}

/// The temporal-rigidity state of one output stream: the pair it belongs to and the hold state.
#[derive(Default)]
struct PairRigidity {
    pair: Option<(u64, u64)>,
    state: TemporalState,
}

/// The default method: stroke-preserving compositing with post-processing.
pub struct Composite {
    name: &'static str,
    opts: CompositeOptions,
    /// The GPU in-between (`--backend`), which then also runs the post steps.
    gpu: Option<crate::gpu::GpuBackend>,
    /// No one-line notes on stderr.
    quiet: bool,
}

impl Composite {
    /// `composite` with the given options (validated here).
    pub fn new(mut opts: CompositeOptions) -> Result<Self> {
        // The splat no coarser than the flow's own detail (`SynthOptions::splat_scale`): at
        // most its finest searched scale, per pixel for a flow refined at full resolution.
        let finest = if opts.flow.full_res_iterations > 0 {
            0
        } else {
            opts.flow.finest_scale
        };
        opts.synth.splat_scale = opts.synth.splat_scale.min(finest);
        opts.flow.validate()?;
        opts.strokes.validate()?;
        opts.synth.validate()?;
        opts.post.validate()?;
        Ok(Composite {
            name: "composite",
            opts,
            gpu: None,
            quiet: false,
        })
    }

    /// `warp`: plain flow blending (both keyframes warped to t and averaged by (1 - t, t) and
    /// flow confidence; no candidate selection, no stroke targets, no post-processing).
    pub fn warp(q: Quality) -> Result<Self> {
        let mut opts = CompositeOptions::preset(q).with_ablate(Ablate {
            stroke_targets: true,
            select: true,
            aa: true,
            histmatch: true,
            rigidity: true,
        });
        opts.use_strokes = false;
        let mut m = Composite::new(opts)?;
        m.name = "warp";
        Ok(m)
    }

    /// The options in use.
    pub fn options(&self) -> &CompositeOptions {
        &self.opts
    }

    /// Runs the per-t work (and the post steps) on the device of `backend` when it has one
    /// (see [`crate::gpu::Backend`]); `Cpu`, or `Auto` without a hardware adapter, keeps the
    /// CPU path.
    pub fn with_backend(mut self, backend: crate::gpu::Backend) -> Result<Self> {
        self.gpu = crate::gpu::GpuBackend::open(backend, self.quiet)?;
        Ok(self)
    }

    /// Without (`true`) the one-line notes on stderr: a GPU that is not used, RGBA input on
    /// the CPU path.
    pub fn quiet(mut self, quiet: bool) -> Self {
        self.quiet = quiet;
        self
    }
}

fn key_analysis(k: &Keyframe) -> Result<&KeyAnalysis> {
    if let Some(a) = k.state.downcast_ref::<KeyAnalysisAlpha>() {
        return Ok(&a.key);
    }
    k.state
        .downcast_ref::<KeyAnalysis>()
        .ok_or_else(|| Error::Usage("keyframe was not analysed by this method"))
}

/// A keyframe's alpha (opaque when it has none).
fn key_alpha(k: &Keyframe) -> Arc<GrayF32> {
    match k.state.downcast_ref::<KeyAnalysisAlpha>() {
        Some(a) => a.alpha.clone(),
        None => {
            let (h, w, _) = k.image.dim();
            Arc::new(GrayF32::ones((h, w)))
        }
    }
}

/// Temporal-rigidity state of an RGBA stream: the colour's and the alpha's.
#[derive(Default)]
struct PairRigidityAlpha {
    pair: Option<(u64, u64)>,
    state: TemporalState,
    alpha: synth::alpha::AlphaHold,
}

/// Says once per process that RGBA input runs on the CPU.
static GPU_ALPHA_NOTE: std::sync::Once = std::sync::Once::new();

fn pair_analysis(p: &Pair) -> Result<&PairAnalysis> {
    p.state
        .downcast_ref::<PairAnalysis>()
        .ok_or_else(|| Error::Usage("pair was not prepared by this method"))
}

impl Method for Composite {
    fn name(&self) -> &str {
        self.name
    }

    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        let parts = Arc::new(KeyParts::new(frame, self.opts.synth.cpu)?);
        let gray = parts.luma().clone();
        let strokes = if self.opts.use_strokes {
            Some(strokes::analyze(frame, &self.opts.strokes)?)
        } else {
            None
        };
        Ok(Arc::new(KeyAnalysis {
            gray,
            strokes,
            parts,
        }))
    }

    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let (a0, a1) = (key_analysis(k0)?, key_analysis(k1)?);
        let FlowPair {
            forward,
            backward,
            forward_masks,
            backward_masks,
        } = pair_flows(&a0.gray, &a1.gray, &self.opts.flow)?;
        // The flows and masks move into the context: nothing is copied.
        let masks = PairMasks {
            fb_err0: forward_masks.fb_error,
            fb_err1: backward_masks.fb_error,
            m_edge0: forward_masks.edge,
            m_edge1: backward_masks.edge,
        };
        let strokes = match (&a0.strokes, &a1.strokes) {
            (Some(s0), Some(s1)) => Some((s0, s1)),
            _ => None,
        };
        let ctx = PairContext::from_parts(
            k0.image.clone(),
            k1.image.clone(),
            a0.parts.clone(),
            a1.parts.clone(),
            forward,
            backward,
            masks,
            strokes,
            &self.opts.synth,
        )?;
        Ok(Arc::new(PairAnalysis { ctx }))
    }

    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let pa = pair_analysis(pair)?;
        if let Some(g) = &self.gpu {
            return g.synth(&pa.ctx, pair, t, &self.opts.synth, &self.opts.post, stream);
        }
        let mut out = synth::synthesize(&pa.ctx, t as f32, &self.opts.synth)?;
        if !self.opts.synth.ablate.rigidity {
            // Temporal rigidity compares with the frame emitted before: for the first
            // in-between of a pair that is the pair's first keyframe (it passed through just
            // before). Restarting per pair bounds the carried state to one pair, so a segment's
            // output does not depend on where it starts (see `pipeline::timeline`).
            let s = stream.get_or_insert_with(PairRigidity::default);
            let key = (pair.k0.index, pair.k1.index);
            if s.pair != Some(key) {
                s.state.seed(&pair.k0.image);
                s.pair = Some(key);
            }
            s.state.apply(&pa.ctx, &mut out);
        }
        Ok(out)
    }

    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        if self.gpu.is_some() || (!self.opts.post.aa && !self.opts.post.histmatch) {
            return Ok(img);
        }
        post::postprocess(
            &img,
            &pair.k0.image,
            &pair.k1.image,
            t as f32,
            &self.opts.post,
        )
    }

    fn interpolates_alpha(&self) -> bool {
        true
    }

    fn analyse_alpha(&self, premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        let (h, w, _) = premultiplied.dim();
        if alpha.dim() != (h, w) {
            return Err(Error::mismatch(
                "composite",
                format!(
                    "alpha is {}x{}, expected {w}x{h} like the colour",
                    alpha.ncols(),
                    alpha.nrows()
                ),
            ));
        }
        let parts = Arc::new(KeyParts::new(premultiplied, self.opts.synth.cpu)?);
        let mut gray = (**parts.luma()).clone();
        gray.zip_mut_with(&*alpha, |g, &a| *g = 0.5 * (*g + a));
        let strokes = if self.opts.use_strokes {
            Some(strokes::analyze(premultiplied, &self.opts.strokes)?)
        } else {
            None
        };
        Ok(Arc::new(KeyAnalysisAlpha {
            key: KeyAnalysis {
                gray: Arc::new(gray),
                strokes,
                parts,
            },
            alpha,
        }))
    }

    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        if self.gpu.is_some() {
            GPU_ALPHA_NOTE.call_once(|| {
                if !self.quiet {
                    eprintln!(
                        "brushflow: RGBA input: the in-betweens run on the CPU path (the GPU backend has no alpha channel)"
                    );
                }
            });
        }
        let pa = pair_analysis(pair)?;
        let (a0, a1) = (key_alpha(&pair.k0), key_alpha(&pair.k1));
        let (mut out, mut alpha) =
            synth::alpha::synthesize_alpha(&pa.ctx, t as f32, &self.opts.synth, &a0, &a1)?;
        if !self.opts.synth.ablate.rigidity {
            // As in `synth`: restarted per pair, seeded with the pair's first keyframe.
            let s = stream.get_or_insert_with(PairRigidityAlpha::default);
            let key = (pair.k0.index, pair.k1.index);
            if s.pair != Some(key) {
                s.state.reset();
                s.alpha.reset();
                let mut seed = (*pair.k0.image).clone();
                s.state.apply(&pa.ctx, &mut seed);
                let mut seed_a = (*a0).clone();
                s.alpha.apply(&pa.ctx, &mut seed_a);
                s.pair = Some(key);
            }
            s.state.apply(&pa.ctx, &mut out);
            s.alpha.apply(&pa.ctx, &mut alpha);
        }
        Ok((out, alpha))
    }

    fn post_alpha(
        &self,
        pair: &Pair,
        img: RgbF32,
        alpha: GrayF32,
        t: f64,
    ) -> Result<(RgbF32, GrayF32)> {
        // The CPU post steps (also under `--backend gpu`: RGBA runs on the CPU path).
        if !self.opts.post.aa && !self.opts.post.histmatch {
            return Ok((img, alpha));
        }
        // Anti-aliasing with the colour's weights applied to the alpha too (so P / A keeps
        // the sprite's colour at its edges), then histogram matching of the colour (a tone
        // correction; the alpha is coverage and keeps its values).
        let (img, alpha) = if self.opts.post.aa {
            synth::alpha::antialias_alpha(&img, &alpha, &self.opts.post)?
        } else {
            (img, alpha)
        };
        let img = if self.opts.post.histmatch {
            post::histogram_match(
                &img,
                &pair.k0.image,
                &pair.k1.image,
                t as f32,
                &self.opts.post,
            )?
        } else {
            img
        };
        Ok((img, alpha.mapv(|v| v.clamp(0.0, 1.0))))
    }
}
