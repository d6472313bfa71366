//! Fuzz target: Open3D pinhole intrinsics JSON.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("intrinsics.json", data);
    let _ = heapscan_pointcloud::CameraIntrinsics::read(&path);
});
