//! Fuzz target: a 16-bit instance label PNG and an 8-bit mask PNG.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("labels.png", data);
    let _ = heapscan_pointcloud::LabelImage::read_png(&path);
    let _ = heapscan_pointcloud::Mask::read_png(&path);
});
