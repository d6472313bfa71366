//! Descriptor matching (nearest neighbour by one matrix product per block, Lowe's ratio test, mutual check)
//! and the choice of image pairs: sequential in capture order with a window and loop closure (the paper's
//! O(n)), or exhaustive.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::features::{DESCRIPTOR_LEN, Features};

/// Rows of the first image's descriptors per matrix product (bounds memory to `BLOCK · n₂` floats).
const BLOCK: usize = 128;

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

/// Nearest and second-nearest dot products (unit descriptors: larger is nearer) and the nearest index.
#[derive(Clone, Copy)]
struct TopTwo {
    dot1: f32,
    dot2: f32,
    index: u32,
}

impl TopTwo {
    /// As squared distances, `2 − 2 a·b`.
    fn into_best(self) -> Best {
        if self.index == u32::MAX {
            return Best::NONE;
        }
        Best { d1: (2.0 - 2.0 * self.dot1).max(0.0), d2: (2.0 - 2.0 * self.dot2).max(0.0), index: self.index }
    }
}

/// Lanes of the vectorised scans.
const LANES: usize = 8;

/// Columns of the product taken in per sweep over the second image's running nearest neighbours.
const SWEEP: usize = 4;

/// One sweep of the nearest-neighbour tables over `SWEEP` columns of the product, compiled for the CPU's
/// vector instructions (pulp dispatches to the best the CPU has).
struct Sweep<'a> {
    cols: [&'a [f32]; SWEEP],
    /// Columns that are real (the others are padding).
    count: usize,
    /// Keypoint of the first image of column 0.
    first: u32,
    best_a: &'a mut Vec<Best>,
    nearest_b: &'a mut NearestDots,
}

impl pulp::WithSimd for Sweep<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        for col in &self.cols[..self.count] {
            self.best_a.push(top_two(col).into_best());
        }
        self.nearest_b.update(self.cols, self.first);
    }
}

