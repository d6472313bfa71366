//! One depth of the hierarchy: its unknowns, the vertices beside them, the links to the depth above, and the
//! operations a solve needs (the residual of the whole system there, a block solve, the stiffness passed up).
//!
//! Every value the operations read is indexed by position, not looked up: a depth's vertex list holds its active
//! vertices (the unknowns) first, then every other vertex whose value is needed — the stencil neighbours of the
//! active ones, the corners of the cells holding samples, and the vertices under the next depth's list — so that
//! a value at any listed vertex is its parents' values at the depth above (nested hats) plus its own correction.

use faer::sparse::linalg::solvers::Llt;
use rayon::prelude::*;

use super::super::basis::{cell_hats, corner_offset, slot_offset, stencil_slot};
use super::super::octree::{key_offset, locate, pack, unpack};
use super::super::solve::{DIRECT_MAX_UNKNOWNS, NONE, REGULARISATION, Samples, System, solve_factored};
use super::field::{Sparse, neighbour, stiffness_row};
use crate::Result;

/// Entries `(j, w)`: item `j` with weight `w`.
type Entries = Vec<(u32, f64)>;

/// Row `q` lists the entries `(j, w)` with `w` the weight of item `j` in row `q`.
pub(super) struct Rows {
    start: Vec<u32>,
    entries: Entries,
}

impl Rows {
    fn row(&self, q: usize) -> &[(u32, f64)] {
        &self.entries[self.start[q] as usize..self.start[q + 1] as usize]
    }
}

/// One depth's unknowns and the structure around them.
pub(super) struct Level {
    pub depth: u32,
    /// Active vertices first (`..active`), then the others whose values are needed.
    pub keys: Vec<u64>,
    pub active: usize,
    /// Each listed vertex's parents at the depth above (indices in its list, `NONE` past the last), all of the
    /// same weight (1 over their count); empty at the coarsest depth.
    parents: Vec<[u32; 8]>,
    parent_weight: Vec<f64>,
    /// For each active vertex of the depth above: this depth's listed vertices under it and their weights (the
    /// transpose of `parents`).
    children_of_above: Rows,
    /// Stencil neighbours of each active vertex (indices in `keys`, `NONE` outside the lattice).
    nbr_listed: Vec<[u32; 27]>,
    /// The same restricted to the active vertices: the block's pattern.
    nbr: Vec<[u32; 27]>,
    /// For each listed vertex that is not active (index less `active`): its active neighbours and their stiffness
    /// entries with it.
    beside_sources: Rows,
    /// The block between active vertices: `L + α S` (single precision: it serves the inner solves only; the
    /// residuals use the exact stencils).
    rows: Vec<[f32; 27]>,
    /// `-∫ V · ∇B_i + α ½ Σ_p a_p B_i(p)` at the active vertices.
    pub rhs: Vec<f64>,
    /// Each sample's cell corners at this depth (indices in `keys`) and its hat values there.
    corners: Vec<[u32; 8]>,
    hats: Vec<[f64; 8]>,
    /// The parents of the next finer depth's listed vertices (indices here), until it takes them.
    under_parents: Vec<[u32; 8]>,
    factor: Option<Llt<usize, f64>>,
    pub iterations: usize,
    /// The last block solve's relative residual.
    pub relative_residual: f64,
    /// The relative residual of this depth's solve in the cascade.
    pub cascade_residual: f64,
    pub direct: bool,
}

/// The vertices of the depth above whose hats make up the hat of `v` (`v`'s parents), and their count.
fn parent_keys(v: [u32; 3]) -> ([u64; 8], usize) {
    let choices: [[u32; 2]; 3] = std::array::from_fn(|a| [v[a] / 2, v[a].div_ceil(2)]);
    let counts: [usize; 3] = std::array::from_fn(|a| if v[a].is_multiple_of(2) { 1 } else { 2 });
    let mut out = [0u64; 8];
    let mut m = 0;
    for z in 0..counts[2] {
        for y in 0..counts[1] {
            for x in 0..counts[0] {
                out[m] = pack(choices[0][x], choices[1][y], choices[2][z]);
                m += 1;
            }
        }
    }
    (out, m)
}

/// The stencil slot from cell corner `a` to cell corner `b`.
const CORNER_SLOTS: [[usize; 8]; 8] = corner_slots();

