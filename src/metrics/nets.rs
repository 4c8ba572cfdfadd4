//! Learned metrics run by tract-onnx: LPIPS-alex (Zhang et al. 2018, v0.1) and the VGG-16 Gram
//! style distance (the paper's eqs. 9, 15, 16).
//!
//! Both networks are ONNX files in `models/` written by `models/export/export_lpips_vgg.py`
//! (sources and licences in `models/README.md`):
//! - `lpips_alex.onnx` maps an image 1x3xHxW in [-1, 1] (8-bit value / 127.5 - 1) to the five
//!   AlexNet ReLU taps, each unit-normalised over channels and multiplied by the square root of
//!   the LPIPS v0.1 linear weights (all >= 0), so LPIPS(x, y) = sum_l mean_hw sum_c
//!   (tap_l(x) - tap_l(y))^2, computed here in float64. Native resolution, as score.py.
//! - `vgg16_gram.onnx` maps an image 1x3xHxW in [0, 1] to the Gram matrices G^l (C_l x C_l) of
//!   relu1_1, relu2_1, relu3_1, relu4_1, relu5_1, G^l = F^l F^l^T / (H_l W_l C_l) (eq. 9/16 with
//!   w_m = 1). The style distance is sum_l (1/5) ||G^l(pred) - G^l(truth)||_F^2 (eq. 15,
//!   lambda_l = 1/5) on images first resized so their longer side is [`STYLE_SIDE`] = 256 px
//!   (bilinear with antialiasing, [`resize_longer`]), which keeps it cheap and scale-independent.
//!   The paper's encoder is VGG-19; VGG-16 has the same five layers and is what ships here.
//!
//! tract needs concrete input sizes: one optimized plan is built per (height, width) on first
//! use (~0.1-0.3 s) and cached; networks run on a private tract thread pool
//! ([`NetOptions::threads`]).

use crate::error::{Error, Result};
use ndarray::{Array2, Array3, Array4};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use tract_onnx::prelude::*;

/// Longer side, in pixels, of the images the style distance compares.
pub const STYLE_SIDE: usize = 256;
pub use crate::model::LPIPS_ALEX_FILE;
/// File name of the VGG-16 Gram network in the models folder.
pub const VGG_GRAM_FILE: &str = "vgg16_gram.onnx";

/// Where the metric networks come from and how many threads run them.
#[derive(Clone, Debug)]
pub struct NetOptions {
    /// Folder holding `lpips_alex.onnx` and `vgg16_gram.onnx`.
    pub models_dir: PathBuf,
    /// Threads of the tract pool (0 = all available cores).
    pub threads: usize,
}

impl Default for NetOptions {
    fn default() -> Self {
        NetOptions {
            models_dir: default_models_dir(),
            threads: 0,
        }
    }
}

pub use crate::model::default_models_dir;

fn tract_err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::model(path, format!("{what}: {e}"))
}

type Runnable = Arc<TypedRunnableModel>;

/// An ONNX network with one cached tract plan per input size.
struct SizedNet {
    path: PathBuf,
    model: InferenceModel,
    plans: Mutex<HashMap<(usize, usize), Runnable>>,
    executor: tract_linalg::multithread::Executor,
}

fn executor(threads: usize) -> tract_linalg::multithread::Executor {
    static POOLS: OnceLock<Mutex<HashMap<usize, tract_linalg::multithread::Executor>>> =
        OnceLock::new();
    let n = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    let mut pools = POOLS.get_or_init(Default::default).lock().unwrap();
    pools
        .entry(n)
        .or_insert_with(|| {
            tract_linalg::multithread::Executor::multithread_with_name(n, "metrics-tract")
        })
        .clone()
}

