//! `blend`: the cross-fade baseline `I_t = (1 - t) I0 + t I1`, for comparisons (not the product).

use std::sync::Arc;

use crate::frame::GrayF32;
use crate::frame::RgbF32;
use crate::method::{KeyState, Keyframe, Method, Pair, StreamState};
use crate::{Error, Result};

/// The cross-fade baseline: `I_t = (1 - t) I0 + t I1`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Blend;

impl Method for Blend {
    fn name(&self) -> &str {
        "blend"
    }

    fn synth(&self, pair: &Pair, t: f64, _stream: &mut StreamState) -> Result<RgbF32> {
        let t = t as f32;
        let (a, b) = (pair.k0.image.as_ref(), pair.k1.image.as_ref());
        if a.dim() != b.dim() {
            return Err(Error::mismatch(
                "blend",
                format!("keyframes differ in shape ({:?} vs {:?})", a.dim(), b.dim()),
            ));
        }
        Ok(ndarray::Zip::from(a)
            .and(b)
            .map_collect(|&x, &y| (1.0 - t) * x + t * y))
    }

    fn interpolates_alpha(&self) -> bool {
        true
    }

    fn analyse_alpha(&self, _premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        Ok(alpha)
    }

    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        // The premultiplied colour and the alpha cross-faded alike; no alpha = opaque.
        let img = self.synth(pair, t, stream)?;
        let (h, w, _) = pair.k0.image.dim();
        let alpha_of = |k: &Keyframe| {
            k.state
                .downcast_ref::<GrayF32>()
                .cloned()
                .unwrap_or_else(|| GrayF32::ones((h, w)))
        };
        let (a0, a1) = (alpha_of(&pair.k0), alpha_of(&pair.k1));
        let t = t as f32;
        let a = ndarray::Zip::from(&a0)
            .and(&a1)
            .map_collect(|&x, &y| (1.0 - t) * x + t * y);
        Ok((img, a))
    }
}
