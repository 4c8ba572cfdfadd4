//! The process's terminal and signals: Ctrl-C / SIGTERM handling and the refusals to read video
//! from, or write it to, a terminal. Set up once per command, here only.

use std::io::IsTerminal;
use std::path::Path;

use brushflow::pipeline::StopFlag;
use brushflow::{Error, Result};

/// First Ctrl-C / SIGTERM: stop intake and finish the frames in flight (saying so with `note`
/// when given). Second: exit now, removing the temporary outputs first (outputs are only ever
/// complete files and folders).
pub fn stop_on_ctrl_c(stop: &StopFlag, note: Option<&'static str>) {
    let stop = stop.clone();
    // A second installation in one process fails harmlessly.
    let _ = ctrlc::set_handler(move || {
        if stop.is_stopped() {
            // Exit skips the outputs' destructors: remove their temporary files and folders.
            brushflow::io::remove_partial_outputs();
            std::process::exit(130);
        }
        if let Some(n) = note {
            eprintln!("{n}");
        }
        stop.stop();
    });
}

/// `--input -` with a terminal on stdin is a mistake: say how to pipe a stream in (`example`
/// follows the message).
pub fn refuse_terminal_stdin(input: &Path, example: &str) -> Result<()> {
    if input.as_os_str() == "-" && std::io::stdin().is_terminal() {
        return Err(Error::bad_option(
            "--input -",
            format!("reads y4m from stdin, but stdin is a terminal: pipe a stream in{example}"),
        ));
    }
    Ok(())
}

/// y4m on stdout (`--output -`) to a terminal is refused.
pub fn refuse_terminal_stdout(output: &Path) -> Result<()> {
    if output.as_os_str() == "-" && std::io::stdout().is_terminal() {
        return Err(Error::bad_option("--output", 
            "refusing to write y4m video to a terminal: pipe it (e.g. `| mpv -`) or give --output PATH",
        ));
    }
    Ok(())
}

/// True when stderr is a terminal (progress bars and notes go there).
pub fn stderr_is_terminal() -> bool {
    std::io::stderr().is_terminal()
}
