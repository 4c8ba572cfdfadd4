//! `prior`: the motion prior's own in-between (RIFE 4.2x IFNet as tract pieces + the Rust glue,
//! [`crate::model::prior`]), with no composite and no post-processing, so the prior can be
//! evaluated on its own and compared with the `rife4_torch` peer.

use std::path::Path;

use crate::frame::RgbF32;
use crate::method::{Method, Pair, Quality, StreamState};
use crate::model::prior::Prior;
use crate::Result;

/// `prior`: the in-between of the motion prior alone.
pub struct PriorMethod {
    prior: Prior,
    scale: f64,
}

impl PriorMethod {
    /// Opens the pieces under `prior_dir` (`models/prior`). `Fast` runs the prior at scale 0.5
    /// (blocks at 1/32 .. 1/2 of the frame), `Balanced` and `Best` at scale 1.0 (the peer's).
    pub fn open(prior_dir: &Path, quality: Quality) -> Result<Self> {
        Ok(PriorMethod {
            prior: Prior::open(prior_dir)?,
            scale: Self::scale_for(quality),
        })
    }

    /// The prior's scale at a quality preset.
    pub fn scale_for(quality: Quality) -> f64 {
        match quality {
            Quality::Fast => 0.5,
            Quality::Balanced => 1.0,
        }
    }

    /// The loaded prior.
    pub fn prior(&self) -> &Prior {
        &self.prior
    }
}

impl Method for PriorMethod {
    fn name(&self) -> &str {
        "prior"
    }

    fn synth(&self, pair: &Pair, t: f64, _stream: &mut StreamState) -> Result<RgbF32> {
        let (a, b) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
        if t <= 0.0 {
            return Ok(a.clone());
        }
        if t >= 1.0 {
            return Ok(b.clone());
        }
        let out = self.prior.run(a, b, t, self.scale)?;
        Ok(out.image.mapv_into(|v| v.clamp(0.0, 1.0)))
    }
}
