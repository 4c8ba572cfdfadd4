//! The flow stage's public API: `.flo` round trip, options and presets, bad inputs (sizes,
//! constant and 1-pixel images, non-finite values), warping against its reference, the masks'
//! formulas, the colour wheel, and the CLI entry.

use brushflow::flow::tool::{run_flow_tool, FlowToolOptions};
use brushflow::flow::{
    backward_warp_bilinear, backward_warp_bilinear_rgb, backward_warp_reference, bidirectional,
    compute_masks, estimate_flow, flow_to_color, FlowField, FlowOptions, MaskOptions, Quality,
};
use ndarray::{Array2, Array3};

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("brushflow_flow_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn field(w: usize, h: usize, f: impl Fn(usize, usize) -> (f32, f32)) -> FlowField {
    FlowField {
        u: Array2::from_shape_fn((h, w), |(y, x)| f(x, y).0),
        v: Array2::from_shape_fn((h, w), |(y, x)| f(x, y).1),
    }
}

#[test]
fn flo_round_trip_is_exact() {
    let f = field(37, 23, |x, y| {
        (x as f32 * 0.37 - 5.0, -(y as f32) * 1.25 + 0.001)
    });
    let p = scratch("flo").join("a.flo");
    f.write_flo(&p).unwrap();
    let g = FlowField::read_flo(&p).unwrap();
    assert_eq!(f, g);
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(bytes.len(), 12 + 37 * 23 * 8);
    assert!(FlowField::from_flo_bytes(&bytes[..bytes.len() - 1]).is_err());
    assert!(FlowField::from_flo_bytes(b"PIEH").is_err());
}

