//! Registration of a new image against the points already triangulated: P3P (Ke's AP3P) inside OpenCV's
//! RANSAC, EPnP on its inliers; the pose is then refined by our bundle adjuster with the points held.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;

use crate::camera::Camera;
use crate::error::{Error, Result};

/// Options of absolute-pose estimation.
#[derive(Debug, Clone)]
pub struct RegistrationOptions {
    /// RANSAC inlier threshold (px; COLMAP: 12, tightened here for sharp photos).
    pub max_error_px: f64,
    /// Fewest inliers of an accepted pose (COLMAP: 30; few-view captures need fewer).
    pub min_inliers: usize,
    /// RANSAC iterations.
    pub iterations: u32,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        Self { max_error_px: 6.0, min_inliers: 20, iterations: 2000 }
    }
}

/// A registered pose and which correspondences it explains.
#[derive(Debug, Clone)]
pub struct AbsolutePose {
    /// The camera's pose.
    pub cam_from_world: Isometry3<f64>,
    /// Per correspondence: inlier.
    pub inliers: Vec<bool>,
}

/// Estimates the pose of a camera from 2-D–3-D correspondences; `None` with too few inliers.
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails on valid input.
pub fn estimate_pose(
    camera: &Camera,
    points_in_world: &[Point3<f64>],
    pixels: &[Point2<f64>],
    options: &RegistrationOptions,
) -> Result<Option<AbsolutePose>> {
    let n = points_in_world.len();
    if n < options.min_inliers.max(6) || pixels.len() != n {
        return Ok(None);
    }
    let object: Vector<Point3d> = points_in_world.iter().map(|p| Point3d::new(p.x, p.y, p.z)).collect();
    let image: Vector<Point2d> = pixels.iter().map(|p| Point2d::new(p.x, p.y)).collect();
    let k = camera.k_matrix();
    let k = Mat::from_slice_2d(&[
        [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
        [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
        [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
    ])
    .map_err(Error::opencv("camera matrix"))?;
    let dist =
        Mat::from_slice_2d(&[[camera.k1, camera.k2, 0.0, 0.0]]).map_err(Error::opencv("distortion"))?;
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let mut inliers = Vector::<i32>::new();
    let found = opencv::calib3d::solve_pnp_ransac(
        &object,
        &image,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        options.iterations as i32,
        options.max_error_px as f32,
        0.9999,
        &mut inliers,
        opencv::calib3d::SOLVEPNP_AP3P,
    )
    .map_err(Error::opencv("solvePnPRansac"))?;
    if !found || inliers.len() < options.min_inliers {
        return Ok(None);
    }
    let r: &[f64] = rvec.data_typed().map_err(Error::opencv("rvec"))?;
    let t: &[f64] = tvec.data_typed().map_err(Error::opencv("tvec"))?;
    if r.len() != 3 || t.len() != 3 || r.iter().chain(t).any(|v| !v.is_finite()) {
        return Ok(None);
    }
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2]));
    let cam_from_world = Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation);
    let mut mask = vec![false; n];
    for i in inliers.iter() {
        if let Some(m) = mask.get_mut(i as usize) {
            *m = true;
        }
    }
    Ok(Some(AbsolutePose { cam_from_world, inliers: mask }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    #[test]
    fn pose_is_recovered_despite_outliers() {
        let camera = Camera::centred(1000, 800, 900.0);
        let truth = Isometry3::from_parts(
            Translation3::new(0.2, -0.1, 4.0),
            UnitQuaternion::from_euler_angles(0.1, -0.3, 0.05),
        );
        let mut rng = StdRng::seed_from_u64(11);
        let mut world = Vec::new();
        let mut pixels = Vec::new();
        while world.len() < 200 {
            let p = Point3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.0..1.0),
            );
            let Some(px) = camera.project(&(truth * p)) else { continue };
            world.push(p);
            // A quarter are outliers.
            pixels.push(if world.len() % 4 == 0 {
                Point2::new(rng.random_range(0.0..1000.0), rng.random_range(0.0..800.0))
            } else {
                px
            });
        }
        let pose = estimate_pose(&camera, &world, &pixels, &RegistrationOptions::default()).unwrap().unwrap();
        let dr = (pose.cam_from_world.rotation.inverse() * truth.rotation).angle().to_degrees();
        let dt = (pose.cam_from_world.translation.vector - truth.translation.vector).norm();
        assert!(dr < 1e-3 && dt < 1e-4, "rotation {dr}°, translation {dt}");
        let found = pose.inliers.iter().filter(|&&b| b).count();
        assert!((145..=152).contains(&found), "{found} inliers of 150 true");
    }
}
