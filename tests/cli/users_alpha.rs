//! Alpha: an RGBA sequence made from a dev painting (a textured sprite with soft alpha edges
//! moving over transparency) comes out as RGBA; source frames pass bit-exact; the in-betweens'
//! alpha matches the true alpha at t (the sprite rendered at its in-between position); the
//! colour of partly transparent edge pixels is not darkened (premultiplied interpolation: the
//! luma of soft edge pixels stays within 3% of the truth, where interpolating the straight
//! colour without its alpha loses about 5%);
//! `--dedup` and `--start/--frames` segments stay exact with RGBA; 16-bit RGBA stays 16-bit;
//! `--backend gpu` falls back to the CPU path with one line.

use std::path::Path;

use crate::support::cli::*;

const W: u32 = 128;
const H: u32 = 72;
/// Sprite radius (opaque core) and soft edge width, px.
const R: f32 = 14.0;
const SOFT: f32 = 2.0;
/// Horizontal motion per source frame, px: the in-betweens of `--factor 2` sit at half-pixel
/// offsets, where the warp kernel mixes edge pixels with their transparent neighbours.
const STEP: f32 = 5.0;

/// The sprite's texture: a 48x48 patch of a dev painting.
fn texture(dev: &Path) -> image::RgbImage {
    let img = image::open(dev.join("sources/paintings/the_scream.jpg"))
        .unwrap()
        .to_rgb8();
    let small = image::imageops::resize(&img, 240, 300, image::imageops::FilterType::Triangle);
    image::imageops::crop_imm(&small, 90, 120, 48, 48).to_image()
}

/// The sprite with its centre at (`cx`, 36) over transparency: straight colour (0 where the
/// alpha is 0; the texture sampled bilinearly, so it moves with the sprite by fractions of a
/// pixel too) and a soft disc alpha (an analytic profile: its true value at any position).
fn render(tex: &image::RgbImage, cx: f32) -> image::RgbaImage {
    image::RgbaImage::from_fn(W, H, |x, y| {
        let (dx, dy) = (x as f32 - cx, y as f32 - 36.0);
        let d = (dx * dx + dy * dy).sqrt();
        let a = ((R + SOFT - d) / SOFT).clamp(0.0, 1.0);
        let a8 = (a * 255.0 + 0.5) as u8;
        if a8 == 0 {
            return image::Rgba([0, 0, 0, 0]);
        }
        let (tx, ty) = ((dx + 24.0).clamp(0.0, 46.99), (dy + 24.0).clamp(0.0, 46.99));
        let (ix, iy) = (tx as u32, ty as u32);
        let (fx, fy) = (tx - ix as f32, ty - iy as f32);
        let mut c = [0u8; 3];
        for (k, v) in c.iter_mut().enumerate() {
            let p = |x: u32, y: u32| tex.get_pixel(x, y)[k] as f32;
            let top = p(ix, iy) * (1.0 - fx) + p(ix + 1, iy) * fx;
            let bot = p(ix, iy + 1) * (1.0 - fx) + p(ix + 1, iy + 1) * fx;
            *v = (top * (1.0 - fy) + bot * fy + 0.5) as u8;
        }
        image::Rgba([c[0], c[1], c[2], a8])
    })
}

fn x0() -> f32 {
    24.0
}

/// `n` frames of the sprite moving right by `STEP` px per frame, into `dir`.
fn sequence(tex: &image::RgbImage, n: u32, dir: &Path) -> Vec<image::RgbaImage> {
    std::fs::create_dir_all(dir).unwrap();
    (0..n)
        .map(|k| {
            let f = render(tex, x0() + STEP * k as f32);
            f.save(dir.join(format!("{:04}.png", k + 1))).unwrap();
            f
        })
        .collect()
}

fn rgba(path: &Path) -> image::RgbaImage {
    let img = image::open(path).unwrap();
    assert_eq!(img.color(), image::ColorType::Rgba8, "{}", path.display());
    img.to_rgba8()
}

fn luma(p: [u8; 4]) -> f32 {
    0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
}

