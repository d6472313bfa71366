//! Which metric scale a heap's model gets: every cue a phone capture carries, each with its own uncertainty,
//! fused by their variances in log scale, with a check that they agree.
//!
//! Cues, each as a factor on the model as structure from motion left it (metres per model unit) and the
//! relative standard deviation of that factor:
//! - the printed marker (structure from motion measured it; the model is already in its scale);
//! - GPS (the similarity onto the photos' positions, under the shared-bias error model of
//!   [`heapscan_sfm::scale`]);
//! - a sheet of A4 or Letter paper or a card lying on the ground, found in two or more photos
//!   ([`heapscan_sfm::sheet`]);
//! - the photographer's camera height above the ground, from body-height statistics
//!   ([`CameraHeightPrior`], [`super::camera_height`]), used only when the cameras stand on the ground the heap stands on.
//!
//! Before the fusion, a GPS or object cue under whose scale the phone would have stood at a height no person
//! holds one at is left out ([`leave_out_implausible`]).
//!
//! Cues that disagree beyond their errors are reported. With three or more, the largest group of two or more
//! that agree among themselves sets the scale and the others are left out, when one such group is largest (or
//! the largest groups are majorities: two majorities share a cue, and the group with the smallest χ² is taken);
//! otherwise the fused spread is widened by the Birge ratio `√(χ²/(n−1))` (as the Particle Data Group widens
//! averages of inconsistent measurements), and with three or more at least until the 95 % interval reaches
//! every cue, so that a wrong cue widens the interval instead of narrowing it around a wrong number.

use heapscan_sfm::ScaleSource;
use heapscan_sfm::sheet::{ObjectSearch, ObjectSighting};
use serde::{Deserialize, Serialize};

use super::Z95;
pub use super::camera_height::{
    CameraHeightPrior, MAX_GROUND_STEP, MAX_GROUND_TILT_DEG, MAX_HEIGHT_SPREAD, MIN_GROUND_POINTS,
    PLAUSIBLE_CAMERA_HEIGHT_M, camera_height_cue, ground_below_cameras, leave_out_implausible,
};

/// Floor of a marker's or object's relative scale error beyond its own corners' spread: structure from motion
/// with few photos is not an exact similarity of the scene, so an object measured beside the heap sizes the model
/// to about this. On 20 `heap` captures the marker's scale against the true camera heights erred by 1.5 % RMS
/// (that reference itself is good to about 0.7 %: the ground under the cameras, the hand's jitter) where its four
/// sides claimed 0.1–1.3 %.
pub const FIDUCIAL_REL_STD: f64 = 0.01;
/// Two cues disagree when their log scales differ by more than this many standard deviations of the difference.
pub const DISAGREEMENT_SIGMAS: f64 = 3.0;

/// Which cue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CueKind {
    /// The printed marker.
    Marker,
    /// GPS.
    Gps,
    /// The camera height prior.
    CameraHeight,
    /// A sheet of paper or a card of known size.
    Object,
}

impl CueKind {
    /// The scale source this cue is, when it sets the scale.
    pub fn source(self) -> ScaleSource {
        match self {
            CueKind::Marker => ScaleSource::Marker,
            CueKind::Gps => ScaleSource::Gps,
            CueKind::CameraHeight => ScaleSource::CameraHeight,
            CueKind::Object => ScaleSource::Object,
        }
    }

    /// In words.
    pub fn name(self) -> &'static str {
        match self {
            CueKind::Marker => "marker",
            CueKind::Gps => "GPS",
            CueKind::CameraHeight => "camera height",
            CueKind::Object => "object",
        }
    }
}

/// One cue's estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScaleCue {
    /// Which.
    pub kind: CueKind,
    /// Factor on the model as structure from motion left it.
    pub factor: f64,
    /// Relative standard deviation of the factor.
    pub rel_std: f64,
    /// Whether it entered the fused scale.
    pub used: bool,
    /// Its share of the fused scale's weight (0 when not used).
    pub weight: f64,
    /// The cue's own figure in words (the camera height it measured, the GPS noise it found).
    pub detail: String,
}

