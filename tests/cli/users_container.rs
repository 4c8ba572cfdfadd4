//! High bit depth and colour through containers (the ffmpeg child): a 10-bit mkv made by
//! ffmpeg from a smooth moving gradient is read at 16 bits (not 8), keeps far more than 256
//! levels through interpolation into 16-bit PNG and into a 10-bit mkv; an 8-bit source stays
//! 8-bit; a BT.709-tagged (and a full-range) clip is converted with its own matrix and range
//! on the way in and on the way out (the output's YUV codes are the input's, not BT.601's), its
//! tags survive into the container output (ffprobe) and into a y4m output's header.

use std::collections::BTreeSet;
use std::path::Path;

use crate::support::cli::*;
use crate::support::have_ffmpeg;

/// 16-bit PNGs of a smooth horizontal gradient (0.2 .. 0.8 across 1024 px: about 525 10-bit
/// levels) moving right by 1.5 px per frame.
fn gradient_pngs(dir: &Path, n: u32) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..n {
        image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(1024, 16, |x, _| {
            let v = 0.2 + 0.6 * ((x as f32 - 1.5 * k as f32).rem_euclid(1024.0) / 1024.0);
            let c = (v * 65535.0) as u16;
            image::Rgb([c, c, c])
        })
        .save(dir.join(format!("{:04}.png", k + 1)))
        .unwrap();
    }
}

fn levels16(img: &image::ImageBuffer<image::Rgb<u16>, Vec<u16>>) -> usize {
    img.pixels().map(|p| p[1]).collect::<BTreeSet<u16>>().len()
}

fn probe(path: &Path, entries: &str) -> String {
    ffprobe(&[
        "-select_streams",
        "v:0",
        "-show_entries",
        entries,
        "-of",
        "default=noprint_wrappers=1",
        path.to_str().unwrap(),
    ])
}

#[test]
fn a_ten_bit_mkv_keeps_more_than_256_levels() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("container_depth");
    let src = dir.join("src");
    gradient_pngs(&src, 3);
    let mkv = dir.join("in10.mkv");
    ffmpeg(&[
        "-framerate",
        "25",
        "-i",
        src.join("%04d.png").to_str().unwrap(),
        "-c:v",
        "libx264",
        "-qp",
        "0",
        "-pix_fmt",
        "yuv420p10le",
        mkv.to_str().unwrap(),
    ]);
    assert!(probe(&mkv, "stream=pix_fmt").contains("yuv420p10le"));
    // Into 16-bit PNG: source frames and in-betweens keep the 10-bit levels.
    let out = dir.join("out");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &[],
    );
    let outs = pngs(&out);
    assert_eq!(outs.len(), 5);
    for (k, p) in outs.iter().enumerate() {
        let img = image::open(p).unwrap();
        assert_eq!(img.color(), image::ColorType::Rgb16, "output {k}");
        let n = levels16(&img.to_rgb16());
        println!("output {k}: {n} levels");
        assert!(n > 256, "output {k}: only {n} levels");
    }
    // Into a 10-bit mkv (the default for a 10-bit source), read back at 16 bits.
    let out_mkv = dir.join("out10.mkv");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            out_mkv.to_str().unwrap(),
        ],
        &[],
    );
    assert!(
        probe(&out_mkv, "stream=pix_fmt").contains("yuv420p10le"),
        "{}",
        probe(&out_mkv, "stream=pix_fmt")
    );
    let back = dir.join("back");
    std::fs::create_dir_all(&back).unwrap();
    ffmpeg(&[
        "-i",
        out_mkv.to_str().unwrap(),
        "-pix_fmt",
        "rgb48be",
        back.join("%04d.png").to_str().unwrap(),
    ]);
    let backs = pngs(&back);
    assert_eq!(backs.len(), 5);
    let mid = image::open(&backs[1]).unwrap().to_rgb16();
    let n = levels16(&mid);
    assert!(n > 256, "in-between in the 10-bit mkv: only {n} levels");
    // --depth 8 asks for 8 bits.
    let out8 = dir.join("out8.mkv");
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            out8.to_str().unwrap(),
            "--depth",
            "8",
        ],
        &[],
    );
    assert!(probe(&out8, "stream=pix_fmt").contains("pix_fmt=yuv420p\n"));
}

#[test]
fn an_eight_bit_source_stays_eight_bit() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("container_8bit");
    let src = dir.join("src");
    gradient_pngs(&src, 3);
    let mkv = dir.join("in8.mkv");
    ffmpeg(&[
        "-framerate",
        "25",
        "-i",
        src.join("%04d.png").to_str().unwrap(),
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        mkv.to_str().unwrap(),
    ]);
    let (png, out) = (dir.join("png"), dir.join("out.mkv"));
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(
        image::open(&pngs(&png)[1]).unwrap().color(),
        image::ColorType::Rgb8
    );
    brushflow(
        &[
            "interp",
            "-q",
            "-i",
            mkv.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &[],
    );
    assert!(probe(&out, "stream=pix_fmt").contains("pix_fmt=yuv420p\n"));
}

