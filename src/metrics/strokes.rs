//! Stroke fidelity: a boundary F-score between a prediction and the truth.
//!
//! Definition (fixed before the generator is trained, so that its figures stay comparable):
//! 1. both images go to BT.601 luma in [0, 1];
//! 2. the truth's edges are the adaptive Canny of the stroke analysis (eq. 1-4) with the default
//!    [`StrokeOptions`]: T_high = max(mu_M + k sigma_M, floor), T_low = 0.4 T_high, from the
//!    truth's own gradient statistics;
//! 3. the prediction's edges are the same Canny at the truth's thresholds, so a blurred
//!    prediction loses edges instead of getting thresholds of its own;
//! 4. an edge pixel is matched when the other map has an edge pixel within 1.5 px (its 3x3
//!    neighbourhood: the diagonal neighbours are 1.41 px away);
//! 5. precision = matched prediction edges / prediction edges, recall = matched truth edges /
//!    truth edges, F = 2 P R / (P + R). With no edges on either side all three are 1; with
//!    edges on one side only, the empty side's figure is 1 and the other 0 (F = 0).
//!
//! A doubled stroke keeps the recall and loses precision, a blurred one loses recall, a
//! displaced one loses both (tests below).

use crate::strokes::{canny, canny_at, StrokeOptions};
use crate::Result;

/// Boundary precision / recall / F of a prediction against the truth (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StrokeFidelity {
    /// Share of the prediction's edge pixels with a truth edge within 1.5 px.
    pub precision: f64,
    /// Share of the truth's edge pixels with a prediction edge within 1.5 px.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f: f64,
    /// Edge pixels of the truth.
    pub truth_edges: usize,
    /// Edge pixels of the prediction.
    pub pred_edges: usize,
}

fn luma(img: &image::RgbImage) -> ndarray::Array2<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let y = super::pixel::luma601_f32(img);
    ndarray::Array2::from_shape_vec((h, w), y.into_iter().map(|v| v / 255.0).collect())
        .expect("shape matches")
}

/// Edge pixels of `a` that have an edge pixel of `b` in their 3x3 neighbourhood, and all
/// edge pixels of `a`.
fn matched(a: &ndarray::Array2<u8>, b: &ndarray::Array2<u8>) -> (usize, usize) {
    let (h, w) = a.dim();
    let (mut hit, mut all) = (0, 0);
    for y in 0..h {
        for x in 0..w {
            if a[[y, x]] == 0 {
                continue;
            }
            all += 1;
            let near = (y.saturating_sub(1)..(y + 2).min(h))
                .any(|yy| (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| b[[yy, xx]] != 0));
            hit += near as usize;
        }
    }
    (hit, all)
}

