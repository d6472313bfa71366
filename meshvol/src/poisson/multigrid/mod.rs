//! The solve over the whole hierarchy: the corrections of every depth together minimise one screened Poisson
//! energy.
//!
//! The unknowns are the coefficients of every depth's hats at that depth's active vertices (a hierarchical basis:
//! coarse hats everywhere, fine hats only around the samples), and the energy is that of the finest depth `e`,
//! `∫|∇χ - V|² + α Σ_p a_p (χ(p) - ½)²` with `V` splatted into the hats of the finest depth (or the one above
//! where the samples are sparse) and `α = point_weight 2^e`. The normals go into hats, as PoissonRecon splats them
//! into its basis: a field of point masses would tell the system only which cell a sample lies in (a hat's
//! gradient is constant across a cell), and the screening, which does see the position, would then pull flat
//! faces off their samples.
//!
//! A pass from coarse to fine (the cascade, PoissonRecon's scheme) gives a first solution; conjugate gradients over
//! the whole hierarchy then take up what the cascade leaves: the part of a depth's correction that its few fine functions cannot hold (a fine depth
//! exists only a cell or two around the samples) is carried by the coarser depths, which exist everywhere.
//!
//! Solving each depth for an energy of its own instead (its own splat, `α 2^d`), as this crate did before, moved
//! closed surfaces outward by up to 0.08 % of the volume; the cascade of the one energy alone left the ground
//! under a heap 2 mm off (2.4 % of the heap's volume), which the iterations over the hierarchy remove.
//!
//! The coupling between depths is exact: coarser depths enter a depth's residual through their values at its
//! vertices (the hats are nested), finer depths through their stiffness restricted to it (the transpose of that
//! nesting), the screening through `χ` at the samples.

mod field;
mod krylov;
mod level;

use rayon::prelude::*;

use super::octree::{Octree, unpack};
use super::solve::{Hierarchy, LevelReport, Samples};
use crate::Result;
use field::{Field, Sparse, divergence, divergence_from_above, restrict, splat};
use level::Level;

/// How the hierarchy is solved.
pub(crate) struct Settings {
    pub base_depth: u32,
    /// The finest depth solved (the extraction depth).
    pub depth: u32,
    pub point_weight: f64,
    pub dirichlet: bool,
    /// Most conjugate-gradient iterations of one depth's block in the cascade.
    pub max_iterations: usize,
    /// Relative residual at which a depth's block solve in the cascade stops.
    pub tolerance: f64,
    /// Conjugate-gradient iterations over the whole hierarchy after the cascade.
    pub hierarchy_iterations: usize,
}

/// Conjugate-gradient iterations of a block below the finest depth inside the preconditioner: a few suffice, the
/// outer iterations correct what they leave (1, 2, 5 and 200 gave heap volumes alike within 0.1 % of the volume).
const PRECONDITIONER_BLOCK_ITERATIONS: usize = 3;

/// The same for the finest depth's block, the largest.
const PRECONDITIONER_FINEST_ITERATIONS: usize = 2;

/// The outer iterations stop early when the residual falls below this fraction of its starting value.
const HIERARCHY_TOLERANCE: f64 = 1e-3;

/// What [`solve`] finds.
pub(crate) struct Solution {
    /// The indicator's totals at every depth's active vertices.
    pub hierarchy: Hierarchy,
    /// How each depth's block was solved.
    pub levels: Vec<LevelReport>,
    /// The relative residual of the whole system after each outer iteration.
    pub hierarchy_residuals: Vec<f64>,
}

/// Solves the hierarchy of `tree` from `base_depth` to `depth`: the cascade, then `hierarchy_iterations` of
/// conjugate gradients over all depths.
///
/// # Errors
/// [`crate::Error::Solver`] if a block's factorisation fails.
pub(crate) fn solve(tree: &Octree, samples: &Samples, s: &Settings) -> Result<Solution> {
    let base = s.base_depth;
    let alpha = screening_weight(s);
    let mut levels = build(tree, samples, s);

    // The cascade: each depth solved for the residual that the coarser ones leave.
    let mut x: krylov::Blocks = levels.iter().map(|l| vec![0.0; l.active]).collect();
    let mut at = vec![0.0; samples.unit.len()];
    let mut above: Option<Vec<f64>> = None;
    for (level, corr) in levels.iter_mut().zip(x.iter_mut()) {
        let below = level.below(above.as_deref());
        let totals = level.totals(&below, corr);
        let r = level.residual(Some(&level.rhs), &totals, &[], samples, &at, alpha);
        level.correct(&r, corr, &mut at, s.max_iterations, s.tolerance)?;
        level.cascade_residual = level.relative_residual;
        above = Some(level.totals(&below, corr));
    }
    let inner = krylov::Inner {
        coarse_iterations: PRECONDITIONER_BLOCK_ITERATIONS,
        finest_iterations: PRECONDITIONER_FINEST_ITERATIONS,
        tolerance: s.tolerance,
        alpha,
    };
    let hierarchy_residuals = krylov::conjugate_gradients(
        &mut levels,
        &mut x,
        samples,
        inner,
        s.hierarchy_iterations,
        HIERARCHY_TOLERANCE,
    )?;
    let (totals, _) = krylov::totals(&levels, &x);
    let mut hierarchy = Hierarchy::new(base);
    for (level, t) in levels.iter().zip(&totals) {
        hierarchy
            .set(level.depth, level.keys[..level.active].iter().copied().zip(t.iter().copied()).collect());
    }
    let reports = levels
        .iter()
        .map(|l| LevelReport {
            depth: l.depth,
            unknowns: l.active,
            iterations: l.iterations,
            relative_residual: l.cascade_residual,
            direct: l.direct,
        })
        .collect();
    Ok(Solution { hierarchy, levels: reports, hierarchy_residuals })
}