const fn corner_slots() -> [[usize; 8]; 8] {
    let mut out = [[0; 8]; 8];
    let mut a = 0;
    while a < 8 {
        let mut b = 0;
        while b < 8 {
            let d = [
                (b & 1) as i32 - (a & 1) as i32,
                ((b >> 1) & 1) as i32 - ((a >> 1) & 1) as i32,
                ((b >> 2) & 1) as i32 - ((a >> 2) & 1) as i32,
            ];
            out[a][b] = stencil_slot(d);
            b += 1;
        }
        a += 1;
    }
    out
}

/// In-lattice neighbours absent from the sorted list (filled in later).
const BESIDE: u32 = NONE - 1;

/// The index of each stencil neighbour of every key in the sorted list `keys`: `NONE` outside the lattice of `n`
/// cells, `BESIDE` where the list does not hold it. One merge per slot and chunk of keys.
fn sorted_neighbours(keys: &[u64], n: u32) -> Vec<[u32; 27]> {
    const CHUNK: usize = 4096;
    let offsets: [i64; 27] = std::array::from_fn(|s| key_offset(slot_offset(s)));
    let mut out = vec![[NONE; 27]; keys.len()];
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, rows)| {
        let first = c * CHUNK;
        for (s, &off) in offsets.iter().enumerate() {
            let target0 = (keys[first] as i64 + off).max(0) as u64;
            let mut j = keys.partition_point(|&k| k < target0);
            for (r, row) in rows.iter_mut().enumerate() {
                let k = keys[first + r];
                let target = (k as i64 + off).max(0) as u64;
                while j < keys.len() && keys[j] < target {
                    j += 1;
                }
                if neighbour(unpack(k), s, n).is_some() {
                    row[s] = if j < keys.len() && keys[j] == target { j as u32 } else { BESIDE };
                }
            }
        }
    });
    out
}

/// Replaces each `BESIDE` in the neighbour rows of the sorted `keys` by the index of that neighbour in the list
/// `keys ++ extra` (`extra` sorted): one merge per slot and chunk.
fn fill_beside(rows: &mut [[u32; 27]], keys: &[u64], extra: &[u64]) {
    const CHUNK: usize = 4096;
    let na = keys.len();
    rows.par_chunks_mut(CHUNK).enumerate().for_each(|(c, rows)| {
        let first = c * CHUNK;
        for s in 0..27 {
            let off = key_offset(slot_offset(s));
            let mut j: Option<usize> = None;
            for (r, row) in rows.iter_mut().enumerate() {
                if row[s] != BESIDE {
                    continue;
                }
                let target = (keys[first + r] as i64 + off) as u64;
                let mut at = j.unwrap_or_else(|| extra.partition_point(|&k| k < target));
                while at < extra.len() && extra[at] < target {
                    at += 1;
                }
                j = Some(at);
                row[s] = if at < extra.len() && extra[at] == target { (na + at) as u32 } else { NONE };
            }
        }
    });
}

