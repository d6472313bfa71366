//! The photos → volume pipeline as a library call on small `heap` fixtures: the typed report against the exact
//! volume, the outputs it writes, a batch that goes on past bad heaps and resumes, and each error variant a bad
//! capture reaches. Loose bounds at this size (960 × 720 photos, 320 px stereo); the fixture-scale figures are
//! in BENCHMARKS.md.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use heapscan_fixtures::exif::{PhotoExif, jpeg_with_exif};
use heapscan_fixtures::geo::GeoPoint;
use heapscan_fixtures::heap::{HeapOptions, ObjectKind, write_heap};
use heapscan_pipelines::Error;
use heapscan_pipelines::batch::{BatchOptions, HeapOutcome, run_batch};
use heapscan_pipelines::progress::Silent;
use heapscan_pipelines::store::HeapState;
use heapscan_pipelines::volume::{
    CameraHeightPrior, CueKind, OUTPUT_FILES, Units, VolumeOptions, measure_heap, read_true_volume,
};
use heapscan_sfm::ScaleSource;

/// Relative volume error allowed at this small size.
const VOLUME_REL: f64 = 0.2;
/// The same with the scale from an A4 sheet, or from the true camera height (the completed far side and the
/// 320 px stereo dominate).
const SHEET_VOLUME_REL: f64 = 0.2;
/// The same for a heap against a wall (its back against the wall, completed up to it).
const WALL_VOLUME_REL: f64 = 0.25;

fn heap(dir: &Path, seed: u64, width: u32, height: u32) -> PathBuf {
    let o = HeapOptions { width, height, ..HeapOptions::default() };
    write_heap(dir, seed, &o, &|_| {}).unwrap();
    dir.join("images")
}

/// Fast settings: 320 px stereo, 20 bootstrap rounds.
fn fast(marker: Option<f64>) -> VolumeOptions {
    let mut o = VolumeOptions { marker_size_m: marker, bootstrap: 20, ..VolumeOptions::default() };
    o.dense.max_image_size = 320;
    o
}

/// Photos of unrelated noise.
fn noise_photo(path: &Path, k: u32) {
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        let h =
            (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ (k * 97)).wrapping_mul(2_246_822_519);
        image::Rgb([(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8])
    });
    img.save(path).unwrap();
}

