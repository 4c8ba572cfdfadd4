//! Faults while writing (issue 22): a full disk (a per-file size limit, `RLIMIT_FSIZE`, with SIGXFSZ
//! ignored so that writes fail with EFBIG instead of killing the process) gives one clear error
//! and leaves nothing under the output name; an ffmpeg encoder that dies is reported with what
//! it printed, and its half-written file is removed; a memory limit (`RLIMIT_AS`) too small for
//! the frame size is refused before the run starts, naming the need and the limit.

use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};

use crate::support::cli::{leftovers, scratch, BIN};

/// A y4m stream of `frames` 4:2:0 frames of `w` x `h` with some texture (so PNGs do not
/// compress to nothing).
fn y4m(w: usize, h: usize, frames: usize) -> Vec<u8> {
    let mut v = format!("YUV4MPEG2 W{w} H{h} F25:1 Ip A1:1 C420jpeg\n").into_bytes();
    let mut s = 12345u32;
    for _ in 0..frames {
        v.extend_from_slice(b"FRAME\n");
        for _ in 0..w * h * 3 / 2 {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            v.push((s >> 24) as u8);
        }
    }
    v
}

/// `brushflow interp` of `input` to `output` with files limited to `limit` bytes.
fn interp_with_file_limit(input: &Path, output: &Path, limit: u64) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(["interp", "-q", "--method", "blend", "-i"])
        .arg(input)
        .arg("-o")
        .arg(output)
        .stdin(Stdio::null());
    // SAFETY: between fork and exec only async-signal-safe calls (setrlimit, signal) are made.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    cmd.output().unwrap()
}

#[test]
fn a_full_disk_is_one_clear_error_and_leaves_no_output() {
    let root = scratch("disk_full");
    let input = root.join("in.y4m");
    std::fs::write(&input, y4m(96, 64, 8)).unwrap();
    // The limit is per file: 4 KB is less than one 96x64 PNG of noise (about 18 KB); the y4m
    // output (15 frames of 9 KB) fills 40 KB after four.
    for (out_name, limit) in [("frames", 4 << 10), ("video.y4m", 40 << 10)] {
        let out = root.join(out_name);
        let o = interp_with_file_limit(&input, &out, limit);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{out_name}: {err}");
        assert!(
            err.contains("File too large") || err.contains("os error 27"),
            "{out_name}: the cause is not named: {err}"
        );
        assert_eq!(
            err.matches("error:").count(),
            1,
            "{out_name}: one error, not a cascade: {err}"
        );
        assert!(!err.contains("panicked"), "{out_name}: {err}");
        assert!(
            leftovers(&root, out_name).is_empty(),
            "{out_name}: left {:?}",
            leftovers(&root, out_name)
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_dying_ffmpeg_is_reported_with_what_it_printed() {
    let root = scratch("dead_ffmpeg");
    let input = root.join("in.y4m");
    std::fs::write(&input, y4m(64, 48, 6)).unwrap();
    // An "ffmpeg" that reads a little of its input, says why it stops, and dies.
    let bin = root.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let fake = bin.join("ffmpeg");
    std::fs::write(
        &fake,
        "#!/bin/sh\nhead -c 1000 >/dev/null\necho 'fake encoder: simulated crash at frame 1' >&2\nexit 3\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = root.join("out.mkv");
    let o = Command::new(BIN)
        .args(["interp", "-q", "--method", "blend", "-i"])
        .arg(&input)
        .arg("-o")
        .arg(&out)
        .env("PATH", path)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("simulated crash at frame 1"),
        "ffmpeg's own words are not in the error: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        leftovers(&root, "out.mkv").is_empty(),
        "left {:?}",
        leftovers(&root, "out.mkv")
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// `brushflow ARGS` with the address space limited to `limit` bytes (`RLIMIT_AS`, as
/// `prlimit --as=` or `ulimit -v` set it).
fn with_address_space_limit(args: &[&str], limit: u64) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(args).stdin(Stdio::null());
    // SAFETY: between fork and exec only an async-signal-safe call (setrlimit) is made.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().unwrap()
}

#[test]
fn a_memory_limit_too_small_for_the_frame_size_is_refused_up_front() {
    let root = scratch("memory_limit");
    // A 4K stream header (its frames are never read: the check comes first).
    let big = root.join("uhd.y4m");
    std::fs::write(
        &big,
        b"YUV4MPEG2 W3840 H2160 F30:1 Ip A1:1 C420jpeg\nFRAME\n".as_slice(),
    )
    .unwrap();
    let small = root.join("small.y4m");
    std::fs::write(&small, y4m(64, 48, 4)).unwrap();
    let limit = 1536u64 << 20;
    for cmd in ["live", "interp"] {
        let out = root.join(format!("{cmd}.y4m"));
        let args = [
            cmd,
            "-q",
            "--backend",
            "cpu",
            "-i",
            big.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        let o = with_address_space_limit(&args, limit);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{cmd}: {err}");
        assert!(!err.contains("panicked"), "{cmd}: {err}");
        for want in [
            "uhd.y4m",
            "3840x2160",
            "need about",
            "RLIMIT_AS",
            "1536 MiB",
        ] {
            assert!(err.contains(want), "{cmd}: `{want}` missing: {err}");
        }
        assert!(leftovers(&root, &format!("{cmd}.y4m")).is_empty(), "{cmd}");
        // Frames that fit run under the same limit.
        let args = [
            cmd,
            "-q",
            "--backend",
            "cpu",
            "-i",
            small.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        let o = with_address_space_limit(&args, limit);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{cmd} on 64x48 under the limit: {err}");
        assert!(out.is_file(), "{cmd}");
    }
    let _ = std::fs::remove_dir_all(&root);
}
