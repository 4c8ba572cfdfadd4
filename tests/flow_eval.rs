//! Accuracy evaluation of the flow presets on every ground-truth flow of the dev set (ignored by
//! default: it is a measurement, not a check). Run:
//!
//! `cargo test --release --test flow_eval -- --ignored --nocapture`
//!
//! Extra ground truth (e.g. pan flows regenerated with `make_pan_set.py` into a scratch copy of
//! the dev folder) is read from `BRUSHFLOW_EXTRA_DEV=/path/to/devcopy` (its `triplets/*/flowAB.flo`).
//! With `BRUSHFLOW_EVAL_JSON=out.json` the table is also written as JSON (read by
//! `benches/peers/dis_compare.py --rust-json`).

mod common;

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

#[test]
#[ignore]
fn flow_eval_table() {
    let dev = require_dev!();
    let list = items(&dev);
    let presets = ["fast", "balanced", "best"];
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
            let o = FlowOptions::from_name(p).unwrap();
            let fl = estimate_flow(&ia, &ib, &o, None).unwrap();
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
