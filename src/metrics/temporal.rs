//! Temporal metrics of a reconstructed sequence O_1..O_N against its truth G_1..G_N.
//!
//! Flow is computed on (or given for) the TRUTH frames: for each pair (t, t+1),
//! F_t = flow G_t -> G_t+1 ([`PairFlow::fwd`]) and, when available, the backward flow
//! G_t+1 -> G_t ([`PairFlow::bwd`]). "Warped back" means W_t(X) = X_t+1 backward-warped into
//! frame t with F_t: W_t(X)(x) = X_t+1(x + F_t(x)) (bilinear; [`super::motion::warp_back`]).
//! Valid pixels V_t: the sample lands inside the frame and, when `bwd` is given, x passes the
//! forward-backward occlusion test ([`super::motion::non_occluded`]). Images are 8-bit RGB read
//! as [0, 1]. Means over pairs skip pairs with no valid (masked) pixel.
//!
//! - `e_warp` (Lai et al. 2018): mean over pairs of
//!   (1 / |V_t|) sum_{x in V_t} || O_t(x) - W_t(O)(x) ||_2^2 (squared norm over R, G, B in
//!   [0, 1]). `e_warp_gt` is the same for the truth (its floor: flow and resampling error).
//! - `tlp` (TecoGAN; ../shared/peers/seq_flicker.py): mean over pairs of
//!   | LPIPS(G_t, G_t+1) - LPIPS(O_t, O_t+1) | (LPIPS-alex, spatial mean); `tlp_gt` = mean
//!   LPIPS(G_t, G_t+1).
//! - `tcm` (the paper's TCM): mean over pairs of the mean SSIM map (luma, the window of
//!   [`super::ssim`], no border crop) between O_t and W_t(O) over V_t intersected with the
//!   stroke mask S_t of the truth frame t (from the strokes module; the whole frame when no
//!   mask is given, and `mask` says which). `tcm_gt` is the same for the truth.
//! - `ssim_temporal`: 1 - mean over pairs of | s(O_t, O_t+1) - s(G_t, G_t+1) |, s = mean SSIM
//!   map (luma) over S_t: 1 when the output changes structurally from frame to frame exactly as
//!   much as the truth does; `ssim_temporal_out` / `_gt` are the mean s of each side.
//! - `lpips_t`: mean over pairs of the mean over V_t of the LPIPS-alex spatial map
//!   ([`super::nets::lpips_map`]) between O_t and W_t(O) (invalid pixels of the warped image
//!   are filled with O_t's own, and it is rounded to 8 bits, before LPIPS); `lpips_t_gt` the
//!   same for the truth.

use super::motion::{non_occluded, warp_back};
use super::nets::{lpips_from_taps, lpips_map, LpipsAlex, LpipsTaps};
use super::ssim::{luma601_f64, ssim_map};
use crate::error::{Error, Result};
use crate::flow::FlowField;
use crate::frame::{f32_to_rgb8, rgb8_to_f32, RgbF32};
use ndarray::Array2;
use serde::Serialize;

/// Truth flows of one consecutive pair (t, t+1).
#[derive(Clone, Debug)]
pub struct PairFlow {
    /// Flow G_t -> G_t+1.
    pub fwd: FlowField,
    /// Flow G_t+1 -> G_t (enables the occlusion test), when known.
    pub bwd: Option<FlowField>,
}

/// The temporal metrics of one sequence (see the module docs); `None` where an input was
/// missing (no flow, no LPIPS network) or no pixel was valid.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TemporalScores {
    /// Consecutive pairs scored.
    pub pairs: usize,
    /// Warping error of the output.
    pub e_warp: Option<f64>,
    /// Warping error of the truth.
    pub e_warp_gt: Option<f64>,
    /// Temporal LPIPS difference.
    pub tlp: Option<f64>,
    /// Mean LPIPS between consecutive true frames.
    pub tlp_gt: Option<f64>,
    /// Temporal consistency measure of the output.
    pub tcm: Option<f64>,
    /// Temporal consistency measure of the truth.
    pub tcm_gt: Option<f64>,
    /// 1 - mean |s_out - s_gt|.
    pub ssim_temporal: Option<f64>,
    /// Mean SSIM between consecutive output frames.
    pub ssim_temporal_out: Option<f64>,
    /// Mean SSIM between consecutive true frames.
    pub ssim_temporal_gt: Option<f64>,
    /// LPIPS between each output frame and the next one warped back.
    pub lpips_t: Option<f64>,
    /// The same for the truth.
    pub lpips_t_gt: Option<f64>,
    /// "strokes" when stroke masks were given, else "full-frame".
    pub mask: &'static str,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn masked_mean(map: &Array2<f64>, mask: &Array2<bool>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for (&v, &m) in map.iter().zip(mask.iter()) {
        if m {
            s += v;
            n += 1;
        }
    }
    (n > 0).then(|| s / n as f64)
}

