//! The real-time layer shared by `live` and `bench`: the latency controller and its quality
//! ladder, the run statistics, the capture thread, and paced sources. It drives the pipeline
//! ([`crate::pipeline`]) and is driven by the top-level runs ([`crate::live`],
//! [`crate::bench`]). No paper equation lives here.

pub mod capture;
pub mod controller;
pub mod ladder;
pub mod pacing;
pub mod stats;
