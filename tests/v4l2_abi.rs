//! The committed V4L2 bindings (vendor/v4l2-sys-mit) against the kernel headers of this machine:
//! a C probe compiled here prints `sizeof` and `offsetof` of the structs brushflow's capture
//! reaches through the `v4l` crate (query caps, get/set format, enumerate formats, stream
//! parameters, mmap buffers), and each must equal what Rust sees in the bindings. A wrong layout
//! would make every ioctl number and every buffer read wrong on a real camera, where no test of
//! this machine (no /dev/video*) could see it.
//!
//! Needs a C compiler (`cc`) and the kernel headers (`linux-libc-dev`); without them the test is
//! skipped with a printed reason, and fails under `CI=true`.

use std::mem::{align_of, offset_of, size_of};
use std::path::PathBuf;
use std::process::Command;
use v4l::v4l_sys::*;

/// (name as printed by the probe, Rust's value).
#[rustfmt::skip]
fn rust_layout() -> Vec<(&'static str, usize)> {
    macro_rules! layout {
        ($($ty:ident { $($field:ident),* }),* $(,)?) => {
            vec![$(
                (concat!("sizeof ", stringify!($ty)), size_of::<$ty>()),
                (concat!("alignof ", stringify!($ty)), align_of::<$ty>()),
                $((concat!("offsetof ", stringify!($ty), ".", stringify!($field)),
                   offset_of!($ty, $field)),)*
            )*]
        };
    }
    layout!(
        v4l2_capability { driver, card, bus_info, version, capabilities, device_caps, reserved },
        v4l2_pix_format { width, height, pixelformat, field, bytesperline, sizeimage,
                          colorspace, priv_, flags, quantization, xfer_func },
        v4l2_format { type_, fmt },
        v4l2_fmtdesc { index, type_, flags, description, pixelformat, mbus_code, reserved },
        v4l2_fract { numerator, denominator },
        v4l2_captureparm { capability, capturemode, timeperframe, extendedmode, readbuffers },
        v4l2_streamparm { type_, parm },
        v4l2_requestbuffers { count, type_, memory, capabilities, reserved },
        v4l2_timecode { type_, flags, frames, seconds, minutes, hours, userbits },
        v4l2_buffer { index, type_, bytesused, flags, field, timestamp, timecode, sequence,
                      memory, m, length, reserved2 },
    )
}

/// The same list in C, one `printf` per entry.
fn probe_source(entries: &[(&str, usize)]) -> String {
    let mut src = String::from(
        "#include <stddef.h>\n#include <stdio.h>\n#include <linux/videodev2.h>\nint main(void) {\n",
    );
    for (name, _) in entries {
        let mut words = name.splitn(2, ' ');
        let (what, arg) = (words.next().unwrap(), words.next().unwrap());
        let expr = match what {
            "sizeof" => format!("sizeof(struct {arg})"),
            "alignof" => format!("_Alignof(struct {arg})"),
            "offsetof" => {
                let (ty, field) = arg.split_once('.').unwrap();
                // bindgen renames C fields that are Rust keywords or reserved (`type`, `priv`).
                let field = field.trim_end_matches('_');
                format!("offsetof(struct {ty}, {field})")
            }
            _ => unreachable!(),
        };
        src.push_str(&format!("  printf(\"{name} %zu\\n\", (size_t)({expr}));\n"));
    }
    src.push_str("  return 0;\n}\n");
    src
}

fn skip(reason: &str) {
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but {reason} (.ci/run installs gcc and linux-libc-dev)");
    }
    let line = format!("SKIP: {reason} (apt-get install gcc linux-libc-dev); test skipped\n");
    let _ = std::io::Write::write_all(&mut std::io::stderr(), line.as_bytes());
}

#[test]
fn bindings_match_the_kernel_headers() {
    let entries = rust_layout();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("v4l2_abi");
    std::fs::create_dir_all(&dir).unwrap();
    let (src, exe) = (dir.join("probe.c"), dir.join("probe"));
    std::fs::write(&src, probe_source(&entries)).unwrap();
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let built = match Command::new(&cc).arg(&src).arg("-o").arg(&exe).output() {
        Err(e) => return skip(&format!("no C compiler `{cc}` ({e})")),
        Ok(out) => out,
    };
    if !built.status.success() {
        let stderr = String::from_utf8_lossy(&built.stderr);
        if stderr.contains("videodev2.h") && stderr.contains("No such file") {
            return skip("the kernel headers (linux/videodev2.h) are not installed");
        }
        panic!("the C probe did not compile:\n{stderr}");
    }
    let out = Command::new(&exe).output().expect("run the C probe");
    assert!(out.status.success(), "the C probe failed");
    let printed = String::from_utf8(out.stdout).unwrap();
    let c: std::collections::HashMap<&str, usize> = printed
        .lines()
        .map(|l| {
            let (k, v) = l.rsplit_once(' ').unwrap();
            (k, v.parse().unwrap())
        })
        .collect();
    let mismatches: Vec<String> = entries
        .iter()
        .filter(|(name, rust)| c[name] != *rust)
        .map(|(name, rust)| format!("{name}: C {} vs Rust {rust}", c[name]))
        .collect();
    assert!(
        mismatches.is_empty(),
        "vendor/v4l2-sys-mit disagrees with linux/videodev2.h (regenerate with \
         tools/gen_v4l2_bindings.sh):\n{}",
        mismatches.join("\n")
    );
    eprintln!(
        "v4l2_abi: {} sizes, alignments and offsets equal the kernel headers'",
        entries.len()
    );
}
