//! What the solve over the depths shares: the oriented samples, the report of each depth, the indicator as
//! totals per depth (a vertex missing at a depth takes its value from the depth above: the hats are nested), and
//! one block's system stored as 27-point stencil rows, factored with faer's sparse Cholesky where small and solved
//! by Jacobi-preconditioned conjugate gradients otherwise. The energy and its solve are in `multigrid`.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use super::basis::{cell_hats, corner_offset};
use super::octree::{locate, pack};
use crate::{Error, Result};

/// No neighbour in a stencil slot.
pub(crate) const NONE: u32 = u32::MAX;
/// Systems with at most this many unknowns are factored instead of iterated.
pub(crate) const DIRECT_MAX_UNKNOWNS: usize = 1_000;
/// Added to the diagonal (relative) so that an unscreened Neumann system (constants in its kernel) stays definite.
pub(crate) const REGULARISATION: f64 = 1e-10;

/// The oriented samples in the unit cube, with their area weights.
pub(crate) struct Samples {
    /// Positions in the unit cube.
    pub unit: Vec<[f64; 3]>,
    /// Unit outward normals.
    pub normal: Vec<[f64; 3]>,
    /// Surface area each sample stands for (unit-cube units²).
    pub area: Vec<f64>,
}

/// How one depth was solved.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LevelReport {
    /// Octree depth.
    pub depth: u32,
    /// Unknowns (active basis functions).
    pub unknowns: usize,
    /// Conjugate-gradient iterations on this depth's block, in the cascade and inside the preconditioner of the
    /// iterations over the hierarchy together (0 for a factored block).
    pub iterations: usize,
    /// The block's residual norm over its right-hand side's in the cascade.
    pub relative_residual: f64,
    /// Whether the block was factored (sparse Cholesky) rather than iterated.
    pub direct: bool,
}

/// The indicator function: total values at the active vertices of every solved depth.
pub(crate) struct Hierarchy {
    base: u32,
    levels: Vec<FxHashMap<u64, f64>>,
}

impl Hierarchy {
    pub(crate) fn new(base: u32) -> Self {
        Self { base, levels: Vec::new() }
    }

    /// The finest depth solved so far (`base - 1` before the first).
    fn finest(&self) -> i64 {
        i64::from(self.base) + self.levels.len() as i64 - 1
    }

    /// Sets the totals of depth `d` (the next depth, or one solved before again).
    pub(crate) fn set(&mut self, d: u32, totals: FxHashMap<u64, f64>) {
        let l = (d - self.base) as usize;
        if l < self.levels.len() {
            self.levels[l] = totals;
        } else {
            self.levels.push(totals);
        }
    }

    /// The indicator's value at lattice vertex `v` of depth `d`.
    pub(crate) fn value(&self, d: u32, v: [u32; 3]) -> f64 {
        if d < self.base {
            return 0.0;
        }
        if i64::from(d) <= self.finest()
            && let Some(&x) = self.levels[(d - self.base) as usize].get(&pack(v[0], v[1], v[2]))
        {
            return x;
        }
        self.below(d, v)
    }

    /// The value at lattice vertex `v` of depth `d` of the depths above `d` alone (the hats are nested: from the
    /// vertex's coarse vertex, edge, face or cell at depth `d - 1`).
    pub(crate) fn below(&self, d: u32, v: [u32; 3]) -> f64 {
        if d <= self.base || self.levels.is_empty() {
            return 0.0;
        }
        let choices: [[u32; 2]; 3] = std::array::from_fn(|a| [v[a] / 2, v[a].div_ceil(2)]);
        let counts: [usize; 3] = std::array::from_fn(|a| if v[a].is_multiple_of(2) { 1 } else { 2 });
        let mut sum = 0.0;
        for k in 0..counts[2] {
            for j in 0..counts[1] {
                for i in 0..counts[0] {
                    sum += self.value(d - 1, [choices[0][i], choices[1][j], choices[2][k]]);
                }
            }
        }
        sum / (counts[0] * counts[1] * counts[2]) as f64
    }

