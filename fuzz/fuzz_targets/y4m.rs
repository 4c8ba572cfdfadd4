//! The y4m reader, header and frames: any bytes as a y4m stream (as from stdin), read to the
//! end (at most 64 frames), every frame converted to RGB (8 bits) or 16-bit RGB (deep formats).
//! The default `io::Limits`: the reader allocates only what the data holds.
#![no_main]

use brushflow::io::y4m::Y4mSource;
use brushflow::io::SourceOptions;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let reader = Box::new(std::io::Cursor::new(data.to_vec()));
    if let Ok(source) = Y4mSource::from_reader(reader, "fuzz", &SourceOptions::default()) {
        for frame in source.take(64) {
            if frame.is_err() {
                break;
            }
        }
    }
});
