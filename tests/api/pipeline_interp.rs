//! The staged pipeline and the push/pull Interpolator: counts, order, timing from timestamps,
//! hook call order and threads, errors with stage and frame, panics, stop, and bit-exact
//! pass-through of source frames (RGB and y4m planes).

use std::io::Cursor;
use std::sync::{Arc, Mutex};

use brushflow::frame::{Chroma, Frame, Matrix, Range, Rational, RgbF32, YuvFormat};
use brushflow::interp::{
    InterpOptions, Interpolator, KeyState, Keyframe, Method, MethodKind, MethodSpec, Pair,
    PairState, Push, Quality, StreamState, Timing,
};
use brushflow::io::y4m::{rgb_to_yuv, Header, Y4mReader, Y4mSink, Y4mSource, Y4mWriter};
use brushflow::io::{Sink, Source, SourceOptions};
use brushflow::pipeline::{self, RunOptions};
use brushflow::{Error, Result};

/// Frame `i` of a synthetic clip: distinct, deterministic pixels.
fn frame(i: u64, rate: Rational, w: u32, h: u32) -> Frame {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x as u64 * 9 + i * 31) as u8,
            (y as u64 * 5 + i * 17) as u8,
            ((x + y) as u64 * 3 + i * 7) as u8,
        ])
    });
    Frame::new(i, Rational::from_int(i).checked_div(rate).unwrap(), img)
}

fn clip(n: u64, rate: Rational) -> Vec<Result<Frame>> {
    (0..n).map(|i| Ok(frame(i, rate, 12, 8))).collect()
}

fn run_iter(
    opts: &InterpOptions,
    method: Arc<dyn Method>,
    src: Vec<Result<Frame>>,
    rate: Rational,
) -> (Vec<Frame>, Option<Error>) {
    let interp = Interpolator::with_method(opts, method, rate).unwrap();
    let mut out = Vec::new();
    for item in interp.frames(src.into_iter()) {
        match item {
            Ok(f) => out.push(f),
            Err(e) => return (out, Some(e)),
        }
    }
    (out, None)
}

fn opts(timing: Timing) -> InterpOptions {
    InterpOptions {
        timing,
        ..InterpOptions::default()
    }
}

/// A method that records every hook call (and the thread it ran on) and cross-fades.
#[derive(Default)]
struct Recorder {
    calls: Mutex<Vec<(String, String)>>,
}

impl Recorder {
    fn log(&self, what: String) {
        let thread = std::thread::current().name().unwrap_or("?").to_string();
        self.calls.lock().unwrap().push((what, thread));
    }
}

impl Method for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        self.log(format!("analyse {}", frame[[0, 0, 0]]));
        Ok(Arc::new(frame[[0, 0, 0]]))
    }
    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        self.log(format!("flow {} {}", k0.index, k1.index));
        assert!(
            k0.state.downcast_ref::<f32>().is_some(),
            "key state is the analysis"
        );
        Ok(Arc::new((k0.index, k1.index)))
    }
    fn synth(&self, pair: &Pair, t: f64, stream: &mut StreamState) -> Result<RgbF32> {
        let n = stream.get_or_insert_with(|| 0u64);
        *n += 1;
        self.log(format!("synth {} {t:.6} #{n}", pair.k0.index));
        assert_eq!(
            pair.state.downcast_ref::<(u64, u64)>(),
            Some(&(pair.k0.index, pair.k1.index))
        );
        brushflow::methods::Blend.synth(pair, t, stream)
    }
    fn post(&self, pair: &Pair, img: RgbF32, t: f64) -> Result<RgbF32> {
        self.log(format!("post {} {t:.6}", pair.k0.index));
        Ok(img)
    }
}

