//! `brushflow analyze IMAGE --output DIR`: the stroke fields of one image, written for
//! inspection.
//!
//! Takes an image file, gives in DIR: `edges.png` (E), `direction.png` (D, HSV-coded: hue = the
//! orientation theta mod pi over the full colour circle, value = coherence), `coherence.png`,
//! `thickness.png` (T over its largest value), `alpha.png`, `density.png`, `entropy.png`
//! (H / H_max), `contours.svg` (the Bezier set C as SVG cubic paths over the image size) and
//! `summary.json` (sizes, contour / segment counts, fit errors, Canny thresholds, per-step
//! timings). Every file is written under a temporary name and renamed when complete; the input
//! is never touched.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{analyze_with_report, AnalysisReport, StrokeFields, StrokeOptions};
use crate::{Error, Result};

/// Options preset of `brushflow analyze`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AnalyzePreset {
    /// [`StrokeOptions::default`].
    #[default]
    Default,
    /// [`StrokeOptions::fine`].
    Fine,
    /// [`StrokeOptions::coarse`].
    Coarse,
}

/// What `brushflow analyze` does: the image, the output folder and the stroke options.
#[derive(Clone, Debug)]
pub struct AnalyzeOptions {
    /// Input image (PNG, JPEG, BMP, TIFF or WebP).
    pub image: PathBuf,
    /// Output folder (created when missing; existing files of the same names are replaced).
    pub output: PathBuf,
    /// Parameter preset.
    pub preset: AnalyzePreset,
    /// Gaussian sigma of eq. 1 (pixels), overrides the preset.
    pub sigma: Option<f32>,
    /// k of T_high = mu + k sigma, overrides the preset.
    pub k: Option<f32>,
    /// Bezier fit tolerance (pixels), overrides the preset.
    pub bezier_tol: Option<f32>,
    /// Variance / entropy window side (odd, pixels), overrides the preset.
    pub window: Option<usize>,
}

impl AnalyzeOptions {
    /// The stroke options these settings select (not yet validated).
    pub fn options(&self) -> StrokeOptions {
        let mut o = match self.preset {
            AnalyzePreset::Default => StrokeOptions::default(),
            AnalyzePreset::Fine => StrokeOptions::fine(),
            AnalyzePreset::Coarse => StrokeOptions::coarse(),
        };
        if let Some(v) = self.sigma {
            o.gaussian_sigma = v;
        }
        if let Some(v) = self.k {
            o.canny_k = v;
        }
        if let Some(v) = self.bezier_tol {
            o.bezier_tolerance = v;
        }
        if let Some(v) = self.window {
            o.window = v;
        }
        o
    }
}

/// Runs `brushflow analyze`: reads the image, analyses it and writes the files listed in the
/// module docs into `args.output`.
pub fn run_analyze(args: &AnalyzeOptions) -> Result<()> {
    let opts = args.options();
    opts.validate()?;
    let img = read_rgb(&args.image)?;
    let (fields, report) = analyze_with_report(&img, &opts)?;
    std::fs::create_dir_all(&args.output).map_err(|e| Error::Io {
        path: args.output.clone(),
        source: e,
    })?;
    write_outputs(&args.output, &args.image, &fields, &report, &opts)
}

/// Reads an image file as an RGB working image; the error names the file.
fn read_rgb(path: &Path) -> Result<crate::frame::RgbF32> {
    let dynimg = crate::io::images::decode_image(path, &crate::io::Limits::default())?;
    Ok(crate::frame::rgb8_to_f32(&dynimg.to_rgb8()))
}

/// Writes every output file of one analysis into `dir`.
pub fn write_outputs(
    dir: &Path,
    source: &Path,
    f: &StrokeFields,
    report: &AnalysisReport,
    opts: &StrokeOptions,
) -> Result<()> {
    let (w, h) = (f.width, f.height);
    let gray = |name: &str, vals: &mut dyn Iterator<Item = f32>| -> Result<()> {
        let data: Vec<u8> = vals.map(crate::frame::quantize).collect();
        let img = image::GrayImage::from_raw(w as u32, h as u32, data).expect("size matches");
        save_png(&dir.join(name), image::DynamicImage::ImageLuma8(img))
    };
    gray("edges.png", &mut f.edges.iter().map(|&e| e as f32))?;
    gray("coherence.png", &mut f.coherence.iter().copied())?;
    let tmax = f
        .thickness
        .iter()
        .copied()
        .filter(|t| t.is_finite())
        .fold(0.0f32, f32::max)
        .max(1e-6);
    gray("thickness.png", &mut f.thickness.iter().map(|&t| t / tmax))?;
    gray("alpha.png", &mut f.alpha.iter().copied())?;
    gray("density.png", &mut f.density.iter().copied())?;
    let hmax = (opts.entropy_bins as f32).log2();
    gray("entropy.png", &mut f.entropy.iter().map(|&e| e / hmax))?;
    let mut rgb = Vec::with_capacity(w * h * 3);
    for (&d, &c) in f.direction.iter().zip(f.coherence.iter()) {
        let hue = ((d / std::f32::consts::PI + 0.5) * 6.0).rem_euclid(6.0);
        rgb.extend(hsv_to_rgb8(hue, 1.0, c.clamp(0.0, 1.0)));
    }
    let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).expect("size matches");
    save_png(
        &dir.join("direction.png"),
        image::DynamicImage::ImageRgb8(img),
    )?;
    write_atomic(&dir.join("contours.svg"), contours_svg(f).as_bytes())?;
    write_atomic(
        &dir.join("summary.json"),
        summary_json(source, f, report, opts).as_bytes(),
    )?;
    Ok(())
}

