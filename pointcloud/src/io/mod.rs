//! File helpers shared by every reader and writer: atomic writes, whole-file reads, greyscale PNG.

mod atomic;
pub mod png;

pub use atomic::{read_bytes, temp_beside, write_atomic};
pub mod path_json;
pub mod pcd;
pub mod ply;
