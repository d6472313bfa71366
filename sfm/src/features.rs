//! SIFT keypoints and descriptors (OpenCV), with the RootSIFT mapping and an optional detection mask.

use opencv::core::{self as cv, Mat, Vector};
use opencv::prelude::*;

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
    /// Affine simulation (ASIFT, OpenCV's `AffineFeature`): SIFT also runs on the image tilted by √2^k,
    /// k = 1..=this, at several rotations each, so that ground seen obliquely from views 25–45° apart still
    /// matches. 0 runs plain SIFT. `max_features` is shared among the simulated views.
    pub affine_max_tilt: u32,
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

    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
    }
}

/// Detects SIFT features in a grey image; `mask` (same size, true = search here) limits where.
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
    options.validate()?;
    let n = width as usize * height as usize;
    if gray.len() != n {
        return Err(Error::option("image", format!("{} bytes for {width}x{height}", gray.len())));
    }
    let image = Mat::new_rows_cols_with_data(height as i32, width as i32, gray)
        .and_then(|m| m.try_clone())
        .map_err(Error::opencv("wrap image"))?;
    let mask_bytes: Vec<u8>;
    let mask_mat = match mask {
        Some(m) if m.len() != n => {
            return Err(Error::option("mask", format!("{} pixels for a {width}x{height} image", m.len())));
        }
        Some(m) => {
            mask_bytes = m.iter().map(|&b| if b { 255 } else { 0 }).collect();
            Some(
                Mat::new_rows_cols_with_data(height as i32, width as i32, &mask_bytes)
                    .and_then(|m| m.try_clone())
                    .map_err(Error::opencv("wrap mask"))?,
            )
        }
        None => None,
    };
    let views = simulated_views(options.affine_max_tilt);
    let per_view = (options.max_features / views).max(8);
    let sift = opencv::features2d::SIFT::create(
        per_view as i32,
        options.octave_layers as i32,
        options.contrast_threshold,
        options.edge_threshold,
        1.6,
    )
    .map_err(Error::opencv("SIFT::create"))?;
    let mut keypoints = Vector::<cv::KeyPoint>::new();
    let mut descriptors = Mat::default();
    let no_mask = Mat::default();
    let mask_ref: &Mat = match &mask_mat {
        Some(m) => m,
        None => &no_mask,
    };
    if options.affine_max_tilt == 0 {
        let mut sift = sift;
        sift.detect_and_compute(&image, mask_ref, &mut keypoints, &mut descriptors, false)
            .map_err(Error::opencv("SIFT detect_and_compute"))?;
    } else {
        let backend: cv::Ptr<opencv::features2d::Feature2D> = sift.into();
        let mut affine = opencv::features2d::AffineFeature::create(
            &backend,
            options.affine_max_tilt as i32,
            0,
            std::f32::consts::SQRT_2,
            AFFINE_ROTATE_STEP_DEG,
        )
        .map_err(Error::opencv("AffineFeature::create"))?;
        affine
            .detect_and_compute(&image, mask_ref, &mut keypoints, &mut descriptors, false)
            .map_err(Error::opencv("AffineFeature detect_and_compute"))?;
    }
    if keypoints.is_empty() {
        return Ok(Features::default());
    }
    let raw: &[f32] = descriptors.data_typed().map_err(Error::opencv("SIFT descriptors"))?;
    if raw.len() != keypoints.len() * DESCRIPTOR_LEN {
        return Err(Error::OpenCv {
            context: "SIFT descriptors",
            message: "unexpected descriptor size".into(),
        });
    }
    // The affine simulation warps the mask with the image, so a keypoint can land just outside it: the mask
    // is applied again here, on the keypoint's pixel.
    let inside = |x: f32, y: f32| {
        mask.is_none_or(|m| {
            let (u, v) = (x.round(), y.round());
            u >= 0.0
                && v >= 0.0
                && u < width as f32
                && v < height as f32
                && m[v as usize * width as usize + u as usize]
        })
    };
    let mut out = Features {
        keypoints: Vec::with_capacity(keypoints.len()),
        descriptors: Vec::with_capacity(raw.len()),
    };
    for (kp, d) in keypoints.iter().zip(raw.chunks_exact(DESCRIPTOR_LEN)) {
        let p = kp.pt();
        if !inside(p.x, p.y) {
            continue;
        }
        out.keypoints.push(Keypoint { x: p.x, y: p.y, size: kp.size(), angle: kp.angle() });
        let start = out.descriptors.len();
        out.descriptors.extend_from_slice(d);
        normalise(&mut out.descriptors[start..], options.root_sift);
    }
    Ok(out)
}

/// Rotation step of the affine simulation at tilt t, times t (degrees; ASIFT's 72°).
const AFFINE_ROTATE_STEP_DEG: f32 = 72.0;

/// Number of images the affine simulation looks at: the original, then ⌈180 t / 72⌉ rotations at each tilt
/// t = √2^k.
pub fn simulated_views(max_tilt: u32) -> usize {
    1 + (1..=max_tilt)
        .map(|k| {
            let t = std::f64::consts::SQRT_2.powi(k as i32);
            (180.0 * t / AFFINE_ROTATE_STEP_DEG as f64).ceil() as usize
        })
        .sum::<usize>()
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

    /// A grey image of smooth blobs that SIFT finds.
    fn blobs(width: u32, height: u32) -> Vec<u8> {
        let centres = [(40.0, 50.0, 6.0), (120.0, 70.0, 9.0), (90.0, 130.0, 5.0), (170.0, 150.0, 7.0)];
        (0..width * height)
            .map(|k| {
                let (x, y) = ((k % width) as f64, (k / width) as f64);
                let v: f64 = centres
                    .iter()
                    .map(|(cx, cy, s)| (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp())
                    .sum();
                (40.0 + 200.0 * v.min(1.0)) as u8
            })
            .collect()
    }

    #[test]
    fn blobs_are_found_where_they_are_and_descriptors_are_unit() {
        let (w, h) = (220, 200);
        let f = detect(&blobs(w, h), w, h, None, &FeatureOptions::default()).unwrap();
        assert!(f.len() >= 4, "{} keypoints", f.len());
        for (cx, cy) in [(40.0, 50.0), (120.0, 70.0), (90.0, 130.0), (170.0, 150.0)] {
            let best = f
                .keypoints
                .iter()
                .map(|k| ((k.x - cx).powi(2) + (k.y - cy).powi(2)).sqrt())
                .fold(f32::INFINITY, f32::min);
            assert!(best < 1.5, "blob at ({cx}, {cy}): nearest keypoint {best} px away");
        }
        for i in 0..f.len() {
            let n: f32 = f.descriptor(i).iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4);
        }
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