    /// The indicator at a point of the unit cube, interpolated trilinearly on the lattice of depth `d` (the
    /// interpolant that a surface extracted on that lattice follows).
    pub(crate) fn at_point(&self, d: u32, u: &[f64; 3]) -> f64 {
        let (cell, t) = locate(u, d);
        let hats = cell_hats(&t);
        (0..8)
            .map(|l| {
                let o = corner_offset(l);
                hats[l] * self.value(d, [cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]])
            })
            .sum()
    }
}

/// A symmetric system stored as 27-point stencil rows.
pub(crate) struct System<'a> {
    pub rows: &'a [[f32; 27]],
    pub nbr: &'a [[u32; 27]],
}

impl System<'_> {
    fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(i, yi)| {
            let mut sum = 0.0;
            for slot in 0..27 {
                let j = self.nbr[i][slot];
                if j != NONE {
                    sum += f64::from(self.rows[i][slot]) * x[j as usize];
                }
            }
            *yi = sum;
        });
    }

    pub(crate) fn relative_residual(&self, x: &[f64], b: &[f64]) -> f64 {
        let mut ax = vec![0.0; x.len()];
        self.multiply(x, &mut ax);
        let r: f64 = ax.iter().zip(b).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        if nb > 0.0 { r / nb } else { r }
    }

    /// Sparse Cholesky (faer) of the whole system.
    pub(crate) fn factor(&self) -> Result<Llt<usize, f64>> {
        let n = self.rows.len();
        let mut triplets = Vec::with_capacity(n * 27);
        for (i, (row, nbr)) in self.rows.iter().zip(self.nbr).enumerate() {
            for slot in 0..27 {
                if nbr[slot] != NONE && row[slot] != 0.0 {
                    triplets.push(Triplet::new(i, nbr[slot] as usize, f64::from(row[slot])));
                }
            }
        }
        let solver_error = |what: String| Error::Solver { reason: what };
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
            .map_err(|e| solver_error(format!("sparse matrix assembly: {e:?}")))?;
        matrix
            .sp_cholesky(faer::Side::Lower)
            .map_err(|e| solver_error(format!("sparse Cholesky: {e:?} (is the cloud degenerate?)")))
    }

    /// Jacobi-preconditioned conjugate gradients from zero; returns the solution, iterations and relative residual.
    pub(crate) fn conjugate_gradients(
        &self,
        b: &[f64],
        max_iterations: usize,
        tolerance: f64,
    ) -> (Vec<f64>, usize, f64) {
        let n = b.len();
        let dot = heapscan_pointcloud::parallel::dot;
        let inv_diag: Vec<f64> =
            self.rows.iter().map(|r| if r[13] > 0.0 { 1.0 / f64::from(r[13]) } else { 1.0 }).collect();
        let mut x = vec![0.0; n];
        let mut r = b.to_vec();
        let b_norm = dot(b, b).sqrt();
        if b_norm == 0.0 {
            return (x, 0, 0.0);
        }
        let mut z: Vec<f64> = r.iter().zip(&inv_diag).map(|(r, d)| r * d).collect();
        let mut p = z.clone();
        let mut rz = dot(&r, &z);
        let mut ap = vec![0.0; n];
        let mut residual = 1.0;
        for it in 0..max_iterations {
            self.multiply(&p, &mut ap);
            let pap = dot(&p, &ap);
            if pap <= 0.0 {
                return (x, it, residual);
            }
            let step = rz / pap;
            x.par_iter_mut().zip(&p).for_each(|(x, p)| *x += step * p);
            r.par_iter_mut().zip(&ap).for_each(|(r, ap)| *r -= step * ap);
            residual = dot(&r, &r).sqrt() / b_norm;
            if residual <= tolerance {
                return (x, it + 1, residual);
            }
            z.par_iter_mut().zip(&r).zip(&inv_diag).for_each(|((z, r), d)| *z = r * d);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            p.par_iter_mut().zip(&z).for_each(|(p, z)| *p = z + beta * *p);
        }
        (x, max_iterations, residual)
    }
}

/// Solves with a factored system.
pub(crate) fn solve_factored(llt: &Llt<usize, f64>, b: &[f64]) -> Vec<f64> {
    let mut x = faer::Col::<f64>::from_fn(b.len(), |i| b[i]);
    llt.solve_in_place(x.as_mat_mut());
    (0..b.len()).map(|i| x[i]).collect()
}
