//! The learned method: tract against PyTorch on the golden pair, the Rust recombination against
//! the Python one, `brushflow dataset` tensors against the pipeline's, identical keyframes, and
//! the errors for bad model files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use brushflow::dataset::{read_npy, run_dataset, DatasetOptions};
use brushflow::frame::{Rational, RgbF32};
use brushflow::interp::{interpolate_pair, Keyframe, Method, Pair, Quality, StreamState};
use brushflow::methods::Learned;
use brushflow::model::{features, RefineNet};
use ndarray::{Array3, Array4, Ix3, Ix4};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shipped() -> PathBuf {
    root().join("models/brushflow-refine-v1.onnx")
}

fn golden(name: &str) -> ndarray::ArrayD<f32> {
    read_npy(&root().join("training/golden").join(name)).expect("golden file")
}

fn max_abs(a: &ndarray::ArrayD<f32>, b: &ndarray::ArrayD<f32>) -> f32 {
    assert_eq!(a.shape(), b.shape());
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn tract_matches_pytorch_on_the_golden_pair() {
    let net = RefineNet::load(&shipped()).unwrap();
    let x = golden("net_x.npy").into_dimensionality::<Ix4>().unwrap();
    let y = net.run(x).unwrap();
    let d = max_abs(&y, &golden("net_y.npy"));
    assert!(d < 1e-4, "tract vs PyTorch max |diff| = {d}");
}

#[test]
fn rust_recombination_matches_python() {
    let y = golden("compose_y.npy");
    let cand = golden("compose_cand.npy")
        .into_dimensionality::<Ix4>()
        .unwrap();
    let guide = golden("compose_guide.npy")
        .into_dimensionality::<ndarray::Ix2>()
        .unwrap();
    let (h, w) = guide.dim();
    let (hp, wp) = (y.shape()[2], y.shape()[3]);
    let inputs = features::Inputs {
        size: (h, w),
        net_size: (h / 2, w / 2),
        x: Array4::zeros((1, features::IN_CHANNELS, hp, wp)),
        cand,
        guide,
        masks: Array3::zeros((4, h, w)),
    };
    let out = features::compose(&inputs, &y.view()).unwrap().into_dyn();
    let d = max_abs(&out, &golden("compose_out.npy"));
    assert!(d < 1e-5, "Rust vs Python recombination max |diff| = {d}");
}

/// A textured test image (smooth colour waves plus strokes), shifted by `dx` pixels.
fn texture(w: usize, h: usize, dx: f32) -> RgbF32 {
    Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
        let xf = x as f32 - dx;
        let yf = y as f32;
        let v = 0.5
            + 0.25 * ((xf * 0.21 + c as f32).sin() * (yf * 0.13).cos())
            + 0.2 * (((xf + 2.0 * yf) * 0.05).sin() > 0.6) as u8 as f32;
        v.clamp(0.0, 1.0)
    })
}

fn save_png(img: &RgbF32, path: &Path) {
    brushflow::frame::f32_to_rgb8(img).save(path).unwrap();
}

#[test]
fn dataset_tensors_equal_the_pipeline_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let trip = dir.path().join("triplets/a");
    std::fs::create_dir_all(&trip).unwrap();
    let (w, h) = (70, 46); // odd network size (35 x 23) exercises the padding
    let imgs = [texture(w, h, 0.0), texture(w, h, 2.0), texture(w, h, 4.0)];
    for (i, im) in imgs.iter().enumerate() {
        save_png(im, &trip.join(format!("frame{}.png", i + 1)));
    }
    let out = dir.path().join("ds");
    run_dataset(&DatasetOptions {
        triplets: dir.path().join("triplets"),
        output: out.clone(),
        quality: Quality::Balanced,
        resume: false,
        prior: None,
        crop: None,
    })
    .unwrap();
    let x = read_npy(&out.join("a/x.npy")).unwrap();
    let cand = read_npy(&out.join("a/cand.npy")).unwrap();
    assert_eq!(x.shape(), &[1, features::IN_CHANNELS, 24, 40]);
    // The same inputs through the method the pipeline runs (from the 8-bit files, as dataset).
    let load = |i: usize| {
        brushflow::frame::rgb8_to_f32(
            &image::open(trip.join(format!("frame{i}.png")))
                .unwrap()
                .to_rgb8(),
        )
    };
    let m = Learned::new(Quality::Balanced, Some(&shipped())).unwrap();
    let key = |i: u64, img: RgbF32| {
        let state = m.analyse(&img).unwrap();
        Arc::new(Keyframe {
            index: i,
            pts: Rational::from_int(i),
            image: Arc::new(img),
            state,
        })
    };
    let (k0, k1) = (key(0, load(1)), key(1, load(3)));
    let state = m.flow(&k0, &k1).unwrap();
    let pair = Pair { k0, k1, state };
    let (_, inputs) = m.inputs(&pair, 0.5, &mut StreamState::default()).unwrap();
    let inputs = inputs.expect("network runs at t = 0.5");
    assert_eq!(max_abs(&inputs.x.into_dyn(), &x), 0.0);
    assert_eq!(max_abs(&inputs.cand.into_dyn(), &cand), 0.0);
    // Targets and masks have the documented shapes.
    let tg = read_npy(&out.join("a/targets.npy")).unwrap();
    assert_eq!(tg.shape(), &[7, h, w]);
    let _ = tg.into_dimensionality::<Ix3>().unwrap();
}

#[test]
fn identical_keyframes_give_the_keyframe() {
    let m = Learned::new(Quality::Balanced, Some(&shipped())).unwrap();
    let a = texture(64, 40, 0.0);
    for t in [0.25, 0.5, 0.75] {
        let out = interpolate_pair(&m, &a, &a, t).unwrap();
        let d = out
            .iter()
            .zip(a.iter())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(d <= 1.0 / 255.0, "t = {t}: max |diff| = {d}");
    }
}

