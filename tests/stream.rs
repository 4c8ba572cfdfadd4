//! Streaming: the latency controller under an artificially slowed stage (injected clock), a
//! pair behind its deadline made at a lower level,
//! ordering / completeness / bounded memory under a slow sink and a slow stage, errors naming
//! stage and frame through the quality ladder, V4L2 pixel-format decoding on real image content,
//! the missing-device error, and the bench report layout.

#[macro_use]
mod support;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use brushflow::bench::{run_bench, BenchOptions};
use brushflow::frame::{Frame, Rational, RgbF32};
use brushflow::interp::{KeyState, Keyframe, Method, Pair, PairState, StreamState, Timing};
use brushflow::io::v4l2::{self, PixelFormat};
use brushflow::io::{Sink, Source, StreamInfo};
use brushflow::methods::Blend;
use brushflow::pipeline::{self, RunOptions};
use brushflow::realtime::controller::{Clock, Level, ManualClock};
use brushflow::realtime::ladder::{Ladder, LadderOptions};
use brushflow::realtime::stats::Recorder;
use brushflow::{Error, Result};

// ---------------------------------------------------------------------------------------------
// Controller under a slowed stage, on a manual clock
// ---------------------------------------------------------------------------------------------

/// A level stand-in whose synth "takes" `cost` (times 4 while `slow` is set) on a manual clock.
struct Costly {
    cost: Duration,
    clock: Arc<ManualClock>,
    slow: Arc<AtomicBool>,
}

impl Method for Costly {
    fn name(&self) -> &str {
        "costly"
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        let k = if self.slow.load(Ordering::SeqCst) {
            4
        } else {
            1
        };
        self.clock.advance(self.cost * k);
        Blend.synth(pair, t, s)
    }
}

#[test]
fn controller_steps_down_under_a_slowed_stage_and_back_up_after() {
    let clock = Arc::new(ManualClock::new());
    let slow = Arc::new(AtomicBool::new(false));
    // composite-balanced, -fast, -half (ms a pair); `repeat` costs nothing.
    let costs = [20u64, 10, 5];
    let mut methods: Vec<Option<Arc<dyn Method>>> = costs
        .iter()
        .map(|&ms| {
            Some(Arc::new(Costly {
                cost: Duration::from_millis(ms),
                clock: clock.clone(),
                slow: slow.clone(),
            }) as Arc<dyn Method>)
        })
        .collect();
    methods.push(None);
    let recorder = Arc::new(Recorder::new());
    let opts = LadderOptions {
        factor: 2,
        budget: Some(Duration::from_millis(66)),
        ..LadderOptions::default()
    };
    let dyn_clock: Arc<dyn Clock> = clock.clone();
    let ladder = Ladder::with_methods(opts, methods, dyn_clock, recorder.clone()).unwrap();
    let frame_dt = Duration::from_millis(33);
    let img = Arc::new(RgbF32::from_elem((4, 4, 3), 0.5));
    let mut prev: Option<Arc<Keyframe>> = None;
    let mut stream = StreamState::default();
    let mut levels = Vec::new();
    let n = 400u64;
    for k in 0..n {
        slow.store((60..120).contains(&k), Ordering::SeqCst);
        let due = frame_dt * k as u32;
        if clock.now() < due {
            clock.advance(due - clock.now());
        }
        ladder.arrived(k, due);
        let key = Arc::new(Keyframe {
            index: k,
            pts: Rational::from_int(k),
            image: img.clone(),
            state: ladder.analyse(&img).unwrap(),
        });
        if let Some(k0) = prev.take() {
            ladder.emitted(2 * (k - 1));
            let state = ladder.flow(&k0, &key).unwrap();
            let pair = Pair {
                k0,
                k1: key.clone(),
                state,
            };
            let out = ladder.synth(&pair, 0.5, &mut stream).unwrap();
            ladder.post(&pair, out, 0.5).unwrap();
            ladder.emitted(2 * (k - 1) + 1);
            levels.push((k, ladder.current()));
        }
        prev = Some(key);
    }
    let at = |k: u64| levels.iter().find(|(kk, _)| *kk == k).unwrap().1;
    assert_eq!(
        at(50),
        Level::CompositeBalanced,
        "starts at the top with headroom"
    );
    let worst = levels
        .iter()
        .filter(|(k, _)| (60..120).contains(k))
        .map(|(_, l)| l.rank())
        .max()
        .unwrap();
    assert!(
        worst >= Level::CompositeFast.rank(),
        "4x slower synth (80 ms at the top) must push the level to composite-fast or below, got {worst}"
    );
    assert_eq!(
        at(n - 1),
        Level::CompositeBalanced,
        "back at the top after the slow phase"
    );
    let (down, up) = ladder.steps();
    assert!(down >= 2 && up >= 2, "steps down {down}, up {up}");
    let s = recorder.summary(Duration::from_secs(1), down, up, Duration::from_millis(66));
    assert_eq!(s.frames_out, 2 * (n - 1));
    let total: u64 = s.levels.values().sum();
    assert_eq!(total, n - 1, "every in-between counted at a level");
    // Misses happen only around the switch into the slow phase, and are all counted.
    assert!(s.deadline_misses < 20, "misses {}", s.deadline_misses);
}

