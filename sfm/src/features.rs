//! SIFT keypoints and descriptors (OpenCV), with the RootSIFT mapping and an optional detection mask.

use nalgebra::Point2;
use opencv::core::{self as cv, Mat, Vector};
use opencv::prelude::*;

pub use crate::affine_simulation::TiltDirections;
use crate::affine_simulation::{simulated_views, warp};
use crate::error::{Error, Result};

/// Length of a SIFT descriptor.
pub const DESCRIPTOR_LEN: usize = 128;

/// Options of feature extraction.
#[derive(Debug, Clone)]
pub struct FeatureOptions {
    /// Most keypoints kept per image, strongest first (COLMAP: 8192).
    pub max_features: usize,
    /// Apply RootSIFT (L1-normalise, square root), which matches better under Euclidean distance.
    pub root_sift: bool,
    /// SIFT contrast threshold (OpenCV's default 0.04; lower finds more keypoints in weak texture).
    pub contrast_threshold: f64,
    /// SIFT edge threshold (10 as in Lowe's paper).
    pub edge_threshold: f64,
    /// Scale levels per octave (3 as in Lowe's paper).
    pub octave_layers: u32,
    /// Affine simulation (ASIFT): SIFT also runs on the image tilted by √2^k, k = `affine_min_tilt..=this`,
    /// so that ground seen obliquely from views 25–45° apart still matches; its keypoints join the plain ones.
    /// 0 runs plain SIFT only.
    pub affine_max_tilt: u32,
    /// Smallest k of the simulated tilts √2^k (2: tilt 2 only, with `affine_max_tilt` 2; past
    /// `affine_max_tilt`, that tilt alone). Tilt √2 views add
    /// keypoints close to the plain ones: on the fixtures that need the simulation, tilts √2 and 2 with 2,048
    /// keypoints each gave 0.03–0.05° of rotation error, tilt 2 alone with 4,096 0.007–0.016°, and faster.
    pub affine_min_tilt: u32,
    /// Which directions the simulated tilts compress (rows: one view per tilt, for photos taken around a heap).
    pub affine_directions: TiltDirections,
    /// Most keypoints kept per simulated view, strongest first.
    pub affine_view_features: usize,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self {
            max_features: 8192,
            root_sift: true,
            contrast_threshold: 0.02,
            edge_threshold: 10.0,
            octave_layers: 3,
            affine_max_tilt: 0,
            affine_min_tilt: 2,
            affine_directions: TiltDirections::Rows,
            affine_view_features: 4096,
        }
    }
}

impl FeatureOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if self.max_features < 8 || self.max_features > 1 << 20 {
            return Err(Error::option("max_features", "must be in 8..=1048576"));
        }
        if self.affine_view_features < 8 || self.affine_view_features > 1 << 20 {
            return Err(Error::option("affine_view_features", "must be in 8..=1048576"));
        }
        if !(self.contrast_threshold > 0.0 && self.contrast_threshold < 1.0) {
            return Err(Error::option("contrast_threshold", "must be in (0, 1)"));
        }
        if !(self.edge_threshold.is_finite()
            && self.edge_threshold > 1.0
            && (1..=8).contains(&self.octave_layers))
        {
            return Err(Error::option("edge_threshold/octave_layers", "edge > 1, layers in 1..=8"));
        }
        if self.affine_max_tilt > 5 {
            return Err(Error::option("affine_max_tilt", "must be in 0..=5"));
        }
        if !(1..=5).contains(&self.affine_min_tilt) {
            return Err(Error::option("affine_min_tilt", "must be in 1..=5"));
        }
        Ok(())
    }
}

/// One keypoint in heapscan's pixel convention (centre of the top-left pixel at (0, 0), as OpenCV).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Column (px).
    pub x: f32,
    /// Row (px).
    pub y: f32,
    /// Diameter of the meaningful neighbourhood (px).
    pub size: f32,
    /// Orientation (degrees).
    pub angle: f32,
}

/// The features of one image.
#[derive(Debug, Clone, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, `DESCRIPTOR_LEN` per keypoint, each of unit Euclidean length.
    pub descriptors: Vec<f32>,
}

impl Features {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Appends another set's keypoints and descriptors after these (indices of these stay valid).
    pub fn extend(&mut self, other: Features) {
        self.keypoints.extend(other.keypoints);
        self.descriptors.extend(other.descriptors);
    }

    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
    }
}

