//! Evaluation on annotated depth images: the paper's protocol (the IoU of each segmented instance with the
//! ground-truth instance its seed lies in, 0 when the seed is on no instance, averaged over all seeds of all
//! images), one-to-one matched IoU (greedy by IoU; unmatched predictions count 0), and time per instance.

use std::time::Instant;

use serde::Serialize;

use crate::Result;
use crate::baselines::{Clustering, cluster};
use crate::dataset::AnnotatedDepth;
use crate::model::GeodesicNet;
use crate::segment::{SegmentOptions, Segmentation, segment};
use heapscan_pointcloud::coco_eval::{AveragePrecision, ImageMatches, average_precision};

/// A segmentation method under evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The geodesic classifier (needs a model).
    Geodesic,
    /// k-means on 3-D points with the true instance count + 1.
    #[serde(rename = "kmeans")]
    KMeans,
    /// Gaussian mixture on 3-D points with the true instance count + 1.
    Gmm,
    /// Marker-based watershed on the depth image (OpenCV; the `opencv` feature).
    Watershed,
}

impl Method {
    /// Name for tables and the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Geodesic => "geodesic",
            Method::KMeans => "kmeans",
            Method::Gmm => "gmm",
            Method::Watershed => "watershed",
        }
    }
}

/// Scores of one image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageScore {
    /// The image's name.
    pub name: String,
    /// IoU of each segmented instance with the true instance at its seed, in the order found.
    pub seed_ious: Vec<f64>,
    /// Mean IoU after one-to-one matching of the predictions to the true instances.
    pub matched_iou: f64,
    /// Seconds for the whole image.
    pub seconds: f64,
}

/// The scores of a method over a set of images.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// The method.
    pub method: Method,
    /// Images evaluated.
    pub images: usize,
    /// Instances segmented over all images.
    pub instances: usize,
    /// The paper's mean IoU over all seeds.
    pub mean_iou: f64,
    /// Mean one-to-one matched IoU over the images.
    pub matched_iou: f64,
    /// COCO mask AP (one category, all sizes) of the instances against every true instance: it also counts the
    /// instances a method leaves unfound, which the paper's protocol does not.
    pub mask_ap: AveragePrecision,
    /// Milliseconds per segmented instance.
    pub ms_per_instance: f64,
    /// Per image.
    pub per_image: Vec<ImageScore>,
}

/// IoU of every predicted instance (rows, in id order) with every true instance (columns, `truth_ids` order).
fn iou_matrix(pred: &[u16], n_pred: usize, truth: &[u16], truth_ids: &[u16]) -> Vec<Vec<f64>> {
    let col = |id: u16| truth_ids.iter().position(|&t| t == id);
    let mut inter = vec![vec![0usize; truth_ids.len()]; n_pred];
    let mut pa = vec![0usize; n_pred];
    let mut ta = vec![0usize; truth_ids.len()];
    for (&p, &t) in pred.iter().zip(truth) {
        let tc = if t > 0 { col(t) } else { None };
        if let Some(c) = tc {
            ta[c] += 1;
        }
        if p > 0 && (p as usize) <= n_pred {
            pa[p as usize - 1] += 1;
            if let Some(c) = tc {
                inter[p as usize - 1][c] += 1;
            }
        }
    }
    (0..n_pred)
        .map(|r| {
            (0..truth_ids.len())
                .map(|c| {
                    let union = pa[r] + ta[c] - inter[r][c];
                    if union == 0 { 0.0 } else { inter[r][c] as f64 / union as f64 }
                })
                .collect()
        })
        .collect()
}

/// Scores one segmentation against one image's labels.
pub fn score(image: &AnnotatedDepth, seg: &Segmentation, seconds: f64) -> ImageScore {
    score_and_matches(image, seg, seconds).0
}

