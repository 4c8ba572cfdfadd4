//! The tool subcommands: `flow`, `analyze`, `eval`, `plan` and `dataset`. Each turns its
//! arguments into its module's library options and calls the library; `eval --method`
//! predictions run the method through [`interpolate_pair`].

use std::path::PathBuf;
use std::sync::Arc;

use brushflow::dataset::DatasetOptions;
use brushflow::flow::tool::FlowToolOptions;
use brushflow::flow::{self, FlowOptions};
use brushflow::frame::{GrayF32, Rational, RgbF32};
use brushflow::interp::{interpolate_pair, Method, Quality, Timing};
use brushflow::io::{self, open_source, SourceOptions};
use brushflow::metrics::{self, eval::EvalHooks};
use brushflow::segments::{plan_source, PlanOptions};
use brushflow::strokes::tool::{AnalyzeOptions, AnalyzePreset};
use brushflow::strokes::{self, StrokeOptions};
use brushflow::{Error, Result};
use clap::{ArgGroup, Args, ValueEnum};

use crate::args::{parse_backend, parse_rate, DedupArg, QualityArg};

/// Arguments of `brushflow flow`.
#[derive(Args, Clone, Debug)]
pub struct FlowArgs {
    /// First frame (any format the `image` crate reads).
    pub a: PathBuf,
    /// Second frame, same size.
    pub b: PathBuf,
    /// Output `.flo` of the flow A -> B.
    #[arg(long, short)]
    pub output: PathBuf,
    /// Flow settings: the preset fast or balanced, or dense (full resolution, slow: the
    /// reference flow of eval's temporal metrics).
    #[arg(long, default_value = "balanced")]
    pub quality: String,
    /// Also write a colour-wheel PNG of the flow A -> B.
    #[arg(long)]
    pub viz: Option<PathBuf>,
    /// Also write the backward flow B -> A as `.flo`.
    #[arg(long)]
    pub backward: Option<PathBuf>,
    /// Write the masks of both directions as 8-bit PNGs into this folder (created if needed):
    /// `{fwd,bwd}_{occlusion,occlusion_confidence,edge,high_motion,static}.png`.
    #[arg(long)]
    pub masks: Option<PathBuf>,
}

/// Runs `brushflow flow`.
pub fn run_flow(a: FlowArgs) -> Result<()> {
    flow::tool::run_flow_tool(&FlowToolOptions {
        a: a.a,
        b: a.b,
        output: a.output,
        quality: a.quality,
        viz: a.viz,
        backward: a.backward,
        masks: a.masks,
    })
}

/// Options preset of `brushflow analyze`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// [`StrokeOptions::default`].
    #[default]
    Default,
    /// [`StrokeOptions::fine`].
    Fine,
    /// [`StrokeOptions::coarse`].
    Coarse,
}

/// Arguments of `brushflow analyze`.
#[derive(Args, Clone, Debug)]
pub struct AnalyzeArgs {
    /// Input image (PNG, JPEG, BMP, TIFF or WebP).
    pub image: PathBuf,
    /// Output folder (created when missing; existing files of the same names are replaced).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Parameter preset.
    #[arg(long, value_enum, default_value_t = PresetArg::Default)]
    pub preset: PresetArg,
    /// Gaussian sigma of eq. 1 (pixels), overrides the preset.
    #[arg(long)]
    pub sigma: Option<f32>,
    /// k of T_high = mu + k sigma, overrides the preset.
    #[arg(long)]
    pub k: Option<f32>,
    /// Bezier fit tolerance (pixels), overrides the preset.
    #[arg(long)]
    pub bezier_tol: Option<f32>,
    /// Variance / entropy window side (odd, pixels), overrides the preset.
    #[arg(long)]
    pub window: Option<usize>,
}

