//! The motion prior (RIFE 4.2x IFNet as tract pieces + the Rust glue) against the goldens of
//! training/prior/golden (made by PyTorch pieces + training/prior/glue.py): the glue alone,
//! each piece on its golden inputs, and the whole chain on the golden pair, within the
//! tolerances of training/prior/golden/README.md. Without the built pieces (models/prior/) the
//! piece and chain tests print a SKIP line and pass (fail under CI=true).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::support as common;
use brushflow::frame::RgbF32;
use brushflow::model::prior::{self, Piece, Prior};
use brushflow::{Error, MethodKind, MethodSpec};
use ndarray::{Array3, ArrayD, IxDyn};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("training/prior/golden/nightcafe_320x192_t0.5")
}

/// Reads a little-endian C-order .npy of uint8, float16 or float32 as f32.
fn npy(path: &Path) -> ArrayD<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..6], b"\x93NUMPY", "{}", path.display());
    let (hl, start) = if bytes[6] == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        )
    };
    let header = std::str::from_utf8(&bytes[start..start + hl]).unwrap();
    assert!(!header.contains("'fortran_order': True"));
    let shape: Vec<usize> = header
        .split("'shape': (")
        .nth(1)
        .unwrap()
        .split(')')
        .next()
        .unwrap()
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    let data = &bytes[start + hl..];
    let values: Vec<f32> = if header.contains("'|u1'") {
        data.iter().map(|&b| b as f32).collect()
    } else if header.contains("'<f2'") {
        data.chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect()
    } else if header.contains("'<f4'") {
        data.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else {
        panic!("{}: unsupported dtype in {header}", path.display())
    };
    ArrayD::from_shape_vec(IxDyn(&shape), values).unwrap()
}

/// IEEE half -> f32 (exact).
fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0f32 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f32;
    match exp {
        0 => sign * frac * 2f32.powi(-24),
        31 if frac == 0.0 => sign * f32::INFINITY,
        31 => f32::NAN,
        _ => sign * (1.0 + frac / 1024.0) * 2f32.powi(exp - 15),
    }
}

/// A (1, C, H, W) golden as C x H x W.
fn chw(name: &str) -> Array3<f32> {
    let a = npy(&golden_dir().join(name));
    let s = a.shape().to_vec();
    assert_eq!(s.len(), 4, "{name}: {s:?}");
    a.into_shape_with_order((s[1], s[2], s[3])).unwrap()
}

/// The golden frame `frame{k}.npy` (uint8 H x W x 3) as the model input u8 / 255.
fn frame(k: usize) -> RgbF32 {
    let a = npy(&golden_dir().join(format!("frame{k}.npy")));
    let s = a.shape().to_vec();
    a.into_shape_with_order((s[0], s[1], s[2]))
        .unwrap()
        .mapv(|v| v / 255.0)
}

/// Worst `|got - want| / max(1, |want|)` and worst `|got - want|`.
fn errors<'a>(
    got: impl IntoIterator<Item = &'a f32>,
    want: impl IntoIterator<Item = &'a f32>,
) -> (f32, f32) {
    let (mut rel, mut abs) = (0.0f32, 0.0f32);
    for (g, w) in got.into_iter().zip(want) {
        let d = (g - w).abs();
        assert!(d.is_finite(), "non-finite value {g} vs {w}");
        abs = abs.max(d);
        rel = rel.max(d / w.abs().max(1.0));
    }
    (rel, abs)
}

/// The 320x192 set (the goldens' pieces), loaded once for the module's tests.
fn prior() -> Option<&'static Prior> {
    static PRIOR: OnceLock<Option<Prior>> = OnceLock::new();
    let dir = common::prior_set("320x192")?;
    PRIOR
        .get_or_init(|| Some(Prior::load(&dir).expect("the built prior loads")))
        .as_ref()
}

#[test]
fn glue_resize_matches_glue_py() {
    let src = chw("glue/src.npy");
    for f in [0.5, 0.25, 2.0, 4.0] {
        let want = chw(&format!("glue/resize_{f:?}.npy"));
        let got = prior::resize(src.view(), f);
        assert_eq!(got.dim(), want.dim(), "resize by {f}");
        let (_, abs) = errors(&got, &want);
        assert!(abs <= 1e-6, "resize by {f}: max |diff| {abs}");
    }
}

#[test]
fn glue_warp_matches_glue_py_and_grid_sample() {
    let src = chw("glue/src.npy");
    let flow = chw("glue/flow.npy");
    let got = prior::warp(src.view(), flow.view());
    let (_, abs) = errors(&got, &chw("glue/warp.npy"));
    assert!(abs <= 1e-6, "warp vs glue.py: max |diff| {abs}");
    let (_, gs) = errors(&got, &chw("glue/warp_grid_sample.npy"));
    assert!(gs <= 1.5e-5, "warp vs torch grid_sample: max |diff| {gs}");
}

