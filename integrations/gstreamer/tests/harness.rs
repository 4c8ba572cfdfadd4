//! `brushflowinterp` under gstreamer-check's Harness (and gst-inspect-1.0): frame counts and
//! timestamps, source frames bit-exact, in-betweens equal to the library's (and, when the
//! binary is built, `brushflow interp`'s), I420 / RGBA / strided input, DISCONT, EOS drain,
//! the LATENCY answer, QoS stepping the ladder down, and refused settings as bus errors.
//!
//! Needs GStreamer 1.22 with gstreamer1.0-tools and gstreamer1.0-plugins-base: a test that
//! lacks them prints one line saying so and passes, except under `CI=true`, where it fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Once;

use brushflow::frame::{Chroma, Frame, Matrix, Range, Rational, YuvFormat, YuvPlanes};
use brushflow::interp::{
    InterpOptions, Interpolator, MethodKind, MethodSpec, Push, Quality, Timing,
};
use brushflow::io::demo::demo_source;
use brushflow::io::y4m::{rgb_to_yuv, yuv_to_rgb};
use brushflow::pipeline::{DedupOptions, Timeline};
use gst::prelude::*;
use gst_check::Harness;

const W: usize = 320;
const H: usize = 320;
const MS40: u64 = 40_000_000;

/// GStreamer and the elements a test needs, or a printed reason to skip (a failure in CI).
fn ready(elements: &[&str]) -> bool {
    static INIT: Once = Once::new();
    let mut ok = true;
    INIT.call_once(|| {
        if gst::init().is_err() {
            ok = false;
            return;
        }
        gstbrushflow::plugin_register_static().expect("register the plugin");
    });
    let missing: Vec<&str> = if ok && gst::init().is_ok() {
        elements
            .iter()
            .copied()
            .filter(|e| gst::ElementFactory::find(e).is_none())
            .collect()
    } else {
        vec!["GStreamer itself"]
    };
    if missing.is_empty() {
        return true;
    }
    let msg = format!(
        "skipped: GStreamer elements missing: {} (apt-get install gstreamer1.0-plugins-base \
         gstreamer1.0-plugins-good gstreamer1.0-tools)",
        missing.join(", ")
    );
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{msg} (CI=true: a failure)");
    }
    eprintln!("{msg}");
    false
}

fn demo_frames() -> Vec<Frame> {
    demo_source()
        .unwrap()
        .map(|f| f.unwrap())
        .enumerate()
        .map(|(i, mut f)| {
            // At 25 fps (the demo's own rate is 12; t = 0.5 either way).
            f.pts = Rational::new(i as u64, 25).unwrap();
            f
        })
        .collect()
}

/// The element's default method, as InterpOptions (what `brushflow interp --backend cpu` runs).
fn reference_opts() -> InterpOptions {
    InterpOptions {
        method: MethodSpec {
            quiet: true,
            ..MethodSpec::new(MethodKind::Composite, Quality::Balanced)
                .on(brushflow::gpu::Backend::Cpu)
        },
        timing: Timing::Factor(2),
        timeline: Timeline {
            dedup: Some(DedupOptions::default()),
            ..Timeline::default()
        },
        ..InterpOptions::default()
    }
}

/// All outputs of the library's Interpolator over `frames` at factor 2.
fn reference(frames: &[Frame]) -> Vec<Frame> {
    reference_with(&reference_opts(), frames)
}

/// [`reference`] with the method `kind` (balanced, CPU) instead of the element's default.
fn reference_of(kind: MethodKind, frames: &[Frame]) -> Vec<Frame> {
    let mut opts = reference_opts();
    opts.method = MethodSpec {
        quiet: true,
        ..MethodSpec::new(kind, Quality::Balanced).on(brushflow::gpu::Backend::Cpu)
    };
    reference_with(&opts, frames)
}

/// All outputs of the library's Interpolator with `opts` over `frames` (timed at 25 fps).
fn reference_with(opts: &InterpOptions, frames: &[Frame]) -> Vec<Frame> {
    let mut interp = Interpolator::new(opts, Rational::from_int(25)).unwrap();
    let mut out = Vec::new();
    for f in frames {
        let mut f = f.clone();
        while let Push::Full(back) = interp.push(f).unwrap() {
            f = back;
            out.extend(interp.pull().unwrap());
        }
        while let Some(o) = interp.try_pull().unwrap() {
            out.push(o);
        }
    }
    interp.finish();
    while let Some(o) = interp.pull().unwrap() {
        out.push(o);
    }
    out
}

