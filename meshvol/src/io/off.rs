//! Object File Format: `OFF`, then `vertices faces edges`, the vertices, and faces as `n i0 i1 ...` (0-based,
//! polygons fanned); `#` comments.

use std::io::Write;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;

use super::numbers;

pub(super) fn parse(bytes: &[u8]) -> Result<TriangleMesh, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| "not UTF-8 text")?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(n, l)| (n + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty());
    let (_, head) = lines.next().ok_or("empty file")?;
    let mut counts_line = None;
    if let Some(rest) = head.strip_prefix("OFF") {
        if !rest.trim().is_empty() {
            counts_line = Some(rest.trim().to_string());
        }
    } else {
        return Err("does not start with OFF".into());
    }
    let (n_line, counts) = match counts_line {
        Some(c) => (1, c),
        None => lines.next().map(|(n, l)| (n, l.to_string())).ok_or("no counts line")?,
    };
    let toks: Vec<&str> = counts.split_whitespace().collect();
    let [nv, nf] = numbers::<2>(&toks, n_line)?;
    let (nv, nf) = (nv as usize, nf as usize);
    if nv > bytes.len() || nf > bytes.len() {
        return Err(format!("counts {nv} vertices, {nf} faces exceed the file"));
    }
    let mut mesh = TriangleMesh { vertices: Vec::with_capacity(nv), faces: Vec::with_capacity(nf) };
    for k in 0..nv {
        let (n, l) = lines.next().ok_or(format!("file ends at vertex {k} of {nv}"))?;
        let toks: Vec<&str> = l.split_whitespace().collect();
        let [x, y, z] = numbers::<3>(&toks, n)?;
        mesh.vertices.push(Point3::new(x, y, z));
    }
    for k in 0..nf {
        let (n, l) = lines.next().ok_or(format!("file ends at face {k} of {nf}"))?;
        let toks: Vec<&str> = l.split_whitespace().collect();
        let c: usize = toks.first().and_then(|t| t.parse().ok()).ok_or(format!("line {n}: bad face"))?;
        if c < 3 || toks.len() < c + 1 {
            return Err(format!("line {n}: face with {c} corners"));
        }
        let idx: Vec<u32> = toks[1..=c]
            .iter()
            .map(|t| {
                t.parse::<u32>()
                    .ok()
                    .filter(|&i| (i as usize) < nv)
                    .ok_or(format!("line {n}: index {t:?} out of range"))
            })
            .collect::<Result<_, _>>()?;
        for j in 1..c - 1 {
            mesh.faces.push([idx[0], idx[j], idx[j + 1]]);
        }
    }
    Ok(mesh)
}

pub(super) fn write(w: &mut dyn Write, mesh: &TriangleMesh) -> std::io::Result<()> {
    writeln!(w, "OFF\n{} {} 0", mesh.vertices.len(), mesh.faces.len())?;
    for v in &mesh.vertices {
        writeln!(w, "{} {} {}", v.x, v.y, v.z)?;
    }
    for f in &mesh.faces {
        writeln!(w, "3 {} {} {}", f[0], f[1], f[2])?;
    }
    Ok(())
}
