//! brushflow as a GStreamer plugin: the element `brushflowinterp` (see [`interp`]), built on
//! the library's push/pull [`brushflow::interp::Interpolator`] with its latency budget, quality
//! ladder and stand-ins (the same ones `brushflow live` runs). Load it with
//! `GST_PLUGIN_PATH=target/release` (the file is `libgstbrushflow.so`).

use gst::glib;

pub mod interp;

fn plugin_init(plugin: &gst::Plugin) -> Result<(), glib::BoolError> {
    interp::register(plugin)
}

gst::plugin_define!(
    brushflow,
    env!("CARGO_PKG_DESCRIPTION"),
    plugin_init,
    env!("CARGO_PKG_VERSION"),
    "MIT/X11",
    "brushflow",
    "brushflow",
    "https://example.invalid/brushflow",
    "2026-12-24"
);
