//! Known motions of a real image (a dev source painting) are recovered: global integer and
//! sub-pixel shifts, and a small rotation, to < 0.1 px mean endpoint error away from the borders;
//! and the occlusion mask marks the region uncovered by a layer moving over a background.

use brushflow::flow::{bidirectional, estimate_flow, FlowField, FlowOptions};
use brushflow::frame::{luma, rgb8_to_f32, GrayF32};
use ndarray::Array2;

/// Luma of a dev source painting, lightly band-limited (separable binomial [1 4 6 4 1] / 16)
/// so that bilinear rendering at sub-pixel offsets is close to ideal resampling: the rendered
/// frames then differ by the motion, not by interpolation blur.
fn source(dev: &std::path::Path, name: &str) -> GrayF32 {
    let p = dev.join("sources/paintings").join(name);
    let g = luma(&rgb8_to_f32(&image::open(p).unwrap().to_rgb8()));
    let (h, w) = g.dim();
    let k = [1.0f32, 4.0, 6.0, 4.0, 1.0];
    let blur = |a: &GrayF32, dx: isize, dy: isize| {
        Array2::from_shape_fn((h, w), |(y, x)| {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let o = i as isize - 2;
                let xx = (x as isize + o * dx).clamp(0, w as isize - 1) as usize;
                let yy = (y as isize + o * dy).clamp(0, h as isize - 1) as usize;
                s += kv * a[[yy, xx]];
            }
            s / 16.0
        })
    };
    blur(&blur(&g, 1, 0), 0, 1)
}

/// Bilinear sample of `s` at (x, y) (inside by construction).
fn sample(s: &GrayF32, x: f64, y: f64) -> f32 {
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let p = |yy: usize, xx: usize| s[[yy, xx]];
    (1.0 - fy) * ((1.0 - fx) * p(y0, x0) + fx * p(y0, x0 + 1))
        + fy * ((1.0 - fx) * p(y0 + 1, x0) + fx * p(y0 + 1, x0 + 1))
}

/// A `w x h` view of the source through the map `x -> m(x)` (source coordinates).
fn render(s: &GrayF32, w: usize, h: usize, m: impl Fn(f64, f64) -> (f64, f64)) -> GrayF32 {
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (sx, sy) = m(x as f64, y as f64);
        sample(s, sx, sy)
    })
}

/// Mean endpoint error against `(gu, gv)` over pixels at least `margin` from every border.
fn interior_aee(f: &FlowField, margin: usize, g: impl Fn(usize, usize) -> (f64, f64)) -> f64 {
    let (w, h) = (f.width(), f.height());
    let (mut s, mut n) = (0.0, 0usize);
    for y in margin..h - margin {
        for x in margin..w - margin {
            let (gu, gv) = g(x, y);
            s += ((f.u[[y, x]] as f64 - gu).powi(2) + (f.v[[y, x]] as f64 - gv).powi(2)).sqrt();
            n += 1;
        }
    }
    s / n as f64
}

const W: usize = 320;
const H: usize = 240;
const MARGIN: usize = 24;

#[test]
fn global_shifts_are_recovered() {
    let dev = require_dev!();
    let s = source(&dev, "wesnoth_landscape-castle.jpg");
    let (ox, oy) = (400.0, 300.0);
    let a = render(&s, W, H, |x, y| (x + ox, y + oy));
    let o = FlowOptions::default();
    for (du, dv) in [(3.0, -2.0), (7.0, 4.0), (-1.25, 0.5), (2.5, -3.75)] {
        // B(x) = A(x - d): pixel x of A moves by d.
        let b = render(&s, W, H, |x, y| (x - du + ox, y - dv + oy));
        let f = estimate_flow(&a, &b, &o, None).unwrap();
        let e = interior_aee(&f, MARGIN, |_, _| (du, dv));
        println!("shift ({du}, {dv}): interior AEE {e:.4} px");
        assert!(e < 0.1, "shift ({du}, {dv}): interior AEE {e} px");
    }
}

#[test]
fn small_rotation_is_recovered() {
    let dev = require_dev!();
    let s = source(&dev, "starry_night_google.jpg");
    let (ox, oy) = (500.0, 400.0);
    let (cx, cy) = (W as f64 / 2.0, H as f64 / 2.0);
    let a = render(&s, W, H, |x, y| (x + ox, y + oy));
    for deg in [1.5f64, -2.0] {
        let (sn, cs) = deg.to_radians().sin_cos();
        // B(x) = S(o + c + R (x - c)); A pixel x maps to x' = c + R^-1 (x - c).
        let b = render(&s, W, H, |x, y| {
            let (dx, dy) = (x - cx, y - cy);
            (ox + cx + cs * dx - sn * dy, oy + cy + sn * dx + cs * dy)
        });
        let f = estimate_flow(&a, &b, &FlowOptions::default(), None).unwrap();
        let e = interior_aee(&f, MARGIN, |x, y| {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let (xr, yr) = (cx + cs * dx + sn * dy, cy - sn * dx + cs * dy);
            (xr - x as f64, yr - y as f64)
        });
        println!("rotation {deg} deg: interior AEE {e:.4} px");
        assert!(e < 0.1, "rotation {deg}: interior AEE {e} px");
    }
}

