//! `brushflow eval`: score predictions of a triplet set or a sequence set against the truth.
//!
//! Triplets (`--triplets DIR`): for every `DIR/<name>/{frame1,frame2,frame3}.png`, frame2 is
//! predicted at t = (T2 - T1) / (T3 - T1) from `DIR/<name>/meta.json` `frame_times` when present
//! (else 0.5) by a method (`--method M`: a predictor the caller supplies in [`EvalHooks`], or
//! the built-in `blend` cross-fade), or read from `P/<name>/pred.png` (`--pred P`, the layout of
//! ../shared/peers/run_peer.py). Each item is scored by [`super::Scorer`] (PSNR, SSIM, SSIM-Y,
//! LPIPS-alex, sharpness, style), and, where a flow estimator is supplied, by motion error:
//! `aee` / `angular_error` = eqs. 26-27 between flow(frame1 -> prediction) and the ground-truth
//! flow `flow12.flo` (looked up in `--flows DIR2/<name>/`, else `DIR/<name>/`), and
//! `aee_indicative` = AEE between flow(frame1 -> prediction) and flow(frame1 -> truth), both by
//! the supplied estimator (indicative only: it favours predictions made with that same flow).
//!
//! Sequences (`--sequences DIR`): the protocol of ../shared/peers/seq_flicker.py. For
//! `DIR/<seq>/0001.png ...` (N frames) the first L = N (N odd) or N - 1 frames are used; frames
//! 1, 3, 5, ... are kept, every frame k between is re-made from frames k-1 and k+1 (t from
//! `meta.json` `frame_times`, else 0.5), or read from `P/<seq>/<frame>.png`. The re-made frames
//! are scored (means per sequence) and the rebuilt sequence gets the temporal metrics of
//! [`super::temporal`] with flows on the truth from the estimator (both directions) or from
//! `--flows DIR2/<seq>/flow/NNNN.flo` (NNNN -> NNNN+1, forward only).
//!
//! Categories come from the manifest (`--manifest`, default `DIR/../manifest.json`, a list of
//! `{"name", "category"}`), '?' when absent. The JSON (`--json`) is
//! `{"mode", "items": [{"name", "category", "psnr", "ssim", "ssim_y", "lpips", "sharpness",
//! "style", "stroke_f", "stroke_p", "stroke_r" (stroke fidelity, [`super::strokes`]), "aee", ...}], "per_category": {CAT: {"n", means...}}, "overall": {"n", means...}}`;
//! "overall" is the mean over all scored items (not of the category means), items that failed
//! carry "error" and are left out of the means. A table of the means is printed and, with
//! `--markdown`, written.

use super::motion::{aee, angular_error_deg};
use super::temporal::{temporal_scores, PairFlow};
use super::{FrameScores, Scorer, ScorerOptions};
use crate::error::{Error, Result};
use crate::flow::FlowField;
use crate::frame::{f32_to_rgb8, luma, rgb8_to_f32, GrayF32, RgbF32};
use ndarray::Array2;
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Frame predictor: (I0, I1, t) -> I_t, working images in [0, 1].
pub type PredictFn<'a> = dyn Fn(&RgbF32, &RgbF32, f64) -> Result<RgbF32> + Sync + 'a;
/// Flow estimator on luma in [0, 1]: (A, B) -> flow A -> B.
pub type FlowFn<'a> = dyn Fn(&GrayF32, &GrayF32) -> Result<FlowField> + Sync + 'a;
/// Stroke mask of a truth frame (true = stroke pixel), for TCM and SSIM-temporal.
pub type MaskFn<'a> = dyn Fn(&RgbF32) -> Result<Array2<bool>> + Sync + 'a;

