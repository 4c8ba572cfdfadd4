//! Synthesis + post at 640x360, split per step: pair context (t-independent: stand-in masks,
//! cut measures, rigidity, stroke-target points), one synthesize() call, anti-aliasing, histogram
//! matching, and the whole context + synthesis + post for one in-between (balanced and fast), as
//! the stream runs it (the context takes the flows and masks by value).
//!
//! The `synth_640x360_cpu` group times the main steps again in process CPU time (user + system
//! of all threads, getrusage), the measure `../shared/peers/run_peer.py` reports as
//! `median_cpu_ms`, so the ratios to the peers hold on a loaded machine.
//!
//! Input: the dev triplet anim_bbb_f0011 with its DIS stand-in flows from tools/dev_flows.py
//! (/tmp/devflows/dis) when both are present, else a synthetic textured pan with an exact flow.
//! `cargo bench --bench synth`

use brushflow::flow::{self, FlowField, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, RgbF32};
use brushflow::post::{antialias, histogram_match, postprocess, PostOptions};
use brushflow::synth::{standin, synthesize, PairContext, PairMasks, SynthOptions};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use std::hint::black_box;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

fn inputs() -> (RgbF32, RgbF32, FlowField, FlowField, &'static str) {
    let dev = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/dev/triplets/anim_bbb_f0011"
    ));
    let fl = PathBuf::from("/tmp/devflows/dis/anim_bbb_f0011");
    if dev.is_dir() && fl.is_dir() {
        let ld = |p: PathBuf| rgb8_to_f32(&image::open(p).unwrap().to_rgb8());
        return (
            ld(dev.join("frame1.png")),
            ld(dev.join("frame3.png")),
            FlowField::read_flo(&fl.join("flow13.flo")).unwrap(),
            FlowField::read_flo(&fl.join("flow31.flo")).unwrap(),
            "dev anim_bbb_f0011 + DIS flows",
        );
    }
    let (w, h) = (640, 360);
    let tex = |dx: f32| {
        RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
            let xf = x as f32 - dx;
            0.5 + 0.4 * ((xf * 0.13 + c as f32).sin() * (y as f32 * 0.09).cos())
        })
    };
    let mut v01 = FlowField::zeros(w, h);
    v01.u.fill(3.5);
    let mut v10 = FlowField::zeros(w, h);
    v10.u.fill(-3.5);
    (tex(0.0), tex(3.5), v01, v10, "synthetic pan")
}