#[test]
fn learned_runs_on_tiny_and_odd_frames() {
    let m = Learned::new(Quality::Balanced, Some(&shipped())).unwrap();
    for (w, h) in [(1, 1), (3, 2), (17, 9)] {
        let (a, b) = (texture(w, h, 0.0), texture(w, h, 1.0));
        let out = interpolate_pair(&m, &a, &b, 0.5).unwrap();
        assert_eq!(out.dim(), (h, w, 3));
        assert!(out.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    }
}

#[test]
fn bad_model_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("none.onnx");
    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"not a model").unwrap();
    let empty = dir.path().join("empty.onnx");
    std::fs::write(&empty, b"").unwrap();
    let wrong = root().join("models/lpips_alex.onnx");
    for p in [&missing, &garbage, &empty, &wrong] {
        let e = match Learned::new(Quality::Balanced, Some(p)) {
            Ok(_) => panic!("{} loaded", p.display()),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(&p.display().to_string()), "{e}");
        assert!(e.contains("1x17xHxW") && e.contains("1x6xHxW"), "{e}");
    }
    // --model with another method is refused.
    assert!(brushflow::MethodSpec {
        model: Some(wrong.clone()),
        ..brushflow::MethodSpec::new(brushflow::MethodKind::Composite, Quality::Fast)
    }
    .build()
    .is_err());
}

/// Flows and masks of a real pair (the composite method's), for the assembly tests.
fn pair_inputs(
    w: usize,
    h: usize,
) -> (
    RgbF32,
    RgbF32,
    brushflow::flow::FlowPair,
    brushflow::synth::PairMasks,
    RgbF32,
) {
    let (a, b) = (texture(w, h, 0.0), texture(w, h, 3.0));
    let fp = brushflow::flow::bidirectional(
        &brushflow::frame::luma(&a),
        &brushflow::frame::luma(&b),
        &brushflow::flow::FlowOptions::from_name("fast").unwrap(),
    )
    .unwrap();
    let masks = brushflow::synth::PairMasks {
        fb_err0: fp.forward_masks.fb_error.clone(),
        fb_err1: fp.backward_masks.fb_error.clone(),
        m_edge0: fp.forward_masks.edge.clone(),
        m_edge1: fp.backward_masks.edge.clone(),
    };
    let comp = (&a * 0.5 + &b * 0.5).mapv(|v| v.clamp(0.0, 1.0));
    (a, b, fp, masks, comp)
}

#[test]
fn fused_assembly_and_compose_equal_the_plain_references() {
    // Odd sizes (network size and padding), a size change in one workspace, and two times.
    let mut ws = features::Workspace::default();
    for (w, h, t) in [
        (71, 45, 0.5f32),
        (40, 24, 0.3),
        (71, 45, 0.7),
        (17, 13, 0.5),
    ] {
        let (a, b, fp, masks, comp) = pair_inputs(w, h);
        let fl = (&fp.forward, &fp.backward);
        let want = features::assemble_reference(&a, &b, fl, &masks, &comp, t).unwrap();
        features::assemble_into(&mut ws, &a, &b, fl, &masks, &comp, t).unwrap();
        let got = ws.inputs().unwrap();
        let d = |x: ndarray::ArrayD<f32>, y: ndarray::ArrayD<f32>| max_abs(&x, &y);
        let dx = d(got.x.clone().into_dyn(), want.x.clone().into_dyn());
        let dc = d(got.cand.clone().into_dyn(), want.cand.clone().into_dyn());
        let dg = d(got.guide.clone().into_dyn(), want.guide.clone().into_dyn());
        let dm = d(got.masks.clone().into_dyn(), want.masks.clone().into_dyn());
        eprintln!("{w}x{h} t={t}: x {dx:e}, cand {dc:e}, guide {dg:e}, masks {dm:e}");
        // The same arithmetic in another order of passes: equal within float rounding.
        assert!(dx < 1e-5 && dc < 1e-5 && dg < 1e-6 && dm < 1e-4);
        assert_eq!(got.net_size, want.net_size);
        // The fresh-buffer entry point is the same code.
        let fresh = features::assemble(&a, &b, fl, &masks, &comp, t).unwrap();
        assert_eq!(fresh.x, got.x);
        // Compose on a made-up network output with weights summing to 1 and a residual.
        let (_, _, hp, wp) = got.x.dim();
        let y = ndarray::Array4::from_shape_fn((1, 6, hp, wp), |(_, c, yy, xx)| {
            let v = ((yy * 7 + xx * 3 + c) % 11) as f32 / 11.0;
            if c < 3 {
                v
            } else {
                0.1 * (v - 0.5)
            }
        })
        .into_dyn();
        let fast = features::compose(got, &y.view()).unwrap();
        let slow = features::compose_reference(got, &y.view()).unwrap();
        let dd = max_abs(&fast.into_dyn(), &slow.into_dyn());
        assert!(dd < 1e-6, "compose fast vs reference {dd}");
    }
    // Mismatched sizes are errors, not panics.
    let (a, b, fp, masks, comp) = pair_inputs(20, 10);
    let small = texture(19, 10, 0.0);
    assert!(features::assemble_into(
        &mut ws,
        &a,
        &small,
        (&fp.forward, &fp.backward),
        &masks,
        &comp,
        0.5
    )
    .is_err());
    assert!(features::assemble(&a, &b, (&fp.forward, &fp.backward), &masks, &small, 0.5).is_err());
}