/// A flat colour clip converted to YUV with `matrix` / `range` and tagged so (full range as
/// `yuvj444p`, the form in which ffmpeg 5 carries it); returns the first frame's (Y, Cb, Cr)
/// codes.
fn flat_clip(path: &Path, matrix: &str, range: &str) -> [u8; 3] {
    let pix = if range == "pc" { "yuvj444p" } else { "yuv444p" };
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "color=c=0xC83C28:s=64x48:r=25:d=0.2",
        "-vf",
        &format!("scale=out_color_matrix={matrix}:out_range={range},format={pix}"),
        "-c:v",
        "libx264",
        "-qp",
        "0",
        "-pix_fmt",
        pix,
        "-colorspace",
        matrix,
        "-color_primaries",
        matrix,
        "-color_trc",
        matrix,
        "-color_range",
        range,
        path.to_str().unwrap(),
    ]);
    yuv_codes(path, range == "pc")
}

/// The (Y, Cb, Cr) codes at the centre of the first frame, as stored (read as 4:4:4 of the
/// same range: no range conversion).
fn yuv_codes(path: &Path, full: bool) -> [u8; 3] {
    let pix = if full { "yuvj444p" } else { "yuv444p" };
    let o = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i", path.to_str().unwrap()])
        .args(["-frames:v", "1", "-f", "rawvideo", "-pix_fmt", pix, "-"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let (w, h) = (64, 48);
    let c = (h / 2) * w + w / 2;
    [o.stdout[c], o.stdout[w * h + c], o.stdout[2 * w * h + c]]
}

#[test]
fn colour_matrix_and_range_are_used_and_written() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("container_colour");
    for (matrix, range) in [("bt709", "tv"), ("bt709", "pc"), ("smpte170m", "tv")] {
        let clip = dir.join(format!("in_{matrix}_{range}.mkv"));
        let want = flat_clip(&clip, matrix, range);
        let out = dir.join(format!("out_{matrix}_{range}.mkv"));
        brushflow(
            &[
                "interp",
                "-q",
                "-i",
                clip.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
            ],
            &[],
        );
        let tags = probe(
            &out,
            "stream=color_space,color_primaries,color_transfer,color_range",
        );
        for want_tag in [
            format!("color_space={matrix}"),
            format!("color_primaries={matrix}"),
            format!("color_transfer={matrix}"),
            format!("color_range={range}"),
        ] {
            assert!(tags.contains(&want_tag), "{want_tag} missing in {tags}");
        }
        // Decoded with the source's matrix and range and encoded again with them: the codes
        // come back (within rounding and the 4:2:0 output's chroma of a flat frame).
        let got = yuv_codes(&out, range == "pc");
        println!("{matrix}/{range}: in {want:?}, out {got:?}");
        for c in 0..3 {
            assert!(
                (got[c] as i32 - want[c] as i32).abs() <= 2,
                "{matrix}/{range}: YUV codes {got:?}, expected {want:?}"
            );
        }
        // A y4m output says the matrix and range in its header and uses them.
        let y4m = dir.join(format!("out_{matrix}_{range}.y4m"));
        brushflow(
            &[
                "interp",
                "-q",
                "-i",
                clip.to_str().unwrap(),
                "-o",
                y4m.to_str().unwrap(),
            ],
            &[],
        );
        let bytes = std::fs::read(&y4m).unwrap();
        let nl = bytes.iter().position(|&b| b == b'\n').unwrap();
        let header = String::from_utf8_lossy(&bytes[..nl]).into_owned();
        let want_range = if range == "pc" {
            "XCOLORRANGE=FULL"
        } else {
            "XCOLORRANGE=LIMITED"
        };
        assert!(header.contains(want_range), "{header}");
        assert_eq!(
            header.contains("XCOLORMATRIX=BT709"),
            matrix == "bt709",
            "{header}"
        );
        // First frame payload (after "FRAME\n"): 4:4:4 planes.
        let p = nl + 1 + "FRAME\n".len();
        let (w, h) = (64, 48);
        let c = (h / 2) * w + w / 2;
        let y = [bytes[p + c], bytes[p + w * h + c], bytes[p + 2 * w * h + c]];
        for k in 0..3 {
            assert!(
                (y[k] as i32 - want[k] as i32).abs() <= 2,
                "{matrix}/{range} y4m: codes {y:?}, expected {want:?}"
            );
        }
    }
}
