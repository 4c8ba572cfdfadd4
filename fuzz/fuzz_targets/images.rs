//! The image-folder source: the bytes become the files of a folder (`1.<ext>` and `2.<ext>`, the
//! first byte picks the extension; split at the first `NEXT` into two different files, else the
//! same bytes twice), opened as an `ImageSequence` and read to the end. Limits of 4096 x 4096
//! and 4 Mpixel (smaller than the default's, so a header claiming the largest accepted frame
//! costs milliseconds, not a second): what a header claims is checked before it is allocated.
#![no_main]

use brushflow::io::images::{ImageSequence, IMAGE_EXTENSIONS};
use brushflow::io::{Limits, SourceOptions};
use libfuzzer_sys::fuzz_target;

fn folder() -> std::path::PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        std::path::PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    base.join(format!("bf_fuzz_images_{}", std::process::id()))
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let ext = IMAGE_EXTENSIONS[pick as usize % IMAGE_EXTENSIONS.len()];
    let (a, b) = match rest.windows(4).position(|w| w == b"NEXT") {
        Some(i) => (&rest[..i], &rest[i + 4..]),
        None => (rest, rest),
    };
    let dir = folder();
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(format!("1.{ext}")), a).unwrap();
    std::fs::write(dir.join(format!("2.{ext}")), b).unwrap();
    let opts = SourceOptions {
        limits: Limits {
            max_width: 4096,
            max_height: 4096,
            max_pixels: 1 << 22,
            ..Limits::default()
        },
        warnings: false,
        ..SourceOptions::default()
    };
    if let Ok(source) = ImageSequence::open(&dir, &opts) {
        for frame in source {
            if frame.is_err() {
                break;
            }
        }
    }
});
