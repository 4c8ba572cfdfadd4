//! The analysis, evaluation and planning subcommands of the `brushflow` binary (`flow`,
//! `analyze`, `eval`, `plan`), flattened into the main command enum of [`crate::io::cli`]. Each is a thin client of
//! its module's library entry point; `eval --method` predictions run the registered
//! [`Method`](crate::interp::Method)s through [`interpolate_pair`].

use std::sync::Arc;

use clap::Subcommand;

use crate::flow::{self, FlowOptions};
use crate::frame::{GrayF32, RgbF32};
use crate::interp::{interpolate_pair, Method, Quality};
use crate::metrics::eval::{run_eval_cli, EvalArgs, EvalHooks};
use crate::strokes::{self, StrokeOptions};
use crate::{Error, Result};

/// Tool subcommands.
#[derive(Debug, Subcommand)]
pub enum ToolCommand {
    /// Dense optical flow between two images (Middlebury .flo, colour-wheel view, masks).
    Flow(flow::cli::FlowArgs),
    /// Stroke analysis of one image: edges, direction, coherence, thickness, alpha, density,
    /// entropy as PNGs, Bezier contours as SVG, a summary JSON.
    Analyze(strokes::cli::AnalyzeArgs),
    /// Quality and temporal metrics of a method's (or another program's) in-betweens against
    /// ground truth: `--triplets DIR` or `--sequences DIR`.
    Eval(EvalCmd),
    /// Split a source into frame-exact segments for batch runs across processes or machines
    /// (JSON: each segment's `--start/--frames` and its output frame range), borders at scene
    /// cuts where one is near.
    Plan(crate::plan::PlanArgs),
    /// Training tool: the learned method's network inputs and training targets of a triplet
    /// folder as .npy files (read by training/, see training/README.md).
    Dataset(crate::model::dataset::DatasetArgs),
}

/// `brushflow eval`: the metrics module's arguments plus the method's ablation switches.
#[derive(Debug, clap::Args)]
pub struct EvalCmd {
    #[command(flatten)]
    pub eval: EvalArgs,
    /// Steps of `composite` to switch off (comma-separated: stroke-targets, select, aa,
    /// histmatch, rigidity), for ablation studies.
    #[arg(long, value_name = "LIST", default_value = "")]
    pub ablate: String,
    /// ONNX file of `--method learned` (default: models/brushflow-refine-v1.onnx).
    #[arg(long, value_name = "FILE")]
    pub model: Option<std::path::PathBuf>,
    /// Compute backend of the method: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = crate::gpu::Backend::parse)]
    pub backend: crate::gpu::Backend,
}

/// Runs a tool subcommand.
pub fn run(cmd: ToolCommand) -> Result<()> {
    match cmd {
        ToolCommand::Flow(a) => flow::cli::run_flow_cli(&a),
        ToolCommand::Analyze(a) => strokes::cli::run_analyze_cli(&a),
        ToolCommand::Eval(a) => run_eval(a),
        ToolCommand::Plan(a) => crate::plan::run_plan_cli(&a),
        ToolCommand::Dataset(a) => crate::model::dataset::run_dataset(&a),
    }
}

fn parse_quality(q: Option<&str>) -> Result<Quality> {
    match q.unwrap_or("balanced") {
        "fast" => Ok(Quality::Fast),
        "balanced" => Ok(Quality::Balanced),
        "best" => Ok(Quality::Best),
        other => Err(Error::invalid(format!(
            "unknown quality `{other}` (expected fast, balanced or best)"
        ))),
    }
}

fn run_eval(mut a: EvalCmd) -> Result<()> {
    crate::gpu::set_process_backend(a.backend);
    crate::gpu::set_quiet(a.eval.quiet);
    if a.eval.method.is_none() && a.eval.pred.is_none() {
        a.eval.method = Some("composite".into());
    }
    let quality = parse_quality(a.eval.quality.as_deref())?;
    let method: Option<Arc<dyn Method>> = match &a.eval.method {
        Some(name) => Some(crate::interp::method_by_name_model(
            name,
            quality,
            &a.ablate,
            a.model.as_deref(),
        )?),
        None => None,
    };
    let predict = |i0: &RgbF32, i1: &RgbF32, t: f64| -> Result<RgbF32> {
        let m = method.as_ref().expect("predictor only used with --method");
        interpolate_pair(m.as_ref(), i0, i1, t)
    };
    let best = FlowOptions::from_name("best")?;
    let flow_fn = |x: &GrayF32, y: &GrayF32| flow::estimate_flow(x, y, &best, None);
    let sopts = StrokeOptions::default();
    let mask_fn = |img: &RgbF32| -> Result<ndarray::Array2<bool>> {
        let f = strokes::analyze(img, &sopts)?;
        Ok(crate::metrics::temporal::stroke_mask_from_fields(&f))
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
    run_eval_cli(&a.eval, &hooks).map(|_| ())
}