/// A reproducible pseudo-random tensor with values in [lo, hi).
fn noise(shape: (usize, usize, usize), seed: u64, lo: f32, hi: f32) -> Array3<f32> {
    let mut st = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    Array3::from_shape_fn(shape, |_| {
        st = st
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((st >> 40) as f32 / (1u64 << 24) as f32)
    })
}

fn bits_equal(a: &Array3<f32>, b: &Array3<f32>) -> bool {
    a.dim() == b.dim()
        && a.iter()
            .zip(b.iter())
            .all(|(x, y)| x.to_bits() == y.to_bits())
}

#[test]
fn fast_glue_equals_the_reference_loops() {
    for (k, &(c, h, w)) in [(3, 24, 40), (4, 37, 53), (8, 64, 96), (1, 1, 5), (2, 5, 1)]
        .iter()
        .enumerate()
    {
        let x = noise((c, h, w), k as u64, -2.0, 2.0);
        // Flows up to 40 px: many samples clamp at the border.
        let flow = noise((2, h, w), 100 + k as u64, -40.0, 40.0);
        let want = prior::warp(x.view(), flow.view());
        let got = prior::warp_fast(&[x.view(), x.view()], flow.view());
        assert!(
            bits_equal(&got[0], &want) && bits_equal(&got[1], &want),
            "warp {c}x{h}x{w}"
        );
        for f in [
            2.0, 4.0, 8.0, 16.0, 32.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 1.0,
        ] {
            if ((h.min(w)) as f64 * f).floor() < 1.0 {
                continue;
            }
            let r = prior::resize(x.view(), f);
            assert!(
                bits_equal(&prior::resize_fast(x.view(), f), &r),
                "resize {f} {c}x{h}x{w}"
            );
            if f <= 1.0 {
                let wr = prior::resize(want.view(), f);
                let got = prior::warp_resize_fast(&[x.view()], flow.view(), f);
                assert!(bits_equal(&got[0], &wr), "warp+resize {f} {c}x{h}x{w}");
            }
        }
        let logit = noise((1, h, w), 200 + k as u64, -20.0, 20.0);
        let (w0, w1) = (
            noise((3, h, w), 300, 0.0, 1.0),
            noise((3, h, w), 301, 0.0, 1.0),
        );
        let (m, im) = prior::fuse(logit.view(), w0.view(), w1.view());
        let (m2, im2) = prior::fuse_fast(logit.view(), w0.view(), w1.view());
        assert_eq!(m, m2);
        assert!(bits_equal(&im, &im2), "fuse {h}x{w}");
    }
}

#[test]
fn fast_chain_equals_the_reference_chain() {
    let Some(dir) = common::prior_set("320x192") else {
        return;
    };
    let p = prior().unwrap();
    let r = Prior::load(&dir).unwrap().with_reference_glue(true);
    let (i0, i1) = (frame(0), frame(1));
    for (t, scale) in [(0.5, 1.0), (0.3, 0.5)] {
        let (a, b) = (
            p.run(&i0, &i1, t, scale).unwrap(),
            r.run(&i0, &i1, t, scale).unwrap(),
        );
        assert!(
            bits_equal(&a.image, &b.image),
            "image at t {t} scale {scale}"
        );
        assert!(bits_equal(&a.warped0, &b.warped0) && bits_equal(&a.warped1, &b.warped1));
        assert_eq!(a.flow_t0, b.flow_t0);
        assert_eq!(a.flow_t1, b.flow_t1);
        assert_eq!(a.mask, b.mask);
        assert_eq!(a.mask_logit, b.mask_logit);
    }
}

#[test]
fn glue_sizes_and_padding() {
    assert_eq!(prior::padded_size(360, 640, 1.0), (384, 640));
    assert_eq!(prior::padded_size(360, 640, 0.5), (384, 640));
    assert_eq!(prior::padded_size(720, 1280, 1.0), (768, 1280));
    assert_eq!(prior::padded_size(192, 320, 0.5), (256, 384));
    assert_eq!(prior::padded_size(64, 64, 1.0), (64, 64));
    // A zero flow is the identity; a flow past the border clamps to the edge.
    let x = Array3::from_shape_fn((2, 5, 7), |(c, y, x)| (c * 100 + y * 10 + x) as f32);
    let zero = Array3::<f32>::zeros((2, 5, 7));
    assert_eq!(prior::warp(x.view(), zero.view()), x);
    let far = Array3::from_elem((2, 5, 7), 100.0f32);
    let w = prior::warp(x.view(), far.view());
    assert!(w.iter().step_by(1).take(35).all(|&v| v == x[[0, 4, 6]]));
    assert_eq!(prior::resize(x.view(), 1.0), x);
    assert_eq!(prior::sigmoid(0.0), 0.5);
}

