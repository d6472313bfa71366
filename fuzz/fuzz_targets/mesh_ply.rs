//! Fuzz target: a mesh in PLY, read by `heapscan measure`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapscan_fuzz::file("mesh.ply", data);
    let _ = heapscan_meshvol::io::read_mesh(&path);
});
