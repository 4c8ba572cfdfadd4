//! y4m reading and writing: round trips, every chroma layout, colour matrices and ranges, and
//! every bad header / truncated stream case.

use std::io::Cursor;

use brushflow::frame::{Chroma, Frame, Matrix, Range, Rational, YuvFormat, YuvPlanes};
use brushflow::io::y4m::{rgb_to_yuv, yuv_to_rgb, Header, Y4mSource, Y4mWriter};
use brushflow::io::{Source, SourceOptions};
use brushflow::Error;

/// A real picture: the first demo frame (a public-domain painting), cropped to `w` x `h`.
fn picture(w: u32, h: u32) -> image::RgbImage {
    let png = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/demo/0001.png"
    ))
    .expect("demo frame");
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    image::imageops::crop_imm(&img, 20, 30, w, h).to_image()
}

fn format(w: usize, h: usize, chroma: Chroma, matrix: Matrix, range: Range) -> YuvFormat {
    YuvFormat {
        width: w,
        height: h,
        chroma,
        matrix,
        range,
    }
}

fn write_stream(fmt: YuvFormat, frames: &[YuvPlanes]) -> Vec<u8> {
    let header = Header {
        format: fmt,
        rate: Rational::new(30000, 1001).unwrap(),
        aspect: Some((1, 1)),
    };
    let mut w = Y4mWriter::new(Vec::new(), &header).unwrap();
    for p in frames {
        w.write_planes(p).unwrap();
    }
    w.into_inner().unwrap()
}

fn open(bytes: Vec<u8>) -> brushflow::Result<Y4mSource> {
    Y4mSource::from_reader(
        Box::new(Cursor::new(bytes)),
        "test.y4m",
        &SourceOptions::default(),
    )
}

fn read_all(bytes: Vec<u8>) -> (Vec<Frame>, Option<Error>) {
    let src = open(bytes).expect("header parses");
    let mut frames = Vec::new();
    for item in src {
        match item {
            Ok(f) => frames.push(f),
            Err(e) => return (frames, Some(e)),
        }
    }
    (frames, None)
}

fn max_abs_diff(a: &image::RgbImage, b: &image::RgbImage) -> u8 {
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| x.abs_diff(y))
        .max()
        .unwrap()
}