fn rgb_bytes(f: &Frame) -> Vec<u8> {
    f.rgb.as_raw().clone()
}

fn rgba_bytes(f: &Frame) -> Vec<u8> {
    let a = f.alpha.as_ref().map(|a| a.as_raw().clone());
    f.rgb
        .as_raw()
        .chunks_exact(3)
        .enumerate()
        .flat_map(|(i, p)| [p[0], p[1], p[2], a.as_ref().map_or(255, |a| a[i])])
        .collect()
}

fn i420_format() -> YuvFormat {
    // GStreamer's defaults for I420 at this size: BT.601, limited range, MPEG-2 siting.
    YuvFormat {
        width: W,
        height: H,
        chroma: Chroma::C420Mpeg2,
        matrix: Matrix::Bt601,
        range: Range::Limited,
    }
}

fn buffer(data: Vec<u8>, i: u64) -> gst::Buffer {
    let mut b = gst::Buffer::from_mut_slice(data);
    {
        let b = b.get_mut().unwrap();
        b.set_pts(gst::ClockTime::from_nseconds(i * MS40));
        b.set_duration(gst::ClockTime::from_nseconds(MS40));
    }
    b
}

/// Buffer `i` of a stream at one frame in 2 s (a source interval no level misses even on a
/// loaded machine).
fn every_2s(data: Vec<u8>, i: u64) -> gst::Buffer {
    let mut b = buffer(data, 0);
    {
        let m = b.get_mut().unwrap();
        m.set_pts(gst::ClockTime::from_seconds(2 * i));
        m.set_duration(gst::ClockTime::from_seconds(2));
    }
    b
}

/// A QoS event from downstream: late by 30 ms at 6 s.
fn late_30ms() -> gst::Event {
    gst::event::Qos::new(
        gst::QOSType::Underflow,
        1.5,
        30_000_000,
        gst::ClockTime::from_seconds(6),
    )
}

fn harness(caps: &str, props: &[(&str, &str)]) -> Harness {
    let mut h = Harness::new("brushflowinterp");
    {
        let e = h.element().unwrap();
        for (k, v) in props {
            e.set_property_from_str(k, v);
        }
    }
    h.set_src_caps_str(caps);
    h
}

fn pull_all(h: &mut Harness) -> Vec<gst::Buffer> {
    let mut out = Vec::new();
    while let Some(b) = h.try_pull() {
        out.push(b);
    }
    out
}

fn bytes(b: &gst::Buffer) -> Vec<u8> {
    b.map_readable().unwrap().as_slice().to_vec()
}

fn stats(h: &Harness) -> gst::Structure {
    h.element().unwrap().property::<gst::Structure>("stats")
}

fn rgb_caps(format: &str) -> String {
    format!("video/x-raw,format={format},width={W},height={H},framerate=25/1")
}

/// PTS in ms of each buffer.
fn pts_ms(out: &[gst::Buffer]) -> Vec<u64> {
    out.iter().map(|b| b.pts().unwrap().mseconds()).collect()
}

/// The built cdylib's folder (target/<profile>, next to this test's deps/ folder).
fn plugin_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let deps = exe.parent()?;
    let found = [deps.parent()?, deps]
        .into_iter()
        .find(|d| d.join("libgstbrushflow.so").exists())
        .map(Path::to_path_buf);
    found
}

#[test]
fn gst_inspect_lists_the_element_and_its_properties() {
    if !ready(&[]) {
        return;
    }
    // `cargo test` builds the library as an rlib only: the plugin file comes from `cargo build`.
    let Some(dir) = plugin_dir() else {
        panic!("libgstbrushflow.so not found: run `cargo build --release -p brushflow-gst` first");
    };
    let registry = tempfile::NamedTempFile::new().unwrap();
    let out = match Command::new("gst-inspect-1.0")
        .arg("brushflowinterp")
        .env("GST_PLUGIN_PATH", &dir)
        .env("GST_REGISTRY", registry.path())
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            let msg = format!(
                "skipped: gst-inspect-1.0 not runnable ({e}): apt-get install gstreamer1.0-tools"
            );
            assert!(std::env::var("CI").as_deref() != Ok("true"), "{msg}");
            eprintln!("{msg}");
            return;
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "gst-inspect-1.0 failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [
        "brushflowinterp",
        "method",
        "quality",
        "backend",
        "factor",
        "budget-ms",
        "dedup",
        "level",
        "stats",
        "GstBrushflowMethod",
        "GstBrushflowLevel",
        "composite-half",
        "composite",
        "I420",
        "NV12",
        "RGBA",
    ] {
        assert!(
            text.contains(want),
            "gst-inspect output lacks {want:?}:\n{text}"
        );
    }
}

