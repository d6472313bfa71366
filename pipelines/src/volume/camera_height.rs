//! The photographer's camera height as a scale cue: a prior from body-height statistics, the ground below the
//! cameras, and the cue when the cameras stand on the heap's ground ([`super::scale_cues`] fuses it).

use heapscan_meshvol::Plane;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::plane_fit;
use serde::Serialize;

use super::scale_cues::{CueKind, ScaleCue};
use crate::{Error, Result};

/// The photographer's camera height above the ground they stand on.
///
/// The default is derived from published statistics: adult stature 1.71 m (men) and 1.59 m (women) on the
/// world's average (NCD-RisC 2016, adults born 1996), about 0.07 m standard deviation within each sex, so 1.65 m
/// ± 0.092 m over both; standing eye height 0.937 of stature (anthropometric tables, e.g. 1630 of 1740 mm); a
/// phone framing a photo on its screen held 5–25 cm below the eyes (uniform: 0.15 ± 0.058 m). Camera height
/// 0.937 · 1.65 − 0.15 = 1.40 m, standard deviation √((0.937 · 0.092)² + 0.058²) = 0.10 m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraHeightPrior {
    /// Mean camera height (m).
    pub mean_m: f64,
    /// Its standard deviation over photographers (m).
    pub sd_m: f64,
}

impl Default for CameraHeightPrior {
    fn default() -> Self {
        Self { mean_m: 1.40, sd_m: 0.10 }
    }
}

impl CameraHeightPrior {
    /// Rejects heights no person holds a phone at.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        if !(self.mean_m.is_finite() && (0.3..=3.0).contains(&self.mean_m)) {
            return Err(Error::option(
                "camera_height",
                format!("{} m: a hand-held phone stands 0.3 to 3 m above the ground", self.mean_m),
            ));
        }
        if !(self.sd_m.is_finite() && self.sd_m > 0.0 && self.sd_m <= 0.5 * self.mean_m) {
            return Err(Error::option(
                "camera_height_sd",
                format!("{} m: must be positive and at most half the camera height", self.sd_m),
            ));
        }
        Ok(())
    }
}

/// Largest relative spread (standard deviation over mean) of the cameras' heights above the fitted ground for
/// them to count as one person standing on that ground.
pub const MAX_HEIGHT_SPREAD: f64 = 0.25;
/// Ground points by the cameras (out to their ring) must lie within this share of the cameras' mean height of
/// the heap's ground plane: else the photographer stood on other ground (a bank, a slope, a step).
pub const MAX_GROUND_STEP: f64 = 0.15;
/// Fewest ground points by the cameras for that check to be made.
pub const MIN_GROUND_POINTS: usize = 10;

/// Largest angle (degrees) between the ground's normal and the normal of the plane through the camera centres
/// (a person walking round a heap holds the phone at about one height, so that plane lies parallel to the
/// ground they walk on).
pub const MAX_GROUND_TILT_DEG: f64 = 20.0;
/// Width of the height band the ground is looked for in, as a share of the cameras' height above the median
/// point.
const GROUND_BAND: f64 = 0.03;

/// The ground below the cameras. The plane through the camera centres gives the up direction; along it the
/// ground is the height band that holds the most points (heap points spread over the heap's height, ground
/// points crowd into one band); a least-squares plane through that band's points, refitted once to the points
/// near it, is the ground. `heap_centre` is where the cameras look (it sets which way is up). `None` when the
/// cameras do not span a plane, or the plane found tilts more than [`MAX_GROUND_TILT_DEG`] from level with the
/// cameras.
pub fn ground_below_cameras(
    centres: &[Point3<f64>],
    points: &[Point3<f64>],
    heap_centre: &Point3<f64>,
) -> Option<Plane> {
    let up = up_from_cameras(centres, heap_centre)?;
    let mean = centres.iter().fold(Vector3::zeros(), |s, c| s + c.coords) / centres.len() as f64;
    let top = up.dot(&mean);
    let mut heights: Vec<f64> = points.iter().map(|p| up.dot(&p.coords)).filter(|&h| h < top).collect();
    if heights.len() < 3 {
        return None;
    }
    heights.sort_by(f64::total_cmp);
    let band = GROUND_BAND * (top - heights[heights.len() / 2]);
    let level = crowded_level(&heights, band);
    let mut plane = Plane { normal: up.into(), offset: level };
    for _ in 0..2 {
        let near = points.iter().copied().filter(|p| plane.height(p).abs() <= band);
        let (n, c, _) = plane_fit(near)?;
        let n = if n.dot(&up) >= 0.0 { n } else { -n };
        plane = Plane { normal: n.into(), offset: n.dot(&c.coords) };
    }
    (Vector3::from(plane.normal).dot(&up).clamp(-1.0, 1.0).acos().to_degrees() <= MAX_GROUND_TILT_DEG)
        .then_some(plane)
}

