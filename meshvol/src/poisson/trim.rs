//! Density trimming: the surface Poisson closes across regions without samples (under a heap, across a hole)
//! lies far from every sample; vertices with few samples near them mark it.

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::KnnIndex;
use rayon::prelude::*;

/// The number of samples within `radius` of each vertex.
pub(crate) fn vertex_densities(mesh: &TriangleMesh, index: &KnnIndex, radius: f32) -> Vec<f32> {
    mesh.vertices
        .par_iter()
        .map(|v| index.within(&Point3::new(v.x as f32, v.y as f32, v.z as f32), radius).len() as f32)
        .collect()
}

/// Removes the faces with a vertex of density below `threshold`, and the vertices left unused; returns the
/// number of faces removed.
pub(crate) fn trim(mesh: &mut TriangleMesh, densities: &mut Vec<f32>, threshold: f32) -> usize {
    let before = mesh.faces.len();
    mesh.faces.retain(|f| f.iter().all(|&v| densities[v as usize] >= threshold));
    let new_index = crate::repair::remove_unused_vertices(mesh);
    let mut kept = vec![0.0; mesh.vertices.len()];
    for (old, &new) in new_index.iter().enumerate() {
        if new != u32::MAX {
            kept[new as usize] = densities[old];
        }
    }
    *densities = kept;
    before - mesh.faces.len()
}