/// A level stand-in whose flow "takes" `cost` on a manual clock (its synth is the blend).
struct FlowCostly {
    cost: Duration,
    clock: Arc<ManualClock>,
}

impl Method for FlowCostly {
    fn name(&self) -> &str {
        "flow-costly"
    }
    fn flow(&self, k0: &Keyframe, k1: &Keyframe) -> Result<PairState> {
        self.clock.advance(self.cost);
        Blend.flow(k0, k1)
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        Blend.synth(pair, t, s)
    }
}

#[test]
fn a_pair_behind_at_its_level_is_made_at_a_lower_level_that_ends_in_time() {
    let clock = Arc::new(ManualClock::new());
    // composite-balanced, -fast, -half (ms a pair's flow).
    let mut methods: Vec<Option<Arc<dyn Method>>> = [40u64, 10, 5]
        .iter()
        .map(|&ms| {
            Some(Arc::new(FlowCostly {
                cost: Duration::from_millis(ms),
                clock: clock.clone(),
            }) as Arc<dyn Method>)
        })
        .collect();
    methods.push(None);
    let recorder = Arc::new(Recorder::new());
    let opts = LadderOptions {
        factor: 2,
        budget: Some(Duration::from_millis(66)),
        ..LadderOptions::default()
    };
    let dyn_clock: Arc<dyn Clock> = clock.clone();
    let ladder = Ladder::with_methods(opts, methods, dyn_clock, recorder.clone()).unwrap();
    let (a, b) = (
        Arc::new(RgbF32::from_elem((4, 4, 3), 0.2)),
        Arc::new(RgbF32::from_elem((4, 4, 3), 0.8)),
    );
    assert_eq!(
        ladder.calibrate(&a, &b).unwrap(),
        Level::CompositeBalanced,
        "40 ms a pair fits 0.85 x 66 ms"
    );
    let key = |k: u64, img: &Arc<RgbF32>| {
        Arc::new(Keyframe {
            index: k,
            pts: Rational::from_int(k),
            image: img.clone(),
            state: ladder.analyse(img).unwrap(),
        })
    };
    let mut stream = StreamState::default();
    let mut run_pair = |k0: Arc<Keyframe>, k1: Arc<Keyframe>, late: Duration| {
        // The later keyframe arrived `late` before its pair's work starts (a backlog).
        ladder.arrived(k0.index, clock.now());
        ladder.arrived(k1.index, clock.now());
        clock.advance(late);
        let state = ladder.flow(&k0, &k1).unwrap();
        let pair = Pair { k0, k1, state };
        let out = ladder.synth(&pair, 0.5, &mut stream).unwrap();
        ladder.post(&pair, out, 0.5).unwrap()
    };
    // 25 ms behind: balanced would end at 25 + 40 ms + the 6 ms guard > 66 ms; fast ends at 41.
    let out = run_pair(key(0, &a), key(1, &b), Duration::from_millis(25));
    assert_eq!(ladder.level_of(1), Some(Level::CompositeFast));
    assert!(
        out.iter().all(|&v| (v - 0.5).abs() < 1e-6),
        "made by the level (the blend), not repeated"
    );
    // 58 ms behind: no level ends in time (fast at 74, half at 69 ms): repeated.
    let out = run_pair(key(1, &b), key(2, &a), Duration::from_millis(58));
    assert!(
        out.iter().all(|&v| (v - 0.2).abs() < 1e-6),
        "t = 0.5 repeats the later keyframe"
    );
    let s = recorder.summary(Duration::from_secs(1), 0, 0, Duration::from_millis(66));
    assert_eq!(s.levels.get("composite-fast"), Some(&1), "{:?}", s.levels);
    assert_eq!(s.levels.get("repeat"), Some(&1), "{:?}", s.levels);
    assert_eq!(s.steps.fallbacks, 1, "{:?}", s.steps);
}

