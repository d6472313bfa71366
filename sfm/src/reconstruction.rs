//! The reconstruction being built: cameras, images with their keypoints and poses, 3-D points with tracks;
//! and its COLMAP text model.

use std::collections::BTreeMap;

use heapscan_pointcloud::colmap::{ColmapImage, ColmapModel, ColmapPoint3D};
use nalgebra::{Isometry3, Point2, Point3, Vector3};

use crate::camera::Camera;

/// One observation of a 3-D point: keypoint `keypoint` of image `image`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Observation {
    /// Image index.
    pub image: usize,
    /// Keypoint index in that image.
    pub keypoint: usize,
}

/// A triangulated point.
#[derive(Debug, Clone)]
pub struct Point3D {
    /// Position in the world frame.
    pub point_in_world: Point3<f64>,
    /// Colour, averaged over the observations.
    pub rgb: [u8; 3],
    /// Mean reprojection error (px), updated by [`Reconstruction::update_errors`].
    pub error: f64,
    /// Where it is seen.
    pub track: Vec<Observation>,
}

/// An image of the reconstruction.
#[derive(Debug, Clone)]
pub struct Image {
    /// File name.
    pub name: String,
    /// Index of its camera in [`Reconstruction::cameras`].
    pub camera: usize,
    /// Keypoints (px).
    pub keypoints: Vec<Point2<f64>>,
    /// Pose once registered.
    pub cam_from_world: Option<Isometry3<f64>>,
    /// The 3-D point each keypoint observes.
    pub point_of: Vec<Option<u64>>,
    /// GPS position in the local East-North-Up frame, when EXIF has one.
    pub gps_enu: Option<Vector3<f64>>,
}

impl Image {
    /// Whether the image has a pose.
    pub fn is_registered(&self) -> bool {
        self.cam_from_world.is_some()
    }

    /// The camera centre in the world frame, once registered.
    pub fn centre(&self) -> Option<Point3<f64>> {
        self.cam_from_world.map(|p| p.inverse() * Point3::origin())
    }

    /// Number of keypoints observing a 3-D point.
    pub fn observed_points(&self) -> usize {
        self.point_of.iter().filter(|p| p.is_some()).count()
    }
}

/// Cameras, images and points.
#[derive(Debug, Clone, Default)]
pub struct Reconstruction {
    /// Intrinsics, shared by images of the same phone and size.
    pub cameras: Vec<Camera>,
    /// Images, in capture order.
    pub images: Vec<Image>,
    /// Points by id.
    pub points: BTreeMap<u64, Point3D>,
    next_point_id: u64,
}

impl Reconstruction {
    /// A reconstruction of `images` (unregistered or with poses) and no points yet.
    pub fn new(cameras: Vec<Camera>, images: Vec<Image>) -> Self {
        Self { cameras, images, points: BTreeMap::new(), next_point_id: 0 }
    }

    /// Indices of the registered images.
    pub fn registered(&self) -> Vec<usize> {
        (0..self.images.len()).filter(|&i| self.images[i].is_registered()).collect()
    }

    /// Adds a point observed by `track`, linking the keypoints to it; returns its id.
    pub fn add_point(&mut self, point_in_world: Point3<f64>, rgb: [u8; 3], track: Vec<Observation>) -> u64 {
        let id = self.next_point_id;
        self.next_point_id += 1;
        for o in &track {
            self.images[o.image].point_of[o.keypoint] = Some(id);
        }
        self.points.insert(id, Point3D { point_in_world, rgb, error: 0.0, track });
        id
    }

    /// Adds an observation to an existing point.
    pub fn add_observation(&mut self, id: u64, o: Observation) {
        if let Some(p) = self.points.get_mut(&id) {
            p.track.push(o);
            self.images[o.image].point_of[o.keypoint] = Some(id);
        }
    }

    /// Removes a point and unlinks its keypoints.
    pub fn delete_point(&mut self, id: u64) {
        if let Some(p) = self.points.remove(&id) {
            for o in p.track {
                self.images[o.image].point_of[o.keypoint] = None;
            }
        }
    }