#[test]
fn factor_gives_n_minus_1_in_betweens_in_order_with_bit_exact_sources() {
    let rate = Rational::from_int(25);
    let src = clip(10, rate);
    let method = MethodSpec::new(MethodKind::Blend, Quality::Balanced)
        .build()
        .unwrap();
    let (out, err) = run_iter(&opts(Timing::Factor(3)), method, src, rate);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(out.len(), 9 * 3 + 1);
    for (n, f) in out.iter().enumerate() {
        assert_eq!(f.index, n as u64);
        assert_eq!(f.pts, Rational::new(n as u64, 75).unwrap());
    }
    for i in 0..10u64 {
        let want = frame(i, rate, 12, 8);
        assert_eq!(
            out[(i * 3) as usize].rgb.as_raw(),
            want.rgb.as_raw(),
            "source {i} not bit-exact"
        );
    }
    // In-betweens are the cross-fade, to within 8-bit rounding.
    let (a, b) = (frame(4, rate, 12, 8), frame(5, rate, 12, 8));
    let mid = &out[13]; // t = 1/3 between sources 4 and 5
    for ((&x, &y), &m) in a
        .rgb
        .as_raw()
        .iter()
        .zip(b.rgb.as_raw())
        .zip(mid.rgb.as_raw())
    {
        let want = (2.0 * x as f64 + y as f64) / 3.0;
        assert!((m as f64 - want).abs() <= 0.51, "{m} vs {want}");
    }
}

#[test]
fn fps_retiming_takes_t_from_timestamps() {
    // 24000/1001 -> 60: output n at n/60 s; between sources i, i+1 at i*1001/24000 s.
    let rate = Rational::new(24000, 1001).unwrap();
    let rec = Arc::new(Recorder::default());
    let (out, err) = run_iter(
        &opts(Timing::Fps(Rational::from_int(60))),
        rec.clone(),
        clip(12, rate),
        rate,
    );
    assert!(err.is_none(), "{err:?}");
    let last: f64 = 11.0 * 1001.0 / 24000.0;
    let expected = (last * 60.0).floor() as usize + 1;
    assert_eq!(out.len(), expected);
    let calls = rec.calls.lock().unwrap();
    let synths: Vec<&String> = calls
        .iter()
        .map(|c| &c.0)
        .filter(|c| c.starts_with("synth"))
        .collect();
    let mut k = 0;
    for (n, f) in out.iter().enumerate() {
        assert_eq!(f.pts, Rational::new(n as u64, 60).unwrap());
        let time = n as f64 / 60.0;
        let i = (time * 24000.0 / 1001.0 + 1e-9).floor() as u64;
        let t = (time - i as f64 * 1001.0 / 24000.0) / (1001.0 / 24000.0);
        if t.abs() < 1e-9 {
            assert_eq!(f.rgb.as_raw(), frame(i, rate, 12, 8).rgb.as_raw());
        } else {
            let want = format!("synth {i} {t:.6}");
            assert!(
                synths[k].starts_with(&want),
                "output {n}: {} vs {want}",
                synths[k]
            );
            k += 1;
        }
    }
    assert_eq!(k, synths.len());
}

#[test]
fn hooks_run_once_each_on_their_named_threads() {
    let rate = Rational::from_int(10);
    let rec = Arc::new(Recorder::default());
    let (out, err) = run_iter(&opts(Timing::Factor(4)), rec.clone(), clip(6, rate), rate);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(out.len(), 21);
    let calls = rec.calls.lock().unwrap();
    let count = |p: &str| calls.iter().filter(|c| c.0.starts_with(p)).count();
    assert_eq!(count("analyse"), 6, "each keyframe analysed once");
    assert_eq!(count("flow"), 5, "each pair once");
    assert_eq!(count("synth"), 15);
    assert_eq!(count("post"), 15);
    for (what, thread) in calls.iter() {
        let stage = what.split(' ').next().unwrap();
        assert_eq!(stage, thread, "{what} ran on thread {thread}");
    }
    // The stream state persists across pairs, in order.
    let last = calls
        .iter()
        .rev()
        .find(|c| c.0.starts_with("synth"))
        .unwrap();
    assert!(last.0.ends_with("#15"), "{}", last.0);
}

