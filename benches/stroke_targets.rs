//! Speed of the stroke targets (eq. 11-13) at 640x360 beside the stroke analysis they need.
//!
//! Frames: a camera pan over a train-pool painting (`../shared/data/train-pool/images/`
//! `pd_matisse_woman-with-a-hat.jpg` scaled to 1280 wide, two 640x360 crops 12 px / 6 px
//! apart) when the pool is present, otherwise a generated 640x360 pattern panned the same way.
//! Flows: brushflow's own `balanced` bidirectional flow of the pair. Times (median of 15 runs,
//! ms): `analyze` of one frame, the flow pair, `stroke_targets` at t = 0.5 and its one-thread
//! reference. Never run on ../shared/data/dev (that set is for evaluation only).
//!
//! Run: `cargo bench --bench stroke_targets` (about 20 s).

use std::path::PathBuf;
use std::time::Instant;

use brushflow::flow::{bidirectional, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, RgbF32};
use brushflow::strokes::{analyze, StrokeOptions};
use brushflow::synth::{stroke_targets, stroke_targets_reference, StrokeTargetOptions};

fn pair() -> (RgbF32, RgbF32, String) {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/train-pool/images/pd_matisse_woman-with-a-hat.jpg");
    let crop = |img: &image::RgbImage, x: u32, y: u32| {
        rgb8_to_f32(&image::imageops::crop_imm(img, x, y, 640, 360).to_image())
    };
    if let Ok(img) = image::open(&p) {
        let img = img.to_rgb8();
        let h = (img.height() as f32 * 1280.0 / img.width() as f32).round() as u32;
        let img = image::imageops::resize(&img, 1280, h, image::imageops::FilterType::Lanczos3);
        return (
            crop(&img, 300, 150),
            crop(&img, 312, 156),
            "train-pool matisse pan (12, 6) px".into(),
        );
    }
    let gen = |ox: f32, oy: f32| {
        RgbF32::from_shape_fn((360, 640, 3), |(y, x, c)| {
            let (fx, fy) = (x as f32 + ox, y as f32 + oy);
            let r = ((fx - 320.0).powi(2) + (fy - 180.0).powi(2)).sqrt();
            (0.5 + 0.3 * (r * 0.15).sin().signum() * 0.5 + 0.1 * (fx * 0.05 + c as f32).sin())
                .clamp(0.0, 1.0)
        })
    };
    (gen(0.0, 0.0), gen(12.0, 6.0), "generated pattern".into())
}

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let (a, b, what) = pair();
    let sopts = StrokeOptions::default();
    let (s0, s1) = (analyze(&a, &sopts).unwrap(), analyze(&b, &sopts).unwrap());
    let fp = bidirectional(
        &luma(&a),
        &luma(&b),
        &FlowOptions::from_name("balanced").unwrap(),
    )
    .unwrap();
    let opts = StrokeTargetOptions::default();
    let tg = stroke_targets(&s0, &s1, &fp.forward, &fp.backward, 0.5, &opts).unwrap();
    let runs = 15;
    let t_an = median_ms(runs, || {
        analyze(&a, &sopts).unwrap();
    });
    let t_fl = median_ms(5, || {
        bidirectional(
            &luma(&a),
            &luma(&b),
            &FlowOptions::from_name("balanced").unwrap(),
        )
        .unwrap();
    });
    let t_st = median_ms(runs, || {
        stroke_targets(&s0, &s1, &fp.forward, &fp.backward, 0.5, &opts).unwrap();
    });
    let t_ref = median_ms(runs, || {
        stroke_targets_reference(&s0, &s1, &fp.forward, &fp.backward, 0.5, &opts).unwrap();
    });
    println!(
        "stroke targets at 640x360, {what}, {} threads",
        rayon::current_num_threads()
    );
    println!(
        "  contours: {} in I0, {} in I1; strokes at t: {} ({} matched, {} TPS)",
        s0.contours.len(),
        s1.contours.len(),
        tg.strokes.len(),
        tg.matched_count(),
        tg.strokes
            .iter()
            .filter(|s| s.guide == brushflow::synth::Guide::Tps)
            .count()
    );
    println!("  analyze (one frame)          {t_an:8.2} ms");
    println!("  flow pair (balanced)         {t_fl:8.2} ms");
    println!("  stroke_targets (t = 0.5)     {t_st:8.2} ms");
    println!("  stroke_targets_reference     {t_ref:8.2} ms");
}
