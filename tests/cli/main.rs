//! Tests that run the `brushflow` binary: `interp` file to file and pipes, damaged inputs and
//! all-or-nothing outputs, the GPU backend flag,
//! `plan`, and the user scenarios (alpha, audio, containers, held frames, bit depth, segments,
//! variable frame rate). One test binary, one module per area; the helpers are in tests/support.

#[macro_use]
#[path = "../support/mod.rs"]
mod support;

mod bad_inputs;
mod cli_interp;
mod cli_strokes;
mod faults;
mod gpu_cli;
mod plan_cuts;
mod users_alpha;
mod users_audio;
mod users_container;
mod users_dedup;
mod users_depth;
mod users_segments;
mod users_vfr;
