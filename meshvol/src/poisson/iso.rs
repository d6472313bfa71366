//! Iso-surface extraction: marching cubes on the lattice of one depth, following the surface from the
//! cells that hold samples.
//!
//! Each cube's polygons are traced rather than looked up: on every face the crossings of the iso-value are joined
//! by segments that keep the inside on their left (seen from outside the cube), an ambiguous face (a saddle) is
//! decided by its centre value, and the segments of the six faces close into loops. Both cubes on a face make the
//! same decision from the same four values, so the surface has no cracks, and every polygon edge is shared by
//! exactly two polygons: a 2-manifold, closed except where it leaves the unit cube. The function is evaluated on
//! that lattice wherever the surface goes, also where the octree is coarser, so coarse regions leave no holes.

use std::collections::VecDeque;

use rustc_hash::{FxHashMap, FxHashSet};

use super::basis::corner_offset;
use super::octree::{pack, unpack};

/// Triangles and vertices (unit-cube coordinates) of an iso-surface.
pub(crate) struct IsoSurface {
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
}

/// The corners of each cube face (bits x = 1, y = 2, z = 4) counter-clockwise seen from outside, with the offset
/// of the cell across the face.
const FACES: [([usize; 4], [i32; 3]); 6] = [
    ([0, 4, 6, 2], [-1, 0, 0]),
    ([1, 3, 7, 5], [1, 0, 0]),
    ([0, 1, 5, 4], [0, -1, 0]),
    ([2, 6, 7, 3], [0, 1, 0]),
    ([0, 2, 3, 1], [0, 0, -1]),
    ([4, 5, 7, 6], [0, 0, 1]),
];

/// Extracts `{x : f(x) = iso}` on the lattice of depth `depth`, starting at the `seeds` (cell keys), with `f` given
/// at lattice vertices. The inside (`f ≥ iso`) is on the side opposite the face normals.
pub(crate) fn extract(depth: u32, seeds: &[u64], f: impl Fn([u32; 3]) -> f64, iso: f64) -> IsoSurface {
    let n = 1i64 << depth;
    let scale = 1.0 / n as f64;
    let mut value_cache: FxHashMap<u64, f64> = FxHashMap::default();
    let mut edge_vertex: FxHashMap<(u64, u64), u32> = FxHashMap::default();
    let mut out = IsoSurface { vertices: Vec::new(), faces: Vec::new() };
    let mut visited: FxHashSet<u64> = seeds.iter().copied().collect();
    let mut queue: VecDeque<u64> = seeds.iter().copied().collect();
    while let Some(cell) = queue.pop_front() {
        let c = unpack(cell);
        let corners: [[u32; 3]; 8] = std::array::from_fn(|l| {
            let o = corner_offset(l);
            [c[0] + o[0], c[1] + o[1], c[2] + o[2]]
        });
        let values: [f64; 8] = std::array::from_fn(|l| {
            let v = corners[l];
            *value_cache.entry(pack(v[0], v[1], v[2])).or_insert_with(|| f(v))
        });
        let inside: [bool; 8] = std::array::from_fn(|l| values[l] >= iso);
        if inside.iter().all(|&b| b) || inside.iter().all(|&b| !b) {
            continue;
        }
        polygonise(&corners, &values, &inside, iso, scale, &mut edge_vertex, &mut out);
        for (face, offset) in &FACES {
            let mixed = face.iter().any(|&l| inside[l]) && face.iter().any(|&l| !inside[l]);
            if !mixed {
                continue;
            }
            let next: [i64; 3] = std::array::from_fn(|a| i64::from(c[a]) + i64::from(offset[a]));
            if next.iter().all(|&x| (0..n).contains(&x)) {
                let key = pack(next[0] as u32, next[1] as u32, next[2] as u32);
                if visited.insert(key) {
                    queue.push_back(key);
                }
            }
        }
    }
    out
}

