//! Helpers shared by the fuzz targets: the readers take paths, so each input is written to a file of the
//! right name in a folder of this process's own.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// This process's scratch folder (removed when the process ends normally).
fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("a scratch folder for the fuzz inputs")).path()
}

/// Writes `bytes` to the scratch file `name` and returns its path.
pub fn file(name: &str, bytes: &[u8]) -> PathBuf {
    let path = scratch().join(name);
    std::fs::write(&path, bytes).expect("write a fuzz input");
    path
}

/// Splits an input into `N` parts at the separator line `\n----\n` (missing parts are empty), so that one
/// input can hold several files of a set (a COLMAP model's three).
pub fn parts<const N: usize>(data: &[u8]) -> [&[u8]; N] {
    const SEP: &[u8] = b"\n----\n";
    let mut out = [&data[..0]; N];
    let mut rest = data;
    for (k, slot) in out.iter_mut().enumerate() {
        if k + 1 == N {
            *slot = rest;
            break;
        }
        match rest.windows(SEP.len()).position(|w| w == SEP) {
            Some(i) => {
                *slot = &rest[..i];
                rest = &rest[i + SEP.len()..];
            }
            None => {
                *slot = rest;
                rest = &rest[rest.len()..];
            }
        }
    }
    out
}
