//! Nearest and second-nearest neighbours of two images' descriptors by one matrix product per block of rows
//! and branch-free sweeps over the products, compiled for the CPU's vector instructions; the tables they fill
//! can be extended when keypoints are appended to either image.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

use super::Best;
use crate::features::{DESCRIPTOR_LEN, Features};

/// Rows of the first image's descriptors per matrix product (bounds memory to `BLOCK · n₂` floats).
const BLOCK: usize = 128;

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
    // A lane that never saw a value above −∞ holds nothing (its second is −∞ too).
    for l in (0..LANES).filter(|&l| id[l] != u32::MAX) {
        push(m1[l], m2[l], id[l]);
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

/// The nearest two neighbours of every keypoint of each of two images among the other's: what matches are
/// selected from ([`super::select_matches`]), kept so that keypoints appended to either image later (the affine
/// views) cost only their own distances.
#[derive(Debug, Clone, Default)]
pub struct NearestTables {
    pub(super) a: Vec<Best>,
    pub(super) b: Vec<Best>,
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

#[cfg(test)]
mod tests {
    use super::super::tests::random_features;
    use super::super::{MatchOptions, select_matches};
    use super::*;
    use crate::features::Keypoint;
    use rand::{Rng, SeedableRng, rngs::StdRng};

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
}
