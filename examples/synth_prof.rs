//! Minimum-of-N timing of the synthesis pieces at 640x360 (robust to a loaded machine; the
//! criterion bench `benches/synth.rs` gives the full statistics).
//! cargo run --release --example synth_prof [-- REPS]

use brushflow::flow::FlowField;
use brushflow::frame::rgb8_to_f32;
use brushflow::post::{antialias, histogram_match, PostOptions};
use brushflow::synth::{standin, synthesize, warp, Ablate, Kernel, PairContext, SynthOptions};
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let only: Option<String> = std::env::args().nth(2);
    let d = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/dev/triplets/anim_bbb_f0011"
    );
    let ld = |p: &str| rgb8_to_f32(&image::open(format!("{d}/{p}")).unwrap().to_rgb8());
    let (i0, i1) = (ld("frame1.png"), ld("frame3.png"));
    let f = "/tmp/devflows/dis/anim_bbb_f0011";
    let v01 = FlowField::read_flo(format!("{f}/flow13.flo").as_ref()).unwrap();
    let v10 = FlowField::read_flo(format!("{f}/flow31.flo").as_ref()).unwrap();
    // CPU time of the whole process (all threads), ms, from /proc/self/stat (Linux; 100 Hz ticks).
    let cpu_ms = || -> f64 {
        let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
        let rest = s.rsplit(')').next().unwrap_or("");
        let f: Vec<&str> = rest.split_whitespace().collect();
        let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        (tick(11) + tick(12)) * 10.0
    };
    let time = |name: &str, f: &mut dyn FnMut()| {
        if only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            return;
        }
        let mut best = f64::MAX;
        let c0 = cpu_ms();
        for _ in 0..reps {
            let t = Instant::now();
            f();
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        let cpu = (cpu_ms() - c0) / reps as f64;
        println!("{name:40} wall min {best:7.2} ms, CPU {cpu:6.1} ms per call (all threads, {reps} calls)");
    };
    let o = SynthOptions::default();
    let p = PostOptions::default();
    time("standin masks", &mut || {
        drop(standin::pair_masks(&v01, &v10).unwrap())
    });
    let m = standin::pair_masks(&v01, &v10).unwrap();
    time("context", &mut || {
        drop(PairContext::with_masks(&i0, &i1, &v01, &v10, m.clone(), None, &o).unwrap())
    });
    {
        // The stream's path: flows and masks moved in (their copies are made before the timer).
        let (a0, a1) = (
            std::sync::Arc::new(i0.clone()),
            std::sync::Arc::new(i1.clone()),
        );
        if only
            .as_ref()
            .is_none_or(|o| "context from_owned".contains(o.as_str()))
        {
            let (mut best, mut cpu) = (f64::MAX, 0.0);
            for _ in 0..reps {
                let (f01, f10, mm) = (v01.clone(), v10.clone(), m.clone());
                let (t, c0) = (Instant::now(), cpu_ms());
                drop(
                    PairContext::from_owned(a0.clone(), a1.clone(), f01, f10, mm, None, &o)
                        .unwrap(),
                );
                cpu += cpu_ms() - c0;
                best = best.min(t.elapsed().as_secs_f64() * 1e3);
            }
            println!(
                "{:40} wall min {best:7.2} ms, CPU {:6.1} ms per call (all threads, {reps} calls)",
                "context from_owned",
                cpu / reps as f64
            );
        }
    }
    let ctx = PairContext::with_masks(&i0, &i1, &v01, &v10, m.clone(), None, &o).unwrap();
    time("synthesize default", &mut || {
        drop(synthesize(&ctx, 0.5, &o).unwrap())
    });
    let ob = SynthOptions {
        ablate: Ablate::parse("select").unwrap(),
        ..o.clone()
    };
    time("synthesize no-select", &mut || {
        drop(synthesize(&ctx, 0.5, &ob).unwrap())
    });
    let ol = SynthOptions {
        kernel: Kernel::Bilinear,
        ..o.clone()
    };
    time("synthesize bilinear", &mut || {
        drop(synthesize(&ctx, 0.5, &ol).unwrap())
    });
    let ot = SynthOptions {
        stroke_targets: true,
        ..o.clone()
    };
    let ctxt = PairContext::with_masks(&i0, &i1, &v01, &v10, m.clone(), None, &ot).unwrap();
    time("synthesize with stroke targets", &mut || {
        drop(synthesize(&ctxt, 0.5, &ot).unwrap())
    });
    time("warp bicubic (one frame)", &mut || {
        drop(warp(&i0, &v01.u, &v01.v, Kernel::Bicubic, -0.5).unwrap())
    });
    time("warp bilinear (one frame)", &mut || {
        drop(warp(&i0, &v01.u, &v01.v, Kernel::Bilinear, -0.5).unwrap())
    });
    let s = synthesize(&ctx, 0.5, &o).unwrap();
    time("post antialias", &mut || drop(antialias(&s, &p).unwrap()));
    time("post histmatch", &mut || {
        drop(histogram_match(&s, &i0, &i1, 0.5, &p).unwrap())
    });
}