/// What `brushflow eval` scores and writes.
#[derive(Clone, Debug, Default)]
pub struct EvalOptions {
    /// Triplet folder: DIR/<name>/{frame1,frame2,frame3}.png [+ meta.json].
    pub triplets: Option<PathBuf>,
    /// Sequence folder: DIR/<seq>/0001.png, 0002.png, ... [+ meta.json].
    pub sequences: Option<PathBuf>,
    /// Method that makes the predictions (default `blend`, the (1-t) I0 + t I1 cross-fade).
    pub method: Option<String>,
    /// Score an external program's predictions: P/<name>/pred.png (triplets) or
    /// P/<seq>/NNNN.png (sequences).
    pub pred: Option<PathBuf>,
    /// Manifest with the categories (default DIR/../manifest.json).
    pub manifest: Option<PathBuf>,
    /// Ground-truth flows: DIR2/<name>/flow12.flo (triplets), DIR2/<seq>/flow/NNNN.flo (sequences).
    pub flows: Option<PathBuf>,
    /// Write per-item rows and means as JSON.
    pub json: Option<PathBuf>,
    /// Write the tables as Markdown.
    pub markdown: Option<PathBuf>,
    /// Also write the method's predictions: DIR/<name>/pred.png (triplets) or
    /// DIR/<seq>/NNNN.png (sequences), the layouts `--pred` reads.
    pub save_pred: Option<PathBuf>,
    /// Quality preset handed to the method (the caller's predictor reads it).
    pub quality: Option<String>,
    /// Skip the learned metrics (LPIPS, style): no network is loaded.
    pub no_learned: bool,
    /// Skip only the style distance.
    pub no_style: bool,
    /// Folder of the metric networks (default: models/ of the crate, or $BRUSHFLOW_MODELS).
    pub models: Option<PathBuf>,
    /// Threads for the metric networks (0 = all cores).
    pub threads: usize,
    /// Do not print the table.
    pub quiet: bool,
}

/// What the caller (the CLI) plugs into the evaluation.
#[derive(Default, Clone, Copy)]
pub struct EvalHooks<'a> {
    /// Predictor for `--method`: when given it makes every prediction whatever the name (the
    /// caller dispatches on `args.method` / `args.quality`; [`blend`] is there for it to reuse);
    /// `None` = the built-in methods only ([`BUILTIN_METHODS`]).
    pub predictor: Option<&'a PredictFn<'a>>,
    /// Flow estimator for motion error and the temporal metrics.
    pub flow: Option<&'a FlowFn<'a>>,
    /// Stroke masks for TCM / SSIM-temporal.
    pub stroke_mask: Option<&'a MaskFn<'a>>,
}

/// The result of an evaluation: the JSON document written by `--json` and the table printed.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// `{"mode", "items", "per_category", "overall", ...}`.
    pub json: Value,
    /// Markdown tables of the means.
    pub markdown: String,
}

/// The built-in `blend` method: (1 - t) I0 + t I1.
pub fn blend(i0: &RgbF32, i1: &RgbF32, t: f64) -> Result<RgbF32> {
    if i0.dim() != i1.dim() {
        return Err(Error::mismatch(
            "blend",
            format!("frame sizes differ ({:?} vs {:?})", i0.dim(), i1.dim()),
        ));
    }
    let t = t as f32;
    Ok(ndarray::Zip::from(i0)
        .and(i1)
        .map_collect(|&a, &b| (1.0 - t) * a + t * b))
}

/// Names of the methods [`run_eval`] knows without a caller-supplied predictor.
pub const BUILTIN_METHODS: &[&str] = &["blend"];

/// Runs `brushflow eval`: scores, prints the table (unless `--quiet`), writes `--json` /
/// `--markdown`, and returns the report.
pub fn run_eval(args: &EvalOptions, hooks: &EvalHooks) -> Result<EvalReport> {
    let opts = ScorerOptions {
        lpips: !args.no_learned,
        style: !args.no_learned && !args.no_style,
        nets: super::NetOptions {
            models_dir: args
                .models
                .clone()
                .unwrap_or_else(super::nets::default_models_dir),
            threads: args.threads,
        },
    };
    // validate everything before any work starts
    let (dir, mode) = match (&args.triplets, &args.sequences) {
        (Some(d), None) => (d.clone(), Mode::Triplets),
        (None, Some(d)) => (d.clone(), Mode::Sequences),
        _ => {
            return Err(Error::bad_option(
                "eval",
                "give exactly one of --triplets or --sequences",
            ))
        }
    };
    if !dir.is_dir() {
        return Err(Error::format(dir.display().to_string(), "not a folder"));
    }
    let source = source_of(args, hooks)?;
    let manifest = args
        .manifest
        .clone()
        .unwrap_or_else(|| dir.parent().unwrap_or(Path::new(".")).join("manifest.json"));
    let cats = load_categories(&manifest)?;
    let scorer = Scorer::new(&opts)?;
    let ctx = Ctx {
        scorer: &scorer,
        source,
        hooks,
        flows_dir: args.flows.clone(),
        save_pred: args.save_pred.clone(),
    };
    let items = match mode {
        Mode::Triplets => triplet_items(&dir, &ctx, &cats)?,
        Mode::Sequences => sequence_items(&dir, &ctx, &cats)?,
    };
    let metrics = match mode {
        Mode::Triplets => TRIPLET_METRICS,
        Mode::Sequences => SEQUENCE_METRICS,
    };
    let (per_category, overall) = summarize(&items, metrics);
    let label = match &ctx.source {
        Source::Method(m, _) => format!("method {m}"),
        Source::Pred(p) => format!("pred {}", p.display()),
    };
    let doc = json!({
        "mode": mode.name(),
        "dir": dir.display().to_string(),
        "source": label,
        "manifest": manifest.display().to_string(),
        "models": opts.nets.models_dir.display().to_string(),
        "items": items,
        "per_category": per_category,
        "overall": overall,
    });
    let markdown = markdown_table(&doc, metrics, &label);
    if !args.quiet {
        println!("{markdown}");
    }
    if let Some(p) = &args.json {
        write_atomic(
            p,
            serde_json::to_string_pretty(&doc).expect("json").as_bytes(),
        )?;
    }
    if let Some(p) = &args.markdown {
        let full = format!("{markdown}\n{}", item_table(&doc, metrics));
        write_atomic(p, full.as_bytes())?;
    }
    Ok(EvalReport {
        json: doc,
        markdown,
    })
}

