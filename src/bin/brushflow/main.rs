//! The `brushflow` binary: parses the command line ([`args`]) and runs the library. Errors
//! print their cause chain; a closed output pipe ends quietly. clap, indicatif and ctrlc are
//! used here only (the `cli` feature).

mod args;
mod interp;
mod stream;
mod term;
mod tools;

use std::process::ExitCode;

use clap::Parser;

/// Mesa's Vulkan drivers print "XDG_RUNTIME_DIR is invalid or not set" on stderr when the
/// `auto` backend probes GPU adapters in a session without a runtime folder (CI, cron, ssh).
/// Before any thread exists, point them at a private 0700 folder so stderr stays ours.
#[cfg(unix)]
fn ensure_runtime_dir() {
    use std::os::unix::fs::DirBuilderExt;
    let valid = std::env::var_os("XDG_RUNTIME_DIR")
        .map(std::path::PathBuf::from)
        .is_some_and(|p| p.is_absolute() && p.is_dir());
    if valid {
        return;
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    let dir = std::env::temp_dir().join(format!("brushflow-runtime-{user}"));
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    if dir.is_dir() {
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

#[cfg(not(unix))]
fn ensure_runtime_dir() {}

fn main() -> ExitCode {
    ensure_runtime_dir();
    // Frame-sized buffers are freed and allocated again for every pair: keep them in the
    // process instead of faulting them in anew (see `brushflow::alloc`).
    brushflow::alloc::retain_freed_memory();
    let cli = args::Cli::parse();
    match args::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        // `| head`, a closed player: the reader is gone, which is a normal end.
        Err(e) if e.is_broken_pipe() => ExitCode::SUCCESS,
        Err(e) => {
            let mut shown = e.to_string();
            eprintln!("error: {shown}");
            let mut cause = std::error::Error::source(&e);
            while let Some(c) = cause {
                let text = c.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                }
                shown = text;
                cause = c.source();
            }
            match e {
                brushflow::Error::Interrupted { .. } | brushflow::Error::Cancelled { .. } => {
                    ExitCode::from(130)
                }
                _ => ExitCode::FAILURE,
            }
        }
    }
}