#[test]
fn demo_12_frames_at_factor_2_give_23_with_sources_bit_exact_and_interp_inbetweens() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let expected = reference(&frames);
    assert_eq!(expected.len(), 23);
    let mut h = harness(&rgb_caps("RGB"), &[]);
    for (i, f) in frames.iter().enumerate() {
        h.push(buffer(rgb_bytes(f), i as u64)).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    assert_eq!(out.len(), 23, "12 frames at factor 2");
    let caps = h.sinkpad().unwrap().current_caps().unwrap();
    let s = caps.structure(0).unwrap();
    assert_eq!(
        s.get::<gst::Fraction>("framerate").unwrap(),
        gst::Fraction::new(50, 1)
    );
    assert_eq!(pts_ms(&out), (0..23).map(|k| k * 20).collect::<Vec<_>>());
    for (k, b) in out.iter().enumerate() {
        let want = if k == 22 { 40 } else { 20 };
        assert_eq!(
            b.duration().unwrap().mseconds(),
            want,
            "duration of output {k}"
        );
        if k % 2 == 0 {
            assert_eq!(
                bytes(b),
                rgb_bytes(&frames[k / 2]),
                "output {k} is source {}",
                k / 2
            );
        } else {
            assert_eq!(bytes(b), rgb_bytes(&expected[k]), "in-between {k}");
        }
    }
    // The stream is as long as the input: 12 x 40 ms.
    let last = out.last().unwrap();
    assert_eq!(
        (last.pts().unwrap() + last.duration().unwrap()).mseconds(),
        480
    );
    let st = stats(&h);
    assert_eq!(st.get::<u64>("frames-in").unwrap(), 12);
    assert_eq!(st.get::<u64>("frames-out").unwrap(), 23);

    // And the command line's own in-betweens, when its binary is built beside this test.
    let bin = plugin_dir()
        .map(|d| d.join("brushflow"))
        .filter(|b| b.exists());
    match bin {
        None => {
            eprintln!("note: target/release/brushflow not built: compared with the library only")
        }
        Some(bin) => {
            let dir = tempfile::tempdir().unwrap();
            let dest = dir.path().join("out");
            let st = Command::new(&bin)
                .args([
                    "interp",
                    "--factor",
                    "2",
                    "--backend",
                    "cpu",
                    "-q",
                    "--output",
                ])
                .arg(&dest)
                .status()
                .unwrap();
            assert!(st.success());
            let mut names: Vec<PathBuf> = std::fs::read_dir(&dest)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            names.sort();
            assert_eq!(names.len(), 23);
            for k in (1..23).step_by(2) {
                let img = image::open(&names[k]).unwrap().to_rgb8();
                assert_eq!(
                    bytes(&out[k]),
                    img.into_raw(),
                    "in-between {k} vs brushflow interp"
                );
            }
        }
    }
}

