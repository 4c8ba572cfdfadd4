//! Per-frame metric cost on a 640x360 pair (a real dev triplet when ../shared is there, else a
//! synthetic texture): LPIPS-alex + style (the issue's <= 1 s budget on 2 cores), and each metric
//! on its own. Plans for the size are built before timing (first-use cost excluded).
//!
//! cargo bench --bench metrics

use brushflow::metrics::nets::{LpipsAlex, NetOptions, VggStyle};
use brushflow::metrics::{psnr_rgb8, sharpness_ratio, ssim_rgb8};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::time::Duration;

fn pair() -> (image::RgbImage, image::RgbImage) {
    let d = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/dev/triplets/anim_bbb_f0011");
    let load = |f: &str| image::open(d.join(f)).ok().map(|i| i.to_rgb8());
    match (load("frame2.png"), load("frame1.png")) {
        (Some(a), Some(b)) if a.dimensions() == (640, 360) => (a, b),
        _ => {
            eprintln!("bench: ../shared dev triplet not found, using a synthetic 640x360 pair");
            let f = |k: u32| {
                image::RgbImage::from_fn(640, 360, move |x, y| {
                    image::Rgb([
                        ((x * 7 + y * 3 + k) % 256) as u8,
                        ((x ^ y) % 256) as u8,
                        ((x * y + k) % 251) as u8,
                    ])
                })
            };
            (f(0), f(5))
        }
    }
}

/// CPU seconds (user + system) this process has used so far, from /proc/self/stat (Linux).
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on Linux
}

fn bench(c: &mut Criterion) {
    let (a, b) = pair();
    let opts = NetOptions::default();
    let lp = LpipsAlex::load(&opts).expect("lpips_alex.onnx");
    let vgg = VggStyle::load(&opts).expect("vgg16_gram.onnx");
    lp.distance(&a, &b).unwrap();
    vgg.distance(&a, &b).unwrap();
    // CPU time per LPIPS + style pair: on a shared machine wall time moves with the load, CPU
    // time much less; CPU time / cores is what an idle machine's wall time would be at best.
    let (n, t0, c0) = (5, std::time::Instant::now(), cpu_seconds());
    for _ in 0..n {
        black_box(lp.distance(&a, &b).unwrap() + vgg.distance(&a, &b).unwrap());
    }
    if let (Some(c0), Some(c1)) = (c0, cpu_seconds()) {
        eprintln!(
            "lpips_plus_style_pair: {:.3} s CPU and {:.3} s wall per pair ({} threads available)",
            (c1 - c0) / n as f64,
            t0.elapsed().as_secs_f64() / n as f64,
            std::thread::available_parallelism().map_or(1, |n| n.get())
        );
    }
    let mut g = c.benchmark_group("metrics_640x360");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("lpips_plus_style_pair", |bch| {
        bch.iter(|| black_box(lp.distance(&a, &b).unwrap() + vgg.distance(&a, &b).unwrap()))
    });
    g.bench_function("lpips_pair", |bch| {
        bch.iter(|| black_box(lp.distance(&a, &b).unwrap()))
    });
    g.bench_function("style_pair", |bch| {
        bch.iter(|| black_box(vgg.distance(&a, &b).unwrap()))
    });
    g.bench_function("ssim_rgb", |bch| {
        bch.iter(|| black_box(ssim_rgb8(&a, &b).unwrap()))
    });
    g.bench_function("psnr", |bch| {
        bch.iter(|| black_box(psnr_rgb8(&a, &b).unwrap()))
    });
    g.bench_function("sharpness", |bch| {
        bch.iter(|| black_box(sharpness_ratio(&a, &b).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
