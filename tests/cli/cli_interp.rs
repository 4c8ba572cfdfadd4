//! The `brushflow` binary: version and help, the demo run, the end-to-end commands,
//! pair mode, y4m pipes, a closed output pipe, Ctrl-C, and bad inputs (non-zero exit, a message
//! naming the problem, no partial output).

use crate::support::have_ffmpeg;

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_brushflow");

fn demo_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/demo")
}

fn run_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Names in `dir`, sorted; asserts no temporary (`.partial`) file is among them.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    };
    names.sort();
    for n in &names {
        assert!(
            !n.contains(".partial"),
            "temporary file left in {}: {n}",
            dir.display()
        );
    }
    names
}

/// Final (non-temporary) names in the temporary folder (`.<name>.partial-<pid>`) of the output
/// folder `out` while a run is still writing it.
fn finished_names(out: &Path) -> usize {
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let parent = out.parent().unwrap();
    let Some(dir) = std::fs::read_dir(parent).ok().and_then(|rd| {
        rd.flatten().map(|e| e.path()).find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(&format!(".{name}.partial-"))
        })
    }) else {
        return 0;
    };
    match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .filter(|e| {
                let n = e.as_ref().unwrap().file_name();
                !n.to_string_lossy().contains(".partial")
            })
            .count(),
        Err(_) => 0,
    }
}

/// Every PNG in `dir` decodes completely.
fn all_pngs_complete(dir: &Path) -> usize {
    let names = listing(dir);
    for n in &names {
        image::open(dir.join(n)).unwrap_or_else(|e| panic!("{n} is not a complete PNG: {e}"));
    }
    names.len()
}

/// A y4m stream of `n` demo frames (4:2:0), made with the library.
fn demo_y4m(n: usize) -> Vec<u8> {
    use brushflow::frame::{Chroma, Matrix, Range, Rational, YuvFormat};
    use brushflow::io::y4m::{rgb_to_yuv, Header, Y4mWriter};
    let fmt = YuvFormat {
        width: 320,
        height: 320,
        chroma: Chroma::C420Jpeg,
        matrix: Matrix::Bt601,
        range: Range::Limited,
    };
    let header = Header {
        format: fmt,
        rate: Rational::from_int(12),
        aspect: None,
    };
    let mut w = Y4mWriter::new(Vec::new(), &header).unwrap();
    for i in 0..n {
        let img = image::open(demo_dir().join(format!("{:04}.png", i % 12 + 1)))
            .unwrap()
            .to_rgb8();
        w.write_planes(&rgb_to_yuv(&img, fmt)).unwrap();
    }
    w.into_inner().unwrap()
}

fn y4m_frames(bytes: &[u8]) -> Vec<Vec<u8>> {
    use brushflow::io::y4m::Y4mReader;
    let mut r = Y4mReader::new(
        std::io::Cursor::new(bytes.to_vec()),
        "stdout",
        &brushflow::io::SourceOptions::default(),
    )
    .unwrap();
    let mut v = Vec::new();
    while let Some(p) = r.read_planes().unwrap() {
        v.push(p.data);
    }
    v
}

#[test]
fn version_and_help() {
    let o = Command::new(BIN).arg("--version").output().unwrap();
    assert!(o.status.success());
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        format!("brushflow {}", env!("CARGO_PKG_VERSION"))
    );
    let o = Command::new(BIN)
        .args(["interp", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&o.stdout);
    assert!(
        help.contains("blend") && help.contains("baseline"),
        "{help}"
    );
    assert!(help.contains("--pair") && help.contains("--fps") && help.contains("--quality"));
}

