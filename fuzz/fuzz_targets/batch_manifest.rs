//! Fuzz target: a `heapscan volume --batch` manifest.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("heaps.json", data);
    let _ = heapscan_pipelines::batch::read_manifest(&path);
});