#[test]
fn photos_become_a_metric_volume_and_a_batch_goes_on_past_bad_heaps() {
    let tmp = tempfile::tempdir().unwrap();
    let images = heap(&tmp.path().join("heap"), 5, 960, 720);
    let truth = read_true_volume(&tmp.path().join("heap/truth/scene.json")).unwrap();
    let mut m = measure_heap(&images, &fast(Some(0.25)), &Silent).unwrap();
    m.report.compare_with_truth(truth);
    let r = &m.report;
    assert!((r.volume_m3 / truth - 1.0).abs() < VOLUME_REL, "{} vs {truth}", r.volume_m3);
    assert_eq!((r.scale_source, r.units), (ScaleSource::Marker, Units::Metres));
    assert_eq!((r.photos.given, r.photos.registered), (8, 8));
    let i = r.uncertainty.interval_m3;
    assert!(i.low < r.volume_m3 && r.volume_m3 < i.high, "{i:?}");
    assert_eq!(r.truth.map(|t| t.covered), Some(i.contains(truth)));
    // 180° of photos: the far side was completed, and the advice says where to add photos.
    assert!(r.completion.as_ref().is_some_and(|c| c.hidden_heap_cells > 0));
    assert!(r.advice.iter().any(|a| a.contains("add photos from the side facing azimuth")), "{:?}", r.advice);
    assert!(r.gps_centre.is_some(), "GPS places a metric heap");
    let s = r.seconds;
    assert!(s.total >= s.sfm + s.dense + s.surface - 1e-6, "{s:?}");
    assert!(r.points.dense > r.points.cropped && r.points.cropped > 0);
    let out = tmp.path().join("out");
    m.write(&out).unwrap();
    for f in OUTPUT_FILES {
        assert!(out.join(f).exists(), "{f}");
    }
    let sheet = image::open(out.join("sheet.png")).unwrap();
    assert!(sheet.width() >= 1000 && sheet.height() >= 600);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["scale_source"], "marker");
    // serde_json's default float parsing may miss the last bit: compare to a few ULPs.
    let near = |v: &serde_json::Value, x: f64| v.as_f64().is_some_and(|v| (v - x).abs() <= 1e-12 * x.abs());
    assert!(near(&json["seconds"]["total"], s.total), "{}", json["seconds"]);
    assert!(near(&json["uncertainty"]["interval_m3"]["low"], i.low), "{}", json["uncertainty"]);

    // A batch: the good heap, a missing folder, an empty one. The good one is measured to the same volume,
    // the others fail with their reasons, and the database lists every heap.
    std::fs::create_dir_all(tmp.path().join("empty")).unwrap();
    let manifest = tmp.path().join("heaps.json");
    let m = serde_json::json!({"heaps": [
        {"id": "good", "images": images, "marker_size_m": 0.25},
        {"id": "missing", "images": "nowhere/photos"},
        {"id": "empty", "images": "empty"},
    ]});
    std::fs::write(&manifest, m.to_string()).unwrap();
    let batch = tmp.path().join("batch");
    let options = BatchOptions { volume: fast(None), force: false };
    let mut events = Vec::new();
    let report = run_batch(&manifest, &batch, &options, &Silent, &mut |e| {
        if let Some(o) = e.outcome {
            events.push((e.entry.id.clone(), o.clone()));
        }
    })
    .unwrap();
    assert_eq!((report.measured, report.skipped, report.failed), (1, 0, 2));
    match &events[0] {
        (id, HeapOutcome::Measured { volume_m3, .. }) => {
            assert_eq!(id, "good");
            // Bit for bit: every parallel sum splits at fixed indices (`heapscan_pointcloud::parallel`).
            assert_eq!(
                volume_m3.to_bits(),
                r.volume_m3.to_bits(),
                "the same photos and options: {volume_m3} against {}",
                r.volume_m3
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(
        matches!(&events[1], (_, HeapOutcome::Failed { reason }) if reason.contains("nowhere")),
        "{events:?}"
    );
    assert!(matches!(&events[2], (_, HeapOutcome::Failed { reason }) if reason.contains("0 readable photo")));
    let good = report.heaps.iter().find(|h| h.id == "good").unwrap();
    assert_eq!(good.state, HeapState::Done);
    assert_eq!(good.volume_m3, Some(r.volume_m3), "{good:?}");
    let csv = std::fs::read_to_string(&report.csv).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(batch.join("good/report.json").exists());
    // Again: the finished heap is skipped, the failed ones tried again.
    let again = run_batch(&manifest, &batch, &options, &Silent, &mut |_| {}).unwrap();
    assert_eq!((again.measured, again.skipped, again.failed), (0, 1, 2));
}

#[test]
fn each_bad_capture_reaches_its_error() {
    let tmp = tempfile::tempdir().unwrap();
    // Options are checked before any photo is read.
    let missing = tmp.path().join("missing");
    let e = measure_heap(&missing, &fast(Some(0.001)), &Silent).err().unwrap();
    assert!(matches!(e, Error::InvalidOption { option: "marker_size_m", .. }), "{e}");
    // A folder that is not there; one without photos.
    let e = measure_heap(&missing, &fast(None), &Silent).err().unwrap();
    assert!(e.to_string().contains("missing"), "{e}");
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = measure_heap(&empty, &fast(None), &Silent).err().unwrap();
    assert!(
        matches!(&e, Error::BadInput { path, fault } if path == &empty && fault.contains("0 readable photo")),
        "{e}"
    );

    // Three photos of the heap among five of noise: three of eight register, too few to measure.
    let images = heap(&tmp.path().join("heap"), 3, 640, 480);
    let weak = tmp.path().join("weak");
    std::fs::create_dir_all(&weak).unwrap();
    for k in 1..=3 {
        let name = format!("IMG_{k:04}.jpg");
        std::fs::copy(images.join(&name), weak.join(&name)).unwrap();
    }
    for k in 0..5 {
        noise_photo(&weak.join(format!("noise_{k}.png")), k);
    }
    let e = measure_heap(&weak, &fast(None), &Silent).err().unwrap();
    let Error::WeakCapture { capture, .. } = &e else { panic!("{e}") };
    assert_eq!((capture.registered, capture.images), (3, 8), "{e}");
    assert_eq!(capture.unregistered.len(), 5);
    assert!(capture.unregistered.iter().all(|n| n.starts_with("noise_")), "{e}");
    assert!(e.to_string().contains("overlapping"), "{e}");

    // Bare ground, the marker beside where a heap would be: the photos register, metric, and nothing stands on
    // the ground.
    let bare = tmp.path().join("bare");
    let o = HeapOptions { width: 640, height: 480, heap_height_factor: 0.0, ..HeapOptions::default() };
    write_heap(&bare, 3, &o, &|_| {}).unwrap();
    let e = measure_heap(&bare.join("images"), &fast(Some(0.25)), &Silent).err().unwrap();
    assert!(matches!(&e, Error::NoHeap { .. }), "{e}");

    // GPS that contradicts the walk (positions a kilometre apart, zig-zag), no marker, and the camera height
    // and object search turned off: no metric scale, refused when one is required, in model units otherwise.
    let lost = tmp.path().join("lost");
    std::fs::create_dir_all(&lost).unwrap();
    let options = HeapOptions { width: 640, height: 480, ..HeapOptions::default() };
    for k in 1..=8u32 {
        let name = format!("IMG_{k:04}.jpg");
        let rgb = image::open(images.join(&name)).unwrap().to_rgb8();
        let exif = PhotoExif {
            make: options.make.clone(),
            model: options.model.clone(),
            focal_length_mm: options.focal_length_mm,
            focal_length_35mm: options.focal_length_35mm(),
            width: 640,
            height: 480,
            date_time_original: format!("2026:05:01 10:00:{k:02}"),
            gps: Some(GeoPoint {
                lat_deg: 48.0 + 0.01 * f64::from(k),
                lon_deg: 2.0 + if k % 2 == 0 { 0.02 } else { 0.0 } * f64::from(k),
                alt_m: 35.0,
            }),
            gps_h_error_m: None,
        };
        std::fs::write(lost.join(&name), jpeg_with_exif(rgb.as_raw(), 640, 480, 92, &exif).unwrap()).unwrap();
    }
    let strict =
        VolumeOptions { require_metric_scale: true, camera_height: None, objects: Vec::new(), ..fast(None) };
    let e = measure_heap(&lost, &strict, &Silent).err().unwrap();
    assert!(matches!(&e, Error::NoMetricScale { advice, .. } if advice.contains("marker")), "{e}");
}

/// A capture as phones make it: a drawn photographer, GPS with a shared bias, one photo's GPS from 3 km away, an
/// A4 sheet by the heap and no marker.
#[test]
fn without_a_marker_the_sheet_sets_the_scale_and_the_camera_height_and_gps_back_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("heap");
    let o = HeapOptions {
        width: 960,
        height: 720,
        marker: false,
        object: Some(ObjectKind::A4),
        photographer: true,
        gps_noise_m: 1.0,
        gps_bias_m: 3.0,
        gps_stray_photo: Some(2),
        ..HeapOptions::default()
    };
    write_heap(&dir, 6, &o, &|_| {}).unwrap();
    let truth = read_true_volume(&dir.join("truth/scene.json")).unwrap();
    let images = dir.join("images");
    let r = measure_heap(&images, &fast(None), &Silent).unwrap().report;
    assert_eq!((r.scale_source, r.units), (ScaleSource::Object, Units::Metres), "{:?}", r.scale_cues);
    assert!((r.volume_m3 / truth - 1.0).abs() < SHEET_VOLUME_REL, "{} vs {truth}", r.volume_m3);
    assert!(r.uncertainty.interval_m3.contains(truth), "{:?} {truth}", r.uncertainty);
    // The stray photo is named and left out of the GPS fit; every cue is reported.
    assert!(
        r.warnings.iter().any(|w| w.starts_with("IMG_0003.jpg: its GPS position lies")),
        "{:?}",
        r.warnings
    );
    let kinds: Vec<CueKind> = r.scale_cues.cues.iter().filter(|c| c.used).map(|c| c.kind).collect();
    assert_eq!(kinds, [CueKind::Gps, CueKind::Object, CueKind::CameraHeight], "{:?}", r.scale_cues);
    let object = r.scale_cues.cues.iter().find(|c| c.kind == CueKind::Object).unwrap();
    assert!(object.weight > 0.9 && object.detail.starts_with("A4 sheet in"), "{object:?}");

    // Without the sheet search, with the photographer's true camera height as a sure prior: the camera height
    // sets the scale, and the volume is as close.
    let scene: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("truth/scene.json")).unwrap()).unwrap();
    let heights: Vec<f64> =
        scene["photos"].as_array().unwrap().iter().map(|p| p["centre_enu"][2].as_f64().unwrap()).collect();
    let mean_m = heights.iter().sum::<f64>() / heights.len() as f64;
    let options = VolumeOptions {
        objects: Vec::new(),
        camera_height: Some(CameraHeightPrior { mean_m, sd_m: 0.02 }),
        ..fast(None)
    };
    let h = measure_heap(&images, &options, &Silent).unwrap().report;
    assert_eq!(h.scale_source, ScaleSource::CameraHeight, "{:?}", h.scale_cues);
    assert!((h.volume_m3 / truth - 1.0).abs() < SHEET_VOLUME_REL, "{} vs {truth}", h.volume_m3);
}