/// The fused scale.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusedScale {
    /// Factor applied to the model.
    pub factor: f64,
    /// Its relative standard deviation (after any widening).
    pub rel_std: f64,
    /// The cue with the largest weight; [`ScaleSource::None`] when no cue was found.
    pub source: ScaleSource,
    /// Every cue, used or not.
    pub cues: Vec<ScaleCue>,
    /// The Birge ratio the spread was widened by (1 when the cues agree).
    pub widened_by: f64,
    /// What a user should know: cues that disagree, cues left out and why.
    pub warnings: Vec<String>,
}

impl ScaleCue {
    /// A cue that enters the fusion.
    pub fn new(kind: CueKind, factor: f64, rel_std: f64, detail: impl Into<String>) -> Self {
        Self { kind, factor, rel_std, used: true, weight: 0.0, detail: detail.into() }
    }

    /// A cue measured but left out, with why.
    pub fn left_out(kind: CueKind, factor: f64, rel_std: f64, why: impl Into<String>) -> Self {
        Self { kind, factor, rel_std, used: false, weight: 0.0, detail: why.into() }
    }

    fn valid(&self) -> bool {
        self.factor.is_finite() && self.factor > 0.0 && self.rel_std.is_finite() && self.rel_std > 0.0
    }
}

/// Inverse-variance mean of the log factors of `cues[i]` for `i` in `ids`, its standard deviation, and χ².
fn weighted(cues: &[ScaleCue], ids: &[usize]) -> (f64, f64, f64) {
    let w: Vec<f64> = ids.iter().map(|&i| cues[i].rel_std.powi(-2)).collect();
    let sum: f64 = w.iter().sum();
    let mean = ids.iter().zip(&w).map(|(&i, w)| w * cues[i].factor.ln()).sum::<f64>() / sum;
    let chi2 = ids.iter().zip(&w).map(|(&i, w)| w * (cues[i].factor.ln() - mean).powi(2)).sum::<f64>();
    (mean, sum.powf(-0.5), chi2)
}

/// χ² beyond which `n` measurements of one quantity disagree (about the 99.7 % point of χ² with `n − 1`
/// degrees of freedom: 9 for two, the square of [`DISAGREEMENT_SIGMAS`]).
fn chi2_limit(n: usize) -> f64 {
    let k = n.saturating_sub(1).max(1) as f64;
    // Wilson–Hilferty: the χ² quantile at the normal quantile z.
    let z = DISAGREEMENT_SIGMAS;
    k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3)
}

/// The largest group (two or more) of the cues `ids` (three or more) whose χ² stays within [`chi2_limit`], when
/// it is the only largest one or the largest are majorities (then the one of smallest χ²); `None` otherwise.
fn agreeing_group(cues: &[ScaleCue], ids: &[usize]) -> Option<Vec<usize>> {
    let n = ids.len();
    if !(3..=16).contains(&n) {
        return None;
    }
    // Every subset of two or more, as a bit mask over `ids` (a capture has at most a handful of cues).
    let groups: Vec<(Vec<usize>, f64)> = (1u32..1 << n)
        .filter(|m| m.count_ones() >= 2)
        .map(|m| (0..n).filter(|k| m >> k & 1 == 1).map(|k| ids[k]).collect::<Vec<usize>>())
        .map(|g| {
            let chi2 = weighted(cues, &g).2;
            (g, chi2)
        })
        .filter(|(g, chi2)| *chi2 <= chi2_limit(g.len()))
        .collect();
    let largest = groups.iter().map(|(g, _)| g.len()).max()?;
    let mut best = groups.into_iter().filter(|(g, _)| g.len() == largest);
    let first = best.next()?;
    let rest: Vec<(Vec<usize>, f64)> = best.collect();
    if rest.is_empty() {
        return Some(first.0);
    }
    (2 * largest > n).then(|| {
        std::iter::once(first)
            .chain(rest)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(g, _)| g)
            .unwrap_or_default()
    })
}

