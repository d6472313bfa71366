//! Incremental mapping and bundle adjustment on exact observations: the true surface points of a `heap`
#![allow(clippy::expect_used, clippy::unwrap_used)]
//! fixture seen by its true cameras. Without feature noise the cameras must come back to numerical precision.

use std::collections::BTreeMap;

use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_sfm::camera::Camera;
use heapscan_sfm::evaluate::compare;
use heapscan_sfm::mapper::{MapperOptions, VerifiedPair, map};
use heapscan_sfm::matching::Match;
use heapscan_sfm::reconstruction::{Image, Observation, Reconstruction};
use heapscan_sfm::two_view::{TwoViewConfig, TwoViewGeometry};
use nalgebra::Point2;

/// Relative rotation error (degrees) on exact observations.
const EXACT_ROTATION_DEG: f64 = 1e-4;
/// Centre error as a share of the scene size on exact observations.
const EXACT_CENTRE_SHARE: f64 = 1e-5;

fn truth(views: u32, arc_deg: f64) -> ColmapModel {
    let dir = tempfile::tempdir().unwrap();
    let options =
        HeapOptions { width: 320, height: 240, views, arc_deg, truth_points: 3000, ..HeapOptions::default() };
    write_heap(dir.path(), 3, &options, &|_| {}).unwrap();
    ColmapModel::read_text(&dir.path().join("truth")).unwrap()
}

/// The truth's observations as keypoints, its tracks as tracks, shared tracks as verified pairs.
fn problem(
    model: &ColmapModel,
    focal_scale: f64,
) -> (Reconstruction, Vec<Vec<Observation>>, Vec<VerifiedPair>) {
    let cam = &model.cameras[&1];
    // RADIAL from PINHOLE: COLMAP's corner-origin principal point minus 0.5.
    let mut camera = Camera::centred(cam.width, cam.height, cam.params[0] * focal_scale);
    camera.cx = cam.params[2] - 0.5;
    camera.cy = cam.params[3] - 0.5;
    let ids: Vec<u32> = model.images.keys().copied().collect();
    let index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
    let images: Vec<Image> = ids
        .iter()
        .map(|id| {
            let im = &model.images[id];
            Image {
                name: im.name.clone(),
                camera: 0,
                keypoints: im.points2d.iter().map(|(p, _)| Point2::new(p[0] - 0.5, p[1] - 0.5)).collect(),
                cam_from_world: None,
                point_of: vec![None; im.points2d.len()],
                gps_enu: None,
            }
        })
        .collect();
    let tracks: Vec<Vec<Observation>> = model
        .points
        .values()
        .map(|p| {
            p.track.iter().map(|(img, k)| Observation { image: index[img], keypoint: *k as usize }).collect()
        })
        .filter(|t: &Vec<Observation>| t.len() >= 2)
        .collect();
    let mut pairs = Vec::new();
    for i in 0..images.len() {
        for j in i + 1..images.len() {
            let inliers: Vec<Match> = tracks
                .iter()
                .filter_map(|t| {
                    let a = t.iter().find(|o| o.image == i)?;
                    let b = t.iter().find(|o| o.image == j)?;
                    Some(Match { a: a.keypoint as u32, b: b.keypoint as u32 })
                })
                .collect();
            if inliers.len() >= 30 {
                let n = inliers.len();
                let geometry = TwoViewGeometry {
                    config: TwoViewConfig::Calibrated,
                    inliers,
                    e_inliers: n,
                    f_inliers: n,
                    h_inliers: 0,
                    fundamental: None,
                };
                pairs.push(VerifiedPair { i, j, geometry });
            }
        }
    }
    (Reconstruction::new(vec![camera], images), tracks, pairs)
}

