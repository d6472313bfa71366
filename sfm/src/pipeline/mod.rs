//! The whole reconstruction from photos: cameras from EXIF, features, matching, verification, tracks,
//! incremental mapping, colours, metric scale from GPS.

use std::path::Path;
use std::time::Instant;

use heapscan_pointcloud::geo::{GeoPoint, geo_to_enu};
use heapscan_pointcloud::{CameraIntrinsics, CloudFormat, PointCloud};
use nalgebra::Point3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::features::{FeatureOptions, Features, detect, detect_tilted};
use crate::mapper::{MapperOptions, VerifiedPair, map};
use crate::marker::measure_marker;
use crate::matching::{
    MatchOptions, NearestTables, PairSelection, guided_match, nearest_tables, select_matches,
};
use crate::photo::{FocalSource, Photo};
pub use crate::photo::{read_photo_dir, read_photos};
use crate::reconstruction::{Image, Observation, Reconstruction};
use crate::refine::{RefineOptions, refine_and_prune};
pub use crate::report::{
    PairReport, PhotoReport, RefinedObservations, ScaleReport, ScaleSource, SfmResult, SfmSeconds,
    SfmSummary, WeakCapture,
};
use crate::scale::{GpsAlignOptions, align_robust};
use crate::tracks::build_tracks;
use crate::two_view::{TwoViewConfig, TwoViewOptions, verify};

mod gps;

use gps::{align_to_gps, gps_options_for};

/// Options of the whole reconstruction.
#[derive(Debug, Clone)]
pub struct SfmOptions {
    /// Feature extraction.
    pub features: FeatureOptions,
    /// Descriptor matching.
    pub matching: MatchOptions,
    /// Which pairs to match.
    pub pairs: PairSelection,
    /// Match verified pairs again along their epipolar lines (band in px; `None`: off, the default: the extra
    /// matches along the lines cost accuracy on the fixtures, 0.05° against 0.17° over 24 views).
    pub guided_epipolar_px: Option<f64>,
    /// When plain SIFT (`features.affine_max_tilt == 0`) leaves photos unregistered, run again with affine
    /// simulation of this tilt and keep the run that registers more (0: never).
    pub affine_fallback_tilt: u32,
    /// Fewest verified inliers for a pair to be matched again by guidance (a wrong epipolar geometry from a
    /// few chance inliers would otherwise gather chance matches along its lines).
    pub guided_min_inliers: usize,
    /// Leave out the sequential matcher's loop-closure pairs when GPS shows an open walk (first and last
    /// photos farther apart than twice the median step between consecutive photos).
    pub auto_loop_closure: bool,
    /// Geometric verification.
    pub two_view: TwoViewOptions,
    /// Incremental mapping.
    pub mapper: MapperOptions,
    /// GPS alignment.
    pub gps: GpsAlignOptions,
    /// Known intrinsics for every photo of their size (a calibration): used instead of EXIF and held fixed.
    pub known_intrinsics: Option<CameraIntrinsics>,
    /// Side (m) of the printed square marker in the scene, if one was placed: it sets the scale (GPS then only
    /// orients the model).
    pub marker_size_m: Option<f64>,
    /// Sub-pixel agreement of each track's keypoints before mapping, observations that do not align leaving
    /// their track ([`crate::refine`]; on by default: on 8 photos of a heap it brings the mean rotation error
    /// from 0.10–0.60° to 0.01–0.05°, on the first 8 Middlebury temple views from 0.56° to 0.19°; `None`
    /// maps the keypoints where SIFT put them).
    pub refine: Option<RefineOptions>,
    /// The focal-length policy: with fewer photos than this, when every photo's focal length comes from the
    /// phone sensor table, bundle adjustment holds it (it would trade focal length against depth; 0: always
    /// refine, the default; the volume pipeline uses [`HOLD_TABLE_FOCAL_BELOW`]).
    pub hold_table_focal_below: usize,
}

