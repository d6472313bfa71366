//! The paper's clustering baselines on 3-D points: k-means and a Gaussian mixture (EM, full covariances).
//!
//! Both get `k` = the number of annotated instances in the image plus one for the background: an oracle the
//! geodesic method does not have. Clusters are fitted on a seeded subsample of the valid pixels' points
//! (camera coordinates when intrinsics are given, else pixels scaled to metres at the median depth) and every
//! pixel is then assigned; the clusters are returned tallest first (by their highest pixel), as instances.

use heapscan_pointcloud::{CameraIntrinsics, DepthImage, Mask};
use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::segment::{Instance, Segmentation};

/// Points the clusters are fitted on (the rest are only assigned).
const FIT_POINTS: usize = 20_000;
/// Lloyd / EM iterations.
const ITERATIONS: usize = 60;
/// Added to covariance diagonals (m²) so that a tight cluster stays invertible.
const COVARIANCE_FLOOR: f64 = 1e-8;

/// A clustering baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clustering {
    /// k-means (k-means++ initialisation).
    KMeans,
    /// Gaussian mixture, initialised by k-means.
    Gmm,
}

fn points(
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&Mask>,
) -> (Vec<usize>, Vec<Vector3<f64>>) {
    let w = depth.width() as usize;
    let d = depth.as_slice();
    let in_roi = |i: usize| roi.is_none_or(|r| r.get((i % w) as u32, (i / w) as u32));
    let valid: Vec<usize> = (0..d.len()).filter(|&i| d[i].is_finite() && in_roi(i)).collect();
    let median = {
        let mut v: Vec<f32> = valid.iter().map(|&i| d[i]).collect();
        v.sort_by(f32::total_cmp);
        f64::from(v.get(v.len() / 2).copied().unwrap_or(1.0))
    };
    let pts = valid
        .iter()
        .map(|&i| {
            let (u, v, z) = ((i % w) as f64, (i / w) as f64, f64::from(d[i]));
            match intrinsics {
                Some(k) => k.unproject(u, v, z),
                None => Vector3::new(u * median / 600.0, v * median / 600.0, z),
            }
        })
        .collect();
    (valid, pts)
}

fn kmeans(fit: &[Vector3<f64>], k: usize, rng: &mut StdRng) -> Vec<Vector3<f64>> {
    let mut centres = vec![fit[rng.random_range(0..fit.len())]];
    let mut d2: Vec<f64> = fit.iter().map(|p| (p - centres[0]).norm_squared()).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let next = if total > 0.0 {
            let mut x = rng.random::<f64>() * total;
            d2.iter()
                .position(|&d| {
                    x -= d;
                    x <= 0.0
                })
                .unwrap_or(fit.len() - 1)
        } else {
            rng.random_range(0..fit.len())
        };
        centres.push(fit[next]);
        for (p, d) in fit.iter().zip(d2.iter_mut()) {
            *d = d.min((p - fit[next]).norm_squared());
        }
    }
    for _ in 0..ITERATIONS {
        let mut sum = vec![Vector3::zeros(); k];
        let mut n = vec![0usize; k];
        for p in fit {
            let c = nearest(&centres, p);
            sum[c] += p;
            n[c] += 1;
        }
        let mut moved = 0.0f64;
        for c in 0..k {
            if n[c] > 0 {
                let new = sum[c] / n[c] as f64;
                moved = moved.max((new - centres[c]).norm());
                centres[c] = new;
            }
        }
        if moved < 1e-7 {
            break;
        }
    }
    centres
}

fn nearest(centres: &[Vector3<f64>], p: &Vector3<f64>) -> usize {
    (0..centres.len())
        .min_by(|&a, &b| (p - centres[a]).norm_squared().total_cmp(&(p - centres[b]).norm_squared()))
        .unwrap_or(0)
}

/// A fitted mixture component: log weight, mean, inverse covariance, log-determinant.
struct Component {
    log_weight: f64,
    mean: Vector3<f64>,
    inverse: Matrix3<f64>,
    log_det: f64,
}

impl Component {
    fn log_density(&self, p: &Vector3<f64>) -> f64 {
        let d = p - self.mean;
        self.log_weight - 0.5 * (self.log_det + d.dot(&(self.inverse * d)))
    }
}

