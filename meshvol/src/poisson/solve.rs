//! One depth's linear system and its solve, and the hierarchy of solutions.
//!
//! At depth `d` the unknowns are corrections `x` at the active vertices; the function so far, `χ_<d`, is known
//! exactly by its values `c` at the lattice vertices of depth `d` (nested hats). The system is the Galerkin
//! form of the screened Poisson energy `∫|∇χ - V|² + α_d Σ_p a_p (χ(p) - ½)²`:
//! `(L + α_d S) x = b - (L + α_d S) c`, with `L` the hat stiffness (integrated over the unit cube, so vertices on
//! its faces see only their inside cells: the Neumann boundary), `S_ij = Σ_p a_p B_i(p) B_j(p)`,
//! `b_i = -∫ V · ∇B_i + α_d ½ Σ_p a_p B_i(p)` and `α_d = α 2^d`, so that the screening keeps the same weight
//! relative to the Laplacian at every depth. The normal field is splatted into the depth's hats,
//! `V = Σ_k V_k B_k / h³` with `V_k = Σ_p a_p n_p B_k(p)`, as PoissonRecon splats it into its basis: a field of
//! point masses would tell the system only which cell a sample lies in (a hat's gradient is constant across a
//! cell), and the screening, which does see the position, would then pull flat faces off their samples. Small systems are factored with faer's sparse Cholesky; larger ones
//! are solved by conjugate gradients with a Jacobi preconditioner, starting from zero (the coarser depths already
//! carry the solution: a cascadic multigrid).

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use super::basis::{cell_hats, corner_offset, cross_1d, mass_1d, slot_offset, stencil_slot, stiff_1d};
use super::octree::{locate, pack, unpack};
use crate::{Error, Result};