#[test]
fn downsampling_passes_sources_through_without_flow() {
    let rate = Rational::from_int(30);
    let rec = Arc::new(Recorder::default());
    let (out, err) = run_iter(
        &opts(Timing::Fps(Rational::from_int(10))),
        rec.clone(),
        clip(10, rate),
        rate,
    );
    assert!(err.is_none(), "{err:?}");
    assert_eq!(out.len(), 4); // sources 0, 3, 6, 9
    for (n, f) in out.iter().enumerate() {
        assert_eq!(
            f.rgb.as_raw(),
            frame(3 * n as u64, rate, 12, 8).rgb.as_raw()
        );
    }
    assert!(rec
        .calls
        .lock()
        .unwrap()
        .iter()
        .all(|c| !c.0.starts_with("flow")));
}

#[test]
fn push_pull_never_deadlocks_with_a_tiny_queue() {
    let rate = Rational::from_int(25);
    let o = InterpOptions {
        timing: Timing::Factor(8),
        queue: 1,
        ..InterpOptions::default()
    };
    let mut interp = Interpolator::new(&o, rate).unwrap();
    assert_eq!(interp.output_rate(), Rational::from_int(200));
    let mut out = Vec::new();
    let mut fulls = 0;
    for i in 0..20 {
        let mut f = frame(i, rate, 12, 8);
        // Push greedily; pull only when told the pipeline is full.
        loop {
            match interp.push(f).unwrap() {
                Push::Accepted => break,
                Push::Full(back) => {
                    fulls += 1;
                    f = back;
                    out.push(interp.pull().unwrap().expect("an owed frame"));
                }
            }
        }
    }
    interp.finish();
    while let Some(f) = interp.pull().unwrap() {
        out.push(f);
    }
    assert!(fulls > 0, "the queue of 1 should fill");
    assert_eq!(out.len(), 19 * 8 + 1);
    assert!(out.windows(2).all(|w| w[1].index == w[0].index + 1));
    assert_eq!(interp.pull().unwrap().map(|f| f.index), None);
}

#[test]
fn pull_without_input_returns_none() {
    let mut interp = Interpolator::new(&InterpOptions::default(), Rational::from_int(25)).unwrap();
    assert!(interp.pull().unwrap().is_none());
    assert!(matches!(
        interp.push(frame(0, Rational::from_int(25), 4, 4)).unwrap(),
        Push::Accepted
    ));
    // A source frame goes out as soon as it arrives (not when the next one does): owed now.
    assert_eq!(interp.owed(), 1);
    assert_eq!(interp.pull().unwrap().unwrap().index, 0);
    assert!(interp.pull().unwrap().is_none());
    interp.finish();
    assert!(interp.pull().unwrap().is_none());
}

#[test]
fn each_source_frame_goes_out_without_waiting_for_the_next() {
    // Live latency: source frame k's output must not wait for frame k+1 (its in-betweens
    // before it are all it waits for), at factor 3 and at a target rate.
    let rate = Rational::from_int(25);
    for (timing, per_pair) in [
        (Timing::Factor(3), 3u64),
        (Timing::Fps(Rational::from_int(50)), 2),
    ] {
        let mut interp = Interpolator::new(&opts(timing), rate).unwrap();
        let mut got = Vec::new();
        for i in 0..4 {
            assert!(matches!(
                interp.push(frame(i, rate, 12, 8)).unwrap(),
                Push::Accepted
            ));
            assert_eq!(interp.owed(), 1 + if i == 0 { 0 } else { per_pair - 1 });
            while let Some(f) = interp.pull().unwrap() {
                got.push(f);
            }
            // Everything up to and including source frame i is out.
            let last = got.last().expect("outputs");
            assert_eq!(last.index, i * per_pair, "{timing:?} after frame {i}");
            assert_eq!(last.pts, frame(i, rate, 12, 8).pts);
            assert_eq!(
                last.rgb,
                frame(i, rate, 12, 8).rgb,
                "the source frame, bit-exact"
            );
        }
        interp.finish();
        assert!(interp.pull().unwrap().is_none());
        assert_eq!(got.len() as u64, 3 * per_pair + 1);
    }
}

