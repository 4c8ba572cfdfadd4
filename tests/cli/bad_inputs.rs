//! Damaged and awkward inputs (issue 22): the cases of tests/bad/ (written from fixed seeds by
//! examples/make_bad_inputs.rs, listed with their expectations in tests/bad/cases.tsv) run
//! through `brushflow interp` to an image-folder output. A refused input exits with status 1
//! and a message naming the file and the cause, and leaves nothing under the output name (no
//! folder, no temporary sibling); an accepted one gives the complete output. A container whose
//! decoder reports errors is refused (or, with `--keep-going`, warned about and counted).
//! Also the all-or-nothing output folder: a non-empty folder is refused without `--overwrite`,
//! a failed `--overwrite` run keeps the old folder, a successful one replaces it, segments add
//! their frames to one folder, and after a SIGKILL only the temporary is left, which the next
//! run to the same output removes or reuses.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use crate::support::cli::{leftovers, scratch, BIN};

/// A small deterministic generator (64-bit LCG, high bits), so every case is the same bytes on
/// every run.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u8 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 56) as u8
    }
}

fn rgb(w: u32, h: u32, seed: u64) -> image::RgbImage {
    let mut g = Lcg(seed);
    image::RgbImage::from_fn(w, h, |x, y| {
        let n = g.next() / 8;
        image::Rgb([(x * 7) as u8 ^ n, (y * 11) as u8, (x + y) as u8 ^ n])
    })
}

fn png_bytes(img: &image::RgbImage) -> Vec<u8> {
    let mut v = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png)
        .unwrap();
    v
}

fn y4m_header(w: u32, h: u32) -> Vec<u8> {
    format!("YUV4MPEG2 W{w} H{h} F25:1 Ip A1:1 C444\n").into_bytes()
}

fn y4m(w: u32, h: u32, frames: usize) -> Vec<u8> {
    let mut v = y4m_header(w, h);
    let mut g = Lcg(7);
    for _ in 0..frames {
        v.extend_from_slice(b"FRAME\n");
        v.extend((0..w * h * 3).map(|_| 16 + g.next() / 2));
    }
    v
}

/// A folder `name` of `files` (name, bytes), in `root`.
fn folder(root: &Path, name: &str, files: &[(&str, Vec<u8>)]) -> PathBuf {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    for (n, bytes) in files {
        std::fs::write(d.join(n), bytes).unwrap();
    }
    d
}

/// Two good frames of 24x16, then `bad` as the third.
fn two_good_then(root: &Path, name: &str, bad_name: &str, bad: Vec<u8>) -> PathBuf {
    folder(
        root,
        name,
        &[
            ("1.png", png_bytes(&rgb(24, 16, 1))),
            ("2.png", png_bytes(&rgb(24, 16, 2))),
            (bad_name, bad),
        ],
    )
}

fn interp(input: &Path, output: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .args(["interp", "-q", "--method", "blend", "-i"])
        .arg(input)
        .arg("-o")
        .arg(output)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn png_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Every file of `dir` is a complete PNG of `w` x `h`; returns how many there are.
fn complete_pngs(dir: &Path, w: u32, h: u32) -> usize {
    let names = png_names(dir);
    for n in &names {
        let img = image::open(dir.join(n)).unwrap_or_else(|e| panic!("{n}: {e}"));
        assert_eq!((img.width(), img.height()), (w, h), "{n}");
    }
    names.len()
}

/// One case of tests/bad/cases.tsv (see examples/make_bad_inputs.rs).
struct Case {
    name: String,
    input: PathBuf,
    args: Vec<String>,
    /// `None`: refused; `Some((w, h, n))`: `n` complete PNGs of `w` x `h`.
    ok: Option<(u32, u32, usize)>,
    /// Words stderr must hold (`a|b`: either).
    words: Vec<String>,
}

fn bad_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad")
}