#[test]
fn i420_sources_pass_bit_exact_and_inbetweens_are_the_library_s() {
    if !ready(&[]) {
        return;
    }
    let fmt = i420_format();
    let planes: Vec<YuvPlanes> = demo_frames()[..4]
        .iter()
        .map(|f| rgb_to_yuv(&f.rgb, fmt))
        .collect();
    // What the element sees: the YUV decoded with the caps' matrix and range.
    let frames: Vec<Frame> = planes
        .iter()
        .enumerate()
        .map(|(i, p)| {
            Frame::new(
                i as u64,
                Rational::new(i as u64, 25).unwrap(),
                yuv_to_rgb(p),
            )
        })
        .collect();
    let expected = reference(&frames);
    let mut h = harness(
        &format!("video/x-raw,format=I420,width={W},height={H},framerate=25/1,colorimetry=bt601,chroma-site=mpeg2"),
        &[],
    );
    for (i, p) in planes.iter().enumerate() {
        h.push(buffer(p.data.clone(), i as u64)).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    assert_eq!(out.len(), 7);
    for (k, b) in out.iter().enumerate() {
        if k % 2 == 0 {
            assert_eq!(
                bytes(b),
                planes[k / 2].data,
                "I420 source {} bit-exact",
                k / 2
            );
        } else {
            let want = rgb_to_yuv(&expected[k].rgb, fmt);
            assert_eq!(bytes(b), want.data, "I420 in-between {k}");
        }
    }
}

#[test]
fn rgba_keeps_alpha_and_strided_input_is_read_through_its_video_meta() {
    if !ready(&[]) {
        return;
    }
    // An RGBA sprite: the demo's colour with a soft round alpha.
    let frames: Vec<Frame> = demo_frames()[..3]
        .iter()
        .map(|f| {
            let mut f = f.clone();
            let a = image::GrayImage::from_fn(W as u32, H as u32, |x, y| {
                let d = ((x as f32 - 160.0).powi(2) + (y as f32 - 150.0).powi(2)).sqrt();
                image::Luma([(255.0 * (1.0 - (d - 100.0) / 20.0).clamp(0.0, 1.0)) as u8])
            });
            f.alpha = Some(std::sync::Arc::new(a));
            f
        })
        .collect();
    let expected = reference(&frames);
    // Rows padded to 1300 bytes (320 x 4 = 1280), described by a GstVideoMeta.
    let stride = 1300usize;
    let mut h = harness(&rgb_caps("RGBA"), &[]);
    let mut inputs = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let tight = rgba_bytes(f);
        let mut padded = vec![7u8; stride * H];
        for y in 0..H {
            padded[y * stride..y * stride + W * 4]
                .copy_from_slice(&tight[y * W * 4..(y + 1) * W * 4]);
        }
        let mut b = buffer(padded.clone(), i as u64);
        gst_video::VideoMeta::add_full(
            b.get_mut().unwrap(),
            gst_video::VideoFrameFlags::empty(),
            gst_video::VideoFormat::Rgba,
            W as u32,
            H as u32,
            &[0],
            &[stride as i32],
        )
        .unwrap();
        inputs.push(padded);
        h.push(b).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    assert_eq!(out.len(), 5);
    for (k, b) in out.iter().enumerate() {
        if k % 2 == 0 {
            assert_eq!(
                bytes(b),
                inputs[k / 2],
                "RGBA source {} bit-exact (padding too)",
                k / 2
            );
        } else {
            let got = bytes(b);
            assert_eq!(got, rgba_bytes(&expected[k]), "RGBA in-between {k}");
            // The alpha went through: the corner is transparent, the centre opaque.
            assert_eq!(got[3], 0);
            assert_eq!(got[(150 * W + 160) * 4 + 3], 255);
        }
    }
}

#[test]
fn a_discont_restarts_without_blending_across_it() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("method", "blend")]);
    for (i, f) in frames[..8].iter().enumerate() {
        let mut b = buffer(rgb_bytes(f), i as u64);
        if i == 4 {
            b.get_mut().unwrap().set_flags(gst::BufferFlags::DISCONT);
        }
        h.push(b).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    // 4 + 4 frames, 3 + 3 in-betweens, none between frames 3 and 4.
    assert_eq!(out.len(), 14);
    assert_eq!(
        pts_ms(&out),
        vec![0, 20, 40, 60, 80, 100, 120, 160, 180, 200, 220, 240, 260, 280]
    );
    // Frame 3 keeps its own 40 ms; frame 4 starts the new stream, marked DISCONT.
    assert_eq!(out[6].duration().unwrap().mseconds(), 40);
    assert_eq!(bytes(&out[6]), rgb_bytes(&frames[3]));
    assert_eq!(bytes(&out[7]), rgb_bytes(&frames[4]));
    assert!(out[7].flags().contains(gst::BufferFlags::DISCONT));
    assert!(!out[5].flags().contains(gst::BufferFlags::DISCONT));
    assert_eq!(
        stats(&h).get::<u64>("restarts").unwrap(),
        2,
        "the DISCONT and the EOS"
    );
}

#[test]
fn eos_drains_what_is_in_flight() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("method", "blend")]);
    for (i, f) in frames[..3].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), i as u64)).unwrap();
    }
    // The newest frame's output waits for the next input (or EOS, to know its duration).
    let before = pull_all(&mut h);
    assert!(before.len() < 5, "{} outputs before EOS", before.len());
    assert!(h.push_event(gst::event::Eos::new()));
    let after = pull_all(&mut h);
    assert_eq!(before.len() + after.len(), 5);
    let all: Vec<gst::Buffer> = before.into_iter().chain(after).collect();
    assert_eq!(pts_ms(&all), vec![0, 20, 40, 60, 80]);
    assert_eq!(all[4].duration().unwrap().mseconds(), 40);
    let mut saw_eos = false;
    while let Some(e) = h.try_pull_event() {
        saw_eos |= e.type_() == gst::EventType::Eos;
    }
    assert!(saw_eos, "EOS went downstream after the frames");
}

