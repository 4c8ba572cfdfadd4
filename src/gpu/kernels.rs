//! The WGSL kernels and their dispatch: each records into a command encoder on buffers that
//! stay on the device; the `*_image` functions wrap one kernel with upload and download for
//! tests against the CPU references.

use super::device::{download, Gpu};
use super::shaders;
use crate::error::{Error, Result};
use crate::frame::RgbF32;
use crate::post::PostOptions;
use crate::synth::Kernel;
use ndarray::Array2;
use std::sync::Arc;

/// Workgroups covering a w x h image with 16 x 16 tiles.
pub(crate) fn groups2(w: usize, h: usize) -> (u32, u32, u32) {
    (w.div_ceil(16) as u32, h.div_ceil(16) as u32, 1)
}

fn f(v: f32) -> u32 {
    v.to_bits()
}

fn kernel_code(k: Kernel) -> u32 {
    match k {
        Kernel::Bilinear => 0,
        Kernel::Bicubic => 1,
    }
}

/// The standard-layout floats of an RGB image, checked non-empty.
pub(crate) fn rgb_slice<'a>(
    name: &str,
    img: &'a RgbF32,
) -> Result<(usize, usize, std::borrow::Cow<'a, [f32]>)> {
    let (h, w, c) = img.dim();
    if c != 3 || w == 0 || h == 0 {
        return Err(Error::mismatch(
            "GPU",
            format!("{name} is {w}x{h}x{c}, expected a non-empty RGB image"),
        ));
    }
    let s = match img.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(img.iter().copied().collect()),
    };
    Ok((w, h, s))
}

pub(crate) fn pipe_warp(gpu: &Gpu) -> Result<Arc<wgpu::ComputePipeline>> {
    gpu.pipeline("warp", &shaders::with_sampler(shaders::WARP), "main")
}

/// Records the backward warp of `img` (RGB, w x h) by `flow` ((u, v) per pixel) into `out`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rec_warp(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    img: &wgpu::Buffer,
    flow: &wgpu::Buffer,
    out: &wgpu::Buffer,
    (w, h): (usize, usize),
    kernel: Kernel,
    a: f32,
) -> Result<()> {
    let pipe = pipe_warp(gpu)?;
    let params = gpu.uniform(&[w as u32, h as u32, kernel_code(kernel), f(a)]);
    gpu.dispatch(enc, &pipe, &[&params, img, flow, out], groups2(w, h));
    Ok(())
}

/// GPU backward warp (the device counterpart of [`crate::synth::warp`]).
pub fn warp_image(
    gpu: &Gpu,
    img: &RgbF32,
    fu: &Array2<f32>,
    fv: &Array2<f32>,
    kernel: Kernel,
    a: f32,
) -> Result<RgbF32> {
    let (w, h, src) = rgb_slice("image to warp", img)?;
    if fu.dim() != (h, w) || fv.dim() != (h, w) {
        return Err(Error::mismatch(
            "GPU warp",
            format!(
                "image is {w}x{h}, flow {}x{}; expected the same size",
                fu.ncols(),
                fu.nrows()
            ),
        ));
    }
    let flow: Vec<[f32; 2]> = fu.iter().zip(fv.iter()).map(|(&u, &v)| [u, v]).collect();
    let bimg = gpu.upload("warp src", &src)?;
    let bflow = gpu.upload("warp flow", &flow)?;
    let bout = gpu.storage("warp out", (w * h * 3 * 4) as u64)?;
    let mut enc = gpu.encoder();
    rec_warp(gpu, &mut enc, &bimg, &bflow, &bout, (w, h), kernel, a)?;
    gpu.queue.submit([enc.finish()]);
    let mut out = vec![0f32; w * h * 3];
    download(gpu, &bout, &mut out)?;
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}

