//! The Middlebury `.flo` reader: any bytes as a `.flo` file.
#![no_main]

use brushflow::flow::FlowField;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(f) = FlowField::from_flo_bytes(data) {
        assert_eq!(f.to_flo_bytes().len(), 12 + f.width() * f.height() * 8);
    }
});