/// Detects SIFT features in a grey image; `mask` (same size, true = search here) limits where. With
/// `options.affine_max_tilt > 0` the keypoints of the simulated tilted views follow the plain ones.
///
/// # Errors
/// [`Error::Option`] for bad options or a mask of the wrong size; [`Error::OpenCv`] when OpenCV fails.
pub fn detect(
    gray: &[u8],
    width: u32,
    height: u32,
    mask: Option<&[bool]>,
    options: &FeatureOptions,
) -> Result<Features> {
    let (image, mask_mat) = wrap(gray, width, height, mask, options)?;
    let mut out = Features::default();
    let sift = sift_view(&image, &mask_mat, options.max_features, options)?;
    add(&mut out, &sift, mask, (width, height), options.root_sift, |p| p)?;
    if options.affine_max_tilt > 0 {
        out.extend(tilted(&image, &mask_mat, mask, (width, height), options)?);
    }
    Ok(out)
}

/// Detects SIFT features in the simulated tilted views of a grey image only (`options.affine_max_tilt`,
/// `options.affine_directions`), in photo pixels: what [`detect`] adds to the plain keypoints.
///
/// # Errors
/// As [`detect`].
pub fn detect_tilted(
    gray: &[u8],
    width: u32,
    height: u32,
    mask: Option<&[bool]>,
    options: &FeatureOptions,
) -> Result<Features> {
    let (image, mask_mat) = wrap(gray, width, height, mask, options)?;
    tilted(&image, &mask_mat, mask, (width, height), options)
}

fn tilted(
    image: &Mat,
    mask_mat: &Mat,
    mask: Option<&[bool]>,
    size: (u32, u32),
    options: &FeatureOptions,
) -> Result<Features> {
    let mut out = Features::default();
    for view in simulated_views(options.affine_min_tilt, options.affine_max_tilt, options.affine_directions) {
        let warped = warp(image, mask_mat, &view)?;
        let sift = sift_view(&warped.image, &warped.mask, options.affine_view_features, options)?;
        add(&mut out, &sift, mask, size, options.root_sift, |p| warped.to_photo(p))?;
    }
    Ok(out)
}

/// Checks the options and sizes and wraps the image and mask (255 = search) as OpenCV matrices.
fn wrap(
    gray: &[u8],
    width: u32,
    height: u32,
    mask: Option<&[bool]>,
    options: &FeatureOptions,
) -> Result<(Mat, Mat)> {
    options.validate()?;
    let n = width as usize * height as usize;
    if gray.len() != n {
        return Err(Error::option("image", format!("{} bytes for {width}x{height}", gray.len())));
    }
    if let Some(m) = mask.filter(|m| m.len() != n) {
        return Err(Error::option("mask", format!("{} pixels for a {width}x{height} image", m.len())));
    }
    let mask_bytes: Vec<u8> = match mask {
        Some(m) => m.iter().map(|&b| if b { 255 } else { 0 }).collect(),
        None => vec![255; n],
    };
    let as_mat = |bytes: &[u8], what: &'static str| {
        Mat::new_rows_cols_with_data(height as i32, width as i32, bytes)
            .and_then(|m| m.try_clone())
            .map_err(Error::opencv(what))
    };
    Ok((as_mat(gray, "wrap image")?, as_mat(&mask_bytes, "wrap mask")?))
}

/// Keypoints and descriptors that OpenCV's SIFT finds in one (plain or simulated) view.
struct ViewFeatures {
    keypoints: Vector<cv::KeyPoint>,
    descriptors: Mat,
}

fn sift_view(image: &Mat, mask: &Mat, max_features: usize, options: &FeatureOptions) -> Result<ViewFeatures> {
    let mut sift = opencv::features2d::SIFT::create(
        max_features as i32,
        options.octave_layers as i32,
        options.contrast_threshold,
        options.edge_threshold,
        1.6,
    )
    .map_err(Error::opencv("SIFT::create"))?;
    let mut keypoints = Vector::<cv::KeyPoint>::new();
    let mut descriptors = Mat::default();
    sift.detect_and_compute(image, mask, &mut keypoints, &mut descriptors, false)
        .map_err(Error::opencv("SIFT detect_and_compute"))?;
    Ok(ViewFeatures { keypoints, descriptors })
}

/// Appends one view's features to `out`, each keypoint mapped to photo pixels by `to_photo`; keypoints that
/// land outside the photo's mask (a warped view's border) are left out.
fn add(
    out: &mut Features,
    view: &ViewFeatures,
    mask: Option<&[bool]>,
    (width, height): (u32, u32),
    root_sift: bool,
    to_photo: impl Fn(Point2<f64>) -> Point2<f64>,
) -> Result<()> {
    if view.keypoints.is_empty() {
        return Ok(());
    }
    let raw: &[f32] = view.descriptors.data_typed().map_err(Error::opencv("SIFT descriptors"))?;
    if raw.len() != view.keypoints.len() * DESCRIPTOR_LEN {
        return Err(Error::OpenCv {
            context: "SIFT descriptors",
            message: "unexpected descriptor size".into(),
        });
    }
    let inside = |x: f64, y: f64| {
        let (u, v) = (x.round(), y.round());
        u >= 0.0
            && v >= 0.0
            && u < f64::from(width)
            && v < f64::from(height)
            && mask.is_none_or(|m| m[v as usize * width as usize + u as usize])
    };
    out.keypoints.reserve(view.keypoints.len());
    out.descriptors.reserve(raw.len());
    for (kp, d) in view.keypoints.iter().zip(raw.chunks_exact(DESCRIPTOR_LEN)) {
        let p = to_photo(Point2::new(f64::from(kp.pt().x), f64::from(kp.pt().y)));
        if !inside(p.x, p.y) {
            continue;
        }
        out.keypoints.push(Keypoint { x: p.x as f32, y: p.y as f32, size: kp.size(), angle: kp.angle() });
        let start = out.descriptors.len();
        out.descriptors.extend_from_slice(d);
        normalise(&mut out.descriptors[start..], root_sift);
    }
    Ok(())
}

