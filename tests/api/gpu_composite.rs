//! The whole GPU in-between (candidates, selection, smoothing, output pass with rigidity and
//! the stream's hold rule, anti-aliasing, histogram matching) against the CPU `composite`
//! method on real dev triplets: max 2 grey levels (a pixel at a selection switch), mean below 0.1; a stream whose frame size
//! changes mid-way rebuilds its buffers; the method-level `--backend gpu` gives the same PSNR.

use crate::support::gpu::{assert_close_in_between, crop, load};
use brushflow::frame::{f32_to_rgb8, Rational, RgbF32};
use brushflow::gpu::Backend;
use brushflow::interp::{Keyframe, Method, Pair, Quality, StreamState};
use brushflow::methods::{MethodKind, MethodSpec};
use brushflow::metrics::pixel::psnr_rgb8;
use std::sync::Arc;

fn keyframe(m: &dyn Method, index: u64, img: &RgbF32) -> Arc<Keyframe> {
    Arc::new(Keyframe {
        index,
        pts: Rational::from_int(index),
        image: Arc::new(img.clone()),
        state: m.analyse(img).unwrap(),
    })
}

/// Runs the CPU and GPU methods over the same pairs (flows computed once, by the CPU method),
/// each with its own stream state carried across pairs; compares every output frame.
fn compare_stream(
    quality: Quality,
    ablate: &str,
    pairs: &[(RgbF32, RgbF32)],
    times: &[f64],
) -> Vec<(RgbF32, RgbF32)> {
    let spec = MethodSpec {
        ablate: brushflow::synth::Ablate::parse(ablate).unwrap(),
        ..MethodSpec::new(MethodKind::Composite, quality)
    };
    let cpu = spec.clone().on(Backend::Cpu).build().unwrap();
    let gpu = spec.on(Backend::Gpu).build().unwrap();
    let (mut sc, mut sg) = (StreamState::default(), StreamState::default());
    let mut outs = Vec::new();
    for (k, (a, b)) in pairs.iter().enumerate() {
        let (k0, k1) = (
            keyframe(&*cpu, 2 * k as u64, a),
            keyframe(&*cpu, 2 * k as u64 + 1, b),
        );
        let state = cpu.flow(&k0, &k1).unwrap();
        let pair = Pair { k0, k1, state };
        for &t in times {
            let c = cpu.synth(&pair, t, &mut sc).unwrap();
            let c = cpu.post(&pair, c, t).unwrap();
            let g = gpu.synth(&pair, t, &mut sg).unwrap();
            let g = gpu.post(&pair, g, t).unwrap();
            let (h, w, _) = a.dim();
            assert_close_in_between(
                &format!("{quality:?} [{ablate}] pair {k} {w}x{h} t={t}"),
                &g,
                &c,
            );
            outs.push((c, g));
        }
    }
    outs
}

fn triplet(dev: &std::path::Path, name: &str) -> (RgbF32, RgbF32, RgbF32) {
    let t = dev.join("triplets").join(name);
    (
        load(&t.join("frame1.png")),
        load(&t.join("frame2.png")),
        load(&t.join("frame3.png")),
    )
}

#[test]
fn gpu_in_between_equals_cpu_composite_across_a_stream_with_a_size_change() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, _, b) = triplet(&dev, "paint_scream_pan");
    let (c, _, d) = triplet(&dev, "anim_sintel_market5_final_f0001");
    // Two pairs at one size (the hold rule sees the previous frame), then an odd size (buffers
    // rebuilt), then the first size again.
    let pairs = vec![
        (crop(&a, 0, 0, 200, 120), crop(&b, 0, 0, 200, 120)),
        (crop(&b, 0, 0, 200, 120), crop(&a, 0, 0, 200, 120)),
        (crop(&c, 100, 50, 161, 97), crop(&d, 100, 50, 161, 97)),
        (crop(&c, 0, 0, 200, 120), crop(&d, 0, 0, 200, 120)),
    ];
    compare_stream(Quality::Balanced, "", &pairs, &[0.25, 0.5]);
}

#[test]
fn gpu_in_between_matches_in_every_preset_and_with_histmatch() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, _, b) = triplet(&dev, "stylized_fox_udnie_f0004");
    let pairs = vec![(crop(&a, 200, 100, 130, 90), crop(&b, 200, 100, 130, 90))];
    compare_stream(Quality::Fast, "", &pairs, &[0.5]);
    compare_stream(Quality::Balanced, "", &pairs, &[0.3]);
    compare_stream(Quality::Balanced, "rigidity,select", &pairs, &[0.5]);
    // The presets leave histogram matching off: build one with it on through the options.
    use brushflow::methods::{Composite, CompositeOptions};
    let mut o = CompositeOptions::preset(Quality::Balanced);
    o.post.histmatch = true;
    let cpu = Composite::new(o.clone()).unwrap();
    let gpu = Composite::new(o)
        .unwrap()
        .with_backend(Backend::Gpu)
        .unwrap();
    let (pa, pb) = &pairs[0];
    let (k0, k1) = (keyframe(&cpu, 0, pa), keyframe(&cpu, 1, pb));
    let state = cpu.flow(&k0, &k1).unwrap();
    let pair = Pair { k0, k1, state };
    let c = cpu.synth(&pair, 0.4, &mut StreamState::default()).unwrap();
    let c = cpu.post(&pair, c, 0.4).unwrap();
    let g = gpu.synth(&pair, 0.4, &mut StreamState::default()).unwrap();
    let g = gpu.post(&pair, g, 0.4).unwrap();
    assert_close_in_between("balanced + histmatch", &g, &c);
}

#[test]
fn odd_tiny_frames_and_keyframe_times() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, _, b) = triplet(&dev, "anim_bbb_f0011");
    let pairs = vec![
        (crop(&a, 10, 10, 1, 1), crop(&b, 10, 10, 1, 1)),
        (crop(&a, 10, 10, 17, 3), crop(&b, 10, 10, 17, 3)),
        // Identical keyframes: both paths return the keyframe.
        (crop(&a, 0, 0, 33, 20), crop(&a, 0, 0, 33, 20)),
    ];
    compare_stream(Quality::Balanced, "", &pairs, &[0.0, 0.5, 1.0]);
}

#[test]
fn gpu_backend_gives_the_cpu_psnr_on_a_full_dev_triplet() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, truth, b) = triplet(&dev, "paint_scream_pan");
    let outs = compare_stream(Quality::Balanced, "", &[(a, b)], &[0.5]);
    let (c, g) = &outs[0];
    let t8 = f32_to_rgb8(&truth);
    let (pc, pg) = (
        psnr_rgb8(&t8, &f32_to_rgb8(c)).unwrap().db,
        psnr_rgb8(&t8, &f32_to_rgb8(g)).unwrap().db,
    );
    eprintln!("paint_scream_pan PSNR: cpu {pc:.4} dB, gpu {pg:.4} dB");
    assert!((pc - pg).abs() < 0.05, "PSNR cpu {pc} vs gpu {pg}");
}