/// CPU time (user + system, all threads) of this process so far.
fn cpu_time() -> Duration {
    // SAFETY: getrusage only writes the struct it is given.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Criterion timing of `f` in process CPU time instead of wall time.
fn cpu_iter<O>(b: &mut criterion::Bencher<'_>, mut f: impl FnMut() -> O) {
    b.iter_custom(|n| {
        let c0 = cpu_time();
        for _ in 0..n {
            black_box(f());
        }
        cpu_time() - c0
    })
}

fn bench(c: &mut Criterion) {
    // As the `brushflow` binary runs (see `brushflow::alloc`).
    brushflow::alloc::retain_freed_memory();
    let (i0, i1, v01, v10, what) = inputs();
    eprintln!("synth bench input: {what}, {}x{}", i0.dim().1, i0.dim().0);
    let opts = SynthOptions::default();
    let popt = PostOptions::default();
    let mut g = c.benchmark_group("synth_640x360");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g.bench_function("standin_masks", |b| {
        b.iter(|| black_box(standin::pair_masks(&v01, &v10).unwrap()))
    });
    let masks = standin::pair_masks(&v01, &v10).unwrap();
    g.bench_function("context", |b| {
        b.iter(|| {
            black_box(
                PairContext::with_masks(&i0, &i1, &v01, &v10, masks.clone(), None, &opts).unwrap(),
            )
        })
    });
    let ctx = PairContext::with_masks(&i0, &i1, &v01, &v10, masks.clone(), None, &opts).unwrap();
    g.bench_function("synthesize", |b| {
        b.iter(|| black_box(synthesize(&ctx, 0.5, &opts).unwrap()))
    });
    let out = synthesize(&ctx, 0.5, &opts).unwrap();
    g.bench_function("post_antialias", |b| {
        b.iter(|| black_box(antialias(&out, &popt).unwrap()))
    });
    g.bench_function("post_histmatch", |b| {
        b.iter(|| black_box(histogram_match(&out, &i0, &i1, 0.5, &popt).unwrap()))
    });
    // The stream's path: the context takes the pair's flows and masks by value (the copies made
    // here for each iteration are set-up, outside the timing), then one synthesis and post.
    let (a0, a1) = (Arc::new(i0.clone()), Arc::new(i1.clone()));
    for (name, so, po) in [
        ("context_synth_post", opts.clone(), popt.clone()),
        (
            "context_synth_post_fast",
            SynthOptions::fast(),
            PostOptions {
                aa: false,
                ..popt.clone()
            },
        ),
    ] {
        g.bench_function(name, |b| {
            b.iter_batched(
                || (v01.clone(), v10.clone(), masks.clone()),
                |(f01, f10, m)| {
                    let ctx =
                        PairContext::from_owned(a0.clone(), a1.clone(), f01, f10, m, None, &so)
                            .unwrap();
                    let s = synthesize(&ctx, 0.5, &so).unwrap();
                    black_box(postprocess(&s, &i0, &i1, 0.5, &po).unwrap())
                },
                BatchSize::LargeInput,
            )
        });
    }
    // One in-between end to end as the stream runs it: luma, bidirectional flow at the balanced
    // preset, context from the owned flows (no copies), synthesis, post (stroke analysis is off
    // in `balanced`).
    let fopts = FlowOptions::from_name("balanced").unwrap();
    g.bench_function("end_to_end_flow_context_synth_post", |b| {
        b.iter(|| {
            let (l0, l1) = (luma(&a0), luma(&a1));
            let fp = flow::bidirectional(&l0, &l1, &fopts).unwrap();
            let m = PairMasks {
                fb_err0: fp.forward_masks.fb_error,
                fb_err1: fp.backward_masks.fb_error,
                m_edge0: fp.forward_masks.edge,
                m_edge1: fp.backward_masks.edge,
            };
            let ctx = PairContext::from_owned(
                a0.clone(),
                a1.clone(),
                fp.forward,
                fp.backward,
                m,
                None,
                &opts,
            )
            .unwrap();
            let s = synthesize(&ctx, 0.5, &opts).unwrap();
            black_box(postprocess(&s, &i0, &i1, 0.5, &popt).unwrap())
        })
    });
    g.finish();
    // The same steps in CPU time (see the header).
    let mut g = c.benchmark_group("synth_640x360_cpu");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g.bench_function("context", |b| {
        cpu_iter(b, || {
            PairContext::with_masks(&i0, &i1, &v01, &v10, masks.clone(), None, &opts).unwrap()
        })
    });
    g.bench_function("synthesize", |b| {
        cpu_iter(b, || synthesize(&ctx, 0.5, &opts).unwrap())
    });
    g.bench_function("post_antialias", |b| {
        cpu_iter(b, || antialias(&out, &popt).unwrap())
    });
    g.bench_function("synth_post", |b| {
        cpu_iter(b, || {
            let s = synthesize(&ctx, 0.5, &opts).unwrap();
            postprocess(&s, &i0, &i1, 0.5, &popt).unwrap()
        })
    });
    g.bench_function("end_to_end_flow_context_synth_post", |b| {
        cpu_iter(b, || {
            let (l0, l1) = (luma(&a0), luma(&a1));
            let fp = flow::bidirectional(&l0, &l1, &fopts).unwrap();
            let m = PairMasks {
                fb_err0: fp.forward_masks.fb_error,
                fb_err1: fp.backward_masks.fb_error,
                m_edge0: fp.forward_masks.edge,
                m_edge1: fp.backward_masks.edge,
            };
            let ctx = PairContext::from_owned(
                a0.clone(),
                a1.clone(),
                fp.forward,
                fp.backward,
                m,
                None,
                &opts,
            )
            .unwrap();
            let s = synthesize(&ctx, 0.5, &opts).unwrap();
            postprocess(&s, &i0, &i1, 0.5, &popt).unwrap()
        })
    });
    g.bench_function("flow_only", |b| {
        cpu_iter(b, || {
            let (l0, l1) = (luma(&a0), luma(&a1));
            flow::bidirectional(&l0, &l1, &fopts).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
