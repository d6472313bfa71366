//! Fuzz target: a detector in safetensors, with heapscan's metadata.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("model.safetensors", data);
    let _ = heapscan_segnet::checkpoint::detector_metadata(&path);
    let _ = heapscan_segnet::Weights::read(&path);
});