#[test]
fn presets_parse_and_validate() {
    for q in ["fast", "balanced"] {
        let o = FlowOptions::from_name(q).unwrap();
        o.validate().unwrap();
        assert_eq!(o, FlowOptions::preset(Quality::from_name(q).unwrap()));
    }
    assert_eq!(
        FlowOptions::default(),
        FlowOptions::preset(Quality::Balanced)
    );
    let e = FlowOptions::from_name("ultra").unwrap_err().to_string();
    assert!(e.contains("fast or balanced"), "{e}");
    // The removed preset is refused with the reason, and its settings live on as `dense`.
    let e = FlowOptions::from_name("best").unwrap_err().to_string();
    assert!(e.contains("removed") && e.contains("balanced"), "{e}");
    let d = FlowOptions::dense();
    d.validate().unwrap();
    assert_eq!((d.finest_scale, d.patch_stride), (0, 2));
    let bad = FlowOptions {
        patch_size: 7,
        ..FlowOptions::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .contains("patch_size"));
    let bad = FlowOptions {
        sor_omega: 2.5,
        ..FlowOptions::default()
    };
    assert!(bad.validate().is_err());
    let bad = FlowOptions {
        alpha: f32::NAN,
        ..FlowOptions::default()
    };
    assert!(bad.validate().is_err());
    for gate in [-0.1f32, 1.5, f32::NAN] {
        let bad = FlowOptions {
            match_seeds_gate: gate,
            ..FlowOptions::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("match_seeds_gate"), "{e}");
    }
    // The seeds run in both presets, from fewer badly fitting patches in `balanced`; never in
    // the metrics' reference flow.
    let (b, f) = (
        FlowOptions::preset(Quality::Balanced),
        FlowOptions::preset(Quality::Fast),
    );
    assert!(b.match_seeds && f.match_seeds && b.match_seeds_gate < f.match_seeds_gate);
    assert!(!d.match_seeds);
    let bad = MaskOptions {
        sigma_v: 0.0,
        ..MaskOptions::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn bad_inputs_give_errors_or_defined_results() {
    let o = FlowOptions::default();
    let img = |w: usize, h: usize| {
        Array2::from_shape_fn((h, w), |(y, x)| ((x * 7 + y * 3) % 11) as f32 / 11.0)
    };
    // Different sizes.
    let e = estimate_flow(&img(64, 48), &img(48, 64), &o, None).unwrap_err();
    assert!(e.to_string().contains("differ in size"), "{e}");
    assert!(bidirectional(&img(64, 48), &img(64, 47), &o).is_err());
    // 1-pixel-wide, tiny and empty images: typed errors.
    for (w, h) in [(1, 100), (100, 1), (1, 1), (0, 0), (7, 7)] {
        let e = estimate_flow(&img(w, h), &img(w, h), &o, None).unwrap_err();
        assert!(
            e.to_string().contains("smaller than the patch"),
            "{w}x{h}: {e}"
        );
        assert!(bidirectional(&img(w, h), &img(w, h), &o).is_err());
    }
    // The smallest accepted size works.
    let f = estimate_flow(&img(8, 8), &img(8, 8), &o, None).unwrap();
    assert!(f.u.iter().chain(f.v.iter()).all(|v| v.is_finite()));
    // Constant images: a defined (finite, zero) flow and finite masks.
    let c = Array2::from_elem((40, 50), 0.5f32);
    let p = bidirectional(&c, &c, &o).unwrap();
    assert!(p
        .forward
        .u
        .iter()
        .chain(p.forward.v.iter())
        .all(|v| v.abs() < 1e-3));
    assert!(p.forward_masks.static_region.iter().all(|&v| v == 1.0));
    assert!(!p.forward_masks.occlusion.iter().any(|&o| o));
    // Non-finite values.
    let mut n = img(32, 32);
    n[[3, 4]] = f32::NAN;
    assert!(estimate_flow(&n, &img(32, 32), &o, None).is_err());
    // Bad initial flow.
    let init = FlowField::zeros(31, 32);
    assert!(estimate_flow(&img(32, 32), &img(32, 32), &o, Some(&init)).is_err());
    let mut init = FlowField::zeros(32, 32);
    init.u[[0, 0]] = f32::INFINITY;
    assert!(estimate_flow(&img(32, 32), &img(32, 32), &o, Some(&init)).is_err());
    // Mismatched masks input.
    assert!(compute_masks(
        &FlowField::zeros(4, 4),
        &FlowField::zeros(5, 4),
        &MaskOptions::default()
    )
    .is_err());
}

#[test]
fn initial_flow_is_used() {
    // A pure texture shift of 20 px is beyond what a 2-level start sees; the right init helps.
    let tex = |x: f32, y: f32| {
        0.5 + 0.2 * (0.3 * x).sin() * (0.21 * y).cos() + 0.1 * (0.13 * x + 0.4 * y).sin()
    };
    let a = Array2::from_shape_fn((64, 96), |(y, x)| tex(x as f32, y as f32));
    let b = Array2::from_shape_fn((64, 96), |(y, x)| tex(x as f32 - 3.0, y as f32));
    let o = FlowOptions {
        coarsest_scale: Some(1),
        ..FlowOptions::default()
    };
    let init = field(96, 64, |_, _| (3.0, 0.0));
    let f = estimate_flow(&a, &b, &o, Some(&init)).unwrap();
    let e = (f.u[[32, 48]] - 3.0).abs() + f.v[[32, 48]].abs();
    assert!(e < 0.1, "with init: error {e}");
}

#[test]
fn warp_matches_reference_and_moves_content() {
    let (w, h) = (53, 41);
    let img = Array2::from_shape_fn((h, w), |(y, x)| ((x * 13 + y * 7) % 17) as f32 / 17.0);
    let flow = field(w, h, |x, y| {
        (
            (x as f32 * 0.1).sin() * 3.0 - 1.0,
            (y as f32 * 0.07).cos() * 60.0,
        )
    });
    let fast = backward_warp_bilinear(&img, &flow).unwrap();
    let reference = backward_warp_reference(&img, &flow).unwrap();
    let worst = fast
        .iter()
        .zip(reference.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "fast vs reference warp: {worst}");
    // An integer shift moves pixels exactly.
    let shift = field(w, h, |_, _| (2.0, 1.0));
    let s = backward_warp_bilinear(&img, &shift).unwrap();
    assert_eq!(s[[10, 10]], img[[11, 12]]);
    // RGB: each channel is the gray warp of that channel.
    let rgb = Array3::from_shape_fn((h, w, 3), |(y, x, c)| img[[y, x]] * (c as f32 + 1.0) / 3.0);
    let wr = backward_warp_bilinear_rgb(&rgb, &flow).unwrap();
    for c in 0..3 {
        let ch = rgb.index_axis(ndarray::Axis(2), c).to_owned();
        let g = backward_warp_bilinear(&ch, &flow).unwrap();
        let d = g
            .iter()
            .zip(wr.index_axis(ndarray::Axis(2), c).iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d < 1e-6, "channel {c}: {d}");
    }
    assert!(backward_warp_bilinear(&img, &FlowField::zeros(w + 1, h)).is_err());
}

#[test]
fn masks_follow_their_formulas() {
    let (w, h) = (40, 30);
    // Left half static, right half moving by 8 px; backward flow consistent.
    let fwd = field(w, h, |x, _| (if x >= 20 { 8.0 } else { 0.0 }, 0.0));
    let bwd = field(w, h, |x, _| (if x >= 28 { -8.0 } else { 0.0 }, 0.0));
    let m = compute_masks(&fwd, &bwd, &MaskOptions::default()).unwrap();
    // eq. 21 with tau = 5, k = 2.
    let hm = |v: f32| 1.0 / (1.0 + (-2.0 * (v - 5.0)).exp());
    assert!((m.high_motion[[10, 5]] - hm(0.0)).abs() < 1e-6);
    assert!((m.high_motion[[10, 25]] - hm(8.0)).abs() < 1e-6);
    // M_static = 1 - |V| / max |V|.
    assert_eq!(m.static_region[[10, 5]], 1.0);
    assert_eq!(m.static_region[[10, 25]], 0.0);
    // M_edge = exp(-|grad V| / sigma_v): 1 on uniform motion, small at the motion boundary.
    assert!((m.edge[[10, 5]] - 1.0).abs() < 1e-6);
    assert!(m.edge[[10, 20]] < 0.05);
    // Consistent pixels are visible; the moving pixels that leave the frame are occluded.
    assert!(!m.occlusion[[10, 25]] && m.occlusion_confidence[[10, 25]] > 0.99);
    assert!(m.occlusion[[10, 35]]);
    assert_eq!(m.occlusion_confidence[[10, 35]], 0.0);
    assert!(m.fb_error[[10, 25]] < 1e-6);
}

#[test]
fn color_wheel_encodes_direction_and_magnitude() {
    let f = field(3, 1, |x, _| match x {
        0 => (0.0, 0.0),
        1 => (1.0, 0.0),
        _ => (-1.0, 0.0),
    });
    let img = flow_to_color(&f);
    assert_eq!(img.get_pixel(0, 0).0, [255, 255, 255]);
    assert_ne!(img.get_pixel(1, 0).0, img.get_pixel(2, 0).0);
    assert_ne!(img.get_pixel(1, 0).0, [255, 255, 255]);
}

#[test]
fn cli_writes_flow_backward_viz_and_masks() {
    let dev = require_dev!();
    let t = dev.join("triplets/anim_sintel_alley1_final_f0001");
    let out = scratch("cli");
    let args = FlowToolOptions {
        a: t.join("frame2.png"),
        b: t.join("frame3.png"),
        output: out.join("ab.flo"),
        quality: "fast".into(),
        viz: Some(out.join("ab.png")),
        backward: Some(out.join("ba.flo")),
        masks: Some(out.join("masks")),
    };
    run_flow_tool(&args).unwrap();
    let f = FlowField::read_flo(&out.join("ab.flo")).unwrap();
    assert_eq!((f.width(), f.height()), (640, 360));
    // The estimate is close to the Sintel ground truth on average.
    let gt = FlowField::read_flo(&t.join("flow23.flo")).unwrap();
    let aee: f32 =
        f.u.iter()
            .zip(f.v.iter())
            .zip(gt.u.iter().zip(gt.v.iter()))
            .map(|((u, v), (gu, gv))| ((u - gu).powi(2) + (v - gv).powi(2)).sqrt())
            .sum::<f32>()
            / (640.0 * 360.0);
    assert!(aee < 1.0, "CLI flow AEE {aee}");
    assert!(FlowField::read_flo(&out.join("ba.flo")).is_ok());
    assert_eq!(image::open(out.join("ab.png")).unwrap().width(), 640);
    for tag in ["fwd", "bwd"] {
        for m in [
            "occlusion",
            "occlusion_confidence",
            "edge",
            "high_motion",
            "static",
        ] {
            assert!(
                out.join("masks").join(format!("{tag}_{m}.png")).is_file(),
                "{tag}_{m}"
            );
        }
    }
    // Errors name the problem.
    let bad = FlowToolOptions {
        quality: "ultra".into(),
        ..args.clone()
    };
    assert!(run_flow_tool(&bad).is_err());
    let missing = FlowToolOptions {
        a: out.join("missing.png"),
        ..args
    };
    let e = run_flow_tool(&missing).unwrap_err().to_string();
    assert!(e.contains("missing.png"), "{e}");
}

/// A smooth textured luma image in [0, 1] shifted by (dx, dy).
fn texture(w: usize, h: usize, dx: f32, dy: f32) -> Array2<f32> {
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (x, y) = (x as f32 - dx, y as f32 - dy);
        0.5 + 0.2 * (0.21 * x + 0.05 * y).sin()
            + 0.15 * (0.09 * x - 0.23 * y).cos()
            + 0.1 * (0.37 * x + 0.31 * y).sin() * (0.11 * y).cos()
    })
}

