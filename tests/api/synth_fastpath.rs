//! The AVX2 / FMA kernels of the synthesis and post stages against their reference forms
//! (`SynthOptions::cpu` / `PostOptions::cpu` = `CpuLevel::Reference`), end to end on real dev triplets: each in-between
//! (synthesis + post at the default quality, flows from the crate's balanced preset) differs by
//! at most 2 grey levels (2/255) per channel (a pixel at a selection switch moves by about one) and by less than 0.1 grey level on average.
//! The level is an option of each call, so the two runs cannot see each other's setting.

use brushflow::cpu::CpuLevel;
use brushflow::flow::{self, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, RgbF32};
use brushflow::post::{postprocess, PostOptions};
use brushflow::synth::{synthesize, PairContext, PairMasks, SynthOptions};
use std::sync::Arc;

fn load(p: &std::path::Path) -> RgbF32 {
    rgb8_to_f32(&image::open(p).unwrap().to_rgb8())
}

#[test]
fn fast_kernels_match_the_portable_path_on_dev_triplets() {
    let dev = require_dev!();
    let opts = SynthOptions::default();
    let popt = PostOptions::default();
    let fopts = FlowOptions::from_name("balanced").unwrap();
    let mut compared = 0;
    for name in [
        "anim_bbb_f0011",
        "paint_scream_pan",
        "digiart_wesnoth_castle_pan",
        "stylized_fox_udnie_f0001",
        "anim_sintel_alley1_final_f0001",
    ] {
        let dir = dev.join("triplets").join(name);
        if !dir.is_dir() {
            continue; // counted below: most of the list must be there
        }
        compared += 1;
        let (i0, i1) = (load(&dir.join("frame1.png")), load(&dir.join("frame3.png")));
        let fp = flow::bidirectional(&luma(&i0), &luma(&i1), &fopts).unwrap();
        let masks = PairMasks {
            fb_err0: fp.forward_masks.fb_error,
            fb_err1: fp.backward_masks.fb_error,
            m_edge0: fp.forward_masks.edge,
            m_edge1: fp.backward_masks.edge,
        };
        let ctx = PairContext::from_owned(
            Arc::new(i0.clone()),
            Arc::new(i1.clone()),
            fp.forward,
            fp.backward,
            masks,
            None,
            &opts,
        )
        .unwrap();
        for t in [0.5f32, 0.25] {
            let run = |cpu: CpuLevel| {
                let opts = SynthOptions {
                    cpu,
                    ..opts.clone()
                };
                let popt = PostOptions {
                    cpu,
                    ..popt.clone()
                };
                let s = synthesize(&ctx, t, &opts).unwrap();
                postprocess(&s, &i0, &i1, t, &popt).unwrap()
            };
            let (fast, plain) = (run(CpuLevel::detect()), run(CpuLevel::Reference));
            let (mut max, mut sum) = (0f32, 0f64);
            for (a, b) in fast.iter().zip(plain.iter()) {
                let d = (a - b).abs();
                max = max.max(d);
                sum += d as f64;
            }
            let mean = sum / fast.len() as f64;
            eprintln!(
                "{name} t={t}: max {:.4} grey, mean {:.6} grey",
                max * 255.0,
                mean * 255.0
            );
            // Max 2 grey levels: a pixel at a selection switch moves by about one level under
            // the fast path's rounding (polynomial exp, FMA); the mean bound is the real check.
            assert!(max <= 2.0 / 255.0, "{name} t={t}: max difference {max}");
            assert!(mean < 0.1 / 255.0, "{name} t={t}: mean difference {mean}");
        }
    }
    assert!(
        compared >= 4,
        "only {compared} of the listed dev triplets found"
    );
}