/// Calibration on a manual clock: the levels are timed bottom-up up to the first that cannot
/// keep up with the source, and the stream starts at the best one with 2x headroom.
#[test]
fn calibration_starts_at_the_best_level_with_headroom() {
    for (fast_ms, start, measured) in [
        (12u64, Level::CompositeFast, 3usize),
        (20, Level::CompositeHalf, 3),
        (40, Level::CompositeHalf, 2),
    ] {
        let clock = Arc::new(ManualClock::new());
        let slow = Arc::new(AtomicBool::new(false));
        let calls = Arc::new(AtomicU64::new(0));
        // composite-balanced, -fast, -half.
        let costs = [60u64, fast_ms, 5];
        let mut methods: Vec<Option<Arc<dyn Method>>> = costs
            .iter()
            .map(|&ms| {
                Some(Arc::new(Counted {
                    inner: Costly {
                        cost: Duration::from_millis(ms),
                        clock: clock.clone(),
                        slow: slow.clone(),
                    },
                    calls: calls.clone(),
                }) as Arc<dyn Method>)
            })
            .collect();
        methods.push(None);
        let mut opts = LadderOptions {
            factor: 2,
            budget: Some(Duration::from_millis(66)),
            ..LadderOptions::default()
        };
        opts.controller.interval = Some(Duration::from_millis(33));
        let dyn_clock: Arc<dyn Clock> = clock.clone();
        let ladder =
            Ladder::with_methods(opts, methods, dyn_clock, Arc::new(Recorder::new())).unwrap();
        let img = RgbF32::from_elem((4, 4, 3), 0.5);
        assert_eq!(
            ladder.calibrate(&img, &img).unwrap(),
            start,
            "fast at {fast_ms} ms"
        );
        // Each measured level runs twice when its first run fits the budget (warm), once
        // otherwise; nothing above the first level that cannot keep up is run.
        let runs: u64 = costs[costs.len() - measured..]
            .iter()
            .map(|&c| if c < 66 { 2 } else { 1 })
            .sum();
        assert_eq!(calls.load(Ordering::SeqCst), runs, "fast at {fast_ms} ms");
    }
}

/// Counts synth calls of the wrapped method.
struct Counted {
    inner: Costly,
    calls: Arc<AtomicU64>,
}

impl Method for Counted {
    fn name(&self) -> &str {
        "counted"
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        self.inner.synth(pair, t, s)
    }
}

// ---------------------------------------------------------------------------------------------
// Ordering, completeness, back pressure under a slow sink and a slow stage
// ---------------------------------------------------------------------------------------------

struct VecSource {
    frames: std::vec::IntoIter<Frame>,
    info: StreamInfo,
    pulled: Arc<AtomicI64>,
}

impl Iterator for VecSource {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        let f = self.frames.next()?;
        self.pulled.fetch_add(1, Ordering::SeqCst);
        Some(Ok(f))
    }
}

impl Source for VecSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}

fn source(n: u64, pulled: Arc<AtomicI64>) -> VecSource {
    let frames = (0..n)
        .map(|i| {
            let img = image::RgbImage::from_fn(16, 12, |x, y| {
                image::Rgb([(x * 7 + i as u32 * 3) as u8, (y * 11) as u8, i as u8])
            });
            Frame::new(i, Rational::new(i, 25).unwrap(), img)
        })
        .collect::<Vec<_>>();
    VecSource {
        frames: frames.into_iter(),
        info: StreamInfo {
            width: 16,
            height: 12,
            rate: Rational::from_int(25),
            aspect: None,
            yuv: None,
            frames: Some(n),
            name: "test".into(),
        },
        pulled,
    }
}

struct SlowSink {
    seen: Arc<Mutex<Vec<u64>>>,
    pulled: Arc<AtomicI64>,
    max_in_flight: Arc<AtomicI64>,
}