#[test]
fn latency_query_answers_one_source_frame_plus_the_budget() {
    if !ready(&[]) {
        return;
    }
    let mut h = harness(&rgb_caps("RGB"), &[("budget-ms", "66")]);
    h.set_upstream_latency(gst::ClockTime::from_mseconds(10));
    let latency = h.query_latency().expect("a latency answer");
    assert_eq!(latency, gst::ClockTime::from_mseconds(10 + 40 + 66));
}

#[test]
fn a_qos_event_steps_the_ladder_down() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    // A budget and a source interval (one frame in 2 s) no level misses even on a loaded
    // machine: only the QoS event can make the controller step.
    let caps = format!("video/x-raw,format=RGB,width={W},height={H},framerate=1/2");
    let mut h = harness(&caps, &[("budget-ms", "20000"), ("quality", "balanced")]);
    for (i, f) in frames[..4].iter().enumerate() {
        h.push(every_2s(rgb_bytes(f), i as u64)).unwrap();
    }
    let s0 = stats(&h);
    assert_eq!(
        s0.get::<&str>("level").unwrap(),
        "composite-balanced",
        "{s0}"
    );
    let down0 = s0.get::<u64>("steps-down").unwrap();
    assert!(h.push_upstream_event(late_30ms()));
    for (i, f) in frames[4..7].iter().enumerate() {
        h.push(every_2s(rgb_bytes(f), 4 + i as u64)).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let s1 = stats(&h);
    assert_eq!(s1.get::<u64>("qos-hints").unwrap(), 1, "{s1}");
    assert!(s1.get::<u64>("steps-down").unwrap() > down0, "{s1}");
    let levels = s1.get::<gst::Structure>("levels").unwrap();
    assert!(levels.get::<u64>("composite-fast").unwrap_or(0) > 0, "{s1}");
    assert_eq!(s1.get::<u64>("deadline-misses").unwrap(), 0, "{s1}");
    assert_eq!(pull_all(&mut h).len(), 13);
}

#[test]
fn an_unknown_enum_value_is_an_error_not_a_crash() {
    if !ready(&["videotestsrc", "fakesink"]) {
        return;
    }
    let err = gst::parse::launch(
        "videotestsrc num-buffers=2 ! brushflowinterp method=frobnicate ! fakesink",
    )
    .err()
    .expect("an unknown method is refused");
    assert!(err.to_string().contains("method"), "{err}");
}

#[test]
fn settings_the_library_refuses_fail_the_state_change_with_a_bus_error() {
    if !ready(&["videotestsrc", "fakesink"]) {
        return;
    }
    // The quality ladder has composite levels only: a budget with `warp` is refused.
    let p = gst::parse::launch(
        "videotestsrc num-buffers=2 ! brushflowinterp method=warp budget-ms=66 ! fakesink",
    )
    .unwrap()
    .downcast::<gst::Pipeline>()
    .unwrap();
    assert!(p.set_state(gst::State::Playing).is_err());
    let bus = p.bus().unwrap();
    let msg = bus
        .timed_pop_filtered(gst::ClockTime::from_seconds(5), &[gst::MessageType::Error])
        .expect("an error on the bus");
    let gst::MessageView::Error(e) = msg.view() else {
        unreachable!()
    };
    let text = e.error().to_string();
    assert!(text.contains("composite"), "{text}");
    p.set_state(gst::State::Null).unwrap();
}

#[test]
fn videotestsrc_through_the_element_to_fakesink_in_nv12() {
    if !ready(&["videotestsrc", "fakesink"]) {
        return;
    }
    let p = gst::parse::launch(
        "videotestsrc num-buffers=5 pattern=ball ! video/x-raw,format=NV12,width=96,height=64,framerate=30/1 \
         ! brushflowinterp name=bf method=blend ! video/x-raw,framerate=60/1 ! fakesink name=sink",
    )
    .unwrap()
    .downcast::<gst::Pipeline>()
    .unwrap();
    p.set_state(gst::State::Playing).unwrap();
    let bus = p.bus().unwrap();
    let msg = bus
        .timed_pop_filtered(
            gst::ClockTime::from_seconds(30),
            &[gst::MessageType::Eos, gst::MessageType::Error],
        )
        .expect("EOS");
    assert_eq!(msg.type_(), gst::MessageType::Eos, "{msg:?}");
    let bf = p.by_name("bf").unwrap();
    let st = bf.property::<gst::Structure>("stats");
    assert_eq!(st.get::<u64>("frames-in").unwrap(), 5);
    assert_eq!(st.get::<u64>("frames-out").unwrap(), 9);
    p.set_state(gst::State::Null).unwrap();
}

