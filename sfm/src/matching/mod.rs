//! Descriptor matching (nearest neighbour by one matrix product per block, Lowe's ratio test, mutual check)
//! and the choice of image pairs: sequential in capture order with a window and loop closure (the paper's
//! O(n)), or exhaustive.

mod nearest;

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

pub use self::nearest::{NearestTables, nearest_tables};
use crate::error::{Error, Result};
use crate::features::Features;

/// Options of descriptor matching.
#[derive(Debug, Clone)]
pub struct MatchOptions {
    /// Lowe's ratio: keep a match when the nearest distance is below this times the second nearest (0.8).
    pub ratio: f32,
    /// Largest descriptor distance of a match (unit descriptors; COLMAP: 0.7).
    pub max_distance: f32,
    /// Keep only matches that are each other's nearest neighbour.
    pub mutual: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self { ratio: 0.8, max_distance: 0.7, mutual: true }
    }
}

impl MatchOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return Err(Error::option("ratio", "must be in (0, 1]"));
        }
        if !(self.max_distance > 0.0 && self.max_distance <= 2.0) {
            return Err(Error::option("max_distance", "must be in (0, 2]"));
        }
        Ok(())
    }
}

/// A putative correspondence: keypoint `a` of the first image, `b` of the second.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    /// Keypoint in the first image.
    pub a: u32,
    /// Keypoint in the second image.
    pub b: u32,
}

/// Nearest and second-nearest squared distances and the nearest index.
#[derive(Debug, Clone, Copy)]
struct Best {
    d1: f32,
    d2: f32,
    index: u32,
}

impl Best {
    const NONE: Best = Best { d1: f32::INFINITY, d2: f32::INFINITY, index: u32::MAX };

    /// Combines the two nearest of two disjoint candidate sets.
    fn merge(&mut self, other: &Best) {
        if other.d1 < self.d1 {
            self.d2 = self.d1.min(other.d2);
            self.d1 = other.d1;
            self.index = other.index;
        } else {
            self.d2 = self.d2.min(other.d1);
        }
    }

    /// As [`Best::merge`], where `other`'s candidates have the smaller indices (it wins ties).
    fn merge_earlier(&mut self, other: &Best) {
        let mut earlier = *other;
        earlier.merge(self);
        *self = earlier;
    }

    #[inline]
    fn push(&mut self, d: f32, index: u32) {
        if d < self.d1 {
            self.d2 = self.d1;
            self.d1 = d;
            self.index = index;
        } else if d < self.d2 {
            self.d2 = d;
        }
    }
}

/// Matches the descriptors of two images.
///
/// Squared distances between unit descriptors are `2 − 2 a·b`, so the nearest neighbours come from one
/// matrix product per block of rows.
///
/// # Errors
/// [`Error::Option`] for bad options.
pub fn match_features(a: &Features, b: &Features, options: &MatchOptions) -> Result<Vec<Match>> {
    options.validate()?;
    select_matches(&nearest_tables(a, b, None), options)
}

/// The matches that pass the distance, ratio and mutual tests in nearest-neighbour tables.
///
/// # Errors
/// [`Error::Option`] for bad options.
pub fn select_matches(tables: &NearestTables, options: &MatchOptions) -> Result<Vec<Match>> {
    options.validate()?;
    if tables.b.len() < 2 {
        return Ok(Vec::new());
    }
    Ok(select(&tables.a, &tables.b, options))
}

/// Guided matching: nearest neighbours among the keypoints of the second image that lie within
/// `max_epipolar_px` of the epipolar line `F · x` of each keypoint of the first, with the ratio test and
/// mutual check taken within those candidates, so that repeated texture elsewhere in the image no longer
/// hides a correct match.
///
/// # Errors
/// [`Error::Option`] for bad options or a non-positive band.
pub fn guided_match(
    a: &Features,
    b: &Features,
    fundamental: &Matrix3<f64>,
    max_epipolar_px: f64,
    options: &MatchOptions,
) -> Result<Vec<Match>> {
    options.validate()?;
    if !(max_epipolar_px.is_finite() && max_epipolar_px > 0.0) {
        return Err(Error::option("max_epipolar_px", "must be positive"));
    }
    let (na, nb) = (a.len(), b.len());
    if na == 0 || nb < 2 {
        return Ok(Vec::new());
    }
    let pb: Vec<(f64, f64)> = b.keypoints.iter().map(|k| (k.x as f64, k.y as f64)).collect();
    // Per keypoint of `a`: the candidates in the band and their squared descriptor distances.
    let candidates: Vec<Vec<(u32, f32)>> = (0..na)
        .into_par_iter()
        .map(|i| {
            let k = a.keypoints[i];
            let l = fundamental * Vector3::new(k.x as f64, k.y as f64, 1.0);
            let norm = (l.x * l.x + l.y * l.y).sqrt();
            if norm <= f64::EPSILON {
                return Vec::new();
            }
            let da = a.descriptor(i);
            pb.iter()
                .enumerate()
                .filter(|(_, (x, y))| ((l.x * x + l.y * y + l.z) / norm).abs() <= max_epipolar_px)
                .map(|(j, _)| {
                    let dot: f32 = da.iter().zip(b.descriptor(j)).map(|(p, q)| p * q).sum();
                    (j as u32, (2.0 - 2.0 * dot).max(0.0))
                })
                .collect()
        })
        .collect();
    let mut best_a = vec![Best::NONE; na];
    let mut best_b = vec![Best::NONE; nb];
    for (i, cands) in candidates.iter().enumerate() {
        for &(j, d) in cands {
            best_a[i].push(d, j);
            best_b[j as usize].push(d, i as u32);
        }
    }
    Ok(select(&best_a, &best_b, options))
}