/// A heap dumped against a wall: the wall has more dense points than the ground, yet the ground is the plane
/// under the cameras, the wall is found, and the heap ends at it.
#[test]
fn a_heap_against_a_wall_is_measured_up_to_the_wall() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("heap");
    let o = HeapOptions { width: 960, height: 720, wall: true, ..HeapOptions::default() };
    write_heap(&dir, 4, &o, &|_| {}).unwrap();
    let truth = read_true_volume(&dir.join("truth/scene.json")).unwrap();
    let r = measure_heap(&dir.join("images"), &fast(Some(0.25)), &Silent).unwrap().report;
    let w = r.wall.as_ref().expect("a wall found");
    // The ground is not taken on the wall (their normals are at right angles); the wall's front faces the
    // heap, and its points span over a metre of its 2.4 m.
    let up = heapscan_pointcloud::nalgebra::Vector3::from(r.heap.plane.normal);
    let wall_normal = heapscan_pointcloud::nalgebra::Vector3::from(w.plane.normal);
    assert!(up.dot(&wall_normal).abs() < 0.1, "{:?} {:?}", r.heap.plane, w.plane);
    assert!(w.plane.height(&heapscan_pointcloud::nalgebra::Point3::from(r.heap.centre)) > 0.0, "{w:?}");
    assert!(w.height_span > 1.0, "{w:?}");
    assert!(r.warnings.iter().any(|m| m.starts_with("a wall stands behind the heap")), "{:?}", r.warnings);
    assert!((r.volume_m3 / truth - 1.0).abs() < WALL_VOLUME_REL, "{} vs {truth}", r.volume_m3);
}
