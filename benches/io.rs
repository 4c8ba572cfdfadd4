//! Frame I/O throughput: y4m decode (YUV -> RGB, 4:2:0 and 4:4:4) and encode (RGB -> YUV),
//! and PNG decode / encode, on a real 640x360 picture made from the bundled demo clip.
//!
//! Run: `cargo bench --bench io` (about a minute).

use std::io::Cursor;
use std::time::Duration;

use brushflow::frame::{Chroma, Frame, Matrix, Range, Rational, YuvFormat};
use brushflow::io::y4m::{rgb_to_yuv, yuv_to_rgb, Header, Y4mSource, Y4mWriter};
use brushflow::io::SourceOptions;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const W: u32 = 640;
const H: u32 = 360;

fn picture() -> image::RgbImage {
    let png = include_bytes!("../tests/data/demo/0001.png");
    let img = image::load_from_memory(png).unwrap().to_rgb8();
    image::imageops::resize(&img, W, H, image::imageops::FilterType::Triangle)
}

fn format(chroma: Chroma) -> YuvFormat {
    YuvFormat {
        width: W as usize,
        height: H as usize,
        chroma,
        matrix: Matrix::Bt601,
        range: Range::Limited,
    }
}

fn bench_y4m(c: &mut Criterion) {
    let img = picture();
    let mut g = c.benchmark_group("y4m");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(1));
    for chroma in [Chroma::C420Jpeg, Chroma::C444] {
        let fmt = format(chroma);
        let planes = rgb_to_yuv(&img, fmt);
        let tag = chroma.y4m_tag();
        g.bench_function(format!("rgb_to_yuv_{tag}_640x360"), |b| {
            b.iter(|| rgb_to_yuv(&img, fmt))
        });
        g.bench_function(format!("yuv_to_rgb_{tag}_640x360"), |b| {
            b.iter(|| yuv_to_rgb(&planes))
        });
        // A whole stream of 8 frames: parse + convert, and write from RGB.
        let header = Header {
            format: fmt,
            rate: Rational::from_int(25),
            aspect: None,
        };
        let mut w = Y4mWriter::new(Vec::new(), &header).unwrap();
        for _ in 0..8 {
            w.write_planes(&planes).unwrap();
        }
        let stream = w.into_inner().unwrap();
        g.throughput(Throughput::Elements(8));
        g.bench_function(format!("read_8_frames_{tag}_640x360"), |b| {
            b.iter(|| {
                let src = Y4mSource::from_reader(
                    Box::new(Cursor::new(stream.clone())),
                    "bench",
                    &SourceOptions::default(),
                )
                .unwrap();
                let mut n = 0;
                for f in src {
                    std::hint::black_box(f.unwrap());
                    n += 1;
                }
                n
            })
        });
        let frame = Frame::new(0, Rational::ZERO, img.clone());
        g.bench_function(format!("write_8_frames_{tag}_640x360"), |b| {
            b.iter(|| {
                let mut w = Y4mWriter::new(Vec::with_capacity(stream.len()), &header).unwrap();
                for _ in 0..8 {
                    w.write_frame(&frame).unwrap();
                }
                w.into_inner().unwrap().len()
            })
        });
        g.throughput(Throughput::Elements(1));
    }
    g.finish();
}

fn bench_png(c: &mut Criterion) {
    let img = picture();
    let mut png = Vec::new();
    img.write_with_encoder(image::codecs::png::PngEncoder::new_with_quality(
        &mut png,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Adaptive,
    ))
    .unwrap();
    let mut g = c.benchmark_group("png");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(1));
    g.bench_function("decode_640x360", |b| {
        b.iter(|| image::load_from_memory(&png).unwrap().to_rgb8())
    });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.png");
    g.bench_function("encode_file_640x360", |b| {
        b.iter(|| brushflow::io::images::write_png(&path, &img).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench_y4m, bench_png);
criterion_main!(benches);