/// Photos below which the volume pipeline holds a sensor-table focal length: measured on 5 `heap` fixture seeds
/// of 8 photos, holding it lowered the scale error from 2.9 % to 1.9 % mean (8.1 % to 4.9 % worst).
pub const HOLD_TABLE_FOCAL_BELOW: usize = 12;

impl Default for SfmOptions {
    fn default() -> Self {
        Self {
            features: FeatureOptions::default(),
            matching: MatchOptions::default(),
            pairs: PairSelection::default(),
            guided_epipolar_px: None,
            affine_fallback_tilt: 2,
            guided_min_inliers: 40,
            auto_loop_closure: true,
            two_view: TwoViewOptions::default(),
            mapper: MapperOptions::default(),
            gps: GpsAlignOptions::default(),
            known_intrinsics: None,
            marker_size_m: None,
            refine: Some(RefineOptions::default()),
            hold_table_focal_below: 0,
        }
    }
}

/// The stages, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Feature extraction, per photo.
    Features,
    /// Matching and verification, per pair.
    Matching,
    /// Registration, per image.
    Mapping,
}

/// Reconstructs cameras and points from photos in capture order; `masks` (one per photo, optional each)
/// limit where features are detected.
///
/// # Errors
/// [`Error::Reconstruction`] with advice when fewer than two photos register; option and OpenCV errors.
pub fn reconstruct(
    photos: &[Photo],
    masks: Option<&[Option<Vec<bool>>]>,
    options: &SfmOptions,
    progress: &(dyn Fn(Stage, usize, usize) + Sync),
) -> Result<SfmResult> {
    if photos.len() < 2 {
        return Err(Error::reconstruction(
            format!("{} readable photo(s)", photos.len()),
            "give at least two overlapping photos (the paper uses 8 over half a circle)",
        ));
    }
    if masks.is_some_and(|m| m.len() != photos.len()) {
        return Err(Error::option("masks", "one entry per photo"));
    }
    if let Some(refine) = &options.refine {
        refine.validate()?;
    }
    if let Some(m) = options.marker_size_m
        && !(m > 0.01 && m < 5.0)
    {
        return Err(Error::option(
            "marker_size_m",
            format!("{m}: a marker's side must be between 0.01 and 5 m"),
        ));
    }
    let held;
    let options = if holds_focal(photos, options) {
        held = SfmOptions {
            mapper: MapperOptions { refine_focal_from: usize::MAX, ..options.mapper.clone() },
            ..options.clone()
        };
        &held
    } else {
        options
    };
    let t0 = Instant::now();
    let mut features = detect_all(photos, masks, &options.features, detect, progress)?;
    let t_features = t0.elapsed().as_secs_f64();
    let mut cache = MatchCache::default();
    let first = reconstruct_once(photos, &features, &mut cache, t_features, options, progress);
    let complete = first.as_ref().is_ok_and(|r| r.summary.registered == photos.len());
    let tilt = options.affine_fallback_tilt;
    if complete || tilt == 0 || options.features.affine_max_tilt > 0 {
        return first;
    }
    // Plain SIFT left photos out: the keypoints of affine-simulated views join the plain ones, so that views
    // far apart match.
    let mut affine = options.clone();
    affine.features.affine_max_tilt = tilt;
    let t0 = Instant::now();
    let tilted = detect_all(photos, masks, &affine.features, detect_tilted, progress)?;
    features.iter_mut().zip(tilted).for_each(|(f, t)| f.extend(t));
    let second =
        reconstruct_once(photos, &features, &mut cache, t0.elapsed().as_secs_f64(), &affine, progress);
    let registered = |r: &Result<SfmResult>| r.as_ref().map_or(0, |r| r.summary.registered);
    let (plain, with_affine) = (registered(&first), registered(&second));
    if with_affine > plain {
        let mut r = second?;
        r.warnings.push(format!(
            "plain SIFT registered {plain}/{} photos; with affine-simulated views (tilt up to {:.2}) {with_affine}",
            photos.len(),
            crate::affine_simulation::tilt_of(tilt)
        ));
        r.summary.affine = true;
        // The plain run's time is part of the answer's.
        if let Ok(f) = &first {
            r.summary.seconds.add(&f.summary.seconds);
        }
        Ok(r)
    } else {
        first
    }
}

