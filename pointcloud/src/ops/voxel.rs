//! Voxel-grid downsampling: one point per occupied voxel, the mean of the points in it (as Open3D's
//! `voxel_down_sample`), with colours, normals averaged and the most frequent label kept.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::error::{Error, Result};

/// Downsamples `cloud` on a grid of cubes of side `voxel_m`, aligned to the cloud's minimum corner. Points are
/// ordered by voxel (x fastest, then y, then z), so the output is deterministic.
///
/// # Errors
/// [`Error::Inconsistent`] for a non-positive voxel size or non-finite points.
pub fn voxel_downsample(cloud: &PointCloud, voxel_m: f32) -> Result<PointCloud> {
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return Err(Error::inconsistent("voxel size", format!("{voxel_m} is not a positive length")));
    }
    cloud.validate()?;
    cloud.check_finite("voxel downsampling")?;
    if cloud.is_empty() {
        return Ok(PointCloud::default());
    }
    let min = cloud.positions.iter().fold(Point3::from([f32::INFINITY; 3]), |m, p| m.inf(p));
    let max = cloud.positions.iter().fold(Point3::from([f32::NEG_INFINITY; 3]), |m, p| m.sup(p));
    let cells = (max - min) / voxel_m;
    if cells.iter().any(|&c| c >= (1u64 << 21) as f32) {
        return Err(Error::inconsistent(
            "voxel size",
            format!("{voxel_m} m gives more than 2^21 voxels along an axis"),
        ));
    }
    // Key = z, y, x voxel indices packed 21 bits each: sorting by key orders voxels z-major, then y, then x.
    let key = |p: &Point3<f32>| {
        let c = (p - min) / voxel_m;
        (c.z as u64) << 42 | (c.y as u64) << 21 | c.x as u64
    };
    let mut order: Vec<(u64, u32)> =
        cloud.positions.par_iter().enumerate().map(|(i, p)| (key(p), i as u32)).collect();
    order.par_sort_unstable();
    let mut out = PointCloud {
        colors: cloud.colors.as_ref().map(|_| Vec::new()),
        normals: cloud.normals.as_ref().map(|_| Vec::new()),
        labels: cloud.labels.as_ref().map(|_| Vec::new()),
        ..PointCloud::default()
    };
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && order[end].0 == order[start].0 {
            end += 1;
        }
        let members = &order[start..end];
        let n = members.len() as f64;
        let sum = members
            .iter()
            .fold(Vector3::<f64>::zeros(), |a, &(_, i)| a + cloud.positions[i as usize].coords.cast::<f64>());
        out.positions.push(Point3::from((sum / n).cast::<f32>()));
        if let (Some(dst), Some(src)) = (&mut out.colors, &cloud.colors) {
            let mut rgb = [0u64; 3];
            members.iter().for_each(|&(_, i)| (0..3).for_each(|k| rgb[k] += src[i as usize][k] as u64));
            dst.push(rgb.map(|v| (v as f64 / n).round() as u8));
        }
        if let (Some(dst), Some(src)) = (&mut out.normals, &cloud.normals) {
            let m: Vector3<f32> = members.iter().fold(Vector3::zeros(), |a, &(_, i)| a + src[i as usize]);
            dst.push(if m.norm() > 0.0 { m.normalize() } else { m });
        }
        if let (Some(dst), Some(src)) = (&mut out.labels, &cloud.labels) {
            // The most frequent label, the smallest on ties.
            let mut ls: Vec<u32> = members.iter().map(|&(_, i)| src[i as usize]).collect();
            ls.sort_unstable();
            let (mut best, mut best_n, mut k) = (ls[0], 0, 0);
            while k < ls.len() {
                let run = ls[k..].iter().take_while(|&&l| l == ls[k]).count();
                if run > best_n {
                    (best, best_n) = (ls[k], run);
                }
                k += run;
            }
            dst.push(best);
        }
        start = end;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_mean_point_per_voxel() -> Result<()> {
        // 4 points in voxel (0,0,0), 2 in voxel (1,0,0) for 1 m voxels from min corner (0,0,0).
        let pts = [
            [0.0, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.2, 0.1, 0.9],
            [0.9, 0.9, 0.1],
            [1.2, 0.0, 0.0],
            [1.8, 0.2, 0.4],
        ];
        let cloud = PointCloud {
            positions: pts.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            colors: Some(vec![
                [0, 0, 0],
                [100, 100, 100],
                [200, 0, 0],
                [100, 0, 0],
                [10, 10, 10],
                [20, 20, 20],
            ]),
            labels: Some(vec![1, 2, 2, 3, 7, 7]),
            ..PointCloud::default()
        };
        let out = voxel_downsample(&cloud, 1.0)?;
        assert_eq!(out.len(), 2);
        assert!((out.positions[0] - Point3::new(0.4, 0.375, 0.375)).norm() < 1e-6);
        assert!((out.positions[1] - Point3::new(1.5, 0.1, 0.2)).norm() < 1e-6);
        assert_eq!(out.colors.as_ref().expect("colours")[0], [100, 25, 25]);
        assert_eq!(out.labels, Some(vec![2, 7]));
        assert!(voxel_downsample(&cloud, 0.0).is_err());
        Ok(())
    }
}
