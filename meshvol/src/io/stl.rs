//! STL, binary (80-byte header, count, 50 bytes per triangle: normal, three corners as f32, attribute) or
//! ASCII (`solid ... facet normal ... outer loop vertex x y z ×3 endloop endfacet ... endsolid`). A file whose
//! size is exactly 84 + 50·count is binary even when its header begins with "solid" (many exporters do that).

use std::io::Write;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;

use super::numbers;

pub(super) fn parse(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let binary_size = |b: &[u8]| {
        b.len() >= 84 && {
            let n = u32::from_le_bytes([b[80], b[81], b[82], b[83]]) as usize;
            b.len() == 84 + 50 * n
        }
    };
    if bytes.starts_with(b"solid") && !binary_size(bytes) {
        return parse_ascii(bytes);
    }
    if bytes.len() < 84 {
        return Err(format!("truncated: {} bytes, a binary STL needs at least 84", bytes.len()));
    }
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
    if bytes.len() < 84 + 50 * n {
        return Err(format!(
            "truncated: {n} triangles need {} bytes, the file has {}",
            84 + 50 * n,
            bytes.len()
        ));
    }
    if n == 0 {
        return Err("no triangles".into());
    }
    let f = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as f64;
    let mut mesh = TriangleMesh { vertices: Vec::with_capacity(3 * n), faces: Vec::with_capacity(n) };
    for t in 0..n {
        let base = 84 + 50 * t + 12;
        for c in 0..3 {
            let o = base + 12 * c;
            mesh.vertices.push(Point3::new(f(o), f(o + 4), f(o + 8)));
        }
        let v = 3 * t as u32;
        mesh.faces.push([v, v + 1, v + 2]);
    }
    Ok(mesh)
}

fn parse_ascii(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| "ASCII STL is not text")?;
    let mut mesh = TriangleMesh::default();
    let mut corners = 0;
    for (n, line) in text.lines().enumerate() {
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.first() {
            Some(&"vertex") => {
                let [x, y, z] = numbers::<3>(&toks[1..], n + 1).map_err(|e| format!("bad vertex: {e}"))?;
                mesh.vertices.push(Point3::new(x, y, z));
                corners += 1;
            }
            Some(&"endloop") => {
                if corners != 3 {
                    return Err(format!("line {}: a facet with {corners} vertices", n + 1));
                }
                let v = mesh.vertices.len() as u32 - 3;
                mesh.faces.push([v, v + 1, v + 2]);
                corners = 0;
            }
            _ => {}
        }
    }
    if corners != 0 {
        return Err("truncated: the file ends inside a facet".into());
    }
    if mesh.faces.is_empty() {
        return Err("no facets".into());
    }
    Ok(mesh)
}

pub(super) fn write(w: &mut dyn Write, mesh: &TriangleMesh) -> std::io::Result<()> {
    let mut header = [0u8; 80];
    let text = b"binary STL written by heapscan";
    header[..text.len()].copy_from_slice(text);
    w.write_all(&header)?;
    w.write_all(&(mesh.faces.len() as u32).to_le_bytes())?;
    for k in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(k);
        let n = (b - a).cross(&(c - a));
        let n = if n.norm() > 0.0 { n.normalize() } else { n };
        for v in [n.x, n.y, n.z, a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z] {
            w.write_all(&(v as f32).to_le_bytes())?;
        }
        w.write_all(&[0, 0])?;
    }
    Ok(())
}