/// Whether the focal-length policy holds the focal length for these photos: few of them, each focal length
/// from the sensor table.
pub fn holds_focal(photos: &[Photo], options: &SfmOptions) -> bool {
    photos.len() < options.hold_table_focal_below
        && photos.iter().all(|p| p.metadata.focal_px(p.width, p.height).1 == FocalSource::SensorTable)
}

/// A feature detector's signature: grey pixels, width, height, mask, options.
type Detector = fn(&[u8], u32, u32, Option<&[bool]>, &FeatureOptions) -> Result<Features>;

/// Features of every photo, in parallel, by `detector` (plain or tilted views).
fn detect_all(
    photos: &[Photo],
    masks: Option<&[Option<Vec<bool>>]>,
    options: &FeatureOptions,
    detector: Detector,
    progress: &(dyn Fn(Stage, usize, usize) + Sync),
) -> Result<Vec<Features>> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    photos
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let mask = masks.and_then(|m| m[i].as_deref());
            let f = detector(&p.gray, p.width, p.height, mask, options);
            progress(
                Stage::Features,
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                photos.len(),
            );
            f
        })
        .collect()
}

/// The nearest-neighbour tables of each matched pair, which a second run on the same keypoints with more
/// appended extends.
type MatchCache = rustc_hash::FxHashMap<(usize, usize), NearestTables>;

