//! `brushflow eval` before the subcommand is wired into the binary: the same arguments.
//!
//! cargo run --release --example metrics_eval -- --triplets ../shared/data/dev/triplets --method blend

use clap::Parser;

#[derive(Parser)]
#[command(about = "Score predictions against ground truth (brushflow eval)")]
struct Cli {
    #[command(flatten)]
    eval: brushflow::metrics::EvalArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match brushflow::metrics::run_eval_cli(&cli.eval, &Default::default()) {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
