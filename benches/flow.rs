//! Criterion bench of the flow stage: `bidirectional` (V01, V10 and all masks; in the CPU-time
//! figures also with only the masks `composite` reads, `MaskSet::FbAndEdge`) and one-direction
//! `estimate_flow` per preset at 640x360 (Sintel alley_1) and 1280x720 (Big Buck Bunny HD), then
//! OpenCV DIS FAST / MEDIUM timed in the same run by `benches/peers/dis_compare.py --time-only`
//! (2 threads, as `RAYON_NUM_THREADS` defaults to the 2 cores here). Skips when ../shared is
//! absent. The CPU-time figures also time `bidirectional_into` handing one `FlowPair` back each
//! call (no output allocation). "masks of one direction" times the standalone `compute_masks`
//! on two full-size flows; `bidirectional` computes its masks inside its upsampling pass
//! instead (src/flow/finish.rs), so its time is not one-direction time plus that figure.
//! Run: `cargo bench --bench flow`.

use brushflow::flow::{
    bidirectional, bidirectional_into, compute_masks, estimate_flow, FlowOptions, FlowPair,
    MaskOptions, MaskSet,
};
use brushflow::frame::{luma, rgb8_to_f32, GrayF32};
use criterion::{criterion_group, Criterion};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn dev() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/dev");
    p.is_dir().then_some(p)
}

fn load(p: &Path) -> GrayF32 {
    luma(&rgb8_to_f32(&image::open(p).expect("dev frame").to_rgb8()))
}

fn bench_flow(c: &mut Criterion) {
    let Some(dev) = dev() else {
        eprintln!("SKIP: ../shared/data/dev not found; flow bench skipped");
        return;
    };
    let pairs = [
        (
            "640x360",
            dev.join("triplets/anim_sintel_alley1_final_f0001"),
        ),
        ("1280x720", dev.join("triplets/anim_bbb_hd_f0033")),
    ];
    for (size, d) in &pairs {
        let a = load(&d.join("frame1.png"));
        let b = load(&d.join("frame2.png"));
        let mut g = c.benchmark_group(format!("flow_{size}"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(200))
            .measurement_time(Duration::from_secs(1));
        for q in ["fast", "balanced"] {
            let o = FlowOptions::from_name(q).unwrap();
            g.bench_function(format!("bidirectional_{q}"), |bch| {
                bch.iter(|| bidirectional(&a, &b, &o).unwrap())
            });
            g.bench_function(format!("one_direction_{q}"), |bch| {
                bch.iter(|| estimate_flow(&a, &b, &o, None).unwrap())
            });
        }
        g.finish();
    }
}

/// Process CPU time (user + system) in ms from /proc/self/stat (Linux; 0 elsewhere).
fn cpu_ms() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit_once(')')
        .map(|r| r.1)
        .unwrap_or("")
        .split_whitespace()
        .collect();
    if f.len() < 13 {
        return 0.0;
    }
    let tick = 10.0; // USER_HZ = 100 on Linux
    (f[11].parse::<f64>().unwrap_or(0.0) + f[12].parse::<f64>().unwrap_or(0.0)) * tick
}

