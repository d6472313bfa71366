//! A 100k-point cloud with colours and normals, the size of real work.
#![allow(dead_code)]

use heapscan_pointcloud::PointCloud;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

/// Points in the benchmark cloud.
pub const POINTS: usize = 100_000;

/// A deterministic cloud on a wavy sheet.
pub fn cloud() -> PointCloud {
    let positions = (0..POINTS)
        .map(|i| {
            let (x, y) = ((i % 400) as f32 * 0.0025, (i / 400) as f32 * 0.0025);
            Point3::new(x, y, 0.8 + 0.02 * (x * 30.0).sin() * (y * 20.0).cos())
        })
        .collect();
    PointCloud {
        positions,
        colors: Some((0..POINTS).map(|i| [(i % 251) as u8, (i % 241) as u8, (i % 239) as u8]).collect()),
        normals: Some((0..POINTS).map(|_| Vector3::new(0.0, 0.0, -1.0)).collect()),
        labels: None,
        organized: None,
    }
}