/// Fails (or panics) in one hook at one frame.
struct Failing {
    stage: &'static str,
    at: u64,
    panic: bool,
}

impl Failing {
    fn trip(&self, stage: &str, index: u64) -> Result<()> {
        if stage == self.stage && index == self.at {
            if self.panic {
                panic!("boom in {stage}");
            }
            return Err(Error::format(
                format!("frame {index}"),
                format!("deliberate failure in {stage}"),
            ));
        }
        Ok(())
    }
}

impl Method for Failing {
    fn name(&self) -> &str {
        "failing"
    }
    fn analyse(&self, frame: &RgbF32) -> Result<KeyState> {
        // The synthetic frames encode their index in the green channel at (0, 0): 17 i mod 256.
        let i = ((frame[[0, 0, 1]] * 255.0).round() as u64 * 241) % 256; // 17^-1 mod 256 = 241
        self.trip("analyse", i)?;
        Ok(Arc::new(()))
    }
    fn flow(&self, k0: &Keyframe, _k1: &Keyframe) -> Result<PairState> {
        self.trip("flow", k0.index)?;
        Ok(Arc::new(()))
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        self.trip("synth", pair.k0.index)?;
        brushflow::methods::Blend.synth(pair, t, s)
    }
    fn post(&self, pair: &Pair, img: RgbF32, _t: f64) -> Result<RgbF32> {
        self.trip("post", pair.k0.index)?;
        Ok(img)
    }
}

#[test]
fn errors_name_stage_and_frame_after_all_earlier_outputs() {
    let rate = Rational::from_int(25);
    for panic in [false, true] {
        for (stage, at, want_at) in [
            ("analyse", 3u64, "source frame 3"),
            ("flow", 3, "source frames 3 and 4"),
            ("synth", 3, "output frame 7"),
            ("post", 3, "output frame 7"),
        ] {
            let m = Arc::new(Failing { stage, at, panic });
            let (out, err) = run_iter(&opts(Timing::Factor(2)), m, clip(8, rate), rate);
            let err = err.unwrap_or_else(|| panic!("{stage}: no error"));
            match &err {
                Error::Stage {
                    stage: s,
                    at: a,
                    source,
                } => {
                    assert_eq!(*s, stage);
                    assert!(a.contains(want_at), "{stage}: at {a:?}");
                    let inner = source.to_string();
                    if panic {
                        assert!(
                            inner.contains("panicked") && inner.contains("boom"),
                            "{inner}"
                        );
                    } else {
                        assert!(inner.contains("deliberate"), "{inner}");
                    }
                }
                other => panic!("{stage}: not a stage error: {other}"),
            }
            // Everything before the failing frame came out, in order: analyse fails on source
            // 3, so outputs 0-3 and source 2 (which ends the good part) = 5; flow on pair
            // (3, 4): the 6 outputs of pairs up to (2, 3) and source 3, which goes out before its
            // pair's flow is computed = 7; synth / post on output 7: 7.
            let want_before = match stage {
                "analyse" => 5,
                "flow" => 7,
                _ => 7,
            };
            assert_eq!(out.len(), want_before, "{stage}: outputs before the error");
            assert!(out.iter().enumerate().all(|(n, f)| f.index == n as u64));
        }
    }
}

#[test]
fn size_change_and_time_going_backwards_are_errors() {
    let rate = Rational::from_int(25);
    let src = vec![
        Ok(frame(0, rate, 12, 8)),
        Ok(frame(1, rate, 12, 8)),
        Ok(frame(2, rate, 10, 8)),
    ];
    let m = MethodSpec::new(MethodKind::Blend, Quality::Fast)
        .build()
        .unwrap();
    let (_, err) = run_iter(&opts(Timing::Factor(2)), m.clone(), src, rate);
    let e = err.unwrap().to_string();
    assert!(e.contains("analyse") && e.contains("source frame 2"), "{e}");
    let mut late = frame(1, rate, 12, 8);
    late.pts = Rational::ZERO;
    let (_, err) = run_iter(
        &opts(Timing::Factor(2)),
        m,
        vec![Ok(frame(0, rate, 12, 8)), Ok(late)],
        rate,
    );
    assert!(err
        .unwrap()
        .to_string()
        .contains("timestamps must increase"));
}

