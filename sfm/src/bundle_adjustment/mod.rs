//! Bundle adjustment, our own: Levenberg–Marquardt on the reprojection error with a robust loss, the points
//! eliminated by the Schur complement, the reduced camera system solved by dense Cholesky (faer) or, for many
//! camera parameters, by preconditioned conjugate gradients.
//!
//! As in COLMAP, *what* is solved ([`BundleConfig`]: which images move, which intrinsics are refined, the
//! gauge) is kept apart from *how* ([`BundleOptions`]) and from *what happened* ([`BundleSummary`]).
//!
//! Parametrisation: a pose `cam_from_world = (R, t)` moves by `R ← exp([δω]×) R`, `t ← t + δt`, so the
//! derivative of `x_cam = R X + t` is `−[R X]×` in δω and the identity in δt; intrinsics `f, cx, cy, k1, k2`
//! and points move additively.

mod loss;
mod schur;

use std::time::Instant;

pub use loss::Loss;

use crate::error::{Error, Result};
use crate::reconstruction::Reconstruction;

/// How to solve.
#[derive(Debug, Clone)]
pub struct BundleOptions {
    /// Robust loss on the reprojection error.
    pub loss: Loss,
    /// Most Levenberg–Marquardt iterations.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this share.
    pub function_tolerance: f64,
    /// Stop when the step is smaller than this share of the parameters' norm.
    pub parameter_tolerance: f64,
    /// Initial damping λ (relative to the diagonal of JᵀJ).
    pub initial_lambda: f64,
    /// Above this many camera-side parameters the reduced system is solved by conjugate gradients.
    pub dense_max_parameters: usize,
}

impl Default for BundleOptions {
    fn default() -> Self {
        Self {
            loss: Loss::SoftL1(1.0),
            max_iterations: 100,
            function_tolerance: 1e-7,
            parameter_tolerance: 1e-10,
            initial_lambda: 1e-4,
            dense_max_parameters: 3000,
        }
    }
}

impl BundleOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if !self.loss.is_valid() {
            return Err(Error::option("loss", "scale must be positive"));
        }
        if self.max_iterations == 0 || !(self.initial_lambda.is_finite() && self.initial_lambda > 0.0) {
            return Err(Error::option("max_iterations/initial_lambda", "must be positive"));
        }
        Ok(())
    }
}

/// What to solve.
#[derive(Debug, Clone, Default)]
pub struct BundleConfig {
    /// Images whose poses move (others that see the same points enter as constant).
    pub images: Vec<usize>,
    /// Images among `images` whose pose is held (the gauge's origin).
    pub constant_poses: Vec<usize>,
    /// `(image, axis)`: translation components held (the gauge's scale).
    pub constant_translation: Vec<(usize, usize)>,
    /// Refine the focal length.
    pub refine_focal: bool,
    /// Refine the principal point.
    pub refine_principal_point: bool,
    /// Refine k1 and k2.
    pub refine_distortion: bool,
    /// Hold every point (pose-only refinement).
    pub constant_points: bool,
}

impl BundleConfig {
    /// Every registered image, the first held and the second's largest translation component held too, so
    /// that position, rotation and scale are fixed.
    pub fn global(reconstruction: &Reconstruction) -> Self {
        let images = reconstruction.registered();
        let mut config = Self { images: images.clone(), ..Default::default() };
        if let Some(&first) = images.first() {
            config.constant_poses.push(first);
        }
        if let Some(&second) = images.get(1)
            && let Some(pose) = reconstruction.images[second].cam_from_world
        {
            let t = pose.translation.vector;
            let axis = (0..3).max_by(|&a, &b| t[a].abs().total_cmp(&t[b].abs())).unwrap_or(0);
            config.constant_translation.push((second, axis));
        }
        config
    }

    /// One image's pose against fixed points.
    pub fn pose_only(image: usize) -> Self {
        Self { images: vec![image], constant_points: true, ..Default::default() }
    }
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The cost stopped falling.
    FunctionTolerance,
    /// The step became negligible.
    ParameterTolerance,
    /// The iteration limit was reached.
    MaxIterations,
    /// No step lowered the cost even with large damping.
    NoProgress,
    /// Nothing to solve.
    Empty,
}

/// What happened.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BundleSummary {
    /// Iterations run (accepted and rejected steps).
    pub iterations: usize,
    /// Cost before, ½ Σ ρ(|r|²).
    pub initial_cost: f64,
    /// Cost after.
    pub final_cost: f64,
    /// Root-mean-square reprojection error before (px).
    pub initial_rms_px: f64,
    /// Root-mean-square reprojection error after (px).
    pub final_rms_px: f64,
    /// Observations in the problem.
    pub observations: usize,
    /// Camera-side parameters (poses and intrinsics).
    pub camera_parameters: usize,
    /// Points that moved.
    pub points: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// Wall time (s).
    pub seconds: f64,
}

/// Refines the reconstruction in place.
///
/// # Errors
/// [`Error::Option`] for bad options or a configuration that names unregistered images.
pub fn bundle_adjust(
    reconstruction: &mut Reconstruction,
    config: &BundleConfig,
    options: &BundleOptions,
) -> Result<BundleSummary> {
    options.validate()?;
    let start = Instant::now();
    let problem = schur::Problem::new(reconstruction, config)?;
    let mut summary = BundleSummary {
        iterations: 0,
        initial_cost: 0.0,
        final_cost: 0.0,
        initial_rms_px: 0.0,
        final_rms_px: 0.0,
        observations: problem.observation_count(),
        camera_parameters: problem.camera_parameters(),
        points: problem.variable_points(),
        termination: Termination::Empty,
        seconds: 0.0,
    };
    if summary.observations == 0 || (summary.camera_parameters == 0 && summary.points == 0) {
        return Ok(summary);
    }
    let (cost, sq) = problem.cost(reconstruction, &options.loss);
    summary.initial_cost = cost;
    summary.initial_rms_px = (sq / summary.observations as f64).sqrt();
    let mut cost = cost;
    let mut lambda = options.initial_lambda;
    let mut nu = 2.0;
    summary.termination = Termination::MaxIterations;
    while summary.iterations < options.max_iterations {
        summary.iterations += 1;
        let Some(step) = problem.step(reconstruction, &options.loss, lambda, options.dense_max_parameters)
        else {
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e16 {
                summary.termination = Termination::NoProgress;
                break;
            }
            continue;
        };
        let saved = problem.save(reconstruction);
        problem.apply(reconstruction, &step);
        let (new_cost, _) = problem.cost(reconstruction, &options.loss);
        let rho =
            if step.predicted_reduction > 0.0 { (cost - new_cost) / step.predicted_reduction } else { -1.0 };
        if new_cost.is_finite() && new_cost < cost && rho > 0.0 {
            let relative = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
            cost = new_cost;
            lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
            nu = 2.0;
            if relative < options.function_tolerance {
                summary.termination = Termination::FunctionTolerance;
                break;
            }
            if step.norm
                < options.parameter_tolerance
                    * (problem.parameter_norm(reconstruction) + options.parameter_tolerance)
            {
                summary.termination = Termination::ParameterTolerance;
                break;
            }
        } else {
            problem.restore(reconstruction, saved);
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e16 {
                summary.termination = Termination::NoProgress;
                break;
            }
        }
    }
    let (final_cost, sq) = problem.cost(reconstruction, &options.loss);
    summary.final_cost = final_cost;
    summary.final_rms_px = (sq / summary.observations as f64).sqrt();
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}