#[derive(Clone, Copy)]
enum Mode {
    Triplets,
    Sequences,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Triplets => "triplets",
            Mode::Sequences => "sequences",
        }
    }
}

enum Source<'a> {
    Method(String, &'a PredictFn<'a>),
    Pred(PathBuf),
}

struct Ctx<'a> {
    scorer: &'a Scorer,
    source: Source<'a>,
    hooks: &'a EvalHooks<'a>,
    flows_dir: Option<PathBuf>,
    save_pred: Option<PathBuf>,
}

impl Ctx<'_> {
    /// Writes a method's prediction under `--save-pred` (temporary name, then renamed).
    fn save(&self, sub: &str, file: &str, img: &image::RgbImage) -> Result<()> {
        let (Some(root), Source::Method(..)) = (&self.save_pred, &self.source) else {
            return Ok(());
        };
        let dir = root.join(sub);
        std::fs::create_dir_all(&dir).map_err(|e| Error::Io {
            path: dir.clone(),
            source: e,
        })?;
        let path = dir.join(file);
        let tmp = dir.join(format!(".{file}.partial"));
        img.save_with_format(&tmp, image::ImageFormat::Png)
            .map_err(|e| Error::Image {
                path: tmp.clone(),
                source: e,
            })?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::Io { path, source: e })
    }
}

static BLEND: &PredictFn<'static> = &blend;

fn source_of<'a>(args: &EvalOptions, hooks: &EvalHooks<'a>) -> Result<Source<'a>> {
    if let Some(p) = &args.pred {
        if !p.is_dir() {
            return Err(Error::bad_option(
                format!("--pred {}", p.display()),
                "not a folder",
            ));
        }
        return Ok(Source::Pred(p.clone()));
    }
    let m = args.method.clone().unwrap_or_else(|| "blend".into());
    if let Some(f) = hooks.predictor {
        return Ok(Source::Method(m, f));
    }
    match m.as_str() {
        "blend" => Ok(Source::Method(m, BLEND)),
        _ => Err(Error::UnknownName {
            what: "eval method",
            name: m,
            expected: format!("a built-in one: {}", BUILTIN_METHODS.join(", ")),
        }),
    }
}

/// name -> category from a manifest (a JSON list of objects with "name" and "category").
pub fn load_categories(path: &Path) -> Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    if !path.is_file() {
        return Ok(out);
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.into(),
        source: e,
    })?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| Error::format(path.display().to_string(), format!("not JSON: {e}")))?;
    let list = v.as_array().ok_or_else(|| {
        Error::format(path.display().to_string(), "expected a JSON list of items")
    })?;
    for it in list {
        if let (Some(n), Some(c)) = (it["name"].as_str(), it["category"].as_str()) {
            out.insert(n.to_string(), c.to_string());
        }
    }
    Ok(out)
}

