//! The bundled demo clip.
//!
//! Takes nothing and gives a [`Source`] of the 12-frame, 320x320 clip in `tests/data/demo`
//! (a slow pan over Munch's *The Scream*, public domain; see that folder's README), compiled
//! into the binary with `include_bytes!` so `brushflow interp` without `--input` runs from any
//! folder. No paper equation lives here.

use super::{Source, StreamInfo};
use crate::frame::{Frame, Rational};
use crate::{Error, Result};

/// The demo frames as PNG bytes, in order.
pub const DEMO_PNGS: [&[u8]; 12] = [
    include_bytes!("../../tests/data/demo/0001.png"),
    include_bytes!("../../tests/data/demo/0002.png"),
    include_bytes!("../../tests/data/demo/0003.png"),
    include_bytes!("../../tests/data/demo/0004.png"),
    include_bytes!("../../tests/data/demo/0005.png"),
    include_bytes!("../../tests/data/demo/0006.png"),
    include_bytes!("../../tests/data/demo/0007.png"),
    include_bytes!("../../tests/data/demo/0008.png"),
    include_bytes!("../../tests/data/demo/0009.png"),
    include_bytes!("../../tests/data/demo/0010.png"),
    include_bytes!("../../tests/data/demo/0011.png"),
    include_bytes!("../../tests/data/demo/0012.png"),
];

/// Frame rate given to the demo clip.
pub const DEMO_RATE: u64 = 12;

/// The demo clip as a source (frames decoded lazily).
pub struct DemoSource {
    next: usize,
    info: StreamInfo,
}

/// Opens the demo clip.
pub fn demo_source() -> Result<DemoSource> {
    let first = decode(0)?;
    Ok(DemoSource {
        next: 0,
        info: StreamInfo {
            width: first.width() as usize,
            height: first.height() as usize,
            rate: Rational::from_int(DEMO_RATE),
            aspect: None,
            yuv: None,
            frames: Some(DEMO_PNGS.len() as u64),
            name: "the bundled demo clip".into(),
        },
    })
}

fn decode(i: usize) -> Result<image::RgbImage> {
    image::load_from_memory_with_format(DEMO_PNGS[i], image::ImageFormat::Png)
        .map(|img| img.to_rgb8())
        .map_err(|e| Error::format(format!("demo frame {i}"), e.to_string()))
}

impl Iterator for DemoSource {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        if self.next >= DEMO_PNGS.len() {
            return None;
        }
        let i = self.next;
        self.next += 1;
        let pts = Rational::new(i as u64, DEMO_RATE).expect("rate > 0");
        Some(decode(i).map(|rgb| Frame::new(i as u64, pts, rgb)))
    }
}

impl Source for DemoSource {
    fn info(&self) -> &StreamInfo {
        &self.info
    }
}
