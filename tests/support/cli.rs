//! Helpers of the `users_*` tests: scratch folders, ffmpeg, the binary, PNG folders.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// The brushflow binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_brushflow");

/// A fresh scratch folder for one test (removed first if left from an earlier run).
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bf_users_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs ffmpeg quietly with `args`; panics with its stderr on failure.
pub fn ffmpeg(args: &[&str]) {
    let o = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "ffmpeg {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs ffprobe with `args` and returns its stdout.
pub fn ffprobe(args: &[&str]) -> String {
    let o = Command::new("ffprobe")
        .args(["-hide_banner", "-loglevel", "error"])
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "ffprobe {args:?} failed");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs the binary with `args` and extra environment; asserts success.
pub fn brushflow(args: &[&str], env: &[(&str, &str)]) -> Output {
    let o = Command::new(BIN)
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "brushflow {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The dev sequence `name`'s frames `first..first+n` (1-based file numbers) scaled to
/// `w` x `h` by ffmpeg, written into `out` as `0001.png ...` (out is created).
pub fn scaled_frames(dev: &Path, name: &str, first: u32, n: u32, w: u32, h: u32, out: &Path) {
    std::fs::create_dir_all(out).unwrap();
    let input = dev.join("sequences").join(name).join("%04d.png");
    ffmpeg(&[
        "-start_number",
        &first.to_string(),
        "-i",
        input.to_str().unwrap(),
        "-frames:v",
        &n.to_string(),
        "-vf",
        &format!("scale={w}:{h}:flags=area"),
        out.join("%04d.png").to_str().unwrap(),
    ]);
}

/// The PNG files of a folder, sorted by name.
pub fn pngs(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    v.sort();
    v
}

/// Copies `files` into `dir` as `0001.png, 0002.png, ...` in the given order.
pub fn assemble(files: &[PathBuf], dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, f) in files.iter().enumerate() {
        std::fs::copy(f, dir.join(format!("{:04}.png", i + 1))).unwrap();
    }
}

/// Decoded 8-bit RGB pixels of a PNG.
pub fn rgb(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

/// Names in `root` that belong to the output `name`: itself or a temporary sibling
/// (`.<name>.partial-<pid>` of a folder, `.<stem>.partial.<ext>` of a file).
pub fn leftovers(root: &Path, name: &str) -> Vec<String> {
    let stem = Path::new(name).file_stem().unwrap().to_string_lossy();
    let mut v: Vec<String> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| {
            n == name
                || n.starts_with(&format!(".{name}."))
                || n.starts_with(&format!(".{stem}.partial"))
        })
        .collect();
    v.sort();
    v
}
