//! The GPU network layers against tract on the same ONNX file: a small depthwise-separable
//! U-Net (Conv with groups = channels and 1x1, stride-2 Conv, ConvTranspose, nearest Resize,
//! Concat, LeakyReLU, Sigmoid, Add) exported by tests/data/make_gpu_unet.py, run on real dev
//! crops (two frames stacked as 6 channels) at even and odd-multiple sizes.

use crate::support::gpu::{crop, load};
use brushflow::gpu::nn::{GpuNetwork, Network, Op};
use std::path::PathBuf;
use tract_onnx::prelude::*;

fn model_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/gpu_unet.onnx")
}

/// Two RGB crops stacked as a 1x6xHxW CHW input.
fn input(a: &brushflow::frame::RgbF32, b: &brushflow::frame::RgbF32) -> (Vec<f32>, [usize; 3]) {
    let (h, w, _) = a.dim();
    let mut v = vec![0f32; 6 * h * w];
    for c in 0..6 {
        let src = if c < 3 { a } else { b };
        for y in 0..h {
            for x in 0..w {
                v[(c * h + y) * w + x] = src[[y, x, c % 3]];
            }
        }
    }
    (v, [6, h, w])
}

fn tract_run(x: &[f32], shape: [usize; 3]) -> Vec<f32> {
    tract_run_model(&model_path(), x, shape)
}

fn tract_run_model(model: &std::path::Path, x: &[f32], shape: [usize; 3]) -> Vec<f32> {
    let plan = tract_onnx::onnx()
        .model_for_path(model)
        .unwrap()
        .with_input_fact(0, f32::fact([1, shape[0], shape[1], shape[2]]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let t = tract_ndarray::Array4::from_shape_vec((1, shape[0], shape[1], shape[2]), x.to_vec())
        .unwrap();
    let out = plan.run(tvec!(Tensor::from(t).into())).unwrap();
    out[0]
        .to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect()
}

#[test]
fn parses_the_unet_and_fuses_activations() {
    let net = Network::from_onnx(&model_path()).unwrap();
    let kinds: Vec<&str> = net
        .nodes
        .iter()
        .map(|n| match n.op {
            Op::Conv(..) => "conv",
            Op::ConvTranspose(..) => "convt",
            Op::Activation(_) => "act",
            Op::Upsample(..) => "up",
            Op::Concat => "concat",
            Op::Add => "add",
            Op::Slice(..) => "slice",
            Op::Softmax => "softmax",
        })
        .collect();
    assert!(kinds.contains(&"convt") && kinds.contains(&"up") && kinds.contains(&"concat"));
    // Every LeakyReLU / Sigmoid follows a convolution it alone reads: all fused.
    assert!(!kinds.contains(&"act"), "{kinds:?}");
    // A missing file and a non-ONNX file are errors.
    assert!(Network::from_onnx(std::path::Path::new("/nonexistent.onnx")).is_err());
    let tmp = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(tmp.path(), b"not a model").unwrap();
    assert!(Network::from_onnx(tmp.path()).is_err());
}

#[test]
fn gpu_unet_matches_tract_on_dev_crops() {
    let dev = require_dev!();
    let gpu = require_gpu!();
    let t = dev.join("triplets/stylized_fox_udnie_f0008");
    let (a, b) = (load(&t.join("frame1.png")), load(&t.join("frame3.png")));
    let net = GpuNetwork::new(gpu, Network::from_onnx(&model_path()).unwrap()).unwrap();
    for (x0, y0, w, h) in [(120, 80, 64, 48), (0, 0, 100, 36), (300, 200, 4, 4)] {
        let (x, shape) = input(&crop(&a, x0, y0, w, h), &crop(&b, x0, y0, w, h));
        let want = tract_run(&x, shape);
        let (oshape, got) = net.run(&x, shape).unwrap();
        assert_eq!(oshape, [3, h, w]);
        let maxd = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (g - w).abs())
            .fold(0f32, f32::max);
        eprintln!("unet {w}x{h}: max |gpu - tract| = {maxd:e}");
        assert!(maxd < 1e-4, "{w}x{h}: max difference {maxd}");
    }
    // A wrong input shape is an error, not a panic.
    assert!(net.run(&[0.0; 10], [6, 2, 2]).is_err());
}

/// The shipped refinement network (its Slice, Softmax, Tanh and Mul head included) on the GPU
/// against tract, on the network inputs of a real dev pair at an odd-multiple size.
#[test]
fn shipped_refinement_network_matches_tract() {
    let dev = require_dev!();
    let gpu = require_gpu!();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/brushflow-refine-v1.onnx");
    let net = Network::from_onnx(&path).unwrap();
    assert!(net.nodes.iter().any(|n| matches!(n.op, Op::Softmax)));
    assert!(net.nodes.iter().any(|n| matches!(n.op, Op::Slice(..))));
    let net = GpuNetwork::new(gpu, net).unwrap();
    let t = dev.join("triplets/paint_scream_pan");
    let (a, b) = (load(&t.join("frame1.png")), load(&t.join("frame3.png")));
    for (w, h) in [(40, 24), (8, 8)] {
        let (ca, cb) = (crop(&a, 50, 40, w, h), crop(&b, 50, 40, w, h));
        // 17 channels: the two crops, their difference, and smooth ramps.
        let mut x = vec![0f32; 17 * h * w];
        for c in 0..17 {
            for y in 0..h {
                for xx in 0..w {
                    x[(c * h + y) * w + xx] = match c {
                        0..=2 => ca[[y, xx, c]],
                        3..=5 => cb[[y, xx, c - 3]],
                        6..=8 => (ca[[y, xx, c - 6]] - cb[[y, xx, c - 6]]).abs(),
                        _ => ((y * 3 + xx + c) % 17) as f32 / 17.0,
                    };
                }
            }
        }
        let want = tract_run_model(&path, &x, [17, h, w]);
        let (oshape, got) = net.run(&x, [17, h, w]).unwrap();
        assert_eq!(oshape, [6, h, w]);
        let maxd = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (g - w).abs())
            .fold(0f32, f32::max);
        eprintln!("refine net {w}x{h}: max |gpu - tract| = {maxd:e}");
        assert!(maxd < 1e-4, "{w}x{h}: max difference {maxd}");
        // A second run reuses the cached tensor buffers and gives the same values.
        let (_, again) = net.run(&x, [17, h, w]).unwrap();
        assert_eq!(again, got);
    }
}
