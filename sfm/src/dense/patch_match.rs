//! PatchMatch stereo for one reference view (Bleyer et al. 2011; the red–black schedule of Galliani et al.'s
//! Gipuma, 2015): every pixel holds a slanted plane (depth and normal); random initialisation, propagation of
//! the neighbours' planes, and random refinement with shrinking steps, each hypothesis scored by the
//! bilaterally weighted normalised cross-correlation of the pixel's window with its homography-warped image in
//! each source view, aggregated over the best sources (robust to occlusion).
//!
//! Coarse to fine: the search runs first on images halved `coarse_levels` times, where a pixel's window sees
//! as much of the scene for a quarter of the work per level, and each finer level starts from the planes of
//! the level above and only refines them for `fine_iterations` (the schedule's local steps: near neighbours
//! and small perturbations).
//!
//! Pixels of one colour of a checkerboard only read pixels of the other, so half the image updates in parallel
//! while the other half stays fixed; randomness is seeded per row, level and pass, so results do not depend on
//! the number of threads.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rayon::prelude::*;

use super::ncc::Grid;
use super::propagation::{Hypothesis, Problem, Step};
use super::view::DenseView;

/// Largest window side in samples (`2·(radius/step) + 1`).
pub const MAX_WINDOW_SAMPLES: usize = 15;
/// The cost of a hypothesis no source supports (1 − NCC lies in [0, 2]).
pub const INVALID_COST: f32 = 2.0;
/// A pyramid level is only made while the level above it has at least this many pixels on its shorter side.
const MIN_LEVEL_SIDE: usize = 64;

/// Options of [`patch_match`].
#[derive(Debug, Clone)]
pub struct PatchMatchOptions {
    /// Half the window side (px); COLMAP uses 5.
    pub window_radius: usize,
    /// Distance between window samples (px); 2 samples every other pixel, as Gipuma does, for speed.
    pub window_step: usize,
    /// Spatial spread of the bilateral weights (px).
    pub sigma_spatial: f32,
    /// Grey-level spread of the bilateral weights (grey levels in [0, 1]).
    pub sigma_color: f32,
    /// Iterations (each one red and one black pass) at the coarsest level.
    pub iterations: usize,
    /// Times the images are halved for the coarse-to-fine schedule (0: full resolution only).
    pub coarse_levels: usize,
    /// Iterations at each finer level, starting from the planes of the level above: the schedule's steps from
    /// its first without far neighbours and random planes on (perturbations of ⅛, then 1/16, …).
    pub fine_iterations: usize,
    /// The cost of a hypothesis is the mean over this many best source views.
    pub best_sources: usize,
    /// Grey-level variance below which a window is textureless (no cost).
    pub min_variance: f32,
    /// Seed of the random initialisation and refinement.
    pub seed: u64,
}

impl PatchMatchOptions {
    /// Sets the window's half side (px) and, with it, the bilateral weights' spatial spread: the rule COLMAP
    /// follows too (its `sigma_spatial` defaults to the window radius), so a larger window weighs its rim alike.
    pub fn set_window_radius(&mut self, radius: usize) {
        self.window_radius = radius;
        self.sigma_spatial = radius as f32;
    }
}

impl Default for PatchMatchOptions {
    fn default() -> Self {
        Self {
            window_radius: 4,
            window_step: 2,
            sigma_spatial: 4.0,
            sigma_color: 0.2,
            iterations: 5,
            coarse_levels: 1,
            fine_iterations: 2,
            best_sources: 2,
            min_variance: 1e-5,
            seed: 0,
        }
    }
}

/// Depth, normal and cost per pixel of a reference view.
#[derive(Debug, Clone)]
pub struct DepthMap {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Depth along z per pixel (0: none).
    pub depth: Vec<f32>,
    /// Unit normal in the reference camera frame, facing the camera.
    pub normal: Vec<[f32; 3]>,
    /// 1 − NCC, aggregated over the best sources ([`INVALID_COST`] where no source supports the pixel).
    pub cost: Vec<f32>,
}

fn row_rng(seed: u64, view: usize, level: usize, pass: usize, row: usize) -> StdRng {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for v in [view as u64, level as u64, pass as u64, row as u64] {
        h = (h ^ v).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
    }
    StdRng::seed_from_u64(h)
}

/// The window of pyramid `level`: radius, step and spatial spread halved per level (at least one pixel), so
/// that it covers about the same part of the scene.
fn level_grid(options: &PatchMatchOptions, level: usize) -> Grid {
    let radius = (options.window_radius >> level).max(1);
    let step = (options.window_step >> level).clamp(1, radius);
    Grid::new(radius, step, options.sigma_spatial / (1u32 << level) as f32)
}