/// Reads an 8-bit RGB image (any format `image` decodes; alpha dropped).
pub fn read_rgb8(path: &Path) -> Result<image::RgbImage> {
    let img = crate::io::images::decode_image(path, &crate::io::Limits::default())?;
    Ok(img.to_rgb8())
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::Io {
            path: parent.into(),
            source: e,
        })?;
    }
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| Error::Io {
            path: path.into(),
            source: e,
        })
}

/// t of the middle frame from `meta.json` `frame_times` [T1, T2, T3] (else 0.5).
fn frame_times(dir: &Path) -> Result<Option<Vec<f64>>> {
    let p = dir.join("meta.json");
    if !p.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).map_err(|e| Error::Io {
        path: p.clone(),
        source: e,
    })?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| Error::format(p.display().to_string(), format!("not JSON: {e}")))?;
    Ok(v["frame_times"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect()))
}

fn t_between(times: Option<&[f64]>, k: usize) -> f64 {
    match times {
        Some(t) if t.len() > k + 1 && k >= 1 && t[k + 1] != t[k - 1] => {
            (t[k] - t[k - 1]) / (t[k + 1] - t[k - 1])
        }
        _ => 0.5,
    }
}

fn gray(img: &image::RgbImage) -> GrayF32 {
    luma(&rgb8_to_f32(img))
}

fn predict(
    f: &PredictFn,
    a: &image::RgbImage,
    b: &image::RgbImage,
    t: f64,
) -> Result<(image::RgbImage, f64)> {
    let (fa, fb) = (rgb8_to_f32(a), rgb8_to_f32(b));
    let t0 = Instant::now();
    let out = f(&fa, &fb, t)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if out.dim() != fa.dim() {
        return Err(Error::mismatch(
            "eval",
            format!(
                "the method returned a {}x{} frame for {}x{} inputs",
                out.dim().1,
                out.dim().0,
                fa.dim().1,
                fa.dim().0
            ),
        ));
    }
    Ok((f32_to_rgb8(&out), ms))
}

fn put(row: &mut Map<String, Value>, k: &str, v: Option<f64>) {
    row.insert(
        k.into(),
        v.filter(|x| x.is_finite()).map_or(Value::Null, Value::from),
    );
}

fn put_scores(row: &mut Map<String, Value>, s: &FrameScores) {
    put(row, "psnr", Some(s.psnr));
    row.insert("identical".into(), Value::from(s.identical));
    put(row, "ssim", Some(s.ssim));
    put(row, "ssim_y", Some(s.ssim_y));
    put(row, "lpips", s.lpips);
    put(row, "sharpness", s.sharpness);
    put(row, "style", s.style);
    put(row, "stroke_f", Some(s.strokes.f));
    put(row, "stroke_p", Some(s.strokes.precision));
    put(row, "stroke_r", Some(s.strokes.recall));
}

const TRIPLET_METRICS: &[&str] = &[
    "psnr",
    "ssim",
    "ssim_y",
    "lpips",
    "sharpness",
    "style",
    "stroke_f",
    "stroke_p",
    "stroke_r",
    "aee",
    "angular_error",
    "aee_indicative",
];

/// The per-frame scores a sequence item averages over its re-made frames.
const SEQUENCE_FRAME_METRICS: [&str; 7] = [
    "psnr",
    "ssim",
    "ssim_y",
    "lpips",
    "sharpness",
    "style",
    "stroke_f",
];

const SEQUENCE_METRICS: &[&str] = &[
    "psnr",
    "ssim",
    "ssim_y",
    "lpips",
    "sharpness",
    "style",
    "stroke_f",
    "tlp",
    "tlp_gt",
    "e_warp",
    "tcm",
    "ssim_temporal",
    "lpips_t",
];

fn triplet_items(dir: &Path, ctx: &Ctx, cats: &BTreeMap<String, String>) -> Result<Vec<Value>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| Error::Io {
            path: dir.into(),
            source: e,
        })?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("frame2.png").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(Error::format(
            dir.display().to_string(),
            "no <name>/frame2.png triplets found",
        ));
    }
    Ok(names
        .iter()
        .map(|name| {
            let mut row = Map::new();
            row.insert("name".into(), Value::from(name.as_str()));
            let cat = cats.get(name).map_or("?", |c| c.as_str());
            row.insert("category".into(), Value::from(cat));
            if let Err(e) = score_triplet(&dir.join(name), name, ctx, &mut row) {
                row.insert("error".into(), Value::from(e.to_string()));
            }
            Value::Object(row)
        })
        .collect())
}

