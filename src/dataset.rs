//! `brushflow dataset` (a training tool): writes the refinement network's input tensors and the
//! training targets as `.npy` files, computed by the same code the `learned` method runs.
//!
//! Takes a triplet folder (`DIR/<name>/{frame1,frame2,frame3}.png`, t of frame2 from
//! `meta.json` `frame_times` [T1, T2, T3], else 0.5; optionally a second in-between
//! `frame2b.png` at `meta.json` `frame_time_b` for the temporal loss) and gives, per triplet,
//! `OUT/<name>/`: `x.npy` (1, 17, Hp, Wp) network input (eq. 12-22 inputs, [`crate::model::features`]),
//! `cand.npy` (3, h, w, 3) candidates C, W0, W1, `guide.npy` (h, w), `masks.npy` (4, h, w),
//! `gt.npy` (h, w, 3), `keys.npy` (2, h, w, 3) I0 and I1, `targets.npy` (7, h, w) stroke fields
//! of the ground truth (E_target = its Canny edges, D* direction, coherence, T* thickness, alpha,
//! rho density, entropy; paper eq. 5-8), `keyfields.npy` (2, 3, h, w) alpha, rho, entropy of each
//! keyframe, and `meta.json` (t, sizes); with frame2b the same `_b` files for the second time.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use ndarray::{ArrayD, IxDyn};

use crate::frame::{rgb8_to_f32, RgbF32};
use crate::method::{Keyframe, Method, Pair, Quality, StreamState};
use crate::methods::{Composite, CompositeOptions};
use crate::strokes::{self, StrokeOptions};
use crate::{Error, Result};

/// What `brushflow dataset` reads and writes.
#[derive(Debug)]
pub struct DatasetOptions {
    /// Triplet folder: <name>/{frame1,frame2,frame3}.png (+ meta.json, optional frame2b.png).
    pub triplets: PathBuf,
    /// Output folder (one sub-folder of .npy files per triplet).
    pub output: PathBuf,
    /// Quality preset of the composite the network refines.
    pub quality: Quality,
    /// Skip triplets whose output folder already has meta.json.
    pub resume: bool,
    /// The motion prior's folder (`models/prior`): write the U-Net's inputs
    /// ([`crate::model::unet`], `unet_x.npy`) instead of the refinement network's (`x.npy`).
    pub prior: Option<PathBuf>,
    /// With `prior`: crop every written tensor to this (width, height) window (its position a
    /// hash of the sample's name), after computing everything on the whole frame.
    pub crop: Option<(usize, usize)>,
}

/// Writes a little-endian f32 array as a NumPy `.npy` file (format 1.0, C order).
pub fn write_npy(path: &Path, a: &ArrayD<f32>) -> Result<()> {
    let shape = a
        .shape()
        .iter()
        .map(|d| format!("{d},"))
        .collect::<Vec<_>>()
        .join(" ");
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({shape}), }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + a.len() * 4);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in a.as_standard_layout().iter() {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let mut f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(&bytes).map_err(|e| Error::io(path, e))
}

/// Reads a `.npy` file written by [`write_npy`] (f32, C order).
pub fn read_npy(path: &Path) -> Result<ArrayD<f32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = || Error::format(path.display().to_string(), "not an f32 .npy file");
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad());
    }
    let hl = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(bytes.get(10..10 + hl).ok_or_else(bad)?).map_err(|_| bad())?;
    if !header.contains("'<f4'") || header.contains("'fortran_order': True") {
        return Err(bad());
    }
    let s = header.split("'shape': (").nth(1).ok_or_else(bad)?;
    let s = s.split(')').next().ok_or_else(bad)?;
    let shape: Vec<usize> = s
        .split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|x| x.parse().map_err(|_| bad()))
        .collect::<Result<_>>()?;
    let data: Vec<f32> = bytes[10 + hl..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    ArrayD::from_shape_vec(IxDyn(&shape), data).map_err(|_| bad())
}

fn read_rgb(path: &Path) -> Result<RgbF32> {
    Ok(rgb8_to_f32(&crate::metrics::eval::read_rgb8(path)?))
}

fn meta(dir: &Path) -> Result<serde_json::Value> {
    let p = dir.join("meta.json");
    if !p.is_file() {
        return Ok(serde_json::Value::Null);
    }
    let s = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
    serde_json::from_str(&s).map_err(|e| Error::format(p.display().to_string(), e.to_string()))
}