/// Records the separable box mean of radius `r` of `val` (w x h, in place; `tmp` the same size).
pub(crate) fn rec_box(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    val: &wgpu::Buffer,
    tmp: &wgpu::Buffer,
    (w, h): (usize, usize),
    r: usize,
) -> Result<()> {
    let ph = gpu.pipeline("box_h", shaders::BOX, "horizontal")?;
    let pv = gpu.pipeline("box_v", shaders::BOX, "vertical")?;
    let params = gpu.uniform(&[w as u32, h as u32, r as u32, 0]);
    gpu.dispatch(enc, &ph, &[&params, val, tmp], groups2(w, h));
    gpu.dispatch(enc, &pv, &[&params, val, tmp], groups2(w, h));
    Ok(())
}

/// GPU box mean (the device counterpart of the compositor's weight smoothing).
pub fn box_smooth_values(gpu: &Gpu, val: &[f32], w: usize, h: usize, r: usize) -> Result<Vec<f32>> {
    if w == 0 || h == 0 || val.len() != w * h {
        return Err(Error::mismatch(
            "GPU box mean",
            format!("{} values for {w}x{h}", val.len()),
        ));
    }
    let b = gpu.upload("box values", val)?;
    let t = gpu.storage("box tmp", (w * h * 4) as u64)?;
    let mut enc = gpu.encoder();
    rec_box(gpu, &mut enc, &b, &t, (w, h), r)?;
    gpu.queue.submit([enc.finish()]);
    let mut out = vec![0f32; w * h];
    download(gpu, &b, &mut out)?;
    Ok(out)
}

/// Records the eq. 23-24 anti-aliasing of `src` into `dst` (both RGB w x h).
pub(crate) fn rec_antialias(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    src: &wgpu::Buffer,
    dst: &wgpu::Buffer,
    (w, h): (usize, usize),
    o: &PostOptions,
) -> Result<()> {
    let pipe = gpu.pipeline(
        "antialias",
        &shaders::with_sampler(shaders::ANTIALIAS),
        "main",
    )?;
    let params = gpu.uniform(&[
        w as u32,
        h as u32,
        o.aa_max_len as u32,
        0,
        f(o.aa_threshold),
        f(1.0 / (2.0 * o.sigma_s * o.sigma_s)),
        f(1.0 / (2.0 * o.sigma_c * o.sigma_c)),
        0,
    ]);
    gpu.dispatch(enc, &pipe, &[&params, src, dst], groups2(w, h));
    Ok(())
}

/// GPU anti-aliasing (the device counterpart of [`crate::post::antialias`]).
pub fn antialias_image(gpu: &Gpu, img: &RgbF32, opts: &PostOptions) -> Result<RgbF32> {
    opts.validate()?;
    let (w, h, src) = rgb_slice("image to anti-alias", img)?;
    let bsrc = gpu.upload("aa src", &src)?;
    let bdst = gpu.storage("aa out", (w * h * 3 * 4) as u64)?;
    let mut enc = gpu.encoder();
    rec_antialias(gpu, &mut enc, &bsrc, &bdst, (w, h), opts)?;
    gpu.queue.submit([enc.finish()]);
    let mut out = vec![0f32; w * h * 3];
    download(gpu, &bdst, &mut out)?;
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}

/// The tile layout of the local histogram matching at one frame size (histmatch.rs).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct HistLayout {
    pub w: usize,
    pub h: usize,
    pub bins: usize,
    pub bw: usize,
    pub bh: usize,
    pub ox: Vec<usize>,
    pub oy: Vec<usize>,
    /// Per column then per row: (centre index at or before, the next, weight of the next, 0).
    pub locs: Vec<[f32; 4]>,
}