#[test]
fn exact_observations_give_exact_cameras_over_half_a_circle() {
    let model = truth(8, 180.0);
    let (mut rec, tracks, pairs) = problem(&model, 1.0);
    let options = MapperOptions { refine_distortion: false, ..MapperOptions::default() };
    let summary = map(&mut rec, &tracks, &pairs, &options, &|_, _| {}).unwrap();
    let c = compare(&rec, &model).unwrap();
    eprintln!("{summary:?}\n{c:?}\n{:?}", rec.cameras);
    assert_eq!(c.matched, 8);
    assert!(c.rotation_error_max_deg < EXACT_ROTATION_DEG, "{c:?}");
    assert!(c.centre_error_max < EXACT_CENTRE_SHARE * c.scene_size, "{c:?}");
}

#[test]
fn a_wrong_focal_prior_is_refined_back() {
    let model = truth(8, 180.0);
    let (mut rec, tracks, pairs) = problem(&model, 1.1);
    let options = MapperOptions { refine_distortion: false, ..MapperOptions::default() };
    map(&mut rec, &tracks, &pairs, &options, &|_, _| {}).unwrap();
    let f_true = model.cameras[&1].params[0];
    let c = compare(&rec, &model).unwrap();
    eprintln!("{c:?}\n{:?}", rec.cameras);
    assert!((rec.cameras[0].focal_px / f_true - 1.0).abs() < 1e-6, "{:?}", rec.cameras[0]);
    assert!(c.rotation_error_max_deg < EXACT_ROTATION_DEG, "{c:?}");
}

/// Keypoint noise (px) of the outlier-filter test: about what the refinement leaves on the fixtures.
const FINE_NOISE_PX: f64 = 0.05;
/// Share of observations misplaced by [`MISPLACED_PX`] (mismatches that pass the 4-pixel gate).
const MISPLACED_SHARE: f64 = 0.05;
/// How far the misplaced observations lie from their true position (px).
const MISPLACED_PX: f64 = 1.5;
/// With the last outlier filter the rotation error stays below this (degrees; measured 0.005°)…
const FILTERED_ROTATION_DEG: f64 = 0.01;
/// …and below this share of the error without it (measured 0.16).
const FILTERED_ROTATION_SHARE: f64 = 0.3;

#[test]
fn the_last_filter_takes_out_misplaced_observations_that_the_gate_lets_through() {
    use rand::{Rng, SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};
    let model = truth(8, 180.0);
    let (rec, tracks, pairs) = problem(&model, 1.0);
    let mut noisy = rec.clone();
    let mut rng = StdRng::seed_from_u64(17);
    let noise = Normal::new(0.0, FINE_NOISE_PX).unwrap();
    let mut misplaced = 0;
    for im in &mut noisy.images {
        for k in &mut im.keypoints {
            k.x += noise.sample(&mut rng);
            k.y += noise.sample(&mut rng);
            if rng.random::<f64>() < MISPLACED_SHARE {
                let angle = rng.random::<f64>() * std::f64::consts::TAU;
                k.x += MISPLACED_PX * angle.cos();
                k.y += MISPLACED_PX * angle.sin();
                misplaced += 1;
            }
        }
    }
    let run = |options: &MapperOptions| {
        let mut rec = noisy.clone();
        let summary = map(&mut rec, &tracks, &pairs, options, &|_, _| {}).unwrap();
        (compare(&rec, &model).unwrap(), summary)
    };
    let options = MapperOptions { refine_distortion: false, ..MapperOptions::default() };
    let (filtered, summary) = run(&options);
    let (unfiltered, _) = run(&MapperOptions { final_outlier_factor: f64::INFINITY, ..options.clone() });
    eprintln!("{misplaced} misplaced; {:?}\n{filtered:?}\n{unfiltered:?}", summary.final_outliers);
    assert_eq!(filtered.matched, 8);
    assert!(summary.final_outliers.1 >= misplaced / 2, "{:?} of {misplaced}", summary.final_outliers);
    assert!(filtered.rotation_error_mean_deg < FILTERED_ROTATION_DEG, "{filtered:?}");
    assert!(
        filtered.rotation_error_mean_deg < FILTERED_ROTATION_SHARE * unfiltered.rotation_error_mean_deg,
        "{filtered:?} vs {unfiltered:?}"
    );
}
