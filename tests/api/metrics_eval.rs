//! `brushflow eval` as a library call: triplets with --pred and --method, flows, sequences.

use crate::support as common;

use brushflow::flow::FlowField;
use brushflow::metrics::eval::read_rgb8;
use brushflow::metrics::{run_eval, EvalHooks, EvalOptions, FlowFn, Scorer, ScorerOptions};
use ndarray::Array2;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("brushflow_metrics_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
}

fn pan_frame(w: u32, h: u32, ox: i64) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        let sx = x as i64 + ox;
        let v =
            |a: i64, b: i64, k: i64| (((a * 29 + b * 7 + k * 61) ^ (a * b)).rem_euclid(241)) as u8;
        image::Rgb([
            v(sx, y as i64, 0),
            v(sx / 2, y as i64, 1),
            v(y as i64, sx / 3, 2),
        ])
    })
}

fn shift(w: usize, h: usize, u: f32) -> FlowField {
    FlowField {
        u: Array2::from_elem((h, w), u),
        v: Array2::zeros((h, w)),
    }
}

/// A stand-in flow estimator for a horizontal integer pan: the shift u in -4..=4 for which
/// b(x + u) best matches a(x) (sum of absolute differences).
fn best_shift(a: &Array2<f32>, b: &Array2<f32>) -> f32 {
    let (h, w) = a.dim();
    (-4i64..=4)
        .min_by(|&p, &q| {
            let sad = |u: i64| {
                let mut s = 0.0f64;
                for y in 0..h {
                    for x in 4..w - 4 {
                        s += (a[[y, x]] - b[[y, (x as i64 + u) as usize]]).abs() as f64;
                    }
                }
                s
            };
            sad(p).total_cmp(&sad(q))
        })
        .unwrap() as f32
}

