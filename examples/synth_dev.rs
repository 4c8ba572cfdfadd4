//! Dev-evaluation loop of the synthesis stage: for each dev triplet, loads frame1/frame3 and
//! stand-in flows (`tools/dev_flows.py`), synthesizes frame2 at t, post-processes, writes
//! OUT/<name>/pred.png and prints PSNR and the sharpness ratio per item and per category.
//!
//! cargo run --release --example synth_dev -- --flows /tmp/devflows/dis --out /tmp/synth_out/v
//!   [--dev ../shared/data/dev] [--ablate LIST] [--quality fast|balanced|best] [--only SUBSTR]
//!   [--exact-pans DIR] [--set key=value ...]   (keys: see `apply_set`)
//! One pair: synth_dev --pair IN0.png IN1.png V01.flo V10.flo T OUT.png [--ablate ..] [--set ..]
//! (used by tools/seq_eval.py for the sequence protocol).

use brushflow::flow::FlowField;
use brushflow::frame::{f32_to_rgb8, rgb8_to_f32, RgbF32};
use brushflow::post::{postprocess, PostOptions};
use brushflow::synth::{synthesize, Ablate, Kernel, PairContext, SynthOptions};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn load(p: &Path) -> RgbF32 {
    rgb8_to_f32(
        &image::open(p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .to_rgb8(),
    )
}

fn frame_t(dir: &Path) -> f32 {
    let Ok(s) = std::fs::read_to_string(dir.join("meta.json")) else {
        return 0.5;
    };
    let Some(k) = s.find("\"frame_times\"") else {
        return 0.5;
    };
    let rest = &s[k..];
    let (a, b) = (rest.find('[').unwrap(), rest.find(']').unwrap());
    let v: Vec<f32> = rest[a + 1..b]
        .split(',')
        .map(|x| x.trim().parse().unwrap())
        .collect();
    (v[1] - v[0]) / (v[2] - v[0])
}

fn grad_energy(img: &image::RgbImage) -> f64 {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let y: Vec<f32> = img
        .pixels()
        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
        .collect();
    let refl = |i: i64, n: i64| {
        if i < 0 {
            -i
        } else if i >= n {
            2 * n - 2 - i
        } else {
            i
        }
    };
    let at = |yy: i64, xx: i64| y[(refl(yy, h) * w + refl(xx, w)) as usize];
    let mut s = 0f64;
    for r in 0..h {
        for x in 0..w {
            let gx = at(r - 1, x + 1) + 2.0 * at(r, x + 1) + at(r + 1, x + 1)
                - at(r - 1, x - 1)
                - 2.0 * at(r, x - 1)
                - at(r + 1, x - 1);
            let gy = at(r + 1, x - 1) + 2.0 * at(r + 1, x) + at(r + 1, x + 1)
                - at(r - 1, x - 1)
                - 2.0 * at(r - 1, x)
                - at(r - 1, x + 1);
            s += ((gx * gx + gy * gy) as f64).sqrt();
        }
    }
    s / (w * h) as f64
}

fn psnr(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let mse: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    if mse == 0.0 {
        100.0
    } else {
        (10.0 * (255f64.powi(2) / mse).log10()).min(100.0)
    }
}

fn category(name: &str) -> &'static str {
    if name.starts_with("anim2d") {
        "animation-2d"
    } else if name.starts_with("anim_") {
        "animation-3d"
    } else if name.starts_with("digiart") {
        "digital-painting-pan"
    } else if name.starts_with("paint") {
        "painting-pan"
    } else if name.starts_with("real") {
        "real-video"
    } else {
        "stylized-video"
    }
}