fn and(a: &Array2<bool>, b: Option<&Array2<bool>>) -> Array2<bool> {
    match b {
        Some(b) => ndarray::Zip::from(a).and(b).map_collect(|&p, &q| p && q),
        None => a.clone(),
    }
}

/// Warped-back next frame (as 8-bit, filled with frame t where invalid) and the valid mask.
struct Warped {
    img: image::RgbImage,
    f32: RgbF32,
    valid: Array2<bool>,
}

fn warp_pair(cur: &image::RgbImage, next: &image::RgbImage, pf: &PairFlow) -> Result<Warped> {
    let cur_f = rgb8_to_f32(cur);
    let (w, mut valid) = warp_back(&rgb8_to_f32(next), &pf.fwd, &cur_f)?;
    if let Some(b) = &pf.bwd {
        valid = and(&valid, Some(&non_occluded(&pf.fwd, b)?));
    }
    Ok(Warped {
        img: f32_to_rgb8(&w),
        f32: w,
        valid,
    })
}

/// (1/|V|) sum_V ||a - b||^2 over RGB.
fn warp_error(a: &RgbF32, b: &RgbF32, valid: &Array2<bool>) -> Option<f64> {
    let (h, w, c) = a.dim();
    let (mut s, mut n) = (0.0f64, 0usize);
    for y in 0..h {
        for x in 0..w {
            if valid[[y, x]] {
                for ch in 0..c {
                    let d = (a[[y, x, ch]] - b[[y, x, ch]]) as f64;
                    s += d * d;
                }
                n += 1;
            }
        }
    }
    (n > 0).then(|| s / n as f64)
}

fn luma_ssim_map(a: &image::RgbImage, b: &image::RgbImage) -> Result<Array2<f64>> {
    ssim_map(luma601_f64(a).view(), luma601_f64(b).view(), 255.0)
}

fn check_inputs(
    out: &[image::RgbImage],
    truth: &[image::RgbImage],
    flows: Option<&[PairFlow]>,
    masks: Option<&[Array2<bool>]>,
) -> Result<()> {
    if out.len() != truth.len() || out.len() < 2 {
        return Err(Error::mismatch(
            "temporal metrics",
            format!(
                "need two sequences of one length >= 2 (got {} output and {} true frames)",
                out.len(),
                truth.len()
            ),
        ));
    }
    let dim = truth[0].dimensions();
    for (i, f) in out.iter().chain(truth).enumerate() {
        if f.dimensions() != dim {
            return Err(Error::mismatch(
                "temporal metrics",
                format!(
                    "frame {} is {}x{}, expected {}x{}",
                    i % out.len() + 1,
                    f.width(),
                    f.height(),
                    dim.0,
                    dim.1
                ),
            ));
        }
    }
    let hw = (dim.1 as usize, dim.0 as usize);
    if let Some(fl) = flows {
        if fl.len() != out.len() - 1 {
            return Err(Error::mismatch(
                "temporal metrics",
                format!("{} flows for {} pairs", fl.len(), out.len() - 1),
            ));
        }
        for (i, p) in fl.iter().enumerate() {
            if p.fwd.u.dim() != hw || p.bwd.as_ref().is_some_and(|b| b.u.dim() != hw) {
                return Err(Error::mismatch(
                    "temporal metrics",
                    format!("flow of pair {} is not {}x{}", i + 1, dim.0, dim.1),
                ));
            }
        }
    }
    if let Some(ms) = masks {
        if ms.len() < out.len() - 1 || ms.iter().any(|m| m.dim() != hw) {
            return Err(Error::mismatch(
                "temporal metrics",
                "one stroke mask of the frame size is needed per pair",
            ));
        }
    }
    Ok(())
}

