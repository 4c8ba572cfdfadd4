//! `brushflow flow A.png B.png --output AB.flo [--quality balanced] [--viz AB.png]
//! [--backward BA.flo] [--masks DIR]`: the flow stage as a command. [`FlowToolOptions`] says what
//! to read and write; [`run_flow_tool`] does the work (the binary only parses and calls it).

use super::{bidirectional, estimate_flow, flow_to_color, FlowField, FlowMasks, FlowOptions};
use crate::error::{Error, Result};
use crate::frame::{luma, rgb8_to_f32, GrayF32};
use ndarray::Array2;
use std::path::{Path, PathBuf};

/// What `brushflow flow` reads and writes.
#[derive(Clone, Debug)]
pub struct FlowToolOptions {
    /// First frame (any format the `image` crate reads).
    pub a: PathBuf,
    /// Second frame, same size.
    pub b: PathBuf,
    /// Output `.flo` of the flow A -> B.
    pub output: PathBuf,
    /// Quality preset: fast or balanced, or `dense` ([`FlowOptions::dense`], the slow
    /// full-resolution settings `eval` measures temporal metrics with).
    pub quality: String,
    /// Also write a colour-wheel PNG of the flow A -> B.
    pub viz: Option<PathBuf>,
    /// Also write the backward flow B -> A as `.flo`.
    pub backward: Option<PathBuf>,
    /// Write the masks of both directions as 8-bit PNGs into this folder (created if needed):
    /// `{fwd,bwd}_{occlusion,occlusion_confidence,edge,high_motion,static}.png`.
    pub masks: Option<PathBuf>,
}

fn load_luma(path: &Path) -> Result<GrayF32> {
    let img = crate::io::images::decode_image(path, &crate::io::Limits::default())?;
    Ok(luma(&rgb8_to_f32(&img.to_rgb8())))
}

fn save_png(img: &image::GrayImage, path: &Path) -> Result<()> {
    img.save(path).map_err(|e| Error::Image {
        path: path.into(),
        source: e,
    })
}

fn to_gray(a: &Array2<f32>) -> image::GrayImage {
    let (h, w) = a.dim();
    image::GrayImage::from_fn(w as u32, h as u32, |x, y| {
        image::Luma([crate::frame::quantize(a[[y as usize, x as usize]])])
    })
}

fn write_masks(dir: &Path, tag: &str, m: &FlowMasks) -> Result<()> {
    let occ = m.occlusion.mapv(|o| if o { 1.0 } else { 0.0 });
    for (name, a) in [
        ("occlusion", &occ),
        ("occlusion_confidence", &m.occlusion_confidence),
        ("edge", &m.edge),
        ("high_motion", &m.high_motion),
        ("static", &m.static_region),
    ] {
        save_png(&to_gray(a), &dir.join(format!("{tag}_{name}.png")))?;
    }
    Ok(())
}

/// Runs `brushflow flow`: reads A and B, estimates the flow with the chosen preset and writes
/// the requested outputs. Errors name the offending file or option.
pub fn run_flow_tool(args: &FlowToolOptions) -> Result<()> {
    let opts = match args.quality.as_str() {
        "dense" => FlowOptions::dense(),
        q => FlowOptions::from_name(q)?,
    };
    let a = load_luma(&args.a)?;
    let b = load_luma(&args.b)?;
    if a.dim() != b.dim() {
        return Err(Error::mismatch(
            "flow",
            format!(
                "{} is {}x{} but {} is {}x{} (expected the same size)",
                args.a.display(),
                a.ncols(),
                a.nrows(),
                args.b.display(),
                b.ncols(),
                b.nrows()
            ),
        ));
    }
    let forward: FlowField = if args.backward.is_some() || args.masks.is_some() {
        let pair = bidirectional(&a, &b, &opts)?;
        if let Some(p) = &args.backward {
            pair.backward.write_flo(p)?;
        }
        if let Some(dir) = &args.masks {
            std::fs::create_dir_all(dir).map_err(|e| Error::Io {
                path: dir.clone(),
                source: e,
            })?;
            write_masks(dir, "fwd", &pair.forward_masks)?;
            write_masks(dir, "bwd", &pair.backward_masks)?;
        }
        pair.forward
    } else {
        estimate_flow(&a, &b, &opts, None)?
    };
    forward.write_flo(&args.output)?;
    if let Some(p) = &args.viz {
        flow_to_color(&forward).save(p).map_err(|e| Error::Image {
            path: p.clone(),
            source: e,
        })?;
    }
    Ok(())
}