/// Runs `brushflow analyze`.
pub fn run_analyze(a: AnalyzeArgs) -> Result<()> {
    strokes::tool::run_analyze(&AnalyzeOptions {
        image: a.image,
        output: a.output,
        preset: match a.preset {
            PresetArg::Default => AnalyzePreset::Default,
            PresetArg::Fine => AnalyzePreset::Fine,
            PresetArg::Coarse => AnalyzePreset::Coarse,
        },
        sigma: a.sigma,
        k: a.k,
        bezier_tol: a.bezier_tol,
        window: a.window,
    })
}

/// `brushflow dataset` arguments.
#[derive(Debug, Args)]
pub struct DatasetArgs {
    /// Triplet folder: <name>/{frame1,frame2,frame3}.png (+ meta.json, optional frame2b.png).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "print_inputs_hash"
    )]
    pub triplets: Option<PathBuf>,
    /// Output folder (one sub-folder of .npy files per triplet).
    #[arg(
        short,
        long,
        value_name = "DIR",
        required_unless_present = "print_inputs_hash"
    )]
    pub output: Option<PathBuf>,
    /// Print the hash of the code that makes the U-Net's inputs (what --prior records in each
    /// sample's meta.json; training checks its cache against it) and exit.
    #[arg(long)]
    pub print_inputs_hash: bool,
    /// Quality preset of the composite the network refines.
    #[arg(long, value_enum, default_value_t = QualityArg::Balanced)]
    pub quality: QualityArg,
    /// Skip triplets whose output folder already has meta.json (with --prior: made by code
    /// with the same inputs hash).
    #[arg(long)]
    pub resume: bool,
    /// Write the U-Net's inputs (generator v2) with the motion prior of this folder
    /// (`models/prior`) instead of the refinement network's.
    #[arg(long, value_name = "DIR")]
    pub prior: Option<PathBuf>,
    /// With --prior: crop each sample to a WxH window (position from the sample's name) after
    /// computing everything on the whole frame.
    #[arg(long, value_name = "WxH", value_parser = crate::args::parse_size)]
    pub crop: Option<(usize, usize)>,
}

/// Runs `brushflow dataset`.
pub fn run_dataset(a: DatasetArgs) -> Result<()> {
    if a.print_inputs_hash {
        println!("{}", brushflow::model::unet::inputs_hash());
        return Ok(());
    }
    let (Some(triplets), Some(output)) = (a.triplets, a.output) else {
        unreachable!("clap requires --triplets and --output without --print-inputs-hash")
    };
    brushflow::dataset::run_dataset(&DatasetOptions {
        triplets,
        output,
        quality: a.quality.into(),
        resume: a.resume,
        prior: a.prior,
        crop: a.crop,
    })
}

