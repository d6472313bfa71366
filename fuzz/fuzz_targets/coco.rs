//! Fuzz target: a COCO instances file, its RLE masks decoded as `heapscan cloud` decodes them.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("coco.json", data);
    if let Ok(coco) = heapscan_pointcloud::coco::CocoDataset::read(&path) {
        for a in &coco.annotations {
            let _ = a.segmentation.to_mask();
        }
    }
});
