//! Whole-pipeline throughput: the six stage threads running the quality ladder pinned to
//! `composite-fast` and `composite-half`, factor 2, on 640x360 and 1280x720 frames made from the
//! bundled demo clip (4 source frames -> 7 output frames per iteration, unpaced).
//!
//! Run: `cargo bench --bench pipeline` (a few minutes on two busy cores).

use std::sync::Arc;
use std::time::Duration;

use brushflow::frame::{Frame, Rational};
use brushflow::interp::Timing;
use brushflow::io::{Sink, Source, StreamInfo};
use brushflow::pipeline::{self, RunOptions};
use brushflow::realtime::controller::{Clock, Level, MonotonicClock};
use brushflow::realtime::ladder::{Ladder, LadderOptions};
use brushflow::realtime::stats::Recorder;
use brushflow::Result;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn pictures(w: u32, h: u32) -> Vec<image::RgbImage> {
    let demo = [
        include_bytes!("../tests/data/demo/0001.png").as_slice(),
        include_bytes!("../tests/data/demo/0002.png").as_slice(),
        include_bytes!("../tests/data/demo/0003.png").as_slice(),
    ];
    let mut v: Vec<_> = demo
        .iter()
        .map(|b| {
            let img = image::load_from_memory(b).unwrap().to_rgb8();
            image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle)
        })
        .collect();
    v.push(v[1].clone());
    v
}

struct Frames(std::vec::IntoIter<Frame>, StreamInfo);

impl Iterator for Frames {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        self.0.next().map(Ok)
    }
}

impl Source for Frames {
    fn info(&self) -> &StreamInfo {
        &self.1
    }
}

struct Null(u64);

impl Sink for Null {
    fn write(&mut self, _f: &Frame) -> Result<()> {
        self.0 += 1;
        Ok(())
    }
    fn finish(self: Box<Self>) -> Result<u64> {
        Ok(self.0)
    }
}

fn bench_pipeline(c: &mut Criterion) {
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_millis(500));
    for (w, h) in [(640u32, 360u32), (1280, 720)] {
        let pics = pictures(w, h);
        for level in [Level::CompositeFast, Level::CompositeHalf] {
            let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
            let opts = LadderOptions {
                factor: 2,
                budget: None,
                pinned: Some(level),
                ..LadderOptions::default()
            };
            let ladder = Arc::new(Ladder::new(opts, clock, Arc::new(Recorder::new())).unwrap());
            g.throughput(Throughput::Elements(2 * pics.len() as u64 - 1));
            g.bench_function(format!("{}/{w}x{h}", level.name()), |b| {
                b.iter(|| {
                    let frames: Vec<Frame> = pics
                        .iter()
                        .enumerate()
                        .map(|(i, p)| {
                            Frame::new(i as u64, Rational::new(i as u64, 30).unwrap(), p.clone())
                        })
                        .collect();
                    let info = StreamInfo {
                        width: w as usize,
                        height: h as usize,
                        rate: Rational::from_int(30),
                        aspect: None,
                        yuv: None,
                        frames: Some(frames.len() as u64),
                        name: "bench".into(),
                    };
                    let opts = RunOptions {
                        timing: Timing::Factor(2),
                        ..RunOptions::default()
                    };
                    let r = pipeline::run(
                        Box::new(Frames(frames.into_iter(), info)),
                        Box::new(Null(0)),
                        ladder.clone(),
                        &opts,
                    )
                    .unwrap();
                    assert_eq!(r.written, 7);
                });
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench_pipeline);
criterion_main!(benches);
