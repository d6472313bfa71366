//! What a grasp planner needs of one instance's cloud: centroid, surface normal at the centroid, principal
//! axes, an oriented bounding box, point count and depth range.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use crate::ops::normals::plane_normal;

/// A box along the principal axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    /// Centre (m).
    pub centre: [f32; 3],
    /// Unit axes, largest spread first (rows).
    pub axes: [[f32; 3]; 3],
    /// Half the extent along each axis (m).
    pub half_extents: [f32; 3],
}

/// Grasp-relevant figures of one instance, in the cloud's frame (the camera frame for the depth route).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceSummary {
    /// Number of points.
    pub points: usize,
    /// Mean of the points (m) — the paper's grasp centroid.
    pub centroid: [f32; 3],
    /// Unit normal of the surface around the centroid (plane through the points nearest to it), oriented toward
    /// the frame's origin (the camera).
    pub normal: [f32; 3],
    /// Principal axes, largest variance first (rows).
    pub axes: [[f32; 3]; 3],
    /// Standard deviation along each principal axis (m).
    pub spread: [f32; 3],
    /// Oriented bounding box along the principal axes.
    pub obb: OrientedBox,
    /// Smallest z (m).
    pub depth_min: f32,
    /// Largest z (m).
    pub depth_max: f32,
}

/// Summarises a dense cloud; `normal_neighbours` points nearest the centroid give the surface normal.
/// `None` for an empty cloud.
pub fn summarize(points: &[Point3<f32>], normal_neighbours: usize) -> Option<InstanceSummary> {
    let n = points.len();
    if n == 0 {
        return None;
    }
    let mean = points.iter().fold(Vector3::<f64>::zeros(), |a, p| a + p.coords.cast::<f64>()) / n as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let d = p.coords.cast::<f64>() - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n as f64);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let axes: [Vector3<f64>; 3] = order.map(|i| eig.eigenvectors.column(i).into_owned());
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        let d = p.coords.cast::<f64>() - mean;
        for k in 0..3 {
            let t = d.dot(&axes[k]);
            lo[k] = lo[k].min(t);
            hi[k] = hi[k].max(t);
        }
    }
    let box_centre = (0..3).fold(mean, |c, k| c + axes[k] * (lo[k] + hi[k]) / 2.0);
    let centroid = Point3::from(mean.cast::<f32>());
    // The points nearest the centroid, by partial selection (one query does not pay for a k-d tree).
    let k = normal_neighbours.max(3).min(n);
    let mut by_distance: Vec<(f32, u32)> =
        points.iter().enumerate().map(|(i, p)| ((p - centroid).norm_squared(), i as u32)).collect();
    if k < n {
        by_distance.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
    }
    let normal = plane_normal(by_distance[..k].iter().map(|&(_, i)| points[i as usize]))
        .map(|(nrm, _)| if nrm.dot(&(-centroid.coords)) < 0.0 { -nrm } else { nrm })
        .unwrap_or_else(|| -centroid.coords.normalize());
    let (depth_min, depth_max) =
        points.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| (a.min(p.z), b.max(p.z)));
    let row = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    Some(InstanceSummary {
        points: n,
        centroid: [centroid.x, centroid.y, centroid.z],
        normal: [normal.x, normal.y, normal.z],
        axes: [row(&axes[0]), row(&axes[1]), row(&axes[2])],
        spread: order.map(|i| eig.eigenvalues[i].max(0.0).sqrt() as f32),
        obb: OrientedBox {
            centre: row(&box_centre),
            axes: [row(&axes[0]), row(&axes[1]), row(&axes[2])],
            half_extents: [0, 1, 2].map(|k| ((hi[k] - lo[k]) / 2.0) as f32),
        },
        depth_min,
        depth_max,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_of_points_has_analytic_summary() {
        // A 0.2 x 0.1 grid tilted in the plane z = 1 + 0.5 x, 1 m in front of the camera.
        let mut pts = Vec::new();
        for i in 0..41 {
            for j in 0..21 {
                let (x, y) = (-0.1 + i as f32 * 0.005, -0.05 + j as f32 * 0.005);
                pts.push(Point3::new(x, y, 1.0 + 0.5 * x));
            }
        }
        let s = summarize(&pts, 30).expect("summary");
        assert_eq!(s.points, 41 * 21);
        assert!((Vector3::from(s.centroid) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-5);
        let expect = Vector3::new(0.5f32, 0.0, -1.0).normalize(); // toward the camera
        assert!(Vector3::from(s.normal).dot(&expect) > 1.0 - 1e-5, "{:?}", s.normal);
        // Longest axis along the tilted x direction; half extents 0.1·√1.25 and 0.05.
        assert!(Vector3::from(s.axes[0]).dot(&Vector3::new(1.0, 0.0, 0.5).normalize()).abs() > 1.0 - 1e-5);
        assert!((s.obb.half_extents[0] - 0.1 * 1.25f32.sqrt()).abs() < 1e-5);
        assert!((s.obb.half_extents[1] - 0.05).abs() < 1e-5 && s.obb.half_extents[2] < 1e-5);
        assert!((s.depth_min - 0.95).abs() < 1e-6 && (s.depth_max - 1.05).abs() < 1e-6);
        assert!(summarize(&[], 30).is_none());
    }
}
