//! Helpers of the GPU tests: the device (any adapter, software ones included), or a skip with a
//! printed reason where none exists; under `CI=true` a missing adapter fails the test, so a
//! broken driver install (CI installs Mesa's lavapipe) cannot pass silently.
#![allow(dead_code)]

use brushflow::frame::RgbF32;
use brushflow::gpu::{shared, Backend, Gpu};
use std::sync::Arc;

/// The shared device, or None after printing why the test is skipped.
pub fn gpu() -> Option<Arc<Gpu>> {
    match shared(Backend::Gpu, false) {
        Ok(Some(g)) => Some(g),
        Ok(None) => unreachable!("Backend::Gpu gives a device or an error"),
        Err(e) => {
            if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
                panic!("CI=true but no GPU adapter: {e} (install mesa-vulkan-drivers libvulkan1)");
            }
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "SKIP: no GPU adapter ({e}; apt-get install mesa-vulkan-drivers libvulkan1 gives \
                 a CPU one); test skipped"
            );
            None
        }
    }
}

/// Macro: `let gpu = require_gpu!();` returns from the test when no adapter exists.
#[macro_export]
macro_rules! require_gpu {
    () => {
        match crate::support::gpu::gpu() {
            Some(g) => g,
            None => return,
        }
    };
}

/// Largest and mean absolute difference of two images, in 8-bit grey levels.
pub fn diff_levels(a: &RgbF32, b: &RgbF32) -> (f32, f32) {
    assert_eq!(a.dim(), b.dim(), "image sizes differ");
    let (mut mx, mut sum) = (0f32, 0f64);
    for (x, y) in a.iter().zip(b.iter()) {
        let d = (x - y).abs() * 255.0;
        mx = mx.max(d);
        sum += d as f64;
    }
    (mx, (sum / a.len().max(1) as f64) as f32)
}

/// The stated tolerance of single kernels: max 1 grey level, mean below 0.1.
pub fn assert_close(what: &str, gpu: &RgbF32, cpu: &RgbF32) {
    assert_within(what, gpu, cpu, 1.0);
}

/// The stated tolerance of whole in-betweens: max 2 grey levels, mean below 0.1. (The selection
/// gate, c_hi - c_lo, makes a pixel whose weight sits at a selection switch move by about one
/// grey level under float rounding differences, the GPU's `exp` against the CPU's: one pixel of
/// a 512x512 frame at 1.006 levels, the learned network then amplifying it to 1.5; the mean
/// stays near 2e-5.)
pub fn assert_close_in_between(what: &str, gpu: &RgbF32, cpu: &RgbF32) {
    assert_within(what, gpu, cpu, 2.0);
}

fn assert_within(what: &str, gpu: &RgbF32, cpu: &RgbF32, max: f32) {
    let (mx, mean) = diff_levels(gpu, cpu);
    eprintln!("{what}: max {mx:.4} grey levels, mean {mean:.5}");
    assert!(
        mx <= max && mean < 0.1,
        "{what}: GPU differs from CPU by max {mx} / mean {mean} grey levels"
    );
}

/// A crop (x0, y0, w, h) of an image, clamped to it.
pub fn crop(img: &RgbF32, x0: usize, y0: usize, w: usize, h: usize) -> RgbF32 {
    let (ih, iw, _) = img.dim();
    let (x0, y0) = (x0.min(iw - 1), y0.min(ih - 1));
    let (w, h) = (w.min(iw - x0), h.min(ih - y0));
    img.slice(ndarray::s![y0..y0 + h, x0..x0 + w, ..])
        .to_owned()
}

/// A dev image as RGB f32.
pub fn load(path: &std::path::Path) -> RgbF32 {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    brushflow::frame::rgb8_to_f32(&img)
}
