//! The learned method at 640x360: the network alone (tract, cached plan), the input assembly
//! (fused, with reused buffers, and the plain reference), the recombination (fused and
//! reference), and one in-between end to end (analyse + flow + synth + post) for
//! `learned` beside `composite` in the same run.
//!
//! Input: a synthetic textured pan (no data needed). `cargo bench --bench model`
//! (BRUSHFLOW_BENCH_QUICK=1 for shorter measurements).

use brushflow::frame::RgbF32;
use brushflow::interp::{interpolate_pair, MethodKind, MethodSpec, Quality};
use brushflow::methods::Learned;
use brushflow::model::{features, RefineNet};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

fn tex(w: usize, h: usize, dx: f32) -> RgbF32 {
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let xf = x as f32 - dx;
        (0.5 + 0.3 * ((xf * 0.13 + c as f32).sin() * (y as f32 * 0.09).cos())
            + 0.2 * (((xf + 2.0 * y as f32) * 0.05).sin() > 0.6) as u8 as f32)
            .clamp(0.0, 1.0)
    })
}

fn bench(c: &mut Criterion) {
    let quick = std::env::var_os("BRUSHFLOW_BENCH_QUICK").is_some();
    let model = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/brushflow-refine-v1.onnx"
    ));
    let (w, h) = (640, 360);
    let (i0, i1) = (tex(w, h, 0.0), tex(w, h, 6.0));
    let net = RefineNet::load(&model).unwrap();
    let (hp, wp) = features::padded_net_size(h, w);
    let x = ndarray::Array4::<f32>::from_elem((1, features::IN_CHANNELS, hp, wp), 0.5);
    net.run(x.clone()).unwrap(); // plan built outside the measurement
    let learned = Learned::new(Quality::Balanced, Some(&model)).unwrap();
    let composite = MethodSpec::new(MethodKind::Composite, Quality::Balanced)
        .build()
        .unwrap();
    let mut g = c.benchmark_group("model_640x360");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(if quick { 2 } else { 6 }))
        .warm_up_time(Duration::from_millis(500));
    g.bench_function("network_only", |b| {
        b.iter(|| black_box(net.run(x.clone()).unwrap()))
    });
    let i0f = i0.clone();
    let c0 = interpolate_pair(composite.as_ref(), &i0, &i1, 0.5).unwrap();
    let pair = brushflow::flow::bidirectional(
        &brushflow::frame::luma(&i0),
        &brushflow::frame::luma(&i1),
        &brushflow::flow::FlowOptions::from_name("balanced").unwrap(),
    )
    .unwrap();
    let masks = brushflow::synth::PairMasks {
        fb_err0: pair.forward_masks.fb_error.clone(),
        fb_err1: pair.backward_masks.fb_error.clone(),
        m_edge0: pair.forward_masks.edge.clone(),
        m_edge1: pair.backward_masks.edge.clone(),
    };
    g.bench_function("assemble_inputs", |b| {
        b.iter(|| {
            black_box(
                features::assemble(&i0f, &i1, (&pair.forward, &pair.backward), &masks, &c0, 0.5)
                    .unwrap(),
            )
        })
    });
    let mut ws = features::Workspace::default();
    g.bench_function("assemble_inputs_reused", |b| {
        b.iter(|| {
            features::assemble_into(
                &mut ws,
                &i0f,
                &i1,
                (&pair.forward, &pair.backward),
                &masks,
                &c0,
                0.5,
            )
            .unwrap();
            black_box(ws.inputs().is_some())
        })
    });
    g.bench_function("assemble_inputs_reference", |b| {
        b.iter(|| {
            black_box(
                features::assemble_reference(
                    &i0f,
                    &i1,
                    (&pair.forward, &pair.backward),
                    &masks,
                    &c0,
                    0.5,
                )
                .unwrap(),
            )
        })
    });
    let inputs =
        features::assemble(&i0f, &i1, (&pair.forward, &pair.backward), &masks, &c0, 0.5).unwrap();
    let y = net.run(inputs.x.clone()).unwrap();
    g.bench_function("compose", |b| {
        b.iter(|| black_box(features::compose(&inputs, &y.view()).unwrap()))
    });
    g.bench_function("compose_reference", |b| {
        b.iter(|| black_box(features::compose_reference(&inputs, &y.view()).unwrap()))
    });
    g.bench_function("end_to_end_composite", |b| {
        b.iter(|| black_box(interpolate_pair(composite.as_ref(), &i0, &i1, 0.5).unwrap()))
    });
    g.bench_function("end_to_end_learned", |b| {
        b.iter(|| black_box(interpolate_pair(&learned, &i0, &i1, 0.5).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
