//! Unit tests of the flow kernels against their references.

use super::plane::Plane;
use super::variational::{refine, VarParams};

fn dev_plane(name: &str) -> Option<Plane> {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/dev/triplets/anim_sintel_alley1_final_f0001")
        .join(name);
    let img = image::open(p).ok()?.to_rgb8();
    let g = crate::frame::luma(&crate::frame::rgb8_to_f32(&img));
    Some(Plane::from_array(&g, 255.0))
}

#[test]
#[ignore]
fn time_refine() {
    let (Some(a), Some(b)) = (dev_plane("frame2.png"), dev_plane("frame3.png")) else {
        return;
    };
    let prm = VarParams {
        alpha: 20.0,
        delta: 5.0,
        gamma: 10.0,
        outer: 1,
        inner: 5,
        omega: 1.6,
    };
    for inner in [0usize, 5, 10] {
        let prm = VarParams { inner, ..prm };
        for _ in 0..3 {
            let mut u = Plane::zeros(a.w, a.h);
            let mut v = Plane::zeros(a.w, a.h);
            let t = std::time::Instant::now();
            refine(&a, &b, &mut u, &mut v, &prm);
            eprintln!("refine full res outer 1 inner {inner}: {:?}", t.elapsed());
        }
    }
}

#[test]
#[ignore]
fn time_stages() {
    use super::patch::{densify, search_level, Grid, LevelImages};
    let (Some(a), Some(b)) = (dev_plane("frame2.png"), dev_plane("frame3.png")) else {
        return;
    };
    let pa = super::plane::pyramid(a, 4);
    let pb = super::plane::pyramid(b, 4);
    for s in [1usize, 2] {
        let (i0, i1) = (&pa[s], &pb[s]);
        let (gx, gy) = super::plane::sobel(i0);
        let pad = super::plane::Padded::new(i1, 10);
        let grid = Grid::new(i0.w, i0.h, 8, 3);
        let init = vec![[0.0f32; 2]; grid.len()];
        let lv = LevelImages {
            i0,
            gx: &gx,
            gy: &gy,
            i1: &pad,
        };
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let f = search_level(&lv, &grid, &init, 16, true);
            let t1 = t.elapsed();
            let mut u = Plane::zeros(i0.w, i0.h);
            let mut v = Plane::zeros(i0.w, i0.h);
            let t = std::time::Instant::now();
            densify(i0, &pad, &grid, &f, &mut u, &mut v);
            let t2 = t.elapsed();
            let prm = VarParams {
                alpha: 20.0,
                delta: 5.0,
                gamma: 10.0,
                outer: 5,
                inner: 5,
                omega: 1.6,
            };
            let t = std::time::Instant::now();
            refine(i0, i1, &mut u, &mut v, &prm);
            eprintln!(
                "scale {s} ({} patches): search {t1:?} densify {t2:?} refine {:?}",
                grid.len(),
                t.elapsed()
            );
        }
    }
}

#[test]
#[ignore]
fn time_bidir() {
    let (Some(a), Some(b)) = (dev_plane("frame2.png"), dev_plane("frame3.png")) else {
        return;
    };
    let (a, b) = (a.to_array() / 255.0, b.to_array() / 255.0);
    let o = super::FlowOptions::from_name("fast").unwrap();
    for _ in 0..3 {
        let t = std::time::Instant::now();
        let f = super::estimate_flow(&a, &b, &o, None).unwrap();
        let t1 = t.elapsed();
        let t = std::time::Instant::now();
        let _m = super::compute_masks(&f, &f, &Default::default()).unwrap();
        let t2 = t.elapsed();
        let t = std::time::Instant::now();
        let _p = super::bidirectional(&a, &b, &o).unwrap();
        eprintln!("one {t1:?} masks {t2:?} bidir {:?}", t.elapsed());
    }
}