/// The loops of one cube: segments on each face from an inside-to-outside crossing to an outside-to-inside one,
/// chained, then triangulated with the faces' normals pointing outside.
fn polygonise(
    corners: &[[u32; 3]; 8],
    values: &[f64; 8],
    inside: &[bool; 8],
    iso: f64,
    scale: f64,
    edge_vertex: &mut FxHashMap<(u64, u64), u32>,
    out: &mut IsoSurface,
) {
    let mut vertex = |a: usize, b: usize| -> u32 {
        let (ka, kb) = (
            pack(corners[a][0], corners[a][1], corners[a][2]),
            pack(corners[b][0], corners[b][1], corners[b][2]),
        );
        let key = if ka < kb { (ka, kb) } else { (kb, ka) };
        *edge_vertex.entry(key).or_insert_with(|| {
            // Kept off the lattice vertices so that no two edges give the same point.
            let t = ((iso - values[a]) / (values[b] - values[a])).clamp(1e-6, 1.0 - 1e-6);
            let p: [f64; 3] = std::array::from_fn(|i| {
                (f64::from(corners[a][i]) + t * (f64::from(corners[b][i]) - f64::from(corners[a][i]))) * scale
            });
            out.vertices.push(p);
            (out.vertices.len() - 1) as u32
        })
    };
    // next[s] = e for each segment s → e; at most 12 crossings per cube.
    let mut next: Vec<(u32, u32)> = Vec::with_capacity(12);
    for (face, _) in &FACES {
        let mut starts = [None; 4];
        let mut ends = [None; 4];
        for i in 0..4 {
            let (a, b) = (face[i], face[(i + 1) % 4]);
            if inside[a] && !inside[b] {
                starts[i] = Some(vertex(a, b));
            } else if !inside[a] && inside[b] {
                ends[i] = Some(vertex(a, b));
            }
        }
        let crossings = starts.iter().flatten().count();
        let connected = crossings == 2 && {
            let centre: f64 = face.iter().map(|&l| values[l]).sum::<f64>() / 4.0;
            centre >= iso
        };
        for i in 0..4 {
            let Some(s) = starts[i] else { continue };
            // One crossing pair: its only end. A saddle: the next edge's end when the inside is connected
            // through the face centre, the previous edge's otherwise.
            let e = if crossings == 1 {
                ends.iter().flatten().next().copied()
            } else if connected {
                ends[(i + 1) % 4]
            } else {
                ends[(i + 3) % 4]
            };
            if let Some(e) = e {
                next.push((s, e));
            }
        }
    }
    let mut used = vec![false; next.len()];
    for first in 0..next.len() {
        if used[first] {
            continue;
        }
        let mut ring = Vec::with_capacity(next.len());
        let mut at = first;
        loop {
            used[at] = true;
            ring.push(next[at].0);
            let target = next[at].1;
            match next.iter().position(|&(s, _)| s == target) {
                Some(k) if !used[k] => at = k,
                _ => break,
            }
        }
        emit_loop(&ring, out);
    }
}

/// Triangulates one loop. The segments keep the inside on their left, so the loop runs clockwise seen from
/// outside the surface: the triangles take it backwards. Four corners split along the shorter diagonal; more
/// get a fan around their centroid.
fn emit_loop(ring: &[u32], out: &mut IsoSurface) {
    let p = |v: u32| out.vertices[v as usize];
    let d2 = |a: [f64; 3], b: [f64; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>();
    match ring.len() {
        0..=2 => {}
        3 => out.faces.push([ring[0], ring[2], ring[1]]),
        4 => {
            let [a, b, c, d] = [ring[0], ring[1], ring[2], ring[3]];
            if d2(p(a), p(c)) <= d2(p(b), p(d)) {
                out.faces.push([a, c, b]);
                out.faces.push([a, d, c]);
            } else {
                out.faces.push([b, d, c]);
                out.faces.push([b, a, d]);
            }
        }
        n => {
            let centre: [f64; 3] =
                std::array::from_fn(|i| ring.iter().map(|&v| p(v)[i]).sum::<f64>() / n as f64);
            out.vertices.push(centre);
            let c = (out.vertices.len() - 1) as u32;
            for i in 0..n {
                out.faces.push([c, ring[(i + 1) % n], ring[i]]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heapscan_pointcloud::TriangleMesh;
    use heapscan_pointcloud::nalgebra::Point3;

    fn sphere_surface(depth: u32, radius: f64) -> IsoSurface {
        let n = f64::from(1u32 << depth);
        let f = |v: [u32; 3]| -> f64 {
            let d2: f64 = v.iter().map(|&c| (f64::from(c) / n - 0.5).powi(2)).sum();
            radius - d2.sqrt()
        };
        // One seed cell on the sphere; the extraction follows the surface from there.
        let seed = pack(((0.5 + radius) * n) as u32, (n / 2.0) as u32, (n / 2.0) as u32);
        extract(depth, &[seed], f, 0.0)
    }

    #[test]
    fn a_sphere_is_closed_oriented_outward_and_of_the_right_volume() {
        let iso = sphere_surface(5, 0.3);
        let mesh = TriangleMesh {
            vertices: iso.vertices.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            faces: iso.faces,
        };
        let topology = crate::topology(&mesh);
        assert!(topology.watertight, "{topology:?}");
        assert_eq!(topology.components, 1);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.3f64.powi(3);
        let volume = mesh.signed_volume();
        // Linear interpolation on a 1/32 lattice cuts chords: a small negative error.
        assert!(((volume - exact) / exact).abs() < 0.01, "{volume} vs {exact}");
    }
}