fn score_triplet(item: &Path, name: &str, ctx: &Ctx, row: &mut Map<String, Value>) -> Result<()> {
    let f1 = read_rgb8(&item.join("frame1.png"))?;
    let gt = read_rgb8(&item.join("frame2.png"))?;
    let t = t_between(frame_times(item)?.as_deref(), 1);
    row.insert("w".into(), Value::from(gt.width()));
    row.insert("h".into(), Value::from(gt.height()));
    row.insert("t".into(), Value::from(t));
    let pred = match &ctx.source {
        Source::Pred(p) => read_rgb8(&p.join(name).join("pred.png"))?,
        Source::Method(_, f) => {
            let f3 = read_rgb8(&item.join("frame3.png"))?;
            let (img, ms) = predict(*f, &f1, &f3, t)?;
            row.insert("predict_ms".into(), Value::from(ms));
            ctx.save(name, "pred.png", &img)?;
            img
        }
    };
    if pred.dimensions() != gt.dimensions() {
        return Err(Error::mismatch(
            name,
            format!(
                "prediction is {}x{}, truth {}x{}",
                pred.width(),
                pred.height(),
                gt.width(),
                gt.height()
            ),
        ));
    }
    let truth = ctx.scorer.truth(gt)?;
    put_scores(row, &ctx.scorer.score(&truth, &pred)?);
    let (mut a, mut ang, mut ind) = (None, None, None);
    if let Some(flow) = ctx.hooks.flow {
        let g1 = gray(&f1);
        let f_pred = flow(&g1, &gray(&pred))?;
        let gt_flow = [
            ctx.flows_dir.as_ref().map(|d| d.join(name)),
            Some(item.into()),
        ]
        .into_iter()
        .flatten()
        .map(|d| d.join("flow12.flo"))
        .find(|p| p.is_file());
        if let Some(p) = gt_flow {
            let g = FlowField::read_flo(&p)?;
            a = aee(&f_pred, &g, None)?;
            ang = angular_error_deg(&f_pred, &g, None)?;
        }
        let f_truth = flow(&g1, &gray(&truth.image))?;
        ind = aee(&f_pred, &f_truth, None)?;
    }
    put(row, "aee", a);
    put(row, "angular_error", ang);
    put(row, "aee_indicative", ind);
    Ok(())
}

fn numbered_frames(seq: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(seq)
        .map_err(|e| Error::Io {
            path: seq.into(),
            source: e,
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "png")
                && p.file_stem()
                    .and_then(|s| s.to_str())
                    .is_some_and(|s| s.len() == 4 && s.bytes().all(|b| b.is_ascii_digit()))
        })
        .collect();
    files.sort();
    Ok(files)
}

