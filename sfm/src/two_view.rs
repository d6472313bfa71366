//! Geometric verification of an image pair: the essential matrix on calibrated (normalised) coordinates, the
//! fundamental matrix and a homography on pixels, all by OpenCV's RANSAC; the pair's configuration follows
//! from their inlier counts as in COLMAP (calibrated, uncalibrated when the focal prior is poor, planar or
//! panoramic when a homography explains the matches), and the relative pose from the essential matrix. The
//! fundamental matrix goes first: a pair where it explains fewer than half the inliers a pair needs is
//! degenerate without the essential matrix's costlier search.

use nalgebra::{Matrix3, Point2, Rotation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2d, Vector};
use opencv::prelude::*;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::matching::Match;

/// Options of two-view verification.
#[derive(Debug, Clone)]
pub struct TwoViewOptions {
    /// RANSAC inlier threshold (px).
    pub max_error_px: f64,
    /// RANSAC confidence.
    pub confidence: f64,
    /// Fewest inliers of a verified pair (COLMAP: 15).
    pub min_inliers: usize,
    /// Smallest share of the putative matches that must be inliers (COLMAP: 0.25); a few chance inliers
    /// among many matches are not a pair.
    pub min_inlier_ratio: f64,
    /// Share of the essential matrix's inliers that a homography must explain to call the pair planar or a pure
    /// rotation (COLMAP: 0.8).
    pub planar_ratio: f64,
    /// Below this share of the fundamental matrix's inliers the focal prior is judged wrong (COLMAP: 0.95).
    pub calibrated_ratio: f64,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            max_error_px: 2.0,
            confidence: 0.9999,
            min_inliers: 15,
            min_inlier_ratio: 0.25,
            planar_ratio: 0.8,
            calibrated_ratio: 0.95,
        }
    }
}

/// What kind of geometry relates the pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TwoViewConfig {
    /// The essential matrix explains the matches: relative pose known up to scale.
    Calibrated,
    /// The fundamental matrix explains clearly more than the essential matrix: the intrinsics are off.
    Uncalibrated,
    /// A homography explains most matches: a plane or a pure rotation, poor for initialisation.
    Planar,
    /// Too few inliers.
    Degenerate,
}

/// The verified geometry of a pair.
#[derive(Debug, Clone)]
pub struct TwoViewGeometry {
    /// Configuration.
    pub config: TwoViewConfig,
    /// Matches consistent with the chosen model.
    pub inliers: Vec<Match>,
    /// Inliers of the essential matrix.
    pub e_inliers: usize,
    /// Inliers of the fundamental matrix.
    pub f_inliers: usize,
    /// Inliers of the homography.
    pub h_inliers: usize,
    /// The fundamental matrix in pixels (`x₂ᵀ F x₁ = 0`) of the chosen model, for guided matching.
    pub fundamental: Option<Matrix3<f64>>,
}

fn points(v: impl Iterator<Item = Point2<f64>>) -> Vector<Point2d> {
    v.map(|p| Point2d::new(p.x, p.y)).collect()
}

fn mask_of(mask: &Mat, n: usize) -> Result<Vec<bool>> {
    if mask.empty() {
        return Ok(vec![false; n]);
    }
    let m: &[u8] = mask.data_typed().map_err(Error::opencv("RANSAC mask"))?;
    if m.len() != n {
        return Err(Error::OpenCv {
            context: "RANSAC mask",
            message: format!("{} entries for {n}", m.len()),
        });
    }
    Ok(m.iter().map(|&x| x != 0).collect())
}

/// The first 3 × 3 block of an OpenCV matrix of doubles (OpenCV stacks several solutions).
fn matrix3(m: &Mat) -> Result<Option<Matrix3<f64>>> {
    if m.rows() < 3 || m.cols() != 3 {
        return Ok(None);
    }
    let v: &[f64] = m.data_typed().map_err(Error::opencv("3x3 matrix"))?;
    Ok(Some(Matrix3::from_row_slice(&v[..9])))
}

