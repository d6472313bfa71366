//! Iso-surface extraction: marching tetrahedra on the lattice of the finest depth, following the surface from
//! the cells that hold samples.
//!
//! Every cube is split into the same six tetrahedra around its main diagonal (corner 0 to corner 7), so the
//! triangulations of neighbouring cubes meet on shared faces: the surface has no cracks, and it is a
//! 2-manifold that is closed except where it leaves the unit cube. The function is evaluated on the finest
//! lattice wherever the surface goes, also where the octree is coarser, so coarse regions leave no holes.

use std::collections::VecDeque;

use rustc_hash::{FxHashMap, FxHashSet};

use super::basis::corner_offset;
use super::octree::{pack, unpack};

/// Triangles and vertices (unit-cube coordinates) of an iso-surface.
pub(crate) struct IsoSurface {
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
}

/// The six tetrahedra of a cube, as local corners (bits x = 1, y = 2, z = 4), all around the diagonal 0–7.
const TETRAHEDRA: [[usize; 4]; 6] =
    [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

/// The four corners of each cube face, with the offset of the cell across it.
const FACES: [([usize; 4], [i32; 3]); 6] = [
    ([0, 2, 4, 6], [-1, 0, 0]),
    ([1, 3, 5, 7], [1, 0, 0]),
    ([0, 1, 4, 5], [0, -1, 0]),
    ([2, 3, 6, 7], [0, 1, 0]),
    ([0, 1, 2, 3], [0, 0, -1]),
    ([4, 5, 6, 7], [0, 0, 1]),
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
        for tet in &TETRAHEDRA {
            polygonise(tet, &corners, &values, &inside, iso, scale, &mut edge_vertex, &mut out);
        }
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

#[allow(clippy::too_many_arguments)]
fn polygonise(
    tet: &[usize; 4],
    corners: &[[u32; 3]; 8],
    values: &[f64; 8],
    inside: &[bool; 8],
    iso: f64,
    scale: f64,
    edge_vertex: &mut FxHashMap<(u64, u64), u32>,
    out: &mut IsoSurface,
) {
    let ins: Vec<usize> = tet.iter().copied().filter(|&l| inside[l]).collect();
    let outs: Vec<usize> = tet.iter().copied().filter(|&l| !inside[l]).collect();
    if ins.is_empty() || outs.is_empty() {
        return;
    }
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
    let polygon: Vec<u32> = match (ins.len(), outs.len()) {
        (1, 3) => outs.iter().map(|&o| vertex(ins[0], o)).collect(),
        (3, 1) => ins.iter().map(|&i| vertex(i, outs[0])).collect(),
        _ => vec![
            vertex(ins[0], outs[0]),
            vertex(ins[0], outs[1]),
            vertex(ins[1], outs[1]),
            vertex(ins[1], outs[0]),
        ],
    };
    // Orient each triangle so that its normal points from the inside corners to the outside ones.
    let centre = |set: &[usize]| -> [f64; 3] {
        std::array::from_fn(|i| set.iter().map(|&l| f64::from(corners[l][i])).sum::<f64>() / set.len() as f64)
    };
    let (ci, co) = (centre(&ins), centre(&outs));
    let outward: [f64; 3] = std::array::from_fn(|i| co[i] - ci[i]);
    let mut emit = |a: u32, b: u32, c: u32| {
        let (pa, pb, pc) = (out.vertices[a as usize], out.vertices[b as usize], out.vertices[c as usize]);
        let u: [f64; 3] = std::array::from_fn(|i| pb[i] - pa[i]);
        let v: [f64; 3] = std::array::from_fn(|i| pc[i] - pa[i]);
        let normal = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        let dot: f64 = (0..3).map(|i| normal[i] * outward[i]).sum();
        out.faces.push(if dot >= 0.0 { [a, b, c] } else { [a, c, b] });
    };
    emit(polygon[0], polygon[1], polygon[2]);
    if polygon.len() == 4 {
        emit(polygon[0], polygon[2], polygon[3]);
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
