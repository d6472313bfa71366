//! Self-intersection test on a bounding-volume hierarchy (no O(F²) pass): candidate pairs are the triangles whose
//! boxes overlap; a pair intersects when an edge of one crosses the other triangle strictly inside the edge.
//! Pairs sharing an edge are skipped (neighbours meet along it by construction); pairs sharing one vertex only
//! count crossings away from that vertex. Coplanar overlaps are not detected.

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::bvh::{TriangleBvh, intersect_triangle};
use heapscan_pointcloud::nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

/// Fraction of an edge at each end that does not count as a crossing (shared vertices touch there).
const EDGE_END_EPS: f64 = 1e-9;
/// Pairs listed in the report.
const EXAMPLES: usize = 10;

/// What [`self_intersections`] finds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SelfIntersections {
    /// Intersecting face pairs.
    pub pairs: usize,
    /// Up to ten of them, as face indices.
    pub examples: Vec<[u32; 2]>,
}

fn crosses(a: &[Point3<f64>; 3], b: &[Point3<f64>; 3]) -> bool {
    (0..3).any(|k| {
        let (p, q) = (a[k], a[(k + 1) % 3]);
        intersect_triangle(&p, &(q - p), b, EDGE_END_EPS, 1.0 - EDGE_END_EPS).is_some()
    })
}

/// Finds the intersecting pairs of faces of `mesh`.
pub fn self_intersections(mesh: &TriangleMesh) -> SelfIntersections {
    let tris: Vec<[Point3<f64>; 3]> = (0..mesh.faces.len()).map(|k| mesh.triangle(k)).collect();
    let bvh = TriangleBvh::build(&tris);
    let tris = &tris;
    let mut found: Vec<[u32; 2]> = (0..tris.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let t = &tris[i];
            let lo = t[0].inf(&t[1]).inf(&t[2]);
            let hi = t[0].sup(&t[1]).sup(&t[2]);
            let mut candidates = Vec::new();
            bvh.overlapping(&lo, &hi, &mut candidates);
            let fi = mesh.faces[i];
            candidates
                .into_iter()
                .filter(move |&j| {
                    let j = j as usize;
                    if j <= i {
                        return false;
                    }
                    let fj = mesh.faces[j];
                    let shared = fi.iter().filter(|v| fj.contains(v)).count();
                    shared < 2 && (crosses(&tris[i], &tris[j]) || crosses(&tris[j], &tris[i]))
                })
                .map(move |j| [i as u32, j])
        })
        .collect();
    found.sort_unstable();
    SelfIntersections { pairs: found.len(), examples: found.into_iter().take(EXAMPLES).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use heapscan_pointcloud::nalgebra::Vector3;

    #[test]
    fn closed_meshes_are_clean_and_interpenetrating_ones_are_not() {
        let cube = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        assert_eq!(self_intersections(&cube).pairs, 0);
        let mut two = cube.clone();
        two.append(&TriangleMesh::cuboid(Point3::new(0.5, 0.5, 0.5), Point3::new(1.5, 1.5, 1.5)));
        let r = self_intersections(&two);
        assert!(r.pairs > 0, "overlapping cubes intersect");
        assert!(
            r.examples.iter().all(|[a, b]| *a < 12 && *b >= 12),
            "only across the two cubes: {:?}",
            r.examples
        );
        // Two cubes touching at a face plane only along edges do not cross: shifted by exactly 1 along x.
        let mut apart = cube.clone();
        let mut other = cube.clone();
        other.vertices.iter_mut().for_each(|v| *v += Vector3::new(1.5, 0.0, 0.0));
        apart.append(&other);
        assert_eq!(self_intersections(&apart).pairs, 0);
    }
}