impl Sink for SlowSink {
    fn write(&mut self, f: &Frame) -> Result<()> {
        std::thread::sleep(Duration::from_millis(2));
        let mut seen = self.seen.lock().unwrap();
        seen.push(f.index);
        // Source frames taken in minus source frames fully written out (factor 3).
        let done = (seen.len() as i64) / 3;
        let in_flight = self.pulled.load(Ordering::SeqCst) - done;
        self.max_in_flight.fetch_max(in_flight, Ordering::SeqCst);
        Ok(())
    }
    fn finish(self: Box<Self>) -> Result<u64> {
        Ok(self.seen.lock().unwrap().len() as u64)
    }
}

struct SlowSynth;

impl Method for SlowSynth {
    fn name(&self) -> &str {
        "slow"
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        std::thread::sleep(Duration::from_millis(1));
        Blend.synth(pair, t, s)
    }
}

#[test]
fn slow_sink_and_slow_stage_keep_order_completeness_and_bounded_memory() {
    let n = 60u64;
    let pulled = Arc::new(AtomicI64::new(0));
    let seen = Arc::new(Mutex::new(Vec::new()));
    let max_in_flight = Arc::new(AtomicI64::new(0));
    let sink = SlowSink {
        seen: seen.clone(),
        pulled: pulled.clone(),
        max_in_flight: max_in_flight.clone(),
    };
    let queue = 2;
    let opts = RunOptions {
        timing: Timing::Factor(3),
        queue,
        ..RunOptions::default()
    };
    let report = pipeline::run(
        Box::new(source(n, pulled.clone())),
        Box::new(sink),
        Arc::new(SlowSynth),
        &opts,
    )
    .unwrap();
    let seen = seen.lock().unwrap().clone();
    let want = (n - 1) * 3 + 1;
    assert_eq!(report.written, want);
    assert_eq!(seen, (0..want).collect::<Vec<_>>(), "every frame, in order");
    // Six channels of `queue` items, one item in each of six stages, and the planner's pair:
    // at most that many source frames can be between the source and the sink at once.
    let bound = (6 * queue + 6 + 2) as i64;
    let m = max_in_flight.load(Ordering::SeqCst);
    assert!(
        m <= bound,
        "{m} source frames in flight, bound {bound}: back pressure failed"
    );
}

// ---------------------------------------------------------------------------------------------
// Deadline guard: a frame not ready by its deadline goes out as its stand-in
// ---------------------------------------------------------------------------------------------

/// Blend, but the in-between of the pair starting at source frame `stall` takes `ms` first.
struct StallOnce {
    stall: u64,
    ms: u64,
}

impl Method for StallOnce {
    fn name(&self) -> &str {
        "stall"
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        if pair.k0.index == self.stall {
            std::thread::sleep(Duration::from_millis(self.ms));
        }
        Blend.synth(pair, t, s)
    }
}

/// A source that hands frames to the ladder as they arrive (arrival now, frame kept), paced
/// `every` apart.
struct Arriving {
    inner: VecSource,
    ladder: Arc<Ladder>,
    every: Duration,
}

impl Iterator for Arriving {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        std::thread::sleep(self.every);
        let f = self.inner.next()?.ok()?;
        self.ladder.keep_frame(&f);
        self.ladder.arrived(f.index, self.ladder.clock().now());
        Some(Ok(f))
    }
}

impl Source for Arriving {
    fn info(&self) -> &StreamInfo {
        self.inner.info()
    }
}

struct Collect(Arc<Mutex<Vec<Frame>>>);

impl Sink for Collect {
    fn write(&mut self, f: &Frame) -> Result<()> {
        self.0.lock().unwrap().push(f.clone());
        Ok(())
    }
    fn finish(self: Box<Self>) -> Result<u64> {
        Ok(self.0.lock().unwrap().len() as u64)
    }
}

