//! Stage [B]: dense optical flow (DIS-style), occlusion, motion-boundary and motion-heatmap masks.

mod field;
pub use field::FlowField;
