//! The priors that fill the unseen cells: the smoothest surface (least squares on the Laplacian, faer's sparse
//! Cholesky), a pile at its angle of repose, and the radial profile about the seen foot's outline.

use rayon::prelude::*;
use rustc_hash::FxHashMap;

use super::outline::Ellipse;
use crate::{Error, Result};

/// Bands of elliptical radius in the profile prior.
const PROFILE_BANDS: usize = 32;

/// The profile fill: heights of the observed cells inside the outline, binned by elliptical radius (1 on the
/// outline), the median per band, empty bands interpolated, zero at the outline; unknown cells take the profile
/// at their radius (zero outside).
pub(crate) fn radial_profile_fill(
    size: usize,
    outline: &Ellipse,
    observed: &[Option<f64>],
    unknown: &[usize],
) -> Vec<f64> {
    let radius = |c: usize| outline.radius((c % size) as f64, (c / size) as f64);
    let mut bands: Vec<Vec<f64>> = vec![Vec::new(); PROFILE_BANDS];
    for (c, h) in observed.iter().enumerate() {
        if let Some(h) = h {
            let r = radius(c);
            if r < 1.0 {
                bands[((r * PROFILE_BANDS as f64) as usize).min(PROFILE_BANDS - 1)].push(*h);
            }
        }
    }
    let medians: Vec<Option<f64>> = bands
        .into_iter()
        .map(|mut v| {
            (v.len() >= 3).then(|| {
                let k = v.len() / 2;
                *v.select_nth_unstable_by(k, f64::total_cmp).1
            })
        })
        .collect();
    // Band centres and heights, with 0 at the outline; linear between known bands, the innermost held flat.
    let mut knots: Vec<(f64, f64)> = medians
        .iter()
        .enumerate()
        .filter_map(|(k, m)| m.map(|h| ((k as f64 + 0.5) / PROFILE_BANDS as f64, h)))
        .collect();
    knots.push((1.0, 0.0));
    let profile = |r: f64| {
        if r >= 1.0 {
            return 0.0;
        }
        match knots.iter().position(|&(x, _)| x >= r) {
            Some(0) => knots[0].1,
            Some(i) => {
                let ((x0, h0), (x1, h1)) = (knots[i - 1], knots[i]);
                h0 + (h1 - h0) * (r - x0) / (x1 - x0).max(1e-12)
            }
            None => 0.0,
        }
    };
    unknown.iter().map(|&c| profile(radius(c))).collect()
}

/// The median gradient magnitude of the observed flanks (cells between a tenth and nine tenths of the highest
/// observed height, both neighbours along each axis observed).
pub(crate) fn typical_slope(size: usize, cell: f64, observed: &[Option<f64>]) -> f64 {
    let top = observed.iter().flatten().fold(0.0f64, |m, &h| m.max(h));
    let mut slopes: Vec<f64> = Vec::new();
    for j in 1..size - 1 {
        for i in 1..size - 1 {
            let c = j * size + i;
            let Some(h) = observed[c] else { continue };
            if h < 0.1 * top || h > 0.9 * top {
                continue;
            }
            if let (Some(l), Some(r), Some(d), Some(u)) =
                (observed[c - 1], observed[c + 1], observed[c - size], observed[c + size])
            {
                slopes.push(((r - l).powi(2) + (u - d).powi(2)).sqrt() / (2.0 * cell));
            }
        }
    }
    if slopes.is_empty() {
        return 1.0;
    }
    let k = slopes.len() / 2;
    *slopes.select_nth_unstable_by(k, f64::total_cmp).1
}

/// The angle-of-repose fill: for each unknown cell, the highest `h_b − slope·distance` over the observed cells
/// above the ground.
pub(crate) fn repose_fill(
    size: usize,
    cell: f64,
    observed: &[Option<f64>],
    unknown: &[usize],
    slope: f64,
) -> Vec<f64> {
    let sources: Vec<(f64, f64, f64)> = observed
        .iter()
        .enumerate()
        .filter_map(|(c, h)| h.filter(|&h| h > 0.0).map(|h| ((c % size) as f64, (c / size) as f64, h)))
        .collect();
    let per_cell = slope * cell;
    unknown
        .par_iter()
        .map(|&c| {
            let (x, y) = ((c % size) as f64, (c / size) as f64);
            sources.iter().fold(0.0f64, |best, &(a, b, h)| {
                if h <= best {
                    return best;
                }
                best.max(h - per_cell * ((a - x).powi(2) + (b - y).powi(2)).sqrt())
            })
        })
        .collect()
}

/// The unknown heights minimising the sum of squared discrete Laplacians over the grid's interior cells, the
/// known heights held; Laplacians that reach a `void` cell (behind a wall) are left out, so the surface is free
/// where it meets the void.
pub(crate) fn solve_fill(
    size: usize,
    known: &[Option<f64>],
    unknown: &[usize],
    slot: &[usize],
    void: &[bool],
) -> Result<Vec<f64>> {
    use faer::linalg::solvers::Solve;
    use faer::sparse::{SparseColMat, Triplet};
    let n = unknown.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let mut matrix: FxHashMap<(usize, usize), f64> = FxHashMap::default();
    let mut rhs = vec![0.0; n];
    for j in 1..size - 1 {
        for i in 1..size - 1 {
            let c = j * size + i;
            let stencil = [(c, -4.0), (c - 1, 1.0), (c + 1, 1.0), (c - size, 1.0), (c + size, 1.0)];
            if stencil.iter().all(|&(s, _)| slot[s] == usize::MAX) || stencil.iter().any(|&(s, _)| void[s]) {
                continue;
            }
            let fixed: f64 = stencil.iter().filter_map(|&(s, w)| known[s].map(|v| w * v)).sum();
            for &(s, ws) in &stencil {
                let si = slot[s];
                if si == usize::MAX {
                    continue;
                }
                rhs[si] -= ws * fixed;
                for &(t, wt) in &stencil {
                    let ti = slot[t];
                    if ti != usize::MAX && ti <= si {
                        *matrix.entry((si, ti)).or_insert(0.0) += ws * wt;
                    }
                }
            }
        }
    }
    // Every unknown on the diagonal (one that no Laplacian reaches keeps the regularisation alone: height 0).
    for i in 0..n {
        matrix.entry((i, i)).or_insert(0.0);
    }
    let mut triplets: Vec<Triplet<usize, usize, f64>> = Vec::with_capacity(2 * matrix.len());
    for (&(r, c), &v) in &matrix {
        let v = if r == c { v + 1e-9 } else { v };
        triplets.push(Triplet::new(r, c, v));
        if r != c {
            triplets.push(Triplet::new(c, r, v));
        }
    }
    let solver = |what: String| Error::Solver { reason: what };
    let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
        .map_err(|e| solver(format!("height-field fill assembly: {e:?}")))?;
    let llt = m.sp_cholesky(faer::Side::Lower).map_err(|e| solver(format!("height-field fill: {e:?}")))?;
    let mut x = faer::Col::<f64>::from_fn(n, |i| rhs[i]);
    llt.solve_in_place(x.as_mat_mut());
    Ok((0..n).map(|i| x[i]).collect())
}
