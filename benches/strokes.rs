//! Stroke analysis speed at 640x360 (issue: all fields in <= 15 ms on the 2-core machine).
//!
//! Runs criterion on `analyze` (all fields) and `edges_and_contours` (E and C only), prints the
//! per-step split (median over repeated `analyze_with_report` calls), and, for scale, one OpenCV
//! DIS MEDIUM flow on the same frame pair timed in the same session by
//! `benches/peers/strokes_scale_dis.py` (skipped with a note when python3/cv2 is missing).
//! Frames: `../shared/data/dev/triplets/anim_bbb_f0011` frame1/frame3 (640x360) when present,
//! otherwise a generated 640x360 pattern (then no DIS comparison). `STROKES_KERNELS=1` also
//! times each public building block alone; `RAYON_NUM_THREADS=1` gives the single-core cost.
//!
//! Run: `cargo bench --bench strokes` (about 30 s).

use std::path::PathBuf;
use std::time::Duration;

use brushflow::frame::{rgb8_to_f32, RgbF32};
use brushflow::strokes::{analyze, analyze_with_report, edges_and_contours, StrokeOptions};
use criterion::{criterion_group, criterion_main, Criterion};

const TRIPLET: &str = "anim_bbb_f0011";

fn dev_triplet() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/dev/triplets")
        .join(TRIPLET);
    p.join("frame1.png").is_file().then_some(p)
}

fn frame() -> (RgbF32, String) {
    if let Some(dir) = dev_triplet() {
        let img = image::open(dir.join("frame1.png"))
            .expect("dev frame")
            .to_rgb8();
        return (rgb8_to_f32(&img), format!("{TRIPLET}/frame1.png"));
    }
    // Generated stand-in: rings and stripes with noise-free texture.
    let (w, h) = (640usize, 360usize);
    let img = RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let (fx, fy) = (x as f32, y as f32);
        let r = ((fx - 320.0).powi(2) + (fy - 180.0).powi(2)).sqrt();
        let v = 0.5 + 0.25 * (r * 0.2).sin() + 0.2 * ((fx * 0.05 + fy * 0.11 + c as f32).sin());
        v.clamp(0.0, 1.0)
    });
    (img, "generated 640x360".to_string())
}

