//! The adaptive octree: which cells and basis functions exist at each depth.
//!
//! Coordinates are integer lattice coordinates at a depth `d`: a cell `(i, j, k)` covers
//! `[i, i+1] × [j, j+1] × [k, k+1] · 2^-d` of the unit cube, and a vertex `(i, j, k)` sits at `(i, j, k) · 2^-d`.
//! Both are packed into one `u64` key (21 bits per axis).

use rustc_hash::FxHashMap;

/// Bits per axis in a packed key.
const AXIS_BITS: u32 = 21;
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

/// Packs lattice coordinates into a key.
pub(crate) fn pack(x: u32, y: u32, z: u32) -> u64 {
    u64::from(x) | (u64::from(y) << AXIS_BITS) | (u64::from(z) << (2 * AXIS_BITS))
}

/// What adding the lattice offset `o` to a vertex adds to its key (when the vertex it reaches is in the lattice):
/// keys stay sorted when one offset is added to each.
pub(crate) fn key_offset(o: [i32; 3]) -> i64 {
    i64::from(o[0]) + (i64::from(o[1]) << AXIS_BITS) + (i64::from(o[2]) << (2 * AXIS_BITS))
}

/// Unpacks a key into lattice coordinates.
pub(crate) fn unpack(key: u64) -> [u32; 3] {
    [
        (key & AXIS_MASK) as u32,
        ((key >> AXIS_BITS) & AXIS_MASK) as u32,
        ((key >> (2 * AXIS_BITS)) & AXIS_MASK) as u32,
    ]
}

/// The cell at depth `d` that holds a point of the unit cube, and the point's position inside it (each in [0, 1]).
pub(crate) fn locate(u: &[f64; 3], depth: u32) -> ([u32; 3], [f64; 3]) {
    let n = f64::from(1u32 << depth);
    let mut cell = [0u32; 3];
    let mut t = [0.0; 3];
    for a in 0..3 {
        let s = u[a] * n;
        let c = s.floor().clamp(0.0, n - 1.0);
        cell[a] = c as u32;
        t[a] = (s - c).clamp(0.0, 1.0);
    }
    (cell, t)
}

/// The active cells of every depth from `0` to `depth`.
pub(crate) struct Octree {
    /// Depths up to this one hold every cell.
    pub full_depth: u32,
    /// Sorted keys of the active cells at each depth past `full_depth` (empty vectors for the full depths).
    pub cells: Vec<Vec<u64>>,
    /// How many points lie in cells that exist at each depth (the octree reaches them).
    pub reached: Vec<usize>,
    /// The depth of each point's leaf: the first past `full_depth` whose cell holds at most `samples_per_node`
    /// points, or `depth`.
    pub leaf_depth: Vec<u32>,
}

impl Octree {
    /// Builds the octree over points in the unit cube: a cell is split while it holds more than
    /// `samples_per_node` points and is shallower than `depth`; the cells of every depth past `full_depth` are
    /// those that hold points, dilated by one ring so that the functions around the points have full support.
    pub(crate) fn build(points: &[[f64; 3]], depth: u32, full_depth: u32, samples_per_node: f64) -> Self {
        let mut cells = vec![Vec::new(); depth as usize + 1];
        let mut reached = vec![0; depth as usize + 1];
        let mut leaf_depth = vec![depth; points.len()];
        // Points still inside a split cell at the current depth.
        let mut live: Vec<usize> = (0..points.len()).collect();
        for d in 0..=depth {
            reached[d as usize] = live.len();
            let mut counts: FxHashMap<u64, u32> = FxHashMap::default();
            for &i in &live {
                let (c, _) = locate(&points[i], d);
                *counts.entry(pack(c[0], c[1], c[2])).or_default() += 1;
            }
            if d > full_depth {
                cells[d as usize] = dilate(counts.keys().copied(), d);
            }
            // Points in cells that are not split stop here.
            live.retain(|&i| {
                let (c, _) = locate(&points[i], d);
                let count = counts.get(&pack(c[0], c[1], c[2])).copied().unwrap_or(0);
                let split = d < full_depth || f64::from(count) > samples_per_node;
                if !split {
                    leaf_depth[i] = d;
                }
                split
            });
        }
        Self { full_depth, cells, reached, leaf_depth }
    }

