//! Metric scale from an everyday flat object of known size lying on the ground by the heap: a sheet of A4 or
//! US Letter paper, or an ID-1 card. Our own detector on OpenCV's contours: light convex quadrilaterals with an
//! even inside against a darker surround, their corners the intersections of lines fitted to each edge's
//! sub-pixel crossings, in one winding for every photo. Two
//! photos' quadrilaterals are the same object when their corners triangulate (the four cyclic orders tried)
//! within a few pixels; a group seen in two or more registered photos is a rectangle in 3-D whose aspect
//! ratio says which object it is and whose sides give the scale. A quadrilateral seen in one photo only can
//! be measured on the ground plane, when one is given, to say that an object was seen but not often enough.

use nalgebra::{Point2, Point3, Vector2, Vector3};

use crate::error::Result;
use crate::marker::{convex_quads, gray_mat, grey_at, local_threshold, map, square_homography};
use crate::photo::Photo;
use crate::reconstruction::Reconstruction;
use crate::triangulation::{View, triangulate};

mod detect;

pub use detect::detect_light_quads;

/// Smallest object in a photo (px², area of the quadrilateral).
const MIN_AREA_PX: f64 = 120.0;
/// Largest object in a photo, as a share of the photo's area.
const MAX_AREA_SHARE: f64 = 0.05;
/// Smallest grey-level step from the object's inside to its surround.
const MIN_CONTRAST: f64 = 35.0;
/// Largest standard deviation of the grey levels inside (a sheet is even; a textured patch is not).
const MAX_INSIDE_SD: f64 = 18.0;
/// Largest reprojection error (px) of a triangulated corner.
const MAX_CORNER_ERROR_PX: f64 = 3.0;
/// Largest relative difference of a rectangle's opposite sides, and of its diagonals.
const MAX_SIDE_MISMATCH: f64 = 0.12;
/// Largest relative difference between the measured aspect ratio and the object's.
const ASPECT_TOLERANCE: f64 = 0.05;
/// An object lies on the ground when its centre is within this many of its long sides of the ground plane.
const MAX_GROUND_GAP: f64 = 1.0;
/// Floor of the scale's relative standard deviation (corner localisation on paper edges that are never quite
/// straight).
const MIN_REL_STD: f64 = 0.004;
/// The scale's relative standard deviation from an object seen in two photos only, where no spread over the
/// photos can be measured.
const TWO_VIEW_REL_STD: f64 = 0.03;

/// A flat object of known size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlatObject {
    /// ISO 216 A4 paper, 210 × 297 mm.
    A4,
    /// US Letter paper, 8.5 × 11 in.
    Letter,
    /// An ID-1 card (credit card, ISO/IEC 7810), 85.60 × 53.98 mm.
    Card,
}

/// Every object the search knows.
pub const FLAT_OBJECTS: [FlatObject; 3] = [FlatObject::A4, FlatObject::Letter, FlatObject::Card];

impl FlatObject {
    /// Short and long side (m).
    pub fn size_m(self) -> [f64; 2] {
        match self {
            FlatObject::A4 => [0.210, 0.297],
            FlatObject::Letter => [0.2159, 0.2794],
            FlatObject::Card => [0.05398, 0.0856],
        }
    }

    /// Long side over short side.
    pub fn aspect(self) -> f64 {
        let [w, l] = self.size_m();
        l / w
    }

    /// In words.
    pub fn name(self) -> &'static str {
        match self {
            FlatObject::A4 => "A4 sheet",
            FlatObject::Letter => "Letter sheet",
            FlatObject::Card => "card",
        }
    }
}

/// A light quadrilateral in one photo: corners (px) in one winding (negative signed area in image coordinates).
pub type Quad = [Point2<f64>; 4];

/// One object found in two or more registered photos.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ObjectSighting {
    /// Which object its aspect ratio says it is.
    pub kind: FlatObject,
    /// Names of the photos it was found in.
    pub photos: Vec<String>,
    /// Its corners in the model.
    pub corners: [[f64; 3]; 4],
    /// Short and long side in model units.
    pub sides: [f64; 2],
    /// Factor that gives the sides their true length (metres per model unit).
    pub scale: f64,
    /// Relative standard deviation of the factor: the larger of the four sides' spread and a jackknife over
    /// the photos (each left out in turn), [`TWO_VIEW_REL_STD`] for two photos.
    pub scale_rel_std: f64,
    /// Height of its centre above the ground plane (model units), when a plane was given.
    pub height_above_ground: Option<f64>,
}

