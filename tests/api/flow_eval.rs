//! Accuracy evaluation of the flow presets on every ground-truth flow of the dev set (ignored by
//! default: it is a measurement, not a check). Run:
//!
//! `cargo test --release --test flow_eval -- --ignored --nocapture`
//!
//! Extra ground truth (e.g. pan flows regenerated with `make_pan_set.py` into a scratch copy of
//! the dev folder) is read from `BRUSHFLOW_EXTRA_DEV=/path/to/devcopy` (its `triplets/*/flowAB.flo`).
//! With `BRUSHFLOW_EVAL_JSON=out.json` the table is also written as JSON (read by
//! `benches/peers/dis_compare.py --rust-json`).

use brushflow::flow::{estimate_flow, FlowField, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, GrayF32};
use std::path::{Path, PathBuf};

fn load(p: &Path) -> GrayF32 {
    luma(&rgb8_to_f32(&image::open(p).unwrap().to_rgb8()))
}

/// (name, frame A, frame B, ground-truth flow A -> B).
fn items(dev: &Path) -> Vec<(String, PathBuf, PathBuf, PathBuf)> {
    let mut v = Vec::new();
    let mut add = |root: &Path, tag: &str| {
        let mut dirs: Vec<_> = std::fs::read_dir(root.join("triplets"))
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        dirs.sort();
        for d in dirs {
            let mut flos: Vec<_> = std::fs::read_dir(&d)
                .unwrap()
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "flo"))
                .collect();
            flos.sort();
            for f in flos {
                let stem = f.file_stem().unwrap().to_string_lossy().to_string();
                let ab = stem.trim_start_matches("flow");
                if ab.len() != 2 {
                    continue;
                }
                let (a, b) = (&ab[0..1], &ab[1..2]);
                let name = format!("{tag}{}/{}", d.file_name().unwrap().to_string_lossy(), stem);
                v.push((
                    name,
                    d.join(format!("frame{a}.png")),
                    d.join(format!("frame{b}.png")),
                    f,
                ));
            }
        }
    };
    add(dev, "");
    if let Ok(extra) = std::env::var("BRUSHFLOW_EXTRA_DEV") {
        add(Path::new(&extra), "extra:");
    }
    // An extra folder is a copy of the dev set: keep each flow once.
    let mut seen = std::collections::HashSet::new();
    v.retain(|it| seen.insert(it.0.trim_start_matches("extra:").to_string()));
    v
}

/// (AEE all pixels, AEE in-frame pixels, average angular error in degrees).
fn errors(f: &FlowField, gt: &FlowField) -> (f64, f64, f64) {
    let (w, h) = (gt.width(), gt.height());
    let (mut all, mut inf, mut ninf, mut ang) = (0.0f64, 0.0f64, 0usize, 0.0f64);
    for y in 0..h {
        for x in 0..w {
            let (gu, gv) = (gt.u[[y, x]] as f64, gt.v[[y, x]] as f64);
            let (u, v) = (f.u[[y, x]] as f64, f.v[[y, x]] as f64);
            let e = ((u - gu).powi(2) + (v - gv).powi(2)).sqrt();
            all += e;
            let (xs, ys) = (x as f64 + gu, y as f64 + gv);
            if xs >= 0.0 && xs <= (w - 1) as f64 && ys >= 0.0 && ys <= (h - 1) as f64 {
                inf += e;
                ninf += 1;
            }
            let c = (u * gu + v * gv + 1.0)
                / ((u * u + v * v + 1.0).sqrt() * (gu * gu + gv * gv + 1.0).sqrt());
            ang += c.clamp(-1.0, 1.0).acos().to_degrees();
        }
    }
    let n = (w * h) as f64;
    (all / n, inf / ninf.max(1) as f64, ang / n)
}

/// `BRUSHFLOW_EVAL_OVERRIDE="field=value,..."` for parameter studies.
fn apply_overrides(o: &mut FlowOptions, spec: &str) {
    for kv in spec.split(',').filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').expect("field=value");
        let f: f32 = v.parse().expect("number");
        match k {
            "patch_size" => o.patch_size = f as usize,
            "patch_stride" => o.patch_stride = f as usize,
            "finest_scale" => o.finest_scale = f as usize,
            "coarsest_scale" => o.coarsest_scale = Some(f as usize),
            "gd_iterations" => o.gd_iterations = f as usize,
            "spatial_propagation" => o.spatial_propagation = f != 0.0,
            "var_iterations" => o.var_iterations = f as usize,
            "sor_iterations" => o.sor_iterations = f as usize,
            "sor_omega" => o.sor_omega = f,
            "alpha" => o.alpha = f,
            "delta" => o.delta = f,
            "gamma" => o.gamma = f,
            "full_res_iterations" => o.full_res_iterations = f as usize,
            _ => panic!("unknown field {k}"),
        }
    }
}

#[test]
#[ignore]
fn flow_eval_table() {
    let dev = require_dev!();
    let list = items(&dev);
    let presets: Vec<String> = std::env::var("BRUSHFLOW_EVAL_PRESETS")
        .unwrap_or_else(|_| "fast,balanced,best".into())
        .split(',')
        .map(String::from)
        .collect();
    let overrides = std::env::var("BRUSHFLOW_EVAL_OVERRIDE").unwrap_or_default();
    let mut elapsed = vec![0.0f64; presets.len()];
    let mut json = String::from("[\n");
    println!(
        "{:<48} {:>9} {:>10} {:>10} {:>8}",
        "item", "preset", "AEE_all", "AEE_infr", "AAE_deg"
    );
    let mut mean = vec![(0.0, 0.0, 0.0); presets.len()];
    for (name, a, b, f) in &list {
        let (ia, ib) = (load(a), load(b));
        let gt = FlowField::read_flo(f).unwrap();
        for (pi, p) in presets.iter().enumerate() {
            let mut o = FlowOptions::from_name(p).unwrap();
            apply_overrides(&mut o, &overrides);
            let t = std::time::Instant::now();
            let fl = estimate_flow(&ia, &ib, &o, None).unwrap();
            elapsed[pi] += t.elapsed().as_secs_f64() * 1000.0;
            let (e_all, e_in, aae) = errors(&fl, &gt);
            mean[pi].0 += e_all / list.len() as f64;
            mean[pi].1 += e_in / list.len() as f64;
            mean[pi].2 += aae / list.len() as f64;
            println!("{name:<48} {p:>9} {e_all:>10.4} {e_in:>10.4} {aae:>8.3}");
            json.push_str(&format!(
                "  {{\"item\": \"{name}\", \"method\": \"brushflow_{p}\", \"aee_all\": {e_all}, \"aee_inframe\": {e_in}, \"aae_deg\": {aae}}},\n"
            ));
        }
    }
    for (pi, p) in presets.iter().enumerate() {
        println!(
            "{:<48} {p:>9} {:>10.4} {:>10.4} {:>8.3}",
            "MEAN", mean[pi].0, mean[pi].1, mean[pi].2
        );
        println!(
            "(rough wall time, not a benchmark: {p} {:.1} ms per pair)",
            elapsed[pi] / list.len() as f64
        );
    }
    if json.ends_with(",\n") {
        json.truncate(json.len() - 2);
        json.push('\n');
    }
    json.push_str("]\n");
    if let Ok(out) = std::env::var("BRUSHFLOW_EVAL_JSON") {
        std::fs::write(out, json).unwrap();
    }
}
