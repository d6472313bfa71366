//! Annotated depth images, the pick radius they imply, and the labelled geodesics the classifier learns from.

use heapscan_pointcloud::{CameraIntrinsics, DepthImage, LabelImage, Mask};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::features::{FeatureOptions, profile_into};
use crate::{Error, Result};

/// Instances with fewer visible pixels than this do not count toward the pick radius.
const MIN_INSTANCE_PIXELS: usize = 30;
/// The pick radius is this quantile of the annotated instances' radii (most items fit inside it).
const PICK_RADIUS_QUANTILE: f64 = 0.9;

/// A depth image with its instance labels (0 = not an item) and, optionally, its intrinsics.
#[derive(Debug, Clone)]
pub struct AnnotatedDepth {
    /// Depth (m).
    pub depth: DepthImage,
    /// Instance ids on the same grid.
    pub labels: LabelImage,
    /// Camera intrinsics (metric pick radius, pick points).
    pub intrinsics: Option<CameraIntrinsics>,
    /// Name for messages (usually the folder).
    pub name: String,
    /// The workspace (pixels where items may be picked, e.g. a bin's opening); `None` = the whole image.
    pub roi: Option<Mask>,
}

impl AnnotatedDepth {
    /// Checks that the parts fit together.
    ///
    /// # Errors
    /// [`Error::Input`] naming the image when depth and labels differ in size, the intrinsics do not match, there
    /// is no instance or no valid depth.
    pub fn new(
        name: impl Into<String>,
        depth: DepthImage,
        labels: LabelImage,
        intrinsics: Option<CameraIntrinsics>,
    ) -> Result<Self> {
        let name = name.into();
        let bad = |reason: String| Err(Error::Input { what: name.clone(), reason });
        if (depth.width(), depth.height()) != (labels.width(), labels.height()) {
            return bad(format!(
                "depth is {}x{} but labels are {}x{}",
                depth.width(),
                depth.height(),
                labels.width(),
                labels.height()
            ));
        }
        if let Some(k) = &intrinsics
            && (k.width, k.height) != (depth.width(), depth.height())
        {
            return bad(format!(
                "intrinsics are for {}x{}, depth is {}x{}",
                k.width,
                k.height,
                depth.width(),
                depth.height()
            ));
        }
        if depth.valid_count() == 0 {
            return bad("depth has no valid pixel".into());
        }
        if labels.instance_ids().is_empty() {
            return bad("labels hold no instance".into());
        }
        Ok(Self { depth, labels, intrinsics, name, roi: None })
    }

    /// Sets the workspace.
    ///
    /// # Errors
    /// [`Error::Input`] when the mask's size differs from the depth's.
    pub fn with_roi(mut self, roi: Mask) -> Result<Self> {
        if (roi.width(), roi.height()) != (self.depth.width(), self.depth.height()) {
            return Err(Error::Input {
                what: self.name.clone(),
                reason: format!(
                    "workspace mask is {}x{}, depth is {}x{}",
                    roi.width(),
                    roi.height(),
                    self.depth.width(),
                    self.depth.height()
                ),
            });
        }
        self.roi = Some(roi);
        Ok(self)
    }

    /// Each instance's radius from its tallest visible pixel: (radius px, radius m when intrinsics are known).
    pub fn instance_radii(&self) -> Vec<(f32, Option<f32>)> {
        let w = self.depth.width();
        let mut out = Vec::new();
        for id in self.labels.instance_ids() {
            let pixels: Vec<(u32, u32)> = (0..self.labels.as_slice().len() as u32)
                .filter(|&i| self.labels.as_slice()[i as usize] == id)
                .map(|i| (i % w, i / w))
                .collect();
            if pixels.len() < MIN_INSTANCE_PIXELS {
                continue;
            }
            let top = pixels
                .iter()
                .filter_map(|&(u, v)| self.depth.get(u, v).map(|d| (d, u, v)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((d, tu, tv)) = top else { continue };
            let r = pixels
                .iter()
                .map(|&(u, v)| ((u as f32 - tu as f32).powi(2) + (v as f32 - tv as f32).powi(2)).sqrt())
                .fold(0.0f32, f32::max);
            out.push((r, self.intrinsics.as_ref().map(|k| r * d / k.fx as f32)));
        }
        out
    }
}

/// The pick radius (px, and m when every image has intrinsics) over annotated images.
///
/// # Errors
/// [`Error::Input`] when no instance is large enough to measure.
pub fn pick_radius(images: &[AnnotatedDepth]) -> Result<(f32, Option<f32>)> {
    let radii: Vec<(f32, Option<f32>)> = images.iter().flat_map(AnnotatedDepth::instance_radii).collect();
    if radii.is_empty() {
        return Err(Error::Input {
            what: "training images".into(),
            reason: format!("no instance has {MIN_INSTANCE_PIXELS} visible pixels"),
        });
    }
    let quantile = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[((v.len() - 1) as f64 * PICK_RADIUS_QUANTILE).round() as usize]
    };
    let px = quantile(radii.iter().map(|r| r.0).collect());
    let metric: Option<Vec<f32>> = radii.iter().map(|r| r.1).collect();
    Ok((px, metric.map(quantile)))
}

/// How the labelled geodesics are drawn from an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairOptions {
    /// Random pixels per image (M in the paper, default 200); every pair of them is a geodesic.
    pub pixels_per_image: usize,
    /// Share of the random pixels drawn from items (the rest from the other valid pixels near them; default 0.75).
    pub item_share: f64,
    /// Pairs further apart than this many pick radii are dropped (default 2; `f32::INFINITY` keeps all, as the
    /// paper does): inference only asks about lines of up to one pick radius.
    pub max_length_radii: f32,
    /// Extra pairs per instance from its tallest pixel to random pixels within a pick radius, as inference draws
    /// them (default 50; 0 gives the paper's random pairs only).
    pub seed_pairs_per_instance: usize,
    /// Seed of the sampling.
    pub seed: u64,
}