fn reconstruct_once(
    photos: &[Photo],
    features: &[Features],
    cache: &mut MatchCache,
    t_features: f64,
    options: &SfmOptions,
    progress: &(dyn Fn(Stage, usize, usize) + Sync),
) -> Result<SfmResult> {
    let mut warnings = Vec::new();

    // Cameras: one per phone model, image size and EXIF focal length.
    let mut cameras: Vec<(String, Camera)> = Vec::new();
    let mut reports = Vec::new();
    let mut images = Vec::new();
    let origin = photos.iter().find_map(|p| p.metadata.gps);
    for (p, f) in photos.iter().zip(features) {
        let known = options.known_intrinsics.as_ref().filter(|k| (k.width, k.height) == (p.width, p.height));
        let (focal, source) = match known {
            Some(k) => (0.5 * (k.fx + k.fy), FocalSource::Calibration),
            None => p.metadata.focal_px(p.width, p.height),
        };
        if source == FocalSource::Prior {
            warnings.push(format!(
                "{}: no focal length in EXIF; starting from {}×{} px and refining",
                p.name,
                crate::photo::FOCAL_PRIOR_FACTOR,
                p.width.max(p.height)
            ));
        }
        let key =
            format!("{:?}/{:?}/{}x{}/{:.3}", p.metadata.make, p.metadata.model, p.width, p.height, focal);
        let camera = match cameras.iter().position(|(k, _)| *k == key) {
            Some(c) => c,
            None => {
                let mut camera = Camera::centred(p.width, p.height, focal);
                if let Some(k) = known {
                    (camera.cx, camera.cy) = (k.cx, k.cy);
                    if let Some(d) = k.distortion {
                        (camera.k1, camera.k2) = (d.k1, d.k2);
                    }
                }
                cameras.push((key, camera));
                cameras.len() - 1
            }
        };
        let keypoints: Vec<_> =
            f.keypoints.iter().map(|k| nalgebra::Point2::new(k.x as f64, k.y as f64)).collect();
        reports.push(PhotoReport {
            name: p.name.clone(),
            size: [p.width, p.height],
            keypoints: keypoints.len(),
            focal_px: focal,
            focal_source: source,
            gps: p.metadata.gps,
            registered: false,
        });
        if keypoints.len() < 100 {
            warnings.push(format!(
                "{}: only {} keypoints (blurred or textureless?)",
                p.name,
                keypoints.len()
            ));
        }
        images.push(Image {
            name: p.name.clone(),
            camera,
            point_of: vec![None; keypoints.len()],
            keypoints,
            cam_from_world: None,
            gps_enu: match (origin, p.metadata.gps) {
                (Some(o), Some(g)) => Some(geo_to_enu(&o, &g)),
                _ => None,
            },
        });
    }
    let mut rec = Reconstruction::new(cameras.into_iter().map(|(_, c)| c).collect(), images);

    let t1 = Instant::now();
    let mut loop_closure_skipped = false;
    let pair_list = match options.pairs {
        PairSelection::Sequential { window, loop_closure }
            if options.auto_loop_closure && open_walk(&rec) =>
        {
            loop_closure_skipped = loop_closure > 0;
            PairSelection::Sequential { window, loop_closure: 0 }.pairs(photos.len())
        }
        selection => selection.pairs(photos.len()),
    };
    let done = std::sync::atomic::AtomicUsize::new(0);
    let known: &MatchCache = cache;
    let verified: Vec<(usize, usize, usize, crate::two_view::TwoViewGeometry, NearestTables)> = pair_list
        .par_iter()
        .map(|&(i, j)| {
            let tables = nearest_tables(&features[i], &features[j], known.get(&(i, j)));
            let m = select_matches(&tables, &options.matching)?;
            let (a, b) = (&rec.images[i], &rec.images[j]);
            let (ca, cb) = (&rec.cameras[a.camera], &rec.cameras[b.camera]);
            let mut g = verify(ca, &a.keypoints, cb, &b.keypoints, &m, &options.two_view)?;
            let credible =
                g.config != TwoViewConfig::Degenerate && g.inliers.len() >= options.guided_min_inliers;
            if let (Some(band), Some(f), true) = (options.guided_epipolar_px, g.fundamental, credible) {
                let guided = guided_match(&features[i], &features[j], &f, band, &options.matching)?;
                let g2 = verify(ca, &a.keypoints, cb, &b.keypoints, &guided, &options.two_view)?;
                if g2.config != TwoViewConfig::Degenerate && g2.inliers.len() > g.inliers.len() {
                    g = g2;
                }
            }
            progress(
                Stage::Matching,
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                pair_list.len(),
            );
            Ok((i, j, m.len(), g, tables))
        })
        .collect::<Result<_>>()?;
    let t_matching = t1.elapsed().as_secs_f64();
    cache.clear();
    let verified: Vec<_> = verified
        .into_iter()
        .map(|(i, j, m, g, tables)| {
            cache.insert((i, j), tables);
            (i, j, m, g)
        })
        .collect();
    let pairs: Vec<PairReport> = verified
        .iter()
        .map(|(i, j, m, g)| PairReport {
            images: [photos[*i].name.clone(), photos[*j].name.clone()],
            matches: *m,
            inliers: g.inliers.len(),
            config: g.config,
        })
        .collect();
    let verified: Vec<VerifiedPair> = verified
        .into_iter()
        .filter(|(_, _, _, g)| g.config != TwoViewConfig::Degenerate)
        .map(|(i, j, _, geometry)| VerifiedPair { i, j, geometry })
        .collect();
    let keypoints: Vec<Vec<nalgebra::Point2<f64>>> =
        rec.images.iter().map(|im| im.keypoints.clone()).collect();
    let track_input: Vec<((usize, usize), Vec<crate::matching::Match>)> =
        verified.iter().map(|p| ((p.i, p.j), p.geometry.inliers.clone())).collect();
    let mut tracks = build_tracks(&keypoints, &track_input);
    let t2 = Instant::now();
    let mut refined = [0, 0];
    // Without the refinement, for a second try when the refined tracks leave photos unregistered.
    let mut unrefined: Option<(Reconstruction, Vec<Vec<Observation>>)> = None;
    if let Some(refine) = &options.refine {
        unrefined = Some((rec.clone(), tracks.clone()));
        refined = refine_and_prune(photos, features, &mut rec.images, &mut tracks, refine);
    }

    let mut mapper_options = options.mapper.clone();
    if options.known_intrinsics.is_some() {
        mapper_options.refine_focal_from = usize::MAX;
        mapper_options.refine_distortion = false;
        mapper_options.refine_principal_point = false;
    }
    let mut mapper = map(&mut rec, &tracks, &verified, &mapper_options, &|done, total| {
        progress(Stage::Mapping, done, total)
    })?;
    // Dropping unaligned observations can cut weak links (photos far apart): map the unrefined tracks too
    // then, and keep whichever registers more photos — in the last run only, so that a plain-SIFT run that
    // leaves photos out still hands over to affine SIFT (which links them, refined, more precisely).
    let last_run = options.features.affine_max_tilt > 0 || options.affine_fallback_tilt == 0;
    if let (Some((mut plain, plain_tracks)), false, true) =
        (unrefined, mapper.unregistered.is_empty(), last_run)
    {
        let plain_mapper = map(&mut plain, &plain_tracks, &verified, &mapper_options, &|done, total| {
            progress(Stage::Mapping, done, total)
        })?;
        if plain_mapper.unregistered.len() < mapper.unregistered.len() {
            warnings.push(format!(
                "keypoint refinement left {} photos unregistered; the model uses the unrefined keypoints",
                mapper.unregistered.len()
            ));
            (rec, mapper, refined) = (plain, plain_mapper, [0, 0]);
        }
    }
    let t_mapping = t2.elapsed().as_secs_f64();
    colourise(&mut rec, photos);

    for i in &mapper.unregistered {
        let linked: usize =
            verified.iter().filter(|p| p.i == *i || p.j == *i).map(|p| p.geometry.inliers.len()).sum();
        warnings.push(format!(
            "{}: not registered ({} verified matches with its neighbours); add a photo between it and the others",
            photos[*i].name, linked
        ));
    }
    for (r, im) in reports.iter_mut().zip(&rec.images) {
        r.registered = im.is_registered();
    }
    let gps_options = gps_options_for(photos, &options.gps);
    let mut scale = align_to_gps(&mut rec, origin, &gps_options, &mut warnings);
    if let Some(size) = options.marker_size_m {
        match measure_marker(&rec, photos, size)? {
            Some(m) => {
                // Scale about the frame's origin: GPS keeps orienting and placing the model, the marker sizes it.
                rec.transform(m.scale, &nalgebra::Isometry3::identity());
                if scale.source == ScaleSource::Gps {
                    scale.gps_scale = Some(scale.scale);
                    scale.gps_rel_std = Some(scale.scale_rel_std);
                }
                scale.source = ScaleSource::Marker;
                scale.scale *= m.scale;
                scale.scale_rel_std = m.scale_rel_std;
                scale.marker = Some(m);
            }
            None => warnings.push(format!(
                "no {size} m marker found in two registered photos; scale from {}",
                scale.source
            )),
        }
    }
    let mean_error = rec.update_errors();
    let summary = SfmSummary {
        images: photos.len(),
        registered: rec.registered().len(),
        points: rec.points.len(),
        mean_track_length: rec.mean_track_length(),
        mean_reprojection_error_px: mean_error,
        pairs_matched: pairs.len(),
        affine: options.features.affine_max_tilt > 0,
        loop_closure_skipped,
        seconds: SfmSeconds { features: t_features, matching: t_matching, mapping: t_mapping },
        refined: RefinedObservations { moved: refined[0], dropped: refined[1] },
    };
    Ok(SfmResult { reconstruction: rec, photos: reports, pairs, mapper, scale, summary, warnings })
}