fn identity() -> Result<Mat> {
    Mat::from_slice_2d(&[[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        .map_err(Error::opencv("identity"))
}

/// Verifies the putative matches of images 1 and 2 (keypoints in pixels).
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails on valid input.
pub fn verify(
    camera1: &Camera,
    keypoints1: &[Point2<f64>],
    camera2: &Camera,
    keypoints2: &[Point2<f64>],
    matches: &[Match],
    options: &TwoViewOptions,
) -> Result<TwoViewGeometry> {
    let degenerate = |e, f, h| TwoViewGeometry {
        config: TwoViewConfig::Degenerate,
        inliers: Vec::new(),
        e_inliers: e,
        f_inliers: f,
        h_inliers: h,
        fundamental: None,
    };
    let n = matches.len();
    if n < options.min_inliers.max(8) {
        return Ok(degenerate(0, 0, 0));
    }
    let px1 = points(matches.iter().map(|m| keypoints1[m.a as usize]));
    let px2 = points(matches.iter().map(|m| keypoints2[m.b as usize]));
    let n1 = points(matches.iter().map(|m| Point2::from(camera1.unproject(&keypoints1[m.a as usize]))));
    let n2 = points(matches.iter().map(|m| Point2::from(camera2.unproject(&keypoints2[m.b as usize]))));
    let focal = 0.5 * (camera1.focal_px + camera2.focal_px);

    let mut f_mask = Mat::default();
    let f_mat = opencv::calib3d::find_fundamental_mat(
        &px1,
        &px2,
        opencv::calib3d::FM_RANSAC,
        options.max_error_px,
        options.confidence,
        2000,
        &mut f_mask,
    )
    .map_err(Error::opencv("findFundamentalMat"))?;
    let f_in = mask_of(&f_mask, n)?;
    let f_count = f_in.iter().filter(|&&b| b).count();

    // The essential matrix has fewer degrees of freedom than the fundamental one: where the fundamental
    // matrix explains fewer than half the inliers a pair needs, the essential matrix (whose five-point RANSAC
    // runs its full iteration count on such pairs, most of the verification's time) cannot pass either.
    if 2 * f_count < options.min_inliers || ((2 * f_count) as f64) < options.min_inlier_ratio * n as f64 {
        return Ok(degenerate(0, f_count, 0));
    }

    let mut e_mask = Mat::default();
    let e = opencv::calib3d::find_essential_mat(
        &n1,
        &n2,
        &identity()?,
        opencv::calib3d::RANSAC,
        options.confidence,
        options.max_error_px / focal,
        2000,
        &mut e_mask,
    )
    .map_err(Error::opencv("findEssentialMat"))?;
    let e_in = if e.rows() >= 3 { mask_of(&e_mask, n)? } else { vec![false; n] };
    let e_count = e_in.iter().filter(|&&b| b).count();

    let mut h_mask = Mat::default();
    let _h = opencv::calib3d::find_homography(
        &px1,
        &px2,
        &mut h_mask,
        opencv::calib3d::RANSAC,
        options.max_error_px,
    )
    .map_err(Error::opencv("findHomography"))?;
    let h_count = mask_of(&h_mask, n)?.iter().filter(|&&b| b).count();

    let best = e_count.max(f_count);
    if best < options.min_inliers || (best as f64) < options.min_inlier_ratio * n as f64 {
        return Ok(degenerate(e_count, f_count, h_count));
    }
    let (config, mask) = if (e_count as f64) < options.calibrated_ratio * f_count as f64 {
        (TwoViewConfig::Uncalibrated, f_in)
    } else {
        (TwoViewConfig::Calibrated, e_in)
    };
    let config =
        if h_count as f64 > options.planar_ratio * best as f64 { TwoViewConfig::Planar } else { config };
    let inliers = matches.iter().zip(&mask).filter(|(_, in_)| **in_).map(|(m, _)| *m).collect();
    let fundamental = if config == TwoViewConfig::Uncalibrated {
        matrix3(&f_mat)?
    } else {
        // F = K₂⁻ᵀ E K₁⁻¹ (the essential matrix was found on normalised coordinates).
        let e = matrix3(&e)?;
        match (e, camera1.k_matrix().try_inverse(), camera2.k_matrix().try_inverse()) {
            (Some(e), Some(k1i), Some(k2i)) => Some(k2i.transpose() * e * k1i),
            _ => None,
        }
    };
    Ok(TwoViewGeometry {
        config,
        inliers,
        e_inliers: e_count,
        f_inliers: f_count,
        h_inliers: h_count,
        fundamental,
    })
}

/// Relative pose of image 2 from image 1 (`cam2_from_cam1`, unit translation) estimated from calibrated
/// correspondences, and which correspondences lie in front of both cameras.
#[derive(Debug, Clone)]
pub struct RelativePose {
    /// Rotation of camera 2 from camera 1.
    pub rotation: UnitQuaternion<f64>,
    /// Unit translation of camera 2 from camera 1.
    pub translation: Vector3<f64>,
    /// Per correspondence: inlier of the essential matrix and in front of both cameras.
    pub in_front: Vec<bool>,
}

/// Estimates the relative pose from normalised (undistorted, z = 1) coordinates.
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails; [`Error::Reconstruction`] when no essential matrix is found.
pub fn relative_pose(
    normalised1: &[Point2<f64>],
    normalised2: &[Point2<f64>],
    max_error_normalised: f64,
) -> Result<RelativePose> {
    let n = normalised1.len();
    let p1 = points(normalised1.iter().copied());
    let p2 = points(normalised2.iter().copied());
    let mut mask = Mat::default();
    let e = opencv::calib3d::find_essential_mat(
        &p1,
        &p2,
        &identity()?,
        opencv::calib3d::RANSAC,
        0.9999,
        max_error_normalised,
        4000,
        &mut mask,
    )
    .map_err(Error::opencv("findEssentialMat"))?;
    if e.rows() < 3 {
        return Err(Error::reconstruction("no essential matrix for the initial pair", "add photos between"));
    }
    let e = e
        .row_range(&opencv::core::Range::new(0, 3).map_err(Error::opencv("range"))?)
        .map_err(Error::opencv("essential rows"))?
        .try_clone()
        .map_err(Error::opencv("essential clone"))?;
    let mut r = Mat::default();
    let mut t = Mat::default();
    opencv::calib3d::recover_pose_estimated(&e, &p1, &p2, &identity()?, &mut r, &mut t, &mut mask)
        .map_err(Error::opencv("recoverPose"))?;
    let rv: &[f64] = r.data_typed().map_err(Error::opencv("rotation"))?;
    let tv: &[f64] = t.data_typed().map_err(Error::opencv("translation"))?;
    if rv.len() != 9 || tv.len() != 3 {
        return Err(Error::OpenCv { context: "recoverPose", message: "unexpected output size".into() });
    }
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(rv));
    let translation = Vector3::new(tv[0], tv[1], tv[2]).normalize();
    Ok(RelativePose {
        rotation: UnitQuaternion::from_rotation_matrix(&rot),
        translation,
        in_front: mask_of(&mask, n)?,
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point3, Translation3};
    use rand::{Rng, SeedableRng, rngs::StdRng};

    use super::*;

    /// Points in front of two cameras 20° apart, and their pixels in each.
    fn scene(rng: &mut StdRng, count: usize) -> (Camera, Vec<Point2<f64>>, Vec<Point2<f64>>) {
        let camera = Camera::centred(800, 600, 700.0);
        let second = Isometry3::from_parts(
            Translation3::new(-1.0, 0.0, 0.2),
            UnitQuaternion::from_euler_angles(0.0, 20f64.to_radians(), 0.0),
        );
        let (mut a, mut b) = (Vec::new(), Vec::new());
        while a.len() < count {
            let p = Point3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(4.0..7.0),
            );
            if let (Some(pa), Some(pb)) = (camera.project(&p), camera.project(&(second * p))) {
                let inside = |q: &Point2<f64>| q.x >= 0.0 && q.y >= 0.0 && q.x < 800.0 && q.y < 600.0;
                if inside(&pa) && inside(&pb) {
                    a.push(pa);
                    b.push(pb);
                }
            }
        }
        (camera, a, b)
    }

    #[test]
    fn true_matches_verify_and_random_ones_stop_before_the_essential_matrix() {
        let mut rng = StdRng::seed_from_u64(3);
        let (camera, a, b) = scene(&mut rng, 300);
        let matches: Vec<Match> = (0..300).map(|k| Match { a: k, b: k }).collect();
        let options = TwoViewOptions::default();
        let g = verify(&camera, &a, &camera, &b, &matches, &options).expect("verify");
        assert_eq!(g.config, TwoViewConfig::Calibrated);
        assert!(g.inliers.len() >= 295 && g.e_inliers >= 295, "{} inliers", g.inliers.len());
        // Matches between unrelated keypoints: the fundamental matrix finds a few chance inliers, far fewer than
        // a pair needs, and the essential matrix is not searched.
        let shuffled: Vec<Match> = (0..300).map(|k| Match { a: k, b: rng.random_range(0..300) }).collect();
        let g = verify(&camera, &a, &camera, &b, &shuffled, &options).expect("verify");
        assert_eq!(g.config, TwoViewConfig::Degenerate);
        assert!(g.inliers.is_empty() && g.e_inliers == 0 && g.f_inliers < 40, "{} F inliers", g.f_inliers);
    }

    #[test]
    fn wrong_matches_among_true_ones_stay_out_of_the_inliers() {
        let mut rng = StdRng::seed_from_u64(5);
        let (camera, a, b) = scene(&mut rng, 300);
        // 200 true matches and 100 wrong ones (a keypoint matched to another's partner).
        let mut matches: Vec<Match> = (0..200).map(|k| Match { a: k, b: k }).collect();
        matches.extend((200..300).map(|k| Match { a: k, b: 200 + (k - 200 + 37) % 100 }));
        let g = verify(&camera, &a, &camera, &b, &matches, &TwoViewOptions::default()).expect("verify");
        assert_eq!(g.config, TwoViewConfig::Calibrated);
        let true_in = g.inliers.iter().filter(|m| m.a == m.b).count();
        assert!(true_in >= 196, "{true_in} of 200 true matches kept");
        assert!(g.inliers.len() - true_in <= 3, "{} wrong matches kept", g.inliers.len() - true_in);
        assert_eq!(g.e_inliers, g.inliers.len());
    }
}