/// Fuses the cues. Cues whose factor or spread is not a positive number are left out.
pub fn fuse(mut cues: Vec<ScaleCue>) -> FusedScale {
    let mut warnings = Vec::new();
    for c in cues.iter_mut().filter(|c| c.used && !c.valid()) {
        c.used = false;
        c.detail = format!("{}; no usable estimate", c.detail);
    }
    let mut ids: Vec<usize> = (0..cues.len()).filter(|&i| cues[i].used).collect();
    if ids.is_empty() {
        return FusedScale {
            factor: 1.0,
            rel_std: 0.0,
            source: ScaleSource::None,
            cues,
            widened_by: 1.0,
            warnings,
        };
    }
    let (_, _, chi2) = weighted(&cues, &ids);
    if ids.len() >= 2 && chi2 > chi2_limit(ids.len()) {
        let names: Vec<String> = ids
            .iter()
            .map(|&i| {
                format!("{} ×{:.3} ± {:.1} %", cues[i].kind.name(), cues[i].factor, 100.0 * cues[i].rel_std)
            })
            .collect();
        warnings.push(format!("the scale cues disagree beyond their errors: {}", names.join(", ")));
        // With three or more, the cues outside the largest group that agrees are the wrong ones.
        if let Some(group) = agreeing_group(&cues, &ids) {
            for &out in ids.iter().filter(|i| !group.contains(i)) {
                cues[out].used = false;
                warnings.push(format!(
                    "the {} cue left out: {} other cues agree with each other and not with it",
                    cues[out].kind.name(),
                    group.len()
                ));
            }
            ids = group;
        }
    }
    let (mean, sd, chi2) = weighted(&cues, &ids);
    let n = ids.len();
    let mut widened_by = if n >= 2 { (chi2 / (n - 1) as f64).sqrt().max(1.0) } else { 1.0 };
    if n >= 3 && chi2 > chi2_limit(n) {
        // Three or more that no group of agrees with: none can be trusted over the others, so the 95 %
        // interval reaches every one of them.
        let reach = ids.iter().map(|&i| (cues[i].factor.ln() - mean).abs()).fold(0.0, f64::max);
        widened_by = widened_by.max(reach / (Z95 * sd));
    }
    if widened_by > 1.0 && chi2 > chi2_limit(n) {
        warnings.push(format!("the scale's spread widened {widened_by:.2}× to cover the disagreeing cues"));
    }
    let total: f64 = ids.iter().map(|&i| cues[i].rel_std.powi(-2)).sum();
    for &i in &ids {
        cues[i].weight = cues[i].rel_std.powi(-2) / total;
    }
    let source = ids
        .iter()
        .max_by(|&&a, &&b| cues[a].weight.total_cmp(&cues[b].weight))
        .map_or(ScaleSource::None, |&i| cues[i].kind.source());
    FusedScale { factor: mean.exp(), rel_std: sd * widened_by, source, cues, widened_by, warnings }
}

