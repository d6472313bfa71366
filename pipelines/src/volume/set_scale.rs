//! The capture's scale: every cue measured (the marker and GPS from structure from motion, a flat object, the
//! camera height), the implausible ones left out, the rest fused ([`super::scale_cues`]), and the model rescaled.

use heapscan_meshvol::HeapCropOptions;
use heapscan_pointcloud::nalgebra::{Isometry3, Point3, Vector3};
use heapscan_sfm::photo::Photo;
use heapscan_sfm::sheet::{GroundPlane, find_objects};
use heapscan_sfm::{ScaleSource, SfmResult};

use super::scale_cues::{self, CueKind, FusedScale, ScaleCue};
use super::{VolumeOptions, crop_heap};
use crate::Result;

/// Every scale cue of the capture, fused; the model rescaled to the fused scale, and structure from motion's
/// scale report updated to say so.
pub(super) fn set_scale(
    sfm: &mut SfmResult,
    photos: &[Photo],
    options: &VolumeOptions,
) -> Result<FusedScale> {
    let rec = &sfm.reconstruction;
    let points: Vec<Point3<f64>> = rec.points.values().map(|p| p.point_in_world).collect();
    let ground = sparse_ground(rec, &points);
    let sc = &sfm.scale;
    let mut cues = Vec::new();
    let mut warnings = Vec::new();
    match sc.source {
        ScaleSource::Marker => {
            let side = sc.marker.as_ref().map_or(String::new(), |m| format!("found in {} photos", m.views));
            let rel_std = sc.scale_rel_std.hypot(scale_cues::FIDUCIAL_REL_STD);
            cues.push(ScaleCue::new(CueKind::Marker, 1.0, rel_std, side));
            if let (Some(g), Some(sd)) = (sc.gps_scale, sc.gps_rel_std) {
                cues.push(gps_cue(g / sc.scale, sd, sc));
            }
        }
        ScaleSource::Gps => cues.push(gps_cue(1.0, sc.scale_rel_std, sc)),
        ScaleSource::CameraHeight | ScaleSource::Object | ScaleSource::None => {}
    }
    if !options.objects.is_empty() {
        let plane = ground
            .as_ref()
            .ok()
            .map(|(p, _)| GroundPlane { normal: Vector3::from(p.normal), offset: p.offset });
        let search = find_objects(rec, photos, &options.objects, plane.as_ref())?;
        cues.push(scale_cues::object_cue(&search, &mut warnings));
    }
    if let Some(prior) = &options.camera_height {
        let centres: Vec<Point3<f64>> =
            rec.registered().iter().filter_map(|&i| rec.images[i].centre()).collect();
        cues.push(match &ground {
            Ok((plane, centre)) => scale_cues::camera_height_cue(&centres, plane, centre, &points, prior),
            Err(e) => {
                ScaleCue::left_out(CueKind::CameraHeight, f64::NAN, f64::NAN, format!("no ground found: {e}"))
            }
        });
    }
    if let Some(prior) = &options.camera_height {
        warnings.extend(scale_cues::leave_out_implausible(&mut cues, prior));
    }
    let mut fused = scale_cues::fuse(cues);
    warnings.append(&mut fused.warnings);
    fused.warnings = warnings;
    if fused.source.is_metric() {
        sfm.reconstruction.transform(fused.factor, &Isometry3::identity());
        sfm.scale.scale *= fused.factor;
        sfm.scale.scale_rel_std = fused.rel_std;
        sfm.scale.source = fused.source;
    }
    Ok(fused)
}

fn gps_cue(factor: f64, rel_std: f64, sc: &heapscan_sfm::report::ScaleReport) -> ScaleCue {
    let noise = sc.gps_noise_m.map_or(String::new(), |n| format!("; {n:.2} m per-photo noise"));
    ScaleCue::new(CueKind::Gps, factor, rel_std, format!("{} photos fit their GPS{noise}", sc.inliers))
}

/// The sparse model's ground: the level plane below the cameras ([`scale_cues::ground_below_cameras`]), else
/// the heap crop's; and where the cameras look.
fn sparse_ground(
    rec: &heapscan_sfm::reconstruction::Reconstruction,
    points: &[Point3<f64>],
) -> std::result::Result<(heapscan_meshvol::Plane, Point3<f64>), String> {
    let centres: Vec<Point3<f64>> = rec.registered().iter().filter_map(|&i| rec.images[i].centre()).collect();
    let look = rec.viewing_centre().unwrap_or_else(Point3::origin);
    if let Some(plane) = scale_cues::ground_below_cameras(&centres, points, &look) {
        return Ok((plane, look));
    }
    crop_heap(points, rec.viewing_centre(), &HeapCropOptions::default())
        .map(|c| (c.plane, Point3::from(Vector3::from(c.centre))))
        .map_err(|e| e.to_string())
}