#[test]
fn a_frame_late_for_its_deadline_goes_out_as_its_stand_in() {
    let n = 8u64;
    let stall = 3u64;
    let m: Arc<dyn Method> = Arc::new(StallOnce { stall, ms: 400 });
    let mut methods: Vec<Option<Arc<dyn Method>>> =
        (0..Level::ALL.len() - 1).map(|_| Some(m.clone())).collect();
    methods.push(None);
    let recorder = Arc::new(Recorder::new());
    let clock: Arc<dyn Clock> = Arc::new(brushflow::realtime::controller::MonotonicClock::new());
    let opts = LadderOptions {
        factor: 2,
        budget: Some(Duration::from_millis(100)),
        ..LadderOptions::default()
    };
    let ladder = Arc::new(Ladder::with_methods(opts, methods, clock, recorder.clone()).unwrap());
    let frames = Arc::new(Mutex::new(Vec::new()));
    let src = source(n, Arc::new(AtomicI64::new(0)));
    let originals: Vec<Frame> = src.frames.clone().collect();
    let run_opts = RunOptions {
        timing: Timing::Factor(2),
        guard: Some(ladder.clone() as Arc<dyn pipeline::DeadlineGuard>),
        ..RunOptions::default()
    };
    let report = pipeline::run(
        Box::new(Arriving {
            inner: src,
            ladder: ladder.clone(),
            every: Duration::from_millis(10),
        }),
        Box::new(Collect(frames.clone())),
        ladder.clone(),
        &run_opts,
    )
    .unwrap();
    let out = frames.lock().unwrap().clone();
    let want = 2 * (n - 1) + 1;
    assert_eq!(report.written, want);
    let idx: Vec<u64> = out.iter().map(|f| f.index).collect();
    assert_eq!(
        idx,
        (0..want).collect::<Vec<_>>(),
        "every index once, in order"
    );
    // The stalled in-between (output 2 * stall + 1, t = 0.5) went out as the nearer keyframe
    // (t = 0.5 -> I1), at its own timestamp.
    let late = &out[(2 * stall + 1) as usize];
    assert_eq!(
        late.rgb.as_raw(),
        originals[(stall + 1) as usize].rgb.as_raw(),
        "stand-in is the repeat of the nearer keyframe"
    );
    assert_eq!(late.pts, Rational::new(2 * stall + 1, 50).unwrap());
    // Source frames always go out bit-exact, stand-in or not.
    for k in 0..n {
        assert_eq!(
            out[(2 * k) as usize].rgb.as_raw(),
            originals[k as usize].rgb.as_raw()
        );
    }
    let s = recorder.summary(Duration::from_secs(1), 0, 0, Duration::from_millis(100));
    assert!(s.steps.late_replaced >= 1, "{:?}", s.steps);
    assert!(s.steps.fallbacks >= 1, "{:?}", s.steps);
    let total: u64 = s.levels.values().sum();
    assert_eq!(
        total,
        n - 1,
        "every in-between counted once at a level: {:?}",
        s.levels
    );
    assert!(
        s.levels.get("repeat").copied().unwrap_or(0) >= 1,
        "{:?}",
        s.levels
    );
}

// ---------------------------------------------------------------------------------------------
// Errors name the stage and the frame, through the ladder
// ---------------------------------------------------------------------------------------------

struct FailAt {
    stage: &'static str,
    at: u64,
}

impl Method for FailAt {
    fn name(&self) -> &str {
        "fail"
    }
    fn analyse(&self, f: &RgbF32) -> Result<KeyState> {
        // Source frames carry their index in the blue channel of pixel (0, 0).
        if self.stage == "analyse" && (f[[0, 0, 2]] * 255.0).round() as u64 == self.at {
            return Err(Error::format("test method", "analysis exploded"));
        }
        Ok(Arc::new(()))
    }
    fn flow(&self, k0: &Keyframe, _k1: &Keyframe) -> Result<PairState> {
        if self.stage == "flow" && k0.index == self.at {
            return Err(Error::format("test method", "flow exploded"));
        }
        Ok(Arc::new(()))
    }
    fn synth(&self, pair: &Pair, t: f64, s: &mut StreamState) -> Result<RgbF32> {
        if self.stage == "synth" && pair.k0.index == self.at {
            return Err(Error::format("test method", "synth exploded"));
        }
        Blend.synth(pair, t, s)
    }
    fn post(&self, pair: &Pair, img: RgbF32, _t: f64) -> Result<RgbF32> {
        if self.stage == "post" && pair.k0.index == self.at {
            panic!("post exploded");
        }
        Ok(img)
    }
}