impl Default for PairOptions {
    fn default() -> Self {
        Self {
            pixels_per_image: 200,
            item_share: 0.75,
            max_length_radii: 2.0,
            seed_pairs_per_instance: 50,
            seed: 1,
        }
    }
}

/// Labelled geodesics: row-major features (`n × bins`) and labels (1 = both ends on one item).
#[derive(Debug, Clone, Default)]
pub struct Pairs {
    /// Features, `bins` per pair.
    pub features: Vec<f32>,
    /// 1 when both ends lie on the same instance, else 0.
    pub labels: Vec<u32>,
}

impl Pairs {
    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    fn push(
        &mut self,
        image: &AnnotatedDepth,
        a: (u32, u32),
        b: (u32, u32),
        features: &FeatureOptions,
        buf: &mut [f32],
    ) {
        let pa = [a.0 as f32, a.1 as f32];
        let pb = [b.0 as f32, b.1 as f32];
        if profile_into(&image.depth, pa, pb, features, buf) {
            let (la, lb) = (image.labels.get(a.0, a.1), image.labels.get(b.0, b.1));
            self.features.extend_from_slice(buf);
            self.labels.push(u32::from(la > 0 && la == lb));
        }
    }
}

/// The pick radius in pixels for an image whose items lie at `depth_m`.
pub(crate) fn radius_px(
    pick_px: f32,
    pick_m: Option<f32>,
    intrinsics: Option<&CameraIntrinsics>,
    depth_m: f32,
) -> f32 {
    match (pick_m, intrinsics) {
        (Some(r), Some(k)) if depth_m > 0.0 => r * k.fx as f32 / depth_m,
        _ => pick_px,
    }
}

/// Draws the labelled geodesics of one image.
pub fn image_pairs(
    image: &AnnotatedDepth,
    features: &FeatureOptions,
    pairs: &PairOptions,
    pick: (f32, Option<f32>),
    seed: u64,
) -> Pairs {
    let mut rng = StdRng::seed_from_u64(seed);
    let w = image.depth.width();
    let labels = image.labels.as_slice();
    let valid = |i: usize| image.depth.as_slice()[i].is_finite();
    let items: Vec<u32> =
        (0..labels.len()).filter(|&i| labels[i] > 0 && valid(i)).map(|i| i as u32).collect();
    // Other valid pixels near the items: within the items' bounding box.
    let (mut lo, mut hi) = ((u32::MAX, u32::MAX), (0, 0));
    for &i in &items {
        let (u, v) = (i % w, i / w);
        lo = (lo.0.min(u), lo.1.min(v));
        hi = (hi.0.max(u), hi.1.max(v));
    }
    let others: Vec<u32> = (0..labels.len())
        .filter(|&i| {
            let (u, v) = (i as u32 % w, i as u32 / w);
            labels[i] == 0 && valid(i) && u >= lo.0 && u <= hi.0 && v >= lo.1 && v <= hi.1
        })
        .map(|i| i as u32)
        .collect();
    let mut out = Pairs::default();
    if items.is_empty() {
        return out;
    }
    let median_depth = {
        let mut d: Vec<f32> = items.iter().map(|&i| image.depth.as_slice()[i as usize]).collect();
        d.sort_by(f32::total_cmp);
        d[d.len() / 2]
    };
    let r = radius_px(pick.0, pick.1, image.intrinsics.as_ref(), median_depth);
    let max_len2 = (pairs.max_length_radii * r).powi(2);
    let chosen: Vec<(u32, u32)> = (0..pairs.pixels_per_image)
        .map(|_| {
            let pool =
                if others.is_empty() || rng.random::<f64>() < pairs.item_share { &items } else { &others };
            let i = pool[rng.random_range(0..pool.len())];
            (i % w, i / w)
        })
        .collect();
    let mut buf = vec![0.0; features.bins];
    for (x, &a) in chosen.iter().enumerate() {
        for &b in &chosen[x + 1..] {
            let d2 = (a.0 as f32 - b.0 as f32).powi(2) + (a.1 as f32 - b.1 as f32).powi(2);
            if a != b && d2 <= max_len2 {
                out.push(image, a, b, features, &mut buf);
            }
        }
    }
    if pairs.seed_pairs_per_instance > 0 {
        for id in image.labels.instance_ids() {
            let top = items
                .iter()
                .filter(|&&i| labels[i as usize] == id)
                .map(|&i| (image.depth.as_slice()[i as usize], i))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((d, i)) = top else { continue };
            let (tu, tv) = (i % w, i / w);
            let rr = radius_px(pick.0, pick.1, image.intrinsics.as_ref(), d);
            for _ in 0..pairs.seed_pairs_per_instance {
                let rho = rr * rng.random::<f32>().sqrt();
                let phi = rng.random::<f32>() * std::f32::consts::TAU;
                let (u, v) = (tu as f32 + rho * phi.cos(), tv as f32 + rho * phi.sin());
                if u < 0.0 || v < 0.0 || u > (w - 1) as f32 || v > (image.depth.height() - 1) as f32 {
                    continue;
                }
                out.push(image, (tu, tv), (u.round() as u32, v.round() as u32), features, &mut buf);
            }
        }
    }
    out
}
