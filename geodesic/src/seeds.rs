//! The next seed: the pixel with the least opened lowness (then the least lowness, then the first in row-major
//! order) among those not yet excluded, from per-row bests that are recomputed only for rows whose exclusions
//! changed since the last search.

use std::cmp::Ordering;

/// Finds seed after seed while pixels are excluded.
pub(crate) struct SeedFinder<'a> {
    opened: &'a [f32],
    lowness: &'a [f32],
    width: usize,
    excluded: Vec<bool>,
    best: Vec<Option<usize>>,
    dirty: Vec<bool>,
}

impl<'a> SeedFinder<'a> {
    /// Over `opened` and `lowness` (row-major, `width` wide; NaN in `opened` is never a seed), with the pixels
    /// `excluded` from the start.
    pub(crate) fn new(opened: &'a [f32], lowness: &'a [f32], width: usize, excluded: Vec<bool>) -> Self {
        let rows = opened.len().div_ceil(width.max(1));
        Self { opened, lowness, width, excluded, best: vec![None; rows], dirty: vec![true; rows] }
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
                let row = v * self.width..((v + 1) * self.width).min(self.opened.len());
                self.best[v] = row
                    .filter(|&i| !self.excluded[i] && self.opened[i].is_finite())
                    .min_by(|&a, &b| self.order(a, b));
                self.dirty[v] = false;
            }
        }
        self.best.iter().flatten().copied().min_by(|&a, &b| self.order(a, b))
    }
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
        let mut finder = SeedFinder::new(&opened, &lowness, w, excluded.clone());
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
}
