//! Voxel-grid downsampling: one point per occupied voxel, the mean of the points in it (as Open3D's
//! `voxel_down_sample`), with colours, normals averaged and the most frequent label kept.

use std::cmp::Reverse;
use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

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
    let key = |p: &Point3<f32>| {
        let c = (p - min) / voxel_m;
        [c.x.floor() as i64, c.y.floor() as i64, c.z.floor() as i64]
    };
    #[derive(Default)]
    struct Acc {
        sum: Vector3<f64>,
        rgb: [u64; 3],
        normal: Vector3<f64>,
        labels: HashMap<u32, u32>,
        n: u32,
    }
    let mut cells: HashMap<[i64; 3], Acc> = HashMap::new();
    for (i, p) in cloud.positions.iter().enumerate() {
        let a = cells.entry(key(p)).or_default();
        a.sum += p.coords.cast::<f64>();
        if let Some(c) = &cloud.colors {
            (0..3).for_each(|k| a.rgb[k] += c[i][k] as u64);
        }
        if let Some(n) = &cloud.normals {
            a.normal += n[i].cast::<f64>();
        }
        if let Some(l) = &cloud.labels {
            *a.labels.entry(l[i]).or_default() += 1;
        }
        a.n += 1;
    }
    let mut keys: Vec<[i64; 3]> = cells.keys().copied().collect();
    keys.sort_by_key(|k| (k[2], k[1], k[0]));
    let mut out = PointCloud {
        colors: cloud.colors.as_ref().map(|_| Vec::with_capacity(keys.len())),
        normals: cloud.normals.as_ref().map(|_| Vec::with_capacity(keys.len())),
        labels: cloud.labels.as_ref().map(|_| Vec::with_capacity(keys.len())),
        ..PointCloud::default()
    };
    for k in keys {
        let a = &cells[&k];
        let n = a.n as f64;
        out.positions.push(Point3::from((a.sum / n).cast::<f32>()));
        if let Some(c) = &mut out.colors {
            c.push(a.rgb.map(|v| (v as f64 / n).round() as u8));
        }
        if let Some(v) = &mut out.normals {
            let m = a.normal.cast::<f32>();
            v.push(if m.norm() > 0.0 { m.normalize() } else { m });
        }
        if let Some(l) = &mut out.labels {
            let best = a
                .labels
                .iter()
                .max_by_key(|(label, count)| (**count, Reverse(**label)))
                .map_or(0, |(l, _)| *l);
            l.push(best);
        }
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
