//! Fuzz target: a COLMAP text model: cameras.txt, images.txt and points3D.txt, split at `\n----\n`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let [cameras, images, points] = heapscan_fuzz::parts::<3>(data);
    let cameras = heapscan_fuzz::file("cameras.txt", cameras);
    heapscan_fuzz::file("images.txt", images);
    heapscan_fuzz::file("points3D.txt", points);
    if let Some(dir) = cameras.parent() {
        let _ = heapscan_pointcloud::colmap::ColmapModel::read_text(dir);
    }
});
