//! Mesh files by extension: `.ply` (ASCII or binary, through `heapscan-pointcloud`), `.obj`, `.stl` (binary or
//! ASCII) and `.off`. STL's per-face corners are merged into shared vertices on reading.

mod obj;
mod off;
mod stl;

use std::path::Path;

use heapscan_pointcloud::io::{read_bytes, write_atomic};
use heapscan_pointcloud::{PlyEncoding, TriangleMesh};

use crate::repair::{RepairOptions, repair};
use crate::{Error, Result};

fn extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

fn malformed(path: &Path, reason: impl Into<String>) -> Error {
    Error::Malformed { path: path.to_path_buf(), reason: reason.into() }
}

/// Reads a mesh; the format follows the extension.
///
/// # Errors
/// [`Error::Malformed`] naming the file and the fault (unknown extension, truncated file, bad numbers, an index
/// out of range), or the underlying I/O error.
pub fn read_mesh(path: &Path) -> Result<TriangleMesh> {
    let ext = extension(path);
    if ext == "ply" {
        return Ok(TriangleMesh::read_ply(path)?);
    }
    let bytes = read_bytes(path)?;
    let mesh = match ext.as_str() {
        "obj" => obj::parse(&bytes),
        "off" => off::parse(&bytes),
        "stl" => stl::parse(&bytes).map(|mut m| {
            let opts = RepairOptions { orient: false, ..RepairOptions::default() };
            repair(&mut m, &opts);
            m
        }),
        other => Err(format!("no mesh reader for .{other} (use .ply, .obj, .stl or .off)")),
    }
    .map_err(|r| malformed(path, r))?;
    // Indices in range, every vertex finite (PLY's reader checks the same).
    mesh.validate().map_err(|e| malformed(path, e.to_string()))?;
    Ok(mesh)
}

/// Writes a mesh atomically; `.ply` binary, `.obj`, `.stl` binary or `.off` by extension.
///
/// # Errors
/// [`Error::Malformed`] for an unknown extension, or the I/O error.
pub fn write_mesh(path: &Path, mesh: &TriangleMesh) -> Result<()> {
    mesh.validate()?;
    match extension(path).as_str() {
        "ply" => mesh.write_ply(path, PlyEncoding::BinaryLittleEndian)?,
        "obj" => write_atomic(path, |w| obj::write(w, mesh))?,
        "stl" => write_atomic(path, |w| stl::write(w, mesh))?,
        "off" => write_atomic(path, |w| off::write(w, mesh))?,
        other => {
            return Err(malformed(
                path,
                format!("no mesh writer for .{other} (use .ply, .obj, .stl or .off)"),
            ));
        }
    }
    Ok(())
}

/// Parses whitespace-separated numbers, naming the line in errors.
pub(crate) fn numbers<const N: usize>(toks: &[&str], line: usize) -> std::result::Result<[f64; N], String> {
    if toks.len() < N {
        return Err(format!("line {line}: expected {N} numbers"));
    }
    let mut out = [0.0; N];
    for (k, t) in toks.iter().take(N).enumerate() {
        out[k] = t.parse().map_err(|_| format!("line {line}: bad number {t:?}"))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use heapscan_pointcloud::nalgebra::Point3;

    #[test]
    fn every_format_round_trips_a_closed_mesh() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let cube = TriangleMesh::cuboid(Point3::new(-1.0, 0.5, 2.0), Point3::new(0.25, 1.75, 2.5));
        for ext in ["ply", "obj", "stl", "off"] {
            let p = dir.path().join(format!("cube.{ext}"));
            write_mesh(&p, &cube)?;
            let back = read_mesh(&p)?;
            assert_eq!(back.faces.len(), 12, "{ext}");
            assert_eq!(back.vertices.len(), 8, "{ext}: shared vertices");
            assert!((back.signed_volume() - cube.signed_volume()).abs() < 1e-6, "{ext}");
            assert!(crate::topology(&back).watertight, "{ext}");
        }
        Ok(())
    }

    #[test]
    fn readers_reject_malformed_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut cut_stl = vec![0u8; 90];
        cut_stl[80] = 2; // claims two triangles (184 bytes)
        let cases: [(&str, &[u8], &str); 8] = [
            ("bad.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "out of range"),
            ("word.obj", b"v 0 zero 0\n", "bad number"),
            ("zero.obj", b"v 0 0 0\nf 0 1 2\n", "index 0"),
            ("count.off", b"OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n", "vertex"),
            ("head.off", b"PLY\n3 1 0\n", "OFF"),
            ("cut.stl", &cut_stl, "truncated"),
            ("ascii.stl", b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0\n", "bad"),
            ("mesh.xyz", b"1 2 3", "no mesh reader"),
        ];
        for (name, bytes, needle) in cases {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).expect("write");
            let err = read_mesh(&p).expect_err(name).to_string();
            assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
        }
    }
}