/// HSV (hue in [0, 6), s, v in [0, 1]) to 8-bit RGB.
fn hsv_to_rgb8(hue: f32, s: f32, v: f32) -> [u8; 3] {
    let c = v * s;
    let x = c * (1.0 - ((hue % 2.0) - 1.0).abs());
    let (r, g, b) = match hue as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [
        crate::frame::quantize(r + m),
        crate::frame::quantize(g + m),
        crate::frame::quantize(b + m),
    ]
}

/// The Bezier contour set as an SVG document of the image size. Path coordinates are pixel
/// centres (x = column, y = row); the group's `translate(0.5 0.5)` puts them over the pixel
/// centres of SVG's corner-based grid.
pub fn contours_svg(f: &StrokeFields) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{0}\" height=\"{1}\" viewBox=\"0 0 {0} {1}\">",
        f.width, f.height
    );
    let _ = writeln!(s, "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>");
    let _ = writeln!(
        s,
        "<g transform=\"translate(0.5 0.5)\" fill=\"none\" stroke=\"black\" stroke-width=\"0.7\">"
    );
    for c in &f.contours {
        let Some(first) = c.segments.first() else {
            continue;
        };
        s.push_str("<path d=\"");
        let _ = write!(s, "M{:.2} {:.2}", first.p[0][0], first.p[0][1]);
        for seg in &c.segments {
            let p = &seg.p;
            let _ = write!(
                s,
                " C{:.2} {:.2} {:.2} {:.2} {:.2} {:.2}",
                p[1][0], p[1][1], p[2][0], p[2][1], p[3][0], p[3][1]
            );
        }
        if c.closed {
            s.push_str(" Z");
        }
        s.push_str("\"/>\n");
    }
    s.push_str("</g>\n</svg>\n");
    s
}

/// A JSON number, `null` when not finite.
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6}")
    } else {
        "null".to_string()
    }
}

/// A JSON string literal.
fn jstr(v: &str) -> String {
    let mut s = String::with_capacity(v.len() + 2);
    s.push('"');
    for ch in v.chars() {
        match ch {
            '"' => s.push_str("\\\""),
            '\\' => s.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(s, "\\u{:04x}", c as u32);
            }
            c => s.push(c),
        }
    }
    s.push('"');
    s
}

/// The summary JSON of one analysis.
pub fn summary_json(
    source: &Path,
    f: &StrokeFields,
    r: &AnalysisReport,
    o: &StrokeOptions,
) -> String {
    let th = r.thresholds.unwrap_or(super::CannyThresholds {
        mean: 0.0,
        std: 0.0,
        high: 0.0,
        low: 0.0,
    });
    let edge_pixels = f.edges.iter().filter(|&&e| e != 0).count();
    let timings: Vec<String> = r
        .timings
        .iter()
        .map(|t| format!("    {}: {}", jstr(t.step), num(t.ms)))
        .collect();
    let mut s = String::new();
    let _ = writeln!(s, "{{");
    let _ = writeln!(s, "  \"image\": {},", jstr(&source.display().to_string()));
    let _ = writeln!(s, "  \"width\": {},", f.width);
    let _ = writeln!(s, "  \"height\": {},", f.height);
    let _ = writeln!(s, "  \"edge_pixels\": {edge_pixels},");
    let _ = writeln!(s, "  \"contour_count\": {},", r.contour_count);
    let _ = writeln!(s, "  \"segment_count\": {},", r.segment_count);
    let _ = writeln!(s, "  \"fitted_points\": {},", r.fitted_points);
    let _ = writeln!(s, "  \"mean_fit_error_px\": {},", num(r.mean_fit_error));
    let _ = writeln!(
        s,
        "  \"max_fit_error_px\": {},",
        num(r.max_fit_error as f64)
    );
    let _ = writeln!(
        s,
        "  \"canny\": {{\"grad_mean\": {}, \"grad_std\": {}, \"t_high\": {}, \"t_low\": {}}},",
        num(th.mean as f64),
        num(th.std as f64),
        num(th.high as f64),
        num(th.low as f64)
    );
    let _ = writeln!(
        s,
        "  \"options\": {{\"gaussian_sigma\": {}, \"canny_k\": {}, \"low_ratio\": {}, \"min_high_threshold\": {}, \"min_chain_points\": {}, \"bezier_tolerance\": {}, \"tensor_sigma\": {}, \"window\": {}, \"kappa1\": {}, \"tau1\": {}, \"entropy_bins\": {}}},",
        num(o.gaussian_sigma as f64),
        num(o.canny_k as f64),
        num(o.low_ratio as f64),
        num(o.min_high_threshold as f64),
        o.min_chain_points,
        num(o.bezier_tolerance as f64),
        num(o.tensor_sigma as f64),
        o.window,
        num(o.kappa1 as f64),
        num(o.tau1 as f64),
        o.entropy_bins
    );
    let _ = writeln!(s, "  \"timings_ms\": {{\n{}\n  }},", timings.join(",\n"));
    let _ = writeln!(s, "  \"total_ms\": {}", num(r.total_ms));
    let _ = writeln!(s, "}}");
    s
}

/// Temporary sibling name of an output file.
fn tmp_name(path: &Path) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(".tmp");
    path.with_file_name(name)
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    }
}

/// Writes bytes to a temporary name, then renames it over `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = tmp_name(path);
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// Encodes a PNG in memory, then writes it atomically.
fn save_png(path: &Path, img: image::DynamicImage) -> Result<()> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| Error::Image {
            path: path.into(),
            source: e,
        })?;
    write_atomic(path, &buf.into_inner())
}