#[test]
fn factor_1_at_the_input_rate_is_passthrough() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("factor", "1")]);
    let inputs: Vec<gst::Buffer> = frames[..3]
        .iter()
        .enumerate()
        .map(|(i, f)| buffer(rgb_bytes(f), i as u64))
        .collect();
    for b in &inputs {
        h.push(b.clone()).unwrap();
    }
    // Passthrough: each buffer goes out at once (nothing is held for EOS).
    let out = pull_all(&mut h);
    assert_eq!(out.len(), 3);
    for (a, b) in out.iter().zip(&inputs) {
        assert_eq!(a.pts(), b.pts());
        assert_eq!(a.duration(), b.duration());
        assert_eq!(bytes(a), bytes(b));
    }
    assert_eq!(
        stats(&h).get::<u64>("frames-in").unwrap(),
        0,
        "nothing went through brushflow"
    );
}

#[test]
fn variable_rate_input_is_timed_by_its_pts() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let caps = format!("video/x-raw,format=RGB,width={W},height={H},framerate=0/1");
    let mut h = harness(&caps, &[("method", "blend")]);
    for (i, (pts, dur)) in [(0u64, 40u64), (40, 80), (120, 40)].into_iter().enumerate() {
        let mut b = buffer(rgb_bytes(&frames[i]), 0);
        let m = b.get_mut().unwrap();
        m.set_pts(gst::ClockTime::from_mseconds(pts));
        m.set_duration(gst::ClockTime::from_mseconds(dur));
        h.push(b).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    assert_eq!(
        pts_ms(&out),
        vec![0, 20, 40, 80, 120],
        "in-betweens at the middle of each step"
    );
    let caps = h.sinkpad().unwrap().current_caps().unwrap();
    let rate = caps
        .structure(0)
        .unwrap()
        .get::<gst::Fraction>("framerate")
        .unwrap();
    assert_eq!(rate, gst::Fraction::new(0, 1));
    // The last frame keeps its input's 40 ms.
    assert_eq!(out[4].duration().unwrap().mseconds(), 40);
}

#[test]
fn interlaced_caps_are_refused_with_a_message() {
    if !ready(&[]) {
        return;
    }
    let mut h = Harness::new("brushflowinterp");
    let bus = gst::Bus::new();
    h.element().unwrap().set_bus(Some(&bus));
    let caps: gst::Caps = format!(
        "video/x-raw,format=I420,width={W},height={H},framerate=25/1,interlace-mode=interleaved"
    )
    .parse()
    .unwrap();
    assert!(h.push_event(gst::event::StreamStart::new("interlaced")));
    // (A sticky event counts as pushed once stored on the pad, refused or not.)
    h.push_event(gst::event::Caps::new(&caps));
    let msg = bus
        .timed_pop_filtered(gst::ClockTime::from_seconds(5), &[gst::MessageType::Error])
        .expect("an error on the bus");
    let gst::MessageView::Error(e) = msg.view() else {
        unreachable!()
    };
    let text = e.error().to_string();
    assert!(
        text.contains("interlaced") && text.contains("deinterlace"),
        "{text}"
    );
}

#[test]
fn a_method_change_while_playing_takes_effect_at_the_next_pair() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("method", "blend")]);
    assert_eq!(
        h.element().unwrap().current_state(),
        gst::State::Playing,
        "the harness runs the element PLAYING"
    );
    for (i, f) in frames[..4].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), i as u64)).unwrap();
    }
    // Frame 3 is in; the pair (3, 4) is the next one.
    h.element()
        .unwrap()
        .set_property_from_str("method", "composite");
    for (i, f) in frames[4..8].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), 4 + i as u64)).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    // One stream, no restart: 8 sources (frame 3 once) and 7 in-betweens at 20 ms steps.
    assert_eq!(out.len(), 15);
    assert_eq!(pts_ms(&out), (0..15).map(|k| k * 20).collect::<Vec<_>>());
    let blend = reference_of(MethodKind::Blend, &frames[..4]);
    let composite = reference_of(MethodKind::Composite, &frames[3..8]);
    assert_eq!((blend.len(), composite.len()), (7, 9));
    for (k, b) in out.iter().enumerate() {
        if k % 2 == 0 {
            assert_eq!(
                bytes(b),
                rgb_bytes(&frames[k / 2]),
                "output {k} is a source"
            );
        } else if k < 6 {
            assert_eq!(bytes(b), rgb_bytes(&blend[k]), "in-between {k}: blend");
        } else {
            assert_eq!(
                bytes(b),
                rgb_bytes(&composite[k - 6]),
                "in-between {k}: composite from the pair (3, 4) on"
            );
        }
    }
    // Different methods give different pixels here (else the test shows nothing).
    assert_ne!(
        rgb_bytes(&reference_of(MethodKind::Blend, &frames[3..5])[1]),
        rgb_bytes(&composite[1])
    );
    let st = stats(&h);
    assert_eq!(st.get::<u64>("frames-out").unwrap(), 15, "{st}");
    assert_eq!(st.get::<u64>("restarts").unwrap(), 1, "only the EOS: {st}");
}