#[test]
fn occlusion_marks_uncovered_background() {
    let dev = require_dev!();
    let s = source(&dev, "the_scream.jpg");
    let t = source(&dev, "wesnoth_swamp-01.jpg");
    // A textured square layer (from another painting) moves right by 12 px over a static
    // background; the strip it uncovers in frame 0 -> 1 is occluded in frame 1 for V10 and the
    // strip it covers is occluded for V01.
    let (lx, ly, side, mv) = (100usize, 70usize, 100usize, 12usize);
    let frame = |off: usize| {
        Array2::from_shape_fn((H, W), |(y, x)| {
            if y >= ly && y < ly + side && x >= lx + off && x < lx + off + side {
                t[[300 + y - ly, 300 + x - lx - off]]
            } else {
                s[[500 + y, 400 + x]]
            }
        })
    };
    let (a, b) = (frame(0), frame(mv));
    let p = bidirectional(&a, &b, &FlowOptions::default()).unwrap();
    // V01: background just right of the layer (covered in frame 1) is occluded.
    let frac = |m: &Array2<bool>, x0: usize, x1: usize| {
        let mut n = 0;
        let mut k = 0;
        for y in ly + 8..ly + side - 8 {
            for x in x0..x1 {
                n += 1;
                k += m[[y, x]] as usize;
            }
        }
        k as f64 / n as f64
    };
    let covered = frac(
        &p.forward_masks.occlusion,
        lx + side + 2,
        lx + side + mv - 2,
    );
    let inside_layer = frac(&p.forward_masks.occlusion, lx + 15, lx + side - 15);
    let far_background = frac(&p.forward_masks.occlusion, 250, 300);
    // V10: background just left of the moved layer (uncovered in frame 1) is occluded.
    let uncovered = frac(&p.backward_masks.occlusion, lx + 2, lx + mv - 2);
    println!(
        "occluded fractions: covered {covered:.2}, uncovered {uncovered:.2}, layer {inside_layer:.2}, background {far_background:.2}"
    );
    assert!(covered > 0.6, "covered strip occluded fraction {covered}");
    assert!(
        uncovered > 0.6,
        "uncovered strip occluded fraction {uncovered}"
    );
    assert!(
        inside_layer < 0.1,
        "layer interior occluded fraction {inside_layer}"
    );
    assert!(
        far_background < 0.1,
        "background occluded fraction {far_background}"
    );
    // The layer's flow is recovered where it is visible in both frames.
    let f = &p.forward;
    let e = (f.u[[ly + side / 2, lx + side / 2]] - mv as f32).abs();
    assert!(e < 0.5, "layer flow error {e}");
}

/// A textured layer (cut from another painting) moving far over a still painting, at 640x360:
/// the fraction of the layer's interior whose forward flow is within 2 px of the truth, with and
/// without the sparse-match seeds.
fn far_layer_found(dev: &std::path::Path, match_seeds: bool) -> f64 {
    let s = source(dev, "starry_night_google.jpg");
    let t = source(dev, "wesnoth_swamp-01.jpg");
    let (w, h) = (640usize, 360usize);
    let (lx, ly, side) = (120usize, 110usize, 110usize);
    let (du, dv) = (150usize, 40usize);
    let frame = |ox: usize, oy: usize| {
        Array2::from_shape_fn((h, w), |(y, x)| {
            if y >= ly + oy && y < ly + oy + side && x >= lx + ox && x < lx + ox + side {
                t[[250 + y - ly - oy, 250 + x - lx - ox]]
            } else {
                s[[200 + y, 200 + x]]
            }
        })
    };
    let (a, b) = (frame(0, 0), frame(du, dv));
    let o = FlowOptions {
        match_seeds,
        ..FlowOptions::default()
    };
    let f = estimate_flow(&a, &b, &o, None).unwrap();
    let (mut n, mut good) = (0usize, 0usize);
    for y in ly + 10..ly + side - 10 {
        for x in lx + 10..lx + side - 10 {
            n += 1;
            let e = (f.u[[y, x]] - du as f32).hypot(f.v[[y, x]] - dv as f32);
            good += (e < 2.0) as usize;
        }
    }
    good as f64 / n as f64
}

#[test]
fn a_layer_moving_far_is_found_by_the_match_seeds() {
    let dev = require_dev!();
    let with = far_layer_found(&dev, true);
    let without = far_layer_found(&dev, false);
    println!("layer moving (150, 40) px: within 2 px with seeds {with:.2}, without {without:.2}");
    assert!(
        with > 0.8,
        "with the seeds only {with} of the layer is found"
    );
    assert!(with > without + 0.3, "seeds {with} vs no seeds {without}");
}
