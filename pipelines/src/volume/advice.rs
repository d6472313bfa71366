//! What a person should be told about a capture: where around the heap photos are missing, which photos did not
//! register, and how sure the scale is.

use heapscan_meshvol::Coverage;
use heapscan_sfm::ScaleSource;

/// Photos spread over less than this around the heap leave its far side to the surface's guess (degrees of the
/// largest empty sector).
pub const MAX_EMPTY_SECTOR_DEG: f64 = 200.0;
/// A share of the volume on the side no photo saw past which the report asks for photos of that side.
pub const MAX_HIDDEN_SHARE: f64 = 0.15;
/// Neighbouring photos farther apart than this (degrees around the heap) overlap too little.
pub const MAX_STEP_DEG: f64 = 50.0;

/// What gives a capture without marker or GPS a metric scale.
pub const NO_SCALE: &str = "no metric scale (no marker found, too little GPS, no camera height above the ground): \
                            the volume is in cubed model units; place a printed marker of known side \
                            (--marker-size) or use photos with GPS";

/// The advice for a measured heap: `coverage` of the registered photos (named in `names`, in its order), the
/// share of the volume on the side none saw, the photos that did not register, and the scale. `spread` is the
/// volume's relative standard deviation from the scale and from the completion: the larger one's advice comes
/// first, as what narrows the interval most. A heap `against_wall` has no far side to photograph.
pub(crate) fn advice(
    coverage: Option<&Coverage>,
    names: &[String],
    hidden_share: f64,
    unregistered: &[String],
    scale: ScaleSource,
    spread: [f64; 2],
    against_wall: bool,
) -> Vec<String> {
    let [scale_rel_std, completion_rel_std] = spread;
    let mut advice = Vec::new();
    let name = |k: usize| names.get(k).cloned().unwrap_or_default();
    if let Some(c) = coverage {
        if against_wall && hidden_share > MAX_HIDDEN_SHARE {
            advice.push(format!(
                "the heap stands against a wall, so its back cannot be photographed: {:.0} % of the volume lies \
                 where none looked (completed up to the wall); for a closer figure add photos from higher up, \
                 looking over the heap towards the wall",
                100.0 * hidden_share
            ));
        } else if !against_wall
            && (c.largest_gap_deg > MAX_EMPTY_SECTOR_DEG || hidden_share > MAX_HIDDEN_SHARE)
        {
            advice.push(format!(
                "the photos cover {:.0}° around the heap and {:.0} % of the volume lies where none looked (completed \
                 from what was seen); for a closer figure add photos from the side facing azimuth {:.0}° (between \
                 {} and {})",
                360.0 - c.largest_gap_deg,
                100.0 * hidden_share,
                c.gap_centre_deg,
                name(c.gap_between[1]),
                name(c.gap_between[0])
            ));
        }
        let mut az: Vec<(f64, usize)> = c.azimuths_deg.iter().copied().zip(0..).collect();
        az.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in az.windows(2) {
            let step = w[1].0 - w[0].0;
            if step > MAX_STEP_DEG && step < c.largest_gap_deg {
                advice.push(format!(
                    "{} and {} are {:.0}° apart around the heap: add a photo between them",
                    name(w[0].1),
                    name(w[1].1),
                    step
                ));
            }
        }
    }
    if !unregistered.is_empty() {
        advice.push(format!(
            "{} did not register: retake them overlapping their neighbours by more than half",
            unregistered.join(", ")
        ));
    }
    let from = match scale {
        ScaleSource::Gps => Some("phone GPS"),
        ScaleSource::CameraHeight => Some("the camera's height above the ground (a person's typical height)"),
        ScaleSource::Marker | ScaleSource::Object | ScaleSource::None => None,
    };
    let scale_advice = match (scale, from) {
        (ScaleSource::None, _) => Some(NO_SCALE.to_string()),
        (_, Some(from)) => Some(format!(
            "the scale comes from {from} (±{:.0} % on the volume): a sheet of A4 or Letter paper laid flat on \
             the ground by the heap where most photos see it (or a printed marker, --marker-size) makes it metric \
             to a few per cent",
            100.0 * scale_rel_std
        )),
        _ => None,
    };
    if let Some(a) = scale_advice {
        // What narrows the interval most comes first.
        let at =
            if scale_rel_std > completion_rel_std || scale == ScaleSource::None { 0 } else { advice.len() };
        advice.insert(at, a);
    }
    advice
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_half_circle_asks_for_the_far_side_and_gps_says_how_sure_it_is() {
        let names: Vec<String> = (0..5).map(|k| format!("IMG_{k}")).collect();
        let c = Coverage {
            azimuths_deg: vec![0.0, 45.0, 90.0, 160.0, 180.0],
            largest_gap_deg: 180.0,
            gap_centre_deg: 270.0,
            gap_between: [4, 0],
        };
        let a = advice(Some(&c), &names, 0.3, &["IMG_9".into()], ScaleSource::Gps, [0.05, 0.1], false);
        assert!(a[0].contains("30 % of the volume") && a[0].contains("azimuth 270°"), "{a:?}");
        assert!(a[0].contains("between IMG_0 and IMG_4"), "{a:?}");
        assert!(a[1].contains("IMG_2 and IMG_3 are 70° apart"), "{a:?}");
        assert!(a[2].starts_with("IMG_9 did not register"), "{a:?}");
        assert!(a[3].contains("phone GPS (±5 %"), "{a:?}");
        assert_eq!(a.len(), 4);
        // A scale less sure than the completion: the marker is what to add first.
        let a = advice(Some(&c), &names, 0.3, &[], ScaleSource::CameraHeight, [0.2, 0.1], false);
        assert!(
            a[0].contains("camera's height") && a[0].contains("±20 %") && a[0].contains("marker"),
            "{a:?}"
        );
        // All around, registered, a marker: nothing to say.
        let c = Coverage {
            azimuths_deg: (0..8).map(|k| 45.0 * k as f64).collect(),
            largest_gap_deg: 45.0,
            gap_centre_deg: 337.5,
            gap_between: [7, 0],
        };
        assert!(advice(Some(&c), &names, 0.05, &[], ScaleSource::Marker, [0.01, 0.01], false).is_empty());
        assert_eq!(advice(None, &names, 0.0, &[], ScaleSource::None, [0.0, 0.0], false), [NO_SCALE]);
        // Against a wall, the half circle is all there is to walk: no photos from behind the wall are asked for.
        let half = Coverage {
            azimuths_deg: vec![0.0, 45.0, 90.0, 135.0, 180.0],
            largest_gap_deg: 180.0,
            gap_centre_deg: 270.0,
            gap_between: [4, 0],
        };
        let a = advice(Some(&half), &names, 0.3, &[], ScaleSource::Marker, [0.01, 0.1], true);
        assert!(a.len() == 1 && a[0].contains("against a wall") && !a[0].contains("azimuth"), "{a:?}");
    }
}
