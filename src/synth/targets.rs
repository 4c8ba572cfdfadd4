//! Stroke targets at t (paper eq. 12 and the E_target of eq. 13).
//!
//! Every edge point P0 of I0 (the control points and samples of its Bezier contours when stroke
//! fields are given, else its stand-in Sobel edge pixels) is matched to P1 = P0 + V01(P0) in I1
//! and moved to P_mid = (1 - t) P0 + t P1 (eq. 12); likewise the edge points of I1 with V10. Only
//! points whose flow is fb-consistent are carried. The moved points are rasterized (nearest pixel,
//! dilated by one pixel) into the expected skeleton edge map E_target. The compositor then favours,
//! per pixel, the candidate whose own keyframe edges land on E_target: bias = e0 - e1 on E_target,
//! (e1 - e0) / 2 off it, where e_i says whether candidate i samples an edge of its keyframe.

use super::standin;
use crate::strokes::StrokeFields;

/// Edge points of both keyframes (t-independent).
pub(crate) struct PairTargets {
    /// Edge maps of I0 and I1 (1 = edge), w*h each.
    e0: Vec<u8>,
    e1: Vec<u8>,
    /// Points (x, y) to carry to t, from I0 and from I1.
    p0: Vec<[f32; 2]>,
    p1: Vec<[f32; 2]>,
}

fn luma(img: &[f32]) -> Vec<f32> {
    img.chunks_exact(3)
        .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
        .collect()
}

/// Samples along every Bezier segment, about one point per pixel of chord length.
fn contour_points(s: &StrokeFields) -> Vec<[f32; 2]> {
    let mut pts = Vec::new();
    for c in &s.contours {
        for seg in &c.segments {
            let p = seg.p;
            let chord = (0..3)
                .map(|k| (p[k + 1][0] - p[k][0]).hypot(p[k + 1][1] - p[k][1]))
                .sum::<f32>();
            let m = (chord.ceil() as usize).clamp(1, 4096);
            for j in 0..=m {
                let u = j as f32 / m as f32;
                let (a, b, cc, d) = (
                    (1.0 - u).powi(3),
                    3.0 * u * (1.0 - u).powi(2),
                    3.0 * u * u * (1.0 - u),
                    u.powi(3),
                );
                pts.push([
                    a * p[0][0] + b * p[1][0] + cc * p[2][0] + d * p[3][0],
                    a * p[0][1] + b * p[1][1] + cc * p[2][1] + d * p[3][1],
                ]);
            }
        }
    }
    pts
}

impl PairTargets {
    pub fn new(
        i0: &[f32],
        i1: &[f32],
        w: usize,
        h: usize,
        strokes: Option<(&StrokeFields, &StrokeFields)>,
    ) -> Self {
        let (e0, e1) = match strokes {
            Some((s0, s1)) => (
                s0.edges
                    .as_standard_layout()
                    .iter()
                    .map(|&v| (v != 0) as u8)
                    .collect(),
                s1.edges
                    .as_standard_layout()
                    .iter()
                    .map(|&v| (v != 0) as u8)
                    .collect(),
            ),
            None => (
                standin::sobel_edges(&luma(i0), w, h, 0.5)
                    .into_raw_vec_and_offset()
                    .0,
                standin::sobel_edges(&luma(i1), w, h, 0.5)
                    .into_raw_vec_and_offset()
                    .0,
            ),
        };
        let pix = |e: &[u8]| -> Vec<[f32; 2]> {
            e.iter()
                .enumerate()
                .filter(|(_, &v)| v != 0)
                .map(|(i, _)| [(i % w) as f32, (i / w) as f32])
                .collect()
        };
        let (p0, p1) = match strokes {
            Some((s0, s1)) if !s0.contours.is_empty() || !s1.contours.is_empty() => {
                (contour_points(s0), contour_points(s1))
            }
            _ => (pix(&e0), pix(&e1)),
        };
        PairTargets { e0, e1, p0, p1 }
    }

    /// The selection bias at t (see the module text), w*h values in [-1, 1].
    #[allow(clippy::too_many_arguments)]
    pub fn bias(
        &self,
        flows: [(&[f32], &[f32], &[f32]); 2],
        w: usize,
        h: usize,
        t: f32,
        ft0: &[[f32; 2]],
        ft1: &[[f32; 2]],
        thr_px: f32,
    ) -> Vec<f32> {
        let n = w * h;
        let mut target = vec![0u8; n];
        for (pts, (u, v, err), s) in [(&self.p0, flows[0], t), (&self.p1, flows[1], 1.0 - t)] {
            for p in pts.iter() {
                let (x, y) = (p[0].round(), p[1].round());
                if x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
                    continue;
                }
                let i = y as usize * w + x as usize;
                if err[i] > thr_px {
                    continue;
                }
                // eq. 12 with P1 = P0 + V(P0): P_mid = P0 + s V(P0).
                let (mx, my) = ((p[0] + s * u[i]).round(), (p[1] + s * v[i]).round());
                if mx >= 0.0 && my >= 0.0 && mx < w as f32 && my < h as f32 {
                    target[my as usize * w + mx as usize] = 1;
                }
            }
        }
        // One-pixel dilation.
        let mut dil = vec![0u8; n];
        for y in 0..h {
            for x in 0..w {
                if target[y * w + x] != 0 {
                    for yy in y.saturating_sub(1)..(y + 2).min(h) {
                        for xx in x.saturating_sub(1)..(x + 2).min(w) {
                            dil[yy * w + xx] = 1;
                        }
                    }
                }
            }
        }
        let at = |e: &[u8], x: usize, y: usize, f: [f32; 2]| -> f32 {
            let sx = (x as f32 + f[0]).round().clamp(0.0, (w - 1) as f32) as usize;
            let sy = (y as f32 + f[1]).round().clamp(0.0, (h - 1) as f32) as usize;
            e[sy * w + sx] as f32
        };
        (0..n)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let a = at(&self.e0, x, y, ft0[i]);
                let b = at(&self.e1, x, y, ft1[i]);
                if dil[i] != 0 {
                    a - b
                } else {
                    0.5 * (b - a)
                }
            })
            .collect()
    }
}