/// (mean |alpha - true alpha| in [0, 1] units, mean luma ratio out / true over the soft edge
/// pixels that both see (true alpha in 0.1..0.9, output alpha > 0.1), mean |colour error| / 255
/// over opaque pixels).
fn compare(out: &image::RgbaImage, truth: &image::RgbaImage) -> (f32, f32, f32) {
    let (mut ea, mut n) = (0f32, 0f32);
    let (mut lo, mut lt, mut ne) = (0f32, 0f32, 0f32);
    let (mut ec, mut nc) = (0f32, 0f32);
    for (o, t) in out.pixels().zip(truth.pixels()) {
        let (ao, at) = (o[3] as f32 / 255.0, t[3] as f32 / 255.0);
        ea += (ao - at).abs();
        n += 1.0;
        if at > 0.05 && at < 0.95 && ao > 0.05 {
            lo += luma(o.0);
            lt += luma(t.0);
            ne += 1.0;
        }
        if at > 0.99 && ao > 0.99 {
            ec += (0..3)
                .map(|c| (o[c] as f32 - t[c] as f32).abs())
                .sum::<f32>()
                / (3.0 * 255.0);
            nc += 1.0;
        }
    }
    assert!(
        ne > 20.0 && nc > 100.0,
        "too few edge ({ne}) / core ({nc}) pixels"
    );
    (ea / n, lo / lt, ec / nc)
}

fn interp(input: &Path, output: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "interp",
        "-q",
        "-i",
        input.to_str().unwrap(),
        "-o",
        output.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    brushflow(&args, &[])
}

#[test]
fn rgba_in_gives_rgba_out_with_alpha_moving_with_the_colour() {
    let dev = require_dev!();
    let dir = scratch("alpha_main");
    let tex = texture(&dev);
    let src = dir.join("src");
    let frames = sequence(&tex, 5, &src);
    let out = dir.join("out");
    interp(&src, &out, &["--factor", "2", "--backend", "cpu"]);
    let outs = pngs(&out);
    assert_eq!(outs.len(), 9);
    for (k, f) in frames.iter().enumerate() {
        assert!(
            rgba(&outs[2 * k]) == *f,
            "source frame {k} is not passed through bit-exact"
        );
    }
    // The naive baseline: the same colour without its alpha (straight colour over black).
    let rgb_src = dir.join("rgb_src");
    std::fs::create_dir_all(&rgb_src).unwrap();
    for (k, f) in frames.iter().enumerate() {
        image::DynamicImage::ImageRgba8(f.clone())
            .to_rgb8()
            .save(rgb_src.join(format!("{:04}.png", k + 1)))
            .unwrap();
    }
    let rgb_out = dir.join("rgb_out");
    interp(&rgb_src, &rgb_out, &["--factor", "2", "--backend", "cpu"]);
    let rgb_outs = pngs(&rgb_out);
    for k in 0..4u32 {
        let truth = render(&tex, x0() + STEP * (k as f32 + 0.5));
        let o = rgba(&outs[2 * k as usize + 1]);
        let (ea, ratio, ec) = compare(&o, &truth);
        // Cross-fading the alphas instead of moving them: the error a static alpha would have.
        let fade = image::RgbaImage::from_fn(W, H, |x, y| {
            let (a, b) = (
                frames[k as usize].get_pixel(x, y),
                frames[k as usize + 1].get_pixel(x, y),
            );
            let mut p = *truth.get_pixel(x, y);
            p[3] = ((a[3] as u32 + b[3] as u32) / 2) as u8;
            p
        });
        let (ea_fade, _, _) = compare(&fade, &truth);
        // The straight-colour run's edge colour, with the true alpha put beside it.
        let p = rgb(&rgb_outs[2 * k as usize + 1]);
        let straight = image::RgbaImage::from_fn(W, H, |x, y| {
            let c = p.get_pixel(x, y).0;
            image::Rgba([c[0], c[1], c[2], o.get_pixel(x, y)[3]])
        });
        let (_, ratio_straight, _) = compare(&straight, &truth);
        println!(
            "in-between {k}: alpha error {ea:.4} (cross-fade {ea_fade:.4}); edge luma ratio {ratio:.3} (straight colour {ratio_straight:.3}); core colour error {ec:.4}"
        );
        assert!(ea < 0.01, "alpha error {ea} at in-between {k}");
        assert!(
            ea < ea_fade / 3.0,
            "alpha does not move: {ea} vs cross-fade {ea_fade}"
        );
        assert!(
            (0.97..=1.03).contains(&ratio),
            "edge colour darkened or brightened: luma ratio {ratio} at in-between {k}"
        );
        assert!(ec < 0.03, "core colour error {ec} at in-between {k}");
    }
}

