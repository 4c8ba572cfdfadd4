//! The `learned` method's GPU in-between (composite kernels, input assembly, the refinement
//! network of models/brushflow-refine-v1.onnx, recombination, post steps) against the CPU
//! method (tract) on real dev crops: max 2 grey levels (a pixel at a selection switch, amplified by the network), mean below 0.1 grey levels; odd and
//! tiny sizes; a stream whose frame size changes mid-way; keyframe times and identical
//! keyframes; the same PSNR on a full dev triplet.

use crate::support::gpu::{assert_close_in_between, crop, load};
use brushflow::frame::{f32_to_rgb8, Rational, RgbF32};
use brushflow::gpu::Backend;
use brushflow::interp::{Keyframe, Method, Pair, Quality, StreamState};
use brushflow::methods::Learned;
use brushflow::metrics::pixel::psnr_rgb8;
use std::path::PathBuf;
use std::sync::Arc;

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/brushflow-refine-v1.onnx")
}

fn keyframe(m: &dyn Method, index: u64, img: &RgbF32) -> Arc<Keyframe> {
    Arc::new(Keyframe {
        index,
        pts: Rational::from_int(index),
        image: Arc::new(img.clone()),
        state: m.analyse(img).unwrap(),
    })
}

fn triplet(dev: &std::path::Path, name: &str) -> (RgbF32, RgbF32, RgbF32) {
    let t = dev.join("triplets").join(name);
    (
        load(&t.join("frame1.png")),
        load(&t.join("frame2.png")),
        load(&t.join("frame3.png")),
    )
}

/// CPU and GPU `learned` over the same pairs (flows from the CPU method), each with its own
/// stream state; every output compared.
fn compare_stream(pairs: &[(RgbF32, RgbF32)], times: &[f64]) -> Vec<(RgbF32, RgbF32)> {
    let cpu = Learned::with_backend(Quality::Balanced, Some(&model()), Backend::Cpu).unwrap();
    let gpu = Learned::with_backend(Quality::Balanced, Some(&model()), Backend::Gpu).unwrap();
    assert!(cpu.gpu_adapter().is_none());
    assert!(
        gpu.gpu_adapter().is_some(),
        "Backend::Gpu gives the GPU path"
    );
    let (mut sc, mut sg) = (StreamState::default(), StreamState::default());
    let mut outs = Vec::new();
    for (k, (a, b)) in pairs.iter().enumerate() {
        let (k0, k1) = (
            keyframe(&cpu, 2 * k as u64, a),
            keyframe(&cpu, 2 * k as u64 + 1, b),
        );
        let state = cpu.flow(&k0, &k1).unwrap();
        let pair = Pair { k0, k1, state };
        for &t in times {
            let c = cpu.synth(&pair, t, &mut sc).unwrap();
            let c = cpu.post(&pair, c, t).unwrap();
            let g = gpu.synth(&pair, t, &mut sg).unwrap();
            let g = gpu.post(&pair, g, t).unwrap();
            let (h, w, _) = a.dim();
            assert_close_in_between(&format!("learned pair {k} {w}x{h} t={t}"), &g, &c);
            outs.push((c, g));
        }
    }
    outs
}

#[test]
fn gpu_learned_equals_cpu_across_a_stream_with_a_size_change() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, _, b) = triplet(&dev, "paint_scream_pan");
    let (c, _, d) = triplet(&dev, "anim_bbb_hd_f0033");
    // Two pairs at one size, an odd size (641 x 359 does not fit the 16 x 16 workgroups nor the
    // network's multiple of 8: buffers rebuilt, input padded), then the first size again.
    let pairs = vec![
        (crop(&a, 0, 0, 200, 120), crop(&b, 0, 0, 200, 120)),
        (crop(&b, 0, 0, 200, 120), crop(&a, 0, 0, 200, 120)),
        (crop(&c, 300, 200, 641, 359), crop(&d, 300, 200, 641, 359)),
        (crop(&c, 0, 0, 200, 120), crop(&d, 0, 0, 200, 120)),
    ];
    assert_eq!(pairs[2].0.dim(), (359, 641, 3));
    compare_stream(&pairs, &[0.25, 0.5]);
}

#[test]
fn odd_tiny_frames_keyframe_times_and_identical_keyframes() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, _, b) = triplet(&dev, "anim_bbb_f0011");
    let pairs = vec![
        (crop(&a, 10, 10, 1, 1), crop(&b, 10, 10, 1, 1)),
        (crop(&a, 10, 10, 17, 3), crop(&b, 10, 10, 17, 3)),
        (crop(&a, 40, 30, 37, 29), crop(&b, 40, 30, 37, 29)),
        // Identical keyframes: both paths return the keyframe.
        (crop(&a, 0, 0, 33, 20), crop(&a, 0, 0, 33, 20)),
    ];
    let outs = compare_stream(&pairs, &[0.0, 0.5, 1.0]);
    let key = crop(&a, 0, 0, 33, 20);
    for (c, g) in &outs[outs.len() - 3..] {
        assert_eq!(c, &key);
        assert_eq!(g, &key);
    }
}

#[test]
fn gpu_learned_gives_the_cpu_psnr_on_a_full_dev_triplet() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let (a, truth, b) = triplet(&dev, "stylized_fox_udnie_f0004");
    let outs = compare_stream(&[(a, b)], &[0.5]);
    let (c, g) = &outs[0];
    let t8 = f32_to_rgb8(&truth);
    let (pc, pg) = (
        psnr_rgb8(&t8, &f32_to_rgb8(c)).unwrap().db,
        psnr_rgb8(&t8, &f32_to_rgb8(g)).unwrap().db,
    );
    eprintln!("stylized_fox_udnie_f0004 learned PSNR: cpu {pc:.4} dB, gpu {pg:.4} dB");
    assert!((pc - pg).abs() < 0.05, "PSNR cpu {pc} vs gpu {pg}");
}

/// The in-between's kernel time comes from timestamp queries exactly where the adapter has
/// them (printed: whether this adapter does), and every GPU in-between is logged for
/// `brushflow bench`.
#[test]
fn timings_come_from_timestamp_queries_where_the_adapter_has_them() {
    let gpu = require_gpu!();
    eprintln!(
        "adapter {}: timestamp queries {}",
        gpu.adapter(),
        if gpu.has_timestamps() {
            "supported"
        } else {
            "not supported"
        }
    );
    let tex = |dx: f32| {
        RgbF32::from_shape_fn((48, 64, 3), |(y, x, c)| {
            (0.5 + 0.4 * ((x as f32 - dx) * 0.2 + c as f32 + y as f32 * 0.1).sin()).clamp(0.0, 1.0)
        })
    };
    let m = Learned::with_backend(Quality::Fast, Some(&model()), Backend::Gpu).unwrap();
    let out = brushflow::interp::interpolate_pair(&m, &tex(0.0), &tex(2.0), 0.5).unwrap();
    assert_eq!(out.dim(), (48, 64, 3));
    let tm = m.gpu_timings().unwrap();
    assert_eq!(tm.gpu.is_some(), gpu.has_timestamps());
    assert!(tm.device > std::time::Duration::ZERO);
    assert!(!brushflow::gpu::take_device_times().is_empty());
}
