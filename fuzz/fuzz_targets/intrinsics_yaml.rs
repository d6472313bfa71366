//! Fuzz target: ROS camera_info YAML.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("camera_info.yaml", data);
    let _ = heapscan_pointcloud::CameraIntrinsics::read(&path);
});