fn apply_set(kv: &str, s: &mut SynthOptions, p: &mut PostOptions) {
    let (k, v) = kv.split_once('=').expect("--set key=value");
    let f = || v.parse::<f32>().expect("number");
    match k {
        "kernel" => {
            s.kernel = if v == "bilinear" {
                Kernel::Bilinear
            } else {
                Kernel::Bicubic
            }
        }
        "bicubic_a" => s.bicubic_a = f(),
        "agree_lo" => s.agree_lo = f(),
        "agree_hi" => s.agree_hi = f(),
        "select_power" => s.select_power = f(),
        "edge_weight" => s.edge_weight = f(),
        "flow_smooth" => s.flow_smooth = v == "1",
        "select_gated" => s.select_gated = v == "1",
        "select_smooth" => s.select_smooth = f() as usize,
        "fail_lo" => s.fail_supported_lo = f(),
        "fail_hi" => s.fail_supported_hi = f(),
        "occluded_weight" => s.occluded_weight = f(),
        "splat_depth_px" => s.splat_depth_px = f(),
        "occ_threshold_px" => s.occ_threshold_px = f(),
        "target_gain" => s.target_gain = f(),
        "motion_tau" => s.motion_tau = f(),
        "aa_threshold" => p.aa_threshold = f(),
        "sigma_c" => p.sigma_c = f(),
        "hist_strength" => p.hist_strength = f(),
        "bins" => p.bins = f() as usize,
        "block" => p.block = f() as usize,
        "histmatch" => p.histmatch = v == "1",
        "aa" => p.aa = v == "1",
        "stroke_targets" => s.stroke_targets = v == "1",
        _ => panic!("unknown --set key {k}"),
    }
}

