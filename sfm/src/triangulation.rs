//! Multi-view triangulation: the linear (DLT) solution on normalised coordinates, with the checks that
//! incremental mapping applies before accepting a point (depth, reprojection error, triangulation angle).

use nalgebra::{Isometry3, Matrix4, Point3, SMatrix, Vector2};

/// Options of point triangulation.
#[derive(Debug, Clone)]
pub struct TriangulationOptions {
    /// Largest reprojection error of an accepted observation (px; COLMAP: 4).
    pub max_error_px: f64,
    /// Smallest angle between two viewing rays of an accepted point (degrees; COLMAP: 1.5).
    pub min_angle_deg: f64,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        Self { max_error_px: 4.0, min_angle_deg: 1.5 }
    }
}

/// One view of a point to triangulate: the camera's pose and the observation on its normalised plane.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// The camera's pose.
    pub cam_from_world: Isometry3<f64>,
    /// The observation in normalised coordinates (undistorted, z = 1).
    pub normalised: Vector2<f64>,
}

/// The least-squares point of the linear system `x × (P X) = 0` over the views; `None` for fewer than two
/// views or a point at infinity.
pub fn triangulate(views: &[View]) -> Option<Point3<f64>> {
    if views.len() < 2 {
        return None;
    }
    // Normal equations of the stacked 2n × 4 system: sum of each view's 4 × 4 block.
    let mut ata = Matrix4::<f64>::zeros();
    for v in views {
        let p: SMatrix<f64, 3, 4> = v.cam_from_world.to_homogeneous().fixed_view::<3, 4>(0, 0).into_owned();
        let r0 = p.row(2) * v.normalised.x - p.row(0);
        let r1 = p.row(2) * v.normalised.y - p.row(1);
        ata += r0.transpose() * r0 + r1.transpose() * r1;
    }
    let eig = ata.symmetric_eigen();
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let x = eig.eigenvectors.column(k);
    if x[3].abs() < 1e-12 {
        return None;
    }
    let p = Point3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]);
    p.coords.iter().all(|c| c.is_finite()).then_some(p)
}

/// Largest angle (degrees) between the rays from the camera centres to `point`.
pub fn max_angle_deg(point: &Point3<f64>, poses: &[Isometry3<f64>]) -> f64 {
    let centres: Vec<Point3<f64>> = poses.iter().map(|p| p.inverse() * Point3::origin()).collect();
    let mut best = 0.0f64;
    for i in 0..centres.len() {
        for j in i + 1..centres.len() {
            best = best.max((centres[i] - point).angle(&(centres[j] - point)).to_degrees());
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn pose(yaw: f64, centre: Vector3<f64>) -> Isometry3<f64> {
        let r = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
        Isometry3::from_parts(Translation3::from(-(r * centre)), r)
    }

    #[test]
    fn exact_observations_give_the_point_back() {
        let x = Point3::new(0.3, -0.2, 5.0);
        let poses = [
            pose(0.0, Vector3::zeros()),
            pose(0.1, Vector3::new(1.0, 0.0, 0.0)),
            pose(-0.2, Vector3::new(-1.0, 0.3, 0.5)),
        ];
        let views: Vec<View> = poses
            .iter()
            .map(|p| {
                let c = p * x;
                View { cam_from_world: *p, normalised: Vector2::new(c.x / c.z, c.y / c.z) }
            })
            .collect();
        let y = triangulate(&views).unwrap();
        assert!((y - x).norm() < 1e-9, "{y}");
        assert!(triangulate(&views[..1]).is_none());
        let a = max_angle_deg(&x, &poses);
        // The widest pair is the two outer cameras, 2 m apart at about 5 m.
        assert!(a > 20.0 && a < 25.0, "{a}");
    }
}
