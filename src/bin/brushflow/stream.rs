//! The streaming subcommands: `live`, `bench` and `devices`.

use std::path::PathBuf;

use brushflow::bench::BenchOptions;
use brushflow::frame::Rational;
use brushflow::io::v4l2;
use brushflow::live::LiveOptions;
use brushflow::pipeline::StopFlag;
use brushflow::Result;
use clap::Args;

use crate::args::{parse_backend, parse_rate, DedupArg};
use crate::term;

/// `brushflow live`.
#[derive(Debug, Args)]
pub struct LiveArgs {
    /// Source: /dev/videoN (V4L2 capture), a .y4m file, `-` (y4m on stdin), an image folder or a
    /// video ffmpeg reads.
    #[arg(short, long, value_name = "PATH|-")]
    pub input: PathBuf,
    /// Sink: `-` (y4m on stdout), a .y4m file, a folder, or a video file.
    #[arg(short, long, value_name = "PATH|-", default_value = "-")]
    pub output: PathBuf,
    /// Pace a file source at its frame rate (stands in for a camera).
    #[arg(long)]
    pub realtime: bool,
    /// End-to-end latency budget (ms).
    #[arg(long, value_name = "MS", default_value_t = 66.0)]
    pub budget_ms: f64,
    /// Output frames per source interval.
    #[arg(long, default_value_t = 2)]
    pub factor: u32,
    /// Pin one quality level (no controller).
    #[arg(long, value_name = "NAME")]
    pub level: Option<String>,
    /// V4L2 capture size, WxH (e.g. 640x480).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// V4L2 pixel format: YUYV, NV12, RGB3 (RGB24) or MJPG.
    #[arg(long, value_name = "FOURCC")]
    pub format: Option<String>,
    /// Frame rate of an image-folder input.
    #[arg(long, value_name = "R", default_value = "24", value_parser = parse_rate)]
    pub input_fps: Rational,
    /// Held frames: `auto` interpolates through repeated drawings (their outputs wait for the
    /// next drawing, at most 3 source frames), `off` treats every frame as distinct.
    #[arg(long, value_enum, default_value_t = DedupArg::Auto)]
    pub dedup: DedupArg,
    /// A timestamp step larger than this many nominal frame intervals is a cut (0 = never).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub gap_cut: u64,
    /// No summary.
    #[arg(short, long)]
    pub quiet: bool,
    /// Compute backend of the composite levels: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    pub backend: brushflow::gpu::Backend,
    /// Print every step of the latency controller with its reason to stderr (also on with
    /// BRUSHFLOW_TRACE_CONTROLLER set).
    #[arg(long)]
    pub trace: bool,
    /// Folder output: replace an existing non-empty folder (swapped in by rename at the end).
    #[arg(long)]
    pub overwrite: bool,
    /// Damaged input frames do not stop the stream: each is replaced by the frame before it (a
    /// held frame) or, from ffmpeg, kept as decoded, with a warning; counted in the summary.
    #[arg(long)]
    pub keep_going: bool,
}

/// Runs `brushflow live`.
pub fn run_live(a: LiveArgs) -> Result<()> {
    if !v4l2::is_device_path(&a.input) {
        term::refuse_terminal_stdin(&a.input, "")?;
    }
    term::refuse_terminal_stdout(&a.output)?;
    let stop = StopFlag::default();
    term::stop_on_ctrl_c(&stop, None);
    brushflow::live::run_live(&LiveOptions {
        input: a.input,
        output: a.output,
        realtime: a.realtime,
        budget_ms: a.budget_ms,
        factor: a.factor,
        level: a.level,
        size: a.size,
        format: a.format,
        input_fps: a.input_fps,
        dedup: a.dedup.options(),
        gap_cut: a.gap_cut,
        quiet: a.quiet,
        backend: a.backend,
        trace: trace(a.trace),
        overwrite: a.overwrite,
        keep_going: a.keep_going,
        stop,
    })
}

/// `brushflow bench`: latency and throughput of the pipeline (see `brushflow::bench`).
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Source: an image folder, a .y4m file or a video (loaded once, then looped back and forth).
    #[arg(short, long, value_name = "PATH")]
    pub input: PathBuf,
    /// Pace the source: frames arrive at --fps-in.
    #[arg(long)]
    pub realtime: bool,
    /// Input frame rate (default: the source's).
    #[arg(long, value_name = "R", value_parser = parse_rate)]
    pub fps_in: Option<Rational>,
    /// End-to-end latency budget in milliseconds (enables the controller unless --level).
    #[arg(long, value_name = "MS")]
    pub budget_ms: Option<f64>,
    /// Output frames per source interval.
    #[arg(long, default_value_t = 2)]
    pub factor: u32,
    /// Seconds to run.
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// Pin one quality level (composite-balanced, composite-fast,
    /// composite-half, repeat): no controller.
    #[arg(long, value_name = "NAME")]
    pub level: Option<String>,
    /// Run the stages one after another on one thread (the overlap baseline).
    #[arg(long)]
    pub serial: bool,
    /// Under a budget, do not replace frames that are late for their deadline by their
    /// stand-ins (for comparisons: late frames then go out late and count as misses).
    #[arg(long)]
    pub no_stand_ins: bool,
    /// Use only the first N source frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<usize>,
    /// Frame rate of an image-folder input.
    #[arg(long, value_name = "R", default_value = "24", value_parser = parse_rate)]
    pub input_fps: Rational,
    /// Frames in flight between two stages (smaller: lower latency).
    #[arg(long, default_value_t = 1)]
    pub queue: usize,
    /// Write the JSON report here (`-`: stdout).
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Compute backend of the composite levels: auto, cpu or gpu (see `brushflow interp --help`).
    #[arg(long, default_value = "auto", value_parser = parse_backend)]
    pub backend: brushflow::gpu::Backend,
    /// Print every step of the latency controller with its reason to stderr (also on with
    /// BRUSHFLOW_TRACE_CONTROLLER set).
    #[arg(long)]
    pub trace: bool,
}

/// Runs `brushflow bench`.
pub fn run_bench(a: BenchArgs) -> Result<()> {
    brushflow::bench::run_bench(&BenchOptions {
        input: a.input,
        realtime: a.realtime,
        fps_in: a.fps_in,
        budget_ms: a.budget_ms,
        factor: a.factor,
        duration: a.duration,
        level: a.level,
        serial: a.serial,
        no_stand_ins: a.no_stand_ins,
        max_frames: a.max_frames,
        input_fps: a.input_fps,
        queue: a.queue,
        json: a.json,
        backend: a.backend,
        trace: trace(a.trace),
    })
    .map(|_| ())
}

/// Runs `brushflow devices`: V4L2 capture devices and GPU adapters.
pub fn run_devices() -> Result<()> {
    let devs = v4l2::list_devices()?;
    if devs.is_empty() {
        eprintln!("no V4L2 devices (/dev/video*) on this machine");
    }
    for d in devs {
        println!("{}\t{}", d.path.display(), d.name);
    }
    let adapters = brushflow::gpu::list_adapters();
    if adapters.is_empty() {
        eprintln!("no GPU adapters (no Vulkan, Metal or DX12 driver found)");
    }
    for a in adapters {
        println!("gpu\t{a}");
    }
    Ok(())
}

/// `--trace`, or `BRUSHFLOW_TRACE_CONTROLLER` set (its earlier spelling).
fn trace(flag: bool) -> bool {
    flag || std::env::var_os("BRUSHFLOW_TRACE_CONTROLLER").is_some()
}