#[test]
fn a_factor_change_while_playing_renegotiates_the_output_rate() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("method", "blend")]);
    for (i, f) in frames[..4].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), i as u64)).unwrap();
    }
    h.element().unwrap().set_property("factor", 3u32);
    for (i, f) in frames[4..8].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), 4 + i as u64)).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let out = pull_all(&mut h);
    let caps = h.sinkpad().unwrap().current_caps().unwrap();
    assert_eq!(
        caps.structure(0)
            .unwrap()
            .get::<gst::Fraction>("framerate")
            .unwrap(),
        gst::Fraction::new(75, 1),
        "the new output rate went downstream"
    );
    // 4 frames at factor 2 (7 outputs, frame 3 keeping its 40 ms), then 4 at factor 3 (10).
    assert_eq!(out.len(), 17);
    let us: Vec<u64> = out.iter().map(|b| b.pts().unwrap().useconds()).collect();
    let mut want: Vec<u64> = (0..7).map(|k| k * 20_000).collect();
    want.extend((0..10).map(|k| 160_000 + (k * 40_000 + 1) / 3));
    for (got, want) in us.iter().zip(&want) {
        assert!(got.abs_diff(*want) <= 1, "PTS {us:?} vs {want:?}");
    }
    assert_eq!(out[6].duration().unwrap().mseconds(), 40);
    // The stream stays gapless and as long as the input (8 x 40 ms).
    for w in out.windows(2) {
        let end = w[0].pts().unwrap() + w[0].duration().unwrap();
        assert!(end.nseconds().abs_diff(w[1].pts().unwrap().nseconds()) <= 1_000);
    }
    let last = out.last().unwrap();
    let end = last.pts().unwrap() + last.duration().unwrap();
    assert!(end.nseconds().abs_diff(320_000_000) <= 1_000, "{end}");
    for k in [0usize, 3, 6, 9] {
        assert_eq!(
            bytes(&out[7 + k]),
            rgb_bytes(&frames[4 + k / 3]),
            "source at {k}"
        );
    }
}

#[test]
fn a_flushing_seek_restarts_at_the_new_segment_without_blending_across_it() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    let mut h = harness(&rgb_caps("RGB"), &[("method", "blend")]);
    for (i, f) in frames[..4].iter().enumerate() {
        h.push(buffer(rgb_bytes(f), i as u64)).unwrap();
    }
    let before = pull_all(&mut h);
    // What a flushing seek upstream sends: FLUSH_START, FLUSH_STOP, a new segment, then
    // buffers from the seek position (here frames 8.. at 1 s).
    assert!(h.push_event(gst::event::FlushStart::new()));
    assert!(h.push_event(gst::event::FlushStop::new(true)));
    let mut seg = gst::FormattedSegment::<gst::ClockTime>::new();
    seg.set_start(gst::ClockTime::from_seconds(1));
    seg.set_time(gst::ClockTime::from_seconds(1));
    assert!(h.push_event(gst::event::Segment::new(&seg)));
    let pts = |k: u64| gst::ClockTime::from_seconds(1) + gst::ClockTime::from_nseconds(k * MS40);
    for (k, f) in frames[8..12].iter().enumerate() {
        let mut b = buffer(rgb_bytes(f), 0);
        b.get_mut().unwrap().set_pts(pts(k as u64));
        h.push(b).unwrap();
    }
    assert!(h.push_event(gst::event::Eos::new()));
    let after = pull_all(&mut h);
    // Nothing made from the frames before the flush comes after it.
    assert_eq!(after.len(), 7, "4 frames and 3 in-betweens after the seek");
    assert_eq!(
        pts_ms(&after),
        (0..7).map(|k| 1000 + k * 20).collect::<Vec<_>>()
    );
    assert_eq!(bytes(&after[0]), rgb_bytes(&frames[8]));
    assert!(after[0].flags().contains(gst::BufferFlags::DISCONT));
    let want = reference_of(MethodKind::Blend, &frames[8..12]);
    for k in 0..7 {
        assert_eq!(
            bytes(&after[k]),
            rgb_bytes(&want[k]),
            "output {k} after the seek"
        );
    }
    assert!(before.iter().all(|b| b.pts().unwrap().mseconds() < 160));
    assert_eq!(after[6].duration().unwrap().mseconds(), 40);
}