/// A scored plane for every pixel of `problem`: `plane(x, y, rng)` gives its depth and normal.
fn scored_state(
    problem: &Problem,
    seed: (u64, usize, usize),
    plane: impl Fn(usize, usize, &mut StdRng) -> (f32, Vector3<f32>) + Sync,
) -> Vec<Hypothesis> {
    let (w, h) = problem.size();
    let mut state = vec![Hypothesis { depth: 1.0, normal: -Vector3::z(), cost: INVALID_COST }; w * h];
    state.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut rng = row_rng(seed.0, seed.1, seed.2, 0, y);
        let mut win = problem.new_window();
        for (x, hyp) in row.iter_mut().enumerate() {
            let (depth, normal) = plane(x, y, &mut rng);
            let cost = if problem.window(x, y, &mut win) {
                problem.cost((x, y), depth, &normal, &win)
            } else {
                INVALID_COST
            };
            *hyp = Hypothesis { depth, normal, cost };
        }
    });
    state
}

/// A random plane for every pixel, scored.
fn random_state(problem: &Problem, seed: (u64, usize, usize)) -> Vec<Hypothesis> {
    scored_state(problem, seed, |x, y, rng| {
        (problem.random_depth(rng), problem.random_normal(&problem.ray(x, y), rng))
    })
}

/// Every pixel of `fine` takes the plane of the coarse pixel over it (a random one where that had none),
/// scored at the fine level.
fn upsampled_state(
    coarse: &Problem,
    coarse_state: &[Hypothesis],
    fine: &Problem,
    seed: (u64, usize, usize),
) -> Vec<Hypothesis> {
    let (cw, ch) = coarse.size();
    scored_state(fine, seed, |x, y, rng| {
        let (xc, yc) = ((x / 2).min(cw - 1), (y / 2).min(ch - 1));
        let c = coarse_state[yc * cw + xc];
        if c.cost < INVALID_COST {
            // The same plane (normal and offset), met by the fine pixel's ray.
            let q = c.depth * c.normal.dot(&coarse.ray(xc, yc));
            let along = c.normal.dot(&fine.ray(x, y));
            let d = if along.abs() < 1e-9 { -1.0 } else { q / along };
            (if d > 0.0 { d } else { c.depth }, c.normal)
        } else {
            (fine.random_depth(rng), fine.random_normal(&fine.ray(x, y), rng))
        }
    })
}

/// Red–black passes of `iterations` (indices into the schedule) over `state`.
fn iterate(
    problem: &Problem,
    state: &mut [Hypothesis],
    iterations: std::ops::Range<usize>,
    seed: (u64, usize, usize),
) {
    if !problem.has_sources() {
        return;
    }
    let (w, _) = problem.size();
    for iteration in iterations {
        let step = Step::of_iteration(iteration);
        for colour in 0..2 {
            let pass = 1 + 2 * iteration + colour;
            let previous = state.to_vec();
            state.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                let mut rng = row_rng(seed.0, seed.1, seed.2, pass, y);
                let mut win = problem.new_window();
                for x in ((y + colour) % 2..w).step_by(2) {
                    row[x] = problem.update(x, y, &previous, &step, &mut rng, &mut win);
                }
            });
        }
    }
}