    /// The deepest depth that at least two thirds of the points reach: finer cells exist only around denser
    /// clusters, so a surface extracted there would have more triangles, not more detail. (With half, the 20k-point
    /// torus and capsule fixtures were drawn a depth finer, with 4× the triangles and 3–6× the volume error.)
    pub(crate) fn effective_depth(&self) -> u32 {
        let total = self.reached.first().copied().unwrap_or(0);
        self.reached.iter().rposition(|&r| 3 * r >= 2 * total).unwrap_or(0) as u32
    }

    /// Whether every cell exists at depth `d`.
    pub(crate) fn is_full(&self, d: u32) -> bool {
        d <= self.full_depth
    }

    /// Sorted keys of the vertices of the active cells at depth `d` (every lattice vertex at a full depth).
    pub(crate) fn vertices(&self, d: u32) -> Vec<u64> {
        let n = 1u32 << d;
        if self.is_full(d) {
            let mut keys = Vec::with_capacity(((n + 1) as usize).pow(3));
            for z in 0..=n {
                for y in 0..=n {
                    for x in 0..=n {
                        keys.push(pack(x, y, z));
                    }
                }
            }
            keys.sort_unstable();
            return keys;
        }
        let mut keys = Vec::with_capacity(self.cells[d as usize].len() * 2);
        for &cell in &self.cells[d as usize] {
            let [x, y, z] = unpack(cell);
            for corner in 0..8u32 {
                keys.push(pack(x + (corner & 1), y + ((corner >> 1) & 1), z + ((corner >> 2) & 1)));
            }
        }
        keys.sort_unstable();
        keys.dedup();
        keys
    }
}

/// The cells within one ring (26-neighbourhood) of the given cells, inside the lattice of depth `d`, sorted.
fn dilate(cells: impl Iterator<Item = u64>, d: u32) -> Vec<u64> {
    let n = 1i64 << d;
    let mut out = Vec::new();
    for key in cells {
        let [x, y, z] = unpack(key).map(i64::from);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (a, b, c) = (x + dx, y + dy, z + dz);
                    if (0..n).contains(&a) && (0..n).contains(&b) && (0..n).contains(&c) {
                        out.push(pack(a as u32, b as u32, c as u32));
                    }
                }
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip() {
        let key = pack(5, 1_000_000, 2_097_151);
        assert_eq!(unpack(key), [5, 1_000_000, 2_097_151]);
    }

    #[test]
    fn locate_clamps_the_far_face_into_the_last_cell() {
        let (cell, t) = locate(&[1.0, 0.0, 0.3], 2);
        assert_eq!(cell, [3, 0, 1]);
        assert!((t[0] - 1.0).abs() < 1e-12 && t[1].abs() < 1e-12 && (t[2] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn a_single_point_refines_only_around_itself() {
        // One point cannot pass samples_per_node = 0.5 only once: it splits every cell it lies in.
        let tree = Octree::build(&[[0.3, 0.3, 0.3]], 4, 1, 0.5);
        assert!(tree.is_full(1));
        // Depth 2: the point's cell (1,1,1) and its 26 neighbours, all inside the 4³ lattice.
        assert_eq!(tree.cells[2].len(), 27);
        // Depth 4: the point's cell (4,4,4) dilated: 27 cells and their 4³ = 64 vertices.
        assert_eq!(tree.cells[4].len(), 27);
        assert_eq!(tree.vertices(4).len(), 64);
        assert_eq!(tree.vertices(1).len(), 27);
    }

    #[test]
    fn sparse_cells_stop_splitting() {
        // Two points: a cell with one point is not split when samples_per_node = 1.5.
        let tree = Octree::build(&[[0.1, 0.1, 0.1], [0.9, 0.9, 0.9]], 5, 1, 1.5);
        assert!(tree.cells[2].is_empty() && tree.cells[5].is_empty());
        assert_eq!(tree.reached, [2, 2, 0, 0, 0, 0]);
        assert_eq!(tree.effective_depth(), 1);
    }
}
