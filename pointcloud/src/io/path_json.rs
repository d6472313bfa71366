//! Paths in JSON reports. serde writes a `Path` only when it is valid UTF-8 and fails otherwise (and
//! `serde_json::json!` panics on that failure), yet a file name on Linux is any bytes: these write the path
//! lossily (invalid bytes as U+FFFD, as `Path::display` shows them), so a report about `bad\xff.ply` is written.
//! Use them as `#[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]`.
//!
//! ```
//! use std::path::PathBuf;
//! #[derive(serde::Serialize)]
//! struct Report {
//!     #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
//!     file: PathBuf,
//! }
//! # #[cfg(unix)] {
//! use std::os::unix::ffi::OsStrExt;
//! let file = PathBuf::from(std::ffi::OsStr::from_bytes(b"bad\xff.ply"));
//! assert_eq!(serde_json::to_string(&Report { file }).unwrap(), "{\"file\":\"bad\u{fffd}.ply\"}");
//! # }
//! ```

use std::path::Path;

use serde::Serializer;
use serde::ser::SerializeSeq;

/// The path as a string, invalid UTF-8 replaced.
pub fn shown(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}

/// Serialises a path lossily.
///
/// # Errors
/// The serializer's.
pub fn lossy<P: AsRef<Path>, S: Serializer>(path: &P, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&path.as_ref().to_string_lossy())
}

/// Serialises an optional path lossily (`null` for `None`).
///
/// # Errors
/// The serializer's.
pub fn lossy_option<P: AsRef<Path>, S: Serializer>(path: &Option<P>, s: S) -> Result<S::Ok, S::Error> {
    match path {
        Some(p) => s.serialize_some(&p.as_ref().to_string_lossy()),
        None => s.serialize_none(),
    }
}

/// Serialises a list of paths lossily.
///
/// # Errors
/// The serializer's.
pub fn lossy_seq<P: AsRef<Path>, S: Serializer>(paths: &[P], s: S) -> Result<S::Ok, S::Error> {
    let mut seq = s.serialize_seq(Some(paths.len()))?;
    for p in paths {
        seq.serialize_element(&p.as_ref().to_string_lossy())?;
    }
    seq.end()
}

#[cfg(all(test, unix))]
mod tests {
    use std::ffi::OsStr;
    use std::os::unix::ffi::OsStrExt;
    use std::path::PathBuf;

    #[derive(serde::Serialize)]
    struct Files {
        #[serde(serialize_with = "super::lossy_option")]
        one: Option<PathBuf>,
        #[serde(serialize_with = "super::lossy_option")]
        none: Option<PathBuf>,
        #[serde(serialize_with = "super::lossy_seq")]
        many: Vec<PathBuf>,
    }

    #[test]
    fn paths_that_are_not_utf8_are_written_with_the_replacement_character() {
        let bad = PathBuf::from(OsStr::from_bytes(b"d\xffr/x.ply"));
        let f = Files { one: Some(bad.clone()), none: None, many: vec![bad, PathBuf::from("ok.pcd")] };
        let json = serde_json::to_string(&f).unwrap();
        assert_eq!(json, r#"{"one":"d�r/x.ply","none":null,"many":["d�r/x.ply","ok.pcd"]}"#);
    }
}
