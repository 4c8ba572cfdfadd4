//! Properties of the metrics that must hold whatever the reference tools say: identical images,
//! blurred copies, a synthetic integer-shift pan with its true flow, bad inputs.

use crate::support as common;

use brushflow::flow::FlowField;
use brushflow::metrics::nets::{LpipsAlex, NetOptions};
use brushflow::metrics::{
    psnr_rgb8, sharpness_ratio, ssim_rgb8, ssim_y8, temporal_scores, PairFlow, Scorer,
    ScorerOptions,
};
use ndarray::Array2;

fn dev_frame(dev: &std::path::Path, item: &str) -> image::RgbImage {
    image::open(dev.join("triplets").join(item).join("frame2.png"))
        .unwrap()
        .to_rgb8()
}

#[test]
fn identical_images_score_perfectly() {
    let dev = require_dev!();
    let img = dev_frame(&dev, "paint_scream_pan");
    let style = common::style_net_built();
    let scorer = Scorer::new(&ScorerOptions {
        style,
        ..Default::default()
    })
    .unwrap();
    let s = scorer.score_pair(&img, &img).unwrap();
    assert_eq!(s.psnr, 100.0);
    assert!(s.identical);
    assert_eq!(s.ssim, 1.0);
    assert_eq!(s.ssim_y, 1.0);
    assert_eq!(s.lpips, Some(0.0));
    assert_eq!(s.style, style.then_some(0.0));
    assert_eq!(s.sharpness, Some(1.0));
}

#[test]
fn blurred_copy_is_less_sharp_and_worse() {
    let dev = require_dev!();
    for item in ["anim_bbb_f0011", "stylized_fox_udnie_f0001"] {
        let img = dev_frame(&dev, item);
        let blurred = image::imageops::blur(&img, 1.5);
        let sh = sharpness_ratio(&img, &blurred).unwrap().unwrap();
        assert!(sh < 0.9, "{item}: sharpness of a blurred copy {sh}");
        assert!(ssim_rgb8(&img, &blurred).unwrap() < 1.0);
        assert!(ssim_y8(&img, &blurred).unwrap() < 1.0);
        let p = psnr_rgb8(&img, &blurred).unwrap();
        assert!(!p.identical && p.db < 100.0);
        // a sharpened copy has more edge energy
        let sharp = image::imageops::unsharpen(&img, 1.0, 0);
        assert!(sharpness_ratio(&img, &sharp).unwrap().unwrap() > 1.0);
    }
}

/// A frame of a synthetic camera pan: texture sampled at (x + ox, y + oy).
fn pan_frame(w: u32, h: u32, ox: i64, oy: i64) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        let (sx, sy) = (x as i64 + ox, y as i64 + oy);
        let v = |a: i64, b: i64, k: i64| {
            (((a * 37 + b * 11 + k * 53) ^ (a * b + 3 * k)).rem_euclid(251)) as u8
        };
        image::Rgb([v(sx, sy, 0), v(sx / 3, sy / 2, 1), v(sy, sx / 4, 2)])
    })
}

fn shift_flow(w: usize, h: usize, u: f32, v: f32) -> FlowField {
    FlowField {
        u: Array2::from_elem((h, w), u),
        v: Array2::from_elem((h, w), v),
    }
}