fn gmm(fit: &[Vector3<f64>], k: usize, rng: &mut StdRng) -> Vec<Component> {
    let centres = kmeans(fit, k, rng);
    let mut resp: Vec<Vec<f64>> = fit
        .iter()
        .map(|p| {
            let c = nearest(&centres, p);
            (0..k).map(|j| if j == c { 1.0 } else { 0.0 }).collect()
        })
        .collect();
    let mut comps = Vec::new();
    for _ in 0..ITERATIONS {
        comps = (0..k)
            .map(|j| {
                let nj: f64 = resp.iter().map(|r| r[j]).sum::<f64>().max(1e-12);
                let mean = fit.iter().zip(&resp).map(|(p, r)| p * r[j]).sum::<Vector3<f64>>() / nj;
                let mut cov = fit
                    .iter()
                    .zip(&resp)
                    .map(|(p, r)| (p - mean) * (p - mean).transpose() * r[j])
                    .sum::<Matrix3<f64>>()
                    / nj;
                cov += Matrix3::identity() * COVARIANCE_FLOOR;
                let inverse = cov.try_inverse().unwrap_or_else(|| Matrix3::identity() / COVARIANCE_FLOOR);
                Component {
                    log_weight: (nj / fit.len() as f64).ln(),
                    mean,
                    inverse,
                    log_det: cov.determinant().max(f64::MIN_POSITIVE).ln(),
                }
            })
            .collect();
        for (p, r) in fit.iter().zip(resp.iter_mut()) {
            let logs: Vec<f64> = comps.iter().map(|c| c.log_density(p)).collect();
            let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let total: f64 = logs.iter().map(|l| (l - top).exp()).sum();
            for (rj, l) in r.iter_mut().zip(&logs) {
                *rj = (l - top).exp() / total;
            }
        }
    }
    comps
}

/// Clusters the valid pixels (of the workspace, when given) into `k` clusters and returns the `max_instances` tallest as a segmentation.
pub fn cluster(
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&Mask>,
    method: Clustering,
    k: usize,
    max_instances: usize,
    seed: u64,
) -> Segmentation {
    let (w, h) = (depth.width(), depth.height());
    let (valid, pts) = points(depth, intrinsics, roi);
    let mut labels = vec![0u16; (w * h) as usize];
    if pts.is_empty() || k == 0 {
        return Segmentation { labels, instances: Vec::new(), width: w, height: h };
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let fit: Vec<Vector3<f64>> = if pts.len() > FIT_POINTS {
        (0..FIT_POINTS).map(|_| pts[rng.random_range(0..pts.len())]).collect()
    } else {
        pts.clone()
    };
    let k = k.min(fit.len());
    let assign: Vec<usize> = match method {
        Clustering::KMeans => {
            let c = kmeans(&fit, k, &mut rng);
            pts.iter().map(|p| nearest(&c, p)).collect()
        }
        Clustering::Gmm => {
            let comps = gmm(&fit, k, &mut rng);
            pts.iter()
                .map(|p| {
                    (0..comps.len())
                        .max_by(|&a, &b| comps[a].log_density(p).total_cmp(&comps[b].log_density(p)))
                        .unwrap_or(0)
                })
                .collect()
        }
    };
    // Tallest pixel of each cluster.
    let d = depth.as_slice();
    let mut top: Vec<Option<usize>> = vec![None; k];
    for (&i, &c) in valid.iter().zip(&assign) {
        if top[c].is_none_or(|t| d[i] < d[t]) {
            top[c] = Some(i);
        }
    }
    let mut order: Vec<usize> = (0..k).filter(|&c| top[c].is_some()).collect();
    order.sort_by(|&a, &b| {
        top[a]
            .map(|i| d[i])
            .unwrap_or(f32::INFINITY)
            .total_cmp(&top[b].map(|i| d[i]).unwrap_or(f32::INFINITY))
    });
    let mut instances = Vec::new();
    for (rank, &c) in order.iter().take(max_instances).enumerate() {
        let id = rank as u16 + 1;
        let mut area = 0;
        for (&i, &a) in valid.iter().zip(&assign) {
            if a == c {
                labels[i] = id;
                area += 1;
            }
        }
        let t = top[c].unwrap_or(0);
        instances.push(Instance {
            id,
            seed: [t as u32 % w, t as u32 / w],
            seed_depth_m: d[t],
            radius_px: 0.0,
            area_px: area,
            score: 1.0,
            pick_point_cam: None,
            hull: Vec::new(),
            endpoints: Vec::new(),
        });
    }
    Segmentation { labels, instances, width: w, height: h }
}