/// Arguments of `brushflow eval`.
#[derive(Args, Clone, Debug, Default)]
#[command(group(ArgGroup::new("set").required(true).args(["triplets", "sequences"])))]
#[command(group(ArgGroup::new("source").args(["method", "pred"])))]
pub struct MetricArgs {
    /// Triplet folder: DIR/<name>/{frame1,frame2,frame3}.png [+ meta.json].
    #[arg(long, value_name = "DIR")]
    pub triplets: Option<PathBuf>,
    /// Sequence folder: DIR/<seq>/0001.png, 0002.png, ... [+ meta.json].
    #[arg(long, value_name = "DIR")]
    pub sequences: Option<PathBuf>,
    /// Method that makes the predictions (default `blend`, the (1-t) I0 + t I1 cross-fade).
    #[arg(long, value_name = "M")]
    pub method: Option<String>,
    /// Score an external program's predictions: P/<name>/pred.png (triplets) or
    /// P/<seq>/NNNN.png (sequences).
    #[arg(long, value_name = "P")]
    pub pred: Option<PathBuf>,
    /// Manifest with the categories (default DIR/../manifest.json).
    #[arg(long, value_name = "F")]
    pub manifest: Option<PathBuf>,
    /// Ground-truth flows: DIR2/<name>/flow12.flo (triplets), DIR2/<seq>/flow/NNNN.flo (sequences).
    #[arg(long, value_name = "DIR2")]
    pub flows: Option<PathBuf>,
    /// Write per-item rows and means as JSON.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Write the tables as Markdown.
    #[arg(long, value_name = "OUT")]
    pub markdown: Option<PathBuf>,
    /// Also write the method's predictions: DIR/<name>/pred.png (triplets) or
    /// DIR/<seq>/NNNN.png (sequences), the layouts `--pred` reads.
    #[arg(long, value_name = "DIR")]
    pub save_pred: Option<PathBuf>,
    /// Quality preset handed to the method (the caller's predictor reads it).
    #[arg(long, value_name = "Q")]
    pub quality: Option<String>,
    /// Skip the learned metrics (LPIPS, style): no network is loaded.
    #[arg(long)]
    pub no_learned: bool,
    /// Skip only the style distance.
    #[arg(long)]
    pub no_style: bool,
    /// Folder of the metric networks (default: models/ of the crate, or $BRUSHFLOW_MODELS).
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Threads for the metric networks (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Do not print the table.
    #[arg(long)]
    pub quiet: bool,
}

impl MetricArgs {
    fn options(&self) -> metrics::eval::EvalOptions {
        metrics::eval::EvalOptions {
            triplets: self.triplets.clone(),
            sequences: self.sequences.clone(),
            method: self.method.clone(),
            pred: self.pred.clone(),
            manifest: self.manifest.clone(),
            flows: self.flows.clone(),
            json: self.json.clone(),
            markdown: self.markdown.clone(),
            save_pred: self.save_pred.clone(),
            quality: self.quality.clone(),
            no_learned: self.no_learned,
            no_style: self.no_style,
            models: self.models.clone().or_else(crate::args::models_env),
            threads: self.threads,
            quiet: self.quiet,
        }
    }
}

/// `brushflow eval`: the metrics module's arguments plus the method's ablation switches.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub eval: MetricArgs,
    /// Steps of `composite` to switch off (comma-separated: stroke-targets, select, aa,
    /// histmatch, rigidity), for ablation studies.
    #[arg(long, value_name = "LIST", default_value = "")]
    pub ablate: String,
    /// ONNX file of `--method learned` (default: models/brushflow-refine-v1.onnx).
    #[arg(long, value_name = "FILE")]
    pub model: Option<std::path::PathBuf>,
    /// Compute backend of the method: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    pub backend: brushflow::gpu::Backend,
}

fn parse_quality(q: Option<&str>) -> Result<Quality> {
    // The flow presets' names are the method's (one parser, one message for `best`).
    Ok(
        match brushflow::flow::Quality::from_name(q.unwrap_or("balanced"))? {
            brushflow::flow::Quality::Fast => Quality::Fast,
            brushflow::flow::Quality::Balanced => Quality::Balanced,
        },
    )
}

pub fn run_eval(mut a: EvalArgs) -> Result<()> {
    if a.eval.method.is_none() && a.eval.pred.is_none() {
        a.eval.method = Some("composite".into());
    }
    let quality = parse_quality(a.eval.quality.as_deref())?;
    let method: Option<Arc<dyn Method>> = match &a.eval.method {
        Some(name) => Some(
            crate::args::method_spec(
                name,
                quality,
                &a.ablate,
                a.model.as_deref(),
                a.backend,
                a.eval.quiet,
            )?
            .build()?,
        ),
        None => None,
    };
    let predict = |i0: &RgbF32, i1: &RgbF32, t: f64| -> Result<RgbF32> {
        let m = method.as_ref().expect("predictor only used with --method");
        interpolate_pair(m.as_ref(), i0, i1, t)
    };
    let dense = FlowOptions::dense();
    let flow_fn = |x: &GrayF32, y: &GrayF32| flow::estimate_flow(x, y, &dense, None);
    let sopts = StrokeOptions::default();
    let mask_fn = |img: &RgbF32| -> Result<ndarray::Array2<bool>> {
        let f = strokes::analyze(img, &sopts)?;
        Ok(brushflow::metrics::temporal::stroke_mask_from_fields(&f))
    };
    let hooks = EvalHooks {
        predictor: if method.is_some() {
            Some(&predict)
        } else {
            None
        },
        flow: Some(&flow_fn),
        stroke_mask: Some(&mask_fn),
    };
    metrics::eval::run_eval(&a.eval.options(), &hooks).map(|_| ())
}