#[test]
fn e_warp_is_zero_for_an_integer_pan_with_its_true_flow() {
    let (w, h) = (96u32, 64u32);
    // camera moves +3 px right and +1 px down per frame: content moves (-3, -1)
    let truth: Vec<_> = (0..5).map(|t| pan_frame(w, h, 3 * t, t)).collect();
    let flows: Vec<_> = (0..4)
        .map(|_| PairFlow {
            fwd: shift_flow(w as usize, h as usize, -3.0, -1.0),
            bwd: Some(shift_flow(w as usize, h as usize, 3.0, 1.0)),
        })
        .collect();
    let lp = LpipsAlex::load(&NetOptions::default()).unwrap();
    let s = temporal_scores(&truth, &truth, Some(&flows), None, Some(&lp)).unwrap();
    assert_eq!(s.pairs, 4);
    assert_eq!(s.e_warp, Some(0.0));
    assert_eq!(s.e_warp_gt, Some(0.0));
    assert_eq!(s.tlp, Some(0.0));
    assert_eq!(s.tcm, Some(1.0));
    assert_eq!(s.ssim_temporal, Some(1.0));
    assert!(s.lpips_t.unwrap().abs() < 1e-9, "lpips_t {:?}", s.lpips_t);
    assert!(s.tlp_gt.unwrap() > 0.0);

    // flicker: every other output frame brightened -> every metric notices
    let mut flick = truth.clone();
    for f in flick.iter_mut().skip(1).step_by(2) {
        f.pixels_mut()
            .for_each(|p| p.0.iter_mut().for_each(|v| *v = v.saturating_add(12)));
    }
    let f = temporal_scores(&flick, &truth, Some(&flows), None, Some(&lp)).unwrap();
    assert!(f.e_warp.unwrap() > 1e-3, "e_warp {:?}", f.e_warp);
    assert!(f.tcm.unwrap() < 1.0);
    assert!(f.lpips_t.unwrap() > 1e-4);
    assert!(f.tlp.unwrap() > 0.0);

    // a wrong flow breaks E_warp for the truth too
    let wrong: Vec<_> = (0..4)
        .map(|_| PairFlow {
            fwd: shift_flow(w as usize, h as usize, 0.0, 0.0),
            bwd: None,
        })
        .collect();
    let z = temporal_scores(&truth, &truth, Some(&wrong), None, None).unwrap();
    assert!(z.e_warp_gt.unwrap() > 1e-3);
    assert_eq!(z.tlp, None);
}

#[test]
fn masks_restrict_tcm_and_bad_inputs_are_errors() {
    let (w, h) = (48u32, 40u32);
    let truth: Vec<_> = (0..3).map(|t| pan_frame(w, h, 2 * t, 0)).collect();
    let flows: Vec<_> = (0..2)
        .map(|_| PairFlow {
            fwd: shift_flow(w as usize, h as usize, -2.0, 0.0),
            bwd: None,
        })
        .collect();
    let masks = vec![Array2::from_elem((h as usize, w as usize), true); 2];
    let s = temporal_scores(&truth, &truth, Some(&flows), Some(&masks), None).unwrap();
    assert_eq!(s.mask, "strokes");
    assert_eq!(s.tcm, Some(1.0));
    let empty = vec![Array2::from_elem((h as usize, w as usize), false); 2];
    let e = temporal_scores(&truth, &truth, Some(&flows), Some(&empty), None).unwrap();
    assert_eq!(e.tcm, None); // no pixel to average over: reported as missing, not 0 or NaN
                             // mismatched lengths and sizes
    assert!(temporal_scores(&truth[..1], &truth[..1], None, None, None).is_err());
    assert!(temporal_scores(&truth, &truth[..2], None, None, None).is_err());
    assert!(temporal_scores(&truth, &truth, Some(&flows[..1]), None, None).is_err());
    let small = vec![pan_frame(20, 20, 0, 0); 3];
    assert!(temporal_scores(&small, &truth, None, None, None).is_err());
}

#[test]
fn tiny_and_mismatched_images_are_errors_not_panics() {
    let a = image::RgbImage::new(1, 1);
    let b = image::RgbImage::new(5, 5);
    assert!(psnr_rgb8(&a, &b).is_err());
    assert!(psnr_rgb8(&a, &a).unwrap().identical);
    assert!(ssim_rgb8(&b, &b).is_err()); // < 11 x 11
    assert_eq!(sharpness_ratio(&a, &a).unwrap(), None);
    let lp = LpipsAlex::load(&NetOptions::default()).unwrap();
    assert!(lp.distance(&b, &b).is_err());
    assert!(lp.distance(&a, &b).is_err());
    let scorer = Scorer::new(&ScorerOptions {
        style: common::style_net_built(),
        ..Default::default()
    })
    .unwrap();
    assert!(scorer.score_pair(&a, &a).is_err());
    let thin = image::RgbImage::new(400, 12);
    assert!(scorer.truth(thin).is_err());
    let missing = NetOptions {
        models_dir: "/nonexistent/models".into(),
        threads: 1,
    };
    let e = LpipsAlex::load(&missing).err().unwrap().to_string();
    assert!(e.contains("lpips_alex.onnx"), "{e}");
}
