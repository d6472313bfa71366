//! Fuzz target: a 16-bit depth PNG.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("depth.png", data);
    let _ =
        heapscan_pointcloud::DepthImage::read_png(&path, &heapscan_pointcloud::DepthPngOptions::default());
});