/// Taps for every frame; frames byte-identical to a truth frame reuse its taps.
fn taps_all(
    lp: &LpipsAlex,
    out: &[image::RgbImage],
    truth: &[image::RgbImage],
) -> Result<(Vec<LpipsTaps>, Vec<LpipsTaps>)> {
    let tg = truth
        .iter()
        .map(|f| lp.taps(f))
        .collect::<Result<Vec<_>>>()?;
    let to = out
        .iter()
        .zip(&tg)
        .zip(truth)
        .map(|((o, g_taps), g)| {
            if o.as_raw() == g.as_raw() {
                Ok(g_taps.clone())
            } else {
                lp.taps(o)
            }
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((to, tg))
}

/// All temporal metrics of `out` against `truth` (see the module docs). `flows` (one per
/// pair) enables E_warp, TCM and LPIPS-T; `masks` (stroke masks of the truth frames, one per
/// pair at least) restrict TCM and SSIM-temporal; `lpips` enables tLP and LPIPS-T.
pub fn temporal_scores(
    out: &[image::RgbImage],
    truth: &[image::RgbImage],
    flows: Option<&[PairFlow]>,
    masks: Option<&[Array2<bool>]>,
    lpips: Option<&LpipsAlex>,
) -> Result<TemporalScores> {
    check_inputs(out, truth, flows, masks)?;
    let pairs = out.len() - 1;
    let mut s = TemporalScores {
        pairs,
        mask: if masks.is_some() {
            "strokes"
        } else {
            "full-frame"
        },
        ..Default::default()
    };
    let taps = lpips.map(|lp| taps_all(lp, out, truth)).transpose()?;
    let (mut tlp, mut tlp_gt) = (vec![], vec![]);
    let (mut st, mut st_out, mut st_gt) = (vec![], vec![], vec![]);
    let (mut ew, mut ew_gt, mut tcm, mut tcm_gt, mut lt, mut lt_gt) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for t in 0..pairs {
        let mask = masks.map(|m| &m[t]);
        if let Some((to, tg)) = &taps {
            let d_gt = lpips_from_taps(&tg[t], &tg[t + 1])?;
            let d_out = lpips_from_taps(&to[t], &to[t + 1])?;
            tlp.push((d_gt - d_out).abs());
            tlp_gt.push(d_gt);
        }
        let all = Array2::from_elem(
            (truth[t].height() as usize, truth[t].width() as usize),
            true,
        );
        let region = and(&all, mask);
        let so = masked_mean(&luma_ssim_map(&out[t], &out[t + 1])?, &region);
        let sg = masked_mean(&luma_ssim_map(&truth[t], &truth[t + 1])?, &region);
        if let (Some(a), Some(b)) = (so, sg) {
            st.push((a - b).abs());
            st_out.push(a);
            st_gt.push(b);
        }
        let Some(fl) = flows else { continue };
        for (seq, is_gt) in [(out, false), (truth, true)] {
            let wp = warp_pair(&seq[t], &seq[t + 1], &fl[t])?;
            let cur = rgb8_to_f32(&seq[t]);
            let (e, c, l) = if is_gt {
                (&mut ew_gt, &mut tcm_gt, &mut lt_gt)
            } else {
                (&mut ew, &mut tcm, &mut lt)
            };
            e.extend(warp_error(&cur, &wp.f32, &wp.valid));
            let in_mask = and(&wp.valid, mask);
            c.extend(masked_mean(&luma_ssim_map(&seq[t], &wp.img)?, &in_mask));
            if let Some(lp) = lpips {
                let cur_taps = match &taps {
                    Some((to, tg)) => {
                        if is_gt {
                            tg[t].clone()
                        } else {
                            to[t].clone()
                        }
                    }
                    None => lp.taps(&seq[t])?,
                };
                let map = lpips_map(&cur_taps, &lp.taps(&wp.img)?)?;
                l.extend(masked_mean(&map, &wp.valid));
            }
        }
    }
    s.tlp = mean(&tlp);
    s.tlp_gt = mean(&tlp_gt);
    s.ssim_temporal = mean(&st).map(|d| 1.0 - d);
    s.ssim_temporal_out = mean(&st_out);
    s.ssim_temporal_gt = mean(&st_gt);
    s.e_warp = mean(&ew);
    s.e_warp_gt = mean(&ew_gt);
    s.tcm = mean(&tcm);
    s.tcm_gt = mean(&tcm_gt);
    s.lpips_t = mean(&lt);
    s.lpips_t_gt = mean(&lt_gt);
    Ok(s)
}

/// The stroke mask TCM and SSIM-temporal average over, from a frame's stroke fields: the pixels
/// with a positive thickness T (T is the distance transform of the strokes module's stroke
/// mask, so T > 0 exactly on that mask).
pub fn stroke_mask_from_fields(fields: &crate::strokes::StrokeFields) -> Array2<bool> {
    fields.thickness.mapv(|t| t > 0.0)
}