/// The middle of the band `band` wide that holds the most of the `sorted` heights: where the ground is, since
/// ground points crowd into one level and a heap's, a wall's or a fence's spread over their heights.
fn crowded_level(sorted: &[f64], band: f64) -> f64 {
    let (mut best, mut best_count, mut j) = (0, 0, 0);
    for i in 0..sorted.len() {
        while j < sorted.len() && sorted[j] <= sorted[i] + band {
            j += 1;
        }
        if j - i > best_count {
            (best, best_count) = (i, j - i);
        }
    }
    sorted.get(best).map_or(0.0, |h| h + band / 2.0)
}

/// Up as the cameras say it: the normal of the plane through their centres (a person walking round a heap holds
/// the phone at about one height), turned away from `looked_at` (where they look, below them). `None` for fewer
/// than three cameras or cameras in a line, which leave the plane's normal free.
pub fn up_from_cameras(centres: &[Point3<f64>], looked_at: &Point3<f64>) -> Option<Vector3<f64>> {
    let (normal, mean, spread) = plane_fit(centres.iter().copied())?;
    if centres.len() < 3 || spread[1] <= 1e-6 * spread[2] {
        return None;
    }
    Some(if normal.dot(&(mean - looked_at)) >= 0.0 { normal } else { -normal })
}

