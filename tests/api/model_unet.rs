//! The generator v2 (U-Net on the motion prior, src/model/unet.rs): tract against PyTorch on the
//! committed golden pair (training/golden-unet, made by training/export_unet.py from the shipped
//! checkpoint), the Rust recombination against unet.compose, and `brushflow dataset --prior`'s
//! tensors against the inference inputs, bit for bit. Without the built prior pieces
//! (models/prior/) the dataset test prints a SKIP line and passes (fails under CI=true).

use std::path::PathBuf;

use crate::support as common;
use brushflow::dataset::{read_npy, run_dataset, DatasetOptions};
use brushflow::method::{Keyframe, Method, Pair, Quality, StreamState};
use brushflow::methods::{unet_inputs_for, unet_inputs_with, Composite, CompositeOptions};
use brushflow::model::{self, prior::Prior, unet, RefineNet};
use ndarray::{Array3, Ix3, Ix4};

fn golden() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("training/golden-unet")
}

fn model_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/brushflow-unet-v2.onnx")
}

/// The shipped U-Net and its golden pair, or None with a SKIP line (a failure under CI=true).
fn shipped() -> Option<PathBuf> {
    if model_file().is_file() && golden().join("y.npy").is_file() {
        return Some(model_file());
    }
    assert!(
        !std::env::var("CI").is_ok_and(|v| v == "true"),
        "CI=true but {} or {} is missing",
        model_file().display(),
        golden().join("y.npy").display()
    );
    eprintln!(
        "SKIP: {} not shipped yet; golden checks skipped",
        model_file().display()
    );
    None
}

#[test]
fn tract_matches_torch_on_the_golden_pair() {
    let Some(file) = shipped() else {
        return;
    };
    let net = RefineNet::load_any(&file).expect("the shipped U-Net loads");
    assert_eq!(net.interface(), model::UNET_V2);
    let x = read_npy(&golden().join("x.npy"))
        .unwrap()
        .into_dimensionality::<Ix4>()
        .unwrap();
    let want = read_npy(&golden().join("y.npy")).unwrap();
    let got = net.run(x).unwrap();
    assert_eq!(got.shape(), want.shape());
    let worst = got
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-4, "tract vs torch: max |diff| {worst}");
}

#[test]
fn compose_matches_torch() {
    if shipped().is_none() {
        return;
    }
    let x = read_npy(&golden().join("x.npy")).unwrap();
    let x: Array3<f32> = x
        .index_axis_move(ndarray::Axis(0), 0)
        .into_dimensionality::<Ix3>()
        .unwrap();
    let y = read_npy(&golden().join("y.npy")).unwrap();
    let y = y
        .index_axis_move(ndarray::Axis(0), 0)
        .into_dimensionality::<Ix3>()
        .unwrap();
    let want = read_npy(&golden().join("compose.npy")).unwrap();
    let got = unet::compose(&x, y.view()).unwrap();
    assert_eq!(got.shape(), want.shape());
    let worst = got
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "compose vs unet.compose: max |diff| {worst}");
}

fn golden_v3() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("training/golden-unet3")
}

fn model_file_v3() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/brushflow-unet-v3.onnx")
}

/// The generator v3 (29 channels: v2's and the stroke targets) and its golden pair (made by
/// training/export_unet.py from the v3 checkpoint, the input a real v3 sample), or None with a
/// SKIP line (a failure under CI=true).
fn shipped_v3() -> Option<PathBuf> {
    if model_file_v3().is_file() && golden_v3().join("y.npy").is_file() {
        return Some(model_file_v3());
    }
    assert!(
        !std::env::var("CI").is_ok_and(|v| v == "true"),
        "CI=true but {} or {} is missing",
        model_file_v3().display(),
        golden_v3().join("y.npy").display()
    );
    eprintln!("SKIP: {} not shipped", model_file_v3().display());
    None
}

#[test]
fn v3_loads_as_its_own_interface_and_matches_torch() {
    let Some(file) = shipped_v3() else {
        return;
    };
    let net = RefineNet::load_any(&file).expect("the v3 U-Net loads");
    assert_eq!(net.interface(), model::UNET_V3);
    assert_eq!(net.interface().inputs, unet::UNET_IN_V3);
    assert!(net.interface().is_unet() && model::UNET_V2.is_unet());
    let x = read_npy(&golden_v3().join("x.npy"))
        .unwrap()
        .into_dimensionality::<Ix4>()
        .unwrap();
    assert_eq!(x.dim().1, unet::UNET_IN_V3);
    let want = read_npy(&golden_v3().join("y.npy")).unwrap();
    let got = net.run(x.clone()).unwrap();
    assert_eq!(got.shape(), want.shape());
    let worst = got
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-4, "tract vs torch (v3): max |diff| {worst}");
    let x3 = x.index_axis_move(ndarray::Axis(0), 0);
    let y = want
        .index_axis_move(ndarray::Axis(0), 0)
        .into_dimensionality::<Ix3>()
        .unwrap();
    let comp = read_npy(&golden_v3().join("compose.npy")).unwrap();
    let out = unet::compose(&x3, y.view()).unwrap();
    let worst = out
        .iter()
        .zip(comp.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "compose (v3): max |diff| {worst}");
    // A 24-channel input is refused by name, not run.
    assert!(net
        .run(ndarray::Array4::zeros((1, unet::UNET_IN, 32, 32)))
        .is_err());
}

