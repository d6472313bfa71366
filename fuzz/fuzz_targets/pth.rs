//! Fuzz target: a PyTorch zip checkpoint (pickle and storages) and mmdetection class names.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("model.pth", data);
    let _ = heapscan_segnet::checkpoint::class_names(&path);
    let _ = heapscan_segnet::Weights::read(&path);
});