#[test]
fn each_piece_matches_its_golden() {
    let Some(p) = prior() else { return };
    let tol = 1e-3;
    // The encoder on frame 0.
    let img = frame(0);
    let (h, w, _) = img.dim();
    let x = Array3::from_shape_fn((3, h, w), |(c, y, xx)| img[[y, xx, c]]);
    let got = p.run_piece(Piece::Encoder, &[x.view()]).unwrap();
    let (rel, abs) = errors(&got[0], &chw("encoder.out0.npy"));
    eprintln!("prior piece encoder: feat max rel {rel:.2e} abs {abs:.2e}");
    assert!(rel <= tol, "encoder: {rel}");
    for i in 0..5 {
        let piece = Piece::Block(i);
        let first = chw(&format!("block{i}.{}.npy", piece.inputs()[0].0));
        let (_, bh, bw) = first.dim();
        let ins: Vec<Array3<f32>> = piece
            .inputs()
            .iter()
            .map(|&(name, _)| {
                let a = chw(&format!("block{i}.{name}.npy"));
                if name == "timestep" {
                    Array3::from_elem((1, bh, bw), a[[0, 0, 0]])
                } else {
                    a
                }
            })
            .collect();
        let views: Vec<_> = ins.iter().map(|a| a.view()).collect();
        let outs = p.run_piece(piece, &views).unwrap();
        for (&(name, _), got) in piece.outputs().iter().zip(&outs) {
            let path = golden_dir().join(format!("block{i}.{name}.npy"));
            if !path.is_file() {
                continue; // block4's out_feat is not stored (unused by the model)
            }
            let (rel, abs) = errors(got, &chw(&format!("block{i}.{name}.npy")));
            eprintln!("prior piece block{i}: {name} max rel {rel:.2e} abs {abs:.2e}");
            assert!(rel <= tol, "block{i} {name}: max rel {rel} (abs {abs})");
        }
    }
}

#[test]
fn whole_prior_matches_the_golden_pair() {
    let Some(p) = prior() else { return };
    let (i0, i1) = (frame(0), frame(1));
    let out = p.run(&i0, &i1, 0.5, 1.0).unwrap();
    let (h, w, _) = i0.dim();
    assert_eq!(out.image.dim(), (h, w, 3));
    // The image: within 1e-4 of the float32 PyTorch chain (the target is 1e-3).
    let want = chw("whole.image.npy");
    let got = Array3::from_shape_fn((3, h, w), |(c, y, x)| out.image[[y, x, c]]);
    let (_, image) = errors(&got, &want);
    // Flows: 1e-3 relative plus the f16 storage's half-ulp (2^-11 relative).
    let wflow = chw("whole.flow.npy");
    let planes = [
        &out.flow_t0.u,
        &out.flow_t0.v,
        &out.flow_t1.u,
        &out.flow_t1.v,
    ];
    let mut flow = 0.0f32;
    let mut flow_abs = 0.0f32;
    for (k, g) in planes.iter().enumerate() {
        for ((y, x), &v) in g.indexed_iter() {
            let wv = wflow[[k, y, x]];
            let d = (v - wv).abs();
            flow_abs = flow_abs.max(d);
            flow = flow.max(d - wv.abs() * 2f32.powi(-11));
            assert!(
                d <= 1e-3 * wv.abs().max(1.0) + wv.abs() * 2f32.powi(-11),
                "flow {k} at ({x}, {y}): {v} vs {wv}"
            );
        }
    }
    let wmask = chw("whole.mask.npy");
    let (_, mask) = errors(out.mask.iter(), wmask.iter());
    eprintln!(
        "prior whole chain vs golden: image {image:.2e}, flow {flow_abs:.2e} px ({flow:.2e} \
         over the f16 rounding), mask {mask:.2e}"
    );
    assert!(image <= 1e-4, "image max |diff| {image}");
    assert!(mask <= 1e-3, "mask max |diff| {mask}");
    // The image is the mask's blend of the two warped frames.
    for ((y, x, c), &v) in out.image.indexed_iter() {
        let m = out.mask[[y, x]];
        let b = m * out.warped0[[y, x, c]] + (1.0 - m) * out.warped1[[y, x, c]];
        assert!((v - b).abs() <= 1e-6);
    }
}

