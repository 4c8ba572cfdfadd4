//! Profiles the motion prior in tract op by op: runs `Prior::run_profiled` on a real pair (two
//! frames of a dev triplet, or any two images), after a warm-up call that builds the plans, and
//! prints the wall time per op class (tract's op names, summed over the six pieces and averaged
//! over the calls), per piece, and of the glue steps; plus the median of plain `Prior::run`.
//!
//! cargo run --release --example prior_profile -- [--scale 1.0] [--calls 5]
//!     [--models models] [--json OUT.json] FRAME0.png FRAME1.png

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use brushflow::frame::rgb8_to_f32;
use brushflow::model::prior::{OpTime, Prior, PRIOR_DIR};

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut scale, mut calls, mut models, mut json) = (1.0f64, 5usize, None, None);
    let mut frames = vec![];
    while let Some(a) = args.next() {
        match a.as_str() {
            "--scale" => scale = args.next().unwrap().parse().unwrap(),
            "--calls" => calls = args.next().unwrap().parse().unwrap(),
            "--models" => models = Some(PathBuf::from(args.next().unwrap())),
            "--json" => json = Some(PathBuf::from(args.next().unwrap())),
            _ => frames.push(PathBuf::from(a)),
        }
    }
    assert_eq!(frames.len(), 2, "two frames expected");
    let load = |p: &PathBuf| {
        rgb8_to_f32(
            &image::open(p)
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
                .to_rgb8(),
        )
    };
    let (i0, i1) = (load(&frames[0]), load(&frames[1]));
    let models = models.unwrap_or_else(brushflow::model::default_models_dir);
    let prior = Prior::open(&models.join(PRIOR_DIR)).unwrap();
    let (h, w, _) = i0.dim();
    let t0 = Instant::now();
    prior.prepare(h, w, scale).unwrap();
    let plan_s = t0.elapsed().as_secs_f64();
    prior.run(&i0, &i1, 0.5, scale).unwrap();

    let mut plain = vec![];
    for _ in 0..calls {
        let t0 = Instant::now();
        prior.run(&i0, &i1, 0.5, scale).unwrap();
        plain.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mut all: Vec<OpTime> = vec![];
    let mut profiled = vec![];
    for _ in 0..calls {
        let t0 = Instant::now();
        prior.run_profiled(&i0, &i1, 0.5, scale, &mut all).unwrap();
        profiled.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let n = calls as f64;
    let mut by_op: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut by_piece: BTreeMap<String, f64> = BTreeMap::new();
    let mut by_piece_op: BTreeMap<(String, String), f64> = BTreeMap::new();
    for o in &all {
        let ms = o.time.as_secs_f64() * 1e3 / n;
        let e = by_op.entry(o.op.clone()).or_default();
        e.0 += ms;
        e.1 += 1;
        *by_piece.entry(o.piece.clone()).or_default() += ms;
        *by_piece_op
            .entry((o.piece.clone(), o.op.clone()))
            .or_default() += ms;
    }
    let total: f64 = by_op.values().map(|v| v.0).sum();
    println!(
        "prior {w}x{h} scale {scale}: plans {plan_s:.2} s; run median {:.1} ms, profiled run \
         median {:.1} ms (sum of nodes + glue {total:.1} ms), {calls} calls",
        median(&mut plain),
        median(&mut profiled)
    );
    let mut ops: Vec<_> = by_op.iter().collect();
    ops.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    println!(
        "{:<28} {:>10} {:>6} {:>7}",
        "op class", "ms/call", "nodes", "share"
    );
    for (op, (ms, k)) in &ops {
        println!(
            "{op:<28} {ms:>10.2} {:>6} {:>6.1}%",
            k / calls,
            100.0 * ms / total
        );
    }
    println!("{:<28} {:>10}", "piece", "ms/call");
    for (p, ms) in &by_piece {
        println!("{p:<28} {ms:>10.2}");
    }
    println!("{:<12} {:<28} {:>10}", "piece", "op class", "ms/call");
    for ((p, op), ms) in &by_piece_op {
        if *ms >= 0.5 {
            println!("{p:<12} {op:<28} {ms:>10.2}");
        }
    }
    if let Some(path) = json {
        let v = serde_json::json!({
            "size": format!("{w}x{h}"),
            "scale": scale,
            "calls": calls,
            "run_median_ms": median(&mut plain),
            "profiled_median_ms": median(&mut profiled),
            "by_op_ms": by_op.iter().map(|(k, v)| (k.clone(), v.0)).collect::<BTreeMap<_, _>>(),
            "by_piece_ms": by_piece,
            "by_piece_op_ms": by_piece_op.iter().map(|((p, o), v)| (format!("{p}/{o}"), *v)).collect::<BTreeMap<_, _>>(),
        });
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
}