/// The object cue from what [`heapscan_sfm::sheet::find_objects`] found: one object sets it; several that agree
/// set it together; several that disagree, or one seen in a single photo, leave it out with a warning.
pub fn object_cue(search: &ObjectSearch, warnings: &mut Vec<String>) -> ScaleCue {
    let kind = CueKind::Object;
    let describe = |s: &ObjectSighting| {
        format!("{} in {} photos ({})", s.kind.name(), s.photos.len(), s.photos.join(", "))
    };
    match search.sightings.as_slice() {
        [] => {
            for (photo, object) in &search.single_photo {
                warnings.push(format!(
                    "{photo}: an {} seems to lie by the heap in this photo only; it sets the scale only when two \
                     or more photos show it: left out",
                    object.name()
                ));
            }
            let why = if search.single_photo.is_empty() { "none found" } else { "seen in one photo only" };
            ScaleCue::left_out(kind, f64::NAN, f64::NAN, why)
        }
        [one] => ScaleCue::new(kind, one.scale, one.scale_rel_std.hypot(FIDUCIAL_REL_STD), describe(one)),
        many => {
            let cues: Vec<ScaleCue> = many
                .iter()
                .map(|s| ScaleCue::new(kind, s.scale, s.scale_rel_std.hypot(FIDUCIAL_REL_STD), describe(s)))
                .collect();
            let ids: Vec<usize> = (0..cues.len()).collect();
            let (mean, sd, chi2) = weighted(&cues, &ids);
            let all: Vec<String> = many.iter().map(describe).collect();
            if chi2 > chi2_limit(cues.len()) {
                warnings.push(format!(
                    "{} objects of known size disagree on the scale ({}): which is which is unclear; left out",
                    many.len(),
                    all.join("; ")
                ));
                ScaleCue::left_out(kind, mean.exp(), sd, format!("{} objects that disagree", many.len()))
            } else {
                ScaleCue::new(kind, mean.exp(), sd, all.join("; "))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cue(kind: CueKind, factor: f64, rel_std: f64) -> ScaleCue {
        ScaleCue::new(kind, factor, rel_std, "")
    }

    #[test]
    fn agreeing_cues_fuse_by_their_variances() {
        let f = fuse(vec![cue(CueKind::Gps, 1.10, 0.10), cue(CueKind::CameraHeight, 1.0, 0.05)]);
        // Weights 1/0.01 and 1/0.0025: 0.2 and 0.8 of the log mean.
        let expected = (0.2 * 1.10f64.ln() + 0.8 * 1.0f64.ln()).exp();
        assert!((f.factor - expected).abs() < 1e-12, "{}", f.factor);
        assert!((f.rel_std - (1.0f64 / (100.0 + 400.0)).sqrt()).abs() < 1e-12);
        assert_eq!(f.source, ScaleSource::CameraHeight);
        assert!((f.cues[1].weight - 0.8).abs() < 1e-12 && f.warnings.is_empty() && f.widened_by == 1.0);
    }

    #[test]
    fn one_wrong_cue_of_three_is_left_out_and_two_disagreeing_cues_widen_the_spread() {
        let f = fuse(vec![
            cue(CueKind::Marker, 1.6, 0.01),
            cue(CueKind::Gps, 1.02, 0.06),
            cue(CueKind::CameraHeight, 0.98, 0.07),
        ]);
        assert!(!f.cues[0].used && f.cues[1].used && f.cues[2].used, "{:?}", f.cues);
        assert!((f.factor - 1.0).abs() < 0.03 && f.source == ScaleSource::Gps, "{f:?}");
        assert_eq!(f.warnings.len(), 2, "{:?}", f.warnings);

        let f = fuse(vec![cue(CueKind::Gps, 2.0, 0.05), cue(CueKind::CameraHeight, 1.0, 0.05)]);
        assert!(f.cues.iter().all(|c| c.used));
        // χ² = (ln 2)² / (2 · 0.05²) = 96: widened by √96 ≈ 9.8, so the interval reaches both cues.
        assert!((f.widened_by - 96.09f64.sqrt()).abs() < 0.01, "{}", f.widened_by);
        let half_width = 1.96 * f.rel_std;
        assert!(half_width > (2.0f64 / f.factor).ln() && half_width > (f.factor / 1.0).ln());
        assert!(f.warnings.iter().any(|w| w.contains("disagree")));
    }

    #[test]
    fn the_largest_agreeing_group_sets_the_scale_when_no_single_cue_explains_the_disagreement() {
        // As measured on a benchmark capture: a marker, a false sheet, GPS and the camera height, where only
        // the marker and the camera height agree.
        let f = fuse(vec![
            cue(CueKind::Marker, 1.0, 0.0107),
            cue(CueKind::Gps, 1.534, 0.109),
            cue(CueKind::Object, 2.631, 0.016),
            cue(CueKind::CameraHeight, 0.876, 0.073),
        ]);
        let used: Vec<bool> = f.cues.iter().map(|c| c.used).collect();
        assert_eq!(used, [true, false, false, true], "{:?}", f.warnings);
        // The pair's own mean, its spread widened by its own Birge ratio (√χ² for two).
        let (mean, sd, chi2) = weighted(&f.cues, &[0, 3]);
        assert!((f.factor - mean.exp()).abs() < 1e-12, "{f:?}");
        assert!((f.rel_std - sd * chi2.sqrt().max(1.0)).abs() < 1e-12, "{f:?}");
        assert_eq!(f.warnings.iter().filter(|w| w.contains("left out")).count(), 2, "{:?}", f.warnings);
        // Two pairs that agree within and not across: no group is largest, so every cue stays, widened.
        let f = fuse(vec![
            cue(CueKind::Marker, 1.0, 0.01),
            cue(CueKind::Object, 1.01, 0.01),
            cue(CueKind::Gps, 1.5, 0.05),
            cue(CueKind::CameraHeight, 1.55, 0.05),
        ]);
        assert!(f.cues.iter().all(|c| c.used) && f.widened_by > 3.0, "{f:?}");
        // Three that disagree pairwise (a false sheet, GPS, the camera height): all kept, and the 95 %
        // interval reaches each of them.
        let f = fuse(vec![
            cue(CueKind::Gps, 1.0, 0.05),
            cue(CueKind::Object, 1.715, 0.016),
            cue(CueKind::CameraHeight, 0.571, 0.073),
        ]);
        assert!(f.cues.iter().all(|c| c.used), "{f:?}");
        for c in &f.cues {
            assert!((c.factor / f.factor).ln().abs() <= Z95 * f.rel_std * (1.0 + 1e-12), "{c:?} {f:?}");
        }
        // Three of four agree: the fourth is left out.
        let f = fuse(vec![
            cue(CueKind::Marker, 1.0, 0.01),
            cue(CueKind::Object, 1.01, 0.02),
            cue(CueKind::Gps, 1.05, 0.06),
            cue(CueKind::CameraHeight, 1.6, 0.05),
        ]);
        let used: Vec<bool> = f.cues.iter().map(|c| c.used).collect();
        assert_eq!(used, [true, true, true, false], "{:?}", f.warnings);
    }

    #[test]
    fn no_cue_leaves_model_units_and_a_bad_estimate_is_not_used() {
        let f = fuse(vec![cue(CueKind::Gps, f64::NAN, 0.1)]);
        assert_eq!(f.source, ScaleSource::None);
        assert!(!f.cues[0].used && f.factor == 1.0);
    }

    fn sighting(scale: f64, rel_std: f64, photos: usize) -> ObjectSighting {
        ObjectSighting {
            kind: heapscan_sfm::sheet::FlatObject::A4,
            photos: (1..=photos).map(|k| format!("IMG_{k:04}.jpg")).collect(),
            corners: [[0.0; 3]; 4],
            sides: [0.21 / scale, 0.297 / scale],
            scale,
            scale_rel_std: rel_std,
            height_above_ground: Some(0.0),
        }
    }

    #[test]
    fn an_object_in_one_photo_or_two_that_disagree_are_left_out_with_a_warning() {
        use heapscan_sfm::sheet::FlatObject;
        let mut w = Vec::new();
        let one = ObjectSearch { sightings: vec![sighting(1.3, 0.01, 4)], single_photo: Vec::new() };
        let c = object_cue(&one, &mut w);
        assert!(
            c.used && c.factor == 1.3 && c.detail.starts_with("A4 sheet in 4 photos") && w.is_empty(),
            "{c:?}"
        );
        // The model's own distortion beside the corners' spread.
        assert!((c.rel_std - 0.01f64.hypot(FIDUCIAL_REL_STD)).abs() < 1e-12, "{c:?}");

        let single = ObjectSearch {
            sightings: Vec::new(),
            single_photo: vec![("IMG_0005.jpg".into(), FlatObject::A4)],
        };
        let c = object_cue(&single, &mut w);
        assert!(!c.used && w.len() == 1 && w[0].starts_with("IMG_0005.jpg: an A4 sheet"), "{c:?} {w:?}");

        w.clear();
        let agree =
            ObjectSearch { sightings: vec![sighting(1.30, 0.01, 4), sighting(1.31, 0.01, 3)], ..one.clone() };
        let c = object_cue(&agree, &mut w);
        assert!(c.used && (c.factor - (1.30f64 * 1.31).sqrt()).abs() < 1e-9 && w.is_empty(), "{c:?}");
        let two = ObjectSearch { sightings: vec![sighting(1.3, 0.01, 4), sighting(1.6, 0.01, 3)], ..one };
        let c = object_cue(&two, &mut w);
        assert!(!c.used && w.len() == 1 && w[0].contains("2 objects of known size disagree"), "{c:?} {w:?}");
    }
}