impl SizedNet {
    fn load(path: PathBuf, threads: usize) -> Result<Self> {
        if !path.is_file() {
            return Err(Error::model(
                &path,
                format!(
                    "metric network not found (expected the ONNX file from \
                 models/export/export_lpips_vgg.py; `bash models/export/make_vgg16_gram.sh` \
                 builds vgg16_gram.onnx, `eval --no-style` skips the style distance; \
                 set BRUSHFLOW_MODELS to another folder)"
                ),
            ));
        }
        let model = tract_onnx::onnx()
            .model_for_path(&path)
            .map_err(|e| tract_err(&path, "cannot parse ONNX", e))?;
        Ok(SizedNet {
            path,
            model,
            plans: Mutex::new(HashMap::new()),
            executor: executor(threads),
        })
    }

    fn plan(&self, h: usize, w: usize) -> Result<Runnable> {
        if let Some(p) = self.plans.lock().unwrap().get(&(h, w)) {
            return Ok(p.clone());
        }
        let plan = self
            .model
            .clone()
            .with_input_fact(0, f32::fact([1, 3, h, w]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| tract_err(&self.path, &format!("cannot plan for {w}x{h}"), e))?;
        self.plans.lock().unwrap().insert((h, w), plan.clone());
        Ok(plan)
    }

    /// Runs on a 1x3xHxW input, returns every output as an f32 array.
    fn run(&self, input: Array4<f32>) -> Result<Vec<ndarray::ArrayD<f32>>> {
        let (_, _, h, w) = input.dim();
        let plan = self.plan(h, w)?;
        let outs =
            tract_linalg::multithread::multithread_tract_scope(self.executor.clone(), || {
                plan.run(tvec!(Tensor::from(input).into()))
            })
            .map_err(|e| tract_err(&self.path, &format!("inference failed at {w}x{h}"), e))?;
        outs.iter()
            .map(|t| {
                t.to_plain_array_view::<f32>()
                    .map(|v| v.to_owned())
                    .map_err(|e| tract_err(&self.path, "output is not f32", e))
            })
            .collect()
    }
}

/// The five LPIPS taps of one image (each (C_l, H_l, W_l), already weighted by sqrt(w_c)).
#[derive(Clone, Debug)]
pub struct LpipsTaps {
    /// Tap tensors, shape (channels, height, width).
    pub taps: Vec<Array3<f32>>,
    /// Size of the image they came from (height, width).
    pub image_hw: (usize, usize),
}

/// LPIPS v0.1 with the AlexNet backbone, run by tract.
pub struct LpipsAlex {
    net: SizedNet,
}

/// AlexNet's tap sizes for an input side `n` (conv 11/4 pad 2, pool 3/2, conv 5 pad 2, pool 3/2).
fn alex_tap_side(n: usize) -> Option<usize> {
    let c1 = (n + 4).checked_sub(11)? / 4 + 1;
    let p1 = c1.checked_sub(3)? / 2 + 1;
    let p2 = p1.checked_sub(3)? / 2 + 1;
    Some(p2)
}

/// The smallest image side LPIPS-alex accepts (every tap keeps at least one pixel).
pub fn lpips_min_side() -> usize {
    (1..64).find(|&n| alex_tap_side(n).is_some()).unwrap_or(64)
}

/// An 8-bit RGB image as 1x3xHxW f32, each value mapped by `f`.
fn to_nchw(img: &image::RgbImage, f: impl Fn(u8) -> f32) -> Array4<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    Array4::from_shape_fn((1, 3, h, w), |(_, c, y, x)| f(raw[(y * w + x) * 3 + c]))
}

impl LpipsAlex {
    /// Loads `lpips_alex.onnx` from `opts.models_dir`.
    pub fn load(opts: &NetOptions) -> Result<Self> {
        Ok(LpipsAlex {
            net: SizedNet::load(opts.models_dir.join(LPIPS_ALEX_FILE), opts.threads)?,
        })
    }

