//! The command line: the one flat [`Command`] enum, the value types the subcommands share, and
//! the dispatch. Each command group's arguments and its translation into library options live in
//! their own file ([`crate::interp`], [`crate::tools`], [`crate::stream`]).

use brushflow::frame::Rational;
use brushflow::gpu::Backend;
use brushflow::interp::Quality;
use brushflow::Result;
use clap::{Parser, Subcommand, ValueEnum};

/// brushflow: frame interpolation for stylized video that keeps brushstrokes sharp.
#[derive(Debug, Parser)]
#[command(name = "brushflow", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Interpolate a video or image sequence (or one pair of images) to a higher frame rate.
    Interp(crate::interp::InterpArgs),
    /// Dense optical flow between two images (Middlebury .flo, colour-wheel view, masks).
    Flow(crate::tools::FlowArgs),
    /// Stroke analysis of one image: edges, direction, coherence, thickness, alpha, density,
    /// entropy as PNGs, Bezier contours as SVG, a summary JSON.
    Analyze(crate::tools::AnalyzeArgs),
    /// Quality and temporal metrics of a method's (or another program's) in-betweens against
    /// ground truth: `--triplets DIR` or `--sequences DIR`.
    Eval(crate::tools::EvalArgs),
    /// Split a source into frame-exact segments for batch runs across processes or machines
    /// (JSON: each segment's `--start/--frames` and its output frame range), borders at scene
    /// cuts where one is near.
    Plan(crate::tools::PlanArgs),
    /// Training tool: the learned method's network inputs and training targets of a triplet
    /// folder as .npy files (read by training/, see training/README.md).
    Dataset(crate::tools::DatasetArgs),
    /// Live upsampling: V4L2 capture or a paced file to y4m on stdout (or a file) under a
    /// latency budget.
    Live(crate::stream::LiveArgs),
    /// Latency and throughput of the pipeline on this machine (per stage, end to end, levels,
    /// RSS), as a table and JSON.
    Bench(crate::stream::BenchArgs),
    /// List V4L2 capture devices and GPU adapters.
    Devices,
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Interp(a) => crate::interp::run_interp(&a),
        Command::Flow(a) => crate::tools::run_flow(a),
        Command::Analyze(a) => crate::tools::run_analyze(a),
        Command::Eval(a) => crate::tools::run_eval(a),
        Command::Plan(a) => crate::tools::run_plan(a),
        Command::Dataset(a) => crate::tools::run_dataset(a),
        Command::Live(a) => crate::stream::run_live(a),
        Command::Bench(a) => crate::stream::run_bench(a),
        Command::Devices => crate::stream::run_devices(),
    }
}

/// Parses a frame rate argument: N, N/D or a decimal, > 0.
pub fn parse_rate(s: &str) -> std::result::Result<Rational, String> {
    match Rational::parse(s) {
        Some(r) if !r.is_zero() => Ok(r),
        _ => Err(format!(
            "`{s}` is not a frame rate (expected N, N/D or a decimal, > 0, e.g. 60 or 24000/1001)"
        )),
    }
}

/// Parses a size argument `WxH` (both > 0, at most 16384) as (width, height).
pub fn parse_size(s: &str) -> std::result::Result<(usize, usize), String> {
    let bad = || format!("`{s}` is not a size (expected WxH, e.g. 320x192, each 1..=16384)");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (usize, usize) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Parses `--backend`.
pub fn parse_backend(s: &str) -> Result<Backend> {
    Backend::parse(s)
}

/// `--quality` values (the library's [`Quality`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum QualityArg {
    /// Fastest settings.
    Fast,
    /// The default trade-off.
    #[default]
    Balanced,
}

impl From<QualityArg> for Quality {
    fn from(q: QualityArg) -> Quality {
        match q {
            QualityArg::Fast => Quality::Fast,
            QualityArg::Balanced => Quality::Balanced,
        }
    }
}

/// `--dedup` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DedupArg {
    /// Detect held frames and interpolate through them (default).
    Auto,
    /// Every source frame is distinct.
    Off,
}

impl DedupArg {
    /// The dedup options this value stands for.
    pub fn options(self) -> Option<brushflow::pipeline::DedupOptions> {
        match self {
            DedupArg::Auto => Some(brushflow::pipeline::DedupOptions::default()),
            DedupArg::Off => None,
        }
    }
}

/// The timeline plan of the command-line flags (see [`brushflow::pipeline::Timeline`]).
pub fn timeline_plan(
    dedup: DedupArg,
    gap_cut: u64,
    start: Option<u64>,
    frames: Option<u64>,
    rate: Rational,
) -> Result<brushflow::pipeline::Timeline> {
    let segment = match (start, frames) {
        (None, None) => None,
        (s, Some(m)) => Some(brushflow::pipeline::Span {
            start: s.unwrap_or(0),
            frames: m,
        }),
        (Some(_), None) => return Err(brushflow::Error::bad_option("--start", "needs --frames M")),
    };
    brushflow::pipeline::Timeline::of(dedup.options(), gap_cut, segment, rate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn eval(args: &[&str]) -> std::result::Result<crate::tools::EvalArgs, clap::Error> {
        let all = ["brushflow", "eval"].iter().chain(args).copied();
        match Cli::try_parse_from(all)?.command {
            Command::Eval(e) => Ok(e),
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn eval_arguments_parse_and_conflict() {
        Cli::command().debug_assert();
        let ok = eval(&["--triplets", "d", "--pred", "p", "--json", "o"]).unwrap();
        assert_eq!(ok.eval.triplets, Some(std::path::PathBuf::from("d")));
        assert_eq!(ok.eval.pred, Some(std::path::PathBuf::from("p")));
        assert!(eval(&["--triplets", "a", "--sequences", "b"]).is_err());
        assert!(eval(&["--triplets", "a", "--method", "m", "--pred", "p"]).is_err());
        assert!(eval(&["--method", "blend"]).is_err());
    }
}

/// The folder of the shipped networks when `$BRUSHFLOW_MODELS` names one (see models/README.md);
/// `None`: the library's default.
pub fn models_env() -> Option<std::path::PathBuf> {
    std::env::var_os("BRUSHFLOW_MODELS").map(std::path::PathBuf::from)
}

/// The method the `--method`, `--quality`, `--ablate`, `--model` and `--backend` flags ask for.
pub fn method_spec(
    method: &str,
    quality: Quality,
    ablate: &str,
    model: Option<&std::path::Path>,
    backend: Backend,
    quiet: bool,
) -> Result<brushflow::MethodSpec> {
    let kind = brushflow::MethodKind::parse(method)?;
    let spec = brushflow::MethodSpec {
        kind,
        quality,
        ablate: brushflow::synth::Ablate::parse(ablate)?,
        model: model.map(std::path::Path::to_path_buf),
        models_dir: models_env(),
        backend,
        quiet,
    };
    // An empty list ("," included) switches nothing off, but is still only for `composite`.
    if !ablate.is_empty() && kind != brushflow::MethodKind::Composite {
        return Err(brushflow::Error::NotApplicable {
            option: "--ablate",
            applies_to: "composite",
            method: kind.name(),
        });
    }
    spec.validate()?;
    Ok(spec)
}