fn cases() -> Vec<Case> {
    let dir = bad_dir();
    let text = std::fs::read_to_string(dir.join("cases.tsv")).expect("tests/bad/cases.tsv");
    let mut v = Vec::new();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let f: Vec<&str> = line.split('\t').collect();
        assert_eq!(f.len(), 4, "cases.tsv: {line}");
        let args = match f[2] {
            "-" => Vec::new(),
            a => a.split(' ').map(String::from).collect(),
        };
        let (kind, words) = f[3].split_once(' ').unwrap_or((f[3], ""));
        let mut words: Vec<String> = words
            .split(';')
            .filter(|w| !w.is_empty())
            .map(String::from)
            .collect();
        let ok = match kind {
            "refuse" => None,
            "ok" => {
                // `ok WxH N[;word...]`
                let (size, n) = words[0].split_once(' ').expect("ok WxH N");
                let (w, h) = size.split_once('x').expect("WxH");
                let ok = Some((w.parse().unwrap(), h.parse().unwrap(), n.parse().unwrap()));
                words.remove(0);
                ok
            }
            other => panic!("cases.tsv: unknown expectation {other}"),
        };
        v.push(Case {
            name: f[0].to_string(),
            input: dir.join(f[1]),
            args,
            ok,
            words,
        });
    }
    v
}

