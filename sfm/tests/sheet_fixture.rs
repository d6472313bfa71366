//! The scale objects on `heap` fixture photos with their exact cameras: an A4 sheet lying by the heap is found
//! in several photos, named by its aspect ratio, and triangulated to its true corners and size; the printed
//! marker is measured to its true side.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::heap::{HeapOptions, HeapScene, ObjectKind, generate, write_heap};
use heapscan_sfm::camera::Camera;
use heapscan_sfm::marker::measure_marker;
use heapscan_sfm::photo::Photo;
use heapscan_sfm::read_photo_dir;
use heapscan_sfm::reconstruction::{Image, Reconstruction};
use heapscan_sfm::sheet::{FLAT_OBJECTS, FlatObject, GroundPlane, find_objects};
use nalgebra::{Point3, Vector3};

/// A triangulated corner from the true cameras lies this close to the true one (m): corners found to a few
/// tenths of a pixel on an 85 px long sheet seen 2–4 m away.
const CORNER_M: f64 = 0.01;
/// The scale from the sheet's sides on exact cameras (metres per metre) is 1 to this (0.9998 seen, where edges
/// crossed at the plain mean of the grey levels, not the light's, read the sheet 0.5 % large).
const SCALE_REL: f64 = 0.005;

/// The scale from the marker's sides on exact cameras (metres per metre) is 1 to this: 0.998–1.003 seen, where
/// corners placed by cornerSubPix alone read the square 1.5 % small (1.0149 on seed 101).
const MARKER_SCALE_REL: f64 = 0.004;

/// A `heap` data set written to a temporary folder, its scene, its photos, and a reconstruction holding the
/// photos' true cameras.
fn exact_capture(
    seed: u64,
    options: &HeapOptions,
) -> (tempfile::TempDir, HeapScene, Vec<Photo>, Reconstruction) {
    let dir = tempfile::tempdir().unwrap();
    write_heap(dir.path(), seed, options, &|_| {}).unwrap();
    let scene = generate(seed, options).unwrap();
    let (photos, _) = read_photo_dir(&dir.path().join("images")).unwrap();
    let k = options.intrinsics();
    let camera = Camera::centred(k.width, k.height, k.fx);
    let images = photos
        .iter()
        .zip(&scene.cameras)
        .map(|(p, c)| Image {
            name: p.name.clone(),
            camera: 0,
            keypoints: Vec::new(),
            cam_from_world: Some(c.cam_from_world),
            point_of: Vec::new(),
            gps_enu: None,
        })
        .collect();
    let rec = Reconstruction::new(vec![camera], images);
    (dir, scene, photos, rec)
}

#[test]
fn the_marker_measures_its_true_side_with_exact_cameras() {
    // The capture that showed the bias at full size, and a smaller one (102 at 1600 × 1200 gave 0.9977 too).
    for (seed, (width, height)) in [(101, (1600, 1200)), (4, (960, 720))] {
        let options = HeapOptions { width, height, photographer: true, ..HeapOptions::default() };
        let (_dir, _, photos, rec) = exact_capture(seed, &options);
        let m = measure_marker(&rec, &photos, options.marker_size_m).unwrap().expect("the marker is found");
        eprintln!("seed {seed} at {width} x {height}: {m:?}");
        assert!(m.views >= 2, "{m:?}");
        assert!((m.scale - 1.0).abs() < MARKER_SCALE_REL, "seed {seed}: {m:?}");
    }
}

#[test]
fn an_a4_sheet_is_found_and_measured_with_exact_cameras() {
    let options = HeapOptions {
        width: 960,
        height: 720,
        object: Some(ObjectKind::A4),
        marker: false,
        photographer: true,
        ..HeapOptions::default()
    };
    let seed = 4;
    let (_dir, scene, photos, rec) = exact_capture(seed, &options);
    let ground = GroundPlane { normal: Vector3::z(), offset: 0.0 };
    let search = find_objects(&rec, &photos, &FLAT_OBJECTS, Some(&ground)).unwrap();
    assert_eq!(search.sightings.len(), 1, "{search:?}");
    let s = &search.sightings[0];
    eprintln!("{s:?}");
    assert_eq!(s.kind, FlatObject::A4);
    assert!(s.photos.len() >= 3, "{:?}", s.photos);
    assert!((s.scale - 1.0).abs() < SCALE_REL, "{s:?}");
    assert!(s.scale_rel_std < 3.0 * SCALE_REL, "{s:?}");
    assert!(s.height_above_ground.is_some_and(|h| h.abs() < CORNER_M), "{s:?}");
    // Each true corner has a triangulated one within the bound.
    let truth = scene.object.as_ref().unwrap();
    for t in &truth.corners {
        let t = Point3::from(*t);
        let d = s.corners.iter().map(|c| (Point3::from(*c) - t).norm()).fold(f64::INFINITY, f64::min);
        assert!(d < CORNER_M, "corner {t}: {d} m from the nearest found ({:?})", s.corners);
    }
    // Searched as a card only, the sheet's aspect ratio is not a card's: nothing.
    let cards = find_objects(&rec, &photos, &[FlatObject::Card], Some(&ground)).unwrap();
    assert!(cards.sightings.is_empty(), "{cards:?}");
}