#[test]
fn an_error_in_any_stage_names_stage_and_frame_through_the_ladder() {
    for (stage, frame_words) in [
        ("analyse", "source frame 5"),
        ("flow", "source frames 5 and 6"),
        ("synth", "output frame 11"),
        ("post", "output frame 11"),
    ] {
        let mut methods: Vec<Option<Arc<dyn Method>>> = vec![None; Level::ALL.len()];
        methods[Level::CompositeFast.rank()] = Some(Arc::new(FailAt { stage, at: 5 }));
        let opts = LadderOptions {
            factor: 2,
            budget: None,
            pinned: Some(Level::CompositeFast),
            ..LadderOptions::default()
        };
        let clock: Arc<dyn Clock> = Arc::new(ManualClock::new());
        let ladder = Arc::new(
            Ladder::with_methods(opts, methods, clock, Arc::new(Recorder::new())).unwrap(),
        );
        let seen = Arc::new(Mutex::new(Vec::new()));
        let pulled = Arc::new(AtomicI64::new(0));
        let sink = SlowSink {
            seen: seen.clone(),
            pulled: pulled.clone(),
            max_in_flight: Arc::new(AtomicI64::new(0)),
        };
        let err = pipeline::run(
            Box::new(source(10, pulled)),
            Box::new(sink),
            ladder,
            &RunOptions {
                timing: Timing::Factor(2),
                ..RunOptions::default()
            },
        )
        .unwrap_err();
        let text = err.to_string();
        match &err {
            Error::Stage { stage: s, at, .. } => {
                assert_eq!(*s, stage, "{text}");
                assert!(
                    at.contains(frame_words),
                    "{stage}: `{at}` should name {frame_words}"
                );
            }
            other => panic!("{stage}: expected a stage error, got {other}"),
        }
        // Everything before the failing frame was delivered, in order.
        let seen = seen.lock().unwrap().clone();
        assert_eq!(seen, (0..seen.len() as u64).collect::<Vec<_>>());
        // analyse fails on source frame 5: outputs 0..=8 (source frame 4 is output 8); the
        // other stages fail on pair (5, 6) after source frame 5 (output 10) went out.
        let want = if stage == "analyse" { 9 } else { 11 };
        assert_eq!(seen.len(), want, "{stage}: frames before the error");
    }
}

// ---------------------------------------------------------------------------------------------
// V4L2 pixel formats on real image content
// ---------------------------------------------------------------------------------------------

/// BT.601 limited-range RGB -> YCbCr, the reference forward transform of the test.
fn ycbcr(p: [u8; 3]) -> [f64; 3] {
    let (r, g, b) = (p[0] as f64, p[1] as f64, p[2] as f64);
    [
        16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0,
        128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0,
        128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0,
    ]
}

fn q(v: f64) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

fn to_yuyv(img: &image::RgbImage) -> Vec<u8> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut out = Vec::new();
    for y in 0..h {
        for x in (0..w).step_by(2) {
            let a = ycbcr(img.get_pixel(x as u32, y as u32).0);
            let b = ycbcr(img.get_pixel((x + 1).min(w - 1) as u32, y as u32).0);
            out.extend([
                q(a[0]),
                q((a[1] + b[1]) / 2.0),
                q(b[0]),
                q((a[2] + b[2]) / 2.0),
            ]);
        }
    }
    out
}

fn to_nv12(img: &image::RgbImage) -> Vec<u8> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let px = |x: usize, y: usize| ycbcr(img.get_pixel(x.min(w - 1) as u32, y.min(h - 1) as u32).0);
    let mut out: Vec<u8> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| q(px(x, y)[0]))
        .collect();
    for y in (0..h).step_by(2) {
        for x in (0..w).step_by(2) {
            let s = [px(x, y), px(x + 1, y), px(x, y + 1), px(x + 1, y + 1)];
            out.push(q(s.iter().map(|c| c[1]).sum::<f64>() / 4.0));
            out.push(q(s.iter().map(|c| c[2]).sum::<f64>() / 4.0));
        }
    }
    out
}