#[test]
fn a_seek_in_a_playing_pipeline_restarts_interpolation_at_the_seek_position() {
    if !ready(&["videotestsrc", "fakesink"]) {
        return;
    }
    use std::sync::{Arc, Mutex};
    let p = gst::parse::launch(
        "videotestsrc pattern=ball ! video/x-raw,format=RGB,width=64,height=48,framerate=25/1 \
         ! brushflowinterp method=blend ! fakesink name=sink signal-handoffs=true sync=false",
    )
    .unwrap()
    .downcast::<gst::Pipeline>()
    .unwrap();
    let seen: Arc<Mutex<Vec<(u64, bool)>>> = Arc::default();
    let sink = p.by_name("sink").unwrap();
    {
        let seen = seen.clone();
        sink.connect("handoff", false, move |args| {
            let b = args[1].get::<gst::Buffer>().unwrap();
            let discont = b.flags().contains(gst::BufferFlags::DISCONT);
            seen.lock()
                .unwrap()
                .push((b.pts().unwrap().mseconds(), discont));
            None
        });
    }
    p.set_state(gst::State::Playing).unwrap();
    let t0 = std::time::Instant::now();
    while seen.lock().unwrap().len() < 20 {
        assert!(t0.elapsed().as_secs() < 30, "no output in 30 s");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // Seek to 10 s, stopping at 10.4 s: ten source frames, 10.00 .. 10.36 s.
    p.seek(
        1.0,
        gst::SeekFlags::FLUSH | gst::SeekFlags::ACCURATE,
        gst::SeekType::Set,
        gst::ClockTime::from_seconds(10),
        gst::SeekType::Set,
        gst::ClockTime::from_mseconds(10_400),
    )
    .expect("the seek is accepted");
    let bus = p.bus().unwrap();
    let msg = bus
        .timed_pop_filtered(
            gst::ClockTime::from_seconds(30),
            &[gst::MessageType::Eos, gst::MessageType::Error],
        )
        .expect("EOS after the seek's stop");
    assert_eq!(msg.type_(), gst::MessageType::Eos, "{msg:?}");
    p.set_state(gst::State::Null).unwrap();
    let seen = seen.lock().unwrap().clone();
    let first = seen
        .iter()
        .position(|&(ms, _)| ms >= 10_000)
        .expect("outputs after the seek");
    let (before, after) = seen.split_at(first);
    assert!(before.len() >= 20);
    // Before: one gapless run from 0 at 20 ms steps (cut wherever the flush came).
    for (k, &(ms, _)) in before.iter().enumerate() {
        assert_eq!(ms, 20 * k as u64, "output {k} before the seek");
    }
    // After: the ten frames from 10 s and nine in-betweens among them only; nothing made from
    // a frame before the seek, and the first output marked DISCONT.
    let ms: Vec<u64> = after.iter().map(|&(ms, _)| ms).collect();
    assert_eq!(ms, (0..19).map(|k| 10_000 + 20 * k).collect::<Vec<_>>());
    assert!(after[0].1, "the first output after the seek is DISCONT");
    assert!(after[1..].iter().all(|&(_, d)| !d));
}

#[test]
fn a_pinned_level_runs_every_pair_at_it_without_the_controller() {
    if !ready(&[]) {
        return;
    }
    let frames = demo_frames();
    // A budget no level misses even on a loaded machine (one frame in 2 s).
    let caps = format!("video/x-raw,format=RGB,width={W},height={H},framerate=1/2");
    let mut h = harness(
        &caps,
        &[("budget-ms", "20000"), ("level", "composite-half")],
    );
    for (i, f) in frames[..5].iter().enumerate() {
        h.push(every_2s(rgb_bytes(f), i as u64)).unwrap();
    }
    // A QoS event would step a controller down; a pinned level has none.
    assert!(h.push_upstream_event(late_30ms()));
    assert!(h.push_event(gst::event::Eos::new()));
    assert_eq!(pull_all(&mut h).len(), 9);
    let st = stats(&h);
    let levels = st.get::<gst::Structure>("levels").unwrap();
    assert_eq!(levels.n_fields(), 1, "{st}");
    assert_eq!(levels.get::<u64>("composite-half").unwrap(), 4, "{st}");
    assert_eq!(st.get::<u64>("steps-down").unwrap(), 0, "{st}");
    assert_eq!(st.get::<&str>("level").unwrap(), "composite-half", "{st}");
}