/// The camera-height cue: `prior` over the registered cameras' mean height above `ground` (model units), when
/// they stand on it. `ground_points` are points of the scene (sparse or dense) used to check that the ground
/// runs flat out to the cameras.
pub fn camera_height_cue(
    centres: &[Point3<f64>],
    ground: &Plane,
    heap_centre: &Point3<f64>,
    ground_points: &[Point3<f64>],
    prior: &CameraHeightPrior,
) -> ScaleCue {
    let heights: Vec<f64> = centres.iter().map(|c| ground.height(c)).collect();
    let n = heights.len();
    let kind = CueKind::CameraHeight;
    if n < 2 {
        return ScaleCue::left_out(kind, f64::NAN, f64::NAN, format!("{n} registered camera(s)"));
    }
    let mean = heights.iter().sum::<f64>() / n as f64;
    let sd = (heights.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
    if heights.iter().any(|&h| h <= 0.0) || mean <= 0.0 {
        let below = heights.iter().filter(|&&h| h <= 0.0).count();
        return ScaleCue::left_out(
            kind,
            f64::NAN,
            f64::NAN,
            format!("{below} of {n} cameras below the fitted ground (mean height {mean:.3} model units)"),
        );
    }
    let factor = prior.mean_m / mean;
    // Per-photo spread (how the phone was held) averages over the photos; the photographer's height does not.
    let rel_std = ((prior.sd_m / prior.mean_m).powi(2) + (sd / mean).powi(2) / n as f64).sqrt();
    let detail = format!(
        "cameras {:.3} ± {:.3} model units above the ground; {:.2} ± {:.2} m assumed",
        mean, sd, prior.mean_m, prior.sd_m
    );
    if sd / mean > MAX_HEIGHT_SPREAD {
        return ScaleCue::left_out(
            kind,
            factor,
            rel_std,
            format!(
                "{detail}; the cameras' heights vary by {:.0} %: not one person on this ground",
                100.0 * sd / mean
            ),
        );
    }
    // Ground points between the heap and the cameras, in their outer half: do they lie on the heap's plane?
    let normal = Vector3::from(ground.normal);
    let horizontal = |p: &Point3<f64>| {
        let d = p - heap_centre;
        (d - normal * d.dot(&normal)).norm()
    };
    let ring = centres.iter().map(horizontal).sum::<f64>() / n as f64;
    let mut steps: Vec<f64> = ground_points
        .iter()
        .filter(|p| (0.55 * ring..1.2 * ring).contains(&horizontal(p)))
        .map(|p| ground.height(p))
        .filter(|h| h.abs() < 0.5 * mean)
        .collect();
    if steps.len() >= MIN_GROUND_POINTS {
        steps.sort_by(f64::total_cmp);
        // The crowded level, not the median: a wall or a fence by the cameras spreads points over its height.
        let step = crowded_level(&steps, GROUND_BAND * mean);
        if step.abs() > MAX_GROUND_STEP * mean {
            return ScaleCue::left_out(
                kind,
                factor,
                rel_std,
                format!(
                    "{detail}; the ground by the cameras lies {:.0} % of their height off the heap's ground: \
                     the photographer stood on other ground",
                    100.0 * step / mean
                ),
            );
        }
    }
    ScaleCue::new(kind, factor, rel_std, detail)
}

/// Lowest and highest a hand-held phone stands above the ground (m): a photographer crouching by the heap
/// (knees bent, phone at chest height: about 0.7 m) to a tall one holding it over the head (2.05 m stature,
/// arms raised: about 2.3 m). The fixtures' drawn photographers hold it 1.06–1.87 m up.
pub const PLAUSIBLE_CAMERA_HEIGHT_M: (f64, f64) = (0.7, 2.3);

/// Leaves out every used GPS or object cue under whose scale the photographer would have held the phone at a
/// height outside [`PLAUSIBLE_CAMERA_HEIGHT_M`] (widened to the prior's mean ± 4 standard deviations when a
/// caller set another prior), and says so. Made only when the camera-height cue is used, that is when the
/// cameras stand on the heap's ground: the cue's factor is the prior's mean over the cameras' height in model
/// units, so under a factor `f` they stood `mean · f / factor` metres up. Such a cue is wrong whatever the
/// other cues say (a light patch of marker size taken for a sheet made the cameras 2.7–4.2 m tall); the
/// χ² test alone would only widen the interval when no two cues agree.
pub fn leave_out_implausible(cues: &mut [ScaleCue], prior: &CameraHeightPrior) -> Vec<String> {
    let Some(height) = cues
        .iter()
        .find(|c| c.kind == CueKind::CameraHeight && c.used && c.factor.is_finite() && c.factor > 0.0)
    else {
        return Vec::new();
    };
    let per_factor = prior.mean_m / height.factor;
    let low = PLAUSIBLE_CAMERA_HEIGHT_M.0.min(prior.mean_m - 4.0 * prior.sd_m);
    let high = PLAUSIBLE_CAMERA_HEIGHT_M.1.max(prior.mean_m + 4.0 * prior.sd_m);
    let mut warnings = Vec::new();
    for c in cues.iter_mut().filter(|c| c.used && matches!(c.kind, CueKind::Gps | CueKind::Object)) {
        let metres = per_factor * c.factor;
        if metres.is_finite() && (low..=high).contains(&metres) {
            continue;
        }
        let why = format!(
            "under its scale the photos were taken {metres:.2} m above the ground, where a hand-held phone \
             stands {low:.1}-{high:.1} m"
        );
        warnings.push(format!("the {} cue left out: {why}", c.kind.name()));
        c.used = false;
        c.detail = format!("{}; {why}", c.detail);
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_ground() -> Plane {
        Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 }
    }

    fn walk(height: f64, radius: f64) -> Vec<Point3<f64>> {
        (0..8)
            .map(|i| {
                let a = i as f64 * 0.4;
                Point3::new(radius * a.cos(), radius * a.sin(), height * (1.0 + 0.02 * (i % 3) as f64))
            })
            .collect()
    }

    #[test]
    fn camera_height_sets_the_scale_of_a_model_in_any_units() {
        // The model is in units of 0.5 m: cameras 2.8 units = 1.4 m up.
        let ground_points: Vec<Point3<f64>> =
            (0..40).map(|i| Point3::new(5.0 + 0.05 * i as f64, 0.3, 0.0)).collect();
        let c = camera_height_cue(
            &walk(2.8, 8.0),
            &flat_ground(),
            &Point3::origin(),
            &ground_points,
            &CameraHeightPrior::default(),
        );
        assert!(c.used, "{c:?}");
        let mean = 2.8 * (1.0 + 0.02 * 7.0 / 8.0);
        assert!((c.factor - 1.4 / mean).abs() < 1e-12);
        // The prior's 0.10 / 1.40 dominates; the photo-to-photo spread adds a little.
        assert!(c.rel_std > 0.10 / 1.40 && c.rel_std < 0.075, "{}", c.rel_std);
    }

    #[test]
    fn the_ground_is_the_crowded_level_below_the_cameras_even_when_a_slope_holds_more_points() {
        // Ground z = 0 (200 points), a steep face of 400 points, cameras on a level ring 1.4 up.
        let mut points: Vec<Point3<f64>> = (0..200)
            .map(|i| Point3::new((i % 20) as f64 * 0.3 - 3.0, (i / 20) as f64 * 0.6 - 3.0, 0.0))
            .collect();
        points.extend((0..400).map(|i| {
            let (u, v) = ((i % 20) as f64 * 0.05, (i / 20) as f64 * 0.05);
            Point3::new(u, v - 0.5, 0.2 + 0.9 * u)
        }));
        let cams = walk(1.4, 5.0);
        let g = ground_below_cameras(&cams, &points, &Point3::new(0.0, 0.0, 0.4)).unwrap();
        assert!((g.normal[2] - 1.0).abs() < 1e-9 && g.offset.abs() < 1e-9, "{g:?}");
        // Cameras in a line span no plane.
        let line: Vec<Point3<f64>> = (0..5).map(|i| Point3::new(i as f64, 0.0, 1.4)).collect();
        assert!(ground_below_cameras(&line, &points, &Point3::origin()).is_none());
    }

    #[test]
    fn a_cue_that_puts_the_phone_where_no_hand_holds_it_is_left_out() {
        // Benchmark seed 3 without the marker: a light patch taken for a Letter sheet (×1.72), GPS under 3 m of
        // independent noise (×1.53), the camera height ×0.88: the cameras 1.59 model units up.
        let prior = CameraHeightPrior::default();
        let cue = |kind, factor, rel_std| ScaleCue::new(kind, factor, rel_std, "");
        let mut cues = vec![
            cue(CueKind::Object, 1.72, 0.016),
            cue(CueKind::Gps, 1.53, 0.11),
            cue(CueKind::CameraHeight, 0.88, 0.072),
        ];
        let warnings = leave_out_implausible(&mut cues, &prior);
        // 1.59 × 1.72 = 2.74 m and 1.59 × 1.53 = 2.43 m: both past 2.3 m.
        assert!(!cues[0].used && !cues[1].used && cues[2].used, "{cues:?}");
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(warnings[0].contains("2.74 m") && cues[0].detail.contains("2.74 m"), "{warnings:?}");
        // A sheet that puts the phone 1.40 × 0.95 / 0.88 = 1.51 m up stays, and so does a crouch at 0.75 m.
        let mut cues = vec![
            cue(CueKind::Object, 0.95, 0.016),
            cue(CueKind::Gps, 0.47, 0.11),
            cue(CueKind::CameraHeight, 0.88, 0.072),
        ];
        assert!(leave_out_implausible(&mut cues, &prior).is_empty() && cues.iter().all(|c| c.used));
        // A camera on a 2.8 m pole (the caller's prior): 3.3 m is within its mean ± 4 sd, 4.0 m is not.
        let pole = CameraHeightPrior { mean_m: 2.8, sd_m: 0.2 };
        let mut cues = vec![
            cue(CueKind::Object, 1.18, 0.016),
            cue(CueKind::Gps, 1.43, 0.11),
            cue(CueKind::CameraHeight, 1.0, 0.072),
        ];
        leave_out_implausible(&mut cues, &pole);
        assert!(cues[0].used && !cues[1].used, "{cues:?}");
        // No camera-height cue in use (the cameras on other ground): nothing to check against.
        let mut cues =
            vec![cue(CueKind::Object, 9.0, 0.016), ScaleCue::left_out(CueKind::CameraHeight, 1.0, 0.07, "")];
        assert!(leave_out_implausible(&mut cues, &prior).is_empty() && cues[0].used);
        // The marker is never checked: its size is the user's word.
        let mut cues = vec![cue(CueKind::Marker, 3.0, 0.01), cue(CueKind::CameraHeight, 1.0, 0.072)];
        assert!(leave_out_implausible(&mut cues, &prior).is_empty() && cues[0].used);
    }

    #[test]
    fn cameras_on_other_ground_are_not_used() {
        let prior = CameraHeightPrior::default();
        // Ground by the cameras 1 unit above the heap's ground: they stood on a bank.
        let bank: Vec<Point3<f64>> = (0..40).map(|i| Point3::new(5.0 + 0.05 * i as f64, 0.3, 1.0)).collect();
        let c = camera_height_cue(&walk(2.8, 8.0), &flat_ground(), &Point3::origin(), &bank, &prior);
        assert!(!c.used && c.detail.contains("other ground"), "{c:?}");
        // The ground by the cameras level with the heap's, beside a wall whose points (more of them) spread over
        // its height: the same ground, the cue used (their median lies 16 % of the cameras' height up).
        let mut walled: Vec<Point3<f64>> =
            (0..40).map(|i| Point3::new(5.0 + 0.05 * i as f64, 0.3, 0.0)).collect();
        walled.extend((0..100).map(|i| Point3::new(6.0, -1.0 + 0.02 * i as f64, 0.05 + 0.013 * i as f64)));
        let c = camera_height_cue(&walk(2.8, 8.0), &flat_ground(), &Point3::origin(), &walled, &prior);
        assert!(c.used, "{c:?}");
        let mut uneven = walk(2.8, 8.0);
        uneven[3].z = 0.5;
        uneven[5].z = 6.0;
        let c = camera_height_cue(&uneven, &flat_ground(), &Point3::origin(), &[], &prior);
        assert!(!c.used && c.detail.contains("vary"), "{c:?}");
        let below = walk(-2.8, 8.0);
        assert!(!camera_height_cue(&below, &flat_ground(), &Point3::origin(), &[], &prior).used);
    }
}