/// t of frame2 (and of frame2b) from meta.json.
fn times(m: &serde_json::Value) -> (f64, Option<f64>) {
    let ft = m["frame_times"].as_array().and_then(|a| {
        let v: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
        (v.len() == 3 && v[2] != v[0]).then(|| (v[1] - v[0]) / (v[2] - v[0]))
    });
    (ft.unwrap_or(0.5), m["frame_time_b"].as_f64())
}

fn stroke_stack(img: &RgbF32, opts: &StrokeOptions, full: bool) -> Result<ArrayD<f32>> {
    let f = strokes::analyze(img, opts)?;
    let mut maps = vec![];
    if full {
        maps.push(f.edges.mapv(|e| (e > 0) as u8 as f32));
        maps.push(f.direction.clone());
        maps.push(f.coherence.clone());
        maps.push(f.thickness.clone());
    }
    maps.push(f.alpha.clone());
    maps.push(f.density.clone());
    maps.push(f.entropy.clone());
    let views: Vec<_> = maps.iter().map(|m| m.view()).collect();
    Ok(ndarray::stack(ndarray::Axis(0), &views)
        .expect("same sizes")
        .into_dyn())
}

fn key(index: u64, img: RgbF32, m: &Composite) -> Result<Arc<Keyframe>> {
    let state = m.analyse(&img)?;
    Ok(Arc::new(Keyframe {
        index,
        pts: crate::frame::Rational::from_int(index),
        image: Arc::new(img),
        state,
    }))
}

/// Writes one sample's inputs for time `t` with file suffix `sfx`; false when the composite is
/// final at t (no network input).
fn write_time(
    out: &Path,
    m: &Composite,
    pair: &Pair,
    t: f64,
    gt: &RgbF32,
    sfx: &str,
    sopts: &StrokeOptions,
) -> Result<bool> {
    let (_, inputs) = crate::methods::inputs_for(m, pair, t, &mut StreamState::default())?;
    let Some(inp) = inputs else {
        return Ok(false);
    };
    let w = |name: &str, a: ArrayD<f32>| write_npy(&out.join(format!("{name}{sfx}.npy")), &a);
    w("x", inp.x.into_dyn())?;
    w("cand", inp.cand.into_dyn())?;
    w("guide", inp.guide.into_dyn())?;
    w("masks", inp.masks.into_dyn())?;
    w("gt", gt.clone().into_dyn())?;
    w("targets", stroke_stack(gt, sopts, true)?)?;
    Ok(true)
}

/// The crop window (y0, x0, h, w) of a sample: `crop` (w, h) clipped to the frame, placed at a
/// position derived from the sample's name (FNV-1a), so reruns crop the same window.
pub fn crop_window(name: &str, h: usize, w: usize, crop: Option<(usize, usize)>) -> [usize; 4] {
    let Some((cw, ch)) = crop else {
        return [0, 0, h, w];
    };
    let (cw, ch) = (cw.min(w), ch.min(h));
    let mut hsh: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        hsh ^= b as u64;
        hsh = hsh.wrapping_mul(0x0100_0000_01b3);
    }
    let y0 = (hsh % (h - ch + 1) as u64) as usize;
    let x0 = ((hsh >> 32) % (w - cw + 1) as u64) as usize;
    [y0, x0, ch, cw]
}

/// `a`'s window `win` over its last two axes (CHW) or, with `hwc`, over its first two (HWC).
fn crop_arr(a: &ArrayD<f32>, win: [usize; 4], hwc: bool) -> ArrayD<f32> {
    let [y0, x0, ch, cw] = win;
    let nd = a.ndim();
    let (ay, ax) = if hwc {
        (nd - 3, nd - 2)
    } else {
        (nd - 2, nd - 1)
    };
    let mut v = a.view();
    v.slice_axis_inplace(ndarray::Axis(ay), (y0..y0 + ch).into());
    v.slice_axis_inplace(ndarray::Axis(ax), (x0..x0 + cw).into());
    v.to_owned()
}