/// Stroke fidelity of `pred` against `truth` (same size, 8-bit RGB).
pub fn stroke_fidelity(truth: &image::RgbImage, pred: &image::RgbImage) -> Result<StrokeFidelity> {
    super::pixel::same_size("stroke fidelity", truth, pred)?;
    let opts = StrokeOptions::default();
    let (te, th) = canny(&luma(truth), &opts)?;
    let (pe, _) = canny_at(&luma(pred), th.high, th.low, &opts)?;
    let (p_hit, p_all) = matched(&pe, &te);
    let (t_hit, t_all) = matched(&te, &pe);
    let share = |hit: usize, all: usize| {
        if all == 0 {
            1.0
        } else {
            hit as f64 / all as f64
        }
    };
    let (precision, recall) = (share(p_hit, p_all), share(t_hit, t_all));
    let f = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    Ok(StrokeFidelity {
        precision,
        recall,
        f,
        truth_edges: t_all,
        pred_edges: p_all,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dark strokes of several directions and widths (2-4 px) on a light, slightly textured
    /// ground, shifted by (dx, dy), at `contrast` (1 = full).
    fn strokes(dx: f32, dy: f32, contrast: f32) -> Vec<(f32, f32, f32, f32, f32)> {
        // (x0, y0, x1, y1, half width) of each stroke, before the shift.
        let s = [
            (10.0, 12.0, 80.0, 20.0, 1.5),
            (20.0, 60.0, 60.0, 15.0, 1.0),
            (70.0, 70.0, 110.0, 30.0, 2.0),
            (30.0, 75.0, 100.0, 80.0, 1.0),
            (95.0, 10.0, 100.0, 60.0, 1.5),
        ];
        s.iter()
            .map(|&(x0, y0, x1, y1, r)| (x0 + dx, y0 + dy, x1 + dx, y1 + dy, r * contrast.signum()))
            .map(|(a, b, c, d, r)| (a, b, c, d, r.abs()))
            .collect()
    }

    fn draw(layers: &[(Vec<(f32, f32, f32, f32, f32)>, f32)]) -> image::RgbImage {
        image::RgbImage::from_fn(120, 90, |x, y| {
            let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
            let mut v = 0.85 + 0.02 * (((x * 7 + y * 13) % 5) as f32 / 4.0);
            for (segs, contrast) in layers {
                for &(x0, y0, x1, y1, r) in segs {
                    let (ex, ey) = (x1 - x0, y1 - y0);
                    let t =
                        (((px - x0) * ex + (py - y0) * ey) / (ex * ex + ey * ey)).clamp(0.0, 1.0);
                    let d = ((px - x0 - t * ex).powi(2) + (py - y0 - t * ey).powi(2)).sqrt();
                    // Anti-aliased coverage of the stroke.
                    let cover = (r + 0.5 - d).clamp(0.0, 1.0);
                    v -= 0.7 * contrast * cover;
                }
            }
            let g = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            image::Rgb([g, g, g])
        })
    }

    fn blur(img: &image::RgbImage, sigma: f32) -> image::RgbImage {
        image::imageops::blur(img, sigma)
    }

    #[test]
    fn a_perfect_prediction_scores_one() {
        let t = draw(&[(strokes(0.0, 0.0, 1.0), 1.0)]);
        let s = stroke_fidelity(&t, &t).unwrap();
        assert!(s.truth_edges > 300, "{s:?}");
        assert_eq!((s.precision, s.recall, s.f), (1.0, 1.0, 1.0));
    }

    #[test]
    fn a_one_pixel_shift_is_tolerated_and_a_four_pixel_shift_is_not() {
        let t = draw(&[(strokes(0.0, 0.0, 1.0), 1.0)]);
        let near = stroke_fidelity(&t, &draw(&[(strokes(1.0, 0.0, 1.0), 1.0)])).unwrap();
        assert!(near.f > 0.9, "{near:?}");
        let far = stroke_fidelity(&t, &draw(&[(strokes(4.0, 3.0, 1.0), 1.0)])).unwrap();
        // (Strokes running along the shift still overlap themselves: about half matches.)
        assert!(far.f < 0.6, "{far:?}");
        assert!(far.precision < 0.6 && far.recall < 0.6, "{far:?}");
    }

    #[test]
    fn a_blurred_stroke_loses_recall() {
        let t = draw(&[(strokes(0.0, 0.0, 1.0), 1.0)]);
        let s = stroke_fidelity(&t, &blur(&t, 2.5)).unwrap();
        // A third of the truth's edges fall below its thresholds; what is left is in place.
        assert!(s.recall < 0.75 && s.precision > 0.9, "{s:?}");
        assert!(s.f < 0.85, "{s:?}");
    }

    #[test]
    fn a_doubled_stroke_keeps_recall_and_loses_precision() {
        let t = draw(&[(strokes(0.0, 0.0, 1.0), 1.0)]);
        // The stroke where it belongs plus a ghost 10 px away, each at 0.6 of the contrast (a
        // cross-fade of two misplaced copies would be two at half).
        let doubled = draw(&[
            (strokes(0.0, 0.0, 1.0), 0.6),
            (strokes(10.0, 6.0, 1.0), 0.6),
        ]);
        let s = stroke_fidelity(&t, &doubled).unwrap();
        assert!(s.recall > 0.85, "{s:?}");
        assert!(s.precision < 0.65, "{s:?}");
        assert!(s.f < 0.8, "{s:?}");
    }

    #[test]
    fn empty_maps_follow_the_definition() {
        let flat = image::RgbImage::from_pixel(40, 30, image::Rgb([128, 128, 128]));
        let s = stroke_fidelity(&flat, &flat).unwrap();
        assert_eq!((s.precision, s.recall, s.f), (1.0, 1.0, 1.0));
        let t = draw(&[(strokes(0.0, 0.0, 1.0), 1.0)]);
        let flat = image::RgbImage::from_pixel(120, 90, image::Rgb([217, 217, 217]));
        let s = stroke_fidelity(&t, &flat).unwrap();
        assert_eq!((s.precision, s.recall, s.f), (1.0, 0.0, 0.0));
        assert!(stroke_fidelity(&t, &image::RgbImage::new(10, 10)).is_err());
    }
}