#[test]
fn bidirectional_into_reused_pair_equals_fresh() {
    use brushflow::flow::{bidirectional_into, bidirectional_with, FlowPair, MaskOptions};
    let mo = MaskOptions::default();
    for q in ["fast", "balanced"] {
        let o = FlowOptions::from_name(q).unwrap();
        let (a, b) = (texture(96, 64, 0.0, 0.0), texture(96, 64, 1.7, -0.8));
        let fresh = bidirectional_with(&a, &b, &o, &mo).unwrap();
        // The reused pair first holds another pair's results of another size, then of the
        // same size (stale values in every reused buffer, internal pools included).
        let mut pair = FlowPair::empty();
        let (c, d) = (texture(80, 72, 0.0, 0.0), texture(80, 72, -2.5, 1.0));
        bidirectional_into(&c, &d, &o, &mo, &mut pair).unwrap();
        assert_eq!(pair.forward.width(), 80);
        let (e, f) = (texture(96, 64, 3.0, 2.0), texture(96, 64, 0.5, 0.0));
        bidirectional_into(&e, &f, &o, &mo, &mut pair).unwrap();
        bidirectional_into(&a, &b, &o, &mo, &mut pair).unwrap();
        assert_eq!(pair.forward.u, fresh.forward.u, "{q}");
        assert_eq!(pair.forward.v, fresh.forward.v, "{q}");
        assert_eq!(pair.backward.u, fresh.backward.u, "{q}");
        assert_eq!(pair.backward.v, fresh.backward.v, "{q}");
        assert_eq!(pair.forward_masks, fresh.forward_masks, "{q}");
        assert_eq!(pair.backward_masks, fresh.backward_masks, "{q}");
        // And the flow is the shift (away from the borders).
        let (u, v) = (pair.forward.u[[32, 48]], pair.forward.v[[32, 48]]);
        assert!(
            (u - 1.7).abs() < 0.2 && (v + 0.8).abs() < 0.2,
            "{q}: ({u}, {v})"
        );
    }
}