/// Normalises a descriptor to unit length, through RootSIFT when asked.
fn normalise(d: &mut [f32], root_sift: bool) {
    if root_sift {
        let l1: f32 = d.iter().map(|x| x.abs()).sum();
        if l1 > 0.0 {
            d.iter_mut().for_each(|x| *x = (x.abs() / l1).sqrt());
        }
    } else {
        let l2 = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        if l2 > 0.0 {
            d.iter_mut().for_each(|x| *x /= l2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Centres and sizes (px) of the blobs of [`blobs`].
    const BLOBS: [(f32, f32, f32); 4] =
        [(40.0, 50.0, 6.0), (120.0, 70.0, 9.0), (90.0, 130.0, 5.0), (170.0, 150.0, 7.0)];

    /// A grey image of smooth blobs that SIFT finds.
    fn blobs(width: u32, height: u32) -> Vec<u8> {
        (0..width * height)
            .map(|k| {
                let (x, y) = ((k % width) as f64, (k / width) as f64);
                let v: f64 = BLOBS
                    .iter()
                    .map(|&(cx, cy, s)| {
                        let (cx, cy, s) = (f64::from(cx), f64::from(cy), f64::from(s));
                        (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp()
                    })
                    .sum();
                (40.0 + 200.0 * v.min(1.0)) as u8
            })
            .collect()
    }

    /// Distance (px) from each blob centre to its nearest keypoint.
    fn blob_distances(f: &Features) -> Vec<f32> {
        BLOBS
            .iter()
            .map(|&(cx, cy, _)| {
                f.keypoints
                    .iter()
                    .map(|k| ((k.x - cx).powi(2) + (k.y - cy).powi(2)).sqrt())
                    .fold(f32::INFINITY, f32::min)
            })
            .collect()
    }

    #[test]
    fn blobs_are_found_where_they_are_and_descriptors_are_unit() {
        let (w, h) = (220, 200);
        let f = detect(&blobs(w, h), w, h, None, &FeatureOptions::default()).unwrap();
        assert!(f.len() >= 4, "{} keypoints", f.len());
        let d = blob_distances(&f);
        assert!(d.iter().all(|&d| d < 1.5), "nearest keypoints to the blobs: {d:?} px");
        for i in 0..f.len() {
            let n: f32 = f.descriptor(i).iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4);
        }
    }

    #[test]
    fn keypoints_of_the_tilted_view_land_on_the_blobs_in_photo_pixels() {
        let (w, h) = (220, 200);
        let options = FeatureOptions { affine_max_tilt: 2, ..FeatureOptions::default() };
        let tilted = detect_tilted(&blobs(w, h), w, h, None, &options).unwrap();
        assert!(tilted.len() >= 4, "{} keypoints", tilted.len());
        // Compressed by 2 along x, a blob centre maps back to within a view pixel (2 photo pixels).
        let d = blob_distances(&tilted);
        assert!(d.iter().all(|&d| d < 2.0), "nearest tilted keypoints to the blobs: {d:?} px");
        // `detect` returns the plain keypoints first, then these.
        let both = detect(&blobs(w, h), w, h, None, &options).unwrap();
        let plain = detect(&blobs(w, h), w, h, None, &FeatureOptions::default()).unwrap();
        assert_eq!(both.len(), plain.len() + tilted.len());
        assert_eq!(both.keypoints[..plain.len()], plain.keypoints[..]);
    }

    #[test]
    fn mask_limits_detection_and_wrong_sizes_are_errors() {
        let (w, h) = (220, 200);
        let img = blobs(w, h);
        let mask: Vec<bool> = (0..w * h).map(|k| k % w < 80).collect();
        let f = detect(&img, w, h, Some(&mask), &FeatureOptions::default()).unwrap();
        assert!(!f.is_empty());
        assert!(f.keypoints.iter().all(|k| k.x.round() < 80.0), "keypoints outside the mask");
        assert!(detect(&img, w, h, Some(&mask[1..]), &FeatureOptions::default()).is_err());
        assert!(detect(&img[1..], w, h, None, &FeatureOptions::default()).is_err());
    }
}