/// What [`find_objects`] found.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ObjectSearch {
    /// Objects seen in two or more photos, on the ground, of a known kind; most photos first.
    pub sightings: Vec<ObjectSighting>,
    /// Objects of a known kind seen in one photo only (measured on the ground plane): photo name and kind.
    pub single_photo: Vec<(String, FlatObject)>,
}

/// A ground plane `normal · p = offset` in the model frame.
#[derive(Debug, Clone, Copy)]
pub struct GroundPlane {
    /// Unit normal, pointing up.
    pub normal: Vector3<f64>,
    /// Offset.
    pub offset: f64,
}

/// One detection: the image index and its corners.
struct Detection {
    image: usize,
    quad: Quad,
}

fn view_of(rec: &Reconstruction, image: usize, px: &Point2<f64>) -> Option<View> {
    let im = &rec.images[image];
    let normalised: Vector2<f64> = rec.cameras[im.camera].unproject(px);
    Some(View { cam_from_world: im.cam_from_world?, normalised })
}

fn reprojection_error(rec: &Reconstruction, image: usize, x: &Point3<f64>, px: &Point2<f64>) -> f64 {
    let im = &rec.images[image];
    im.cam_from_world
        .and_then(|pose| rec.cameras[im.camera].project(&(pose * x)))
        .map_or(f64::INFINITY, |p| (p - px).norm())
}

/// Triangulates corner `k` of every detection in `group` (each with its shift), dropping the worst view while
/// one is off by more than the threshold; `None` when fewer than two views agree.
fn triangulate_corner(
    rec: &Reconstruction,
    dets: &[Detection],
    group: &[(usize, usize)],
    k: usize,
) -> Option<Point3<f64>> {
    let mut used: Vec<(usize, usize)> = group.to_vec();
    loop {
        let views: Vec<View> = used
            .iter()
            .filter_map(|&(d, s)| view_of(rec, dets[d].image, &dets[d].quad[(k + s) % 4]))
            .collect();
        let x = triangulate(&views)?;
        let errors: Vec<f64> = used
            .iter()
            .map(|&(d, s)| reprojection_error(rec, dets[d].image, &x, &dets[d].quad[(k + s) % 4]))
            .collect();
        let (worst, e) =
            errors.iter().copied().enumerate().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap_or((0, 0.0));
        if e <= MAX_CORNER_ERROR_PX {
            return Some(x);
        }
        if used.len() <= 2 {
            return None;
        }
        used.remove(worst);
    }
}

/// The shift of `b`'s corners that best matches `a`'s, when all four triangulate within the threshold.
fn match_shift(rec: &Reconstruction, a: &Detection, b: &Detection) -> Option<usize> {
    (0..4)
        .filter_map(|s| {
            let mut worst = 0.0f64;
            for k in 0..4 {
                let (pa, pb) = (&a.quad[k], &b.quad[(k + s) % 4]);
                let x = triangulate(&[view_of(rec, a.image, pa)?, view_of(rec, b.image, pb)?])?;
                worst = worst
                    .max(reprojection_error(rec, a.image, &x, pa))
                    .max(reprojection_error(rec, b.image, &x, pb));
            }
            (worst <= MAX_CORNER_ERROR_PX).then_some((s, worst))
        })
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .map(|(s, _)| s)
}

