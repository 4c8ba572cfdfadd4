//! Embedding brushflow: push frames from your own code, pull interpolated frames.
//!
//! `cargo run --release --example embed` doubles the frame rate of the bundled demo clip with
//! the push/pull API and prints each output frame's time and mean brightness. The same
//! `Interpolator` drives the command line.

use brushflow::frame::Frame;
use brushflow::interp::{InterpOptions, Interpolator, Push, Timing};
use brushflow::io::demo::demo_source;
use brushflow::io::Source;

fn main() -> brushflow::Result<()> {
    let source = demo_source()?;
    let opts = InterpOptions {
        timing: Timing::Factor(2),
        ..InterpOptions::default()
    };
    let mut interp = Interpolator::new(&opts, source.info().rate)?;
    let show = |f: &Frame| {
        let mean =
            f.rgb.as_raw().iter().map(|&v| v as f64).sum::<f64>() / f.rgb.as_raw().len() as f64;
        println!(
            "output {:3}  t = {:>6} s  mean {:.2}",
            f.index,
            f.pts.to_string(),
            mean
        );
    };
    for frame in source {
        let mut frame = frame?;
        // Push; when the pipeline is full, pull one frame and try again.
        while let Push::Full(back) = interp.push(frame)? {
            frame = back;
            if let Some(out) = interp.pull()? {
                show(&out);
            }
        }
        // Take whatever is ready without waiting.
        while let Some(out) = interp.try_pull()? {
            show(&out);
        }
    }
    interp.finish();
    while let Some(out) = interp.pull()? {
        show(&out);
    }
    // The iterator form does the same in one line:
    let n = Interpolator::new(&opts, demo_source()?.info().rate)?
        .frames(demo_source()?)
        .count();
    println!("iterator adapter: {n} frames");
    Ok(())
}
