//! Comparison of a reconstruction with reference cameras (a COLMAP model of the true poses): relative
//! rotation error over all pairs of images, and camera-centre error after a similarity alignment, as SfM
//! benchmarks report them.

use heapscan_pointcloud::colmap::ColmapModel;
use nalgebra::{Point3, UnitQuaternion};

use crate::reconstruction::Reconstruction;
use crate::scale::umeyama;

/// Errors against the reference.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Comparison {
    /// Registered images that the reference also has (by name).
    pub matched: usize,
    /// Mean over image pairs of the angle between estimated and true relative rotations (degrees).
    pub rotation_error_mean_deg: f64,
    /// Largest such angle (degrees).
    pub rotation_error_max_deg: f64,
    /// Mean camera-centre distance after similarity alignment, in reference units.
    pub centre_error_mean: f64,
    /// Largest camera-centre distance after alignment.
    pub centre_error_max: f64,
    /// Diagonal of the reference centres' bounding box, the scene size the centre errors compare with.
    pub scene_size: f64,
    /// Scale of the alignment (reference units per model unit).
    pub scale: f64,
}

/// Compares the registered images of `rec` with the same-named images of `reference`; `None` with fewer than
/// three matched images.
pub fn compare(rec: &Reconstruction, reference: &ColmapModel) -> Option<Comparison> {
    let mut est: Vec<(UnitQuaternion<f64>, Point3<f64>)> = Vec::new();
    let mut truth: Vec<(UnitQuaternion<f64>, Point3<f64>)> = Vec::new();
    for image in &rec.images {
        let Some(pose) = image.cam_from_world else { continue };
        let Some(r) = reference.images.values().find(|r| r.name == image.name) else { continue };
        est.push((pose.rotation, pose.inverse() * Point3::origin()));
        truth.push((r.cam_from_world.rotation, r.cam_from_world.inverse() * Point3::origin()));
    }
    let n = est.len();
    if n < 3 {
        return None;
    }
    let (mut sum, mut max, mut pairs) = (0.0, 0.0f64, 0usize);
    for i in 0..n {
        for j in i + 1..n {
            let rel_est = est[j].0 * est[i].0.inverse();
            let rel_true = truth[j].0 * truth[i].0.inverse();
            let e = rel_est.angle_to(&rel_true).to_degrees();
            sum += e;
            max = max.max(e);
            pairs += 1;
        }
    }
    let src: Vec<Point3<f64>> = est.iter().map(|e| e.1).collect();
    let dst: Vec<Point3<f64>> = truth.iter().map(|t| t.1).collect();
    let sim = umeyama(&src, &dst)?;
    let d: Vec<f64> = src.iter().zip(&dst).map(|(s, t)| (sim.apply(s) - t).norm()).collect();
    let (lo, hi) = dst
        .iter()
        .fold((Point3::from([f64::INFINITY; 3]), Point3::from([f64::NEG_INFINITY; 3])), |(lo, hi), p| {
            (lo.inf(p), hi.sup(p))
        });
    Some(Comparison {
        matched: n,
        rotation_error_mean_deg: sum / pairs as f64,
        rotation_error_max_deg: max,
        centre_error_mean: d.iter().sum::<f64>() / n as f64,
        centre_error_max: d.iter().copied().fold(0.0, f64::max),
        scene_size: (hi - lo).norm(),
        scale: sim.scale,
    })
}