#[test]
fn a_model_with_the_wrong_channels_is_refused_by_name() {
    // The v1 file is not a U-Net: loading it as one names the file and the expected shape.
    let v1 = model::default_model_path();
    let e = RefineNet::load_as(&v1, model::UNET_V2)
        .err()
        .expect("v1 is not a U-Net")
        .to_string();
    assert!(
        e.contains("brushflow-refine-v1.onnx") && e.contains("1x24xHxW"),
        "{e}"
    );
}

#[test]
fn dataset_tensors_equal_the_inference_inputs_bit_for_bit() {
    let Some(_) = common::prior_set("640x384") else {
        return;
    };
    let prior_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/prior");
    // A triplet of the bundled demo (frames 1, 2, 3), cropped to keep the test fast.
    let demo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/demo");
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&demo)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    frames.sort();
    assert!(frames.len() >= 3, "demo frames in {}", demo.display());
    let dir = tempfile::tempdir().unwrap();
    let trip = dir.path().join("triplets/a");
    std::fs::create_dir_all(&trip).unwrap();
    let load = |p: &PathBuf| {
        let img = image::open(p).unwrap().to_rgb8();
        image::imageops::crop_imm(&img, 0, 0, 160.min(img.width()), 96.min(img.height())).to_image()
    };
    let imgs: Vec<_> = frames[..3].iter().map(load).collect();
    for (k, img) in imgs.iter().enumerate() {
        img.save(trip.join(format!("frame{}.png", k + 1))).unwrap();
    }
    let out = dir.path().join("ds");
    run_dataset(&DatasetOptions {
        triplets: dir.path().join("triplets"),
        output: out.clone(),
        quality: Quality::Balanced,
        resume: false,
        prior: Some(prior_dir.clone()),
        crop: None,
    })
    .unwrap();
    let written = read_npy(&out.join("a/unet_x.npy")).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("a/meta.json")).unwrap()).unwrap();
    assert_eq!(meta["inputs_hash"], unet::inputs_hash().as_str());
    assert_eq!(meta["layout"], "unet-v3");
    assert_eq!(meta["channels"], unet::UNET_IN_V3);

    // The same pair through the inference path.
    let m = Composite::new(CompositeOptions::preset(Quality::Balanced)).unwrap();
    let key = |i: u64, img: &image::RgbImage| {
        let f = brushflow::frame::rgb8_to_f32(img);
        std::sync::Arc::new(Keyframe {
            index: i,
            pts: brushflow::frame::Rational::from_int(i),
            state: m.analyse(&f).unwrap(),
            image: std::sync::Arc::new(f),
        })
    };
    let (k0, k1) = (key(0, &imgs[0]), key(1, &imgs[2]));
    let state = m.flow(&k0, &k1).unwrap();
    let pair = Pair { k0, k1, state };
    let prior = Prior::open(&prior_dir).unwrap();
    let x = unet_inputs_with(
        &m,
        &prior,
        1.0,
        &pair,
        0.5,
        &mut StreamState::default(),
        unet::UNET_IN_V3,
    )
    .unwrap()
    .expect("the demo pair is refined");
    assert_eq!(written.shape(), x.shape());
    assert_eq!(x.shape()[0], unet::UNET_IN_V3);
    let differ = written
        .iter()
        .zip(x.iter())
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differ, 0,
        "{differ} values differ between dataset and inference"
    );
    // The stroke channels carry strokes (the demo has drawn outlines): E_target somewhere,
    // weights only in the documented levels, D* a unit doubled-angle vector where set.
    let st = x.slice(ndarray::s![unet::UNET_IN.., .., ..]);
    assert!(st.index_axis(ndarray::Axis(0), 0).iter().any(|&e| e > 0.5));
    for ((&c, &s), &wt) in st
        .index_axis(ndarray::Axis(0), 1)
        .iter()
        .zip(st.index_axis(ndarray::Axis(0), 2).iter())
        .zip(st.index_axis(ndarray::Axis(0), 4).iter())
    {
        assert!(
            wt == 0.0 || (0.35 - 1e-6..=1.0 + 1e-6).contains(&wt),
            "weight {wt}"
        );
        if wt > 0.0 {
            assert!((c.hypot(s) - 1.0).abs() < 1e-3, "D* ({c}, {s})");
        }
    }
    // A v2 network reads the same first 24 channels, computed without the stroke targets.
    let x2 = unet_inputs_for(&m, &prior, 1.0, &pair, 0.5, &mut StreamState::default())
        .unwrap()
        .expect("the demo pair is refined");
    assert_eq!(x2.shape()[0], unet::UNET_IN);
    let v2_part = x.slice(ndarray::s![..unet::UNET_IN, .., ..]);
    assert!(x2
        .iter()
        .zip(v2_part.iter())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}