/// The kind whose aspect ratio matches `aspect` best, within the tolerance.
fn kind_of(aspect: f64, kinds: &[FlatObject]) -> Option<FlatObject> {
    kinds
        .iter()
        .copied()
        .map(|k| (k, (aspect / k.aspect() - 1.0).abs()))
        .filter(|(_, e)| *e <= ASPECT_TOLERANCE)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

/// Sides of a quadrilateral in 3-D when it is a rectangle: `[short, long]` and which side index starts a long
/// side (0 or 1); `None` when opposite sides or the diagonals differ too much.
fn rectangle_sides(c: &[Point3<f64>; 4]) -> Option<([f64; 2], usize)> {
    let side = |k: usize| (c[(k + 1) % 4] - c[k]).norm();
    let (a, b) = ((side(0) + side(2)) / 2.0, (side(1) + side(3)) / 2.0);
    let rel = |x: f64, y: f64| (x - y).abs() / x.max(y).max(f64::MIN_POSITIVE);
    let (d0, d1) = ((c[2] - c[0]).norm(), (c[3] - c[1]).norm());
    if rel(side(0), side(2)) > MAX_SIDE_MISMATCH
        || rel(side(1), side(3)) > MAX_SIDE_MISMATCH
        || rel(d0, d1) > MAX_SIDE_MISMATCH
    {
        return None;
    }
    Some(if a >= b { ([b, a], 0) } else { ([a, b], 1) })
}

/// The scale from a rectangle's four sides against the object's: their factors' mean and the relative
/// standard error of that mean.
fn scale_of(c: &[Point3<f64>; 4], kind: FlatObject, long_first: usize) -> (f64, f64) {
    let [w, l] = kind.size_m();
    let factors: Vec<f64> = (0..4)
        .map(|k| {
            let truth = if k % 2 == long_first { l } else { w };
            truth / (c[(k + 1) % 4] - c[k]).norm()
        })
        .collect();
    let mean = factors.iter().sum::<f64>() / 4.0;
    let sd = (factors.iter().map(|f| (f - mean).powi(2)).sum::<f64>() / 3.0).sqrt();
    (mean, (sd / 2.0 / mean).max(MIN_REL_STD))
}

/// Where the ray through `px` of photo `image` meets the ground plane.
fn on_ground(rec: &Reconstruction, image: usize, px: &Point2<f64>, g: &GroundPlane) -> Option<Point3<f64>> {
    let im = &rec.images[image];
    let pose = im.cam_from_world?;
    let n = rec.cameras[im.camera].unproject(px);
    let dir = pose.rotation.inverse() * Vector3::new(n.x, n.y, 1.0);
    let origin = im.centre()?;
    let denom = g.normal.dot(&dir);
    if denom.abs() < 1e-9 {
        return None;
    }
    let t = (g.offset - g.normal.dot(&origin.coords)) / denom;
    (t > 0.0).then(|| origin + dir * t)
}

/// Finds objects of the given kinds in the registered photos and measures them; with a ground plane, only
/// objects lying on it count, and objects seen in a single photo are reported.
///
/// # Errors
/// [`crate::Error::OpenCv`] when OpenCV fails.
pub fn find_objects(
    rec: &Reconstruction,
    photos: &[Photo],
    kinds: &[FlatObject],
    ground: Option<&GroundPlane>,
) -> Result<ObjectSearch> {
    let mut dets = Vec::new();
    for (image, (im, photo)) in rec.images.iter().zip(photos).enumerate() {
        if im.is_registered() {
            for quad in detect_light_quads(&photo.gray, photo.width, photo.height)? {
                dets.push(Detection { image, quad });
            }
        }
    }
    // Groups: each detection joins the first group holding a detection of another photo it matches.
    let mut group_of: Vec<Option<usize>> = vec![None; dets.len()];
    let mut groups: Vec<Vec<(usize, usize)>> = Vec::new();
    for d in 0..dets.len() {
        let mut joined = None;
        'search: for (g, members) in groups.iter().enumerate() {
            for &(m, shift) in members {
                if dets[m].image == dets[d].image {
                    continue;
                }
                if let Some(s) = match_shift(rec, &dets[m], &dets[d]) {
                    joined = Some((g, (shift + s) % 4));
                    break 'search;
                }
            }
        }
        match joined {
            Some((g, shift)) if !groups[g].iter().any(|&(m, _)| dets[m].image == dets[d].image) => {
                groups[g].push((d, shift));
                group_of[d] = Some(g);
            }
            Some(_) => {}
            None => {
                group_of[d] = Some(groups.len());
                groups.push(vec![(d, 0)]);
            }
        }
    }
    let mut search = ObjectSearch::default();
    for members in &groups {
        if members.len() < 2 {
            // Seen once: measured on the ground plane, to tell the user.
            let (d, _) = members[0];
            if let Some(g) = ground {
                let c: Option<Vec<Point3<f64>>> =
                    dets[d].quad.iter().map(|px| on_ground(rec, dets[d].image, px, g)).collect();
                if let Some(c) = c.and_then(|c| <[Point3<f64>; 4]>::try_from(c).ok())
                    && let Some(([w, l], _)) = rectangle_sides(&c)
                    && let Some(kind) = kind_of(l / w, kinds)
                {
                    search.single_photo.push((rec.images[dets[d].image].name.clone(), kind));
                }
            }
            continue;
        }
        let corners_of = |members: &[(usize, usize)]| {
            let c: Option<Vec<Point3<f64>>> =
                (0..4).map(|k| triangulate_corner(rec, &dets, members, k)).collect();
            c.and_then(|c| <[Point3<f64>; 4]>::try_from(c).ok())
        };
        let Some(c) = corners_of(members) else { continue };
        let Some((sides, long_first)) = rectangle_sides(&c) else { continue };
        let Some(kind) = kind_of(sides[1] / sides[0], kinds) else { continue };
        let centre = Point3::from((c[0].coords + c[1].coords + c[2].coords + c[3].coords) / 4.0);
        let height_above_ground = ground.map(|g| g.normal.dot(&centre.coords) - g.offset);
        if height_above_ground.is_some_and(|h| h.abs() > MAX_GROUND_GAP * sides[1]) {
            continue;
        }
        let (scale, sides_rel_std) = scale_of(&c, kind, long_first);
        // Jackknife over the photos: the spread of the scale with each photo left out in turn.
        let spread = if members.len() >= 3 {
            let left_out: Vec<f64> = (0..members.len())
                .filter_map(|v| {
                    let rest: Vec<(usize, usize)> =
                        members.iter().enumerate().filter(|(i, _)| *i != v).map(|(_, m)| *m).collect();
                    let c = corners_of(&rest)?;
                    let (_, first) = rectangle_sides(&c)?;
                    Some(scale_of(&c, kind, first).0)
                })
                .collect();
            let n = left_out.len() as f64;
            if n >= 2.0 {
                let mean = left_out.iter().sum::<f64>() / n;
                ((n - 1.0) / n * left_out.iter().map(|s| (s - mean).powi(2)).sum::<f64>()).sqrt() / scale
            } else {
                TWO_VIEW_REL_STD
            }
        } else {
            TWO_VIEW_REL_STD
        };
        let scale_rel_std = sides_rel_std.max(spread);
        let mut names: Vec<String> =
            members.iter().map(|&(d, _)| rec.images[dets[d].image].name.clone()).collect();
        names.sort();
        search.sightings.push(ObjectSighting {
            kind,
            photos: names,
            corners: c.map(|p| p.coords.into()),
            sides,
            scale,
            scale_rel_std,
            height_above_ground,
        });
    }
    search.sightings.sort_by_key(|s| std::cmp::Reverse(s.photos.len()));
    Ok(search)
}

