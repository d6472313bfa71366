//! The next seed: the pixel with the least opened lowness (then the least lowness, then the first in row-major
//! order) among those not yet excluded, from per-row bests that are recomputed only for rows whose exclusions
//! changed since the last search. Only the region where seeds can be is searched.

use std::cmp::Ordering;
use std::ops::Range;

use heapscan_pointcloud::mask::PixelBox;

/// Finds seed after seed while pixels are excluded.
pub(crate) struct SeedFinder<'a> {
    opened: &'a [f32],
    lowness: &'a [f32],
    width: usize,
    excluded: Vec<bool>,
    best: Vec<Option<usize>>,
    dirty: Vec<bool>,
    cols: Range<usize>,
}

impl<'a> SeedFinder<'a> {
    /// Over `opened` and `lowness` (row-major, `width` wide; NaN in `opened` is never a seed), with the pixels
    /// `excluded` from the start; with a `region`, `opened` is NaN outside it and only it is searched.
    pub(crate) fn new(
        opened: &'a [f32],
        lowness: &'a [f32],
        width: usize,
        excluded: Vec<bool>,
        region: Option<PixelBox>,
    ) -> Self {
        let rows = opened.len().div_ceil(width.max(1));
        let (rows_in, cols) = match region {
            Some(b) => (b.y0 as usize..b.y1 as usize, b.x0 as usize..(b.x1 as usize).min(width)),
            None => (0..rows, 0..width),
        };
        let dirty = (0..rows).map(|v| rows_in.contains(&v)).collect();
        Self { opened, lowness, width, excluded, best: vec![None; rows], dirty, cols }
    }

    /// Excludes pixel `i` from later seeds.
    pub(crate) fn exclude(&mut self, i: usize) {
        if !self.excluded[i] {
            self.excluded[i] = true;
            self.dirty[i / self.width] = true;
        }
    }

    /// Seed order: the lower opened value, then the lower lowness, then the first pixel.
    fn order(&self, a: usize, b: usize) -> Ordering {
        self.opened[a]
            .total_cmp(&self.opened[b])
            .then(self.lowness[a].total_cmp(&self.lowness[b]))
            .then(a.cmp(&b))
    }

    /// The best pixel left, `None` when every candidate is excluded.
    pub(crate) fn next(&mut self) -> Option<usize> {
        for v in 0..self.best.len() {
            if self.dirty[v] {
                self.best[v] = self.row_best(v);
                self.dirty[v] = false;
            }
        }
        self.best.iter().flatten().copied().min_by(|&a, &b| self.order(a, b))
    }

    /// Row `v`'s least (opened, lowness) key among the pixels left, the first pixel on ties: `order` within a
    /// row.
    fn row_best(&self, v: usize) -> Option<usize> {
        let row = v * self.width + self.cols.start..(v * self.width + self.cols.end).min(self.opened.len());
        let mut best: Option<(u64, usize)> = None;
        for i in row {
            if self.excluded[i] || !self.opened[i].is_finite() {
                continue;
            }
            let key = u64::from(total_key(self.opened[i])) << 32 | u64::from(total_key(self.lowness[i]));
            if best.is_none_or(|(k, _)| key < k) {
                best = Some((key, i));
            }
        }
        best.map(|(_, i)| i)
    }
}

/// `x`'s bits as an unsigned key that sorts as `f32::total_cmp` does (negative values' bits flipped, the
/// sign bit set on the others).
pub(crate) fn total_key(x: f32) -> u32 {
    let b = x.to_bits();
    if b >> 31 == 1 { !b } else { b | 0x8000_0000 }
}

/// The value whose [`total_key`] is `k`.
pub(crate) fn from_total_key(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & 0x7fff_ffff } else { !k })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_follow_the_brute_force_order_as_pixels_are_excluded() {
        let (w, h) = (7usize, 5usize);
        // Opened values with ties (broken by lowness, then by index) and one invalid pixel.
        let opened: Vec<f32> =
            (0..w * h).map(|i| if i == 9 { f32::NAN } else { ((i * 5) % 4) as f32 }).collect();
        let lowness: Vec<f32> = (0..w * h).map(|i| ((i * 3) % 5) as f32).collect();
        let mut excluded = vec![false; w * h];
        excluded[0] = true;
        let mut finder = SeedFinder::new(&opened, &lowness, w, excluded.clone(), None);
        let mut found = Vec::new();
        while let Some(s) = finder.next() {
            // Brute force over everything not excluded.
            let brute = (0..w * h).filter(|&i| !excluded[i] && opened[i].is_finite()).min_by(|&a, &b| {
                opened[a].total_cmp(&opened[b]).then(lowness[a].total_cmp(&lowness[b])).then(a.cmp(&b))
            });
            assert_eq!(Some(s), brute);
            found.push(s);
            // Exclude the seed and its right neighbour, as a square around a seed would.
            for i in [s, (s + 1).min(w * h - 1)] {
                finder.exclude(i);
                excluded[i] = true;
            }
        }
        assert!(found.len() >= 15 && !found.contains(&9) && !found.contains(&0), "{found:?}");
    }

    #[test]
    fn the_total_key_sorts_as_total_cmp() {
        let v = [f32::NEG_INFINITY, -3.5, -1e-30, -0.0, 0.0, 1e-30, 2.0, f32::INFINITY, -f32::NAN, f32::NAN];
        for a in v {
            for b in v {
                assert_eq!(total_key(a).cmp(&total_key(b)), a.total_cmp(&b), "{a} {b}");
            }
            assert_eq!(from_total_key(total_key(a)).to_bits(), a.to_bits(), "{a}");
        }
    }

    #[test]
    fn searching_only_the_region_finds_the_same_seeds() {
        let (w, h) = (9usize, 8usize);
        let region = PixelBox { x0: 2, y0: 1, x1: 7, y1: 6 };
        let inside = |i: usize| (2..7).contains(&(i % w)) && (1..6).contains(&(i / w));
        let opened: Vec<f32> =
            (0..w * h).map(|i| if inside(i) { ((i * 7) % 5) as f32 } else { f32::NAN }).collect();
        let lowness: Vec<f32> = (0..w * h).map(|i| ((i * 3) % 4) as f32).collect();
        let mut all = SeedFinder::new(&opened, &lowness, w, vec![false; w * h], None);
        let mut within = SeedFinder::new(&opened, &lowness, w, vec![false; w * h], Some(region));
        let mut n = 0;
        while let Some(s) = all.next() {
            assert_eq!(within.next(), Some(s));
            all.exclude(s);
            within.exclude(s);
            n += 1;
        }
        assert_eq!(within.next(), None);
        assert_eq!(n, 25);
    }
}