/// No neighbour in a stencil slot.
const NONE: u32 = u32::MAX;
/// Systems with at most this many unknowns are factored instead of iterated.
const DIRECT_MAX_UNKNOWNS: usize = 6_000;
/// Added to the diagonal (relative) so that an unscreened Neumann system (constants in its kernel) stays definite.
const REGULARISATION: f64 = 1e-10;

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
    /// Conjugate-gradient iterations (0 for a direct solve).
    pub iterations: usize,
    /// Final residual norm over the right-hand side's norm.
    pub relative_residual: f64,
    /// Whether the system was factored (sparse Cholesky) rather than iterated.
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

    /// The indicator's value at lattice vertex `v` of depth `d`.
    pub(crate) fn value(&self, d: u32, v: [u32; 3]) -> f64 {
        if d < self.base {
            return 0.0;
        }
        if i64::from(d) <= self.finest() {
            if let Some(&x) = self.levels[(d - self.base) as usize].get(&pack(v[0], v[1], v[2])) {
                return x;
            }
            if d == self.base {
                // Only vertices fixed by the Dirichlet boundary are missing at the base depth.
                return 0.0;
            }
        }
        // Interpolate from the depth above: the vertex is a coarse vertex, edge midpoint, face or cell centre.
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

/// Settings of one depth's solve.
pub(crate) struct LevelSettings {
    pub depth: u32,
    pub point_weight: f64,
    pub dirichlet: bool,
    pub max_iterations: usize,
    pub tolerance: f64,
}

/// Solves depth `s.depth` over the given active vertices and appends its totals to the hierarchy.
pub(crate) fn solve_level(
    keys: Vec<u64>,
    samples: &Samples,
    hierarchy: &mut Hierarchy,
    s: &LevelSettings,
) -> Result<LevelReport> {
    let d = s.depth;
    let n = 1u32 << d;
    let h = 1.0 / f64::from(n);
    let keys: Vec<u64> = if s.dirichlet {
        keys.into_iter().filter(|&k| unpack(k).iter().all(|&c| c > 0 && c < n)).collect()
    } else {
        keys
    };
    let index: FxHashMap<u64, u32> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
    let neighbour_key = |v: [u32; 3], s: usize| -> Option<[u32; 3]> {
        let o = slot_offset(s);
        let w: [i64; 3] = std::array::from_fn(|a| i64::from(v[a]) + i64::from(o[a]));
        w.iter().all(|&c| (0..=i64::from(n)).contains(&c)).then(|| w.map(|c| c as u32))
    };
    let nbr: Vec<[u32; 27]> = keys
        .par_iter()
        .map(|&k| {
            let v = unpack(k);
            std::array::from_fn(|s| {
                neighbour_key(v, s).and_then(|w| index.get(&pack(w[0], w[1], w[2])).copied()).unwrap_or(NONE)
            })
        })
        .collect();

    // Stiffness: `∫ ∇B_i · ∇B_j` over the unit cube (so face vertices see only their inside cells: the Neumann
    // boundary), a sum of products of 1-D integrals, h for the cells' size.
    let mut rows: Vec<[f64; 27]> = keys
        .par_iter()
        .map(|&k| {
            let v = unpack(k);
            std::array::from_fn(|slot| {
                let o = slot_offset(slot);
                let mass: [f64; 3] = std::array::from_fn(|a| mass_1d(v[a], o[a], n));
                let stiff: [f64; 3] = std::array::from_fn(|a| stiff_1d(v[a], o[a], n));
                h * (stiff[0] * mass[1] * mass[2]
                    + mass[0] * stiff[1] * mass[2]
                    + mass[0] * mass[1] * stiff[2])
            })
        })
        .collect();

    // Screening, and the normal field splatted into the hats (at active vertices, or beside them).
    let alpha = s.point_weight * f64::from(n);
    let mut rhs = vec![0.0; keys.len()];
    let mut field = vec![[0.0; 3]; keys.len()];
    let mut field_outside: FxHashMap<u64, [f64; 3]> = FxHashMap::default();
    for p in 0..samples.unit.len() {
        let (cell, t) = locate(&samples.unit[p], d);
        let hats = cell_hats(&t);
        let a_p = samples.area[p];
        let normal = samples.normal[p];
        for la in 0..8 {
            let oa = corner_offset(la);
            let key = pack(cell[0] + oa[0], cell[1] + oa[1], cell[2] + oa[2]);
            let Some(&i) = index.get(&key) else {
                let v = field_outside.entry(key).or_default();
                (0..3).for_each(|a| v[a] += a_p * normal[a] * hats[la]);
                continue;
            };
            let i = i as usize;
            (0..3).for_each(|a| field[i][a] += a_p * normal[a] * hats[la]);
            rhs[i] += a_p * alpha * 0.5 * hats[la];
            for lb in 0..8 {
                let ob = corner_offset(lb);
                let offset: [i32; 3] = std::array::from_fn(|a| ob[a] as i32 - oa[a] as i32);
                rows[i][stencil_slot(offset)] += alpha * a_p * hats[la] * hats[lb];
            }
        }
    }
    // The divergence: -∫ V · ∇B_i = -Σ_k V_k · ∫ B_k ∇B_i / h³, the integral a product of 1-D ones, each in cell
    // units: h² for ∫ B ∂B, so the factor 1/h = n.
    rhs.par_iter_mut().enumerate().for_each(|(i, r)| {
        let v = unpack(keys[i]);
        let mut sum = 0.0;
        for (slot, &j) in nbr[i].iter().enumerate() {
            let field_k = match j {
                NONE => match neighbour_key(v, slot).and_then(|w| field_outside.get(&pack(w[0], w[1], w[2])))
                {
                    Some(f) => f,
                    None => continue,
                },
                j => &field[j as usize],
            };
            let o = slot_offset(slot);
            let mass: [f64; 3] = std::array::from_fn(|a| mass_1d(v[a], o[a], n));
            let cross: [f64; 3] = std::array::from_fn(|a| cross_1d(v[a], o[a], n));
            sum += field_k[0] * cross[0] * mass[1] * mass[2]
                + field_k[1] * mass[0] * cross[1] * mass[2]
                + field_k[2] * mass[0] * mass[1] * cross[2];
        }
        *r -= sum * f64::from(n);
    });

    // What the coarser depths already explain.
    let coarse: Vec<f64> = keys.par_iter().map(|&k| hierarchy.value(d, unpack(k))).collect();
    rhs.par_iter_mut().enumerate().for_each(|(i, r)| {
        let v = unpack(keys[i]);
        for slot in 0..27 {
            let a = rows[i][slot];
            if a == 0.0 {
                continue;
            }
            let c = match nbr[i][slot] {
                NONE => match neighbour_key(v, slot) {
                    Some(w) => hierarchy.value(d, w),
                    None => 0.0,
                },
                j => coarse[j as usize],
            };
            *r -= a * c;
        }
    });
    for (row, neighbours) in rows.iter_mut().zip(&nbr) {
        for slot in 0..27 {
            if neighbours[slot] == NONE {
                row[slot] = 0.0;
            }
        }
        row[13] *= 1.0 + REGULARISATION;
    }

    let system = System { rows: &rows, nbr: &nbr };
    let (x, report) = if keys.len() <= DIRECT_MAX_UNKNOWNS {
        (system.factor_solve(&rhs)?, (0, 0.0, true))
    } else {
        let (x, it, res) = system.conjugate_gradients(&rhs, s.max_iterations, s.tolerance);
        (x, (it, res, false))
    };
    let relative_residual = if report.2 { system.relative_residual(&x, &rhs) } else { report.1 };
    let values: FxHashMap<u64, f64> = keys.iter().enumerate().map(|(i, &k)| (k, coarse[i] + x[i])).collect();
    hierarchy.levels.push(values);
    Ok(LevelReport {
        depth: d,
        unknowns: keys.len(),
        iterations: report.0,
        relative_residual,
        direct: report.2,
    })
}

/// A symmetric system stored as 27-point stencil rows.
struct System<'a> {
    rows: &'a [[f64; 27]],
    nbr: &'a [[u32; 27]],
}