/// Applies the distance, ratio and mutual tests to nearest-neighbour tables.
fn select(best_a: &[Best], best_b: &[Best], options: &MatchOptions) -> Vec<Match> {
    let ratio2 = options.ratio * options.ratio;
    let max2 = options.max_distance * options.max_distance;
    let mut matches = Vec::new();
    for (i, best) in best_a.iter().enumerate() {
        // Strict: two equally near neighbours (even at distance 0) are ambiguous.
        if best.index == u32::MAX || best.d1 > max2 || best.d1 >= ratio2 * best.d2 {
            continue;
        }
        if options.mutual && best_b[best.index as usize].index != i as u32 {
            continue;
        }
        matches.push(Match { a: i as u32, b: best.index });
    }
    matches
}

/// Which image pairs to match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairSelection {
    /// Each image with the next `window` in capture order, plus the first `loop_closure` images with the last
    /// `loop_closure` (a walk around the heap that comes back to its start).
    Sequential {
        /// Neighbours ahead of each image.
        window: usize,
        /// Images at each end matched across the loop.
        loop_closure: usize,
    },
    /// Every pair.
    Exhaustive,
}

impl Default for PairSelection {
    fn default() -> Self {
        Self::Sequential { window: 3, loop_closure: 2 }
    }
}

impl PairSelection {
    /// The pairs `(i, j)`, `i < j`, of `n` images in capture order, without repeats.
    pub fn pairs(&self, n: usize) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        match *self {
            Self::Exhaustive => {
                for i in 0..n {
                    for j in i + 1..n {
                        pairs.push((i, j));
                    }
                }
            }
            Self::Sequential { window, loop_closure } => {
                for i in 0..n {
                    for j in i + 1..(i + 1 + window).min(n) {
                        pairs.push((i, j));
                    }
                }
                let k = loop_closure.min(n / 2);
                for i in 0..k {
                    for j in n - k..n {
                        if j > i + window {
                            pairs.push((i, j));
                        }
                    }
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{DESCRIPTOR_LEN, Keypoint};
    use rand::{Rng, SeedableRng, rngs::StdRng};

    pub(super) fn random_features(n: usize, rng: &mut StdRng) -> Features {
        let mut descriptors = Vec::with_capacity(n * DESCRIPTOR_LEN);
        for _ in 0..n {
            let d: Vec<f32> = (0..DESCRIPTOR_LEN).map(|_| rng.random::<f32>()).collect();
            let l = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            descriptors.extend(d.iter().map(|x| x / l));
        }
        let keypoints = (0..n).map(|i| Keypoint { x: i as f32, y: 0.0, size: 1.0, angle: 0.0 }).collect();
        Features { keypoints, descriptors }
    }

    #[test]
    fn permuted_copies_match_back_exactly_across_blocks() {
        let mut rng = StdRng::seed_from_u64(7);
        let a = random_features(2500, &mut rng);
        // b holds a's descriptors in reverse order, slightly perturbed, plus distractors.
        let mut b = random_features(600, &mut rng);
        for i in (0..a.len()).rev() {
            let mut d: Vec<f32> = a.descriptor(i).iter().map(|x| x + 0.002 * rng.random::<f32>()).collect();
            let l = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= l);
            b.descriptors.extend(d);
            b.keypoints.push(Keypoint { x: 0.0, y: 0.0, size: 1.0, angle: 0.0 });
        }
        let m = match_features(&a, &b, &MatchOptions::default()).unwrap();
        assert_eq!(m.len(), a.len());
        for x in &m {
            assert_eq!(x.b as usize, 600 + (a.len() - 1 - x.a as usize));
        }
    }

    #[test]
    fn ratio_test_drops_ambiguous_matches() {
        let mut rng = StdRng::seed_from_u64(3);
        let a = random_features(50, &mut rng);
        // Every descriptor of `a` appears twice in `b`: nearest and second nearest tie.
        let mut b = Features::default();
        for i in 0..a.len() {
            for _ in 0..2 {
                b.descriptors.extend_from_slice(a.descriptor(i));
                b.keypoints.push(Keypoint { x: 0.0, y: 0.0, size: 1.0, angle: 0.0 });
            }
        }
        assert!(match_features(&a, &b, &MatchOptions::default()).unwrap().is_empty());
    }

    #[test]
    fn sequential_pairs_are_linear_in_the_image_count() {
        let s = PairSelection::Sequential { window: 2, loop_closure: 1 };
        assert_eq!(s.pairs(5), vec![(0, 1), (0, 2), (0, 4), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]);
        assert_eq!(s.pairs(100).len(), 99 + 98 + 1);
        assert_eq!(PairSelection::Exhaustive.pairs(8).len(), 28);
    }
}
