//! Poisson-disk subsampling of a cloud by weighted sample elimination (Yuksel 2015, "Sample Elimination for
//! Generating Poisson Disk Sample Sets"): every point is weighted by its crowding, w = Σ (1 − d/2r)^α over
//! neighbours closer than 2r, and the most crowded point is removed, its neighbours' weights lowered, until the
//! target count remains. The result keeps exactly the requested number of points, evenly spread. The garbage
//! paper subsamples its SfM cloud 1:6 this way.

use std::collections::BinaryHeap;

use nalgebra::Point3;

use crate::cloud::PointCloud;
use crate::error::{Error, Result};
use crate::ops::knn::KnnIndex;

/// Exponent α of Yuksel's weight function (his recommended 8).
const WEIGHT_ALPHA: i32 = 8;
/// Neighbours used to estimate the area each point covers.
const AREA_NEIGHBOURS: usize = 8;

/// Options of [`poisson_disk_subsample`].
#[derive(Debug, Clone, Copy)]
pub struct PoissonDiskOptions {
    /// Points to keep.
    pub target: usize,
}

impl PoissonDiskOptions {
    /// Keep one point in `ratio` (the paper's 1:6 is `ratio = 6`), at least one.
    pub fn ratio(len: usize, ratio: usize) -> Self {
        Self { target: (len / ratio.max(1)).max(1) }
    }
}

/// Indices (ascending) of the points that a Poisson-disk subsample of `target` points keeps.
///
/// # Errors
/// [`Error::Inconsistent`] for non-finite points or a target of 0.
pub fn poisson_disk_indices(points: &[Point3<f32>], options: &PoissonDiskOptions) -> Result<Vec<usize>> {
    if options.target == 0 {
        return Err(Error::inconsistent("poisson disk", "target of 0 points"));
    }
    let n = points.len();
    if options.target >= n {
        return Ok((0..n).collect());
    }
    let index = KnnIndex::new(points)?;
    // Surface area from local density: each point covers π r_k² / k, r_k the distance to its k-th neighbour.
    let area: f64 = points
        .iter()
        .map(|p| {
            let nb = index.nearest(p, AREA_NEIGHBOURS + 1);
            let r2 = nb.last().map_or(0.0, |x| x.dist2) as f64;
            std::f64::consts::PI * r2 / AREA_NEIGHBOURS as f64
        })
        .sum();
    // Yuksel's r_max for samples on a 2-D surface.
    let r_max = (area / (2.0 * 3f64.sqrt() * options.target as f64)).sqrt() as f32;
    let reach = 2.0 * r_max;
    let weight_of = |d2: f32| {
        let d = d2.sqrt();
        if d >= reach || d2 == 0.0 && reach == 0.0 { 0.0 } else { (1.0 - d / reach).powi(WEIGHT_ALPHA) }
    };
    let neighbours: Vec<Vec<(u32, f32)>> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            index
                .within(p, reach)
                .into_iter()
                .filter(|nb| nb.index as usize != i)
                .map(|nb| (nb.index, weight_of(nb.dist2)))
                .collect()
        })
        .collect();
    let mut weight: Vec<f32> = neighbours.iter().map(|nb| nb.iter().map(|(_, w)| w).sum()).collect();
    let mut removed = vec![false; n];
    // Max-heap of (weight bits, index); stale entries are skipped when their weight no longer matches.
    let mut heap: BinaryHeap<(u32, std::cmp::Reverse<u32>)> =
        (0..n).map(|i| (weight[i].to_bits(), std::cmp::Reverse(i as u32))).collect();
    let mut remaining = n;
    while remaining > options.target {
        let Some((w, std::cmp::Reverse(i))) = heap.pop() else { break };
        let i = i as usize;
        if removed[i] || w != weight[i].to_bits() {
            continue;
        }
        removed[i] = true;
        remaining -= 1;
        for &(j, wij) in &neighbours[i] {
            let j = j as usize;
            if !removed[j] && wij > 0.0 {
                weight[j] = (weight[j] - wij).max(0.0);
                heap.push((weight[j].to_bits(), std::cmp::Reverse(j as u32)));
            }
        }
    }
    Ok((0..n).filter(|&i| !removed[i]).collect())
}

/// A Poisson-disk subsample of `cloud` (attributes kept, organisation dropped).
///
/// # Errors
/// As [`poisson_disk_indices`].
pub fn poisson_disk_subsample(cloud: &PointCloud, options: &PoissonDiskOptions) -> Result<PointCloud> {
    cloud.validate()?;
    let keep = poisson_disk_indices(&cloud.positions, options)?;
    Ok(cloud.select(&keep))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    #[test]
    fn keeps_the_target_count_and_spreads_points_evenly() -> Result<()> {
        let mut rng = StdRng::seed_from_u64(5);
        let pts: Vec<Point3<f32>> = (0..6000)
            .map(|_| Point3::new(rng.random_range(0.0..1.0), rng.random_range(0.0..1.0), 0.0))
            .collect();
        let keep = poisson_disk_indices(&pts, &PoissonDiskOptions::ratio(pts.len(), 6))?;
        assert_eq!(keep.len(), 1000);
        // The closest pair among the kept points is far larger than among random picks of the same count.
        let kept: Vec<Point3<f32>> = keep.iter().map(|&i| pts[i]).collect();
        let min_gap = |p: &[Point3<f32>]| {
            let idx = KnnIndex::new(p).expect("index");
            p.iter().map(|q| idx.nearest(q, 2)[1].dist2.sqrt()).fold(f32::INFINITY, f32::min)
        };
        let random: Vec<Point3<f32>> = pts[..1000].to_vec();
        let (a, b) = (min_gap(&kept), min_gap(&random));
        // For 1000 points on the unit square, Poisson-disk spacing is about 0.75·sqrt(1/(2√3·1000)) or more.
        assert!(a > 0.01 && a > 5.0 * b, "kept min gap {a}, random {b}");
        Ok(())
    }
}
