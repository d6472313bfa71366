//! Synthetic bundle-adjustment problems with exact answers (after COLMAP's `SynthesizeDataset`): cameras on
//! a ring looking at points in a box, observations projected exactly plus seeded Gaussian noise, and a
//! starting point perturbed from the truth.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

use crate::camera::Camera;
use crate::reconstruction::{Image, Observation, Reconstruction};

/// Size and noise of a synthetic problem.
#[derive(Debug, Clone)]
pub struct SyntheticOptions {
    /// Cameras on the ring.
    pub cameras: usize,
    /// Points in the box.
    pub points: usize,
    /// Observation noise (px, standard deviation).
    pub pixel_noise: f64,
    /// Rotation perturbation of the start (degrees, standard deviation per axis).
    pub rotation_noise_deg: f64,
    /// Translation and point perturbation of the start (scene units, standard deviation per axis).
    pub position_noise: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for SyntheticOptions {
    fn default() -> Self {
        Self {
            cameras: 10,
            points: 1000,
            pixel_noise: 0.0,
            rotation_noise_deg: 0.5,
            position_noise: 0.02,
            seed: 1,
        }
    }
}

/// `(start, truth)`: the perturbed reconstruction and the exact one, with the same observations.
pub fn synthetic_problem(options: &SyntheticOptions) -> (Reconstruction, Reconstruction) {
    let mut rng = StdRng::seed_from_u64(options.seed);
    let camera = Camera::centred(1600, 1200, 1300.0);
    let poses: Vec<Isometry3<f64>> = (0..options.cameras)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / options.cameras as f64;
            let eye = Point3::new(6.0 * a.cos(), 6.0 * a.sin(), 1.5 + 0.3 * (i % 3) as f64);
            let z = (Point3::origin() - eye).normalize();
            let x = z.cross(&Vector3::z()).normalize();
            let y = z.cross(&x);
            let world_from_cam =
                nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
            let rotation = UnitQuaternion::from_rotation_matrix(&world_from_cam.inverse());
            Isometry3::from_parts(Translation3::from(-(rotation * eye.coords)), rotation)
        })
        .collect();
    let points: Vec<Point3<f64>> = (0..options.points)
        .map(|_| {
            Point3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-1.0..1.0))
        })
        .collect();
    let noise = Normal::new(0.0, options.pixel_noise.max(1e-300)).ok();
    let mut images: Vec<Image> = (0..options.cameras)
        .map(|i| Image {
            name: format!("synthetic_{i:04}.png"),
            camera: 0,
            keypoints: Vec::new(),
            cam_from_world: Some(poses[i]),
            point_of: Vec::new(),
            gps_enu: None,
        })
        .collect();
    let mut tracks = Vec::with_capacity(points.len());
    for p in &points {
        let mut track = Vec::new();
        for (i, pose) in poses.iter().enumerate() {
            let Some(px) = camera.project(&(pose * p)) else { continue };
            if px.x < 0.0 || px.y < 0.0 || px.x > 1599.0 || px.y > 1199.0 {
                continue;
            }
            let (dx, dy) = match (&noise, options.pixel_noise > 0.0) {
                (Some(n), true) => (n.sample(&mut rng), n.sample(&mut rng)),
                _ => (0.0, 0.0),
            };
            images[i].keypoints.push(Point2::new(px.x + dx, px.y + dy));
            images[i].point_of.push(None);
            track.push(Observation { image: i, keypoint: images[i].keypoints.len() - 1 });
        }
        tracks.push(track);
    }
    let mut truth = Reconstruction::new(vec![camera], images);
    for (p, t) in points.iter().zip(tracks) {
        if t.len() >= 2 {
            truth.add_point(*p, [200, 200, 200], t);
        }
    }
    let mut start = truth.clone();
    let rot = Normal::new(0.0, options.rotation_noise_deg.to_radians().max(1e-300)).ok();
    let pos = Normal::new(0.0, options.position_noise.max(1e-300)).ok();
    let mut draw = |n: &Option<Normal<f64>>| n.as_ref().map_or(0.0, |n| n.sample(&mut rng));
    for image in start.images.iter_mut().skip(1) {
        if let Some(pose) = image.cam_from_world.as_mut() {
            let w = Vector3::new(draw(&rot), draw(&rot), draw(&rot));
            pose.rotation = UnitQuaternion::from_scaled_axis(w) * pose.rotation;
            pose.translation.vector += Vector3::new(draw(&pos), draw(&pos), draw(&pos));
        }
    }
    for p in start.points.values_mut() {
        p.point_in_world += Vector3::new(draw(&pos), draw(&pos), draw(&pos));
    }
    (start, truth)
}