#[test]
fn demo_runs_from_any_folder_without_input() {
    let dir = tempfile::tempdir().unwrap();
    let o = run_in(dir.path(), &["interp", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("out/demo");
    assert_eq!(all_pngs_complete(&out), 12 * 2 - 1);
    // Sources pass through bit-exact.
    for (src, out_name) in [("0001.png", "000001.png"), ("0007.png", "000013.png")] {
        let a = image::open(demo_dir().join(src)).unwrap().to_rgb8();
        let b = image::open(out.join(out_name)).unwrap().to_rgb8();
        assert_eq!(a.as_raw(), b.as_raw(), "{src}");
    }
}

#[test]
fn fox_sequence_gives_39_frames_for_20_with_sources_bit_exact() {
    let dev = require_dev!();
    let dir = tempfile::tempdir().unwrap();
    let input = dev.join("sequences/stylized_fox_udnie");
    let o = run_in(
        dir.path(),
        &[
            "interp",
            "--input",
            input.to_str().unwrap(),
            "--output",
            "out/fox",
            "--factor",
            "2",
            "-q",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("out/fox");
    assert_eq!(all_pngs_complete(&out), 39);
    for i in 0..20 {
        let a = image::open(input.join(format!("{:04}.png", i + 1)))
            .unwrap()
            .to_rgb8();
        let b = image::open(out.join(format!("{:06}.png", 2 * i + 1)))
            .unwrap()
            .to_rgb8();
        assert_eq!(a.as_raw(), b.as_raw(), "source frame {i} not bit-exact");
    }
}

#[test]
fn fox_through_ffmpeg_pipes_and_containers() {
    let dev = require_dev!();
    if !have_ffmpeg() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let seq = dev.join("sequences/stylized_fox_udnie/%04d.png");
    let script = format!(
        "set -euo pipefail
         ffmpeg -v error -y -i '{seq}' clip.mp4
         ffmpeg -v error -i clip.mp4 -f yuv4mpegpipe - | '{BIN}' interp --input - --output - --factor 2 | ffmpeg -v error -y -f yuv4mpegpipe -i - out.mp4
         '{BIN}' interp -q --input clip.mp4 --output out.mkv",
        seq = seq.display()
    );
    let o = Command::new("bash")
        .args(["-c", &script])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let count = |name: &str| -> String {
        let o = Command::new("ffprobe")
            .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
            .args([
                "-show_entries",
                "stream=nb_read_frames,r_frame_rate",
                "-of",
                "csv=p=0",
            ])
            .arg(dir.path().join(name))
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).trim().to_string()
    };
    assert_eq!(count("out.mp4"), "50/1,39");
    assert_eq!(count("out.mkv"), "50/1,39");
    listing(dir.path());
}

#[test]
fn y4m_stdin_to_stdout_passes_sources_through_byte_exact() {
    let input = demo_y4m(4);
    let mut child = Command::new(BIN)
        .args([
            "interp", "--input", "-", "--output", "-", "--factor", "3", "-q",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let feed = input.clone();
    let writer = std::thread::spawn(move || stdin.write_all(&feed));
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let (fin, fout) = (y4m_frames(&input), y4m_frames(&o.stdout));
    assert_eq!(fout.len(), 3 * 3 + 1);
    for i in 0..4 {
        assert!(fout[3 * i] == fin[i], "source frame {i} not byte-exact");
    }
    let header = String::from_utf8_lossy(&o.stdout[..60]).into_owned();
    assert!(header.starts_with("YUV4MPEG2 W320 H320 F36:1"), "{header}");
    assert!(header.contains("C420jpeg"), "{header}");
}

#[test]
fn closed_output_pipe_ends_quietly_with_exit_0() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(BIN)
        .args(["interp", "--output", "-", "--factor", "8"])
        .current_dir(dir.path())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut buf = vec![0u8; 1000];
    out.read_exact(&mut buf).unwrap();
    assert!(buf.starts_with(b"YUV4MPEG2 "));
    drop(out); // like `| head -c 1000`
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "exit {:?}: {}", o.status, stderr(&o));
    assert!(!stderr(&o).contains("error"), "{}", stderr(&o));
}

#[test]
fn pair_mode_writes_the_one_in_between() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (demo_dir().join("0001.png"), demo_dir().join("0005.png"));
    let c = dir.path().join("sub/c.png");
    let o = run_in(
        dir.path(),
        &[
            "interp",
            "--pair",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--t",
            "0.25",
            "--method",
            "blend",
            "--output",
            c.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (ia, ib, ic) = (
        image::open(&a).unwrap().to_rgb8(),
        image::open(&b).unwrap().to_rgb8(),
        image::open(&c).unwrap().to_rgb8(),
    );
    for ((&x, &y), &z) in ia.as_raw().iter().zip(ib.as_raw()).zip(ic.as_raw()) {
        let want = 0.75 * x as f64 + 0.25 * y as f64;
        assert!((z as f64 - want).abs() <= 0.51);
    }
    listing(&dir.path().join("sub"));
    // --pair and --input conflict; t outside [0, 1] is refused; sizes must match.
    let o = run_in(
        dir.path(),
        &[
            "interp", "--input", "x", "--pair", "a.png", "b.png", "--output", "c.png",
        ],
    );
    assert!(!o.status.success());
    let o = run_in(
        dir.path(),
        &[
            "interp",
            "--pair",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--t",
            "1.5",
            "--output",
            "d.png",
        ],
    );
    assert!(
        !o.status.success() && stderr(&o).contains("outside [0, 1]"),
        "{}",
        stderr(&o)
    );
    image::RgbImage::new(10, 10)
        .save(dir.path().join("small.png"))
        .unwrap();
    let o = run_in(
        dir.path(),
        &[
            "interp",
            "--pair",
            a.to_str().unwrap(),
            "small.png",
            "--output",
            "e.png",
        ],
    );
    assert!(!o.status.success() && stderr(&o).contains("320x320") && stderr(&o).contains("10x10"));
    assert!(!dir.path().join("d.png").exists() && !dir.path().join("e.png").exists());
}

/// Names in `parent` that belong to the output `out`: itself or a temporary sibling.
fn output_leftovers(out: &Path) -> Vec<String> {
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| *n == name || n.starts_with(&format!(".{name}.")))
        .collect()
}

/// `brushflow interp` reading y4m from a piped stdin into `out`, stderr captured; `extra` are
/// more arguments.
fn interp_from_stdin(out: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(BIN)
        .args([
            "interp",
            "--input",
            "-",
            "--output",
            out.to_str().unwrap(),
            "-q",
        ])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn ctrl_c_removes_the_unfinished_output_and_exits_non_zero() {
    // Deterministic: 6 frames arrive on stdin, which then stays open; once their outputs are
    // written (into the temporary folder), SIGINT (or SIGTERM) must end the run with status
    // 130 and remove the unfinished output: nothing under the output name, no temporary left.
    let dir = tempfile::tempdir().unwrap();
    for signal in ["-INT", "-TERM"] {
        let out = dir.path().join(format!("out{signal}"));
        let mut child = interp_from_stdin(&out, &[]);
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(&demo_y4m(6)).unwrap();
        stdin.flush().unwrap();
        let start = Instant::now();
        while finished_names(&out) < 10 {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "outputs never appeared"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let st = Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
        let o = child.wait_with_output().unwrap();
        drop(stdin);
        assert_eq!(o.status.code(), Some(130), "{signal}: {}", stderr(&o));
        assert!(stderr(&o).contains("interrupted"), "{}", stderr(&o));
        assert!(stderr(&o).contains("removed"), "{}", stderr(&o));
        assert!(
            output_leftovers(&out).is_empty(),
            "{signal}: {:?}",
            output_leftovers(&out)
        );
    }

    // A second SIGINT right after the first quits at once: the temporary folder is removed
    // before the exit.
    let out3 = dir.path().join("out3");
    let mut child = interp_from_stdin(&out3, &["--factor", "6"]);
    let mut stdin = child.stdin.take().unwrap();
    let data = demo_y4m(60);
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&data);
    });
    let start = Instant::now();
    while finished_names(&out3) == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "outputs never appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    for _ in 0..2 {
        Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .unwrap();
        std::thread::sleep(Duration::from_millis(30));
    }
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(
        output_leftovers(&out3).is_empty(),
        "{:?}",
        output_leftovers(&out3)
    );

    // Under load: frames stream in while SIGINT arrives mid-run; nothing is left.
    let out2 = dir.path().join("out2");
    let mut child = interp_from_stdin(&out2, &["--factor", "6"]);
    let mut stdin = child.stdin.take().unwrap();
    let data = demo_y4m(60);
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&data); // fails with a broken pipe once brushflow is gone
    });
    let start = Instant::now();
    while finished_names(&out2) == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "outputs never appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert_ne!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        output_leftovers(&out2).is_empty(),
        "{:?}",
        output_leftovers(&out2)
    );
}