fn psnr(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let mse: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

#[test]
fn roundtrip_444_is_bit_exact() {
    let img = picture(64, 48);
    for (matrix, range) in [
        (Matrix::Bt601, Range::Limited),
        (Matrix::Bt709, Range::Full),
    ] {
        let fmt = format(64, 48, Chroma::C444, matrix, range);
        let planes = rgb_to_yuv(&img, fmt);
        let bytes = write_stream(fmt, &[planes.clone(), planes.clone()]);
        let (frames, err) = read_all(bytes);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(frames.len(), 2);
        for f in &frames {
            let kept = f.yuv.as_ref().expect("y4m frames keep their planes");
            assert_eq!(kept.data, planes.data, "planes must come back byte-exact");
            assert_eq!(kept.format, fmt);
        }
        // RGB -> YUV 4:4:4 -> RGB only loses the 8-bit YUV rounding (limited range has 219
        // luma codes for 256 RGB codes, so up to 2 codes per channel).
        let back = yuv_to_rgb(&planes);
        let d = max_abs_diff(&img, &back);
        assert!(d <= 2, "{matrix:?} {range:?}: max RGB error {d}");
        assert_eq!(frames[1].pts, Rational::new(1001, 30000).unwrap());
    }
}

#[test]
fn roundtrip_420_within_chroma_error() {
    let img = picture(96, 64);
    for chroma in [
        Chroma::C420Jpeg,
        Chroma::C420Mpeg2,
        Chroma::C420PalDv,
        Chroma::C422,
    ] {
        let fmt = format(96, 64, chroma, Matrix::Bt601, Range::Limited);
        let planes = rgb_to_yuv(&img, fmt);
        let bytes = write_stream(fmt, std::slice::from_ref(&planes));
        let (frames, err) = read_all(bytes);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(frames[0].yuv.as_ref().unwrap().data, planes.data);
        // Luma is exact; only chroma detail finer than the subsampled grid is lost. On this
        // painting that costs a few dB, far above a wrong siting or matrix (~20 dB).
        let p = psnr(&img, &frames[0].rgb);
        assert!(p > 30.0, "{chroma:?}: PSNR {p:.2} dB");
        // Luma (what the eye and the flow stages use) survives to within rounding.
        let l = |im: &image::RgbImage| -> Vec<f32> {
            im.pixels()
                .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
                .collect()
        };
        let (la, lb) = (l(&img), l(&frames[0].rgb));
        let mean: f32 =
            la.iter().zip(&lb).map(|(a, b)| (a - b).abs()).sum::<f32>() / la.len() as f32;
        assert!(mean < 2.0, "{chroma:?}: mean luma error {mean}");
    }
}

#[test]
fn smooth_chroma_survives_420_exactly_enough() {
    // A smooth colour ramp has no detail above the chroma grid: 4:2:0 at the right siting
    // must reproduce it to within 3 codes everywhere (a half-pixel siting error would not).
    let img = image::RgbImage::from_fn(40, 30, |x, y| {
        image::Rgb([
            (60 + 3 * x) as u8,
            (40 + 4 * y) as u8,
            (200 - 2 * x - y) as u8,
        ])
    });
    for chroma in [
        Chroma::C420Jpeg,
        Chroma::C420Mpeg2,
        Chroma::C420PalDv,
        Chroma::C422,
    ] {
        let fmt = format(40, 30, chroma, Matrix::Bt709, Range::Full);
        let back = yuv_to_rgb(&rgb_to_yuv(&img, fmt));
        // Inside: interpolation of a linear ramp is exact up to rounding. The outermost
        // row / column extrapolates (clamped), which may cost a little more.
        let inner = |im: &image::RgbImage| image::imageops::crop_imm(im, 1, 1, 38, 28).to_image();
        let d = max_abs_diff(&inner(&img), &inner(&back));
        assert!(d <= 2, "{chroma:?}: max inner error {d}");
        let d = max_abs_diff(&img, &back);
        assert!(d <= 6, "{chroma:?}: max edge error {d}");
    }
}

#[test]
fn odd_sizes_with_420_are_handled() {
    let img = picture(33, 17);
    let fmt = format(33, 17, Chroma::C420Jpeg, Matrix::Bt601, Range::Limited);
    let planes = rgb_to_yuv(&img, fmt);
    assert_eq!(planes.cb().len(), 17 * 9);
    assert_eq!(planes.data.len(), 33 * 17 + 2 * 17 * 9);
    let (frames, err) = read_all(write_stream(fmt, &[planes]));
    assert!(err.is_none(), "{err:?}");
    assert_eq!(frames[0].size(), (33, 17));
    assert!(psnr(&img, &frames[0].rgb) > 28.0);
    // One pixel works too.
    let one = format(1, 1, Chroma::C420Jpeg, Matrix::Bt601, Range::Limited);
    let p = rgb_to_yuv(
        &image::RgbImage::from_pixel(1, 1, image::Rgb([200, 10, 90])),
        one,
    );
    let back = yuv_to_rgb(&p);
    assert!(
        max_abs_diff(
            &back,
            &image::RgbImage::from_pixel(1, 1, image::Rgb([200, 10, 90]))
        ) <= 2
    );
}

#[test]
fn matrices_and_ranges_decode_known_colours() {
    // Reference codes of pure red: BT.601 limited (81, 90, 240), BT.709 limited (63, 102, 240),
    // BT.601 full (76, 85, 255).
    for (matrix, range, ycbcr) in [
        (Matrix::Bt601, Range::Limited, [81u8, 90, 240]),
        (Matrix::Bt709, Range::Limited, [63, 102, 240]),
        (Matrix::Bt601, Range::Full, [76, 85, 255]),
    ] {
        let fmt = format(2, 2, Chroma::C420Jpeg, matrix, range);
        let mut data = vec![ycbcr[0]; 4];
        data.push(ycbcr[1]);
        data.push(ycbcr[2]);
        let rgb = yuv_to_rgb(&YuvPlanes { format: fmt, data });
        let p = rgb.get_pixel(0, 0);
        assert!(
            p[0] >= 252 && p[1] <= 3 && p[2] <= 3,
            "{matrix:?} {range:?}: {p:?}"
        );
    }
    // Mono: limited-range black and white.
    let fmt = format(2, 1, Chroma::Mono, Matrix::Bt601, Range::Limited);
    let rgb = yuv_to_rgb(&YuvPlanes {
        format: fmt,
        data: vec![16, 235],
    });
    assert_eq!(rgb.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(rgb.get_pixel(1, 0).0, [255, 255, 255]);
}

#[test]
fn header_tags_choose_range_and_matrix_and_options_override() {
    let mut bytes =
        b"YUV4MPEG2 W2 H2 F25:1 Ip A1:1 C420jpeg XCOLORRANGE=FULL XCOLORMATRIX=BT709\n".to_vec();
    bytes.extend_from_slice(b"FRAME\n");
    bytes.extend_from_slice(&[128; 6]);
    let src = open(bytes.clone()).unwrap();
    let f = src.info().yuv.unwrap();
    assert_eq!((f.range, f.matrix), (Range::Full, Matrix::Bt709));
    assert_eq!(src.info().rate, Rational::from_int(25));
    let opts = SourceOptions {
        matrix: Some(Matrix::Bt601),
        range: Some(Range::Limited),
        ..SourceOptions::default()
    };
    let src = Y4mSource::from_reader(Box::new(Cursor::new(bytes)), "t", &opts).unwrap();
    let f = src.info().yuv.unwrap();
    assert_eq!((f.range, f.matrix), (Range::Limited, Matrix::Bt601));
    // Defaults: C420jpeg, BT.601, limited.
    let src = open(b"YUV4MPEG2 W4 H4 F24000:1001\n".to_vec()).unwrap();
    let f = src.info().yuv.unwrap();
    assert_eq!(
        (f.chroma, f.matrix, f.range),
        (Chroma::C420Jpeg, Matrix::Bt601, Range::Limited)
    );
    assert_eq!(src.info().rate, Rational::new(24000, 1001).unwrap());
}

fn header_error(header: &str) -> String {
    match open(header.as_bytes().to_vec()) {
        Ok(_) => panic!("header {header:?} was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_signature_is_rejected() {
    let e = header_error("YUV4MPEG W4 H4 F25:1\n");
    assert!(e.contains("YUV4MPEG2") && e.contains("test.y4m"), "{e}");
    let e = header_error("\u{89}PNG\r\n");
    assert!(e.contains("not a y4m stream"), "{e}");
    let e = match open(Vec::new()) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("empty stream accepted"),
    };
    assert!(e.contains("empty"), "{e}");
}

#[test]
fn missing_or_unsupported_fields_are_rejected() {
    for (h, want) in [
        ("YUV4MPEG2 H4 F25:1\n", "W (width)"),
        ("YUV4MPEG2 W4 F25:1\n", "H (height)"),
        ("YUV4MPEG2 W4 H4\n", "F (frame rate)"),
        ("YUV4MPEG2 W4 H4 F0:1\n", "zero"),
        ("YUV4MPEG2 W4 H4 F25:0\n", "zero"),
        // 10-, 12- and 16-bit layouts are read (tests/users_depth.rs); 20 bits are not.
        (
            "YUV4MPEG2 W4 H4 F25:1 C420p20\n",
            "unsupported y4m sample depth",
        ),
        ("YUV4MPEG2 W4 H4 F25:1 C444alpha\n", "unsupported"),
        ("YUV4MPEG2 W4 H4 F25:1 It\n", "interlaced"),
        ("YUV4MPEG2 Wx H4 F25:1\n", "bad y4m header field `Wx`"),
        ("YUV4MPEG2 W4 H4 F25\n", "bad y4m header field"),
    ] {
        let e = header_error(h);
        assert!(e.contains(want), "{h:?}: {e}");
    }
}

#[test]
fn zero_and_over_limit_sizes_are_rejected_before_allocating() {
    for h in ["YUV4MPEG2 W0 H4 F25:1\n", "YUV4MPEG2 W4 H0 F25:1\n"] {
        assert!(header_error(h).contains("empty"), "{h}");
    }
    // A size bomb: rejected from the header alone (no 10^10-byte buffer is ever requested).
    let e = header_error("YUV4MPEG2 W100000 H100000 F25:1\nFRAME\n");
    assert!(e.contains("over the limit"), "{e}");
    let e = header_error("YUV4MPEG2 W16384 H16384 F25:1\n");
    assert!(e.contains("pixels"), "{e}");
    // Inside the limits but lying: 16384 x 8192 announced, 10 bytes present. The reader grows
    // its buffer with the data, so this is a quick truncation error, not a 200 MB allocation.
    let mut bytes = b"YUV4MPEG2 W16384 H8192 F25:1\nFRAME\n".to_vec();
    bytes.extend_from_slice(&[0; 10]);
    let (frames, err) = read_all(bytes);
    assert!(frames.is_empty());
    assert!(err.unwrap().to_string().contains("truncated"));
    // A header line without newline is cut at the limit.
    let mut bytes = b"YUV4MPEG2 W4 H4 F25:1 X".to_vec();
    bytes.extend(std::iter::repeat_n(b'a', 100_000));
    let e = match open(bytes) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("endless header accepted"),
    };
    assert!(e.contains("longer than 4096"), "{e}");
}

#[test]
fn truncated_last_frame_names_the_frame_and_keeps_earlier_frames() {
    let fmt = format(8, 6, Chroma::C420Jpeg, Matrix::Bt601, Range::Limited);
    let planes = rgb_to_yuv(&picture(8, 6), fmt);
    let mut bytes = write_stream(fmt, &[planes.clone(), planes.clone(), planes.clone()]);
    bytes.truncate(bytes.len() - 5);
    let (frames, err) = read_all(bytes);
    assert_eq!(frames.len(), 2, "the complete frames are delivered");
    let e = err.expect("the truncated frame is an error").to_string();
    assert!(e.contains("frame 2") && e.contains("truncated"), "{e}");
    // Truncated inside the FRAME marker line.
    let mut bytes = write_stream(fmt, &[planes]);
    bytes.extend_from_slice(b"FRA");
    let (frames, err) = read_all(bytes);
    assert_eq!(frames.len(), 1);
    assert!(err.unwrap().to_string().contains("frame 1"));
}

#[test]
fn garbage_instead_of_frame_marker_is_an_error() {
    let mut bytes = b"YUV4MPEG2 W2 H2 F25:1 C444\n".to_vec();
    bytes.extend_from_slice(b"FRAMEX\n");
    let (frames, err) = read_all(bytes);
    assert!(frames.is_empty());
    assert!(err.unwrap().to_string().contains("FRAME"));
}

#[test]
fn frame_parameters_after_marker_are_accepted() {
    let mut bytes = b"YUV4MPEG2 W2 H2 F25:1 C444\n".to_vec();
    bytes.extend_from_slice(b"FRAME Ixyz\n");
    bytes.extend_from_slice(&[100; 12]);
    let (frames, err) = read_all(bytes);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(frames.len(), 1);
}

/// Chroma sample `i` of a half-resolution axis sits at luma position `2 i + s`. Build a Cb
/// plane that is linear in that position and check the decoded blue channel (Y and Cr fixed)
/// is the same linear function of the luma position: a siting error of half a pixel would be
/// off by 7 codes.
#[test]
fn chroma_is_upsampled_at_its_siting() {
    let (w, h) = (24usize, 16usize);
    // (layout, horizontal s, vertical s of Cb)
    for (chroma, sx, sy) in [
        (Chroma::C422, Some(0.0), None),
        (Chroma::C420Jpeg, Some(0.5), Some(0.5)),
        (Chroma::C420Mpeg2, Some(0.0), Some(0.5)),
        (Chroma::C420PalDv, Some(0.0), Some(1.0)),
    ] {
        for axis in 0..2 {
            let s = if axis == 0 { sx } else { sy };
            let Some(s) = s else { continue };
            let fmt = format(w, h, chroma, Matrix::Bt601, Range::Full);
            let (cw, ch) = chroma.chroma_size(w, h);
            let mut data = vec![128u8; w * h];
            for cy in 0..ch {
                for cx in 0..cw {
                    let i = if axis == 0 { cx } else { cy };
                    let pos = 2.0 * i as f64 + s;
                    data.push((100.0 + 4.0 * pos).round() as u8);
                }
            }
            data.extend(std::iter::repeat_n(128u8, cw * ch));
            let rgb = yuv_to_rgb(&YuvPlanes { format: fmt, data });
            let n = if axis == 0 { w } else { h };
            for p in 2..n - 2 {
                let (x, y) = if axis == 0 { (p, h / 2) } else { (w / 2, p) };
                let want = 128.0 + 1.772 * (100.0 + 4.0 * p as f64 - 128.0);
                let got = rgb.get_pixel(x as u32, y as u32)[2] as f64;
                assert!(
                    (got - want).abs() <= 1.5,
                    "{chroma:?} axis {axis} at {p}: blue {got}, want {want:.1}"
                );
            }
        }
    }
}
