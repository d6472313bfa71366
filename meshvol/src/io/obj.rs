//! Wavefront OBJ: `v x y z` vertices and `f` faces (indices 1-based or negative-relative, `i/t/n` forms,
//! polygons fanned into triangles); other statements are ignored.

use std::io::Write;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;

use super::numbers;

pub(super) fn parse(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| "not UTF-8 text")?;
    let mut mesh = TriangleMesh::default();
    for (n, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.split_first() {
            Some((&"v", rest)) => {
                let [x, y, z] = numbers::<3>(rest, n + 1)?;
                mesh.vertices.push(Point3::new(x, y, z));
            }
            Some((&"f", rest)) => {
                let count = mesh.vertices.len() as i64;
                let idx: Vec<u32> = rest
                    .iter()
                    .map(|t| {
                        let first = t.split('/').next().unwrap_or("");
                        let i: i64 = first.parse().map_err(|_| format!("line {}: bad index {t:?}", n + 1))?;
                        let abs = match i {
                            0 => return Err(format!("line {}: index 0 (OBJ indices start at 1)", n + 1)),
                            i if i > 0 => i - 1,
                            i => count + i,
                        };
                        if abs < 0 || abs >= count {
                            return Err(format!(
                                "line {}: index {i} out of range ({count} vertices so far)",
                                n + 1
                            ));
                        }
                        Ok(abs as u32)
                    })
                    .collect::<Result<_, _>>()?;
                if idx.len() < 3 {
                    return Err(format!("line {}: a face needs 3 corners", n + 1));
                }
                for j in 1..idx.len() - 1 {
                    mesh.faces.push([idx[0], idx[j], idx[j + 1]]);
                }
            }
            _ => {}
        }
    }
    if mesh.faces.is_empty() {
        return Err("no faces".into());
    }
    Ok(mesh)
}

pub(super) fn write(w: &mut dyn Write, mesh: &TriangleMesh) -> std::io::Result<()> {
    writeln!(w, "# written by heapscan: {} vertices, {} faces", mesh.vertices.len(), mesh.faces.len())?;
    for v in &mesh.vertices {
        writeln!(w, "v {} {} {}", v.x, v.y, v.z)?;
    }
    for f in &mesh.faces {
        writeln!(w, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
    }
    Ok(())
}