    /// The five weighted taps of an 8-bit RGB image (input scaled to [-1, 1] as v / 127.5 - 1).
    pub fn taps(&self, img: &image::RgbImage) -> Result<LpipsTaps> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let min = lpips_min_side();
        if w < min || h < min {
            return Err(Error::frame_size(
                "LPIPS",
                w,
                h,
                format!("is too small (expected at least {min}x{min} pixels)"),
            ));
        }
        // the same f32 arithmetic as torch's `t / 127.5 - 1.0`
        let x = to_nchw(img, |v| v as f32 / 127.5 - 1.0);
        let outs = self.net.run(x)?;
        if outs.len() != 5 {
            return Err(Error::model(
                &self.net.path,
                format!("expected 5 outputs, got {}", outs.len()),
            ));
        }
        let taps = outs
            .into_iter()
            .map(|o| {
                let s = o.shape().to_vec();
                o.into_shape_with_order((s[1], s[2], s[3]))
                    .map_err(|e| Error::mismatch(format!("LPIPS tap shape {s:?}"), e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(LpipsTaps {
            taps,
            image_hw: (h, w),
        })
    }

    /// LPIPS distance of two 8-bit RGB images of the same size.
    pub fn distance(&self, a: &image::RgbImage, b: &image::RgbImage) -> Result<f64> {
        super::pixel::same_dimensions("LPIPS", a, b)?;
        lpips_from_taps(&self.taps(a)?, &self.taps(b)?)
    }
}

fn check_taps(a: &LpipsTaps, b: &LpipsTaps) -> Result<()> {
    if a.image_hw != b.image_hw || a.taps.len() != b.taps.len() {
        return Err(Error::mismatch(
            "LPIPS",
            format!(
                "taps of different images ({:?} vs {:?})",
                a.image_hw, b.image_hw
            ),
        ));
    }
    Ok(())
}

/// Per-tap distance maps: d_l(h, w) = sum_c (a_l - b_l)^2, shape (H_l, W_l).
fn tap_maps(a: &LpipsTaps, b: &LpipsTaps) -> Vec<Array2<f64>> {
    a.taps
        .iter()
        .zip(&b.taps)
        .map(|(p, q)| {
            let (c, h, w) = p.dim();
            let mut m = Array2::<f64>::zeros((h, w));
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        let d = (p[[ch, y, x]] - q[[ch, y, x]]) as f64;
                        m[[y, x]] += d * d;
                    }
                }
            }
            m
        })
        .collect()
}

/// LPIPS from two images' taps: the sum over taps of the spatial mean of d_l.
pub fn lpips_from_taps(a: &LpipsTaps, b: &LpipsTaps) -> Result<f64> {
    check_taps(a, b)?;
    Ok(tap_maps(a, b)
        .iter()
        .map(|m| m.sum() / m.len().max(1) as f64)
        .sum())
}

/// Per-pixel LPIPS map at image resolution (the lpips package's `spatial=True`: each d_l
/// upsampled bilinearly, half-pixel centres, to the image size, then summed over taps).
/// Its plain mean is close to, but not exactly, [`lpips_from_taps`]; use it for masked means.
pub fn lpips_map(a: &LpipsTaps, b: &LpipsTaps) -> Result<Array2<f64>> {
    check_taps(a, b)?;
    let (h, w) = a.image_hw;
    let mut out = Array2::<f64>::zeros((h, w));
    for m in tap_maps(a, b) {
        out += &upsample_bilinear(&m, h, w);
    }
    Ok(out)
}

