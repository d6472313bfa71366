//! Fuzz target: a phone photo: JPEG (or PNG, TIFF) with EXIF, focal length and GPS.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = heapscan_sfm::photo::Photo::from_bytes(std::path::Path::new("IMG_0001.jpg"), data);
});