fn per_step_split(img: &RgbF32, opts: &StrokeOptions) {
    let runs = 40;
    let mut rows: Vec<(String, Vec<f64>)> = Vec::new();
    let mut totals = Vec::new();
    let mut counts = (0, 0, 0.0);
    for _ in 0..runs {
        let (_, r) = analyze_with_report(img, opts).expect("analyze");
        if rows.is_empty() {
            rows = r
                .timings
                .iter()
                .map(|t| (t.step.to_string(), Vec::new()))
                .collect();
        }
        for (row, t) in rows.iter_mut().zip(&r.timings) {
            row.1.push(t.ms);
        }
        totals.push(r.total_ms);
        counts = (r.contour_count, r.segment_count, r.mean_fit_error);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    println!("per-step split over {runs} analyze_with_report calls (ms; the machine is shared, so");
    println!("the minimum is the least disturbed run):");
    println!("  {:<14} {:>8} {:>8}", "step", "median", "min");
    let (mut sum, mut sum_min) = (0.0, 0.0);
    for (name, mut v) in rows {
        let m = median(&mut v);
        let lo = v[0];
        sum += m;
        sum_min += lo;
        println!("  {name:<14} {m:8.3} {lo:8.3}");
    }
    println!("  {:<14} {sum:8.3} {sum_min:8.3}", "sum");
    let mt = median(&mut totals);
    println!("  {:<14} {mt:8.3} {:8.3}", "total", totals[0]);
    println!(
        "  contours {}, segments {}, mean fit error {:.3} px",
        counts.0, counts.1, counts.2
    );
}

/// Process CPU time (all threads), seconds.
fn cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Wall and process CPU time of whole calls, `analyze` (branches overlapped) and
/// `analyze_with_report` (steps in sequence) interleaved so both see the same machine load: on a
/// shared machine the CPU time (work actually done, all threads) is steadier than the wall time.
fn wall_and_cpu(img: &RgbF32, opts: &StrokeOptions) {
    let runs = 40;
    let mut t: [(Vec<f64>, Vec<f64>); 2] = Default::default();
    for i in 0..2 * runs {
        let (t0, c0) = (std::time::Instant::now(), cpu_seconds());
        if i % 2 == 0 {
            analyze(img, opts).expect("analyze");
        } else {
            analyze_with_report(img, opts).expect("analyze");
        }
        t[i % 2].0.push(t0.elapsed().as_secs_f64() * 1e3);
        t[i % 2].1.push((cpu_seconds() - c0) * 1e3);
    }
    for (name, (mut wall, mut cpu)) in ["analyze (overlapped)", "analyze_with_report (sequential)"]
        .into_iter()
        .zip(t)
    {
        wall.sort_by(|a, b| a.total_cmp(b));
        cpu.sort_by(|a, b| a.total_cmp(b));
        println!(
            "{name}, {runs} calls: wall median {:.3} ms (min {:.3}); process CPU median {:.3} ms (min {:.3}), {} threads",
            wall[runs / 2],
            wall[0],
            cpu[runs / 2],
            cpu[0],
            rayon::current_num_threads()
        );
    }
}

fn dis_for_scale() {
    let Some(dir) = dev_triplet() else {
        println!("DIS comparison skipped: dev triplet {TRIPLET} not found");
        return;
    };
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/peers/strokes_scale_dis.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(dir.join("frame1.png"))
        .arg(dir.join("frame3.png"))
        .output();
    match out {
        Ok(o) if o.status.success() => {
            println!(
                "for scale, same session: {}",
                String::from_utf8_lossy(&o.stdout).trim()
            )
        }
        Ok(o) => println!(
            "DIS comparison failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => println!("DIS comparison skipped: cannot run python3: {e}"),
    }
}

/// Single kernels through the public building blocks (median ms of `runs` calls).
fn kernels(img: &RgbF32, opts: &StrokeOptions) {
    use brushflow::strokes::*;
    let runs = 30;
    let time = |name: &str, f: &mut dyn FnMut()| {
        let mut v: Vec<f64> = (0..runs)
            .map(|_| {
                let t = std::time::Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        v.sort_by(|a, b| a.total_cmp(b));
        println!(
            "  kernel {name:<22} median {:8.3} min {:8.3}",
            v[runs / 2],
            v[0]
        );
    };
    let g = gray(img);
    let s = gaussian_blur(&g, opts.gaussian_sigma);
    let (gx, gy) = sobel(&s);
    let st = structure_tensor(&gx, &gy, opts.tensor_sigma).unwrap();
    let (edges, _) = canny(&g, opts).unwrap();
    let mask = edges.mapv(|e| (e == 0) as u8);
    let l = lab_l(img).mapv(|v| v / 100.0);
    let chains = trace_contours(&edges);
    time("gray", &mut || drop(gray(img)));
    time("gaussian_blur", &mut || {
        drop(gaussian_blur(&g, opts.gaussian_sigma))
    });
    time("sobel", &mut || drop(sobel(&s)));
    time("canny (from gray)", &mut || drop(canny(&g, opts).unwrap()));
    time("trace_contours", &mut || drop(trace_contours(&edges)));
    time("fit_bezier (all chains)", &mut || {
        for c in &chains {
            drop(fit_bezier(c, opts.bezier_tolerance));
        }
    });
    time("structure_tensor", &mut || {
        drop(structure_tensor(&gx, &gy, opts.tensor_sigma).unwrap())
    });
    time("direction_coherence", &mut || {
        drop(direction_coherence(&st))
    });
    time("edt", &mut || drop(edt(&mask)));
    time("lab_l", &mut || drop(lab_l(img)));
    time("local_variance", &mut || {
        drop(local_variance(&l, opts.window).unwrap())
    });
    time("local_entropy", &mut || {
        drop(local_entropy(&l, opts.window, opts.entropy_bins).unwrap())
    });
}

fn bench(c: &mut Criterion) {
    let (img, name) = frame();
    let opts = StrokeOptions::default();
    println!(
        "frame: {name}, rayon threads: {}",
        rayon::current_num_threads()
    );
    // Warm the thread pool and lookup tables before timing.
    analyze(&img, &opts).expect("analyze");
    if std::env::var_os("STROKES_KERNELS").is_some() {
        kernels(&img, &opts);
    }
    per_step_split(&img, &opts);
    wall_and_cpu(&img, &opts);
    let mut g = c.benchmark_group("strokes_640x360");
    g.sample_size(30)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("analyze_all_fields", |b| {
        b.iter(|| analyze(&img, &opts).expect("analyze"))
    });
    g.bench_function("edges_and_contours", |b| {
        b.iter(|| edges_and_contours(&img, &opts).expect("edges"))
    });
    g.finish();
    dis_for_scale();
}

criterion_group!(benches, bench);
criterion_main!(benches);
