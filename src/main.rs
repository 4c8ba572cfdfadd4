//! The `brushflow` binary: parses the command line and runs the library (see
//! `brushflow::io::cli`). Errors print their cause chain; a closed output pipe ends quietly.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = brushflow::io::cli::Cli::parse();
    match brushflow::io::cli::run(cli) {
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
                brushflow::Error::Interrupted { .. } => ExitCode::from(130),
                _ => ExitCode::FAILURE,
            }
        }
    }
}
