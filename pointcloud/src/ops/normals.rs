//! Surface normals by principal component analysis over each point's k nearest neighbours, oriented toward a
//! viewpoint or consistently by propagation along a minimum spanning tree of the neighbour graph (Hoppe et al.
//! 1992: the edge weight 1 − |nᵢ·nⱼ| makes the flips follow the flattest path).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::ops::knn::KnnIndex;

/// How normals are given a consistent sign.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NormalOrientation {
    /// Each normal points toward this point (e.g. the camera centre).
    TowardViewpoint(Point3<f32>),
    /// Propagated along a minimum spanning tree over the k-NN graph from the highest point (largest z), whose
    /// normal is made to point to +z.
    SpanningTree,
}

/// Options of [`estimate_normals`].
#[derive(Debug, Clone, Copy)]
pub struct NormalOptions {
    /// Neighbours used per point (Open3D's `KDTreeSearchParamKNN` default is 30).
    pub k: usize,
    /// How the sign is chosen.
    pub orientation: NormalOrientation,
}

impl Default for NormalOptions {
    fn default() -> Self {
        Self { k: 30, orientation: NormalOrientation::TowardViewpoint(Point3::origin()) }
    }
}

impl NormalOptions {
    /// Rejects a neighbourhood smaller than 3.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if self.k < 3 {
            return Err(Error::inconsistent(
                "normals",
                format!("k = {} < 3 neighbours cannot span a plane", self.k),
            ));
        }
        Ok(())
    }
}

/// The unit normal of the best-fit plane through `points` (smallest principal axis), and the eigenvalues of the
/// covariance ascending; `None` for fewer than 3 points.
pub fn plane_normal(points: impl Iterator<Item = Point3<f32>> + Clone) -> Option<(Vector3<f32>, [f64; 3])> {
    plane_fit(points.map(|p| p.cast::<f64>())).map(|(n, _, eig)| (n.cast::<f32>().normalize(), eig))
}

/// Least-squares plane through `points` in f64: unit normal, centroid, and covariance eigenvalues ascending;
/// `None` for fewer than 3 points.
pub fn plane_fit(
    points: impl Iterator<Item = Point3<f64>> + Clone,
) -> Option<(Vector3<f64>, Point3<f64>, [f64; 3])> {
    let (mut n, mut sum) = (0usize, Vector3::<f64>::zeros());
    for p in points.clone() {
        sum += p.coords;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    let mean = sum / n as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n as f64);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let v = eig.eigenvectors.column(order[0]).into_owned();
    Some((v.normalize(), Point3::from(mean), order.map(|i| eig.eigenvalues[i])))
}

/// Estimates a unit normal per point.
///
/// # Errors
/// [`Error::Inconsistent`] for bad options or non-finite points.
pub fn estimate_normals(points: &[Point3<f32>], options: &NormalOptions) -> Result<Vec<Vector3<f32>>> {
    options.validate()?;
    let index = KnnIndex::new(points)?;
    let k = options.k;
    let neighbours: Vec<Vec<u32>> =
        points.par_iter().map(|p| index.nearest(p, k).into_iter().map(|n| n.index).collect()).collect();
    let mut normals: Vec<Vector3<f32>> = neighbours
        .par_iter()
        .map(|nb| plane_normal(nb.iter().map(|&i| points[i as usize])).map_or(Vector3::z(), |(n, _)| n))
        .collect();
    match options.orientation {
        NormalOrientation::TowardViewpoint(v) => {
            normals.iter_mut().zip(points).for_each(|(n, p)| {
                if n.dot(&(v - p)) < 0.0 {
                    *n = -*n;
                }
            });
        }
        NormalOrientation::SpanningTree => orient_by_spanning_tree(points, &neighbours, &mut normals),
    }
    Ok(normals)
}

/// Prim's algorithm over the symmetric k-NN graph, flipping each newly reached normal to agree with its parent.
/// Each connected component is seeded at its highest point, oriented to +z.
fn orient_by_spanning_tree(points: &[Point3<f32>], neighbours: &[Vec<u32>], normals: &mut [Vector3<f32>]) {
    let n = points.len();
    let mut adjacency: Vec<Vec<u32>> = neighbours.to_vec();
    for (i, nb) in neighbours.iter().enumerate() {
        for &j in nb {
            if j as usize != i {
                adjacency[j as usize].push(i as u32);
            }
        }
    }
    let mut visited = vec![false; n];
    let mut by_height: Vec<usize> = (0..n).collect();
    by_height.sort_by(|&a, &b| points[b].z.total_cmp(&points[a].z));
    let weight = |a: &Vector3<f32>, b: &Vector3<f32>| ((1.0 - a.dot(b).abs()).max(0.0) * 1e6) as u64;
    for &seed in &by_height {
        if visited[seed] {
            continue;
        }
        if normals[seed].z < 0.0 {
            normals[seed] = -normals[seed];
        }
        visited[seed] = true;
        let mut heap = BinaryHeap::new();
        for &j in &adjacency[seed] {
            heap.push(Reverse((weight(&normals[seed], &normals[j as usize]), j, seed as u32)));
        }
        while let Some(Reverse((_, j, parent))) = heap.pop() {
            let j = j as usize;
            if visited[j] {
                continue;
            }
            visited[j] = true;
            if normals[j].dot(&normals[parent as usize]) < 0.0 {
                normals[j] = -normals[j];
            }
            for &m in &adjacency[j] {
                if !visited[m as usize] {
                    heap.push(Reverse((weight(&normals[j], &normals[m as usize]), m, j as u32)));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(n: usize) -> Vec<Point3<f32>> {
        // Fibonacci sphere of radius 2 centred at (1, 0, 5).
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let r = (1.0 - z * z).sqrt();
                let a = i as f32 * 2.399_963;
                Point3::new(1.0 + 2.0 * r * a.cos(), 2.0 * r * a.sin(), 5.0 + 2.0 * z)
            })
            .collect()
    }

    #[test]
    fn sphere_normals_are_radial_both_ways() -> Result<()> {
        let pts = sphere(3000);
        let centre = Point3::new(1.0, 0.0, 5.0);
        // Toward a viewpoint at the centre: every normal points inward.
        let inward = estimate_normals(
            &pts,
            &NormalOptions { k: 12, orientation: NormalOrientation::TowardViewpoint(centre) },
        )?;
        for (p, n) in pts.iter().zip(&inward) {
            let radial = (p - centre).normalize();
            assert!(n.dot(&radial) < -0.995, "{p}: {n}");
        }
        // Spanning tree: seeded outward at the top, consistently outward everywhere.
        let tree =
            estimate_normals(&pts, &NormalOptions { k: 12, orientation: NormalOrientation::SpanningTree })?;
        for (p, n) in pts.iter().zip(&tree) {
            assert!(n.dot(&(p - centre).normalize()) > 0.995);
        }
        assert!(estimate_normals(&pts, &NormalOptions { k: 2, ..Default::default() }).is_err());
        Ok(())
    }

    #[test]
    fn plane_fit_is_exact_on_a_plane() {
        let pts: Vec<Point3<f32>> =
            (0..50).map(|i| Point3::new((i % 7) as f32, (i / 7) as f32, 0.5 * (i % 7) as f32)).collect();
        let (n, eig) = plane_normal(pts.iter().copied()).expect("plane");
        let expect = Vector3::new(-0.5f32, 0.0, 1.0).normalize();
        assert!(n.dot(&expect).abs() > 1.0 - 1e-6);
        assert!(eig[0].abs() < 1e-9);
    }
}
