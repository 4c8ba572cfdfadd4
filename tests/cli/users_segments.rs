//! Segments (`--start N --frames M`): consecutive segments of a dev clip with a held run, a
//! scene cut and a segment border inside the warm-up horizon concatenate bit-exactly to the
//! whole run, at a factor and at a target rate; a run on 1 thread equals a run on 2.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::support::cli::*;
use crate::support::have_ffmpeg;

/// A 160x90 clip of 21 frames: the synfig eye (real 2-D animation) with a held frame across the
/// first border (frames 6 and 7), then a scene cut (10 -> 11) to the stylized fox, with a held
/// frame (13, 14) a few frames after the second border.
fn clip(dev: &Path, dir: &Path) -> PathBuf {
    let (eye, fox) = (dir.join("eye"), dir.join("fox"));
    scaled_frames(dev, "anim2d_synfig_eye", 1, 10, 160, 90, &eye);
    // The fox is 400x400: scale to 160 wide, crop the middle 90 rows.
    std::fs::create_dir_all(&fox).unwrap();
    let input = dev.join("sequences/stylized_fox_udnie/%04d.png");
    ffmpeg(&[
        "-start_number",
        "1",
        "-i",
        input.to_str().unwrap(),
        "-frames:v",
        "9",
        "-vf",
        "scale=160:160:flags=area,crop=160:90:0:35",
        fox.join("%04d.png").to_str().unwrap(),
    ]);
    let (e, f) = (pngs(&eye), pngs(&fox));
    let mut files = Vec::new();
    files.extend_from_slice(&e[0..7]); // 0..=6
    files.push(e[6].clone()); // 7: held repeat of 6, across the border at 7
    files.extend_from_slice(&e[7..10]); // 8..=10
    files.extend_from_slice(&f[0..3]); // 11..=13: a cut at 10 -> 11
    files.push(f[2].clone()); // 14: held repeat of 13
    files.extend_from_slice(&f[3..9]); // 15..=20
    let seq = dir.join("clip");
    assemble(&files, &seq);
    seq
}

/// Output files of a folder by name, with their bytes.
fn contents(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    pngs(dir)
        .into_iter()
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

fn check_segments(timing: &[&str], borders: &[u64], tag: &str) {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch(&format!("segments_{tag}"));
    let seq = clip(&dev, &dir);
    let run = |out: &Path, extra: &[&str], threads: &str| {
        let mut args = vec!["interp", "-q", "-i", seq.to_str().unwrap()];
        args.extend_from_slice(&["-o", out.to_str().unwrap()]);
        args.extend_from_slice(timing);
        args.extend_from_slice(extra);
        brushflow(&args, &[("RAYON_NUM_THREADS", threads)])
    };
    let whole = dir.join("whole");
    let o = run(&whole, &[], "2");
    let summary = String::from_utf8_lossy(&o.stderr).into_owned();
    let whole_files = contents(&whole);
    assert!(whole_files.len() > 21, "{summary}");
    // The two held frames were found.
    let o = brushflow(
        &[
            "interp",
            "-i",
            seq.to_str().unwrap(),
            "-o",
            dir.join("whole_loud").to_str().unwrap(),
            timing[0],
            timing[1],
        ],
        &[],
    );
    let loud = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(loud.contains("(2 held"), "expected 2 held frames: {loud}");

    let one = dir.join("one_thread");
    run(&one, &[], "1");
    assert!(
        contents(&one) == whole_files,
        "1 thread and 2 threads give different output"
    );

    let mut joined = BTreeMap::new();
    let mut starts = vec![0u64];
    starts.extend_from_slice(borders);
    for (k, &s) in starts.iter().enumerate() {
        let m = starts.get(k + 1).map_or(1000, |&e| e - s);
        let out = dir.join(format!("seg{k}"));
        let (s, m) = (s.to_string(), m.to_string());
        run(&out, &["--start", &s, "--frames", &m], "1");
        let part = contents(&out);
        assert!(!part.is_empty(), "segment {k} wrote nothing");
        for (name, bytes) in part {
            assert!(
                joined.insert(name.clone(), bytes).is_none(),
                "{name} written by two segments"
            );
        }
    }
    let missing: Vec<_> = whole_files
        .keys()
        .filter(|k| !joined.contains_key(*k))
        .collect();
    let extra: Vec<_> = joined
        .keys()
        .filter(|k| !whole_files.contains_key(*k))
        .collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "missing {missing:?}, extra {extra:?}"
    );
    for (name, bytes) in &whole_files {
        assert!(
            &joined[name] == bytes,
            "{name} differs between the segments and the whole run"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn segments_concatenate_to_the_whole_run_at_factor_2() {
    // Borders at 7 (inside the held run 6-7) and 12 (one frame after the cut 10 -> 11, two
    // before the held run 13-14): both within the warm-up horizon of something carried.
    check_segments(&["--factor", "2"], &[7, 12], "factor");
}

#[test]
fn segments_concatenate_to_the_whole_run_at_a_target_rate() {
    // 25 -> 60 fps: output times do not line up with the source frames.
    check_segments(&["--fps", "60"], &[5, 11, 14], "fps");
}
