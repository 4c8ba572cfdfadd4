//! The `capture` thread of live streams: a camera does not wait for the pipeline.
//!
//! Takes a paced [`Source`] (a V4L2 device, or a file played at its frame rate, whose `next`
//! records each frame's arrival in the latency ladder) and gives a [`Source`] that the
//! pipeline's `decode` stage reads. A thread of its own pulls the inner source as its frames
//! come and queues them (up to a memory cap), so back pressure from a busy pipeline never delays
//! an arrival: every frame's arrival, and with it its deadline and its stand-in, is known on
//! time, and the `encode` stage's deadline guard can emit the stand-in when the real frame is
//! late. Without it, a blocked `decode` would hold the next frame in the source, its deadline
//! unknown until the frame was taken, often already past. The capture and `encode` threads ask
//! the scheduler for a higher priority ([`crate::os::raise_thread_priority`]) where the process may. No
//! paper equation lives here.

use std::thread::JoinHandle;

use crossbeam_channel::{bounded, Receiver};

use crate::frame::Frame;
use crate::io::{Source, StreamInfo};
use crate::{Error, Result};

use crate::os::raise_thread_priority;
use crate::pipeline::StopFlag;

/// Memory the capture queue may hold (frames waiting for `decode`), in bytes.
pub const CAPTURE_BYTES: usize = 256 << 20;

/// Queue length for frames of `info`'s size: [`CAPTURE_BYTES`] worth of 16-bit RGBA frames
/// (the largest form a frame takes), at least 4 and at most 600.
pub fn capture_capacity(info: &StreamInfo) -> usize {
    let frame = info.width.max(1) * info.height.max(1) * 8;
    (CAPTURE_BYTES / frame).clamp(4, 600)
}

/// A source read ahead on its own thread (see the module docs).
pub struct Capture {
    rx: Receiver<Result<Frame>>,
    info: StreamInfo,
    depth: u8,
    // Detached when dropped: the inner source may be blocked reading a pipe or a device.
    _thread: JoinHandle<()>,
}

impl Capture {
    /// Starts the `capture` thread on `source`, queueing up to `capacity` frames. It ends at the
    /// end of the source, after an error (which is queued in order), when `stop` is set, or when
    /// the reader goes away.
    pub fn spawn(mut source: Box<dyn Source>, capacity: usize, stop: StopFlag) -> Result<Capture> {
        let info = source.info().clone();
        let depth = source.depth();
        let (tx, rx) = bounded::<Result<Frame>>(capacity.max(1));
        let thread = std::thread::Builder::new()
            .name("capture".into())
            .spawn(move || {
                raise_thread_priority();
                while !stop.is_stopped() {
                    let Some(item) = source.next() else {
                        break;
                    };
                    let failed = item.is_err();
                    if tx.send(item).is_err() || failed {
                        break;
                    }
                }
            })
            .map_err(|e| Error::io("thread capture", e))?;
        Ok(Capture {
            rx,
            info,
            depth,
            _thread: thread,
        })
    }
}

impl Iterator for Capture {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        self.rx.recv().ok()
    }
}

impl Source for Capture {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn depth(&self) -> u8 {
        self.depth
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Rational;
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;
    use std::time::Duration;

    struct Slow {
        info: StreamInfo,
        k: u64,
        n: u64,
        fail_at: Option<u64>,
        produced: Arc<AtomicU64>,
    }

    impl Iterator for Slow {
        type Item = Result<Frame>;
        fn next(&mut self) -> Option<Result<Frame>> {
            if self.k == self.n {
                return None;
            }
            if Some(self.k) == self.fail_at {
                self.k += 1;
                return Some(Err(Error::format("test source", "broken frame")));
            }
            std::thread::sleep(Duration::from_millis(2));
            let img = image::RgbImage::from_pixel(3, 2, image::Rgb([self.k as u8; 3]));
            let f = Frame::new(self.k, Rational::from_int(self.k), img);
            self.k += 1;
            self.produced.store(self.k, Ordering::SeqCst);
            Some(Ok(f))
        }
    }

    impl Source for Slow {
        fn info(&self) -> &StreamInfo {
            &self.info
        }
    }

    fn slow(n: u64, fail_at: Option<u64>, produced: Arc<AtomicU64>) -> Box<dyn Source> {
        Box::new(Slow {
            info: StreamInfo {
                width: 3,
                height: 2,
                rate: Rational::from_int(30),
                aspect: None,
                yuv: None,
                frames: None,
                name: "slow".into(),
            },
            k: 0,
            n,
            fail_at,
            produced,
        })
    }

    #[test]
    fn frames_come_through_in_order_and_the_source_is_read_ahead() {
        let produced = Arc::new(AtomicU64::new(0));
        let cap =
            Capture::spawn(slow(20, None, produced.clone()), 64, StopFlag::default()).unwrap();
        assert_eq!(cap.info().width, 3);
        // Nobody reads yet: the source is still read to its end (up to the queue's capacity).
        for _ in 0..5000 {
            if produced.load(Ordering::SeqCst) == 20 {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(
            produced.load(Ordering::SeqCst),
            20,
            "the source was not read ahead"
        );
        let got: Vec<u64> = cap.map(|f| f.unwrap().index).collect();
        assert_eq!(got, (0..20).collect::<Vec<_>>());
    }

    #[test]
    fn an_error_ends_the_stream_after_the_frames_before_it() {
        let cap =
            Capture::spawn(slow(10, Some(4), Arc::default()), 2, StopFlag::default()).unwrap();
        let got: Vec<std::result::Result<u64, String>> = cap
            .map(|f| f.map(|f| f.index).map_err(|e| e.to_string()))
            .collect();
        assert_eq!(got.len(), 5);
        assert_eq!(got[..4], [Ok(0), Ok(1), Ok(2), Ok(3)]);
        assert!(got[4].as_ref().unwrap_err().contains("broken frame"));
    }

    #[test]
    fn capacity_follows_the_frame_size() {
        let mut info = slow(1, None, Arc::default()).info().clone();
        assert_eq!(capture_capacity(&info), 600);
        info.width = 1920;
        info.height = 1080;
        assert_eq!(
            capture_capacity(&info),
            (CAPTURE_BYTES / (1920 * 1080 * 8)).max(4)
        );
        info.width = 100_000;
        assert_eq!(capture_capacity(&info), 4);
    }
}