/// The `warp` baseline (plain flow blending): backward warp with the flow at x scaled to t
/// (bilinear), blended by (1 - t, t) / (1 + fb error^2), like the opencv_dis peer.
fn warp_baseline(
    i0: &RgbF32,
    i1: &RgbF32,
    v01: &FlowField,
    v10: &FlowField,
    ctx: &PairContext,
    t: f32,
) -> RgbF32 {
    use brushflow::synth::warp;
    let k = Kernel::Bilinear;
    let w0 = warp(
        i0,
        &v01.u.mapv(|a| -t * a),
        &v01.v.mapv(|a| -t * a),
        k,
        -0.5,
    )
    .unwrap();
    let w1 = warp(
        i1,
        &v10.u.mapv(|a| -(1.0 - t) * a),
        &v10.v.mapv(|a| -(1.0 - t) * a),
        k,
        -0.5,
    )
    .unwrap();
    let m = ctx.masks();
    let (h, w, _) = i0.dim();
    let samp = |e: &ndarray::Array2<f32>, x: f32, y: f32| {
        let xi = x.round().clamp(0.0, (w - 1) as f32) as usize;
        let yi = y.round().clamp(0.0, (h - 1) as f32) as usize;
        e[[yi, xi]]
    };
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        let (xf, yf) = (x as f32, y as f32);
        let e0 = samp(&m.fb_err0, xf - t * v01.u[[y, x]], yf - t * v01.v[[y, x]]);
        let e1 = samp(
            &m.fb_err1,
            xf - (1.0 - t) * v10.u[[y, x]],
            yf - (1.0 - t) * v10.v[[y, x]],
        );
        let c0 = (1.0 - t) / (1.0 + e0 * e0) + 1e-6;
        let c1 = t / (1.0 + e1 * e1) + 1e-6;
        (c0 * w0[[y, x, c]] + c1 * w1[[y, x, c]]) / (c0 + c1)
    })
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut dev = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/dev"));
    let mut flows = PathBuf::from("/tmp/devflows/dis");
    let mut exact: Option<PathBuf> = None;
    let mut out = PathBuf::from("/tmp/synth_out/default");
    let mut only: Option<String> = None;
    let mut sopt = SynthOptions::balanced();
    let mut popt = PostOptions::default();
    let mut sets = Vec::new();
    let mut pair: Option<Vec<String>> = None;
    let mut method_warp = false;
    let mut i = 0;
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--pair" => {
                pair = Some(args[i + 1..i + 7].to_vec());
                i += 7;
                continue;
            }
            "--dev" => dev = v.into(),
            "--flows" => flows = v.into(),
            "--exact-pans" => exact = Some(v.into()),
            "--out" => out = v.into(),
            "--only" => only = Some(v),
            "--quality" => {
                sopt = match v.as_str() {
                    "fast" => SynthOptions::fast(),
                    "best" | "strokes" => SynthOptions::with_stroke_targets(),
                    _ => SynthOptions::balanced(),
                }
            }
            "--ablate" => sopt.ablate = Ablate::parse(&v).expect("ablate list"),
            "--set" => sets.push(v),
            "--method" => method_warp = v == "warp",
            a => panic!("unknown argument {a}"),
        }
        i += 2;
    }
    let ablate = sopt.ablate;
    for kv in &sets {
        apply_set(kv, &mut sopt, &mut popt);
    }
    sopt.ablate = ablate;
    popt.aa = popt.aa && !ablate.aa;
    popt.histmatch = popt.histmatch && !ablate.histmatch;
    if let Some(p) = pair {
        let (i0, i1) = (load(Path::new(&p[0])), load(Path::new(&p[1])));
        let v01 = FlowField::read_flo(Path::new(&p[2])).unwrap();
        let v10 = FlowField::read_flo(Path::new(&p[3])).unwrap();
        let t: f32 = p[4].parse().expect("t");
        let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &sopt).unwrap();
        let syn = synthesize(&ctx, t, &sopt).unwrap();
        let fin = postprocess(&syn, &i0, &i1, t, &popt).unwrap();
        f32_to_rgb8(&fin).save(&p[5]).unwrap();
        return;
    }
    let trip = dev.join("triplets");
    let mut names: Vec<String> = std::fs::read_dir(&trip)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| only.as_ref().is_none_or(|o| n.contains(o.as_str())))
        .collect();
    names.sort();
    let mut cats: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    let mut all = Vec::new();
    let mut ms_ctx = Vec::new();
    let mut ms_syn = Vec::new();
    let mut ms_post = Vec::new();
    for name in &names {
        let d = trip.join(name);
        let (i0, i1) = (load(&d.join("frame1.png")), load(&d.join("frame3.png")));
        let truth = image::open(d.join("frame2.png")).unwrap().to_rgb8();
        let fdir = match &exact {
            Some(e) if e.join(name).is_dir() => e.join(name),
            _ => flows.join(name),
        };
        let v01 = FlowField::read_flo(&fdir.join("flow13.flo")).unwrap();
        let v10 = FlowField::read_flo(&fdir.join("flow31.flo")).unwrap();
        let t = frame_t(&d);
        let t0 = Instant::now();
        let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &sopt).unwrap();
        let t1 = Instant::now();
        let syn = if method_warp {
            warp_baseline(&i0, &i1, &v01, &v10, &ctx, t)
        } else {
            synthesize(&ctx, t, &sopt).unwrap()
        };
        let t2 = Instant::now();
        let fin = postprocess(&syn, &i0, &i1, t, &popt).unwrap();
        let t3 = Instant::now();
        let pred = f32_to_rgb8(&fin);
        let o = out.join(name);
        std::fs::create_dir_all(&o).unwrap();
        pred.save(o.join("pred.png")).unwrap();
        let p = psnr(&pred, &truth);
        let s = grad_energy(&pred) / grad_energy(&truth);
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        println!(
            "{name:36} t={t:.3} psnr {p:6.2} sharp {s:.3}  ctx {:5.1} ms synth {:5.1} ms post {:5.1} ms{} sup {:.2}",
            ms(t0, t1),
            ms(t1, t2),
            ms(t2, t3),
            if ctx.scene_cut().is_some() { "  CUT" } else { "" },
            ctx.cut_stats().supported
        );
        if i0.dim() == (360, 640, 3) {
            ms_ctx.push(ms(t0, t1));
            ms_syn.push(ms(t1, t2));
            ms_post.push(ms(t2, t3));
        }
        cats.entry(category(name)).or_default().push((p, s));
        all.push((p, s));
    }
    let mean = |v: &[(f64, f64)]| {
        let n = v.len().max(1) as f64;
        (
            v.iter().map(|x| x.0).sum::<f64>() / n,
            v.iter().map(|x| x.1).sum::<f64>() / n,
        )
    };
    println!("\n| category | n | PSNR | sharpness |\n|---|---|---|---|");
    for (c, v) in &cats {
        let (p, s) = mean(v);
        println!("| {c} | {} | {p:.2} | {s:.3} |", v.len());
    }
    let (p, s) = mean(&all);
    println!("| overall | {} | {p:.2} | {s:.3} |", all.len());
    let med = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!(
        "median 640x360 ms: context {:.1}, synth {:.1}, post {:.1}",
        med(&mut ms_ctx),
        med(&mut ms_syn),
        med(&mut ms_post)
    );
}
