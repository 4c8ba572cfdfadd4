//! Tests that run the `brushflow` binary: `interp` file to file and pipes, the GPU backend flag,
//! `plan`, and the user scenarios (alpha, audio, containers, held frames, bit depth, segments,
//! variable frame rate). One test binary, one module per area; the helpers are in tests/common,
//! tests/gpu_support and tests/users_common.

#[macro_use]
#[path = "../common/mod.rs"]
mod common;
#[macro_use]
#[path = "../gpu_support/mod.rs"]
mod gpu_support;
#[macro_use]
#[path = "../users_common/mod.rs"]
mod users_common;

mod cli_interp;
mod gpu_cli;
mod plan_cuts;
mod users_alpha;
mod users_audio;
mod users_container;
mod users_dedup;
mod users_depth;
mod users_segments;
mod users_vfr;
