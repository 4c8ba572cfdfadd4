//! The interpolation methods and the one way to build them.
//!
//! [`MethodSpec`] says what to build (kind, quality, ablations, model file, backend) and
//! [`MethodSpec::build`] makes the [`Method`](crate::method::Method): `composite` (the product,
//! [`Composite`]), `learned` (`composite` refined by the network, [`Learned`]), `prior` (the
//! motion prior's own in-between, [`PriorMethod`]), and the baselines `warp` and `blend`
//! ([`Blend`]). [`StrokeRecorder`] wraps any of them to record the stroke targets of each
//! in-between (`interp --strokes DIR`). A new method is a file here, a [`MethodKind`]
//! variant, a [`METHODS`] entry and one arm of [`MethodSpec::build`].

mod blend;
mod composite;
mod learned;
mod prior;
mod spec;
mod strokes_svg;

pub use blend::Blend;
pub use composite::{Composite, CompositeOptions, KeyAnalysis, KeyAnalysisAlpha, PairAnalysis};
pub use learned::{inputs_for, refined_context, unet_inputs_for, unet_inputs_with, Learned};
pub use prior::PriorMethod;
pub use spec::{MethodInfo, MethodKind, MethodSpec, METHODS};
pub use strokes_svg::{interpolate_pair_with_strokes, strokes_svg, StrokeRecord, StrokeRecorder};