/// [`score`], with the detections' IoUs and scores for COCO AP.
fn score_and_matches(image: &AnnotatedDepth, seg: &Segmentation, seconds: f64) -> (ImageScore, ImageMatches) {
    let truth = image.labels.as_slice();
    let ids = image.labels.instance_ids();
    let m = iou_matrix(&seg.labels, seg.instances.len(), truth, &ids);
    let w = image.labels.width();
    let seed_ious = seg
        .instances
        .iter()
        .map(|inst| {
            let t = truth[(inst.seed[1] * w + inst.seed[0]) as usize];
            match ids.iter().position(|&i| i == t) {
                Some(c) if t > 0 => m[inst.id as usize - 1][c],
                _ => 0.0,
            }
        })
        .collect();
    // Greedy one-to-one matching by IoU.
    let mut cells: Vec<(f64, usize, usize)> = m
        .iter()
        .enumerate()
        .flat_map(|(r, row)| row.iter().enumerate().map(move |(c, &v)| (v, r, c)))
        .collect();
    cells.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_r, mut used_c) = (vec![false; m.len()], vec![false; ids.len()]);
    let mut total = 0.0;
    for (v, r, c) in cells {
        if v > 0.0 && !used_r[r] && !used_c[c] {
            used_r[r] = true;
            used_c[c] = true;
            total += v;
        }
    }
    let matched_iou = if m.is_empty() { 0.0 } else { total / m.len() as f64 };
    let matches = ImageMatches {
        scores: seg.instances.iter().map(|i| f64::from(i.score)).collect(),
        ious: m,
        ground_truth: ids.len(),
    };
    (ImageScore { name: image.name.clone(), seed_ious, matched_iou, seconds }, matches)
}

/// Evaluates a method on annotated images (`net` is needed for [`Method::Geodesic`]).
///
/// # Errors
/// [`crate::Error::InvalidOption`] when the geodesic method has no model; segmentation errors otherwise.
pub fn evaluate(
    method: Method,
    net: Option<&GeodesicNet>,
    images: &[AnnotatedDepth],
    options: &SegmentOptions,
) -> Result<EvalReport> {
    let mut per_image = Vec::with_capacity(images.len());
    let mut matches = Vec::with_capacity(images.len());
    for image in images {
        let t = Instant::now();
        let seg = match method {
            Method::Geodesic => {
                let net = net.ok_or(crate::Error::InvalidOption {
                    option: "model",
                    reason: "the geodesic method needs a model".into(),
                })?;
                segment(net, &image.depth, image.intrinsics.as_ref(), image.roi.as_ref(), options)?
            }
            Method::KMeans | Method::Gmm => {
                let k = image.labels.instance_ids().len() + 1;
                let c = if method == Method::KMeans { Clustering::KMeans } else { Clustering::Gmm };
                cluster(
                    &image.depth,
                    image.intrinsics.as_ref(),
                    image.roi.as_ref(),
                    c,
                    k,
                    options.max_instances,
                    options.seed,
                )
            }
            Method::Watershed => watershed_baseline(image, options)?,
        };
        let (s, m) = score_and_matches(image, &seg, t.elapsed().as_secs_f64());
        per_image.push(s);
        matches.push(m);
    }
    let ious: Vec<f64> = per_image.iter().flat_map(|s| s.seed_ious.iter().copied()).collect();
    let instances = ious.len();
    let seconds: f64 = per_image.iter().map(|s| s.seconds).sum();
    Ok(EvalReport {
        method,
        images: images.len(),
        instances,
        mean_iou: if instances == 0 { 0.0 } else { ious.iter().sum::<f64>() / instances as f64 },
        matched_iou: per_image.iter().map(|s| s.matched_iou).sum::<f64>() / per_image.len().max(1) as f64,
        mask_ap: average_precision(&matches),
        ms_per_instance: if instances == 0 { 0.0 } else { 1e3 * seconds / instances as f64 },
        per_image,
    })
}

#[cfg(feature = "opencv")]
fn watershed_baseline(image: &AnnotatedDepth, options: &SegmentOptions) -> Result<Segmentation> {
    crate::watershed::watershed(
        &image.depth,
        image.intrinsics.as_ref(),
        image.roi.as_ref(),
        &crate::watershed::WatershedOptions::default(),
        options.max_instances,
        options.seed,
    )
}

#[cfg(not(feature = "opencv"))]
fn watershed_baseline(_: &AnnotatedDepth, _: &SegmentOptions) -> Result<Segmentation> {
    Err(crate::Error::InvalidOption {
        option: "method",
        reason: "the watershed baseline needs heapscan-geodesic built with its `opencv` feature".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_matrix_counts_overlaps() {
        // Prediction 1 covers truth 5 exactly; prediction 2 covers half of truth 7 and one background pixel.
        let truth = [5, 5, 7, 7, 0, 0];
        let pred = [1, 1, 2, 0, 2, 0];
        let m = iou_matrix(&pred, 2, &truth, &[5, 7]);
        assert_eq!(m[0], vec![1.0, 0.0]);
        assert!((m[1][1] - 1.0 / 3.0).abs() < 1e-12 && m[1][0] == 0.0);
    }
}