/// PatchMatch depth and normals of `views[reference]` against `sources` within the depth range
/// `[depth_min, depth_max]`; the reference's index seeds it.
pub fn patch_match(
    views: &[DenseView],
    reference: usize,
    sources: &[usize],
    depth_range: (f64, f64),
    options: &PatchMatchOptions,
) -> DepthMap {
    // The pyramid of the reference (first) and its sources: level 0 the views themselves.
    let full: Vec<&DenseView> =
        std::iter::once(&views[reference]).chain(sources.iter().map(|&s| &views[s])).collect();
    let mut coarse: Vec<Vec<DenseView>> = Vec::new();
    for _ in 0..options.coarse_levels {
        let above: Vec<&DenseView> = coarse.last().map_or_else(|| full.clone(), |l| l.iter().collect());
        if above[0].width.min(above[0].height) < MIN_LEVEL_SIDE {
            break;
        }
        coarse.push(above.iter().map(|v| v.halved()).collect());
    }
    let level_views = |level: usize| -> Vec<&DenseView> {
        if level == 0 { full.clone() } else { coarse[level - 1].iter().collect() }
    };
    let top = coarse.len();
    let problem_at = |level: usize| {
        let v = level_views(level);
        Problem::new(v[0], &v[1..], depth_range, level_grid(options, level), options)
    };
    let seed = |level: usize| (options.seed, reference, level);
    let mut problem = problem_at(top);
    let mut state = random_state(&problem, seed(top));
    iterate(&problem, &mut state, 0..options.iterations, seed(top));
    for level in (0..top).rev() {
        let fine = problem_at(level);
        state = upsampled_state(&problem, &state, &fine, seed(level));
        let first = Step::FIRST_LOCAL;
        iterate(&fine, &mut state, first..first + options.fine_iterations, seed(level));
        problem = fine;
    }
    let (w, h) = problem.size();
    DepthMap {
        width: w,
        height: h,
        depth: state.iter().map(|s| if s.cost < INVALID_COST { s.depth } else { 0.0 }).collect(),
        normal: state.iter().map(|s| [s.normal.x, s.normal.y, s.normal.z]).collect(),
        cost: state.iter().map(|s| s.cost).collect(),
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion};

    use super::*;

    /// Depth error (m) the median pixel of the plane must stay under: a hundredth of its 5 m distance.
    const MEDIAN_DEPTH_ERROR_M: f32 = 0.05;
    /// Share of pixels whose depth must lie within `CLOSE_DEPTH_M` of the truth.
    const CLOSE_SHARE: f64 = 0.9;
    /// Depth error (m) that counts as close.
    const CLOSE_DEPTH_M: f32 = 0.1;

    /// A view of the textured plane z = 5 (world), from a camera at `centre_x` on the x axis looking along +z
    /// with a slight turn about y.
    fn plane_view(name: &str, centre_x: f64, yaw: f64) -> DenseView {
        let (w, h) = (160usize, 120usize);
        let rotation = UnitQuaternion::from_euler_angles(0.0, yaw, 0.0);
        // cam_from_world = R (X − c), so t = −R c.
        let centre = nalgebra::Vector3::new(centre_x, 0.0, 0.0);
        let cam_from_world = Isometry3::from_parts(Translation3::from(-(rotation * centre)), rotation);
        let world_from_cam = cam_from_world.inverse();
        let (focal_px, principal) = (150.0, Point2::new(79.5, 59.5));
        let gray: Vec<f32> = (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                let dir = world_from_cam.rotation
                    * nalgebra::Vector3::new((u - principal.x) / focal_px, (v - principal.y) / focal_px, 1.0);
                let origin = world_from_cam.translation.vector;
                let t = (5.0 - origin.z) / dir.z;
                let (x, y) = (origin.x + t * dir.x, origin.y + t * dir.y);
                (0.5 + 0.2 * (7.0 * x).sin() * (5.0 * y).cos() + 0.15 * (13.0 * x + 11.0 * y).sin()) as f32
            })
            .collect();
        let rgb = gray.iter().flat_map(|&g| [(g * 255.0) as u8; 3]).collect();
        DenseView { name: name.into(), width: w, height: h, focal_px, principal, cam_from_world, gray, rgb }
    }

    /// Depth of the plane z = 5 at pixel (u, v) of `view`.
    fn true_depth(view: &DenseView, u: usize, v: usize) -> f32 {
        let world_from_cam = view.cam_from_world.inverse();
        let ray = view.ray(u as f64, v as f64);
        let origin = world_from_cam.translation.vector;
        let dir = world_from_cam.rotation * ray;
        ((5.0 - origin.z) / dir.z) as f32
    }

    #[test]
    fn a_textured_plane_is_recovered_at_full_resolution_and_coarse_to_fine() {
        let views = [plane_view("a", 0.0, 0.0), plane_view("b", 0.6, -0.05), plane_view("c", -0.6, 0.05)];
        for coarse_levels in [0, 1] {
            let options = PatchMatchOptions { coarse_levels, ..PatchMatchOptions::default() };
            let map = patch_match(&views, 0, &[1, 2], (3.0, 8.0), &options);
            let mut errors: Vec<f32> = (0..map.depth.len())
                .map(|i| (map.depth[i] - true_depth(&views[0], i % map.width, i / map.width)).abs())
                .collect();
            let close = errors.iter().filter(|&&e| e < CLOSE_DEPTH_M).count() as f64 / errors.len() as f64;
            errors.sort_by(f32::total_cmp);
            let median = errors[errors.len() / 2];
            assert!(median < MEDIAN_DEPTH_ERROR_M, "coarse levels {coarse_levels}: median error {median} m");
            assert!(close >= CLOSE_SHARE, "coarse levels {coarse_levels}: {close} close");
        }
    }
}