/// For each listed vertex past the active ones, the active vertices whose stencil reaches it and the stiffness
/// entry between them (the stiffness is symmetric).
fn transpose_beside(nbr_listed: &[[u32; 27]], keys: &[u64], na: usize, n: u32) -> Rows {
    let beside = keys.len() - na;
    let mut start = vec![0u32; beside + 1];
    for row in nbr_listed {
        for &j in row.iter().filter(|&&j| j != NONE && j as usize >= na) {
            start[j as usize - na + 1] += 1;
        }
    }
    for b in 0..beside {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut entries = vec![(0u32, 0.0); start[beside] as usize];
    for (i, row) in nbr_listed.iter().enumerate() {
        if !row.iter().any(|&j| j != NONE && j as usize >= na) {
            continue;
        }
        let stencil = stiffness_row(unpack(keys[i]), n);
        for (s, &j) in row.iter().enumerate().filter(|(_, j)| **j != NONE && **j as usize >= na) {
            let b = j as usize - na;
            entries[fill[b] as usize] = (i as u32, stencil[s]);
            fill[b] += 1;
        }
    }
    Rows { start, entries }
}

impl Level {
    /// Depth `d` with the given active vertices; `under` is the next finer depth's vertex list (its parents are
    /// listed here), `div` the divergence of the normal field against this depth's hats, `alpha` the screening
    /// weight.
    pub(super) fn new(
        active: Vec<u64>,
        under: &[u64],
        samples: &Samples,
        d: u32,
        alpha: f64,
        div: &Sparse,
    ) -> Self {
        let n = 1u32 << d;
        let na = active.len();
        // Stencil neighbours among the active vertices, by a merge per slot (the keys are sorted, and adding a
        // slot's offset keeps them so); the vertices beside them, the samples' cell corners and the finer depth's
        // parents that are not active are listed after them, sorted.
        let mut nbr_listed = sorted_neighbours(&active, n);
        let located: Vec<([u32; 3], [f64; 8])> = samples
            .unit
            .par_iter()
            .map(|u| {
                let (cell, t) = locate(u, d);
                (cell, cell_hats(&t))
            })
            .collect();
        let corner_key = |cell: &[u32; 3], l: usize| {
            let o = corner_offset(l);
            pack(cell[0] + o[0], cell[1] + o[1], cell[2] + o[2])
        };
        let is_active = |k: &u64| active.binary_search(k).is_ok();
        let others: Vec<u64> = located
            .par_iter()
            .flat_map_iter(|(cell, _)| (0..8).map(move |l| corner_key(cell, l)))
            .chain(under.par_iter().flat_map_iter(|&k| {
                let (parents, m) = parent_keys(unpack(k));
                parents.into_iter().take(m)
            }))
            .filter(|k| !is_active(k))
            .collect();
        let mut extra: Vec<u64> = nbr_listed
            .par_iter()
            .zip(&active)
            .flat_map_iter(|(row, &k)| {
                let v = unpack(k);
                (0..27).filter(move |&s| row[s] == BESIDE).map(move |s| {
                    let o = slot_offset(s);
                    pack(
                        (v[0] as i32 + o[0]) as u32,
                        (v[1] as i32 + o[1]) as u32,
                        (v[2] as i32 + o[2]) as u32,
                    )
                })
            })
            .chain(others.into_par_iter())
            .collect();
        extra.par_sort_unstable();
        extra.dedup();
        let find = |k: u64| -> u32 {
            match active.binary_search(&k) {
                Ok(i) => i as u32,
                Err(_) => extra.binary_search(&k).map_or(NONE, |j| (na + j) as u32),
            }
        };
        fill_beside(&mut nbr_listed, &active, &extra);
        let corners: Vec<[u32; 8]> =
            located.par_iter().map(|(cell, _)| std::array::from_fn(|l| find(corner_key(cell, l)))).collect();
        let hats: Vec<[f64; 8]> = located.into_iter().map(|(_, h)| h).collect();
        let under_parents: Vec<[u32; 8]> = under
            .par_iter()
            .map(|&k| {
                let (parents, m) = parent_keys(unpack(k));
                std::array::from_fn(|l| if l < m { find(parents[l]) } else { NONE })
            })
            .collect();
        let mut keys = active;
        keys.extend_from_slice(&extra);
        drop(extra);
        let nbr: Vec<[u32; 27]> =
            nbr_listed.iter().map(|row| row.map(|j| if (j as usize) < na { j } else { NONE })).collect();
        let beside_sources = transpose_beside(&nbr_listed, &keys, na, n);
        let mut rows: Vec<[f64; 27]> = keys[..na]
            .par_iter()
            .zip(&nbr)
            .map(|(&k, nb)| {
                let row = stiffness_row(unpack(k), n);
                std::array::from_fn(|s| if nb[s] == NONE { 0.0 } else { row[s] })
            })
            .collect();
        let mut rhs: Vec<f64> = keys[..na].iter().map(|k| div.get(k).copied().unwrap_or(0.0)).collect();
        for (p, (c, h)) in corners.iter().zip(&hats).enumerate() {
            let a_p = samples.area[p];
            for la in 0..8 {
                let i = c[la] as usize;
                if i >= na {
                    continue;
                }
                rhs[i] += alpha * a_p * 0.5 * h[la];
                let w = alpha * a_p * h[la];
                for lb in 0..8 {
                    let slot = CORNER_SLOTS[la][lb];
                    if nbr[i][slot] != NONE {
                        rows[i][slot] += w * h[lb];
                    }
                }
            }
        }
        let rows: Vec<[f32; 27]> = rows
            .into_par_iter()
            .map(|mut row| {
                row[13] *= 1.0 + REGULARISATION;
                row.map(|v| v as f32)
            })
            .collect();
        Self {
            depth: d,
            keys,
            active: na,
            parents: Vec::new(),
            parent_weight: Vec::new(),
            children_of_above: Rows { start: vec![0], entries: Vec::new() },
            nbr_listed,
            nbr,
            beside_sources,
            rows,
            rhs,
            corners,
            hats,
            under_parents,
            factor: None,
            iterations: 0,
            relative_residual: 0.0,
            cascade_residual: 0.0,
            direct: false,
        }
    }

    /// Links this depth to the depth above, which listed this depth's parents when it was made.
    pub(super) fn link(&mut self, above: &mut Level) {
        self.parents = std::mem::take(&mut above.under_parents);
        self.parent_weight = self
            .keys
            .iter()
            .map(|&k| 1.0 / unpack(k).iter().map(|c| if c % 2 == 0 { 1.0 } else { 2.0 }).product::<f64>())
            .collect();
        // The children of each active vertex above: a merge per offset over this depth's two sorted segments.
        const CHUNK: usize = 2048;
        let n_fine = 1i64 << self.depth;
        let segments = [(&self.keys[..self.active], 0usize), (&self.keys[self.active..], self.active)];
        let coarse = &above.keys[..above.active];
        let weights: [f64; 27] =
            std::array::from_fn(|s| slot_offset(s).iter().map(|&c| if c == 0 { 1.0 } else { 0.5 }).product());
        let pieces: Vec<(Vec<u32>, Entries)> = coarse
            .par_chunks(CHUNK)
            .map(|chunk| {
                // A pointer per slot and segment, set at the first child looked for.
                let mut at = [[usize::MAX; 2]; 27];
                let mut lengths = Vec::with_capacity(chunk.len());
                let mut entries = Vec::with_capacity(chunk.len() * 8);
                for &k in chunk {
                    let before = entries.len();
                    let v = unpack(k);
                    for s in 0..27 {
                        let o = slot_offset(s);
                        let c: [i64; 3] = std::array::from_fn(|a| 2 * i64::from(v[a]) + i64::from(o[a]));
                        if !c.iter().all(|&x| (0..=n_fine).contains(&x)) {
                            continue;
                        }
                        let t = pack(c[0] as u32, c[1] as u32, c[2] as u32);
                        for (g, (segment, base)) in segments.iter().enumerate() {
                            let p = &mut at[s][g];
                            if *p == usize::MAX {
                                *p = segment.partition_point(|&x| x < t);
                            }
                            while *p < segment.len() && segment[*p] < t {
                                *p += 1;
                            }
                            if *p < segment.len() && segment[*p] == t {
                                entries.push(((base + *p) as u32, weights[s]));
                            }
                        }
                    }
                    lengths.push((entries.len() - before) as u32);
                }
                (lengths, entries)
            })
            .collect();
        let mut start = Vec::with_capacity(above.active + 1);
        start.push(0u32);
        let mut entries = Vec::new();
        for (lengths, e) in pieces {
            for len in lengths {
                start.push(start.last().copied().unwrap_or(0) + len);
            }
            entries.extend(e);
        }
        self.children_of_above = Rows { start, entries };
    }

    /// The values of the depths above at this depth's listed vertices, from their totals there.
    pub(super) fn below(&self, totals_above: Option<&[f64]>) -> Vec<f64> {
        let Some(above) = totals_above else { return vec![0.0; self.keys.len()] };
        self.parents
            .par_iter()
            .zip(&self.parent_weight)
            .map(|(p, &w)| w * p.iter().take_while(|&&q| q != NONE).map(|&q| above[q as usize]).sum::<f64>())
            .collect()
    }

    /// Totals (the depths above and this depth's correction) at the listed vertices.
    pub(super) fn totals(&self, below: &[f64], corr: &[f64]) -> Vec<f64> {
        let mut t = below.to_vec();
        t[..self.active].par_iter_mut().zip(corr).for_each(|(t, c)| *t += c);
        t
    }

    /// `χ` at the samples from the totals at this depth's listed vertices (exact when no finer depth adds to it).
    pub(super) fn at_samples(&self, totals: &[f64]) -> Vec<f64> {
        self.corners
            .par_iter()
            .zip(&self.hats)
            .map(|(c, h)| (0..8).map(|l| h[l] * totals[c[l] as usize]).sum())
            .collect()
    }

    /// The residual of the whole system at the active vertices: `rhs` (zero if `None`) less the stiffness against
    /// the totals here, less `finer` (the finer depths' stiffness passed up; empty: none), less the screening of
    /// `χ` at the samples, `at`.
    pub(super) fn residual(
        &self,
        rhs: Option<&[f64]>,
        totals: &[f64],
        finer: &[f64],
        samples: &Samples,
        at: &[f64],
        alpha: f64,
    ) -> Vec<f64> {
        let n = 1u32 << self.depth;
        let mut r: Vec<f64> = (0..self.active)
            .into_par_iter()
            .map(|i| {
                let row = stiffness_row(unpack(self.keys[i]), n);
                let nb = &self.nbr_listed[i];
                let lu: f64 =
                    (0..27).filter(|&s| nb[s] != NONE).map(|s| row[s] * totals[nb[s] as usize]).sum();
                rhs.map_or(0.0, |b| b[i]) - lu - finer.get(i).copied().unwrap_or(0.0)
            })
            .collect();
        for (p, (c, h)) in self.corners.iter().zip(&self.hats).enumerate() {
            let pull = alpha * samples.area[p] * at[p];
            for l in 0..8 {
                if let Some(ri) = r.get_mut(c[l] as usize) {
                    *ri -= pull * h[l];
                }
            }
        }
        r
    }

    /// Solves this depth's block for `residual` (factored when small, otherwise at most `max_iterations` of
    /// conjugate gradients to `tolerance`), adds the solution to `corr` and to `χ` at the samples.
    pub(super) fn correct(
        &mut self,
        residual: &[f64],
        corr: &mut [f64],
        at: &mut [f64],
        max_iterations: usize,
        tolerance: f64,
    ) -> Result<()> {
        let system = System { rows: &self.rows, nbr: &self.nbr };
        let delta = if self.active <= DIRECT_MAX_UNKNOWNS {
            if self.factor.is_none() {
                self.factor = Some(system.factor()?);
            }
            let x = self.factor.as_ref().map_or_else(Vec::new, |f| solve_factored(f, residual));
            self.relative_residual = system.relative_residual(&x, residual);
            self.direct = true;
            x
        } else {
            let (x, iterations, relative_residual) =
                system.conjugate_gradients(residual, max_iterations, tolerance);
            self.iterations += iterations;
            (self.relative_residual, self.direct) = (relative_residual, false);
            x
        };
        corr.par_iter_mut().zip(&delta).for_each(|(c, d)| *c += d);
        let na = self.active;
        at.par_iter_mut().zip(self.corners.par_iter().zip(&self.hats)).for_each(|(chi, (c, h))| {
            *chi +=
                (0..8).filter(|&l| (c[l] as usize) < na).map(|l| h[l] * delta[c[l] as usize]).sum::<f64>();
        });
        Ok(())
    }

    /// The block's exact solution for `b` (a factorisation whatever the size).
    #[cfg(test)]
    pub(super) fn solve_exactly(&self, b: &[f64]) -> Result<Vec<f64>> {
        let system = System { rows: &self.rows, nbr: &self.nbr };
        Ok(solve_factored(&system.factor()?, b))
    }

    /// What this depth's correction `corr` (and, through `finer`, the finer depths') adds to the stiffness
    /// integrals of the depth above at its active vertices: `∫ ∇B_i · ∇χ` at every listed vertex here (the
    /// stiffness is symmetric, so the vertices beside the active ones get it from their active neighbours), then
    /// summed up by the hat nesting (a coarse hat is the sum of the fine hats at its vertex, weight 1, and beside
    /// it, ½ per axis along which they differ).
    pub(super) fn stiffness_up(&self, corr: &[f64], finer: &[f64]) -> Vec<f64> {
        let n = 1u32 << self.depth;
        let na = self.active;
        let mut y = vec![0.0; self.keys.len()];
        y[..na].par_iter_mut().enumerate().for_each(|(i, yi)| {
            let row = stiffness_row(unpack(self.keys[i]), n);
            let nb = &self.nbr_listed[i];
            *yi = (0..27)
                .filter(|&s| (nb[s] as usize) < na)
                .map(|s| row[s] * corr[nb[s] as usize])
                .sum::<f64>()
                + finer.get(i).copied().unwrap_or(0.0);
        });
        y[na..].par_iter_mut().enumerate().for_each(|(b, yb)| {
            *yb = self.beside_sources.row(b).iter().map(|&(i, a)| a * corr[i as usize]).sum();
        });
        let above = self.children_of_above.start.len() - 1;
        (0..above)
            .into_par_iter()
            .map(|q| self.children_of_above.row(q).iter().map(|&(j, w)| w * y[j as usize]).sum())
            .collect()
    }
}
