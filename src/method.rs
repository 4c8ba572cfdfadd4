//! The method contract: what the pipeline stages call for each keyframe, pair and output time
//! ([`Method`]), the frames and per-stream state those hooks see ([`Keyframe`], [`Pair`],
//! [`StreamState`]), the quality presets ([`Quality`]), and [`interpolate_pair`], which runs one
//! pair through a method without threads. Methods live in [`crate::methods`]; the stages that
//! call them in [`crate::pipeline`].

use std::any::Any;
use std::sync::Arc;

use crate::frame::{GrayF32, Rational, RgbF32};
use crate::{Error, Result};

/// Per-keyframe state made by [`Method::analyse`] (e.g. stroke fields), shared by two pairs.
pub type KeyState = Arc<dyn Any + Send + Sync>;
/// Per-pair state made by [`Method::flow`] (e.g. bidirectional flow and masks).
pub type PairState = Arc<dyn Any + Send + Sync>;

/// An analysed keyframe.
pub struct Keyframe {
    /// Source frame index.
    pub index: u64,
    /// Presentation time (seconds).
    pub pts: Rational,
    /// The f32 working form of the frame.
    pub image: Arc<RgbF32>,
    /// What [`Method::analyse`] returned for it.
    pub state: KeyState,
}

/// Two consecutive keyframes and what [`Method::flow`] computed for them.
pub struct Pair {
    /// The earlier keyframe (t = 0).
    pub k0: Arc<Keyframe>,
    /// The later keyframe (t = 1).
    pub k1: Arc<Keyframe>,
    /// What [`Method::flow`] returned.
    pub state: PairState,
}

/// Mutable state of one output stream, owned by the `synth` stage and handed to every
/// [`Method::synth`] call in output order (e.g. the previous output for temporal rigidity).
#[derive(Default)]
pub struct StreamState {
    slot: Option<Box<dyn Any + Send>>,
}

impl StreamState {
    /// The state of type `T`, created by `init` on first use (or when a different type was
    /// stored before).
    pub fn get_or_insert_with<T: Any + Send>(&mut self, init: impl FnOnce() -> T) -> &mut T {
        if !self.slot.as_ref().is_some_and(|s| s.is::<T>()) {
            self.slot = Some(Box::new(init()));
        }
        self.slot
            .as_mut()
            .and_then(|s| s.downcast_mut::<T>())
            .expect("slot holds T")
    }

    /// Forgets the stored state.
    pub fn clear(&mut self) {
        self.slot = None;
    }
}

/// An interpolation method: the per-keyframe, per-pair and per-frame work, called by the
/// pipeline stages of the same names. Implementations are shared between threads (`&self`
/// everywhere); each hook sees images of one size, shape (height, width, 3), values in [0, 1].
///
/// Call order for a stream: `analyse` for every keyframe in order; `flow(k0, k1)` for each
/// consecutive pair that has outputs between them; then `synth` and `post` for each output
/// time of that pair in increasing `t`, pairs in order. Errors are reported with the stage and
/// frame; a panic in a hook is caught and reported the same way.
pub trait Method: Send + Sync {
    /// The registry name (`blend`, ...).
    fn name(&self) -> &str;

    /// Stage A (`analyse`): per-keyframe analysis, cached for both pairs the keyframe is in.
    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        let _ = frame;
        Ok(Arc::new(()))
    }

    /// Stage B (`flow`): per-pair work (motion, masks).
    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        let _ = (k0, k1);
        Ok(Arc::new(()))
    }

    /// Stages C-E (`synth`): the in-between at `t` in (0, 1).
    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32>;

    /// Stage F (`post`): post-processing of a synthesized frame.
    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        let _ = (pair, t);
        Ok(img)
    }

    /// Whether the method interpolates an alpha channel through the `*_alpha` hooks below
    /// (default `false`: RGBA sources then lose their alpha, with one warning). A method that
    /// does gets, for keyframes with alpha, the colour premultiplied by the alpha.
    fn interpolates_alpha(&self) -> bool {
        false
    }

    /// Stage A for a keyframe with alpha: `premultiplied` is colour x alpha, `alpha` the
    /// straight alpha in [0, 1], shape (height, width). Default: [`Method::analyse`] of the
    /// premultiplied colour (the alpha is not kept).
    fn analyse_alpha(&self, premultiplied: &RgbF32, alpha: Arc<GrayF32>) -> Result<KeyState> {
        let _ = alpha;
        self.analyse(premultiplied)
    }

    /// Stages C-E for a pair of which at least one keyframe has alpha (a keyframe without
    /// counts as opaque): the premultiplied in-between and its alpha at `t`. Default: an
    /// error (only called when [`Method::interpolates_alpha`] is true).
    fn synth_alpha(
        &self,
        pair: &Pair,
        t: f64,
        stream: &mut StreamState,
    ) -> Result<(RgbF32, GrayF32)> {
        let _ = (pair, t, stream);
        Err(Error::bad_option(
            "alpha",
            format!("method `{}` does not interpolate alpha", self.name()),
        ))
    }

    /// Stage F for an RGBA in-between (premultiplied colour and alpha). Default:
    /// [`Method::post`] on the colour, the alpha unchanged.
    fn post_alpha(
        &self,
        pair: &Pair,
        img: RgbF32,
        alpha: GrayF32,
        t: f64,
    ) -> Result<(RgbF32, GrayF32)> {
        Ok((self.post(pair, img, t)?, alpha))
    }
}

/// Quality preset passed to the method. (A third, `Best`, was removed: on the dev set the
/// composite at it scored below `Balanced`; docs/TUNING.md, "Why there is no `best`".)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Quality {
    /// Fastest settings.
    Fast,
    /// The default trade-off.
    #[default]
    Balanced,
}

/// Runs one pair through a method directly (no threads): analyse both, flow, synth, post.
pub fn interpolate_pair(method: &dyn Method, a: &RgbF32, b: &RgbF32, t: f64) -> Result<RgbF32> {
    if a.dim() != b.dim() {
        return Err(Error::mismatch(
            "interpolate_pair",
            format!(
                "the two frames differ in size: {}x{} and {}x{}",
                a.dim().1,
                a.dim().0,
                b.dim().1,
                b.dim().0
            ),
        ));
    }
    if !(0.0..=1.0).contains(&t) || !t.is_finite() {
        return Err(Error::bad_option("t", format!("{t} is outside [0, 1]")));
    }
    let key = |index: u64, img: &RgbF32| -> Result<Arc<Keyframe>> {
        Ok(Arc::new(Keyframe {
            index,
            pts: Rational::from_int(index),
            image: Arc::new(img.clone()),
            state: method.analyse(img)?,
        }))
    };
    let (k0, k1) = (key(0, a)?, key(1, b)?);
    let state = method.flow(&k0, &k1)?;
    let pair = Pair { k0, k1, state };
    let img = method.synth(&pair, t, &mut StreamState::default())?;
    method.post(&pair, img, t)
}