#[test]
fn source_error_comes_after_the_outputs_before_it() {
    let rate = Rational::from_int(25);
    let mut src = clip(4, rate);
    src.push(Err(Error::format("frame 4", "truncated")));
    let m = MethodSpec::new(MethodKind::Blend, Quality::Fast)
        .build()
        .unwrap();
    let (out, err) = run_iter(&opts(Timing::Factor(2)), m, src, rate);
    assert_eq!(out.len(), 7, "all outputs of the 4 good frames");
    assert!(err.unwrap().to_string().contains("truncated"));
}

#[test]
fn options_are_validated() {
    let bad = [
        InterpOptions {
            timing: Timing::Factor(0),
            ..InterpOptions::default()
        },
        InterpOptions {
            timing: Timing::Factor(100_000),
            ..InterpOptions::default()
        },
        InterpOptions {
            timing: Timing::Fps(Rational::ZERO),
            ..InterpOptions::default()
        },
        InterpOptions {
            queue: 0,
            ..InterpOptions::default()
        },
        InterpOptions {
            method: MethodSpec {
                ablate: brushflow::synth::Ablate::parse("aa").unwrap(),
                ..MethodSpec::new(MethodKind::Blend, Quality::Balanced)
            },
            ..InterpOptions::default()
        },
    ];
    for o in bad {
        assert!(o.validate().is_err(), "{o:?}");
        assert!(Interpolator::new(&o, Rational::from_int(25)).is_err());
    }
    InterpOptions::fast().validate().unwrap();
    let e = MethodKind::parse("nope").err().unwrap().to_string();
    assert!(e.contains("blend"), "{e}");
}

fn y4m_bytes(n: u64, fmt: YuvFormat) -> Vec<u8> {
    let header = Header {
        format: fmt,
        rate: Rational::from_int(25),
        aspect: None,
    };
    let mut w = Y4mWriter::new(Vec::new(), &header).unwrap();
    for i in 0..n {
        let f = frame(
            i,
            Rational::from_int(25),
            fmt.width as u32,
            fmt.height as u32,
        );
        w.write_planes(&rgb_to_yuv(&f.rgb, fmt)).unwrap();
    }
    w.into_inner().unwrap()
}