/// `α`: the point weight at the finest depth's scale.
fn screening_weight(s: &Settings) -> f64 {
    s.point_weight * f64::from(1u32 << s.depth.max(s.base_depth))
}

/// Every depth's unknowns, right-hand side and links to its neighbours in depth, coarsest first.
fn build(tree: &Octree, samples: &Samples, s: &Settings) -> Vec<Level> {
    let (base, e) = (s.base_depth, s.depth.max(s.base_depth));
    let alpha = screening_weight(s);
    // The normal field: each sample splatted into the hats of the extraction depth, or of the depth above where its
    // leaf is coarser (PoissonRecon splats at a depth that follows the sampling density: where samples are sparse,
    // the field stays as smooth as their spacing). One field for every depth: a depth's right-hand side holds the
    // divergence of the samples splatted there and, restricted from their depth, that of the finer-splatted ones;
    // the extraction depth also sees the coarser-splatted ones through the hats of the depth above.
    let leaf = |p: usize| tree.leaf_depth[p].clamp(base, e).max(e.saturating_sub(1));
    let count = (e - base + 1) as usize;
    let own: Vec<Field> = (base..=e)
        .into_par_iter()
        .map(|d| {
            let mut f = Field::default();
            splat(&mut f, samples, d, |p| leaf(p) == d);
            f
        })
        .collect();
    let mut restricted: Vec<Sparse> = Vec::with_capacity(count);
    let mut own_divergence: Vec<Sparse> =
        (0..count).into_par_iter().map(|l| divergence(&own[l], base + l as u32)).collect();
    for l in (0..count).rev() {
        let mut div = std::mem::take(&mut own_divergence[l]);
        if let Some(fine) = restricted.last() {
            for (k, v) in restrict(fine) {
                *div.entry(k).or_default() += v;
            }
        }
        restricted.push(div);
    }
    // Finest first: each depth lists the parents of the next finer depth's vertices.
    let mut levels: Vec<Level> = Vec::with_capacity(count);
    for (l, div) in (0..count).rev().zip(&restricted) {
        let d = base + l as u32;
        let n = 1u32 << d;
        let mut active = tree.vertices(d);
        if s.dirichlet {
            active.retain(|&k| unpack(k).iter().all(|&c| c > 0 && c < n));
        }
        let under = levels.last().map_or(&[][..], |f: &Level| f.keys.as_slice());
        let level = Level::new(active, under, samples, d, alpha, div);
        levels.push(level);
    }
    drop(restricted);
    levels.reverse();
    for l in 1..count {
        let (above, rest) = levels.split_at_mut(l);
        rest[0].link(&mut above[l - 1]);
    }
    if count > 1 {
        let coarse = &own[count - 2];
        let finest = &mut levels[count - 1];
        let n = 1u32 << e;
        let na = finest.active;
        let keys = &finest.keys[..na];
        finest
            .rhs
            .par_iter_mut()
            .zip(keys)
            .for_each(|(r, &k)| *r += divergence_from_above(coarse, unpack(k), n));
    }
    drop(own);
    levels
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    use super::*;

    /// `n` samples on the sphere of radius 0.3 about the cube's centre, with outward normals.
    fn sphere(n: usize) -> Samples {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let (mut unit, mut normal) = (Vec::new(), Vec::new());
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            let d = [r * a.cos(), r * a.sin(), z];
            unit.push(d.map(|c| 0.5 + 0.3 * c));
            normal.push(d);
        }
        let area = vec![4.0 * std::f64::consts::PI * 0.09 / n as f64; n];
        Samples { unit, normal, area }
    }

    fn settings(depth: u32, dirichlet: bool) -> Settings {
        Settings {
            base_depth: 2,
            depth,
            point_weight: 4.0,
            dirichlet,
            max_iterations: 200,
            tolerance: 1e-2,
            hierarchy_iterations: 4,
        }
    }

    fn norm(b: &krylov::Blocks) -> f64 {
        b.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// `A x`, with `A` the whole hierarchy's matrix.
    fn apply(levels: &[Level], x: &krylov::Blocks, samples: &Samples, alpha: f64) -> krylov::Blocks {
        let mut ax = krylov::residuals(levels, x, false, samples, alpha);
        ax.iter_mut().flatten().for_each(|v| *v = -*v);
        ax
    }

    fn random(levels: &[Level], rng: &mut StdRng) -> krylov::Blocks {
        levels.iter().map(|l| (0..l.active).map(|_| rng.random_range(-1.0..1.0)).collect()).collect()
    }

    fn dot(a: &krylov::Blocks, b: &krylov::Blocks) -> f64 {
        a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| x * y).sum()
    }

    /// Symmetry to round-off: `uᵀ A v` and `vᵀ A u` agree to this fraction of `√(uᵀAu vᵀAv)`.
    const SYMMETRY_REL: f64 = 1e-12;

    #[test]
    fn the_hierarchy_matrix_is_symmetric_and_positive_definite() {
        let samples = sphere(2_000);
        for dirichlet in [false, true] {
            let tree = Octree::build(&samples.unit, 6, 3, 1.5);
            let s = settings(tree.effective_depth(), dirichlet);
            let levels = build(&tree, &samples, &s);
            assert!(levels.len() >= 4 && levels.iter().any(|l| l.active < l.keys.len()));
            let alpha = screening_weight(&s);
            let mut rng = StdRng::seed_from_u64(3);
            for _ in 0..3 {
                let (u, v) = (random(&levels, &mut rng), random(&levels, &mut rng));
                let (au, av) = (apply(&levels, &u, &samples, alpha), apply(&levels, &v, &samples, alpha));
                let (uau, vav) = (dot(&u, &au), dot(&v, &av));
                assert!(uau > 0.0 && vav > 0.0);
                let scale = (uau * vav).sqrt();
                assert!(
                    (dot(&u, &av) - dot(&v, &au)).abs() < SYMMETRY_REL * scale,
                    "{} vs {}",
                    dot(&u, &av),
                    dot(&v, &au)
                );
            }
        }
    }

    /// Agreement of the hierarchy's solution with the finest depth's own solve on complete grids (the single
    /// precision of the blocks' factorisation bounds it).
    const NODAL_AGREEMENT: f64 = 1e-5;

    #[test]
    fn on_complete_grids_the_hierarchy_solves_the_finest_depths_system() {
        // Every depth complete: the hats of the finest depth alone span what all depths span, so the solution over
        // the hierarchy, read at the finest vertices, is the finest depth's own system's solution.
        let samples = sphere(600);
        let tree = Octree::build(&samples.unit, 4, 4, 1.5);
        let mut s = settings(4, false);
        s.tolerance = 1e-12;
        let mut levels = build(&tree, &samples, &s);
        let finest = levels.len() - 1;
        assert_eq!(levels[finest].active, 17 * 17 * 17);
        let nodal = levels[finest].solve_exactly(&levels[finest].rhs).unwrap();
        let alpha = screening_weight(&s);
        let mut x: krylov::Blocks = levels.iter().map(|l| vec![0.0; l.active]).collect();
        let inner = krylov::Inner { coarse_iterations: 50, finest_iterations: 50, tolerance: 1e-12, alpha };
        let history = krylov::conjugate_gradients(&mut levels, &mut x, &samples, inner, 200, 1e-12).unwrap();
        assert!(history.last().is_some_and(|&r| r < 1e-10), "{history:?}");
        let (totals, _) = krylov::totals(&levels, &x);
        let scale = nodal.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = totals[finest].iter().zip(&nodal).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst < NODAL_AGREEMENT * scale, "worst {worst} of {scale}");
    }

    /// The residual after 40 iterations from zero, over its start (measured 9e-6; the inner solves of a few
    /// iterations keep it from falling as fast as an exact preconditioner would).
    const FORTY_ITERATIONS_REL: f64 = 1e-4;

    #[test]
    fn the_iterations_take_the_residual_down() {
        let samples = sphere(3_000);
        let tree = Octree::build(&samples.unit, 7, 4, 1.5);
        let s = settings(tree.effective_depth(), false);
        let mut levels = build(&tree, &samples, &s);
        let alpha = screening_weight(&s);
        let mut x: krylov::Blocks = levels.iter().map(|l| vec![0.0; l.active]).collect();
        let start = norm(&krylov::residuals(&levels, &x, true, &samples, alpha));
        let inner = krylov::Inner { coarse_iterations: 3, finest_iterations: 2, tolerance: 1e-2, alpha };
        let history = krylov::conjugate_gradients(&mut levels, &mut x, &samples, inner, 40, 1e-8).unwrap();
        let end = norm(&krylov::residuals(&levels, &x, true, &samples, alpha));
        // The recorded history is the true residual's (the recurrence does not drift).
        assert!(
            (end / start - history.last().copied().unwrap_or(1.0)).abs() < 1e-6,
            "{end} {start} {history:?}"
        );
        assert!(end < FORTY_ITERATIONS_REL * start, "{history:?}");
    }
}
