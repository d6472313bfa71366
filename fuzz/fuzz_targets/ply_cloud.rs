//! Fuzz target: a point cloud in PLY (ASCII or binary), read as `heapscan info` and every stage read it.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("cloud.ply", data);
    let _ = heapscan_pointcloud::PointCloud::read(&path);
});