/// Bilinear resize with half-pixel centres and no antialiasing (torch `interpolate(mode=
/// 'bilinear', align_corners=False)`), source coordinates clamped at 0.
pub fn upsample_bilinear(m: &Array2<f64>, oh: usize, ow: usize) -> Array2<f64> {
    let (ih, iw) = m.dim();
    let axis = |o: usize, n_in: usize, n_out: usize| {
        let s = ((o as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        (i0, i1, s - i0 as f64)
    };
    let ys: Vec<_> = (0..oh).map(|y| axis(y, ih, oh)).collect();
    let xs: Vec<_> = (0..ow).map(|x| axis(x, iw, ow)).collect();
    Array2::from_shape_fn((oh, ow), |(y, x)| {
        let (y0, y1, fy) = ys[y];
        let (x0, x1, fx) = xs[x];
        let top = m[[y0, x0]] * (1.0 - fx) + m[[y0, x1]] * fx;
        let bot = m[[y1, x0]] * (1.0 - fx) + m[[y1, x1]] * fx;
        top * (1.0 - fy) + bot * fy
    })
}

/// Output size (height, width) of [`resize_longer`]: the longer side becomes `side`, the other
/// `round(short * side / long)` (at least 1).
pub fn style_size(h: usize, w: usize, side: usize) -> (usize, usize) {
    let r = |short: usize, long: usize| {
        ((short as f64 * side as f64 / long as f64 + 0.5).floor() as usize).max(1)
    };
    if w >= h {
        (r(h, w), side)
    } else {
        (side, r(w, h))
    }
}

/// Triangle-filter weights of one axis (PIL / torch `antialias=True` bilinear): for each output
/// index, the first source index and the normalised weights.
fn aa_weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f64>)> {
    let scale = n_in as f64 / n_out as f64;
    let support = if scale >= 1.0 { scale } else { 1.0 };
    let inv = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..n_out)
        .map(|i| {
            let center = scale * (i as f64 + 0.5);
            let xmin = ((center - support + 0.5).trunc().max(0.0)) as usize;
            let xmax = ((center + support + 0.5).trunc() as usize).min(n_in);
            let mut ws: Vec<f64> = (xmin..xmax)
                .map(|j| {
                    let x = (j as f64 - center + 0.5) * inv;
                    (1.0 - x.abs()).max(0.0)
                })
                .collect();
            let t: f64 = ws.iter().sum();
            if t > 0.0 {
                ws.iter_mut().for_each(|v| *v /= t);
            }
            (xmin, ws)
        })
        .collect()
}

/// Resizes an (h, w, c) f32 image to (oh, ow) with the antialiased bilinear filter of torch's
/// `interpolate(mode='bilinear', antialias=True, align_corners=False)` (horizontal pass first).
pub fn resize_aa(img: &Array3<f32>, oh: usize, ow: usize) -> Array3<f32> {
    let (h, w, c) = img.dim();
    let wx = aa_weights(w, ow);
    let wy = aa_weights(h, oh);
    let mut tmp = Array3::<f32>::zeros((h, ow, c));
    for y in 0..h {
        for (x, (x0, ws)) in wx.iter().enumerate() {
            for ch in 0..c {
                let mut acc = 0.0f64;
                for (k, &wt) in ws.iter().enumerate() {
                    acc += wt * img[[y, x0 + k, ch]] as f64;
                }
                tmp[[y, x, ch]] = acc as f32;
            }
        }
    }
    let mut out = Array3::<f32>::zeros((oh, ow, c));
    for (y, (y0, ws)) in wy.iter().enumerate() {
        for x in 0..ow {
            for ch in 0..c {
                let mut acc = 0.0f64;
                for (k, &wt) in ws.iter().enumerate() {
                    acc += wt * tmp[[y0 + k, x, ch]] as f64;
                }
                out[[y, x, ch]] = acc as f32;
            }
        }
    }
    out
}

/// An 8-bit RGB image as [0, 1] f32, resized so its longer side is `side` ([`resize_aa`]).
pub fn resize_longer(img: &image::RgbImage, side: usize) -> Array3<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let a = Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
        img.as_raw()[(y * w + x) * 3 + c] as f32 / 255.0
    });
    let (oh, ow) = style_size(h, w, side);
    resize_aa(&a, oh, ow)
}

/// The five Gram matrices of one image (C_l x C_l, eq. 9 normalisation).
#[derive(Clone, Debug)]
pub struct StyleGrams(pub Vec<Array2<f32>>);

/// VGG-16 Gram matrices run by tract; see the module docs for the style distance.
pub struct VggStyle {
    net: SizedNet,
}