#[cfg(test)]
mod tests {
    use super::detect::*;
    use super::*;

    #[test]
    fn aspect_ratios_name_the_object_and_a_square_is_none() {
        assert_eq!(kind_of(297.0 / 210.0, &FLAT_OBJECTS), Some(FlatObject::A4));
        assert_eq!(kind_of(11.0 / 8.5, &FLAT_OBJECTS), Some(FlatObject::Letter));
        assert_eq!(kind_of(85.6 / 53.98, &FLAT_OBJECTS), Some(FlatObject::Card));
        assert_eq!(kind_of(1.0, &FLAT_OBJECTS), None);
        assert_eq!(kind_of(297.0 / 210.0, &[FlatObject::Card]), None);
    }

    #[test]
    fn a_rectangle_gives_its_scale_and_a_trapezium_is_refused() {
        // An A4 sheet in units of 2 mm... that is, half its size in metres: factor 2.
        let (w, l) = (0.105, 0.1485);
        let c = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(l, 0.0, 0.0),
            Point3::new(l, w, 0.0),
            Point3::new(0.0, w, 0.0),
        ];
        let (sides, long_first) = rectangle_sides(&c).unwrap();
        assert_eq!(long_first, 0);
        assert!((sides[0] - w).abs() < 1e-12 && (sides[1] - l).abs() < 1e-12);
        let (scale, rel) = scale_of(&c, FlatObject::A4, long_first);
        assert!((scale - 2.0).abs() < 1e-12 && rel == MIN_REL_STD);
        let mut t = c;
        t[2].x = 0.7 * l;
        assert!(rectangle_sides(&t).is_none());
    }

    #[test]
    fn a_drawn_sheet_is_found_with_its_corners() {
        // A light quadrilateral on a darker, lightly textured ground.
        let (w, h) = (400u32, 300u32);
        let quad = [
            Point2::new(150.0, 120.0),
            Point2::new(230.0, 115.0),
            Point2::new(238.0, 160.0),
            Point2::new(145.0, 165.0),
        ];
        let inside = |x: f64, y: f64| {
            (0..4).all(|k| {
                let (a, b) = (quad[k], quad[(k + 1) % 4]);
                (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x) >= 0.0
            })
        };
        let gray: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                if inside(x, y) { 225 } else { 80 + ((i * 7919) % 23) as u8 }
            })
            .collect();
        let found = detect_light_quads(&gray, w, h).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        // Every drawn corner found within a pixel and a half.
        for (k, c) in quad.iter().enumerate() {
            let e = found[0].iter().map(|q| (q - c).norm()).fold(f64::INFINITY, f64::min);
            assert!(e < 1.5, "corner {k}: {e} px ({found:?})");
        }
    }
}
