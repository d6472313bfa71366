//! Parallel reductions whose answer does not depend on the thread count or on which thread stole which work.
//!
//! rayon's `sum`, `fold` and `reduce` split the work where threads happen to steal it, so a floating-point sum
//! adds its terms in an order that changes from run to run; an iterative solver fed such sums drifts by far more
//! than the last bit (a conjugate-gradient run stops an iteration earlier, a RANSAC draw ends on another
//! hypothesis). These reductions split at fixed indices instead: the same input gives the same bits, run after
//! run and on any number of cores.
//!
//! ```
//! use heapscan_pointcloud::parallel::{dot, tree_fold};
//!
//! let a: Vec<f64> = (0..10_000).map(|i| 1.0 / (1.0 + i as f64)).collect();
//! assert_eq!(dot(&a, &a).to_bits(), dot(&a, &a).to_bits());
//! let sum = tree_fold(&a, 256, || 0.0, |s, x| s + x, |x, y| x + y);
//! assert!((sum - a.iter().sum::<f64>()).abs() < 1e-12);
//! ```

/// Items below which [`dot`] adds sequentially.
const DOT_LEAF: usize = 4096;

/// Folds `items` in parallel: runs of at most `leaf` items are folded sequentially from `identity()`, and the
/// partial results are combined pairwise along a split tree fixed by the indices alone.
///
/// `leaf` is clamped to at least 1. Memory: one partial result per thread at each level of the tree that is in
/// flight, not one per leaf.
pub fn tree_fold<I, T, Id, F, C>(items: &[I], leaf: usize, identity: Id, fold: F, combine: C) -> T
where
    I: Sync,
    T: Send,
    Id: Fn() -> T + Sync,
    F: Fn(T, &I) -> T + Sync,
    C: Fn(T, T) -> T + Sync,
{
    fn go<I: Sync, T: Send>(
        items: &[I],
        leaf: usize,
        identity: &(impl Fn() -> T + Sync),
        fold: &(impl Fn(T, &I) -> T + Sync),
        combine: &(impl Fn(T, T) -> T + Sync),
    ) -> T {
        if items.len() <= leaf {
            return items.iter().fold(identity(), fold);
        }
        let (left, right) = items.split_at(items.len() / 2);
        let (a, b) = rayon::join(
            || go(left, leaf, identity, fold, combine),
            || go(right, leaf, identity, fold, combine),
        );
        combine(a, b)
    }
    go(items, leaf.max(1), &identity, &fold, &combine)
}

/// `Σ aᵢ bᵢ` over the common length, in parallel and bit for bit the same on every run.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let idx: Vec<usize> = (0..n.div_ceil(DOT_LEAF)).collect();
    tree_fold(
        &idx,
        1,
        || 0.0,
        |s, &k| {
            let r = k * DOT_LEAF..((k + 1) * DOT_LEAF).min(n);
            s + a[r.clone()].iter().zip(&b[r]).map(|(x, y)| x * y).sum::<f64>()
        },
        |x, y| x + y,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// The same bits on pools of 1, 2 and 7 threads, where rayon's own `sum` may differ in the last bits.
    #[test]
    fn the_answer_is_the_same_whatever_the_threads() {
        let mut rng = StdRng::seed_from_u64(5);
        let a: Vec<f64> = (0..100_003).map(|_| rng.random_range(-1e3..1e3)).collect();
        let b: Vec<f64> = (0..100_003).map(|_| rng.random_range(-1e-3..1e3)).collect();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| (dot(&a, &b), tree_fold(&a, 100, || 0.0, |s, x| s + x * x, |x, y| x + y)))
        };
        let one = on(1);
        for t in [2, 7] {
            let other = on(t);
            assert_eq!(
                (one.0.to_bits(), one.1.to_bits()),
                (other.0.to_bits(), other.1.to_bits()),
                "{t} threads"
            );
        }
        let exact: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((one.0 - exact).abs() <= 1e-9 * exact.abs().max(1.0), "{} vs {exact}", one.0);
        assert_eq!(tree_fold(&[] as &[f64], 0, || 1.5, |s, x| s + x, |x, y| x + y), 1.5);
    }
}