impl HistLayout {
    pub(crate) fn new(w: usize, h: usize, o: &PostOptions) -> HistLayout {
        let origins = |len: usize, block: usize, stride: usize| -> Vec<usize> {
            if len <= block {
                return vec![0];
            }
            let mut v: Vec<usize> = (0..)
                .map(|k| k * stride)
                .take_while(|&x| x + block < len)
                .collect();
            v.push(len - block);
            v.dedup();
            v
        };
        let bw = o.block.min(w);
        let bh = o.block.min(h);
        let stride = |b: usize| ((b as f32 * (1.0 - o.overlap)).round() as usize).max(1);
        let (ox, oy) = (origins(w, bw, stride(bw)), origins(h, bh, stride(bh)));
        let centres = |org: &[usize], b: usize| -> Vec<f32> {
            org.iter()
                .map(|&v| v as f32 + (b as f32 - 1.0) / 2.0)
                .collect()
        };
        let (cx, cy) = (centres(&ox, bw), centres(&oy, bh));
        let locate = |c: &[f32], p: f32| -> [f32; 4] {
            if c.len() == 1 || p <= c[0] {
                return [0.0, 0.0, 0.0, 0.0];
            }
            if p >= c[c.len() - 1] {
                let l = (c.len() - 1) as f32;
                return [l, l, 0.0, 0.0];
            }
            let k = c.partition_point(|&v| v <= p) - 1;
            [
                k as f32,
                (k + 1) as f32,
                (p - c[k]) / (c[k + 1] - c[k]),
                0.0,
            ]
        };
        let mut locs: Vec<[f32; 4]> = (0..w).map(|x| locate(&cx, x as f32)).collect();
        locs.extend((0..h).map(|y| locate(&cy, y as f32)));
        HistLayout {
            w,
            h,
            bins: o.bins,
            bw,
            bh,
            ox,
            oy,
            locs,
        }
    }
    pub(crate) fn tiles(&self) -> usize {
        self.ox.len() * self.oy.len()
    }
    fn params(&self, base: usize, t: f32, strength: f32) -> [u32; 12] {
        [
            self.w as u32,
            self.h as u32,
            self.bins as u32,
            self.ox.len() as u32,
            self.oy.len() as u32,
            self.bw as u32,
            self.bh as u32,
            base as u32,
            f(t),
            f(strength),
            self.tiles() as u32,
            0,
        ]
    }
}

/// Device buffers of a [`HistLayout`].
pub(crate) struct HistBuffers {
    pub layout: HistLayout,
    pub origins: wgpu::Buffer,
    pub locs: wgpu::Buffer,
    pub cgen: wgpu::Buffer,
    pub cref: wgpu::Buffer,
    pub lut: wgpu::Buffer,
}

impl HistBuffers {
    pub(crate) fn new(gpu: &Gpu, layout: HistLayout) -> Result<Self> {
        if layout.bins > 1024 {
            return Err(Error::bad_option(
                "GPU histogram matching",
                "bins above 1024",
            ));
        }
        let org: Vec<u32> = layout
            .ox
            .iter()
            .chain(layout.oy.iter())
            .map(|&v| v as u32)
            .collect();
        let nb = layout.tiles() * 3 * layout.bins;
        Ok(HistBuffers {
            origins: gpu.upload("hist origins", &org)?,
            locs: gpu.upload("hist locs", &layout.locs)?,
            cgen: gpu.storage("hist counts", (nb * 4) as u64)?,
            cref: gpu.storage("hist ref", (nb * 4) as u64)?,
            lut: gpu.storage("hist lut", (nb * 4) as u64)?,
            layout,
        })
    }
}

fn tile_groups(tiles: usize) -> (u32, u32, u32) {
    let gx = tiles.min(65535) as u32;
    (gx, tiles.div_ceil(65535) as u32, 1)
}

/// Records the tile histograms of the RGB image at float offset `base` of `img` into `counts`.
pub(crate) fn rec_hist_count(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    hb: &HistBuffers,
    img: &wgpu::Buffer,
    base: usize,
    counts: &wgpu::Buffer,
) -> Result<()> {
    let pipe = gpu.pipeline("hist_count", shaders::HIST, "count")?;
    let params = gpu.uniform(&hb.layout.params(base, 0.0, 0.0));
    gpu.dispatch(
        enc,
        &pipe,
        &[&params, img, &hb.origins, counts],
        tile_groups(hb.layout.tiles()),
    );
    Ok(())
}

