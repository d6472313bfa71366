//! Fuzz target: a point cloud in PCD (ascii or binary).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("cloud.pcd", data);
    let _ = heapscan_pointcloud::PointCloud::read(&path);
});