#[test]
fn triplets_with_pred_match_direct_scores_and_report_errors() {
    let dev = require_dev!();
    let root = scratch("pred");
    let tdir = root.join("triplets");
    for item in ["paint_scream_pan", "anim_bbb_f0011"] {
        copy_dir(&dev.join("triplets").join(item), &tdir.join(item));
    }
    std::fs::write(
        root.join("manifest.json"),
        r#"[{"kind": "triplet", "name": "paint_scream_pan", "category": "pan"},
            {"kind": "triplet", "name": "anim_bbb_f0011", "category": "anim"}]"#,
    )
    .unwrap();
    // an external "prediction" for one item only: its frame1
    let pred = root.join("pred");
    std::fs::create_dir_all(pred.join("paint_scream_pan")).unwrap();
    std::fs::copy(
        tdir.join("paint_scream_pan/frame1.png"),
        pred.join("paint_scream_pan/pred.png"),
    )
    .unwrap();
    let args = EvalOptions {
        triplets: Some(tdir.clone()),
        pred: Some(pred.clone()),
        json: Some(root.join("out/eval.json")),
        markdown: Some(root.join("out/eval.md")),
        no_style: true,
        quiet: true,
        ..Default::default()
    };
    let rep = run_eval(&args, &EvalHooks::default()).unwrap();
    let items = rep.json["items"].as_array().unwrap();
    assert_eq!(items.len(), 2);
    let bad = items
        .iter()
        .find(|r| r["name"] == "anim_bbb_f0011")
        .unwrap();
    assert!(bad["error"].as_str().unwrap().contains("pred.png"), "{bad}");
    let ok = items
        .iter()
        .find(|r| r["name"] == "paint_scream_pan")
        .unwrap();
    assert_eq!(ok["category"], "pan");
    let scorer = Scorer::new(&ScorerOptions {
        style: false,
        ..Default::default()
    })
    .unwrap();
    let want = scorer
        .score_pair(
            &read_rgb8(&tdir.join("paint_scream_pan/frame2.png")).unwrap(),
            &read_rgb8(&tdir.join("paint_scream_pan/frame1.png")).unwrap(),
        )
        .unwrap();
    assert_eq!(ok["psnr"].as_f64().unwrap(), want.psnr);
    assert_eq!(ok["ssim"].as_f64().unwrap(), want.ssim);
    assert_eq!(ok["lpips"].as_f64(), want.lpips);
    assert_eq!(ok["style"], Value::Null);
    assert_eq!(ok["aee"], Value::Null); // no flow estimator given
    assert_eq!(rep.json["overall"]["n"], 1);
    assert_eq!(rep.json["overall"]["psnr"].as_f64().unwrap(), want.psnr);
    assert!(rep.json["per_category"].get("anim").is_none());
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("out/eval.json")).unwrap())
            .unwrap();
    assert_eq!(written, rep.json);
    let md = std::fs::read_to_string(root.join("out/eval.md")).unwrap();
    assert!(
        md.contains("| pan | 1 |") && md.contains("anim_bbb_f0011"),
        "{md}"
    );
    assert!(
        md.contains("| paint_scream_pan | pan |") && md.contains("| anim_bbb_f0011 | anim | error"),
        "{md}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn method_blend_with_flows_on_a_synthetic_pan() {
    let style = common::style_net_built();
    let root = scratch("blend");
    let item = root.join("triplets/pan");
    std::fs::create_dir_all(&item).unwrap();
    let (w, h) = (64u32, 48u32);
    for (i, ox) in [0, 3, 6].into_iter().enumerate() {
        pan_frame(w, h, ox)
            .save(item.join(format!("frame{}.png", i + 1)))
            .unwrap();
    }
    std::fs::write(
        item.join("meta.json"),
        r#"{"frame_times": [0.0, 1.0, 2.0]}"#,
    )
    .unwrap();
    shift(w as usize, h as usize, -3.0)
        .write_flo(&item.join("flow12.flo"))
        .unwrap();
    // a stand-in estimator that knows the pan: -3 px per frame step
    let est = |_: &ndarray::Array2<f32>, _: &ndarray::Array2<f32>| {
        Ok(shift(w as usize, h as usize, -3.0))
    };
    let flow: &FlowFn = &est;
    let args = EvalOptions {
        triplets: Some(root.join("triplets")),
        method: Some("blend".into()),
        quiet: true,
        no_style: !style,
        ..Default::default()
    };
    let hooks = EvalHooks {
        flow: Some(flow),
        ..Default::default()
    };
    let rep = run_eval(&args, &hooks).unwrap();
    let r = &rep.json["items"][0];
    assert!(r.get("error").is_none(), "{r}");
    assert_eq!(r["t"], 0.5);
    assert_eq!(r["category"], "?");
    assert!(r["psnr"].as_f64().unwrap() < 40.0); // a cross-fade of a pan is not the truth
    assert!(r["sharpness"].as_f64().unwrap() < 1.0);
    if style {
        assert!(r["style"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(r["aee"], 0.0);
    // eq. 27's eps leaves arccos(9 / (9 + 1e-9)) ~ 1e-3 degrees for equal vectors
    assert!(r["angular_error"].as_f64().unwrap() < 1e-2);
    assert_eq!(r["aee_indicative"], 0.0);
    // an unknown method without a predictor is refused before any work
    let bad = EvalOptions {
        method: Some("nope".into()),
        ..args.clone()
    };
    assert!(run_eval(&bad, &EvalHooks::default()).is_err());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn sequences_follow_the_seq_flicker_protocol() {
    let root = scratch("seq");
    let (w, h) = (64u32, 40u32);
    let seq = root.join("seqs/pan");
    let pred = root.join("pred/pan");
    let flows = root.join("flows/pan/flow");
    for d in [&seq, &pred, &flows] {
        std::fs::create_dir_all(d).unwrap();
    }
    // 6 frames: the first 5 are used (kept 1, 3, 5; re-made 2, 4)
    for i in 0..6 {
        let f = pan_frame(w, h, 2 * i);
        f.save(seq.join(format!("{:04}.png", i + 1))).unwrap();
        if i % 2 == 1 {
            f.save(pred.join(format!("{:04}.png", i + 1))).unwrap();
        }
        shift(w as usize, h as usize, -2.0)
            .write_flo(&flows.join(format!("{:04}.flo", i + 1)))
            .unwrap();
    }
    let args = EvalOptions {
        sequences: Some(root.join("seqs")),
        pred: Some(root.join("pred")),
        flows: Some(root.join("flows")),
        no_style: true,
        quiet: true,
        ..Default::default()
    };
    let rep = run_eval(&args, &EvalHooks::default()).unwrap();
    let r = &rep.json["items"][0];
    assert!(r.get("error").is_none(), "{r}");
    assert_eq!(r["frames_used"], 5);
    assert_eq!(r["interpolated"], 2);
    assert_eq!(r["psnr"], 100.0);
    assert_eq!(r["tlp"], 0.0);
    assert_eq!(r["e_warp"], 0.0);
    assert_eq!(r["tcm"], 1.0);
    // the built-in cross-fade flickers against the truth
    let blend = EvalOptions {
        pred: None,
        method: Some("blend".into()),
        ..args.clone()
    };
    let b = run_eval(&blend, &EvalHooks::default()).unwrap();
    let r = &b.json["items"][0];
    assert!(r["psnr"].as_f64().unwrap() < 100.0);
    assert!(r["tlp"].as_f64().unwrap() > 0.0);
    assert!(r["e_warp"].as_f64().unwrap() > 0.0);
    assert_eq!(b.json["overall"]["n"], 1);

    // flows from an estimator instead of files: both directions, so the occlusion test runs
    let est = |a: &Array2<f32>, b: &Array2<f32>| Ok(shift(a.ncols(), a.nrows(), best_shift(a, b)));
    let flow: &FlowFn = &est;
    let hooks = EvalHooks {
        flow: Some(flow),
        ..Default::default()
    };
    let no_files = EvalOptions {
        flows: None,
        ..args.clone()
    };
    let e = run_eval(&no_files, &hooks).unwrap();
    let r = &e.json["items"][0];
    assert_eq!(r["e_warp"], 0.0, "{r}");
    assert_eq!(r["e_warp_gt"], 0.0);
    assert_eq!(r["tcm"], 1.0);
    let _ = std::fs::remove_dir_all(&root);
}