#[test]
fn y4m_to_y4m_passes_source_planes_through_byte_exact() {
    let fmt = YuvFormat {
        width: 13,
        height: 9,
        chroma: Chroma::C420Mpeg2,
        matrix: Matrix::Bt709,
        range: Range::Limited,
    };
    let input = y4m_bytes(6, fmt);
    let src = Y4mSource::from_reader(
        Box::new(Cursor::new(input.clone())),
        "in",
        &SourceOptions::default(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("out.y4m");
    let sink_opts = brushflow::io::SinkOptions {
        rate: Rational::from_int(50),
        ..Default::default()
    };
    let sink: Box<dyn Sink> =
        Box::new(Y4mSink::create(&out_path, src.info().yuv.unwrap(), &sink_opts).unwrap());
    let m = MethodSpec::new(MethodKind::Blend, Quality::Balanced)
        .build()
        .unwrap();
    let report = pipeline::run(Box::new(src), sink, m, &RunOptions::default()).unwrap();
    assert_eq!(report.written, 11);
    let calls: Vec<(&str, u64)> = report.stages.iter().map(|s| (s.stage, s.calls)).collect();
    // decode: 6 frames and the end; blend's analyse/flow/post are the defaults, still counted.
    assert_eq!(
        calls,
        [
            ("decode", 7),
            ("analyse", 6),
            ("flow", 5),
            ("synth", 5),
            ("post", 5),
            ("encode", 11)
        ]
    );
    let read = |bytes: Vec<u8>| {
        let mut r = Y4mReader::new(Cursor::new(bytes), "x", &SourceOptions::default()).unwrap();
        let h = r.header().clone();
        let mut v = Vec::new();
        while let Some(p) = r.read_planes().unwrap() {
            v.push(p);
        }
        (h, v)
    };
    let (hin, fin) = read(input);
    let (hout, fout) = read(std::fs::read(&out_path).unwrap());
    assert_eq!(
        hout.format, hin.format,
        "output keeps the input's layout, matrix and range"
    );
    assert_eq!(hout.rate, Rational::from_int(50));
    assert_eq!(fout.len(), 11);
    for i in 0..6 {
        assert_eq!(
            fout[2 * i].data,
            fin[i].data,
            "source frame {i} not byte-exact"
        );
    }
    assert_ne!(fout[1].data, fin[0].data);
}

#[test]
fn stop_flag_finishes_frames_in_flight_and_completes_the_sink() {
    let rate = Rational::from_int(25);
    let frames: Vec<Frame> = (0..200).map(|i| frame(i, rate, 12, 8)).collect();
    struct VecSource(std::vec::IntoIter<Frame>, brushflow::io::StreamInfo);
    impl Iterator for VecSource {
        type Item = Result<Frame>;
        fn next(&mut self) -> Option<Result<Frame>> {
            self.0.next().map(Ok)
        }
    }
    impl Source for VecSource {
        fn info(&self) -> &brushflow::io::StreamInfo {
            &self.1
        }
    }
    let info = brushflow::io::StreamInfo {
        width: 12,
        height: 8,
        rate,
        aspect: None,
        yuv: None,
        frames: Some(200),
        name: "vec".into(),
    };
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("out.y4m");
    let yuv = YuvFormat {
        width: 12,
        height: 8,
        chroma: Chroma::C444,
        matrix: Matrix::Bt601,
        range: Range::Limited,
    };
    let sink = Box::new(Y4mSink::create(&out_path, yuv, &Default::default()).unwrap());
    let mut run_opts = RunOptions::default();
    let stop = run_opts.stop.clone();
    run_opts.on_frame = Some(Arc::new(move |n| {
        if n == 3 {
            stop.stop();
        }
    }));
    let m = MethodSpec::new(MethodKind::Blend, Quality::Balanced)
        .build()
        .unwrap();
    let r = pipeline::run(
        Box::new(VecSource(frames.into_iter(), info)),
        sink,
        m,
        &run_opts,
    );
    let written = match r {
        Err(Error::Interrupted { written }) => written,
        other => panic!("expected Interrupted, got {other:?}"),
    };
    assert!((3..399).contains(&written), "written {written}");
    // The sink was completed: a valid y4m with exactly the written frames.
    let mut rd = Y4mReader::new(
        Cursor::new(std::fs::read(&out_path).unwrap()),
        "o",
        &SourceOptions::default(),
    )
    .unwrap();
    let mut n = 0;
    while rd.read_planes().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, written);
}

#[test]
fn interpolator_counts_stage_work() {
    let rate = Rational::from_int(10);
    let mut interp = Interpolator::new(&opts(Timing::Factor(3)), rate).unwrap();
    let mut n = 0;
    for i in 0..5 {
        assert!(matches!(
            interp.push(frame(i, rate, 12, 8)).unwrap(),
            Push::Accepted
        ));
        while let Some(_f) = interp.pull().unwrap() {
            n += 1;
        }
    }
    interp.finish();
    while interp.pull().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, 13);
    let t: Vec<(&str, u64)> = interp
        .stage_times()
        .iter()
        .map(|s| (s.stage, s.calls))
        .collect();
    assert_eq!(
        t,
        [
            ("decode", 0),
            ("analyse", 5),
            ("flow", 4),
            ("synth", 8),
            ("post", 8),
            ("encode", 0)
        ]
    );
}

fn blend_opts() -> InterpOptions {
    InterpOptions {
        method: MethodSpec::new(MethodKind::Blend, Quality::Fast),
        timing: Timing::Factor(2),
        ..InterpOptions::default()
    }
}