/// One sample's U-Net inputs at `t` (suffix `sfx`); false when the composite is final at t.
#[allow(clippy::too_many_arguments)]
fn write_time_unet(
    out: &Path,
    m: &Composite,
    prior: &crate::model::prior::Prior,
    pair: &Pair,
    t: f64,
    gt: &RgbF32,
    sfx: &str,
    sopts: &StrokeOptions,
    win: [usize; 4],
) -> Result<bool> {
    let scale = crate::methods::PriorMethod::scale_for(Quality::Balanced);
    let Some(x) = crate::methods::unet_inputs_with(
        m,
        prior,
        scale,
        pair,
        t,
        &mut StreamState::default(),
        crate::model::unet::UNET_IN_V3,
    )?
    else {
        return Ok(false);
    };
    let w = |name: &str, a: ArrayD<f32>| write_npy(&out.join(format!("{name}{sfx}.npy")), &a);
    w("unet_x", crop_arr(&x.into_dyn(), win, false))?;
    w("gt", crop_arr(&gt.clone().into_dyn(), win, true))?;
    w(
        "targets",
        crop_arr(&stroke_stack(gt, sopts, true)?, win, false),
    )?;
    Ok(true)
}

/// The sorted names of the triplet folders (`<name>/frame2.png`) under `dir`; none is an error.
fn triplet_names(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("frame2.png").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(Error::format(
            dir.display().to_string(),
            "no <name>/frame2.png triplets found",
        ));
    }
    Ok(names)
}

/// One triplet folder: I0, the truth, I1 (checked to be one size), t of frame2 and t of the
/// optional frame2b.
#[allow(clippy::type_complexity)]
fn read_triplet(dir: &Path) -> Result<(RgbF32, RgbF32, RgbF32, f64, Option<f64>)> {
    let (t, tb) = times(&meta(dir)?);
    let (i0, gt, i1) = (
        read_rgb(&dir.join("frame1.png"))?,
        read_rgb(&dir.join("frame2.png"))?,
        read_rgb(&dir.join("frame3.png"))?,
    );
    if i0.dim() != i1.dim() || gt.dim() != i0.dim() {
        return Err(Error::mismatch(
            dir.display().to_string(),
            "frames differ in size",
        ));
    }
    Ok((i0, gt, i1, t, tb))
}

/// Runs `brushflow dataset`.
pub fn run_dataset(args: &DatasetOptions) -> Result<()> {
    if let Some(pd) = &args.prior {
        return run_dataset_unet(args, pd);
    }
    let m = Composite::new(CompositeOptions::preset(args.quality))?;
    let sopts = StrokeOptions::default();
    let names = triplet_names(&args.triplets)?;
    let (mut written, mut skipped) = (0usize, 0usize);
    for name in &names {
        let dir = args.triplets.join(name);
        let out = args.output.join(name);
        if args.resume && out.join("meta.json").is_file() {
            continue;
        }
        std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
        let (i0, gt, i1, t, tb) = read_triplet(&dir)?;
        let keys: Vec<_> = [&i0, &i1].iter().map(|k| k.view()).collect();
        let kf: Vec<ArrayD<f32>> = [&i0, &i1]
            .iter()
            .map(|k| stroke_stack(k, &sopts, false))
            .collect::<Result<_>>()?;
        let (k0, k1) = (key(0, i0.clone(), &m)?, key(1, i1.clone(), &m)?);
        let state = m.flow(&k0, &k1)?;
        let pair = Pair { k0, k1, state };
        if !write_time(&out, &m, &pair, t, &gt, "", &sopts)? {
            skipped += 1;
            let _ = std::fs::remove_dir_all(&out);
            continue;
        }
        write_npy(
            &out.join("keys.npy"),
            &ndarray::stack(ndarray::Axis(0), &keys)
                .expect("same sizes")
                .into_dyn(),
        )?;
        let kv: Vec<_> = kf.iter().map(|k| k.view()).collect();
        write_npy(
            &out.join("keyfields.npy"),
            &ndarray::stack(ndarray::Axis(0), &kv)
                .expect("same sizes")
                .into_dyn(),
        )?;
        let mut has_b = false;
        if let Some(tb) = tb {
            let pb = dir.join("frame2b.png");
            if pb.is_file() {
                let gtb = read_rgb(&pb)?;
                has_b = write_time(&out, &m, &pair, tb, &gtb, "_b", &sopts)?;
            }
        }
        let (h, w, _) = i0.dim();
        let mj = serde_json::json!({
            "t": t, "t_b": if has_b { tb } else { None }, "height": h, "width": w,
            "quality": format!("{:?}", args.quality).to_lowercase(),
        });
        let p = out.join("meta.json");
        std::fs::write(&p, mj.to_string()).map_err(|e| Error::io(&p, e))?;
        written += 1;
    }
    eprintln!(
        "brushflow dataset: wrote {written} samples to {} ({skipped} skipped: the composite is \
         final there)",
        args.output.display()
    );
    Ok(())
}

