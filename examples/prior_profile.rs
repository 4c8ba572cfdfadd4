//! Profiles the motion prior in tract op by op: runs `Prior::run_profiled` on a real pair (two
//! frames of a dev triplet, or any two images), after a warm-up call that builds the plans, and
//! prints the wall time per op class (tract's op names, over the six pieces: each node's minimum
//! over the calls, summed, and the median over calls of the per-call sums), per piece, and of the
//! glue steps; plus the min and median of plain `Prior::run` calls.
//!
//! cargo run --release --example prior_profile -- [--scale 1.0] [--calls 5] [--threads N]
//!     [--cpu] [--models models] [--json OUT.json] FRAME0.png FRAME1.png
//!
//! `--threads 1 --cpu` (with `RAYON_NUM_THREADS=1` for the glue) times each node by the process's
//! CPU time with everything on one thread: the op-by-op figures least disturbed by other
//! processes on a shared machine (compare with `training/prior/profile_torch.py --threads 1
//! --cpu`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use brushflow::frame::rgb8_to_f32;
use brushflow::model::prior::{OpTime, Prior, PRIOR_DIR};

fn main() {
    // As the binary does: freed buffers stay in the process (no page faults per new buffer).
    brushflow::alloc::retain_freed_memory();
    let mut args = std::env::args().skip(1);
    let (mut scale, mut calls, mut models, mut json) = (1.0f64, 5usize, None, None);
    let (mut threads, mut cpu) = (0usize, false);
    let mut frames = vec![];
    while let Some(a) = args.next() {
        match a.as_str() {
            "--scale" => scale = args.next().unwrap().parse().unwrap(),
            "--calls" => calls = args.next().unwrap().parse().unwrap(),
            "--models" => models = Some(PathBuf::from(args.next().unwrap())),
            "--json" => json = Some(PathBuf::from(args.next().unwrap())),
            "--threads" => threads = args.next().unwrap().parse().unwrap(),
            "--cpu" => cpu = true,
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
    let prior = Prior::open(&models.join(PRIOR_DIR))
        .unwrap()
        .with_threads(threads);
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
    // One list of node times per call (the same nodes in the same order every call).
    let mut calls_t: Vec<Vec<OpTime>> = vec![];
    let mut profiled = vec![];
    for _ in 0..calls {
        let mut times = vec![];
        let t0 = Instant::now();
        prior
            .run_profiled(&i0, &i1, 0.5, scale, &mut times)
            .unwrap();
        profiled.push(t0.elapsed().as_secs_f64() * 1e3);
        calls_t.push(times);
    }
    let n_nodes = calls_t[0].len();
    assert!(calls_t.iter().all(|c| c.len() == n_nodes));
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let ms = |o: &OpTime| if cpu { o.cpu } else { o.time }.as_secs_f64() * 1e3;
    // Per node, its minimum over the calls (the figure least disturbed by other processes on a
    // shared machine), summed per op class and per piece; beside it the median over calls of
    // the per-call class sums.
    let mut by_op: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut by_piece: BTreeMap<String, f64> = BTreeMap::new();
    let mut by_piece_op: BTreeMap<(String, String), f64> = BTreeMap::new();
    for k in 0..n_nodes {
        let o = &calls_t[0][k];
        let m = calls_t
            .iter()
            .map(|c| ms(&c[k]))
            .fold(f64::INFINITY, f64::min);
        let e = by_op.entry(o.op.clone()).or_default();
        e.0 += m;
        e.1 += 1;
        *by_piece.entry(o.piece.clone()).or_default() += m;
        *by_piece_op
            .entry((o.piece.clone(), o.op.clone()))
            .or_default() += m;
    }
    let mut nodes: Vec<(String, String, String, f64)> = (0..n_nodes)
        .map(|k| {
            let o = &calls_t[0][k];
            let m = calls_t
                .iter()
                .map(|c| ms(&c[k]))
                .fold(f64::INFINITY, f64::min);
            (o.piece.clone(), o.node.clone(), o.op.clone(), m)
        })
        .collect();
    nodes.sort_by(|a, b| b.3.total_cmp(&a.3));
    let mut med: BTreeMap<String, f64> = BTreeMap::new();
    for op in by_op.keys() {
        let mut sums: Vec<f64> = calls_t
            .iter()
            .map(|c| c.iter().filter(|o| &o.op == op).map(ms).sum())
            .collect();
        med.insert(op.clone(), median(&mut sums));
    }
    let total: f64 = by_op.values().map(|v| v.0).sum();
    let (plain_min, profiled_min) = (
        plain.iter().copied().fold(f64::INFINITY, f64::min),
        profiled.iter().copied().fold(f64::INFINITY, f64::min),
    );
    println!(
        "prior {w}x{h} scale {scale}, threads {threads} (0: all cores), per-node {}: plans {plan_s:.2} s; run min {plain_min:.1} median {:.1} \
         ms, profiled run min {profiled_min:.1} median {:.1} ms, sum of per-node minima \
         {total:.1} ms, {calls} calls",
        if cpu { "process CPU time" } else { "wall time" },
        median(&mut plain),
        median(&mut profiled)
    );
    let mut ops: Vec<_> = by_op.iter().collect();
    ops.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    println!(
        "{:<28} {:>10} {:>10} {:>6} {:>7}",
        "op class", "min-sum ms", "median ms", "nodes", "share"
    );
    for (op, (m, k)) in &ops {
        println!(
            "{op:<28} {m:>10.2} {:>10.2} {k:>6} {:>6.1}%",
            med[*op],
            100.0 * m / total
        );
    }
    println!("{:<28} {:>10}", "piece", "min-sum ms");
    for (p, m) in &by_piece {
        println!("{p:<28} {m:>10.2}");
    }
    println!("{:<12} {:<28} {:>10}", "piece", "op class", "min-sum ms");
    for ((p, op), m) in &by_piece_op {
        if *m >= 0.5 {
            println!("{p:<12} {op:<28} {m:>10.2}");
        }
    }
    if let Some(path) = json {
        let v = serde_json::json!({
            "size": format!("{w}x{h}"),
            "scale": scale,
            "calls": calls,
            "threads": threads,
            "clock": if cpu { "process cpu" } else { "wall" },
            "run_ms": plain,
            "profiled_ms": profiled,
            "by_op_min_sum_ms": by_op.iter().map(|(k, v)| (k.clone(), v.0)).collect::<BTreeMap<_, _>>(),
            "by_op_median_ms": med,
            "nodes": by_op.iter().map(|(k, v)| (k.clone(), v.1)).collect::<BTreeMap<_, _>>(),
            "by_piece_min_sum_ms": by_piece,
            "nodes_min_ms": nodes,
            "by_piece_op_min_sum_ms": by_piece_op.iter().map(|((p, o), v)| (format!("{p}/{o}"), *v)).collect::<BTreeMap<_, _>>(),
        });
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
}
