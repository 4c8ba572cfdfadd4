//! High bit depth: a dev clip as 10-bit y4m (ffmpeg `yuv420p10le`) round-trips exactly for
//! source frames and comes out as 10-bit y4m ffmpeg reads; a smooth moving 10-bit gradient (y4m)
//! and a 16-bit PNG gradient keep far more than 256 levels in their in-betweens.

use std::collections::BTreeSet;
use std::path::Path;

use crate::support::cli::*;
use crate::support::have_ffmpeg;
use brushflow::frame::{Chroma, DeepPlanes, Frame, Matrix, Range, Rational, YuvFormat};
use brushflow::io::y4m::{Header, Y4mWriter};
use brushflow::io::{open_source, SourceOptions};

fn frames(path: &Path) -> Vec<Frame> {
    open_source(path, &SourceOptions::default())
        .unwrap()
        .map(|f| f.unwrap())
        .collect()
}

#[test]
fn ten_bit_y4m_source_frames_round_trip_exactly() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("depth_y4m");
    let src = dir.join("src");
    scaled_frames(&dev, "anim2d_synfig_eye", 1, 4, 160, 90, &src);
    for (fmt, tag) in [("yuv420p10le", "420p10"), ("yuv444p12le", "444p12")] {
        let y4m = dir.join(format!("in_{tag}.y4m"));
        ffmpeg(&[
            "-framerate",
            "25",
            "-i",
            src.join("%04d.png").to_str().unwrap(),
            "-pix_fmt",
            fmt,
            "-strict",
            "-1",
            y4m.to_str().unwrap(),
        ]);
        let out = dir.join(format!("out_{tag}.y4m"));
        brushflow(
            &[
                "interp",
                "-q",
                "-i",
                y4m.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--factor",
                "2",
            ],
            &[],
        );
        let head = std::fs::read(&out).unwrap();
        let line = String::from_utf8_lossy(&head[..head.iter().position(|&b| b == b'\n').unwrap()])
            .into_owned();
        assert!(line.contains(&format!("C{tag}")), "{line}");
        let (a, b) = (frames(&y4m), frames(&out));
        assert_eq!(b.len(), 2 * a.len() - 1);
        for (k, f) in a.iter().enumerate() {
            let (p, q) = (f.yuv16.as_ref().unwrap(), b[2 * k].yuv16.as_ref().unwrap());
            assert!(p.data == q.data, "{tag}: source frame {k} changed");
        }
        // ffmpeg reads it back at the same depth.
        let probe = ffprobe(&[
            "-show_entries",
            "stream=pix_fmt",
            "-of",
            "csv=p=0",
            out.to_str().unwrap(),
        ]);
        assert_eq!(probe.trim(), fmt, "ffprobe of {tag} output");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 4:4:4 10-bit frame whose luma ramps smoothly along x, shifted by `shift` pixels.
fn gradient(w: usize, h: usize, shift: f32) -> DeepPlanes {
    let format = YuvFormat {
        width: w,
        height: h,
        chroma: Chroma::C444,
        matrix: Matrix::Bt601,
        range: Range::Limited,
    };
    let mut data = vec![512u16; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let u = ((x as f32 + shift) / (w as f32 + 8.0)).clamp(0.0, 1.0);
            data[y * w + x] = (64.0 + 876.0 * u).round() as u16;
        }
    }
    DeepPlanes {
        format,
        depth: 10,
        data,
    }
}

#[test]
fn a_ten_bit_gradient_keeps_more_than_256_levels_through_interpolation() {
    let dir = scratch("depth_gradient");
    let (w, h) = (512, 24);
    let y4m = dir.join("grad.y4m");
    {
        let file = std::fs::File::create(&y4m).unwrap();
        let header = Header {
            format: gradient(w, h, 0.0).format,
            rate: Rational::from_int(25),
            aspect: None,
        };
        let mut wr = Y4mWriter::new_deep(std::io::BufWriter::new(file), &header, 10).unwrap();
        for k in 0..3 {
            let mut f = Frame::new(
                k,
                Rational::from_int(k),
                image::RgbImage::new(w as u32, h as u32),
            );
            f.yuv16 = Some(std::sync::Arc::new(gradient(w, h, 3.0 * k as f32)));
            wr.write_frame(&f).unwrap();
        }
        wr.into_inner().unwrap();
    }
    let out = dir.join("out.y4m");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            y4m.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--factor",
            "2",
        ],
        &[],
    );
    let got = frames(&out);
    assert_eq!(got.len(), 5);
    let mid = got[1].yuv16.as_ref().expect("10-bit output");
    let levels: BTreeSet<u16> = mid.data[..w * h].iter().copied().collect();
    assert!(
        levels.len() > 256,
        "only {} luma levels in the in-between",
        levels.len()
    );

    // 16-bit PNG in, 16-bit PNG out.
    let pngdir = dir.join("png16");
    std::fs::create_dir_all(&pngdir).unwrap();
    for k in 0..3u32 {
        let img =
            image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(w as u32, h as u32, |x, _| {
                let u = ((x as f32 + 3.0 * k as f32) / (w as f32 + 8.0)).clamp(0.0, 1.0);
                let v = (u * 65535.0) as u16;
                image::Rgb([v, v, v])
            });
        img.save(pngdir.join(format!("{:04}.png", k + 1))).unwrap();
    }
    let pout = dir.join("png16_out");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            pngdir.to_str().unwrap(),
            "-o",
            pout.to_str().unwrap(),
        ],
        &[],
    );
    let files = pngs(&pout);
    assert_eq!(files.len(), 5);
    let mid = image::open(&files[1]).unwrap();
    assert_eq!(mid.color(), image::ColorType::Rgb16, "16-bit PNG out");
    let mid = mid.to_rgb16();
    let levels: BTreeSet<u16> = mid.as_raw().chunks(3).map(|p| p[1]).collect();
    assert!(
        levels.len() > 256,
        "only {} levels in the 16-bit in-between",
        levels.len()
    );
    // Source frames pass through exactly.
    let first = image::open(&files[0]).unwrap().to_rgb16();
    let src0 = image::open(pngdir.join("0001.png")).unwrap().to_rgb16();
    assert!(first == src0, "16-bit source frame changed");
    let _ = std::fs::remove_dir_all(&dir);
}
