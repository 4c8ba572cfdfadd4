//! The element `brushflowinterp`: raw video in (RGB, RGBx, RGBA, I420, NV12), the same format
//! out at `factor` x the input rate (or the rate downstream fixes), source frames bit-exact and
//! in-betweens from brushflow. With `budget-ms` > 0 it runs under the latency controller and
//! quality ladder of `brushflow live`; QoS events from downstream step the ladder down.
//! `imp.rs` is the implementation, `pixels.rs` the buffer <-> frame conversions.

use gst::glib;
use gst::prelude::*;

mod imp;
pub mod pixels;

glib::wrapper! {
    /// The `brushflowinterp` element.
    pub struct BrushflowInterp(ObjectSubclass<imp::BrushflowInterp>) @extends gst::Element, gst::Object;
}

/// `method`: which interpolation method (the names of `brushflow interp --method`).
#[derive(Debug, Eq, PartialEq, Hash, Clone, Copy, Default, glib::Enum)]
#[repr(i32)]
#[enum_type(name = "GstBrushflowMethod")]
pub enum Method {
    /// The stroke-preserving compositor (the default).
    #[default]
    #[enum_value(name = "composite: stroke-preserving compositor", nick = "composite")]
    Composite = 0,
    /// Plain flow blending (a baseline).
    #[enum_value(name = "warp: plain flow blending", nick = "warp")]
    Warp = 1,
    /// Cross-fade (a baseline).
    #[enum_value(name = "blend: cross-fade", nick = "blend")]
    Blend = 2,
    /// The learned refinement network.
    #[enum_value(name = "learned: refinement network", nick = "learned")]
    Learned = 3,
}

/// `quality`: the preset (with a budget: the top of the ladder).
#[derive(Debug, Eq, PartialEq, Hash, Clone, Copy, Default, glib::Enum)]
#[repr(i32)]
#[enum_type(name = "GstBrushflowQuality")]
pub enum Quality {
    #[enum_value(name = "fast", nick = "fast")]
    Fast = 0,
    #[default]
    #[enum_value(name = "balanced", nick = "balanced")]
    Balanced = 1,
}

/// `backend`: where the composite levels run.
#[derive(Debug, Eq, PartialEq, Hash, Clone, Copy, Default, glib::Enum)]
#[repr(i32)]
#[enum_type(name = "GstBrushflowBackend")]
pub enum Backend {
    /// A hardware GPU when there is one, else the CPU.
    #[enum_value(name = "auto: a hardware GPU, else the CPU", nick = "auto")]
    Auto = 0,
    /// The CPU.
    #[default]
    #[enum_value(name = "cpu", nick = "cpu")]
    Cpu = 1,
    /// A GPU adapter (software ones included); an error when there is none.
    #[enum_value(name = "gpu", nick = "gpu")]
    Gpu = 2,
}

/// `level`: with a budget, `auto` lets the latency controller choose the ladder's level per
/// pair; any other value pins that level (as `brushflow live --level`): no controller, no
/// stand-ins, late frames are counted deadline misses. Without a budget it has no effect.
#[derive(Debug, Eq, PartialEq, Hash, Clone, Copy, Default, glib::Enum)]
#[repr(i32)]
#[enum_type(name = "GstBrushflowLevel")]
pub enum Level {
    /// The latency controller chooses (the default).
    #[default]
    #[enum_value(name = "auto: the latency controller chooses", nick = "auto")]
    Auto = 0,
    #[enum_value(name = "composite-balanced", nick = "composite-balanced")]
    CompositeBalanced = 2,
    #[enum_value(name = "composite-fast", nick = "composite-fast")]
    CompositeFast = 3,
    #[enum_value(name = "composite-half", nick = "composite-half")]
    CompositeHalf = 4,
    #[enum_value(name = "repeat: the nearest keyframe", nick = "repeat")]
    Repeat = 5,
}

impl Level {
    /// The library's level, None for `auto`.
    pub fn pinned(self) -> Option<brushflow::realtime::controller::Level> {
        use brushflow::realtime::controller::Level as L;
        match self {
            Level::Auto => None,
            Level::CompositeBalanced => Some(L::CompositeBalanced),
            Level::CompositeFast => Some(L::CompositeFast),
            Level::CompositeHalf => Some(L::CompositeHalf),
            Level::Repeat => Some(L::Repeat),
        }
    }
}

/// Registers `brushflowinterp` with `plugin`.
pub fn register(plugin: &gst::Plugin) -> Result<(), glib::BoolError> {
    gst::Element::register(
        Some(plugin),
        "brushflowinterp",
        gst::Rank::NONE,
        BrushflowInterp::static_type(),
    )
}
