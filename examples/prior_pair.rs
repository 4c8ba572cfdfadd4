//! Runs the motion prior on one pair and writes its outputs as raw little-endian float32 files
//! (for comparisons with the PyTorch port, e.g. at scale 0.5 where no golden exists).
//!
//! cargo run --release --example prior_pair -- FRAME0.png FRAME1.png T SCALE OUT_PREFIX
//! writes OUT_PREFIX.image.f32 (H x W x 3), .flow.f32 (4 x H x W: t->0 x, y, t->1 x, y),
//! .mask.f32 (H x W).

use std::io::Write;

use brushflow::frame::rgb8_to_f32;
use brushflow::model::prior::{Prior, PRIOR_DIR};

fn write(path: String, values: impl Iterator<Item = f32>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    for v in values {
        f.write_all(&v.to_le_bytes()).unwrap();
    }
}

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    assert_eq!(a.len(), 5, "FRAME0 FRAME1 T SCALE OUT_PREFIX");
    let load = |p: &str| rgb8_to_f32(&image::open(p).unwrap().to_rgb8());
    let (i0, i1) = (load(&a[0]), load(&a[1]));
    let (t, scale): (f64, f64) = (a[2].parse().unwrap(), a[3].parse().unwrap());
    let models = brushflow::model::default_models_dir();
    let prior = Prior::open(&models.join(PRIOR_DIR)).unwrap();
    let out = prior.run(&i0, &i1, t, scale).unwrap();
    write(format!("{}.image.f32", a[4]), out.image.iter().copied());
    let planes = [
        &out.flow_t0.u,
        &out.flow_t0.v,
        &out.flow_t1.u,
        &out.flow_t1.v,
    ];
    write(
        format!("{}.flow.f32", a[4]),
        planes.iter().flat_map(|p| p.iter().copied()),
    );
    write(format!("{}.mask.f32", a[4]), out.mask.iter().copied());
}
