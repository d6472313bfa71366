//! Chamfer and Hausdorff distances between surfaces, given as meshes (sampled uniformly by area, seeded) or as
//! point clouds: nearest neighbours both ways on kiddo's k-d tree.

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::KnnIndex;
use rand::{Rng, SeedableRng, rngs::StdRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::Result;

/// Distances between two point sets A and B (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SurfaceDistances {
    /// Mean distance from A's points to their nearest point of B.
    pub mean_a_to_b: f64,
    /// Mean distance from B's points to their nearest point of A.
    pub mean_b_to_a: f64,
    /// Symmetric Chamfer distance: the mean of the two means.
    pub chamfer: f64,
    /// Hausdorff distance: the largest nearest-point distance either way.
    pub hausdorff: f64,
}

/// `count` points drawn uniformly by area on the mesh's faces, from `seed`.
pub fn sample_surface(mesh: &TriangleMesh, count: usize, seed: u64) -> Vec<Point3<f32>> {
    let mut cumulative = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0;
    for k in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(k);
        total += (b - a).cross(&(c - a)).norm();
        cumulative.push(total);
    }
    if total <= 0.0 {
        return Vec::new();
    }
    let mut rng = StdRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let x = rng.random::<f64>() * total;
            let k = cumulative.partition_point(|&c| c < x).min(mesh.faces.len() - 1);
            let [a, b, c] = mesh.triangle(k);
            let (mut s, mut t) = (rng.random::<f64>(), rng.random::<f64>());
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            (a + (b - a) * s + (c - a) * t).cast::<f32>()
        })
        .collect()
}

fn one_way(from: &[Point3<f32>], to: &KnnIndex) -> (f64, f64) {
    let d: Vec<f64> = from
        .par_iter()
        .map(|p| to.nearest(p, 1).first().map_or(f64::INFINITY, |n| (n.dist2 as f64).sqrt()))
        .collect();
    let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
    (mean, d.iter().copied().fold(0.0, f64::max))
}

/// Chamfer and Hausdorff distances between two point sets.
///
/// # Errors
/// [`crate::Error::PointCloud`] for an empty set or non-finite points.
pub fn distances(a: &[Point3<f32>], b: &[Point3<f32>]) -> Result<SurfaceDistances> {
    if a.is_empty() || b.is_empty() {
        return Err(heapscan_pointcloud::Error::inconsistent("distance", "an empty point set").into());
    }
    let (ia, ib) = (KnnIndex::new(a)?, KnnIndex::new(b)?);
    let (mean_a_to_b, max_ab) = one_way(a, &ib);
    let (mean_b_to_a, max_ba) = one_way(b, &ia);
    Ok(SurfaceDistances {
        mean_a_to_b,
        mean_b_to_a,
        chamfer: (mean_a_to_b + mean_b_to_a) / 2.0,
        hausdorff: max_ab.max(max_ba),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_between_a_cube_and_a_shifted_copy() -> Result<()> {
        let a = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0));
        let pa = sample_surface(&a, 20_000, 1);
        assert_eq!(pa.len(), 20_000);
        assert!(
            pa.iter().all(|p| p.coords.iter().any(|&c| c.abs() < 1e-6 || (c - 1.0).abs() < 1e-6)),
            "on the faces"
        );
        let same = distances(&pa, &sample_surface(&a, 20_000, 2))?;
        assert!(same.chamfer < 0.01, "two samplings of one surface are close: {}", same.chamfer);
        // Shifted by 0.1 along x: the Hausdorff distance is at least the shift of the x faces.
        let mut b = a.clone();
        b.vertices.iter_mut().for_each(|v| v.x += 0.1);
        let d = distances(&pa, &sample_surface(&b, 20_000, 3))?;
        assert!(d.hausdorff > 0.09 && d.hausdorff < 0.12, "{d:?}");
        assert!(distances(&pa, &[]).is_err());
        Ok(())
    }
}
