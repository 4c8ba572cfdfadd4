//! brushflow: a streaming frame interpolator for stylized video.
//!
//! Given keyframes I0 and I1, brushflow synthesizes in-between frames I_t, t in (0, 1), that keep
//! brushstrokes sharp, in place and flicker-free. The data flow follows `DESIGN.md`:
//! [`strokes`] (stage A), [`flow`] (stage B), [`synth`] (stages C-E), [`post`] (stage F), run by
//! the staged [`pipeline`] behind the push/pull [`Interpolator`](crate::interp::Interpolator) API.

pub mod alloc;
pub mod bench;
pub mod cpu;
pub mod dataset;
pub mod error;
pub mod flow;
pub mod frame;
pub mod gpu;
pub mod interp;
pub mod io;
pub mod live;
pub mod method;
pub mod methods;
pub mod metrics;
pub mod model;
pub mod os;
pub mod pipeline;
pub mod post;
pub mod realtime;
mod scratch;
pub mod segments;
mod simd;
pub mod strokes;
pub mod synth;

pub use error::{Error, Result};
pub use frame::Frame;
pub use interp::{InterpOptions, Interpolator};
pub use method::Quality;
pub use methods::{MethodKind, MethodSpec};
