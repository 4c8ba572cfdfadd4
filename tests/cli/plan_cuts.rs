//! `brushflow plan` on real content: a clip made of two dev sequences back to back gets a
//! border at the scene cut between them, its segments cover every source frame once, and their
//! output ranges concatenate to the whole run's output count (the library and the binary agree).

use std::path::{Path, PathBuf};
use std::process::Command;

use brushflow::frame::Rational;
use brushflow::interp::Timing;
use brushflow::io::{open_source, SourceOptions};
use brushflow::pipeline::{DedupOptions, Span};
use brushflow::segments::{plan_source, PlanOptions, SegmentPlan};

const BIN: &str = env!("CARGO_BIN_EXE_brushflow");

/// Copies the PNGs of `seqs` (in order) into `dir` as 0001.png, 0002.png, ...; returns the
/// number of frames of each sequence.
fn concat_sequences(dir: &Path, seqs: &[PathBuf]) -> Vec<usize> {
    let mut n = 0;
    let mut counts = Vec::new();
    for s in seqs {
        let mut files: Vec<PathBuf> = std::fs::read_dir(s)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "png"))
            .collect();
        files.sort();
        counts.push(files.len());
        for f in files {
            n += 1;
            std::fs::copy(&f, dir.join(format!("{n:04}.png"))).unwrap();
        }
    }
    counts
}

fn check_plan(plan: &SegmentPlan, n: u64) {
    assert_eq!(plan.source_frames, n);
    let (mut src, mut out) = (0, 0);
    for s in &plan.segments {
        assert_eq!(s.start, src, "segments must be contiguous: {plan:?}");
        assert_eq!(s.output_start, out, "output ranges must be contiguous");
        assert!(s.frames > 0 && s.output_frames > 0);
        let d = DedupOptions::default();
        assert_eq!(s.read_start, s.start.saturating_sub(Span::warmup(Some(&d))));
        assert_eq!(
            s.read_end,
            (s.start + s.frames + Span::lookahead(Some(&d))).min(n - 1)
        );
        src += s.frames;
        out += s.output_frames;
    }
    assert_eq!(src, n);
    assert_eq!(out, plan.output_frames);
}

#[test]
fn plan_puts_a_border_at_the_scene_cut() {
    let dev = require_dev!();
    let tmp = tempfile::tempdir().unwrap();
    let clip = tmp.path().join("clip");
    std::fs::create_dir(&clip).unwrap();
    let counts = concat_sequences(
        &clip,
        &[
            dev.join("sequences/anim2d_synfig_eye"),
            dev.join("sequences/anim_sintel_alley1_clean"),
        ],
    );
    let n = counts.iter().sum::<usize>() as u64;
    let cut = counts[0] as u64;

    // Library: with segments of 10, the ideal border at 20 moves to the cut at 16.
    let opts = PlanOptions {
        segment_frames: 10,
        ..PlanOptions::default()
    };
    let source = open_source(&clip, &SourceOptions::default()).unwrap();
    let plan = plan_source(source, &opts).unwrap();
    check_plan(&plan, n);
    assert_eq!(
        plan.cuts,
        vec![cut],
        "the only cut is between the sequences"
    );
    let at = plan
        .segments
        .iter()
        .find(|s| s.start == cut)
        .expect("a segment starts at the cut");
    assert!(at.at_cut);
    assert_eq!(plan.output_frames, (n - 1) * 2 + 1);

    // Without the cut test the borders fall every 10 frames.
    let no_cuts = PlanOptions {
        cuts: false,
        ..opts.clone()
    };
    let source = open_source(&clip, &SourceOptions::default()).unwrap();
    let plain = plan_source(source, &no_cuts).unwrap();
    check_plan(&plain, n);
    assert!(plain.cuts.is_empty());
    assert!(plain.segments.iter().all(|s| s.start % 10 == 0));

    // The binary writes the same plan as JSON; with --fps the output ranges follow that rate.
    let json = tmp.path().join("plan.json");
    let o = Command::new(BIN)
        .args(["plan", "-q", "--segment-frames", "10", "--input"])
        .arg(&clip)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["cuts"], serde_json::json!([cut]));
    assert_eq!(v["segments"].as_array().unwrap().len(), plan.segments.len());
    let starts: Vec<u64> = v["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["start"].as_u64().unwrap())
        .collect();
    assert_eq!(
        starts,
        plan.segments.iter().map(|s| s.start).collect::<Vec<_>>()
    );

    let fps = PlanOptions {
        timing: Timing::Fps(Rational::from_int(60)),
        cuts: false,
        ..opts
    };
    let source = open_source(&clip, &SourceOptions::default()).unwrap();
    let p60 = plan_source(source, &fps).unwrap();
    check_plan(&p60, n);
    // 25 -> 60 fps over (n - 1) / 25 s: outputs k / 60 <= (n - 1) / 25.
    assert_eq!(p60.output_frames, (n - 1) * 60 / 25 + 1);
}

#[test]
fn plan_refuses_bad_arguments() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("plan.json");
    for args in [
        vec!["--segment-frames", "0"],
        vec!["--factor", "0"],
        vec!["--input", "-"],
        vec!["--input", "/nonexistent/clip.y4m"],
    ] {
        let mut cmd = Command::new(BIN);
        cmd.args(["plan", "--json"]).arg(&json);
        if !args.contains(&"--input") {
            cmd.args(["--input", "/nonexistent/clip.y4m"]);
        }
        let o = cmd.args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        assert!(!json.exists(), "{args:?} must not write a plan");
        assert!(!o.stderr.is_empty());
    }
}