/// CPU time per call (all threads), which a busy shared machine disturbs far less than wall
/// time, and the median wall time of the `bidirectional` calls; printed beside OpenCV's
/// figures measured the same way (median wall, mean CPU).
fn cpu_times() {
    let Some(dev) = dev() else { return };
    let presets = std::env::var("BRUSHFLOW_BENCH_PRESETS").unwrap_or("fast,balanced".into());
    let overrides = std::env::var("BRUSHFLOW_BENCH_OVERRIDE").unwrap_or_default();
    for (size, dir) in [
        ("640x360", "triplets/anim_sintel_alley1_final_f0001"),
        ("1280x720", "triplets/anim_bbb_hd_f0033"),
    ] {
        let d = dev.join(dir);
        let (a, b) = (load(&d.join("frame1.png")), load(&d.join("frame2.png")));
        for q in presets.split(',') {
            let mut o = FlowOptions::from_name(q).unwrap();
            apply_overrides(&mut o, &overrides);
            if !overrides.is_empty() {
                println!("({q} with overrides {overrides})");
            }
            let n = match (q, size) {
                (_, "1280x720") => 12,
                _ => 40,
            };
            bidirectional(&a, &b, &o).unwrap();
            let c = cpu_ms();
            let mut walls = Vec::with_capacity(n);
            for _ in 0..n {
                let t = std::time::Instant::now();
                bidirectional(&a, &b, &o).unwrap();
                walls.push(t.elapsed().as_secs_f64() * 1000.0);
            }
            let bi = (cpu_ms() - c) / n as f64;
            walls.sort_by(f64::total_cmp);
            let wall = walls[n / 2];
            // The same work handing one FlowPair back each call (a stream's flow stage).
            let mo = MaskOptions::default();
            let mut pair = FlowPair::empty();
            bidirectional_into(&a, &b, &o, &mo, &mut pair).unwrap();
            let c = cpu_ms();
            for _ in 0..n {
                bidirectional_into(&a, &b, &o, &mo, &mut pair).unwrap();
            }
            let bi_into = (cpu_ms() - c) / n as f64;
            // What the composite runs: only the masks it reads (fb error, M_edge), into a
            // reused FlowPair.
            let mc = MaskOptions {
                set: MaskSet::FbAndEdge,
                ..MaskOptions::default()
            };
            let mut cpair = FlowPair::empty();
            bidirectional_into(&a, &b, &o, &mc, &mut cpair).unwrap();
            let c = cpu_ms();
            let mut cwalls = Vec::with_capacity(n);
            for _ in 0..n {
                let t = std::time::Instant::now();
                bidirectional_into(&a, &b, &o, &mc, &mut cpair).unwrap();
                cwalls.push(t.elapsed().as_secs_f64() * 1000.0);
            }
            let bi_comp = (cpu_ms() - c) / n as f64;
            cwalls.sort_by(f64::total_cmp);
            let cwall = cwalls[n / 2];
            let c = cpu_ms();
            for _ in 0..n {
                estimate_flow(&a, &b, &o, None).unwrap();
            }
            let one = (cpu_ms() - c) / n as f64;
            let (f, bk) = (
                estimate_flow(&a, &b, &o, None).unwrap(),
                estimate_flow(&b, &a, &o, None).unwrap(),
            );
            let c = cpu_ms();
            for _ in 0..n {
                compute_masks(&f, &bk, &MaskOptions::default()).unwrap();
            }
            let m = (cpu_ms() - c) / n as f64;
            println!("brushflow {size} {q}: bidirectional median wall {wall:.2} ms; CPU time: bidirectional {bi:.1} ms (into a reused FlowPair {bi_into:.1} ms), one direction {one:.1} ms, masks of one direction {m:.1} ms per call");
            println!("brushflow {size} {q}: with the masks composite reads (fb error, M_edge) into a reused FlowPair: median wall {cwall:.2} ms, CPU {bi_comp:.1} ms per call");
        }
    }
}

/// `BRUSHFLOW_BENCH_OVERRIDE="field=value,..."` (integer fields) for parameter studies of the
/// CPU-time figures.
fn apply_overrides(o: &mut FlowOptions, spec: &str) {
    for kv in spec.split(',').filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').expect("field=value");
        let n: usize = v.parse().expect("integer");
        match k {
            "patch_stride" => o.patch_stride = n,
            "finest_scale" => o.finest_scale = n,
            "gd_iterations" => o.gd_iterations = n,
            "var_iterations" => o.var_iterations = n,
            "sor_iterations" => o.sor_iterations = n,
            "full_res_iterations" => o.full_res_iterations = n,
            _ => panic!("unknown field {k}"),
        }
    }
}

fn opencv_peer() {
    let Some(dev) = dev() else { return };
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/peers/dis_compare.py");
    let threads = rayon::current_num_threads().to_string();
    match std::process::Command::new("python3")
        .arg(&script)
        .args(["--time-only", "--threads", &threads, "--dev"])
        .arg(&dev)
        .output()
    {
        Ok(out) if out.status.success() => {
            println!(
                "OpenCV DIS peer, same run, {threads} threads: {}",
                String::from_utf8_lossy(&out.stdout).trim()
            );
        }
        Ok(out) => eprintln!(
            "OpenCV peer timing failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => eprintln!("OpenCV peer timing not run (python3: {e})"),
    }
}

criterion_group!(benches, bench_flow);

/// `BRUSHFLOW_BENCH_QUICK=1` skips the criterion groups (CPU-time figures and OpenCV only).
fn main() {
    // As the `brushflow` binary runs (see `brushflow::alloc`); `BRUSHFLOW_BENCH_SYSTEM_ALLOC=1`
    // measures with glibc's default settings instead.
    if std::env::var_os("BRUSHFLOW_BENCH_SYSTEM_ALLOC").is_none() {
        let kept = brushflow::alloc::retain_freed_memory();
        println!("allocator: freed memory retained as the brushflow binary does: {kept}");
    } else {
        println!("allocator: glibc defaults");
    }
    if std::env::var_os("BRUSHFLOW_BENCH_QUICK").is_none() {
        benches();
    }
    cpu_times();
    opencv_peer();
    Criterion::default().configure_from_args().final_summary();
}