    /// Removes one observation; the point goes when fewer than two remain.
    pub fn delete_observation(&mut self, id: u64, o: Observation) {
        let Some(p) = self.points.get_mut(&id) else { return };
        p.track.retain(|x| *x != o);
        self.images[o.image].point_of[o.keypoint] = None;
        if p.track.len() < 2 {
            self.delete_point(id);
        }
    }

    /// Reprojection error (px) of one observation, `None` when the image is unregistered or the point behind.
    pub fn observation_error(&self, point: &Point3<f64>, o: Observation) -> Option<f64> {
        let image = &self.images[o.image];
        let pose = image.cam_from_world?;
        let px = self.cameras[image.camera].project(&(pose * point))?;
        Some((px - image.keypoints[o.keypoint]).norm())
    }

    /// Recomputes every point's mean reprojection error; returns the mean over all observations (px).
    pub fn update_errors(&mut self) -> f64 {
        let (mut sum, mut count) = (0.0, 0usize);
        let errors: Vec<(u64, f64)> = self
            .points
            .iter()
            .map(|(&id, p)| {
                let e: Vec<f64> =
                    p.track.iter().filter_map(|&o| self.observation_error(&p.point_in_world, o)).collect();
                sum += e.iter().sum::<f64>();
                count += e.len();
                (id, if e.is_empty() { f64::INFINITY } else { e.iter().sum::<f64>() / e.len() as f64 })
            })
            .collect();
        for (id, e) in errors {
            if let Some(p) = self.points.get_mut(&id) {
                p.error = e;
            }
        }
        if count == 0 { 0.0 } else { sum / count as f64 }
    }

    /// Largest angle (degrees) between the rays to a point from the centres of the registered images seeing it.
    pub fn triangulation_angle_deg(&self, point: &Point3D) -> f64 {
        let poses: Vec<Isometry3<f64>> =
            point.track.iter().filter_map(|o| self.images[o.image].cam_from_world).collect();
        crate::triangulation::max_angle_deg(&point.point_in_world, &poses)
    }

    /// Removes observations with a reprojection error above `max_error_px` or behind the camera, and points
    /// whose triangulation angle is below `min_angle_deg`; returns how many observations went.
    pub fn filter(&mut self, max_error_px: f64, min_angle_deg: f64) -> usize {
        let mut bad = Vec::new();
        let mut thin = Vec::new();
        for (&id, p) in &self.points {
            for &o in &p.track {
                if self.observation_error(&p.point_in_world, o).is_none_or(|e| e > max_error_px) {
                    bad.push((id, o));
                }
            }
            if self.triangulation_angle_deg(p) < min_angle_deg {
                thin.push(id);
            }
        }
        let mut removed = bad.len();
        for (id, o) in bad {
            self.delete_observation(id, o);
        }
        for id in thin {
            if let Some(p) = self.points.get(&id) {
                removed += p.track.len();
                self.delete_point(id);
            }
        }
        removed
    }

    /// The median reprojection error of all observations (px); `None` without any.
    pub fn median_observation_error(&self) -> Option<f64> {
        let mut errors: Vec<f64> = self
            .points
            .values()
            .flat_map(|p| p.track.iter().filter_map(|&o| self.observation_error(&p.point_in_world, o)))
            .collect();
        if errors.is_empty() {
            return None;
        }
        let mid = errors.len() / 2;
        Some(*errors.select_nth_unstable_by(mid, f64::total_cmp).1)
    }

    /// Mean number of observations per point.
    pub fn mean_track_length(&self) -> f64 {
        if self.points.is_empty() {
            return 0.0;
        }
        self.points.values().map(|p| p.track.len()).sum::<usize>() as f64 / self.points.len() as f64
    }

    /// The point nearest (least squares) to the optical axes of the registered images: where the photos look,
    /// the heap's middle for photos taken around it; `None` with fewer than two registered images or parallel
    /// axes.
    pub fn viewing_centre(&self) -> Option<Point3<f64>> {
        let mut a = nalgebra::Matrix3::<f64>::zeros();
        let mut b = Vector3::<f64>::zeros();
        let mut n = 0;
        for pose in self.images.iter().filter_map(|im| im.cam_from_world) {
            let c = pose.inverse() * Point3::origin();
            let d = pose.rotation.inverse() * Vector3::z();
            let m = nalgebra::Matrix3::identity() - d * d.transpose();
            a += m;
            b += m * c.coords;
            n += 1;
        }
        if n < 2 {
            return None;
        }
        let x = a.try_inverse()? * b;
        (a.determinant().abs() > 1e-9 * n as f64).then_some(Point3::from(x))
    }

