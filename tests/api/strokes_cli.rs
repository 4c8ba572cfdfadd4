//! `brushflow analyze` as a library call: every output file is written, the SVG parses, and its
//! paths lie on the edge map (sampled points within 1.5 px of an edge pixel) on dev images.

use std::path::{Path, PathBuf};

use brushflow::strokes::tool::{run_analyze, AnalyzeOptions, AnalyzePreset};
use brushflow::strokes::CubicBezier;

fn out_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("strokes_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn args(image: &Path, output: &Path) -> AnalyzeOptions {
    AnalyzeOptions {
        image: image.to_path_buf(),
        output: output.to_path_buf(),
        preset: AnalyzePreset::Default,
        sigma: None,
        k: None,
        bezier_tol: None,
        window: None,
    }
}

/// Parses the `d` attributes of an SVG written by `contours_svg` (M, C and Z commands only) into
/// cubic segments. Panics on anything else, so a malformed file fails the test.
fn parse_svg_paths(svg: &str) -> Vec<Vec<CubicBezier>> {
    assert!(svg.starts_with("<svg "), "not an SVG document");
    assert!(svg.trim_end().ends_with("</svg>"), "SVG not closed");
    let mut paths = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find(" d=\"") {
        let body = &rest[i + 4..];
        let end = body.find('"').expect("unterminated d attribute");
        let d = &body[..end];
        rest = &body[end..];
        let mut tokens = Vec::new();
        let mut cur = String::new();
        for ch in d.chars() {
            if ch == 'M' || ch == 'C' || ch == 'Z' {
                if !cur.trim().is_empty() {
                    tokens.push(cur.clone());
                }
                cur.clear();
                tokens.push(ch.to_string());
            } else if ch == ' ' || ch == ',' {
                if !cur.is_empty() {
                    tokens.push(cur.clone());
                }
                cur.clear();
            } else {
                cur.push(ch);
            }
        }
        if !cur.is_empty() {
            tokens.push(cur);
        }
        let mut it = tokens.into_iter().peekable();
        let num = |it: &mut std::iter::Peekable<std::vec::IntoIter<String>>| -> f32 {
            let t = it.next().expect("missing number");
            t.parse::<f32>()
                .unwrap_or_else(|_| panic!("bad number {t:?}"))
        };
        assert_eq!(it.next().as_deref(), Some("M"), "path must start with M");
        let mut pen = [num(&mut it), num(&mut it)];
        let mut segs = Vec::new();
        while let Some(cmd) = it.next() {
            match cmd.as_str() {
                "C" => {
                    let p1 = [num(&mut it), num(&mut it)];
                    let p2 = [num(&mut it), num(&mut it)];
                    let p3 = [num(&mut it), num(&mut it)];
                    segs.push(CubicBezier {
                        p: [pen, p1, p2, p3],
                    });
                    pen = p3;
                }
                "Z" => assert!(it.peek().is_none(), "Z must end the path"),
                other => panic!("unexpected path token {other:?}"),
            }
        }
        assert!(!segs.is_empty(), "path without segments");
        paths.push(segs);
    }
    paths
}

#[test]
fn analyze_cli_writes_all_outputs_and_svg_lies_on_edges() {
    let dev = require_dev!();
    let names = [
        "paint_scream_pan",
        "anim2d_synfig_eye_f0073",
        "stylized_fox_udnie_f0001",
        "anim_sintel_alley1_final_f0001",
    ];
    for name in names {
        let image = dev.join("triplets").join(name).join("frame1.png");
        let out = out_dir(name);
        run_analyze(&args(&image, &out)).unwrap();
        for f in [
            "edges.png",
            "direction.png",
            "coherence.png",
            "thickness.png",
            "alpha.png",
            "density.png",
            "entropy.png",
            "contours.svg",
            "summary.json",
        ] {
            assert!(out.join(f).is_file(), "{name}: {f} missing");
        }
        let edges = image::open(out.join("edges.png")).unwrap().to_luma8();
        let (w, h) = edges.dimensions();
        let src = image::open(&image).unwrap();
        assert_eq!((w, h), (src.width(), src.height()));
        let svg = std::fs::read_to_string(out.join("contours.svg")).unwrap();
        assert!(svg.contains(&format!("viewBox=\"0 0 {w} {h}\"")));
        let paths = parse_svg_paths(&svg);
        assert!(paths.len() > 20, "{name}: only {} paths", paths.len());
        let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
        assert!(summary.contains(&format!("\"contour_count\": {}", paths.len())));
        // Distance of sampled path points to the nearest edge pixel.
        let mut worst = 0.0f32;
        let mut samples = 0usize;
        for segs in &paths {
            for s in segs {
                for k in 0..=8 {
                    let p = s.eval(k as f32 / 8.0);
                    let mut best = f32::INFINITY;
                    let (cx, cy) = (p[0].round() as i64, p[1].round() as i64);
                    for y in (cy - 3).max(0)..=(cy + 3).min(h as i64 - 1) {
                        for x in (cx - 3).max(0)..=(cx + 3).min(w as i64 - 1) {
                            if edges.get_pixel(x as u32, y as u32)[0] > 0 {
                                let d =
                                    ((x as f32 - p[0]).powi(2) + (y as f32 - p[1]).powi(2)).sqrt();
                                best = best.min(d);
                            }
                        }
                    }
                    worst = worst.max(best);
                    samples += 1;
                }
            }
        }
        eprintln!(
            "{name}: {} paths, {samples} samples, worst distance {worst:.3} px",
            paths.len()
        );
        assert!(
            worst <= 1.5,
            "{name}: a path point is {worst} px from the nearest edge pixel"
        );
    }
}

#[test]
fn analyze_cli_reports_missing_and_corrupt_inputs() {
    let out = out_dir("bad");
    let missing = PathBuf::from("/nonexistent/brushflow/none.png");
    let err = run_analyze(&args(&missing, &out)).unwrap_err().to_string();
    assert!(err.contains("none.png"), "{err}");
    let corrupt = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("strokes_cli_corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
    let err = run_analyze(&args(&corrupt, &out)).unwrap_err().to_string();
    assert!(err.contains("strokes_cli_corrupt.png"), "{err}");
    let mut bad = args(&corrupt, &out);
    bad.window = Some(4);
    let err = run_analyze(&bad).unwrap_err().to_string();
    assert!(err.contains("window"), "{err}");
    assert!(!out.exists(), "no output folder for failed runs");
}
