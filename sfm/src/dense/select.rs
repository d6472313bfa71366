//! Per reference view: the source views to match against (baseline and overlap from the sparse points, as
//! COLMAP's patch-match selects them) and the depth range (quantiles of the sparse depths, widened).

use nalgebra::Point3;

use super::view::{DenseInput, DenseView};

/// Source views and depth range of one reference view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewSelection {
    /// Source view indices, best first.
    pub sources: Vec<usize>,
    /// Nearest depth searched (scene units along z).
    pub depth_min: f64,
    /// Farthest depth searched.
    pub depth_max: f64,
    /// Sparse points the reference view sees.
    pub sparse_points: usize,
}

/// Triangulation angle (degrees) at `p` between the rays from two centres.
fn angle_deg(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let (u, v) = (a - p, b - p);
    let c = u.dot(&v) / (u.norm() * v.norm()).max(1e-300);
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Score of a shared point: its triangulation angle ramps up to `good_angle_deg` and stays there (small
/// baselines give poor depth); angles past 60° are down-weighted (the patches look too different).
fn angle_weight(angle_deg: f64, good_angle_deg: f64) -> f64 {
    let ramp = (angle_deg / good_angle_deg).min(1.0);
    let wide = if angle_deg > 60.0 { 0.25 } else { 1.0 };
    ramp * ramp * wide
}

/// Chooses up to `max_sources` source views for `reference` and its depth range; `margin` widens the range of
/// the sparse depths (2nd to 98th percentile) by that fraction on either side.
pub(crate) fn select_views(
    input: &DenseInput,
    reference: usize,
    max_sources: usize,
    good_angle_deg: f64,
    margin: f64,
) -> ViewSelection {
    let views = &input.views;
    let r: &DenseView = &views[reference];
    let centres: Vec<Point3<f64>> = views.iter().map(DenseView::centre).collect();
    let mut score = vec![0.0; views.len()];
    let mut depths = Vec::new();
    for p in &input.sparse {
        if !p.views.contains(&reference) {
            continue;
        }
        let z = (r.cam_from_world * p.point_in_world).z;
        if z > 0.0 {
            depths.push(z);
        }
        for &s in &p.views {
            if s != reference && s < views.len() {
                score[s] += angle_weight(
                    angle_deg(&p.point_in_world, &centres[reference], &centres[s]),
                    good_angle_deg,
                );
            }
        }
    }
    let sparse_points = depths.len();
    if depths.len() < 10 {
        // Too few observed points: every sparse point in front of the camera bounds the depths, and views are
        // ranked by how close their centres are.
        depths = input
            .sparse
            .iter()
            .map(|p| (r.cam_from_world * p.point_in_world).z)
            .filter(|&z| z > 0.0)
            .collect();
        let axis = |v: &DenseView| v.cam_from_world.rotation.inverse() * nalgebra::Vector3::z();
        for (s, v) in views.iter().enumerate() {
            if s != reference && axis(v).dot(&axis(r)) > 0.5 {
                score[s] = 1.0 / (1.0 + (centres[s] - centres[reference]).norm());
            }
        }
    }
    let mut order: Vec<usize> = (0..views.len()).filter(|&s| s != reference && score[s] > 0.0).collect();
    order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
    order.truncate(max_sources);
    depths.sort_by(f64::total_cmp);
    let (lo, hi) = if depths.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        let q = |f: f64| depths[((depths.len() - 1) as f64 * f).round() as usize];
        (q(0.02), q(0.98))
    };
    ViewSelection {
        sources: order,
        depth_min: lo * (1.0 - margin),
        depth_max: hi * (1.0 + margin),
        sparse_points,
    }
}