#[test]
fn padded_frames_and_scale_half() {
    let Some(p) = prior() else { return };
    // 300x180 pads to 320x192 (scale 1.0): every output has the frame's size.
    let crop = |k| frame(k).slice(ndarray::s![..180, ..300, ..]).to_owned();
    let (a, b) = (crop(0), crop(1));
    let out = p.run(&a, &b, 0.3, 1.0).unwrap();
    assert_eq!(out.image.dim(), (180, 300, 3));
    assert_eq!(out.warped0.dim(), (180, 300, 3));
    assert_eq!(out.mask.dim(), (180, 300));
    assert_eq!(out.flow_t1.u.dim(), (180, 300));
    assert!(out.image.iter().all(|v| v.is_finite()));
    // Scale 0.5 on the golden pair (padded to 384x256; the Rust chain equals the PyTorch port
    // there within 1e-4, checked with examples/prior_pair.rs): nearer scale 1.0's in-between
    // than the cross-fade of the pair is.
    let (i0, i1) = (frame(0), frame(1));
    let full = p.run(&i0, &i1, 0.5, 1.0).unwrap();
    let half = p.run(&i0, &i1, 0.5, 0.5).unwrap();
    assert_eq!(half.image.dim(), full.image.dim());
    let n = full.image.len() as f32;
    let mean = |a: &RgbF32| {
        a.iter()
            .zip(full.image.iter())
            .map(|(x, y)| (x - y).abs())
            .sum::<f32>()
            / n
    };
    let blend = ndarray::Zip::from(&i0)
        .and(&i1)
        .map_collect(|a, b| 0.5 * a + 0.5 * b);
    let (d_half, d_blend) = (mean(&half.image), mean(&blend));
    eprintln!("prior scale 0.5 vs 1.0: mean |diff| {d_half:.4} (cross-fade: {d_blend:.4})");
    assert!(d_half < 0.5 * d_blend, "{d_half} vs cross-fade {d_blend}");
}

#[test]
fn errors_are_typed() {
    let empty = tempfile::tempdir().unwrap();
    match Prior::open(empty.path()) {
        Err(Error::Model { path, problem }) => {
            assert_eq!(path, empty.path());
            assert!(problem.contains("make_prior_onnx.sh"), "{problem}");
        }
        Err(e) => panic!("expected Error::Model, got {e}"),
        Ok(_) => panic!("an empty folder opened"),
    }
    match Prior::load(empty.path()) {
        Err(Error::Model { path, .. }) => assert!(path.ends_with("encoder.onnx")),
        Err(e) => panic!("expected Error::Model, got {e}"),
        Ok(_) => panic!("an empty folder loaded"),
    }
    // A file that is not an ONNX graph.
    for piece in Piece::ALL {
        std::fs::write(empty.path().join(format!("{}.onnx", piece.name())), b"nope").unwrap();
    }
    assert!(matches!(
        Prior::load(empty.path()),
        Err(Error::Model { .. })
    ));
    // The method names the missing folder.
    let spec = MethodSpec {
        models_dir: Some(empty.path().to_path_buf()),
        ..MethodSpec::new(MethodKind::parse("prior").unwrap(), Default::default())
    };
    let e = spec.build().err().expect("no pieces, no method");
    assert!(matches!(e, Error::Model { .. }), "{e}");
    let Some(p) = prior() else { return };
    let (i0, i1) = (frame(0), frame(1));
    assert!(matches!(
        p.run(&i0, &i1, 0.5, 0.7),
        Err(Error::BadOption { .. })
    ));
    let small = i1.slice(ndarray::s![..64, .., ..]).to_owned();
    assert!(matches!(
        p.run(&i0, &small, 0.5, 1.0),
        Err(Error::Mismatch { .. })
    ));
    let bad = Array3::<f32>::zeros((2, 12, 20));
    assert!(matches!(
        p.run_piece(Piece::Encoder, &[bad.view()]),
        Err(Error::Mismatch { .. })
    ));
}

#[test]
fn prior_method_runs_the_prior() {
    let Some(dir) = common::prior_set("320x192") else {
        return;
    };
    let models = dir.parent().unwrap().parent().unwrap().to_path_buf();
    let spec = MethodSpec {
        models_dir: Some(models),
        ..MethodSpec::new(MethodKind::parse("prior").unwrap(), Default::default())
    };
    let m = spec.build().unwrap();
    assert_eq!(m.name(), "prior");
    let (i0, i1) = (frame(0), frame(1));
    let got = brushflow::interp::interpolate_pair(m.as_ref(), &i0, &i1, 0.5).unwrap();
    let want = prior().unwrap().run(&i0, &i1, 0.5, 1.0).unwrap().image;
    let d = got
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(d <= 1e-6, "method vs Prior::run: {d}");
}