/// `brushflow dataset --prior`: the U-Net's samples (`unet_x.npy` (29, h, w): the v3 inputs,
/// whose first 24 channels are v2's, [`crate::model::unet`]; `gt.npy`, `targets.npy` (the
/// truth's own stroke fields, for ablations only: the stroke targets are channels 24-28 of
/// `unet_x`), `keys.npy`, `keyfields.npy`, the `_b` files of a second in-between, and
/// `meta.json` with the inputs hash and the crop window).
fn run_dataset_unet(args: &DatasetOptions, prior_dir: &Path) -> Result<()> {
    let m = Composite::new(CompositeOptions::preset(args.quality))?;
    let prior = crate::model::prior::Prior::open(prior_dir)?;
    let sopts = StrokeOptions::default();
    let hash = crate::model::unet::inputs_hash();
    let names = triplet_names(&args.triplets)?;
    let (mut written, mut skipped, mut kept) = (0usize, 0usize, 0usize);
    let t_start = std::time::Instant::now();
    for (k, name) in names.iter().enumerate() {
        let dir = args.triplets.join(name);
        let out = args.output.join(name);
        if args.resume && out.join("meta.json").is_file() {
            let same = meta(&out)
                .ok()
                .is_some_and(|v| v["inputs_hash"].as_str() == Some(hash.as_str()));
            if same {
                kept += 1;
                continue;
            }
        }
        std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
        let (i0, gt, i1, t, tb) = read_triplet(&dir)?;
        let (h, w, _) = i0.dim();
        let win = crop_window(name, h, w, args.crop);
        let (k0, k1) = (key(0, i0.clone(), &m)?, key(1, i1.clone(), &m)?);
        let state = m.flow(&k0, &k1)?;
        let pair = Pair { k0, k1, state };
        if !write_time_unet(&out, &m, &prior, &pair, t, &gt, "", &sopts, win)? {
            skipped += 1;
            let _ = std::fs::remove_dir_all(&out);
            continue;
        }
        let keys: Vec<_> = [&i0, &i1].iter().map(|k| k.view()).collect();
        let keys = ndarray::stack(ndarray::Axis(0), &keys).expect("same sizes");
        write_npy(
            &out.join("keys.npy"),
            &crop_arr(&keys.into_dyn(), win, true),
        )?;
        let kf: Vec<ArrayD<f32>> = [&i0, &i1]
            .iter()
            .map(|k| stroke_stack(k, &sopts, false))
            .collect::<Result<_>>()?;
        let kv: Vec<_> = kf.iter().map(|k| k.view()).collect();
        let kf = ndarray::stack(ndarray::Axis(0), &kv).expect("same sizes");
        write_npy(
            &out.join("keyfields.npy"),
            &crop_arr(&kf.into_dyn(), win, false),
        )?;
        let mut has_b = false;
        if let Some(tb) = tb {
            let pb = dir.join("frame2b.png");
            if pb.is_file() {
                let gtb = read_rgb(&pb)?;
                has_b = write_time_unet(&out, &m, &prior, &pair, tb, &gtb, "_b", &sopts, win)?;
            }
        }
        let mj = serde_json::json!({
            "layout": "unet-v3", "inputs_hash": hash, "channels": crate::model::unet::UNET_IN_V3,
            "t": t, "t_b": if has_b { tb } else { None }, "height": win[2], "width": win[3],
            "frame_height": h, "frame_width": w, "crop_y0": win[0], "crop_x0": win[1],
            "quality": format!("{:?}", args.quality).to_lowercase(),
        });
        let p = out.join("meta.json");
        std::fs::write(&p, mj.to_string()).map_err(|e| Error::io(&p, e))?;
        written += 1;
        eprintln!(
            "[{}/{}] {name}: {}x{} from {w}x{h} ({:.0} s)",
            k + 1,
            names.len(),
            win[3],
            win[2],
            t_start.elapsed().as_secs_f64()
        );
    }
    eprintln!(
        "brushflow dataset: wrote {written} U-Net samples to {} (inputs hash {hash}; {kept} kept \
         from an earlier run; {skipped} skipped: the composite is final there)",
        args.output.display()
    );
    Ok(())
}
