//! Stage [F]: post-processing of a synthesized frame (paper II.E, eq. 23-25).
//!
//! Takes the synthesized in-between I_gen, the two keyframes and t; gives the final frame:
//! [`antialias`] smooths jagged high-contrast edges with a bilateral 1-D filter across the edge
//! (eq. 23-24), leaving flat areas bit-identical; [`histogram_match`] corrects local tonal drift
//! in YCbCr on overlapping 64x64 blocks against the keyframes' distributions weighted by
//! (1 - t, t) (eq. 25), block mappings blended bilinearly between block centres so no seams
//! appear. [`postprocess`] runs both, in that order.

mod antialias;
mod histmatch;

pub use antialias::{antialias, antialias_reference};
pub use histmatch::histogram_match;

use crate::error::{Error, Result};
use crate::frame::RgbF32;

/// Options of the post stage; plain fields, checked by [`PostOptions::validate`].
#[derive(Clone, Debug, PartialEq)]
pub struct PostOptions {
    /// Run the edge-direction anti-aliasing (eq. 23-24).
    pub aa: bool,
    /// Spatial sigma of eq. 24, px (paper: 1.2).
    pub sigma_s: f32,
    /// Colour sigma of eq. 24, [0, 1] units (paper: 0.05).
    pub sigma_c: f32,
    /// Sobel luma gradient magnitude (contrast units, a step of height c gives about c) above
    /// which a pixel is filtered; below it the pixel is left unchanged.
    pub aa_threshold: f32,
    /// Largest half-length of the 1-D neighbourhood, px (reached at full contrast).
    pub aa_max_len: usize,
    /// Run the local histogram matching (eq. 25). Off by default: on the dev triplets it lowers
    /// PSNR and raises LPIPS (see the synth report); [`PostOptions::with_histmatch`] turns it on.
    pub histmatch: bool,
    /// Block side, px (paper: 64).
    pub block: usize,
    /// Block overlap ratio in [0, 1) (paper: 0.25).
    pub overlap: f32,
    /// Histogram bins per channel.
    pub bins: usize,
    /// Blend of the matched value with the input, in [0, 1] (1 = full eq. 25 mapping).
    pub hist_strength: f32,
    /// Which kernel forms run (default: the best this CPU has).
    pub cpu: crate::cpu::CpuLevel,
}

impl Default for PostOptions {
    fn default() -> Self {
        PostOptions {
            aa: true,
            sigma_s: 1.2,
            sigma_c: 0.05,
            aa_threshold: 0.1,
            aa_max_len: 3,
            histmatch: false,
            block: 64,
            overlap: 0.25,
            bins: 64,
            hist_strength: 1.0,
            cpu: crate::cpu::CpuLevel::detect(),
        }
    }
}

impl PostOptions {
    /// The default with local histogram matching switched on.
    pub fn with_histmatch() -> Self {
        PostOptions {
            histmatch: true,
            ..PostOptions::default()
        }
    }
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::bad_option("post option", what));
        if !(self.sigma_s > 0.0 && self.sigma_s.is_finite()) {
            return bad("sigma_s (expected > 0)");
        }
        if !(self.sigma_c > 0.0 && self.sigma_c.is_finite()) {
            return bad("sigma_c (expected > 0)");
        }
        if !(self.aa_threshold >= 0.0 && self.aa_threshold.is_finite()) {
            return bad("aa_threshold (expected >= 0)");
        }
        if !(1..=16).contains(&self.aa_max_len) {
            return bad("aa_max_len (expected 1 ..= 16)");
        }
        if !(8..=4096).contains(&self.block) {
            return bad("block (expected 8 ..= 4096)");
        }
        if !(0.0..0.9).contains(&self.overlap) {
            return bad("overlap (expected 0 ..< 0.9)");
        }
        if !(4..=1024).contains(&self.bins) {
            return bad("bins (expected 4 ..= 1024)");
        }
        if !(0.0..=1.0).contains(&self.hist_strength) {
            return bad("hist_strength (expected 0 ..= 1)");
        }
        Ok(())
    }
}

pub(crate) fn check_rgb(name: &str, a: &RgbF32) -> Result<(usize, usize)> {
    let (h, w, c) = a.dim();
    if c != 3 || w == 0 || h == 0 {
        return Err(Error::mismatch(
            "post",
            format!("{name} is {w}x{h}x{c}, expected a non-empty RGB image"),
        ));
    }
    Ok((w, h))
}

/// Anti-aliasing then local histogram matching, each as enabled in `opts`.
pub fn postprocess(
    img: &RgbF32,
    i0: &RgbF32,
    i1: &RgbF32,
    t: f32,
    opts: &PostOptions,
) -> Result<RgbF32> {
    opts.validate()?;
    let aa = if opts.aa {
        antialias(img, opts)?
    } else {
        img.clone()
    };
    if opts.histmatch {
        histogram_match(&aa, i0, i1, t, opts)
    } else {
        Ok(aa)
    }
}
