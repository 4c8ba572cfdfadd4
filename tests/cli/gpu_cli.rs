//! `--backend` on the command line: with no adapter at all (the Vulkan loader pointed at no
//! driver) `auto` runs the CPU path after one line saying so and `gpu` is a clear error; with
//! the installed driver `--backend gpu` writes the same in-between as `--backend cpu`; and
//! `brushflow devices` lists the adapters.

use crate::support::gpu as gpu_support;

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_brushflow");

fn pair_args(dev: &std::path::Path, out: &std::path::Path, backend: &str) -> Vec<String> {
    let t = dev.join("triplets/anim_bbb_f0011");
    vec![
        "interp".into(),
        "--pair".into(),
        t.join("frame1.png").display().to_string(),
        t.join("frame3.png").display().to_string(),
        "--output".into(),
        out.display().to_string(),
        "--quality".into(),
        "fast".into(),
        "--backend".into(),
        backend.into(),
    ]
}

/// A command that sees no Vulkan driver (both loader variables: older and newer loaders).
fn no_driver(args: &[String]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .unwrap()
}

#[cfg(target_os = "linux")]
#[test]
fn no_adapter_auto_falls_back_with_one_line_and_gpu_is_an_error() {
    let dev = require_dev!();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("mid.png");
    let o = no_driver(&pair_args(&dev, &out, "auto"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(out.is_file());
    assert_eq!(
        err.matches("using the CPU path").count(),
        1,
        "expected one fallback line, got: {err}"
    );
    let o = no_driver(&pair_args(&dev, &tmp.path().join("x.png"), "gpu"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("--backend gpu") && err.contains("adapter"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // A bad value is refused by the parser.
    let o = Command::new(BIN)
        .args(pair_args(&dev, &out, "tpu"))
        .output()
        .unwrap();
    assert!(!o.status.success());
}

#[test]
fn backend_gpu_writes_the_cpu_in_between() {
    let dev = require_dev!();
    let _gpu = require_gpu!();
    let tmp = tempfile::tempdir().unwrap();
    let (oc, og) = (tmp.path().join("cpu.png"), tmp.path().join("gpu.png"));
    for (o, b) in [(&oc, "cpu"), (&og, "gpu")] {
        let r = Command::new(BIN)
            .args(pair_args(&dev, o, b))
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    }
    let (a, b) = (gpu_support::load(&oc), gpu_support::load(&og));
    // After 8-bit rounding a sub-level difference can flip one level.
    let (mx, mean) = gpu_support::diff_levels(&a, &b);
    eprintln!("interp --pair cpu vs gpu: max {mx} levels, mean {mean}");
    assert!(mx <= 1.0 + 1e-3 && mean < 0.1);
}

#[test]
fn devices_lists_gpu_adapters() {
    let _gpu = require_gpu!();
    let o = Command::new(BIN).arg("devices").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.lines().any(|l| l.starts_with("gpu\t")), "{s}");
}