/// The larger of two values (without `f32::max`'s NaN handling, which costs vector instructions).
#[inline(always)]
fn larger(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// The smaller of two values.
#[inline(always)]
fn smaller(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// The two largest values of `dots` and the index of the largest (the first on ties).
#[inline(always)]
fn top_two(dots: &[f32]) -> TopTwo {
    let mut m1 = [f32::NEG_INFINITY; LANES];
    let mut m2 = [f32::NEG_INFINITY; LANES];
    let mut id = [u32::MAX; LANES];
    let chunks = dots.chunks_exact(LANES);
    let tail = chunks.remainder();
    for (c, chunk) in chunks.enumerate() {
        for l in 0..LANES {
            let x = chunk[l];
            let nearer = x > m1[l];
            m2[l] = larger(m2[l], smaller(m1[l], x));
            m1[l] = larger(m1[l], x);
            id[l] = if nearer { (c * LANES + l) as u32 } else { id[l] };
        }
    }
    let mut best = TopTwo { dot1: f32::NEG_INFINITY, dot2: f32::NEG_INFINITY, index: u32::MAX };
    let mut push = |x: f32, second: f32, index: u32| {
        if x > best.dot1 || (x == best.dot1 && index < best.index) {
            best.dot2 = best.dot1.max(second);
            best.dot1 = x;
            best.index = index;
        } else {
            best.dot2 = best.dot2.max(x);
        }
    };
    for l in 0..LANES {
        if id[l] != u32::MAX {
            push(m1[l], m2[l], id[l]);
        } else if m2[l] > f32::NEG_INFINITY {
            push(m2[l], f32::NEG_INFINITY, u32::MAX);
        }
    }
    let offset = dots.len() - tail.len();
    for (k, &x) in tail.iter().enumerate() {
        push(x, f32::NEG_INFINITY, (offset + k) as u32);
    }
    best
}

/// For every keypoint of the second image, the two largest dot products seen so far and the index of the
/// largest, stored column-wise so that one keypoint of the first image updates all of them in one sweep.
struct NearestDots {
    dot1: Vec<f32>,
    dot2: Vec<f32>,
    index: Vec<u32>,
}

impl NearestDots {
    fn new(n: usize) -> Self {
        Self { dot1: vec![f32::NEG_INFINITY; n], dot2: vec![f32::NEG_INFINITY; n], index: vec![u32::MAX; n] }
    }

    /// Takes in the dot products of keypoints `first..first + SWEEP` with all of them, several columns per
    /// sweep so that the running state is read and written once for all.
    #[inline(always)]
    fn update(&mut self, cols: [&[f32]; SWEEP], first: u32) {
        let n = self.dot1.len();
        let cols = cols.map(|c| &c[..n]);
        let (dot1, dot2, index) = (&mut self.dot1[..n], &mut self.dot2[..n], &mut self.index[..n]);
        for j in 0..n {
            let (mut d1, mut d2, mut id) = (dot1[j], dot2[j], index[j]);
            for (k, col) in cols.iter().enumerate() {
                let x = col[j];
                let nearer = x > d1;
                d2 = larger(d2, smaller(d1, x));
                d1 = larger(d1, x);
                id = if nearer { first + k as u32 } else { id };
            }
            (dot1[j], dot2[j], index[j]) = (d1, d2, id);
        }
    }

    fn into_best(self) -> Vec<Best> {
        (0..self.dot1.len())
            .map(|j| TopTwo { dot1: self.dot1[j], dot2: self.dot2[j], index: self.index[j] }.into_best())
            .collect()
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

/// The nearest two neighbours of every keypoint of each of two images among the other's: what matches are
/// selected from ([`select_matches`]), kept so that keypoints appended to either image later (the affine
/// views) cost only their own distances.
#[derive(Debug, Clone, Default)]
pub struct NearestTables {
    a: Vec<Best>,
    b: Vec<Best>,
}

/// The nearest-neighbour tables of two images' descriptors. `known` holds the tables of leading keypoints
/// of both (`a`'s first `n` and `b`'s first `m`, as an earlier call on fewer keypoints returned them): only
/// the distances that involve the keypoints after those are computed. Tables of other sizes are ignored.
pub fn nearest_tables(a: &Features, b: &Features, known: Option<&NearestTables>) -> NearestTables {
    let (na, nb) = (a.len(), b.len());
    let known = known.filter(|k| k.a.len() <= na && k.b.len() <= nb && !k.a.is_empty() && !k.b.is_empty());
    let Some(known) = known else {
        let (ta, tb) = tables_block(a, 0..na, b, 0..nb);
        return NearestTables { a: ta, b: tb };
    };
    let (na0, nb0) = (known.a.len(), known.b.len());
    // Old rows of `a` against the new keypoints of `b`; new rows of `a` against all of `b`.
    let (old_a, new_b) = tables_block(a, 0..na0, b, nb0..nb);
    let (new_a, all_b) = tables_block(a, na0..na, b, 0..nb);
    let mut ta = known.a.clone();
    ta.iter_mut().zip(&old_a).for_each(|(t, x)| t.merge(x));
    ta.extend(new_a);
    let mut tb = all_b;
    tb[..nb0].iter_mut().zip(&known.b).for_each(|(t, x)| t.merge_earlier(x));
    tb[nb0..].iter_mut().zip(&new_b).for_each(|(t, x)| t.merge_earlier(x));
    NearestTables { a: ta, b: tb }
}

/// Nearest-neighbour tables of `a`'s keypoints `rows` among `b`'s keypoints `cols` (for those rows) and of
/// `b`'s `cols` among `a`'s `rows` (for those columns), indices counted in the whole images.
fn tables_block(
    a: &Features,
    rows: std::ops::Range<usize>,
    b: &Features,
    cols: std::ops::Range<usize>,
) -> (Vec<Best>, Vec<Best>) {
    let nb = cols.len();
    if rows.is_empty() || nb == 0 {
        return (vec![Best::NONE; rows.len()], vec![Best::NONE; nb]);
    }
    let db = MatRef::from_row_major_slice(
        &b.descriptors[cols.start * DESCRIPTOR_LEN..cols.end * DESCRIPTOR_LEN],
        nb,
        DESCRIPTOR_LEN,
    );
    let arch = pulp::Arch::new();
    // Blocks of `a` in parallel, each thread with one product buffer (nb × BLOCK, column-major, so that the
    // dot products of one keypoint of `a` with all of `b` are contiguous) reused from block to block.
    let blocks: Vec<(Vec<Best>, Vec<Best>)> = rows
        .clone()
        .step_by(BLOCK)
        .collect::<Vec<_>>()
        .into_par_iter()
        .map_init(
            || Mat::<f32>::zeros(nb, BLOCK),
            |dots, start| {
                let count_rows = BLOCK.min(rows.end - start);
                let da = MatRef::from_row_major_slice(
                    &a.descriptors[start * DESCRIPTOR_LEN..(start + count_rows) * DESCRIPTOR_LEN],
                    count_rows,
                    DESCRIPTOR_LEN,
                );
                matmul(
                    dots.as_mut().subcols_mut(0, count_rows),
                    Accum::Replace,
                    db,
                    da.transpose(),
                    1.0,
                    Par::Seq,
                );
                let dots = dots.as_ref();
                // In dot-product space (nearer = larger), with branch-free sweeps compiled for the CPU's
                // vector instructions.
                let mut best_a = Vec::with_capacity(count_rows);
                let mut nearest_b = NearestDots::new(nb);
                let column = |i: usize| -> std::borrow::Cow<'_, [f32]> {
                    match dots.col(i).try_as_col_major() {
                        Some(c) => std::borrow::Cow::Borrowed(c.as_slice()),
                        None => std::borrow::Cow::Owned(dots.col(i).iter().copied().collect()),
                    }
                };
                // Past the last row, columns that are nearer to nothing.
                let padding =
                    if count_rows.is_multiple_of(SWEEP) { Vec::new() } else { vec![f32::NEG_INFINITY; nb] };
                for i in (0..count_rows).step_by(SWEEP) {
                    let count = SWEEP.min(count_rows - i);
                    let cols: [std::borrow::Cow<'_, [f32]>; SWEEP] = std::array::from_fn(|k| {
                        if k < count { column(i + k) } else { std::borrow::Cow::Borrowed(&padding[..]) }
                    });
                    let cols: [&[f32]; SWEEP] = std::array::from_fn(|k| &*cols[k]);
                    arch.dispatch(Sweep {
                        cols,
                        count,
                        first: (start + i) as u32,
                        best_a: &mut best_a,
                        nearest_b: &mut nearest_b,
                    });
                }
                (best_a, nearest_b.into_best())
            },
        )
        .collect();
    let mut best_a = Vec::with_capacity(rows.len());
    let mut best_b = vec![Best::NONE; nb];
    for (ba, bb) in blocks {
        best_a.extend(ba);
        for (acc, x) in best_b.iter_mut().zip(bb) {
            acc.merge(&x);
        }
    }
    // Column indices of `b` counted in the whole image.
    let offset = cols.start as u32;
    best_a.iter_mut().filter(|x| x.index != u32::MAX).for_each(|x| x.index += offset);
    (best_a, best_b)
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
    use crate::features::Keypoint;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn random_features(n: usize, rng: &mut StdRng) -> Features {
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
    fn appended_keypoints_extend_the_tables_as_if_computed_whole() {
        let mut rng = StdRng::seed_from_u64(11);
        let a = random_features(700, &mut rng);
        // b: copies of some of a's descriptors (perturbed) among distractors, so that matches exist.
        let mut b = random_features(300, &mut rng);
        for i in (0..a.len()).step_by(3) {
            let mut d: Vec<f32> = a.descriptor(i).iter().map(|x| x + 0.01 * rng.random::<f32>()).collect();
            let l = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= l);
            b.descriptors.extend(d);
            b.keypoints.push(Keypoint { x: 0.0, y: 0.0, size: 1.0, angle: 0.0 });
        }
        let prefix = |f: &Features, n: usize| Features {
            keypoints: f.keypoints[..n].to_vec(),
            descriptors: f.descriptors[..n * DESCRIPTOR_LEN].to_vec(),
        };
        let whole = nearest_tables(&a, &b, None);
        let known = nearest_tables(&prefix(&a, 450), &prefix(&b, 320), None);
        let extended = nearest_tables(&a, &b, Some(&known));
        for (x, y) in whole.a.iter().zip(&extended.a).chain(whole.b.iter().zip(&extended.b)) {
            assert_eq!(x.index, y.index);
            assert!((x.d1 - y.d1).abs() < 1e-6 && (x.d2 - y.d2).abs() < 1e-6, "{x:?} against {y:?}");
        }
        let options = MatchOptions::default();
        let m = select_matches(&extended, &options).unwrap();
        assert_eq!(m, select_matches(&whole, &options).unwrap());
        assert!(m.len() > 150, "{} matches", m.len());
        // The known tables alone miss the matches of the appended keypoints.
        assert!(select_matches(&known, &options).unwrap().len() < m.len());
    }

    #[test]
    fn vectorised_scans_find_the_two_nearest_and_the_first_on_ties() {
        let mut rng = StdRng::seed_from_u64(3);
        for n in [1, 2, 7, 8, 9, 31, 100] {
            for ties in [false, true] {
                // With ties: values from a small set, so the largest repeats.
                let dots: Vec<f32> = (0..n)
                    .map(|_| if ties { rng.random_range(0..4) as f32 / 4.0 } else { rng.random::<f32>() })
                    .collect();
                let mut sorted = dots.clone();
                sorted.sort_by(|a, b| b.total_cmp(a));
                let first = dots.iter().position(|&x| x == sorted[0]).unwrap() as u32;
                let t = top_two(&dots);
                assert_eq!((t.dot1, t.index), (sorted[0], first), "n {n}: {dots:?}");
                assert_eq!(t.dot2, if n > 1 { sorted[1] } else { f32::NEG_INFINITY }, "n {n}: {dots:?}");
                // The column-wise sweep agrees, SWEEP columns at a time, the last padded with -∞.
                let mut nearest = NearestDots::new(1);
                for (c, chunk) in dots.chunks(SWEEP).enumerate() {
                    let cols: [[f32; 1]; SWEEP] =
                        std::array::from_fn(|k| [chunk.get(k).copied().unwrap_or(f32::NEG_INFINITY)]);
                    nearest.update(std::array::from_fn(|k| &cols[k][..]), (c * SWEEP) as u32);
                }
                assert_eq!((nearest.dot1[0], nearest.dot2[0], nearest.index[0]), (t.dot1, t.dot2, t.index));
            }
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