/// Walks tests/bad/ (written by `bash tools/make_bad_inputs.sh` from fixed seeds): each input
/// through `brushflow interp` to an image-folder output. A refused input exits with status 1
/// and one error message naming the file and the cause, and leaves nothing under the output
/// name (no folder, no temporary sibling); an accepted one (awkward sizes, gray, RGBA, 16-bit,
/// or a damaged frame under `--keep-going`) gives the complete output. No panic anywhere.
#[test]
fn every_input_in_tests_bad_is_refused_or_converted_as_listed() {
    let root = scratch("bad_inputs");
    let all = cases();
    // Every file and folder of tests/bad is a case (nothing there goes unchecked).
    let listed: Vec<PathBuf> = all.iter().map(|c| c.input.clone()).collect();
    for e in std::fs::read_dir(bad_dir()).unwrap() {
        let p = e.unwrap().path();
        assert!(
            p.ends_with("cases.tsv") || listed.contains(&p),
            "{} is in tests/bad but not in cases.tsv",
            p.display()
        );
    }
    assert!(all.len() >= 60, "only {} cases", all.len());
    let mut failures = Vec::new();
    for c in &all {
        let out_name = format!("out_{}", c.name);
        let args: Vec<&str> = c.args.iter().map(String::as_str).collect();
        let o = interp_loud(&c.input, &root.join(&out_name), &args);
        let e = stderr(&o);
        let mut why = Vec::new();
        if e.contains("panicked") {
            why.push("panicked".to_string());
        }
        for w in &c.words {
            if !w.split('|').any(|alt| e.contains(alt)) {
                why.push(format!("message lacks `{w}`"));
            }
        }
        let left = leftovers(&root, &out_name);
        match c.ok {
            None => {
                if o.status.code() != Some(1) {
                    why.push(format!("exit {:?}", o.status.code()));
                }
                let errors = e.lines().filter(|l| l.starts_with("error: ")).count();
                if errors != 1 {
                    why.push(format!("{errors} error lines, not one"));
                }
                if !left.is_empty() {
                    why.push(format!("left behind: {left:?}"));
                }
            }
            Some((w, h, n)) => {
                if !o.status.success() {
                    why.push(format!("exit {:?}", o.status.code()));
                } else {
                    let got = complete_pngs(&root.join(&out_name), w, h);
                    if got != n {
                        why.push(format!("{got} frames, not {n}"));
                    }
                }
                if left != [out_name.clone()] {
                    why.push(format!("output names: {left:?}"));
                }
            }
        }
        println!("{}: exit {:?}: {}", c.name, o.status.code(), e.trim_end());
        if !why.is_empty() {
            failures.push(format!("{}: {} ({})", c.name, why.join(", "), e.trim_end()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(&root);
}

/// `interp` without `-q`: warnings and the summary are part of what is checked.
fn interp_loud(input: &Path, output: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .args(["interp", "--method", "blend", "-i"])
        .arg(input)
        .arg("-o")
        .arg(output)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// A container whose decoder reports errors (an MJPEG AVI with one frame's scan damaged): an
/// error naming the file, the frame and what ffmpeg said, leaving no output; with
/// `--keep-going` a warning naming them, the run completes and the summary counts it.
#[test]
fn a_container_whose_decoder_reports_errors_is_an_error_or_with_keep_going_a_warning() {
    if !crate::support::have_ffmpeg() {
        return;
    }
    let root = scratch("damaged_container");
    let clip = root.join("clip.avi");
    crate::support::cli::ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=64x48:rate=10",
        "-frames:v",
        "10",
        "-c:v",
        "mjpeg",
        "-q:v",
        "3",
        clip.to_str().unwrap(),
    ]);
    let mut bytes = std::fs::read(&clip).unwrap();
    // The fifth JPEG's start-of-scan: overwrite its scan data with a fixed pattern.
    let sos: Vec<usize> = bytes
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w == &[0xFF, 0xDA])
        .map(|(i, _)| i)
        .collect();
    assert!(sos.len() >= 10, "{} scans", sos.len());
    for k in sos[4] + 20..sos[4] + 400 {
        bytes[k] = if k % 3 == 0 {
            0xFF
        } else {
            bytes[k].wrapping_mul(7).wrapping_add(13)
        };
    }
    let bad = root.join("damaged.avi");
    std::fs::write(&bad, &bytes).unwrap();

    let o = interp_loud(&bad, &root.join("out"), &[]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("damaged.avi") && e.contains("frame") && e.contains("ffmpeg reported"),
        "{e}"
    );
    assert!(e.contains("--keep-going"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(leftovers(&root, "out").is_empty());

    let o = interp_loud(&bad, &root.join("kept"), &["--keep-going"]);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("warning: ") && e.contains("damaged.avi") && e.contains("frame"),
        "{e}"
    );
    assert!(e.contains("damaged frames: "), "{e}");
    assert!(!e.contains("damaged frames: 0"), "{e}");
    // 10 frames at factor 2, less the 2 outputs of the frame ffmpeg could not decode at all
    // (it drops it; the warning says so).
    let n = complete_pngs(&root.join("kept"), 64, 48);
    assert!(n == 19 || n == 17, "{n} frames");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn output_folders_are_all_or_nothing() {
    let root = scratch("output_folders");
    let good = folder(
        &root,
        "good",
        &[
            ("1.png", png_bytes(&rgb(8, 6, 1))),
            ("2.png", png_bytes(&rgb(8, 6, 2))),
            ("3.png", png_bytes(&rgb(8, 6, 3))),
        ],
    );
    let bad = two_good_then(&root, "bad", "3.png", b"not a png".to_vec());
    let out = root.join("out");

    // A failed run into a new folder leaves nothing (the frames before the error included).
    let o = interp(&bad, &out, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(leftovers(&root, "out").is_empty());

    // A successful run makes the folder; a second one is refused while it holds files.
    let o = interp(&good, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(complete_pngs(&out, 8, 6), 5);
    std::fs::write(out.join("mine.txt"), b"keep").unwrap();
    let o = interp(&good, &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("not empty") && stderr(&o).contains("--overwrite"),
        "{}",
        stderr(&o)
    );
    assert!(out.join("mine.txt").exists());

    // --overwrite: a failed run keeps the old folder as it was, a good one replaces it.
    let o = interp(&bad, &out, &["--overwrite"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(out.join("mine.txt").exists());
    assert_eq!(leftovers(&root, "out"), ["out"]);
    let o = interp(&good, &out, &["--overwrite"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out.join("mine.txt").exists());
    assert_eq!(complete_pngs(&out, 8, 6), 5);
    assert_eq!(leftovers(&root, "out"), ["out"]);

    // A folder that holds the input is never replaced.
    let o = interp(&good, &root, &["--overwrite"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("delete the input"), "{}", stderr(&o));
    assert!(good.join("1.png").exists());

    // An empty existing folder is fine without --overwrite.
    let empty = root.join("empty_out");
    std::fs::create_dir(&empty).unwrap();
    let o = interp(&good, &empty, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(complete_pngs(&empty, 8, 6), 5);

    // Segments add their frames to one folder: together the whole run's names.
    let seg = root.join("seg");
    for (start, frames) in [("0", "1"), ("1", "1"), ("2", "1")] {
        let o = interp(
            &good,
            &seg,
            &["--dedup", "off", "--start", start, "--frames", frames],
        );
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(png_names(&seg), png_names(&out));
    // A failing segment adds nothing.
    let before = png_names(&seg);
    let o = interp(
        &bad,
        &seg,
        &["--dedup", "off", "--start", "1", "--frames", "2"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(png_names(&seg), before);
    assert_eq!(leftovers(&root, "seg"), ["seg"]);

    // A temporary folder left by a killed run (its process gone) is removed by the next run.
    let stale = root.join(".fresh.partial-999999999");
    std::fs::create_dir(&stale).unwrap();
    std::fs::File::create(stale.join("000001.png"))
        .unwrap()
        .write_all(b"half")
        .unwrap();
    let o = interp(&good, &root.join("fresh"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(leftovers(&root, "fresh"), ["fresh"]);
    let _ = std::fs::remove_dir_all(&root);
}

/// Files in the temporary sibling folder of the output folder `out` (0 while there is none).
fn partial_files(out: &Path) -> usize {
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let parent = out.parent().unwrap();
    std::fs::read_dir(parent)
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&format!(".{name}.partial-"))
        })
        .map(|e| {
            std::fs::read_dir(e.path())
                .map(|rd| rd.count())
                .unwrap_or(0)
        })
        .sum()
}

#[test]
fn sigkill_leaves_only_a_temporary_that_the_next_run_removes() {
    let root = scratch("sigkill");
    let input = root.join("in.y4m");
    std::fs::write(&input, y4m(32, 24, 4)).unwrap();
    for out_name in ["frames", "video.y4m"] {
        let out = root.join(out_name);
        // Frames on stdin, which then stays open: the run waits, mid-way, when it is killed.
        let mut child = Command::new(BIN)
            .args(["interp", "-q", "--method", "blend", "-i", "-", "-o"])
            .arg(&out)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(&y4m(32, 24, 4)).unwrap();
        stdin.flush().unwrap();
        let start = std::time::Instant::now();
        let temp_y4m = root.join(".video.partial.y4m");
        loop {
            let written = if out_name == "frames" {
                partial_files(&out) >= 3
            } else {
                // (buffered: the file exists from the start, its bytes come in 1 MiB blocks)
                temp_y4m.exists()
            };
            if written {
                break;
            }
            assert!(
                start.elapsed().as_secs() < 60,
                "{out_name}: nothing written"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        child.kill().unwrap(); // SIGKILL: no handler, no destructor runs
        child.wait().unwrap();
        drop(stdin);
        assert!(!out.exists(), "{out_name}: visible under the output name");
        assert_eq!(
            leftovers(&root, out_name).len(),
            1,
            "{out_name}: one temporary"
        );
        // The next run to the same output removes (folder) or reuses (file) the temporary.
        let o = interp(&input, &out, &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(leftovers(&root, out_name), [out_name], "{out_name}");
    }
    assert_eq!(complete_pngs(&root.join("frames"), 32, 24), 7);
    let _ = std::fs::remove_dir_all(&root);
}