#[test]
fn bad_inputs_exit_non_zero_with_a_message_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("empty")).unwrap();
    std::fs::create_dir(d.join("mixed")).unwrap();
    image::RgbImage::new(8, 6)
        .save(d.join("mixed/1.png"))
        .unwrap();
    image::RgbImage::new(8, 7)
        .save(d.join("mixed/2.png"))
        .unwrap();
    std::fs::create_dir(d.join("corrupt")).unwrap();
    image::RgbImage::new(8, 6)
        .save(d.join("corrupt/1.png"))
        .unwrap();
    std::fs::write(d.join("corrupt/2.png"), b"\x89PNG\r\n\x1a\n broken").unwrap();
    std::fs::write(d.join("badsig.y4m"), b"YUV4MPEG3 W4 H4 F25:1\n").unwrap();
    std::fs::write(d.join("nofps.y4m"), b"YUV4MPEG2 W4 H4\n").unwrap();
    std::fs::write(
        d.join("bomb.y4m"),
        b"YUV4MPEG2 W99999999 H99999999 F25:1\nFRAME\n",
    )
    .unwrap();
    let mut trunc = demo_y4m(3);
    trunc.truncate(trunc.len() - 1000);
    std::fs::write(d.join("trunc.y4m"), &trunc).unwrap();
    for (input, output, want) in [
        ("missing_folder", "o1", "missing_folder"),
        ("empty", "o2", "no image files"),
        ("mixed", "o3", "2.png is 8x7"),
        ("corrupt", "o4", "2.png"),
        ("badsig.y4m", "o5.y4m", "YUV4MPEG2"),
        ("nofps.y4m", "o6.y4m", "F (frame rate)"),
        ("bomb.y4m", "o7.y4m", "over the limit"),
        ("trunc.y4m", "o8.y4m", "frame 2"),
        ("mixed", "mixed/out", "overwrite the input"),
    ] {
        let o = run_in(d, &["interp", "-q", "--input", input, "--output", output]);
        assert_eq!(o.status.code(), Some(1), "{input}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.starts_with("error: ") && e.contains(want), "{input}: {e}");
        assert!(!e.contains("panicked"), "{input}: {e}");
        if !output.starts_with("mixed") {
            // Outputs are all or nothing: no file, no folder, no temporary.
            assert!(!d.join(output).exists(), "{input}: {output} left behind");
        }
        listing(d);
    }
    // A single image file name is not a place for a stream of frames.
    let o = run_in(d, &["interp", "-q", "--output", "frames.png"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("folder"), "{}", stderr(&o));
    assert!(!d.join("frames.png").exists());
    // Bad timing values are refused before any work.
    for args in [["--factor", "0"], ["--fps", "0"], ["--fps", "abc"]] {
        let o = run_in(d, &["interp", "-q", "--output", "o9", args[0], args[1]]);
        assert!(!o.status.success(), "{args:?}");
        assert!(!d.join("o9").exists());
    }
    // The truncated y4m to PNG: the frames before the bad one are not delivered either (the
    // folder would look like a finished, shorter conversion).
    let o = run_in(
        d,
        &["interp", "-q", "--input", "trunc.y4m", "--output", "o10"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(!d.join("o10").exists());
    listing(d);
}

/// Regression: with an idle stdin (the writer keeps it open and sends nothing more), a closed
/// output pipe must still end the run (exit 0) instead of waiting for input forever.
#[test]
fn closed_output_pipe_with_idle_stdin_still_ends() {
    let mut child = Command::new(BIN)
        .args(["interp", "--input", "-", "--output", "-", "--factor", "4"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(&demo_y4m(4)).unwrap();
    stdin.flush().unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut buf = vec![0u8; 1000];
    out.read_exact(&mut buf).unwrap();
    drop(out);
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("brushflow kept running after its output closed");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    drop(stdin);
    assert!(status.success(), "exit {status:?}");
}

/// Gray and alpha inputs are converted with a warning that says so (not silently); 16-bit
/// frames stay 16-bit (no warning, a 16-bit PNG out).
#[test]
fn conversions_are_announced() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("in")).unwrap();
    image::RgbaImage::from_fn(8, 6, |x, _| image::Rgba([9, 9, 9, (x * 30) as u8]))
        .save(d.join("in/1.png"))
        .unwrap();
    image::GrayImage::new(8, 6)
        .save(d.join("in/2.png"))
        .unwrap();
    image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::new(8, 6)
        .save(d.join("in/3.png"))
        .unwrap();
    let o = run_in(d, &["interp", "--input", "in", "--output", "out"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    for want in ["alpha channel kept aside", "gray converted to RGB"] {
        assert!(e.contains(want), "missing warning {want:?}: {e}");
    }
    assert!(!e.contains("more than 8 bits"), "{e}");
    assert_eq!(all_pngs_complete(&d.join("out")), 5);
    let last = image::open(d.join("out/000005.png")).unwrap();
    assert_eq!(last.color(), image::ColorType::Rgb16);
    // -q silences them.
    let o = run_in(d, &["interp", "-q", "--input", "in", "--output", "out2"]);
    assert!(
        o.status.success() && stderr(&o).is_empty(),
        "{}",
        stderr(&o)
    );
}
