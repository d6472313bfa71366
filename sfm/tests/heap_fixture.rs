//! Whole reconstructions of `heap` fixture photo sets against their exact cameras.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_sfm::evaluate::compare;
use heapscan_sfm::{SfmOptions, read_photo_dir, reconstruct};

/// Relative rotation error over all view pairs, mean (degrees): the goal. With keypoint refinement
/// these 960 × 720 renders give 0.042° (8 over 180°) and 0.064° (45° apart); without it they gave 0.49–0.89°.
const ROTATION_MEAN_DEG: f64 = 0.1;
/// Camera-centre error after similarity alignment, as a share of the scene size (goal 0.5 %).
const CENTRE_SHARE: f64 = 0.005;
/// Mean reprojection error (px).
const REPROJECTION_PX: f64 = 0.5;
/// After the marker sets the scale, the camera spread against the true one (share). The marker's corners are
/// found to ~0.3 px and triangulate to its true side with the true cameras; the reconstructed cameras sit
/// 2–5 % farther out than the truth for the same structure (the few views leave distance weakly
/// constrained), which this bound records.
const MARKER_SCALE_SHARE: f64 = 0.07;

fn run(seed: u64, options: HeapOptions) -> (Vec<heapscan_sfm::photo::Photo>, heapscan_sfm::SfmResult) {
    let dir = tempfile::tempdir().unwrap();
    write_heap(dir.path(), seed, &options, &|_| {}).unwrap();
    let (photos, warnings) = read_photo_dir(&dir.path().join("images")).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    let sfm_options = SfmOptions { marker_size_m: Some(options.marker_size_m), ..SfmOptions::default() };
    let result = reconstruct(&photos, None, &sfm_options, &|_, _, _| {}).unwrap();
    let truth = ColmapModel::read_text(&dir.path().join("truth")).unwrap();
    let c = compare(&result.reconstruction, &truth).unwrap();
    eprintln!("seed {seed}: {:?}\n{c:?}\nwarnings {:?}", result.summary, result.warnings);
    assert_eq!(result.summary.registered, options.views as usize, "{:?}", result.mapper);
    assert!(c.rotation_error_mean_deg <= ROTATION_MEAN_DEG, "{c:?}");
    assert!(c.centre_error_mean <= CENTRE_SHARE * c.scene_size, "{c:?}");
    assert!(result.summary.mean_reprojection_error_px <= REPROJECTION_PX, "{:?}", result.summary);
    // The marker set the scale: the model is in metres to a few per cent, where GPS alone was far off.
    assert_eq!(result.scale.source, heapscan_sfm::ScaleSource::Marker, "{:?}", result.scale);
    assert!((1.0 / c.scale - 1.0).abs() < MARKER_SCALE_SHARE, "{c:?} {:?}", result.scale);
    // What GPS alone would have given (3 m of noise per axis): worse than the marker.
    let gps = result.scale.gps_scale.unwrap() / result.scale.scale / c.scale;
    assert!((1.0 / c.scale - 1.0).abs() < (gps - 1.0).abs(), "GPS-only scale factor {gps}");
    // The photos carry their focal length in EXIF: no prior is announced.
    assert!(!result.warnings.iter().any(|w| w.contains("no focal length")), "{:?}", result.warnings);
    (photos, result)
}

#[test]
fn eight_photos_over_half_a_circle_register_with_exact_cameras() {
    let (photos, _) =
        run(1, HeapOptions { width: 960, height: 720, views: 8, arc_deg: 180.0, ..HeapOptions::default() });
    // Without a focal length in EXIF each photo starts from the prior, and says so — unless a calibration is
    // given for its size.
    let (focal, _) = photos[0].metadata.focal_px(960, 720);
    let mut bare: Vec<_> = photos[..2].to_vec();
    for p in &mut bare {
        (p.metadata.focal_length_mm, p.metadata.focal_length_35mm) = (None, None);
    }
    let prior = reconstruct(&bare, None, &SfmOptions::default(), &|_, _, _| {}).unwrap();
    let announced =
        |r: &heapscan_sfm::SfmResult| r.warnings.iter().filter(|w| w.contains("no focal length")).count();
    assert_eq!(announced(&prior), 2, "{:?}", prior.warnings);
    let calibration = heapscan_pointcloud::CameraIntrinsics {
        width: 960,
        height: 720,
        fx: focal,
        fy: focal,
        cx: 479.5,
        cy: 359.5,
        distortion: None,
    };
    let options = SfmOptions { known_intrinsics: Some(calibration), ..SfmOptions::default() };
    let calibrated = reconstruct(&bare, None, &options, &|_, _, _| {}).unwrap();
    assert_eq!(announced(&calibrated), 0, "{:?}", calibrated.warnings);
}

#[test]
fn eight_photos_45_degrees_apart_register_through_affine_features() {
    // COLMAP's defaults find no initial pair here; plain SIFT matches no pair either.
    let (_, result) =
        run(2, HeapOptions { width: 960, height: 720, views: 8, arc_deg: 360.0, ..HeapOptions::default() });
    // The keypoints of the simulated views did it.
    assert!(result.summary.affine, "{:?}", result.summary);
}