#[test]
fn rgba_dedup_and_segments_stay_exact() {
    let dev = require_dev!();
    let dir = scratch("alpha_exact");
    let tex = texture(&dev);
    let src = dir.join("src");
    let frames = sequence(&tex, 4, &src);
    // Every drawing but the last held for two frames (a run at the end stays as it is).
    let doubled = dir.join("doubled");
    let files = pngs(&src);
    let mut twice: Vec<_> = files[..3]
        .iter()
        .flat_map(|f| [f.clone(), f.clone()])
        .collect();
    twice.push(files[3].clone());
    assemble(&twice, &doubled);
    let (d2, u4) = (dir.join("d2"), dir.join("u4"));
    interp(&doubled, &d2, &["--factor", "2", "--dedup", "auto"]);
    interp(&src, &u4, &["--factor", "4", "--dedup", "off"]);
    let (a, b) = (pngs(&d2), pngs(&u4));
    assert_eq!(a.len(), 13);
    assert_eq!(a.len(), b.len());
    let imgs: Vec<_> = a.iter().map(|p| rgba(p)).collect();
    for (k, (x, y)) in imgs.iter().zip(b.iter().map(|p| rgba(p))).enumerate() {
        assert!(
            *x == y,
            "output {k} differs from the undoubled run at --factor 4"
        );
    }
    for k in 1..imgs.len() {
        assert!(
            imgs[k] != imgs[k - 1],
            "outputs {} and {k} are equal",
            k - 1
        );
    }
    for (i, f) in frames.iter().enumerate() {
        assert!(
            imgs[4 * i] == *f,
            "drawing {i} is not passed through bit-exact"
        );
    }
    // Segments of the doubled clip written into one folder equal the whole run.
    let seg = dir.join("seg");
    interp(
        &doubled,
        &seg,
        &["--factor", "2", "--start", "0", "--frames", "3"],
    );
    interp(
        &doubled,
        &seg,
        &["--factor", "2", "--start", "3", "--frames", "4"],
    );
    let s = pngs(&seg);
    assert_eq!(s.len(), a.len());
    for (k, (x, y)) in s.iter().zip(&a).enumerate() {
        assert!(
            std::fs::read(x).unwrap() == std::fs::read(y).unwrap(),
            "segment output {k} differs from the whole run"
        );
    }
}

#[test]
fn sixteen_bit_rgba_stays_sixteen_bit() {
    let dir = scratch("alpha16");
    let src = dir.join("src");
    std::fs::create_dir_all(&src).unwrap();
    let mk = |k: u32| {
        image::ImageBuffer::<image::Rgba<u16>, Vec<u16>>::from_fn(64, 40, |x, y| {
            let d = ((x as f32 - 20.0 - 4.0 * k as f32).powi(2) + (y as f32 - 20.0).powi(2)).sqrt();
            let a = ((16.0 - d) / 4.0).clamp(0.0, 1.0);
            image::Rgba([
                (x * 1000 + 7) as u16,
                (y * 1500 + 3) as u16,
                40000,
                (a * 65535.0) as u16,
            ])
        })
    };
    let frames: Vec<_> = (0..3).map(mk).collect();
    for (k, f) in frames.iter().enumerate() {
        f.save(src.join(format!("{k:02}.png"))).unwrap();
    }
    let out = dir.join("out");
    interp(&src, &out, &["--factor", "2"]);
    let outs = pngs(&out);
    assert_eq!(outs.len(), 5);
    for (k, p) in outs.iter().enumerate() {
        let img = image::open(p).unwrap();
        assert_eq!(img.color(), image::ColorType::Rgba16, "output {k}");
        if k % 2 == 0 {
            assert!(
                img.to_rgba16() == frames[k / 2],
                "source frame {} not exact",
                k / 2
            );
        } else {
            // The in-between's alpha has levels no 8-bit alpha has.
            let fine = img.to_rgba16().pixels().filter(|p| p[3] % 257 != 0).count();
            assert!(
                fine > 10,
                "in-between {k}: alpha looks 8-bit ({fine} fine levels)"
            );
        }
    }
}

#[test]
fn gpu_backend_with_rgba_falls_back_to_the_cpu_path() {
    let dev = require_dev!();
    let dir = scratch("alpha_gpu");
    let tex = texture(&dev);
    let src = dir.join("src");
    sequence(&tex, 3, &src);
    let (cpu, gpu) = (dir.join("cpu"), dir.join("gpu"));
    interp(&src, &cpu, &["--factor", "2", "--backend", "cpu"]);
    let o = std::process::Command::new(BIN)
        .args([
            "interp",
            "-i",
            src.to_str().unwrap(),
            "-o",
            gpu.to_str().unwrap(),
        ])
        .args(["--factor", "2", "--backend", "gpu"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() {
        // No adapter at all (not even a software one): nothing to fall back from.
        assert!(
            err.to_lowercase().contains("adapter") || err.to_lowercase().contains("gpu"),
            "{err}"
        );
        eprintln!("SKIP: no GPU adapter: {err}");
        return;
    }
    assert_eq!(
        err.matches("run on the CPU path (the GPU backend has no alpha channel)")
            .count(),
        1,
        "{err}"
    );
    let (a, b) = (pngs(&cpu), pngs(&gpu));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(
            rgba(x) == rgba(y),
            "{} differs from the CPU run",
            y.display()
        );
    }
}