    /// Applies a similarity `x ↦ s·R·x + t` to the world frame (points and poses).
    pub fn transform(&mut self, scale: f64, world_new_from_old: &Isometry3<f64>) {
        for p in self.points.values_mut() {
            p.point_in_world = world_new_from_old * Point3::from(p.point_in_world.coords * scale);
        }
        for image in &mut self.images {
            if let Some(pose) = image.cam_from_world {
                // Camera coordinates scale with the world: x_cam_new = s (R_c x_old + t_c) with
                // x_old = R⁻¹ (x_new − t) / s, so R_new = R_c R⁻¹ and t_new = −R_c R⁻¹ t + s t_c.
                let inv = world_new_from_old.inverse();
                let rotation = pose.rotation * inv.rotation;
                let translation = pose.rotation * inv.translation.vector + pose.translation.vector * scale;
                image.cam_from_world = Some(Isometry3::from_parts(translation.into(), rotation));
            }
        }
    }

    /// The COLMAP text model: one camera per camera, registered images, points with tracks.
    pub fn to_colmap(&self) -> ColmapModel {
        let mut model = ColmapModel::default();
        for (i, c) in self.cameras.iter().enumerate() {
            model.cameras.insert(i as u32 + 1, c.to_colmap(i as u32 + 1));
        }
        let mut point2d_index: BTreeMap<Observation, u32> = BTreeMap::new();
        for (i, image) in self.images.iter().enumerate() {
            let Some(pose) = image.cam_from_world else { continue };
            let points2d = image
                .keypoints
                .iter()
                .zip(&image.point_of)
                .enumerate()
                .map(|(k, (p, id))| {
                    point2d_index.insert(Observation { image: i, keypoint: k }, k as u32);
                    // COLMAP's pixel origin is the top-left corner: ours plus 0.5.
                    ([p.x + 0.5, p.y + 0.5], *id)
                })
                .collect();
            model.images.insert(
                i as u32 + 1,
                ColmapImage {
                    id: i as u32 + 1,
                    cam_from_world: pose,
                    camera_id: image.camera as u32 + 1,
                    name: image.name.clone(),
                    points2d,
                },
            );
        }
        for (&id, p) in &self.points {
            let track = p
                .track
                .iter()
                .filter_map(|o| point2d_index.get(o).map(|&k| (o.image as u32 + 1, k)))
                .collect();
            model.points.insert(
                id,
                ColmapPoint3D { id, point_in_world: p.point_in_world, rgb: p.rgb, error: p.error, track },
            );
        }
        model
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn looking_at(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
        // Camera z toward the target; x, y anything orthogonal.
        let z = (target - eye).normalize();
        let x = z.cross(&Vector3::z()).try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let y = z.cross(&x);
        let world_from_cam = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        let rotation = UnitQuaternion::from_rotation_matrix(&world_from_cam.inverse());
        Isometry3::from_parts((rotation * -eye.coords).into(), rotation)
    }

    #[test]
    fn the_viewing_centre_is_where_the_axes_meet() {
        let target = Point3::new(0.5, -0.2, 0.3);
        let images = [Point3::new(5.0, 0.0, 1.5), Point3::new(0.0, 5.0, 1.6), Point3::new(-4.0, -3.0, 1.4)]
            .iter()
            .map(|&eye| Image {
                name: String::new(),
                camera: 0,
                keypoints: Vec::new(),
                cam_from_world: Some(looking_at(eye, target)),
                point_of: Vec::new(),
                gps_enu: None,
            })
            .collect();
        let rec = Reconstruction::new(vec![Camera::centred(64, 48, 50.0)], images);
        let c = rec.viewing_centre().unwrap();
        assert!((c - target).norm() < 1e-9, "{c}");
        let one = Reconstruction::new(rec.cameras.clone(), rec.images[..1].to_vec());
        assert!(one.viewing_centre().is_none());
    }
}
