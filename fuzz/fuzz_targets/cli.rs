//! The command line's value parsers: frame rates (`--fps`, `--input-fps`, `--fps-in`: N, N/D,
//! N:D or a decimal) and what is computed from them (output rates, times, frame counts), sizes
//! (`--size WxH`, `--format FOURCC`), lists (`--ablate a,b`) and names (`--method`,
//! `--backend`). The input is UTF-8 text; its first line and the rest are two values.
#![no_main]

use brushflow::frame::Rational;
use brushflow::io::v4l2::CaptureOptions;
use brushflow::pipeline::timing::Timing;
use brushflow::synth::Ablate;
use libfuzzer_sys::fuzz_target;

fn rate_uses(r: Rational, q: Rational) {
    let _ = format!("{r}");
    let _ = (r.to_f64(), r.is_zero(), r.cmp(&q), r.recip());
    if !r.is_zero() {
        let _ = (r.floor(), r.ceil());
    }
    let _ = (
        r.checked_add(q),
        r.checked_sub(q),
        r.checked_mul(q),
        r.checked_div(q),
    );
    let timing = Timing::Fps(r);
    if timing.validate().is_ok() {
        let _ = timing.output_rate(q);
    }
    for k in [1u32, 2, 3, 1000] {
        let _ = Timing::Factor(k).output_rate(r);
    }
    // Presentation times of frame n as the sources compute them.
    for n in [0u64, 1, 1 << 20, u64::MAX] {
        let _ = Rational::from_int(n).checked_div(r);
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let (a, b) = s.split_once('\n').unwrap_or((s, s));
    if let (Some(r), Some(q)) = (Rational::parse(a), Rational::parse(b)) {
        rate_uses(r, q);
    }
    let _ = CaptureOptions::parse(Some(a), Some(b));
    let _ = CaptureOptions::parse(Some(s), None);
    let _ = Ablate::parse(s);
    let _ = brushflow::MethodKind::parse(s);
    let _ = brushflow::gpu::Backend::parse(s);
});