fn psnr(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let mse = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

fn dev_image(dev: &std::path::Path) -> image::RgbImage {
    let p = dev.join("sequences/anim_sintel_alley1_clean/0001.png");
    image::open(&p).unwrap().to_rgb8()
}

#[test]
fn v4l2_formats_decode_real_image_content() {
    let dev = require_dev!();
    let img = dev_image(&dev);
    // An odd-width crop also exercises the half-macropixel edge.
    let crop = image::imageops::crop_imm(&img, 3, 5, 321, 201).to_image();
    for im in [&img, &crop] {
        let (w, h) = (im.width() as usize, im.height() as usize);
        let yuyv = to_yuyv(im);
        assert_eq!(Some(yuyv.len()), PixelFormat::Yuyv.frame_bytes(w, h));
        let back = v4l2::decode(PixelFormat::Yuyv, &yuyv, w, h).unwrap();
        let p = psnr(im, &back);
        assert!(p > 32.0, "YUYV round trip PSNR {p:.1} dB");
        let nv12 = to_nv12(im);
        assert_eq!(Some(nv12.len()), PixelFormat::Nv12.frame_bytes(w, h));
        let back = v4l2::decode(PixelFormat::Nv12, &nv12, w, h).unwrap();
        let p = psnr(im, &back);
        assert!(p > 28.0, "NV12 round trip PSNR {p:.1} dB");
        let back = v4l2::decode(PixelFormat::Rgb24, im.as_raw(), w, h).unwrap();
        assert_eq!(&back, im);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(im)
            .unwrap();
        let back = v4l2::decode(PixelFormat::Mjpeg, &jpeg, w, h).unwrap();
        let p = psnr(im, &back);
        assert!(p > 30.0, "MJPEG PSNR {p:.1} dB");
        // A wrong size is an error, not a panic.
        assert!(v4l2::decode(PixelFormat::Mjpeg, &jpeg, w + 1, h).is_err());
    }
}

#[test]
fn v4l2_flat_colours_are_exact_to_rounding_and_bad_buffers_are_errors() {
    for c in [[0u8, 0, 0], [255, 255, 255], [200, 30, 90], [12, 180, 240]] {
        let img = image::RgbImage::from_pixel(6, 4, image::Rgb(c));
        for (fmt, buf) in [
            (PixelFormat::Yuyv, to_yuyv(&img)),
            (PixelFormat::Nv12, to_nv12(&img)),
        ] {
            let back = v4l2::decode(fmt, &buf, 6, 4).unwrap();
            for p in back.pixels() {
                for ch in 0..3 {
                    let d = (p.0[ch] as i32 - c[ch] as i32).abs();
                    assert!(d <= 2, "{fmt:?} {c:?} -> {:?}", p.0);
                }
            }
            assert!(v4l2::decode(fmt, &buf[..buf.len() - 1], 6, 4).is_err());
            assert!(v4l2::decode(fmt, &buf, 0, 4).is_err());
        }
    }
    assert!(v4l2::decode(PixelFormat::Mjpeg, b"not a jpeg", 4, 4).is_err());
    assert!(v4l2::decode(PixelFormat::Mjpeg, &[], 4, 4).is_err());
    assert!(PixelFormat::from_fourcc("H264").is_err());
    assert_eq!(
        PixelFormat::from_fourcc("mjpg").unwrap(),
        PixelFormat::Mjpeg
    );
}

#[test]
fn a_missing_v4l2_device_is_a_clear_error() {
    let path = PathBuf::from("/dev/video97");
    if path.exists() {
        eprintln!("SKIP: /dev/video97 exists here");
        return;
    }
    let opts = v4l2::CaptureOptions::parse(Some("640x480"), Some("YUYV")).unwrap();
    let err = match v4l2::open_capture(&path, &opts) {
        Ok(_) => panic!("opening a missing device succeeded"),
        Err(e) => e,
    };
    let text = err.to_string();
    assert!(matches!(err, Error::Io { .. }), "{text}");
    assert!(
        text.contains("/dev/video97") && text.contains("V4L2"),
        "{text}"
    );
    assert!(v4l2::CaptureOptions::parse(Some("640"), None).is_err());
    assert!(v4l2::CaptureOptions::parse(Some("0x480"), None).is_err());
    // Listing never fails for lack of devices.
    assert!(v4l2::list_devices().is_ok());
}

#[test]
fn a_node_that_is_not_a_v4l2_device_is_a_clear_error() {
    // /dev/null opens but answers no V4L2 ioctl: the capture path must say so, not panic.
    let opts = v4l2::CaptureOptions::default();
    let err = match v4l2::open_capture(std::path::Path::new("/dev/null"), &opts) {
        Ok(_) => panic!("/dev/null opened as a capture device"),
        Err(e) => e,
    };
    let text = err.to_string();
    assert!(
        text.contains("/dev/null") && text.contains("V4L2"),
        "{text}"
    );
}

#[test]
fn v4l2_strided_buffers_decode_like_tight_ones() {
    let dev = require_dev!();
    let img = dev_image(&dev);
    let crop = image::imageops::crop_imm(&img, 1, 2, 157, 91).to_image();
    let (w, h) = (crop.width() as usize, crop.height() as usize);
    for (fmt, tight) in [
        (PixelFormat::Yuyv, to_yuyv(&crop)),
        (PixelFormat::Nv12, to_nv12(&crop)),
        (PixelFormat::Rgb24, crop.as_raw().clone()),
    ] {
        let (row, rows) = match fmt {
            PixelFormat::Yuyv => (w.div_ceil(2) * 4, h),
            PixelFormat::Rgb24 => (w * 3, h),
            _ => (w, h + h.div_ceil(2)),
        };
        // Drivers pad rows to an alignment: rebuild the buffer with a 64-byte-aligned stride
        // and junk in the padding.
        let stride = (row.max(2 * w.div_ceil(2)) + 63) / 64 * 64;
        let mut padded = vec![0xA5u8; stride * rows];
        let mut off = 0;
        for r in 0..rows {
            let len = if fmt == PixelFormat::Nv12 && r >= h {
                2 * w.div_ceil(2)
            } else {
                row
            };
            padded[r * stride..r * stride + len].copy_from_slice(&tight[off..off + len]);
            off += len;
        }
        let back = v4l2::unstride(fmt, &padded, w, h, stride).unwrap();
        assert_eq!(back, tight, "{fmt:?}");
        let a = v4l2::decode(fmt, &back, w, h).unwrap();
        let b = v4l2::decode(fmt, &tight, w, h).unwrap();
        assert_eq!(a, b, "{fmt:?}");
        assert!(v4l2::unstride(fmt, &padded[..padded.len() - stride], w, h, stride).is_err());
    }
}

// ---------------------------------------------------------------------------------------------
// The bench report
// ---------------------------------------------------------------------------------------------

#[test]
fn bench_reports_the_stable_json_layout() {
    let dir = tempfile::tempdir().unwrap();
    for i in 0..4u32 {
        let img = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4 + i * 9) as u8, (y * 5) as u8, ((x + y) * 2) as u8])
        });
        img.save(dir.path().join(format!("{i:04}.png"))).unwrap();
    }
    let json = dir.path().join("bench.json");
    let args = BenchOptions {
        input: dir.path().to_path_buf(),
        realtime: false,
        fps_in: Some(Rational::from_int(30)),
        budget_ms: None,
        factor: 2,
        duration: 0.3,
        level: Some("repeat".into()),
        serial: false,
        no_stand_ins: false,
        max_frames: None,
        queue: 1,
        input_fps: Rational::from_int(24),
        json: Some(json.clone()),
        ..BenchOptions::default()
    };
    let s = run_bench(&args).unwrap();
    assert!(s.frames_out > 4);
    assert_eq!(s.deadline_misses, 0, "no budget, no misses");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for st in pipeline::STAGES {
        for k in ["p50", "p95", "p99", "max", "busy_s"] {
            assert!(v["stages"][st][k].is_number(), "stages.{st}.{k}");
        }
    }
    for k in ["p50", "p95", "p99", "max"] {
        assert!(v["end_to_end_ms"][k].is_number(), "{k}");
    }
    assert_eq!(v["frames_out"].as_u64().unwrap(), s.frames_out);
    let inb = v["levels"]["repeat"].as_u64().unwrap();
    assert_eq!(
        inb,
        (s.frames_out - 1) / 2,
        "one in-between per source interval"
    );
    assert!(v["rss_mb"]["peak"].as_f64().unwrap() > 0.0);
    // The serial baseline runs the same hooks.
    let serial = run_bench(&BenchOptions {
        serial: true,
        json: None,
        ..args
    })
    .unwrap();
    assert!(serial.frames_out > 4);
    let _ = AtomicU64::new(0);
}
