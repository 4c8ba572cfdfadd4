//! Stage [A]: stroke analysis (paper section II.A, eq. 1-8).
//!
//! The shared data types are fixed here so the synthesis stage can code against them; the
//! analysis itself lives in the submodules.

use ndarray::Array2;

/// A cubic Bezier segment, control points P0..P3 as (x, y) in pixels (eq. 4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubicBezier {
    pub p: [[f32; 2]; 4],
}

/// A traced contour: a chain of cubic Bezier segments, end of one = start of the next.
#[derive(Clone, Debug, PartialEq)]
pub struct Contour {
    pub segments: Vec<CubicBezier>,
    /// True when the chain is a loop (last segment ends at the first one's start).
    pub closed: bool,
}

/// All stroke fields of one frame. Every array has shape (height, width).
#[derive(Clone, Debug)]
pub struct StrokeFields {
    pub width: usize,
    pub height: usize,
    /// Binary edge map E (1 = edge) from adaptive Canny.
    pub edges: Array2<u8>,
    /// Bezier contour set C.
    pub contours: Vec<Contour>,
    /// Direction field D: angle in radians of the dominant (stroke-crossing) gradient direction.
    pub direction: Array2<f32>,
    /// Structure-tensor coherence (l1 - l2) / (l1 + l2), 0 where flat.
    pub coherence: Array2<f32>,
    /// Thickness field T (Euclidean distance transform of the stroke mask), pixels.
    pub thickness: Array2<f32>,
    /// Local variance of Lab L (eq. 6).
    pub variance: Array2<f32>,
    /// Local Shannon entropy H of the gray-level histogram (eq. 7), bits.
    pub entropy: Array2<f32>,
    /// Transparency alpha = sigmoid(kappa1 (sigma - tau1)) (eq. 8).
    pub alpha: Array2<f32>,
    /// Density rho = H / H_max * alpha (eq. 8).
    pub density: Array2<f32>,
}
