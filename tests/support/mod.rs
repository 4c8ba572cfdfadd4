//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

#[macro_use]
pub mod gpu;
pub mod cli;

/// The `../shared` folder beside the repository, if present.
///
/// Tests that need it call this and return early (printing why) when it is missing; under
/// `CI=true` a missing `../shared` is a failure instead, since CI always has it.
pub fn shared_dir() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared");
    if p.join("data/dev").is_dir() {
        return Some(p);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "CI=true but ../shared/data/dev is missing at {}",
            p.display()
        );
    }
    // Written to the stderr handle directly (not `eprintln!`), so the test harness's output
    // capture does not hide the reason.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIP: ../shared/data/dev not found beside the repository (the project's shared \
         folder: put it beside the checkout); test skipped"
    );
    None
}

/// `../shared/data/dev`, or None (see [`shared_dir`]).
pub fn dev_dir() -> Option<PathBuf> {
    shared_dir().map(|p| p.join("data/dev"))
}

/// Macro: `let dev = require_dev!();` returns from the test when the dev data is absent.
#[macro_export]
macro_rules! require_dev {
    () => {
        match crate::support::dev_dir() {
            Some(d) => d,
            None => return,
        }
    };
}

/// True when `models/vgg16_gram.onnx` (the style network: built, not committed) exists. When it
/// does not, prints one SKIP line for the style parts of the calling test; under `CI=true` its
/// absence is a failure (CI builds it).
pub fn style_net_built() -> bool {
    let opts = brushflow::metrics::nets::NetOptions::default();
    let path = opts
        .models_dir
        .join(brushflow::metrics::nets::VGG_GRAM_FILE);
    if path.is_file() {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "CI=true but {} is missing (.ci/run builds it)",
            path.display()
        );
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIP: {} not built (pip install -r models/export/requirements.txt && bash \
         models/export/make_vgg16_gram.sh); style checks skipped",
        path.display()
    );
    false
}

/// True when ffmpeg and ffprobe run; under CI=true their absence is a failure.
pub fn have_ffmpeg() -> bool {
    let ok = |p: &str| {
        Command::new(p)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if ok("ffmpeg") && ok("ffprobe") {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but ffmpeg/ffprobe is not on PATH (.ci/run installs it)");
    }
    let _ = std::io::Write::write_all(
        &mut std::io::stderr(),
        b"SKIP: ffmpeg/ffprobe not on PATH (apt-get install ffmpeg); test skipped\n",
    );
    false
}

/// The built set of the motion prior's pieces at `size` (`320x192`: `models/prior/320x192`),
/// or None. When it is not built, prints one SKIP line for the calling test; under `CI=true`
/// its absence is a failure (CI builds it).
pub fn prior_set(size: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(brushflow::model::prior::PRIOR_DIR)
        .join(size);
    if dir.join("pieces.json").is_file() && dir.join("block4.onnx").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "CI=true but the motion prior's pieces are missing at {} (.ci/run builds them)",
            dir.display()
        );
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIP: {} not built (pip install -r models/export/requirements.txt && bash \
         training/prior/make_prior_onnx.sh); motion prior checks skipped",
        dir.display()
    );
    None
}
