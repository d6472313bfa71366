//! The pieces of the hierarchy's system that are computed once: stencils, the splatted normal field and its
//! divergence at every depth.

use rustc_hash::FxHashMap;

use super::super::basis::{cell_hats, corner_offset, cross_1d, mass_1d, slot_offset, stiff_1d};
use super::super::octree::{locate, pack, unpack};
use super::super::solve::Samples;

/// A function on the lattice vertices of one depth, by packed key (absent: 0).
pub(super) type Sparse = FxHashMap<u64, f64>;

/// The lattice vertex at stencil slot `slot` from `v`, if it lies in the lattice of `n` cells.
pub(super) fn neighbour(v: [u32; 3], slot: usize, n: u32) -> Option<[u32; 3]> {
    let o = slot_offset(slot);
    let w: [i64; 3] = std::array::from_fn(|a| i64::from(v[a]) + i64::from(o[a]));
    w.iter().all(|&c| (0..=i64::from(n)).contains(&c)).then(|| w.map(|c| c as u32))
}

/// `∫ ∇B_v · ∇B_{v+o}` over the unit cube on the lattice of `n` cells: products of 1-D integrals (the face
/// vertices see only their inside cells: the Neumann boundary).
pub(super) fn stiffness(v: [u32; 3], slot: usize, n: u32) -> f64 {
    if v.iter().all(|&c| c > 0 && c < n) {
        return INTERIOR_STIFFNESS[slot] / f64::from(n);
    }
    let o = slot_offset(slot);
    let mass: [f64; 3] = std::array::from_fn(|a| mass_1d(v[a], o[a], n));
    let stiff: [f64; 3] = std::array::from_fn(|a| stiff_1d(v[a], o[a], n));
    (stiff[0] * mass[1] * mass[2] + mass[0] * stiff[1] * mass[2] + mass[0] * mass[1] * stiff[2])
        / f64::from(n)
}

/// The stiffness row of vertex `v` over its 27 stencil slots (0 for slots outside the lattice).
pub(super) fn stiffness_row(v: [u32; 3], n: u32) -> [f64; 27] {
    if v.iter().all(|&c| c > 0 && c < n) {
        let scale = 1.0 / f64::from(n);
        return INTERIOR_STIFFNESS.map(|a| a * scale);
    }
    std::array::from_fn(|slot| if neighbour(v, slot, n).is_some() { stiffness(v, slot, n) } else { 0.0 })
}

/// The stiffness stencil of a vertex away from the cube's faces, times the cell size: 8/3 at the vertex, 0 to its 6
/// face neighbours, -1/6 to the 12 edge neighbours, -1/12 to the 8 corner neighbours (products of 1-D integrals).
const INTERIOR_STIFFNESS: [f64; 27] = interior_stiffness();

const fn interior_stiffness() -> [f64; 27] {
    // 1-D: mass (1/6, 2/3, 1/6), stiffness (-1, 2, -1) for offsets -1, 0, 1.
    let mass = [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0];
    let stiff = [-1.0, 2.0, -1.0];
    let mut out = [0.0; 27];
    let mut slot = 0;
    while slot < 27 {
        let (x, y, z) = (slot % 3, (slot / 3) % 3, slot / 9);
        out[slot] =
            stiff[x] * mass[y] * mass[z] + mass[x] * stiff[y] * mass[z] + mass[x] * mass[y] * stiff[z];
        slot += 1;
    }
    out
}

/// Coefficients of a vector field in the hats of one depth, by vertex key.
pub(super) type Field = FxHashMap<u64, [f64; 3]>;

/// Adds the samples that pass `keep` to `field`, splatted into the hats of depth `d`: `V_k += a_p n_p B_k(p)`.
pub(super) fn splat(field: &mut Field, samples: &Samples, d: u32, keep: impl Fn(usize) -> bool) {
    for p in (0..samples.unit.len()).filter(|&p| keep(p)) {
        let (cell, t) = locate(&samples.unit[p], d);
        let hats = cell_hats(&t);
        for (l, hat) in hats.iter().enumerate() {
            let o = corner_offset(l);
            let v = field.entry(pack(cell[0] + o[0], cell[1] + o[1], cell[2] + o[2])).or_default();
            (0..3).for_each(|a| v[a] += samples.area[p] * samples.normal[p][a] * hat);
        }
    }
}