impl VggStyle {
    /// Loads `vgg16_gram.onnx` from `opts.models_dir`.
    pub fn load(opts: &NetOptions) -> Result<Self> {
        Ok(VggStyle {
            net: SizedNet::load(opts.models_dir.join(VGG_GRAM_FILE), opts.threads)?,
        })
    }

    /// Gram matrices of an 8-bit RGB image, resized so its longer side is 256 px.
    pub fn grams(&self, img: &image::RgbImage) -> Result<StyleGrams> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 {
            return Err(Error::frame_size("style", w, h, "is empty"));
        }
        let (oh, ow) = style_size(h, w, STYLE_SIDE);
        if oh.min(ow) < 16 {
            return Err(Error::frame_size(
                "style distance",
                w,
                h,
                format!(
                    "is too thin: resized to {ow}x{oh} it is too small for VGG's four poolings \
                     (expected an aspect ratio of at most 16:1)"
                ),
            ));
        }
        self.grams_of_resized(&resize_longer(img, STYLE_SIDE))
    }

    /// Gram matrices of an already resized (h, w, 3) image in [0, 1].
    pub fn grams_of_resized(&self, img: &Array3<f32>) -> Result<StyleGrams> {
        let (h, w, _) = img.dim();
        let x = Array4::from_shape_fn((1, 3, h, w), |(_, c, y, x)| img[[y, x, c]]);
        let outs = self.net.run(x)?;
        let grams = outs
            .into_iter()
            .map(|o| {
                let s = o.shape().to_vec();
                o.into_shape_with_order((s[1], s[2]))
                    .map_err(|e| Error::mismatch(format!("Gram shape {s:?}"), e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        if grams.len() != 5 {
            return Err(Error::model(
                &self.net.path,
                format!("expected 5 Gram outputs, got {}", grams.len()),
            ));
        }
        Ok(StyleGrams(grams))
    }

    /// Style distance of two 8-bit RGB images (any sizes: each is resized on its own).
    pub fn distance(&self, a: &image::RgbImage, b: &image::RgbImage) -> Result<f64> {
        Ok(style_distance(&self.grams(a)?, &self.grams(b)?))
    }
}

/// sum_l (1/L) ||G_a^l - G_b^l||_F^2 in float64 (eq. 15 with lambda_l = 1/5).
pub fn style_distance(a: &StyleGrams, b: &StyleGrams) -> f64 {
    let n = a.0.len().max(1) as f64;
    a.0.iter()
        .zip(&b.0)
        .map(|(p, q)| {
            p.iter()
                .zip(q.iter())
                .map(|(&x, &y)| {
                    let d = x as f64 - y as f64;
                    d * d
                })
                .sum::<f64>()
        })
        .sum::<f64>()
        / n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn style_size_keeps_aspect() {
        assert_eq!(style_size(360, 640, 256), (144, 256));
        assert_eq!(style_size(512, 512, 256), (256, 256));
        assert_eq!(style_size(400, 300, 256), (256, 192));
        assert_eq!(style_size(1, 1000, 256), (1, 256));
    }

    #[test]
    fn aa_weights_are_normalised_and_identity_at_scale_one() {
        for (i, o) in [(640, 256), (100, 256), (7, 3), (5, 5)] {
            for (_, ws) in aa_weights(i, o) {
                assert!((ws.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
        let id = aa_weights(5, 5);
        for (i, (x0, ws)) in id.iter().enumerate() {
            let nz: Vec<_> = ws.iter().enumerate().filter(|(_, &v)| v > 0.0).collect();
            assert_eq!(nz.len(), 1);
            assert_eq!(x0 + nz[0].0, i);
        }
    }

    #[test]
    fn upsample_of_constant_is_constant() {
        let m = Array2::from_elem((3, 4), 2.5);
        let u = upsample_bilinear(&m, 17, 9);
        assert!(u.iter().all(|&v| (v - 2.5).abs() < 1e-12));
    }

    #[test]
    fn alex_min_side() {
        assert!(alex_tap_side(lpips_min_side()).is_some());
        assert!(alex_tap_side(lpips_min_side() - 1).is_none());
    }
}