/// Whether GPS shows a walk that does not come back to its start.
fn open_walk(rec: &Reconstruction) -> bool {
    let gps: Vec<_> = rec.images.iter().map(|im| im.gps_enu).collect();
    if gps.len() < 4 || gps.iter().any(Option::is_none) {
        return false;
    }
    let gps: Vec<_> = gps.into_iter().flatten().collect();
    let mut steps: Vec<f64> = gps.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    let ends = (gps[gps.len() - 1] - gps[0]).norm();
    ends > 2.0 * median
}

/// Each point's colour: the mean over its observations.
fn colourise(rec: &mut Reconstruction, photos: &[Photo]) {
    for p in rec.points.values_mut() {
        let mut sum = [0u32; 3];
        for o in &p.track {
            let kp = rec.images[o.image].keypoints[o.keypoint];
            let c = photos[o.image].colour_at(kp.x, kp.y);
            for k in 0..3 {
                sum[k] += c[k] as u32;
            }
        }
        let n = p.track.len().max(1) as u32;
        p.rgb = [(sum[0] / n) as u8, (sum[1] / n) as u8, (sum[2] / n) as u8];
    }
}

/// Writes the COLMAP text model into `dir` (created if needed) and the points as `points3D.ply`.
///
/// # Errors
/// [`Error::Io`] or [`Error::PointCloud`] when files cannot be written.
pub fn write_model(rec: &Reconstruction, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
    rec.to_colmap().write_text(dir)?;
    let positions = rec.points.values().map(|p| p.point_in_world.cast::<f32>()).collect();
    let mut cloud = PointCloud::from_positions(positions);
    cloud.colors = Some(rec.points.values().map(|p| p.rgb).collect());
    cloud.write(&dir.join("points3D.ply"), CloudFormat::PlyBinary)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(dir: &Path, name: &str, w: u32, h: u32, seed: u32) -> std::path::PathBuf {
        let img = image::RgbImage::from_fn(w, h, |x, y| {
            let v = (x.wrapping_mul(31) ^ y.wrapping_mul(17) ^ seed).wrapping_mul(2_654_435_761) >> 24;
            image::Rgb([v as u8, (v / 2) as u8, 255 - v as u8])
        });
        let path = dir.join(name);
        img.save(&path).unwrap();
        path
    }

    #[test]
    fn a_marker_of_no_size_is_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        png(dir.path(), "a.png", 64, 48, 1);
        png(dir.path(), "b.png", 64, 48, 2);
        let (photos, _) = read_photo_dir(dir.path()).unwrap();
        for bad in [0.0, -1.0, f64::NAN, 50.0] {
            let options = SfmOptions { marker_size_m: Some(bad), ..SfmOptions::default() };
            let e = reconstruct(&photos, None, &options, &|_, _, _| {}).unwrap_err().to_string();
            assert!(e.contains("marker_size_m"), "{bad}: {e}");
        }
    }

    #[test]
    fn bad_duplicate_and_odd_sized_photos_are_reported_and_the_rest_kept() {
        let dir = tempfile::tempdir().unwrap();
        let a = png(dir.path(), "a.png", 64, 48, 1);
        std::fs::copy(&a, dir.path().join("b.png")).unwrap();
        png(dir.path(), "c.png", 80, 40, 2);
        std::fs::write(dir.path().join("d.jpg"), b"not a jpeg").unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"ignored").unwrap();
        let (photos, warnings) = read_photo_dir(dir.path()).unwrap();
        let names: Vec<&str> = photos.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["a.png", "c.png"]);
        let all = warnings.join("\n");
        assert!(all.contains("b.png") && all.contains("same pixels as a.png"), "{all}");
        assert!(all.contains("d.jpg"), "{all}");
        // Neither PNG has EXIF, but whether a focal prior is needed is decided with the options (a calibration
        // may be given): reading says nothing of it.
        assert!(!all.contains("no focal length"), "{all}");
        assert!(read_photo_dir(&dir.path().join("missing")).unwrap_err().to_string().contains("missing"));
        // One photo is not a reconstruction.
        let err = reconstruct(&photos[..1], None, &SfmOptions::default(), &|_, _, _| {}).unwrap_err();
        assert!(err.to_string().contains("at least two"), "{err}");
    }
}
