//! The GPU in-between of `composite` (candidates + selection + output pass + anti-aliasing) at
//! 640x360 and 1920x1080, beside the CPU synthesis + post of the same frame; and the GPU
//! in-between of `learned` (the composite's kernels, input assembly, refinement network,
//! recombination, post) beside the CPU one (tract) at the same sizes.
//!
//! `gpu_device` counts only the device part of each in-between (the kernels' time from timestamp
//! queries where the adapter has them, else per-t uploads + kernels + download, host-measured),
//! `gpu_whole` adds the CPU splats and flows at t. Input: the dev triplet anim_bbb_f0011 (640x360) and anim_bbb_hd_f0033 resized to 1920x1080, flows from the
//! `fast` flow preset. On a software adapter (lavapipe) the figures are correctness-only.
//! Needs an adapter (`--backend gpu` rules: software ones count); without one it prints why and
//! measures nothing. On a software adapter the 1920x1080 `learned` group is skipped (the
//! network's naive kernels take seconds per frame there) unless BRUSHFLOW_BENCH_FULL=1.
//! `cargo bench --bench gpu`

use brushflow::flow::{self, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, RgbF32};
use brushflow::gpu::{shared, Backend, GpuComposite, GpuStream};
use brushflow::interp::{Keyframe, Method, Pair, Quality, StreamState};
use brushflow::methods::Learned;
use brushflow::post::{postprocess, PostOptions};
use brushflow::synth::{synthesize, PairContext, PairMasks, SynthOptions};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

fn load(name: &str, size: Option<(u32, u32)>) -> Option<(RgbF32, RgbF32)> {
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/dev/triplets"
    ))
    .join(name);
    let ld = |f: &str| -> Option<RgbF32> {
        let img = image::open(dir.join(f)).ok()?.to_rgb8();
        let img = match size {
            Some((w, h)) => {
                image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle)
            }
            None => img,
        };
        Some(rgb8_to_f32(&img))
    };
    Some((ld("frame1.png")?, ld("frame3.png")?))
}

fn context(i0: &RgbF32, i1: &RgbF32, opts: &SynthOptions) -> PairContext {
    let fp = flow::bidirectional(
        &luma(i0),
        &luma(i1),
        &FlowOptions::from_name("fast").unwrap(),
    )
    .unwrap();
    let masks = PairMasks {
        fb_err0: fp.forward_masks.fb_error,
        fb_err1: fp.backward_masks.fb_error,
        m_edge0: fp.forward_masks.edge,
        m_edge1: fp.backward_masks.edge,
    };
    PairContext::from_owned(
        Arc::new(i0.clone()),
        Arc::new(i1.clone()),
        fp.forward,
        fp.backward,
        masks,
        None,
        opts,
    )
    .unwrap()
}

fn bench(c: &mut Criterion) {
    let gpu = match shared(Backend::Gpu, false) {
        Ok(Some(g)) => g,
        Ok(None) | Err(_) => {
            eprintln!("gpu bench: no GPU adapter; nothing measured");
            return;
        }
    };
    let a = gpu.adapter();
    eprintln!(
        "gpu bench on {a}{}",
        if a.software {
            " -- software adapter: correctness-only figures"
        } else {
            ""
        }
    );
    let comp = GpuComposite::new(gpu.clone()).unwrap();
    let sopts = SynthOptions::default();
    let popts = PostOptions::default();
    for (label, name, size) in [
        ("640x360", "anim_bbb_f0011", None),
        ("1920x1080", "anim_bbb_hd_f0033", Some((1920, 1080))),
    ] {
        let Some((i0, i1)) = load(name, size) else {
            eprintln!("gpu bench: dev triplet {name} missing; {label} skipped");
            continue;
        };
        let ctx = context(&i0, &i1, &sopts);
        let mut g = c.benchmark_group(format!("gpu_{label}"));
        g.sample_size(10)
            .measurement_time(Duration::from_secs(if label == "640x360" { 3 } else { 6 }))
            .warm_up_time(Duration::from_millis(300));
        let mut stream = GpuStream::default();
        g.bench_function("gpu_device", |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    black_box(
                        comp.synthesize(&ctx, 0.5, &sopts, &popts, &mut stream)
                            .unwrap(),
                    );
                    // Kernel time from timestamp queries where the adapter has them.
                    let tm = comp.last_timings();
                    total += tm.gpu.unwrap_or(tm.device);
                }
                total
            })
        });
        g.bench_function("gpu_whole", |b| {
            b.iter(|| {
                black_box(
                    comp.synthesize(&ctx, 0.5, &sopts, &popts, &mut stream)
                        .unwrap(),
                )
            })
        });
        g.bench_function("cpu_synth_post", |b| {
            b.iter(|| {
                let s = synthesize(&ctx, 0.5, &sopts).unwrap();
                black_box(postprocess(&s, &i0, &i1, 0.5, &popts).unwrap())
            })
        });
        g.finish();
        if label == "1920x1080" && a.software && std::env::var_os("BRUSHFLOW_BENCH_FULL").is_none()
        {
            eprintln!(
                "gpu bench: learned at {label} skipped on a software adapter \
                 (BRUSHFLOW_BENCH_FULL=1 runs it)"
            );
            continue;
        }
        bench_learned(c, label, &i0, &i1);
    }
}

/// `learned` on the GPU (whole in-between and its device part) beside the CPU method.
fn bench_learned(c: &mut Criterion, label: &str, i0: &RgbF32, i1: &RgbF32) {
    let model = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/brushflow-refine-v1.onnx"
    ));
    let cpu = Learned::with_backend(Quality::Balanced, Some(&model), Backend::Cpu).unwrap();
    let gpu = Learned::with_backend(Quality::Balanced, Some(&model), Backend::Gpu).unwrap();
    let key = |index: u64, img: &RgbF32| {
        Arc::new(Keyframe {
            index,
            pts: brushflow::frame::Rational::from_int(index),
            image: Arc::new(img.clone()),
            state: cpu.analyse(img).unwrap(),
        })
    };
    let (k0, k1) = (key(0, i0), key(1, i1));
    let state = cpu.flow(&k0, &k1).unwrap();
    let pair = Pair { k0, k1, state };
    let mut g = c.benchmark_group(format!("gpu_learned_{label}"));
    g.sample_size(10)
        .measurement_time(Duration::from_secs(if label == "640x360" { 4 } else { 8 }))
        .warm_up_time(Duration::from_millis(300));
    let mut sg = StreamState::default();
    g.bench_function("gpu_device", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                black_box(gpu.synth(&pair, 0.5, &mut sg).unwrap());
                let tm = gpu.gpu_timings().unwrap();
                total += tm.gpu.unwrap_or(tm.device);
            }
            total
        })
    });
    g.bench_function("gpu_whole", |b| {
        b.iter(|| black_box(gpu.synth(&pair, 0.5, &mut sg).unwrap()))
    });
    let mut sc = StreamState::default();
    g.bench_function("cpu_learned", |b| {
        b.iter(|| {
            let s = cpu.synth(&pair, 0.5, &mut sc).unwrap();
            black_box(cpu.post(&pair, s, 0.5).unwrap())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
