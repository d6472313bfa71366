//! Which samples lie around each sample: the lists that pivots and emptiness tests look at.

use std::sync::OnceLock;

use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::KnnIndex;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// Bits per axis of a packed grid cell.
const CELL_BITS: u32 = 21;

/// Which samples a [`Neighbourhoods`] lists around each sample.
#[derive(Clone, Copy)]
pub(crate) enum Around {
    /// Every sample within this radius (m), the sample itself included, in no particular order.
    Within(f32),
    /// This many nearest samples, the sample itself excluded, nearest first.
    Nearest(usize),
}

/// Samples around each sample, found on the k-d tree the first time a sample's list is asked for (from any
/// thread) and kept: a larger ball needs the lists of the few samples it still works on, not of all.
pub(crate) struct Neighbourhoods<'i> {
    index: &'i KnnIndex,
    points: &'i [Point3<f32>],
    around: Around,
    /// Each list, with the squared distance to the nearest other sample in it (infinite if none).
    lists: Vec<OnceLock<(Box<[u32]>, f32)>>,
}

impl<'i> Neighbourhoods<'i> {
    pub(crate) fn new(index: &'i KnnIndex, points: &'i [Point3<f32>], around: Around) -> Self {
        let lists = (0..points.len()).map(|_| OnceLock::new()).collect();
        Self { index, points, around, lists }
    }

    pub(crate) fn of(&self, i: u32) -> &[u32] {
        &self.lists[i as usize]
            .get_or_init(|| {
                let p = &self.points[i as usize];
                let found = match self.around {
                    Around::Within(radius) => self.index.within(p, radius),
                    Around::Nearest(count) => self.index.nearest(p, count + 1),
                };
                let mut nearest2 = f32::INFINITY;
                let mut list: Vec<u32> = Vec::with_capacity(found.len());
                for n in found {
                    if n.index != i {
                        nearest2 = nearest2.min(n.dist2);
                    } else if matches!(self.around, Around::Nearest(_)) {
                        continue;
                    }
                    list.push(n.index);
                }
                if let Around::Nearest(count) = self.around {
                    list.truncate(count);
                }
                (list.into_boxed_slice(), nearest2)
            })
            .0
    }

    /// Finds every list of a [`Around::Within`] neighbourhood at once, on a grid of cubes whose side is the
    /// radius: the samples of a cube look only at the 27 cubes around it, gathered once for all of them, which
    /// costs a fraction of one k-d search per sample. Lists found so stay lists of the same samples; does nothing
    /// for [`Around::Nearest`] or when the grid would need more than 2²¹ cubes along an axis (the lists are
    /// then found one by one when asked for).
    pub(crate) fn find_all(&self) {
        let Around::Within(radius) = self.around else { return };
        let Some(lo) = self.points.iter().map(|p| p.coords).reduce(|a, b| a.inf(&b)) else { return };
        let hi = self.points.iter().map(|p| p.coords).fold(lo, |a, b| a.sup(&b));
        let cells_across = ((hi - lo).max() / radius).floor();
        if !(radius > 0.0 && cells_across < (1u32 << CELL_BITS) as f32 - 2.0) {
            return;
        }
        let cell_of = |p: &Point3<f32>| -> [u32; 3] {
            std::array::from_fn(|a| (((p[a] - lo[a]) / radius).floor().max(0.0) as u32) + 1)
        };
        let pack = |c: [u32; 3]| {
            u64::from(c[0]) | (u64::from(c[1]) << CELL_BITS) | (u64::from(c[2]) << (2 * CELL_BITS))
        };
        let mut keyed: Vec<(u64, u32)> =
            self.points.iter().enumerate().map(|(i, p)| (pack(cell_of(p)), i as u32)).collect();
        keyed.sort_unstable();
        let mut cells: FxHashMap<u64, (usize, usize)> = FxHashMap::default();
        let mut start = 0;
        for end in 1..=keyed.len() {
            if end == keyed.len() || keyed[end].0 != keyed[start].0 {
                cells.insert(keyed[start].0, (start, end));
                start = end;
            }
        }
        let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
        let r2 = radius * radius;
        let occupied: Vec<(usize, usize)> = cells.values().copied().collect();
        occupied.par_iter().with_min_len(16).for_each(|&(start, end)| {
            let c = cell_of(&self.points[order[start] as usize]);
            let mut around: Vec<(u32, Point3<f32>)> = Vec::with_capacity(27 * (end - start));
            for dz in 0..3 {
                for dy in 0..3 {
                    for dx in 0..3 {
                        let key = pack([c[0] + dx - 1, c[1] + dy - 1, c[2] + dz - 1]);
                        if let Some(&(s, e)) = cells.get(&key) {
                            around.extend(order[s..e].iter().map(|&j| (j, self.points[j as usize])));
                        }
                    }
                }
            }
            for &i in &order[start..end] {
                let p = self.points[i as usize];
                let mut nearest2 = f32::INFINITY;
                let inside = |q: &Point3<f32>| (q - p).norm_squared() <= r2;
                let mut list = Vec::with_capacity(around.iter().filter(|(_, q)| inside(q)).count());
                for &(j, q) in &around {
                    let d2 = (q - p).norm_squared();
                    if d2 <= r2 {
                        list.push(j);
                        if j != i {
                            nearest2 = nearest2.min(d2);
                        }
                    }
                }
                // Only this thread fills this sample's list; a list already found lazily holds the same samples.
                let _ = self.lists[i as usize].set((list.into_boxed_slice(), nearest2));
            }
        });
    }

    /// The distance to the nearest other sample, if this sample's list has been found and holds one.
    pub(crate) fn nearest_distance(&self, i: u32) -> Option<f64> {
        let (_, d2) = self.lists[i as usize].get()?;
        d2.is_finite().then(|| f64::from(*d2).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng, rngs::StdRng};

    use super::*;

    #[test]
    fn lists_found_on_the_grid_are_those_of_the_k_d_tree() {
        // A noisy sheet with a cluster and a lone sample, so some cubes are crowded and some lists empty.
        let mut rng = StdRng::seed_from_u64(7);
        let mut points: Vec<Point3<f32>> = (0..2_000)
            .map(|_| {
                let (x, y) = (rng.random_range(0.0..10.0f32), rng.random_range(0.0..10.0f32));
                Point3::new(x, y, 0.1 * x.sin() + rng.random_range(-0.05..0.05))
            })
            .collect();
        points.extend(
            (0..200).map(|_| Point3::new(rng.random_range(5.0..5.2), 5.0, rng.random_range(0.0..0.2))),
        );
        points.push(Point3::new(30.0, 30.0, 30.0));
        let index = KnnIndex::new(&points).unwrap();
        let lazy = Neighbourhoods::new(&index, &points, Around::Within(0.6));
        let grid = Neighbourhoods::new(&index, &points, Around::Within(0.6));
        grid.find_all();
        let mut listed = 0;
        for i in 0..points.len() as u32 {
            assert!(grid.lists[i as usize].get().is_some(), "sample {i} has no list");
            let (mut a, mut b) = (lazy.of(i).to_vec(), grid.of(i).to_vec());
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "sample {i}");
            assert_eq!(lazy.nearest_distance(i), grid.nearest_distance(i), "sample {i}");
            listed += b.len();
        }
        assert!(listed > 10 * points.len(), "{listed} neighbours in all");
        assert_eq!(grid.of(points.len() as u32 - 1), [points.len() as u32 - 1]);
    }
}