/// `-∫ V · ∇B_i` at every vertex of depth `d` where it is not zero, `V = Σ_k V_k B_k / h³` given by its
/// coefficients: 1-D integral products in cell units, h² for `∫ B ∂B`, hence the factor `1/h`.
pub(super) fn divergence(field: &Field, d: u32) -> Sparse {
    let n = 1u32 << d;
    let mut div = Sparse::default();
    for (&key, f) in field {
        let k = unpack(key);
        for slot in 0..27 {
            // The vertex `i` that sees `k` at offset `o`: `i = k - o`, the slot opposite.
            let Some(i) = neighbour(k, 26 - slot, n) else { continue };
            let o = slot_offset(slot);
            let mass: [f64; 3] = std::array::from_fn(|a| mass_1d(i[a], o[a], n));
            let cross: [f64; 3] = std::array::from_fn(|a| cross_1d(i[a], o[a], n));
            let c = f[0] * cross[0] * mass[1] * mass[2]
                + f[1] * mass[0] * cross[1] * mass[2]
                + f[2] * mass[0] * mass[1] * cross[2];
            if c != 0.0 {
                *div.entry(pack(i[0], i[1], i[2])).or_default() -= c * f64::from(n);
            }
        }
    }
    div
}

/// `(∫ B^c_k B_i, ∫ B^c_k B_i')` along one axis over `[0, n]` (fine cell units, derivative per fine cell) for the
/// hat of fine vertex `i` and the hat of vertex `k` of the depth above (spanning fine vertices `2k ± 2`): 2-point
/// Gauss on each fine cell, exact for the piecewise-quadratic product.
fn across_depths_1d(i: u32, k: u32, n: u32) -> (f64, f64) {
    let (i, centre) = (i64::from(i), 2 * i64::from(k));
    let (lo, hi) = ((i - 1).max(centre - 2).max(0), (i + 1).min(centre + 2).min(i64::from(n)));
    let g = 0.5 / 3f64.sqrt();
    let (mut mass, mut cross) = (0.0, 0.0);
    for cell in lo..hi {
        for x in [cell as f64 + 0.5 - g, cell as f64 + 0.5 + g] {
            let coarse = (1.0 - (x - centre as f64).abs() / 2.0).max(0.0);
            let dx = x - i as f64;
            let (fine, slope) = if dx.abs() < 1.0 { (1.0 - dx.abs(), -dx.signum()) } else { (0.0, 0.0) };
            mass += 0.5 * coarse * fine;
            cross += 0.5 * coarse * slope;
        }
    }
    (mass, cross)
}

/// `-∫ V · ∇B_i` for fine vertex `v` (`n` cells) of a field given in the hats of the depth above,
/// `V = Σ_k V_k B^c_k / H³` (`H = 2h`): the same products of 1-D integrals, over `8 h³`.
pub(super) fn divergence_from_above(coarse: &Field, v: [u32; 3], n: u32) -> f64 {
    let axis: [[Option<(u32, f64, f64)>; 3]; 3] = std::array::from_fn(|a| {
        std::array::from_fn(|j| {
            let k = i64::from(v[a] / 2) - 1 + j as i64;
            (k >= 0 && 2 * k <= i64::from(n) && (i64::from(v[a]) - 2 * k).abs() <= 2).then(|| {
                let (m, c) = across_depths_1d(v[a], k as u32, n);
                (k as u32, m, c)
            })
        })
    });
    let mut sum = 0.0;
    for z in axis[2].iter().flatten() {
        for y in axis[1].iter().flatten() {
            for x in axis[0].iter().flatten() {
                if let Some(f) = coarse.get(&pack(x.0, y.0, z.0)) {
                    sum += f[0] * x.2 * y.1 * z.1 + f[1] * x.1 * y.2 * z.1 + f[2] * x.1 * y.1 * z.2;
                }
            }
        }
    }
    -sum * f64::from(n) / 8.0
}

/// A function's integrals against the hats of depth `d` from those against the hats of depth `d + 1`: a coarse hat
/// is the sum of the fine hats at its vertex (weight 1) and beside it (½ per axis along which they differ).
pub(super) fn restrict(fine: &Sparse) -> Sparse {
    let mut coarse = Sparse::default();
    for (&key, &value) in fine {
        let w = unpack(key);
        let choices: [[u32; 2]; 3] = std::array::from_fn(|a| [w[a] / 2, w[a].div_ceil(2)]);
        let counts: [usize; 3] = std::array::from_fn(|a| if w[a].is_multiple_of(2) { 1 } else { 2 });
        let weight = value / (counts[0] * counts[1] * counts[2]) as f64;
        for z in 0..counts[2] {
            for y in 0..counts[1] {
                for x in 0..counts[0] {
                    *coarse.entry(pack(choices[0][x], choices[1][y], choices[2][z])).or_default() += weight;
                }
            }
        }
    }
    coarse
}