fn drain(interp: &mut Interpolator) -> Vec<(Frame, brushflow::interp::FrameStats)> {
    let mut out = Vec::new();
    while let Some(f) = interp.pull().unwrap() {
        out.push((f, interp.last_frame().unwrap()));
    }
    out
}

#[test]
fn reset_restarts_the_stream_without_an_inbetween_across_it() {
    let rate = Rational::from_int(25);
    let mut interp = Interpolator::new(&blend_opts(), rate).unwrap();
    let mut out = Vec::new();
    for i in 0..3 {
        assert!(matches!(
            interp.push(frame(i, rate, 12, 8)).unwrap(),
            Push::Accepted
        ));
        out.extend(drain(&mut interp));
    }
    interp.finish();
    out.extend(drain(&mut interp));
    interp.reset().unwrap();
    // The new stream's timestamps start anywhere (here at 10 s) and its frames are new.
    for i in 0..3 {
        let mut f = frame(100 + i, rate, 12, 8);
        f.pts = Rational::from_int(10)
            .checked_add(Rational::new(i, 25).unwrap())
            .unwrap();
        assert!(matches!(interp.push(f).unwrap(), Push::Accepted));
        out.extend(drain(&mut interp));
    }
    interp.finish();
    out.extend(drain(&mut interp));
    assert_eq!(out.len(), 10, "5 + 5: nothing between the two streams");
    let idx: Vec<u64> = out.iter().map(|(f, _)| f.index).collect();
    assert_eq!(
        idx,
        (0..10).collect::<Vec<_>>(),
        "output numbering continues"
    );
    let sources: Vec<Option<u64>> = out.iter().map(|(_, s)| s.source).collect();
    assert_eq!(
        sources,
        vec![
            Some(0),
            None,
            Some(1),
            None,
            Some(2),
            Some(3),
            None,
            Some(4),
            None,
            Some(5)
        ]
    );
    // Frame 3 (the new stream's first) is the source itself, not a blend with frame 2.
    assert_eq!(out[5].0.rgb.as_raw(), frame(100, rate, 12, 8).rgb.as_raw());
    let st = interp.stats();
    assert_eq!((st.frames_in, st.frames_out, st.resets), (6, 10, 1));
}

#[test]
fn live_control_steps_down_on_a_downstream_late_hint() {
    let rate = Rational::from_int(25);
    let opts = InterpOptions {
        method: MethodSpec {
            quiet: true,
            ..MethodSpec::new(MethodKind::Composite, Quality::Balanced)
                .on(brushflow::gpu::Backend::Cpu)
        },
        timing: Timing::Factor(2),
        // A budget nothing misses: only the hint can make the controller step.
        live: Some(brushflow::interp::LiveControl {
            budget: std::time::Duration::from_secs(30),
            calibrate: false,
            ..Default::default()
        }),
        ..InterpOptions::default()
    };
    let mut interp = Interpolator::new(&opts, rate).unwrap();
    let level = |i: &Interpolator| i.level().unwrap().name();
    assert_eq!(level(&interp), "composite-balanced");
    let mut out = Vec::new();
    for i in 0..6 {
        if i == 3 {
            assert_eq!(interp.stats().steps_down, 0);
            interp.downstream_late(std::time::Duration::from_millis(40));
        }
        assert!(matches!(
            interp.push(frame(i, rate, 48, 32)).unwrap(),
            Push::Accepted
        ));
        out.extend(drain(&mut interp));
    }
    interp.finish();
    out.extend(drain(&mut interp));
    assert_eq!(out.len(), 11);
    let st = interp.stats();
    assert_eq!(st.late_hints, 1);
    assert!(st.steps_down >= 1, "{st:?}");
    assert!(
        st.levels.get("composite-fast").copied().unwrap_or(0) >= 1,
        "{st:?}"
    );
    assert_eq!(st.deadline_misses, 0);
    // Source frames pass through bit-exact under live control too.
    for (f, s) in &out {
        if let Some(k) = s.source {
            assert_eq!(f.rgb.as_raw(), frame(k, rate, 48, 32).rgb.as_raw());
        }
    }
}