/// `brushflow plan`: split a source into frame-exact segments (JSON).
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Input: an image folder, a .y4m file or any video ffmpeg reads (not stdin: the plan
    /// and every segment read the source again).
    #[arg(short, long, value_name = "PATH")]
    pub input: PathBuf,

    /// Where to write the plan (JSON); `-` for stdout.
    #[arg(long, value_name = "OUT|-")]
    pub json: PathBuf,

    /// Target source frames per segment.
    #[arg(long, value_name = "N", default_value_t = 300)]
    pub segment_frames: u64,

    /// Borders every --segment-frames frames, without the scene-cut test (faster plan).
    #[arg(long)]
    pub no_cuts: bool,

    /// Output frames per source interval, as for `interp` (default 2).
    #[arg(long, value_name = "N", conflicts_with = "fps")]
    pub factor: Option<u32>,

    /// Target frame rate, as for `interp`.
    #[arg(long, value_name = "R", value_parser = parse_rate)]
    pub fps: Option<Rational>,

    /// Frame rate of an image-folder input, as for `interp`.
    #[arg(long, value_name = "R", default_value = "25", value_parser = parse_rate)]
    pub input_fps: Rational,

    /// Held frames, as for `interp` (sets the segments' warm-up and look-ahead).
    #[arg(long, value_enum, default_value_t = DedupArg::Auto)]
    pub dedup: DedupArg,

    /// Timestamp steps above this many frame intervals are cuts (0 = never), as for `interp`.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub gap_cut: u64,

    /// Quality preset of the flow of the scene-cut test (use the one `interp` runs with).
    #[arg(long, value_enum, default_value_t = QualityArg::Balanced)]
    pub quality: QualityArg,

    /// No summary line on stderr.
    #[arg(short, long)]
    pub quiet: bool,
}

impl PlanArgs {
    /// The validated plan options.
    pub fn options(&self) -> Result<PlanOptions> {
        let timing = match (self.factor, self.fps) {
            (_, Some(r)) => Timing::Fps(r),
            (Some(n), None) => Timing::Factor(n),
            (None, None) => Timing::Factor(2),
        };
        let opts = PlanOptions {
            segment_frames: self.segment_frames,
            cuts: !self.no_cuts,
            quality: self.quality.into(),
            timing,
            dedup: self.dedup.options(),
            gap_cut: self.gap_cut,
            ..PlanOptions::default()
        };
        opts.validate()?;
        Ok(opts)
    }
}

/// Runs `brushflow plan`.
pub fn run_plan(args: PlanArgs) -> Result<()> {
    let opts = args.options()?;
    let args = &args;
    if args.input.as_os_str() == "-" {
        return Err(Error::bad_option(
            "plan",
            "needs a file or folder input (every segment reads the source again), not stdin",
        ));
    }
    let sopts = SourceOptions {
        sequence_rate: args.input_fps,
        warnings: !args.quiet,
        ..SourceOptions::default()
    };
    let source = open_source(&args.input, &sopts)?;
    let plan = plan_source(source, &opts)?;
    let text = plan.to_json();
    if args.json.as_os_str() == "-" {
        println!("{text}");
    } else {
        io::write_atomic(&args.json, text.as_bytes())?;
    }
    if !args.quiet {
        eprintln!(
            "brushflow: plan: {} source frames -> {} segments ({} at scene cuts, {} cuts found) -> {} output frames{}",
            plan.source_frames,
            plan.segments.len(),
            plan.segments.iter().filter(|s| s.at_cut).count(),
            plan.cuts.len(),
            plan.output_frames,
            if args.json.as_os_str() == "-" {
                String::new()
            } else {
                format!(" in {}", args.json.display())
            }
        );
    }
    Ok(())
}
