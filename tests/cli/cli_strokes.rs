//! `interp --strokes DIR`: each in-between's interpolated strokes as SVG, one `path` per stroke
//! with its attributes; the number of matched strokes equals what the library API gives for the
//! same pair; source frames get no file.

use crate::support::cli::{brushflow, scratch};

use std::path::Path;

use brushflow::frame::rgb8_to_f32;
use brushflow::interp::MethodSpec;
use brushflow::methods::interpolate_pair_with_strokes;
use brushflow::synth::StrokeTargetOptions;

const W: u32 = 160;
const H: u32 = 120;

/// Dark strokes on a light ground: a diagonal bar, a ring and a wave, shifted by (dx, dy).
fn frame(dx: f32, dy: f32) -> image::RgbImage {
    image::RgbImage::from_fn(W, H, |x, y| {
        let (px, py) = (x as f32 - dx, y as f32 - dy);
        let bar = ((px - 30.0) * 0.3 - (py - 20.0)).abs() / 1.044 - 2.0;
        let bar = if (25.0..=90.0).contains(&px) {
            bar
        } else {
            9.0
        };
        let ring = (((px - 110.0).powi(2) + (py - 45.0).powi(2)).sqrt() - 18.0).abs() - 2.5;
        let wave = if (20.0..=140.0).contains(&px) {
            (py - 90.0 - 8.0 * (px * 0.08).sin()).abs() - 2.0
        } else {
            9.0
        };
        let d = bar.min(ring).min(wave);
        let cov = (0.5 - d).clamp(0.0, 1.0);
        let v = (230.0 - 190.0 * cov) as u8;
        image::Rgb([v, v, (v as f32 * 0.9) as u8])
    })
}

struct SvgPath {
    class: String,
    segments: usize,
    width: f32,
    direction: f32,
    from0: String,
    from1: String,
}

fn attr(tag: &str, name: &str) -> String {
    let key = format!(" {name}=\"");
    let at = tag
        .find(&key)
        .unwrap_or_else(|| panic!("no {name} in {tag}"));
    let rest = &tag[at + key.len()..];
    rest[..rest.find('"').expect("closing quote")].to_string()
}

fn parse_svg(path: &Path) -> Vec<SvgPath> {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        text.starts_with("<svg ") && text.trim_end().ends_with("</svg>"),
        "{}",
        path.display()
    );
    text.split("<path ")
        .skip(1)
        .map(|p| {
            let tag = format!(" {}", &p[..p.find("/>").expect("self-closing path")]);
            let d = attr(&tag, "d");
            assert!(d.starts_with("M "), "path data {d}");
            let segments = d.matches(" C ").count();
            // M x y, then 6 numbers per C.
            let numbers = d
                .split_whitespace()
                .filter(|s| s.parse::<f32>().is_ok())
                .count();
            assert_eq!(numbers, 2 + 6 * segments, "path data {d}");
            SvgPath {
                class: attr(&tag, "class"),
                segments,
                width: attr(&tag, "stroke-width").parse().unwrap(),
                direction: attr(&tag, "data-direction").parse().unwrap(),
                from0: attr(&tag, "data-from0"),
                from1: attr(&tag, "data-from1"),
            }
        })
        .collect()
}

fn check_paths(paths: &[SvgPath]) {
    assert!(!paths.is_empty());
    for p in paths {
        assert!(p.segments >= 1);
        assert!(p.width > 0.0 && p.width < 100.0, "stroke-width {}", p.width);
        assert!(p.direction.abs() <= std::f32::consts::FRAC_PI_2 + 1e-4);
        let matched = p.from0 != "none" && p.from1 != "none";
        assert_eq!(p.class == "matched", matched, "{} {}", p.from0, p.from1);
        if matched {
            p.from0.parse::<usize>().unwrap();
            p.from1.parse::<usize>().unwrap();
        }
    }
}

fn api_matched(a: &image::RgbImage, b: &image::RgbImage, t: f64) -> (usize, usize) {
    // The CLI's default method; its flows (and so the strokes) do not depend on the backend.
    let spec = MethodSpec {
        backend: brushflow::gpu::Backend::Cpu,
        ..MethodSpec::default()
    };
    let (_, rec) = interpolate_pair_with_strokes(
        spec.build().unwrap(),
        spec.quality,
        &rgb8_to_f32(a),
        &rgb8_to_f32(b),
        t,
        &StrokeTargetOptions::default(),
    )
    .unwrap();
    let matched = rec
        .strokes
        .iter()
        .filter(|s| s.from0.is_some() && s.from1.is_some())
        .count();
    (matched, rec.strokes.len())
}

#[test]
fn pair_strokes_svg_has_one_path_per_matched_stroke() {
    let dir = scratch("strokes_pair");
    let (a, b) = (frame(0.0, 0.0), frame(6.0, 3.0));
    a.save(dir.join("a.png")).unwrap();
    b.save(dir.join("b.png")).unwrap();
    let svgs = dir.join("svg");
    brushflow(
        &[
            "interp",
            "--pair",
            dir.join("a.png").to_str().unwrap(),
            dir.join("b.png").to_str().unwrap(),
            "--t",
            "0.5",
            "-o",
            dir.join("mid.png").to_str().unwrap(),
            "--strokes",
            svgs.to_str().unwrap(),
            "-q",
        ],
        &[],
    );
    let paths = parse_svg(&svgs.join("mid.svg"));
    check_paths(&paths);
    let matched = paths.iter().filter(|p| p.class == "matched").count();
    let (api, total) = api_matched(&a, &b, 0.5);
    assert!(
        api >= 3,
        "only {api} matched strokes for three drawn strokes"
    );
    assert_eq!(
        matched, api,
        "SVG matched paths vs the API's matched strokes"
    );
    assert_eq!(paths.len(), total);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sequence_strokes_svg_per_in_between() {
    let dir = scratch("strokes_seq");
    let input = dir.join("in");
    std::fs::create_dir_all(&input).unwrap();
    let frames = [frame(0.0, 0.0), frame(5.0, 2.0), frame(10.0, 4.0)];
    for (k, f) in frames.iter().enumerate() {
        f.save(input.join(format!("f{k}.png"))).unwrap();
    }
    let svgs = dir.join("svg");
    brushflow(
        &[
            "interp",
            "-i",
            input.to_str().unwrap(),
            "-o",
            dir.join("out").to_str().unwrap(),
            "--factor",
            "2",
            "--dedup",
            "off",
            "--strokes",
            svgs.to_str().unwrap(),
            "-q",
        ],
        &[],
    );
    // Outputs 000001..000005.png; the in-betweens are 2 and 4.
    let mut names: Vec<String> = std::fs::read_dir(&svgs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["000002.svg", "000004.svg"]);
    for (name, pair) in [("000002.svg", 0usize), ("000004.svg", 1)] {
        let paths = parse_svg(&svgs.join(name));
        check_paths(&paths);
        let matched = paths.iter().filter(|p| p.class == "matched").count();
        let (api, _) = api_matched(&frames[pair], &frames[pair + 1], 0.5);
        assert_eq!(matched, api, "{name}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
