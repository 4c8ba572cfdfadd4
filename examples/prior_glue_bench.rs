//! Times the prior's glue alone at 640x384 (reference loops and fast twins): warp of 7
//! channels by one flow, warp+downsample by 2, 4, 8, resize up by 2..16 of 13 channels.
//!
//! cargo run --release --example prior_glue_bench   (RAYON_NUM_THREADS=1 for one thread)

use std::time::Instant;

use brushflow::model::prior::{resize, resize_fast, warp, warp_fast, warp_resize_fast};
use ndarray::Array3;

fn time<T>(label: &str, n: usize, mut f: impl FnMut() -> T) {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..n {
        let t0 = Instant::now();
        std::hint::black_box(f());
        best = best.min(t0.elapsed().as_secs_f64() * 1e3);
    }
    println!("{label:<40} {best:8.2} ms (min of {n})");
}

fn main() {
    // As the binary does: freed buffers stay in the process (no page faults per new buffer).
    brushflow::alloc::retain_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() == 2 {
        let load = |p: &str| brushflow::frame::rgb8_to_f32(&image::open(p).unwrap().to_rgb8());
        let (i0, i1) = (load(&args[0]), load(&args[1]));
        let models = brushflow::model::default_models_dir();
        let prior = brushflow::model::prior::Prior::open(&models.join("prior")).unwrap();
        let out = prior.run(&i0, &i1, 0.5, 1.0).unwrap();
        let (h, w, _) = i0.dim();
        let chw = Array3::from_shape_fn((3, h, w), |(c, y, x)| i0[[y, x, c]]);
        let mut fl = Array3::<f32>::zeros((2, h, w));
        fl.index_axis_mut(ndarray::Axis(0), 0)
            .assign(&out.flow_t0.u);
        fl.index_axis_mut(ndarray::Axis(0), 1)
            .assign(&out.flow_t0.v);
        time("warp fast, the prior's flow (3 ch)", 7, || {
            warp_fast(&[chw.view()], fl.view())
        });
        time("warp reference, the prior's flow (3 ch)", 3, || {
            warp(chw.view(), fl.view())
        });
        // The same with another 64 MB allocated, touched and kept before each call (fresh
        // memory for the output, as in the chain, where every step allocates new planes).
        let mut keep = vec![];
        time("warp fast, fresh memory each call (3 ch)", 7, || {
            keep.push(vec![1u8; 64 << 20]);
            warp_fast(&[chw.view()], fl.view())
        });
        drop(keep);
        let mut keep = vec![];
        time("touch 64 MB of fresh memory", 5, || {
            keep.push(vec![1u8; 64 << 20]);
        });
        drop(keep);
        let (mn, mx) = fl
            .iter()
            .fold((f32::MAX, f32::MIN), |a, &v| (a.0.min(v), a.1.max(v)));
        println!("flow range {mn} .. {mx}");
        return;
    }
    let (h, w) = (384, 640);
    let img = Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        ((c * 7 + y * 3 + x) % 17) as f32 / 17.0
    });
    let feat = Array3::from_shape_fn((4, h, w), |(c, y, x)| ((c + y * 5 + x * 3) % 13) as f32);
    let flow = Array3::from_shape_fn((2, h, w), |(c, y, x)| {
        (((x * 31 + y * 17 + c * 7) % 97) as f32 - 48.0) * 0.37
    });
    let smooth = Array3::from_shape_fn((2, h, w), |(c, y, x)| {
        if c == 0 {
            3.3 + x as f32 * 0.01
        } else {
            -2.1 + y as f32 * 0.01
        }
    });
    time("warp fast, smooth flow (3 + 4 ch)", 7, || {
        warp_fast(&[img.view(), feat.view()], smooth.view())
    });
    let zero = Array3::<f32>::zeros((2, h, w));
    time("warp fast, zero flow (3 + 4 ch)", 7, || {
        warp_fast(&[img.view(), feat.view()], zero.view())
    });
    time("warp reference (3 + 4 ch)", 3, || {
        (
            warp(img.view(), flow.view()),
            warp(feat.view(), flow.view()),
        )
    });
    time("warp fast (3 + 4 ch)", 7, || {
        warp_fast(&[img.view(), feat.view()], flow.view())
    });
    for f in [0.5, 0.25, 0.125] {
        time(&format!("warp+resize {f} fast (3 + 4 ch)"), 7, || {
            warp_resize_fast(&[img.view(), feat.view()], flow.view(), f)
        });
    }
    for s in [2usize, 4, 8, 16] {
        let small = Array3::from_shape_fn((13, h / s, w / s), |(c, y, x)| (c + y + x) as f32);
        time(&format!("resize x{s} reference (13 ch)"), 3, || {
            resize(small.view(), s as f64)
        });
        time(&format!("resize x{s} fast (13 ch)"), 7, || {
            resize_fast(small.view(), s as f64)
        });
    }
}