fn sequence_items(dir: &Path, ctx: &Ctx, cats: &BTreeMap<String, String>) -> Result<Vec<Value>> {
    let mut seqs: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::Io {
            path: dir.into(),
            source: e,
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    seqs.sort();
    if seqs.is_empty() {
        return Err(Error::format(
            dir.display().to_string(),
            "no sequence folders",
        ));
    }
    Ok(seqs
        .iter()
        .map(|seq| {
            let name = seq
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            let mut row = Map::new();
            row.insert("name".into(), Value::from(name.as_str()));
            let cat = cats.get(&name).map_or("?", |c| c.as_str());
            row.insert("category".into(), Value::from(cat));
            if let Err(e) = score_sequence(seq, &name, ctx, &mut row) {
                row.insert("error".into(), Value::from(e.to_string()));
            }
            Value::Object(row)
        })
        .collect())
}

fn score_sequence(seq: &Path, name: &str, ctx: &Ctx, row: &mut Map<String, Value>) -> Result<()> {
    let files = numbered_frames(seq)?;
    if files.len() < 3 {
        return Err(Error::format(
            seq.display().to_string(),
            "fewer than 3 numbered frames (0001.png ...)",
        ));
    }
    let l = if files.len() % 2 == 1 {
        files.len()
    } else {
        files.len() - 1
    };
    let files = &files[..l];
    let truth: Vec<image::RgbImage> = files.iter().map(|f| read_rgb8(f)).collect::<Result<_>>()?;
    let times = frame_times(seq)?.filter(|t| t.len() >= l);
    let mut out = truth.clone();
    let mut frames = vec![];
    let mut acc: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for k in (1..l - 1).step_by(2) {
        let t = t_between(times.as_deref(), k);
        let fname = files[k]
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let mut fr = Map::new();
        fr.insert("frame".into(), Value::from(fname.as_str()));
        fr.insert("t".into(), Value::from(t));
        out[k] = match &ctx.source {
            Source::Pred(p) => read_rgb8(&p.join(name).join(&fname))?,
            Source::Method(_, f) => {
                let (img, ms) = predict(*f, &truth[k - 1], &truth[k + 1], t)?;
                fr.insert("predict_ms".into(), Value::from(ms));
                ctx.save(name, &fname, &img)?;
                img
            }
        };
        if out[k].dimensions() != truth[k].dimensions() {
            return Err(Error::mismatch(
                format!("{name}/{fname}"),
                "prediction size differs from the truth",
            ));
        }
        let s = ctx
            .scorer
            .score(&ctx.scorer.truth(truth[k].clone())?, &out[k])?;
        put_scores(&mut fr, &s);
        for (key, v) in [
            ("psnr", Some(s.psnr)),
            ("ssim", Some(s.ssim)),
            ("ssim_y", Some(s.ssim_y)),
            ("lpips", s.lpips),
            ("sharpness", s.sharpness),
            ("style", s.style),
            ("stroke_f", Some(s.strokes.f)),
        ] {
            if let Some(v) = v {
                acc.entry(key).or_default().push(v);
            }
        }
        frames.push(Value::Object(fr));
    }
    let (w, h) = truth[0].dimensions();
    row.insert("size".into(), Value::from(format!("{w}x{h}")));
    row.insert("frames_used".into(), Value::from(l));
    row.insert("interpolated".into(), Value::from(frames.len()));
    for key in SEQUENCE_FRAME_METRICS {
        let v = acc.get(key).filter(|v| !v.is_empty());
        put(row, key, v.map(|v| v.iter().sum::<f64>() / v.len() as f64));
    }
    let flows = pair_flows(name, &truth, ctx)?;
    let masks = match ctx.hooks.stroke_mask {
        Some(m) => Some(
            truth[..l - 1]
                .iter()
                .map(|f| m(&rgb8_to_f32(f)))
                .collect::<Result<Vec<_>>>()?,
        ),
        None => None,
    };
    let ts = temporal_scores(
        &out,
        &truth,
        flows.as_deref(),
        masks.as_deref(),
        ctx.scorer.lpips(),
    )?;
    if let Value::Object(m) = serde_json::to_value(&ts).expect("json") {
        for (k, v) in m {
            row.insert(k, v);
        }
    }
    row.insert("frames".into(), Value::Array(frames));
    Ok(())
}

/// Truth flows of every consecutive pair: from --flows files when present, else the estimator
/// (both directions), else none.
fn pair_flows(name: &str, truth: &[image::RgbImage], ctx: &Ctx) -> Result<Option<Vec<PairFlow>>> {
    let n = truth.len();
    if let Some(d) = &ctx.flows_dir {
        let fdir = d.join(name).join("flow");
        let files: Vec<PathBuf> = (1..n).map(|i| fdir.join(format!("{i:04}.flo"))).collect();
        if files.iter().all(|f| f.is_file()) {
            return files
                .iter()
                .map(|f| {
                    Ok(PairFlow {
                        fwd: FlowField::read_flo(f)?,
                        bwd: None,
                    })
                })
                .collect::<Result<Vec<_>>>()
                .map(Some);
        }
    }
    let Some(flow) = ctx.hooks.flow else {
        return Ok(None);
    };
    let g: Vec<GrayF32> = truth.iter().map(gray).collect();
    (0..n - 1)
        .map(|t| {
            Ok(PairFlow {
                fwd: flow(&g[t], &g[t + 1])?,
                bwd: Some(flow(&g[t + 1], &g[t])?),
            })
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

fn summarize(items: &[Value], metrics: &[&str]) -> (Value, Value) {
    let means = |rows: &[&Value]| {
        let mut m = Map::new();
        m.insert("n".into(), Value::from(rows.len()));
        for key in metrics {
            let vals: Vec<f64> = rows.iter().filter_map(|r| r[*key].as_f64()).collect();
            m.insert(
                (*key).into(),
                if vals.is_empty() {
                    Value::Null
                } else {
                    Value::from(vals.iter().sum::<f64>() / vals.len() as f64)
                },
            );
        }
        Value::Object(m)
    };
    let ok: Vec<&Value> = items.iter().filter(|r| r.get("error").is_none()).collect();
    let mut by_cat: BTreeMap<String, Vec<&Value>> = BTreeMap::new();
    for r in &ok {
        by_cat
            .entry(r["category"].as_str().unwrap_or("?").to_string())
            .or_default()
            .push(r);
    }
    let per: Map<String, Value> = by_cat
        .iter()
        .map(|(c, rs)| (c.clone(), means(rs)))
        .collect();
    (Value::Object(per), means(&ok))
}

fn fmt(v: &Value, key: &str) -> String {
    match v.as_f64() {
        None => "-".into(),
        Some(x) => match key {
            "psnr" => format!("{x:.2}"),
            "aee" | "aee_indicative" | "angular_error" => format!("{x:.3}"),
            "style" | "e_warp" => format!("{x:.3e}"),
            _ => format!("{x:.4}"),
        },
    }
}

/// Per-item rows (the `--markdown` file has them after the means).
fn item_table(doc: &Value, metrics: &[&str]) -> String {
    let mut s = format!(
        "Per item:\n\n| item | category | {} |\n|---|---|{}\n",
        metrics.join(" | "),
        "---|".repeat(metrics.len())
    );
    for r in doc["items"].as_array().into_iter().flatten() {
        let cells = if r.get("error").is_some() {
            vec!["error".to_string(); metrics.len()]
        } else {
            metrics.iter().map(|k| fmt(&r[*k], k)).collect()
        };
        s.push_str(&format!(
            "| {} | {} | {} |\n",
            r["name"].as_str().unwrap_or("?"),
            r["category"].as_str().unwrap_or("?"),
            cells.join(" | ")
        ));
    }
    s
}

fn markdown_table(doc: &Value, metrics: &[&str], label: &str) -> String {
    let mut s = format!(
        "brushflow eval: {} {} ({label})\n\n| category | n | {} |\n|---|---|{}\n",
        doc["mode"].as_str().unwrap_or(""),
        doc["dir"].as_str().unwrap_or(""),
        metrics.join(" | "),
        "---|".repeat(metrics.len())
    );
    let mut line = |name: &str, m: &Value| {
        s.push_str(&format!(
            "| {name} | {} | {} |\n",
            m["n"],
            metrics
                .iter()
                .map(|k| fmt(&m[*k], k))
                .collect::<Vec<_>>()
                .join(" | ")
        ));
    };
    if let Some(per) = doc["per_category"].as_object() {
        for (c, m) in per {
            line(c, m);
        }
    }
    line("**overall**", &doc["overall"]);
    let errs: Vec<String> = doc["items"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| {
            Some(format!(
                "- {}: {}",
                r["name"].as_str()?,
                r.get("error")?.as_str()?
            ))
        })
        .collect();
    if !errs.is_empty() {
        s.push_str(&format!(
            "\nErrors ({}):\n{}\n",
            errs.len(),
            errs.join("\n")
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_from_frame_times() {
        assert_eq!(t_between(None, 1), 0.5);
        assert_eq!(t_between(Some(&[0.0, 1.0, 4.0]), 1), 0.25);
        assert_eq!(t_between(Some(&[0.0, 0.0, 0.0]), 1), 0.5);
        assert_eq!(t_between(Some(&[0.0, 1.0]), 1), 0.5);
    }

    #[test]
    fn blend_endpoints() {
        let a = RgbF32::from_elem((2, 3, 3), 0.2);
        let b = RgbF32::from_elem((2, 3, 3), 0.6);
        let m = blend(&a, &b, 0.5).unwrap();
        assert!(m.iter().all(|&v| (v - 0.4).abs() < 1e-6));
        assert!(blend(&a, &RgbF32::zeros((3, 3, 3)), 0.5).is_err());
    }

    #[test]
    fn summarize_skips_errors_and_nulls() {
        let items = vec![
            json!({"name": "a", "category": "x", "psnr": 10.0, "ssim": null}),
            json!({"name": "b", "category": "x", "psnr": 20.0, "ssim": 0.5}),
            json!({"name": "c", "category": "y", "error": "bad"}),
        ];
        let (per, all) = summarize(&items, &["psnr", "ssim"]);
        assert_eq!(all["n"], 2);
        assert_eq!(all["psnr"], 15.0);
        assert_eq!(all["ssim"], 0.5);
        assert!(per.get("y").is_none());
    }
}