impl System<'_> {
    fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(i, yi)| {
            let mut sum = 0.0;
            for slot in 0..27 {
                let j = self.nbr[i][slot];
                if j != NONE {
                    sum += self.rows[i][slot] * x[j as usize];
                }
            }
            *yi = sum;
        });
    }

    fn relative_residual(&self, x: &[f64], b: &[f64]) -> f64 {
        let mut ax = vec![0.0; x.len()];
        self.multiply(x, &mut ax);
        let r: f64 = ax.iter().zip(b).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        if nb > 0.0 { r / nb } else { r }
    }

    /// Sparse Cholesky (faer) of the whole system.
    fn factor_solve(&self, b: &[f64]) -> Result<Vec<f64>> {
        let n = b.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut triplets = Vec::with_capacity(n * 27);
        for (i, (row, nbr)) in self.rows.iter().zip(self.nbr).enumerate() {
            for slot in 0..27 {
                if nbr[slot] != NONE && row[slot] != 0.0 {
                    triplets.push(Triplet::new(i, nbr[slot] as usize, row[slot]));
                }
            }
        }
        let solver_error = |what: String| Error::Solver { reason: what };
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
            .map_err(|e| solver_error(format!("sparse matrix assembly: {e:?}")))?;
        let llt = matrix
            .sp_cholesky(faer::Side::Lower)
            .map_err(|e| solver_error(format!("sparse Cholesky: {e:?} (is the cloud degenerate?)")))?;
        let mut x = faer::Col::<f64>::from_fn(n, |i| b[i]);
        llt.solve_in_place(x.as_mat_mut());
        Ok((0..n).map(|i| x[i]).collect())
    }

    /// Jacobi-preconditioned conjugate gradients from zero; returns the solution, iterations and relative residual.
    fn conjugate_gradients(
        &self,
        b: &[f64],
        max_iterations: usize,
        tolerance: f64,
    ) -> (Vec<f64>, usize, f64) {
        let n = b.len();
        let dot = |a: &[f64], b: &[f64]| -> f64 { a.par_iter().zip(b).map(|(x, y)| x * y).sum() };
        let inv_diag: Vec<f64> =
            self.rows.iter().map(|r| if r[13] > 0.0 { 1.0 / r[13] } else { 1.0 }).collect();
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
