//! Conjugate gradients on the whole hierarchy, preconditioned by one block Gauss–Seidel sweep over the depths.
//!
//! The hierarchical basis couples the depths strongly (a coarse hat and the fine hats under it are far from
//! orthogonal, and the screening weighs every depth at the same samples), so block Gauss–Seidel alone contracts
//! the error only by 0.5–0.9 a sweep: an open sheet of samples (a heap and its ground) kept its ground 2 mm off
//! after the cascade and needed a dozen sweeps to settle. As the preconditioner of conjugate gradients the same
//! sweep needs four.

use rayon::prelude::*;

use super::super::solve::Samples;
use super::level::Level;
use crate::Result;

/// One vector per depth, over its active vertices.
pub(super) type Blocks = Vec<Vec<f64>>;

fn dot(a: &Blocks, b: &Blocks) -> f64 {
    a.iter().zip(b).map(|(x, y)| heapscan_pointcloud::parallel::dot(x, y)).sum()
}

/// `y += s x`, depth by depth.
fn axpy(y: &mut Blocks, s: f64, x: &Blocks) {
    y.iter_mut().zip(x).for_each(|(y, x)| y.par_iter_mut().zip(x).for_each(|(y, x)| *y += s * x));
}

/// How the preconditioner's block solves run.
#[derive(Clone, Copy)]
pub(super) struct Inner {
    /// Conjugate-gradient iterations of a block below the finest depth.
    pub coarse_iterations: usize,
    /// Conjugate-gradient iterations of the finest depth's block.
    pub finest_iterations: usize,
    /// The relative residual at which a block solve stops sooner.
    pub tolerance: f64,
    /// The screening weight.
    pub alpha: f64,
}

/// The totals at every depth's listed vertices and `χ` at the samples for the corrections `x`.
pub(super) fn totals(levels: &[Level], x: &Blocks) -> (Blocks, Vec<f64>) {
    let mut out: Blocks = Vec::with_capacity(levels.len());
    for (level, corr) in levels.iter().zip(x) {
        let below = level.below(out.last().map(Vec::as_slice));
        out.push(level.totals(&below, corr));
    }
    let at = levels.last().zip(out.last()).map_or_else(Vec::new, |(l, t)| l.at_samples(t));
    (out, at)
}

/// `b - A x` at every depth (`b` the right-hand sides, or zero).
pub(super) fn residuals(
    levels: &[Level],
    x: &Blocks,
    with_rhs: bool,
    samples: &Samples,
    alpha: f64,
) -> Blocks {
    let (totals, at) = totals(levels, x);
    let count = levels.len();
    let mut finer: Blocks = vec![Vec::new(); count];
    for l in (1..count).rev() {
        finer[l - 1] = levels[l].stiffness_up(&x[l], &finer[l]);
    }
    levels
        .par_iter()
        .zip(&totals)
        .zip(&finer)
        .map(|((level, t), f)| {
            level.residual(with_rhs.then_some(level.rhs.as_slice()), t, f, samples, &at, alpha)
        })
        .collect()
}

/// One block Gauss–Seidel sweep for `A z = r` from `z = 0`: from the depth below the finest to the coarsest, then
/// back up to the finest. The finest depth is solved on the way up only: solving it on the way down as well
/// changed no heap volume by more than 0.001 % and costs the most of any depth.
fn precondition(levels: &mut [Level], r: &Blocks, samples: &Samples, inner: Inner) -> Result<Blocks> {
    let count = levels.len();
    let mut z: Blocks = levels.iter().map(|l| vec![0.0; l.active]).collect();
    let mut at = vec![0.0; samples.unit.len()];
    let iterations =
        |l: usize| if l + 1 == count { inner.finest_iterations } else { inner.coarse_iterations };
    // On the way down the coarser depths are still zero.
    let mut finer: Blocks = vec![Vec::new(); count];
    let down_from = if count > 1 { count - 1 } else { count };
    for l in (0..down_from).rev() {
        let zeros = vec![0.0; levels[l].keys.len()];
        let res = levels[l].residual(Some(&r[l]), &zeros, &finer[l], samples, &at, inner.alpha);
        levels[l].correct(&res, &mut z[l], &mut at, iterations(l), inner.tolerance)?;
        if l > 0 {
            finer[l - 1] = levels[l].stiffness_up(&z[l], &finer[l]);
        }
    }
    // On the way up: the totals from the depths above, this depth's correction, the finer depths' as left there.
    let mut above = levels[0].totals(&levels[0].below(None), &z[0]);
    for l in 1..count {
        let below = levels[l].below(Some(&above));
        let t = levels[l].totals(&below, &z[l]);
        let res = levels[l].residual(Some(&r[l]), &t, &finer[l], samples, &at, inner.alpha);
        levels[l].correct(&res, &mut z[l], &mut at, iterations(l), inner.tolerance)?;
        if l + 1 < count {
            above = levels[l].totals(&below, &z[l]);
        }
    }
    Ok(z)
}

/// At most `iterations` of flexible preconditioned conjugate gradients on `A x = b` from `x`, stopping once the
/// residual is below `tolerance` of its starting value; returns the relative residual after each iteration.
///
/// # Errors
/// [`crate::Error::Solver`] if a block's factorisation fails.
pub(super) fn conjugate_gradients(
    levels: &mut [Level],
    x: &mut Blocks,
    samples: &Samples,
    inner: Inner,
    iterations: usize,
    tolerance: f64,
) -> Result<Vec<f64>> {
    let mut history = Vec::new();
    if iterations == 0 {
        return Ok(history);
    }
    let mut r = residuals(levels, x, true, samples, inner.alpha);
    let r0 = dot(&r, &r).sqrt();
    if r0 == 0.0 {
        return Ok(history);
    }
    let mut z = precondition(levels, &r, samples, inner)?;
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    while history.len() < iterations {
        let mut ap = residuals(levels, &p, false, samples, inner.alpha);
        ap.iter_mut().for_each(|b| b.par_iter_mut().for_each(|v| *v = -*v));
        let pap = dot(&p, &ap);
        if pap <= 0.0 || rz <= 0.0 {
            break;
        }
        let step = rz / pap;
        axpy(x, step, &p);
        let r_old = r.clone();
        axpy(&mut r, -step, &ap);
        let relative = dot(&r, &r).sqrt() / r0;
        history.push(relative);
        if relative < tolerance || history.len() == iterations {
            break;
        }
        let z_new = precondition(levels, &r, samples, inner)?;
        // Polak–Ribière: with inexact block solves the preconditioner is not quite a fixed operator.
        let mut change = r.clone();
        axpy(&mut change, -1.0, &r_old);
        let beta = (dot(&z_new, &change) / rz).max(0.0);
        rz = dot(&z_new, &r);
        z = z_new;
        p.iter_mut().zip(&z).for_each(|(p, z)| p.par_iter_mut().zip(z).for_each(|(p, z)| *p = z + beta * *p));
    }
    Ok(history)
}