/// Records the keyframes' tile histograms mixed by (1 - t, t) (f32, in the CPU's summation
/// order) into `dst`; `keys` holds I0 then I1.
pub(crate) fn rec_hist_reference(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    hb: &HistBuffers,
    keys: &wgpu::Buffer,
    dst: &wgpu::Buffer,
    t: f32,
) -> Result<()> {
    let pipe = gpu.pipeline("hist_ref", shaders::HIST, "refcount")?;
    let n3 = hb.layout.w * hb.layout.h * 3;
    let params = gpu.uniform(&hb.layout.params(n3, t, 0.0));
    let n = hb.layout.tiles() * 3;
    gpu.dispatch(
        enc,
        &pipe,
        &[&params, keys, &hb.origins, dst],
        (n.div_ceil(64) as u32, 1, 1),
    );
    Ok(())
}

/// Records the matching of `src` against the keyframes (`keys`: I0 then I1) at t, into `dst`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rec_hist_match(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    hb: &HistBuffers,
    src: &wgpu::Buffer,
    keys: &wgpu::Buffer,
    dst: &wgpu::Buffer,
    t: f32,
    strength: f32,
) -> Result<()> {
    rec_hist_count(gpu, enc, hb, src, 0, &hb.cgen)?;
    rec_hist_reference(gpu, enc, hb, keys, &hb.cref, t)?;
    let pmap = gpu.pipeline("hist_map", shaders::HISTMAP, "main")?;
    let papply = gpu.pipeline("hist_apply", shaders::HISTAPPLY, "main")?;
    let params = gpu.uniform(&hb.layout.params(0, t, strength));
    let n = hb.layout.tiles() * 3;
    gpu.dispatch_at(
        enc,
        &pmap,
        &[(0, &params), (1, &hb.cgen), (2, &hb.cref), (4, &hb.lut)],
        (n.div_ceil(64) as u32, 1, 1),
    );
    gpu.dispatch(
        enc,
        &papply,
        &[&params, src, &hb.lut, &hb.locs, dst],
        groups2(hb.layout.w, hb.layout.h),
    );
    Ok(())
}

/// GPU local histogram matching (the device counterpart of [`crate::post::histogram_match`]).
pub fn histogram_match_image(
    gpu: &Gpu,
    img: &RgbF32,
    i0: &RgbF32,
    i1: &RgbF32,
    t: f32,
    opts: &PostOptions,
) -> Result<RgbF32> {
    opts.validate()?;
    let (w, h, src) = rgb_slice("image to colour-correct", img)?;
    let (w0, h0, k0) = rgb_slice("keyframe I0", i0)?;
    let (w1, h1, k1) = rgb_slice("keyframe I1", i1)?;
    if (w0, h0) != (w, h) || (w1, h1) != (w, h) {
        return Err(Error::mismatch(
            "GPU histogram matching",
            format!(
                "keyframes are {w0}x{h0} and {w1}x{h1}, expected {w}x{h} like the frame to correct"
            ),
        ));
    }
    if !(0.0..=1.0).contains(&t) {
        return Err(Error::out_of_range("t", t, 0, 1));
    }
    let hb = HistBuffers::new(gpu, HistLayout::new(w, h, opts))?;
    let mut keys = Vec::with_capacity(w * h * 6);
    keys.extend_from_slice(&k0);
    keys.extend_from_slice(&k1);
    let bkeys = gpu.upload("hist keys", &keys)?;
    let bsrc = gpu.upload("hist src", &src)?;
    let bdst = gpu.storage("hist out", (w * h * 3 * 4) as u64)?;
    let mut enc = gpu.encoder();
    rec_hist_match(
        gpu,
        &mut enc,
        &hb,
        &bsrc,
        &bkeys,
        &bdst,
        t,
        opts.hist_strength,
    )?;
    gpu.queue.submit([enc.finish()]);
    let mut out = vec![0f32; w * h * 3];
    download(gpu, &bdst, &mut out)?;
    Ok(RgbF32::from_shape_vec((h, w, 3), out).expect("shape"))
}
