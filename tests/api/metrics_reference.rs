//! brushflow's per-frame metrics against the reference values of
//! tests/reference/make_metric_refs.py (score.py, scikit-image, the PyTorch export), on real dev
//! images read from ../shared at test time.

use crate::support as common;

use brushflow::metrics::nets::{resize_longer, LpipsAlex, NetOptions, VggStyle, STYLE_SIDE};
use brushflow::metrics::{psnr_rgb8, sharpness_ratio, ssim_rgb8, ssim_y8};
use serde_json::Value;
use std::path::Path;

fn refs() -> Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/metric_refs.json");
    serde_json::from_str(&std::fs::read_to_string(p).expect("metric_refs.json")).expect("json")
}

fn load(dev: &Path, item: &str, file: &str) -> image::RgbImage {
    image::open(dev.join("triplets").join(item).join(file))
        .expect("dev image")
        .to_rgb8()
}

fn pairs(dev: &Path) -> Vec<(Value, image::RgbImage, image::RgbImage)> {
    refs()["pairs"]
        .as_array()
        .expect("pairs")
        .iter()
        .map(|r| {
            let item = r["item"].as_str().unwrap();
            let gt = load(dev, item, r["truth"].as_str().unwrap());
            let pr = load(dev, item, r["pred"].as_str().unwrap());
            (r.clone(), gt, pr)
        })
        .collect()
}

fn close(what: &str, r: &Value, key: &str, got: f64, tol: f64) -> f64 {
    let want = r[key].as_f64().unwrap();
    let d = (got - want).abs();
    assert!(
        (got - want).abs() <= tol,
        "{what} {} {}: {key} = {got}, reference {want} (tolerance {tol})",
        r["item"],
        r["pred"]
    );
    d
}

/// Prints the largest difference seen per metric (visible with `--nocapture`).
fn report(what: &str, diffs: &[f64]) {
    eprintln!(
        "{what}: max |brushflow - reference| = {:.3e} over {} pairs",
        diffs.iter().fold(0.0f64, |a, &b| a.max(b)),
        diffs.len()
    );
}

#[test]
fn psnr_ssim_sharpness_equal_score_py_and_skimage() {
    let dev = require_dev!();
    let mut d: [Vec<f64>; 4] = Default::default();
    for (r, gt, pr) in pairs(&dev) {
        d[0].push(close(
            "psnr",
            &r,
            "psnr",
            psnr_rgb8(&gt, &pr).unwrap().db,
            1e-4,
        ));
        d[1].push(close(
            "ssim",
            &r,
            "ssim",
            ssim_rgb8(&gt, &pr).unwrap(),
            1e-4,
        ));
        d[2].push(close(
            "ssim_y",
            &r,
            "ssim_y",
            ssim_y8(&gt, &pr).unwrap(),
            1e-4,
        ));
        let sh = sharpness_ratio(&gt, &pr).unwrap().unwrap();
        d[3].push(close("sharpness", &r, "sharpness", sh, 1e-4));
    }
    for (name, v) in ["psnr", "ssim", "ssim_y", "sharpness"].iter().zip(&d) {
        report(name, v);
    }
}

#[test]
fn lpips_equals_score_py_and_the_pytorch_export() {
    let dev = require_dev!();
    let lp = LpipsAlex::load(&NetOptions::default()).unwrap();
    let (mut ds, mut de) = (vec![], vec![]);
    for (r, gt, pr) in pairs(&dev) {
        let d = lp.distance(&gt, &pr).unwrap();
        ds.push(close("lpips vs score.py", &r, "lpips_alex", d, 1e-3));
        de.push(close("lpips vs torch export", &r, "lpips_export", d, 2e-5));
    }
    report("lpips vs score.py", &ds);
    report("lpips vs torch export", &de);
}

#[test]
fn style_equals_the_pytorch_export_and_the_fp32_style_loss() {
    let dev = require_dev!();
    if !common::style_net_built() {
        return;
    }
    let vgg = VggStyle::load(&NetOptions::default()).unwrap();
    let (mut re, mut rf): (Vec<f64>, Vec<f64>) = (vec![], vec![]);
    for (r, gt, pr) in pairs(&dev) {
        let hw = &r["truth_resized_hw"];
        let res = resize_longer(&gt, STYLE_SIDE);
        assert_eq!(
            (res.dim().0 as u64, res.dim().1 as u64),
            (hw[0].as_u64().unwrap(), hw[1].as_u64().unwrap())
        );
        for c in 0..3 {
            let m = res
                .index_axis(ndarray::Axis(2), c)
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>()
                / (res.dim().0 * res.dim().1) as f64;
            let want = r["truth_resized_mean"][c].as_f64().unwrap();
            assert!((m - want).abs() < 1e-6, "resized mean {m} vs {want}");
        }
        let d = vgg.distance(&gt, &pr).unwrap();
        let rel = |key: &str| {
            let want = r[key].as_f64().unwrap();
            (d - want).abs() / want.abs().max(1e-12)
        };
        assert!(
            rel("style_export") < 1e-3,
            "{} style {d} vs export {}",
            r["item"],
            r["style_export"]
        );
        assert!(
            rel("style_fp32") < 5e-3,
            "{} style {d} vs fp32 {}",
            r["item"],
            r["style_fp32"]
        );
        re.push(rel("style_export"));
        rf.push(rel("style_fp32"));
    }
    report("style vs torch export (relative)", &re);
    report("style vs fp32 torch style loss (relative)", &rf);
}
