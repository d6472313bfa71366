//! The reconstruction placed on the photos' GPS: the error model's options for this capture, and the robust
//! similarity with its warnings.

use super::*;

/// The GPS alignment's options with the prior per-photo noise from the photos' `GPSHPositioningError`, when at
/// least half of them carry one (their median).
pub(super) fn gps_options_for(photos: &[Photo], options: &GpsAlignOptions) -> GpsAlignOptions {
    let mut errors: Vec<f64> = photos.iter().filter_map(|p| p.metadata.gps_h_error_m).collect();
    let mut o = options.clone();
    if !errors.is_empty() && 2 * errors.len() >= photos.len() {
        errors.sort_by(f64::total_cmp);
        o.prior_noise_m = errors[errors.len() / 2];
    }
    o
}

/// Moves the model into metres in the ENU frame at `origin` when enough registered photos carry GPS.
pub(super) fn align_to_gps(
    rec: &mut Reconstruction,
    origin: Option<GeoPoint>,
    options: &GpsAlignOptions,
    warnings: &mut Vec<String>,
) -> ScaleReport {
    let none = |origin| ScaleReport {
        source: ScaleSource::None,
        scale: 1.0,
        scale_rel_std: f64::NAN,
        inliers: 0,
        rms_m: f64::NAN,
        origin,
        marker: None,
        gps_scale: None,
        gps_rel_std: None,
        gps_noise_m: None,
    };
    let fitted: Vec<(&str, Point3<f64>, Point3<f64>)> = rec
        .images
        .iter()
        .filter_map(|im| Some((im.name.as_str(), im.centre()?, Point3::from(im.gps_enu?))))
        .collect();
    let with_gps: Vec<&str> = fitted.iter().map(|f| f.0).collect();
    let src: Vec<Point3<f64>> = fitted.iter().map(|f| f.1).collect();
    let dst: Vec<Point3<f64>> = fitted.iter().map(|f| f.2).collect();
    match align_robust(&src, &dst, options) {
        Ok(a) => {
            for (k, name) in with_gps.iter().enumerate().filter(|(k, _)| !a.inliers[*k]) {
                let off = (a.similarity.apply(&src[k]) - dst[k]).norm();
                warnings.push(format!(
                    "{name}: its GPS position lies {off:.1} m from where the photos place it; left out of the scale"
                ));
            }
            rec.transform(a.similarity.scale, &a.similarity.isometry);
            ScaleReport {
                source: ScaleSource::Gps,
                scale: a.similarity.scale,
                scale_rel_std: a.scale_rel_std,
                inliers: a.inliers.iter().filter(|&&b| b).count(),
                rms_m: a.rms_m,
                origin,
                marker: None,
                gps_scale: None,
                gps_rel_std: None,
                gps_noise_m: Some(a.noise_m),
            }
        }
        Err(e) => {
            warnings.push(format!("no scale from GPS: {e}"));
            none(origin)
        }
    }
}
