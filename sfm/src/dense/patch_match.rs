//! PatchMatch stereo for one reference view (Bleyer et al. 2011; the red–black schedule of Galliani et al.'s
//! Gipuma, 2015): every pixel holds a slanted plane (depth and normal); random initialisation, propagation of
//! the neighbours' planes, and random refinement with shrinking steps, each hypothesis scored by the
//! bilaterally weighted normalised cross-correlation of the pixel's window with its homography-warped image in
//! each source view, aggregated over the best sources (robust to occlusion).
//!
//! Pixels of one colour of a checkerboard only read pixels of the other, so half the image updates in parallel
//! while the other half stays fixed; randomness is seeded per row and pass, so results do not depend on the
//! number of threads.

use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::view::DenseView;

/// Largest window side in samples (`2·(radius/step) + 1`).
pub const MAX_WINDOW_SAMPLES: usize = 15;
/// The cost of a hypothesis no source supports (1 − NCC lies in [0, 2]).
pub const INVALID_COST: f32 = 2.0;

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
    /// Iterations (each one red and one black pass).
    pub iterations: usize,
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

#[derive(Debug, Clone, Copy)]
struct Hypothesis {
    depth: f32,
    normal: Vector3<f32>,
    cost: f32,
}

/// A source view seen from the reference camera: `x_src = r·x_ref + t`.
struct Source<'a> {
    view: &'a DenseView,
    k: Matrix3<f32>,
    r: Matrix3<f32>,
    t: Vector3<f32>,
}

/// The reference pixel's window: sample offsets, bilateral weights and grey levels.
struct Window {
    offsets: Vec<(f32, f32)>,
    spatial: Vec<f32>,
    weight: Vec<f32>,
    gray: Vec<f32>,
}

struct Problem<'a> {
    reference: &'a DenseView,
    sources: Vec<Source<'a>>,
    k_inv: Matrix3<f32>,
    inv_depth_range: (f32, f32),
    options: &'a PatchMatchOptions,
}

fn bilinear(img: &[f32], w: usize, h: usize, x: f32, y: f32) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let top = img[y0 * w + x0] + (img[y0 * w + x1] - img[y0 * w + x0]) * fx;
    let bottom = img[y1 * w + x0] + (img[y1 * w + x1] - img[y1 * w + x0]) * fx;
    Some(top + (bottom - top) * fy)
}

impl<'a> Problem<'a> {
    fn ray(&self, x: usize, y: usize) -> Vector3<f32> {
        self.k_inv * Vector3::new(x as f32, y as f32, 1.0)
    }

    /// Fills `win` with the bilateral weights and grey levels of the window around (x, y); false when the
    /// window is textureless (weighted grey-level variance under `min_variance`: sky, flat paint), where no
    /// hypothesis can score.
    fn window(&self, x: usize, y: usize, win: &mut Window) -> bool {
        let r = self.reference;
        let centre = r.gray[y * r.width + x];
        let inv2c = 1.0 / (2.0 * self.options.sigma_color * self.options.sigma_color);
        win.weight.clear();
        win.gray.clear();
        for (&(dx, dy), &s) in win.offsets.iter().zip(&win.spatial) {
            let (xx, yy) = (x as f32 + dx, y as f32 + dy);
            let g = if xx >= 0.0 && yy >= 0.0 && (xx as usize) < r.width && (yy as usize) < r.height {
                r.gray[yy as usize * r.width + xx as usize]
            } else {
                f32::NAN
            };
            let d = g - centre;
            win.weight.push(if g.is_nan() { 0.0 } else { s * (-d * d * inv2c).exp() });
            win.gray.push(g);
        }
        let (mut sw, mut sg, mut sgg) = (0.0f32, 0.0f32, 0.0f32);
        for (&w, &g) in win.weight.iter().zip(&win.gray) {
            if w > 0.0 {
                sw += w;
                sg += w * g;
                sgg += w * g * g;
            }
        }
        sw > 0.0 && sgg / sw - (sg / sw).powi(2) >= self.options.min_variance
    }

    /// 1 − weighted NCC of the window against one source under the plane (depth, normal) at (x, y).
    fn source_cost(
        &self,
        src: &Source,
        x: usize,
        y: usize,
        plane: (f32, &Vector3<f32>),
        win: &Window,
    ) -> f32 {
        let (depth, normal) = plane;
        let ray = self.ray(x, y);
        // Plane n·X = q through the point at `depth` on the ray; the homography maps reference pixels on it.
        let q = depth * normal.dot(&ray);
        if q >= -1e-9 {
            return INVALID_COST;
        }
        let h = src.k * (src.r + src.t * (normal.transpose() / q)) * self.k_inv;
        let base = h * Vector3::new(x as f32, y as f32, 1.0);
        let (c0, c1) = (h.column(0).into_owned(), h.column(1).into_owned());
        let (sw, sh) = (src.view.width, src.view.height);
        let (mut w_sum, mut total_w) = (0.0f32, 0.0f32);
        let (mut sr, mut ss, mut srr, mut sss, mut srs) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for ((&(dx, dy), &w), &r) in win.offsets.iter().zip(&win.weight).zip(&win.gray) {
            if w == 0.0 {
                continue;
            }
            total_w += w;
            let p = base + c0 * dx + c1 * dy;
            if p.z <= 0.0 {
                continue;
            }
            let inv = 1.0 / p.z;
            let Some(s) = bilinear(&src.view.gray, sw, sh, p.x * inv, p.y * inv) else { continue };
            w_sum += w;
            sr += w * r;
            ss += w * s;
            srr += w * r * r;
            sss += w * s * s;
            srs += w * r * s;
        }
        if w_sum < 0.5 * total_w || w_sum <= 0.0 {
            return INVALID_COST;
        }
        let (mr, ms) = (sr / w_sum, ss / w_sum);
        let (vr, vs) = (srr / w_sum - mr * mr, sss / w_sum - ms * ms);
        let min_var = self.options.min_variance;
        if vr < min_var || vs < min_var {
            return INVALID_COST;
        }
        let ncc = (srs / w_sum - mr * ms) / (vr * vs).sqrt();
        (1.0 - ncc).clamp(0.0, INVALID_COST)
    }

    /// The aggregated cost: the mean of the best `best_sources` source costs.
    fn cost(&self, x: usize, y: usize, depth: f32, normal: &Vector3<f32>, win: &Window) -> f32 {
        let (lo, hi) = self.inv_depth_range;
        let inv = 1.0 / depth;
        if depth.is_nan() || depth <= 0.0 || inv < lo * 0.999 || inv > hi * 1.001 {
            return INVALID_COST;
        }
        let mut costs = [INVALID_COST; 16];
        let n = self.sources.len().min(costs.len());
        for (c, src) in costs.iter_mut().zip(&self.sources) {
            *c = self.source_cost(src, x, y, (depth, normal), win);
        }
        let costs = &mut costs[..n];
        costs.sort_by(f32::total_cmp);
        let k = self.options.best_sources.clamp(1, n.max(1));
        costs[..k.min(n)].iter().sum::<f32>() / k as f32
    }

    fn random_normal(&self, ray: &Vector3<f32>, rng: &mut StdRng) -> Vector3<f32> {
        let view = ray.normalize();
        for _ in 0..16 {
            let v =
                Vector3::new(rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5);
            let n = v.norm();
            if !(0.05..=0.5).contains(&n) {
                continue;
            }
            let mut v = v / n;
            if v.dot(&view) > 0.0 {
                v = -v;
            }
            if v.dot(&view) < -0.1 {
                return v;
            }
        }
        -view
    }

    fn random_depth(&self, rng: &mut StdRng) -> f32 {
        let (lo, hi) = self.inv_depth_range;
        1.0 / (lo + (hi - lo) * rng.random::<f32>())
    }

    /// The depth at pixel (x, y) of the plane with `normal` through the point at `depth` on pixel (nx, ny).
    fn transfer(&self, from: (usize, usize), depth: f32, normal: &Vector3<f32>, to: (usize, usize)) -> f32 {
        let q = depth * normal.dot(&self.ray(from.0, from.1));
        let d = normal.dot(&self.ray(to.0, to.1));
        if d.abs() < 1e-9 { -1.0 } else { q / d }
    }

    fn perturb_normal(
        &self,
        n: &Vector3<f32>,
        ray: &Vector3<f32>,
        amount: f32,
        rng: &mut StdRng,
    ) -> Vector3<f32> {
        let view = ray.normalize();
        let v =
            n + Vector3::new(rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5)
                * (2.0 * amount);
        let v = v.normalize();
        if v.dot(&view) < -0.1 { v } else { *n }
    }

    /// The best of the pixel's plane, its neighbours' planes and random refinements.
    fn update(
        &self,
        x: usize,
        y: usize,
        state: &[Hypothesis],
        iteration: usize,
        rng: &mut StdRng,
        win: &mut Window,
    ) -> Hypothesis {
        let (w, h) = (self.reference.width, self.reference.height);
        let mut best = state[y * w + x];
        if !self.window(x, y, win) {
            return best;
        }
        let ray = self.ray(x, y);
        let consider = |depth: f32, normal: Vector3<f32>, best: &mut Hypothesis| {
            let cost = self.cost(x, y, depth, &normal, win);
            if cost < best.cost {
                *best = Hypothesis { depth, normal, cost };
            }
        };
        // Propagation from the other colour: the four neighbours and four pixels five away.
        // The far pixels spread planes quickly over the first iterations; later the near ones suffice.
        let reach = if iteration < 2 { 8 } else { 4 };
        for &(dx, dy) in &[(-1i64, 0i64), (1, 0), (0, -1), (0, 1), (-5, 0), (5, 0), (0, -5), (0, 5)][..reach]
        {
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                continue;
            }
            let (nx, ny) = (nx as usize, ny as usize);
            let n = state[ny * w + nx];
            if n.cost >= INVALID_COST {
                continue;
            }
            let d = self.transfer((nx, ny), n.depth, &n.normal, (x, y));
            if d > 0.0 {
                consider(d, n.normal, &mut best);
            }
        }
        // Refinement: a fresh random plane, then perturbations of the best with steps halving per iteration.
        let amount = 0.5f32.powi(iteration as i32 + 1);
        let (lo, hi) = self.inv_depth_range;
        if iteration < 2 {
            consider(self.random_depth(rng), self.random_normal(&ray, rng), &mut best);
        }
        for k in 0..3 {
            let inv = 1.0 / best.depth + (rng.random::<f32>() - 0.5) * (hi - lo) * amount * 0.5;
            let depth = if k == 1 { best.depth } else { 1.0 / inv.clamp(lo, hi) };
            let normal =
                if k == 0 { best.normal } else { self.perturb_normal(&best.normal, &ray, amount, rng) };
            consider(depth, normal, &mut best);
        }
        best
    }
}

fn new_window(options: &PatchMatchOptions) -> Window {
    let n = (options.window_radius / options.window_step.max(1)) as i64;
    let step = options.window_step as f32;
    let mut offsets = Vec::new();
    let mut spatial = Vec::new();
    let inv2s = 1.0 / (2.0 * options.sigma_spatial * options.sigma_spatial);
    for dy in -n..=n {
        for dx in -n..=n {
            let (fx, fy) = (dx as f32 * step, dy as f32 * step);
            offsets.push((fx, fy));
            spatial.push((-(fx * fx + fy * fy) * inv2s).exp());
        }
    }
    let len = offsets.len();
    Window { offsets, spatial, weight: Vec::with_capacity(len), gray: Vec::with_capacity(len) }
}

fn row_rng(seed: u64, view: usize, pass: usize, row: usize) -> StdRng {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for v in [view as u64, pass as u64, row as u64] {
        h = (h ^ v).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
    }
    StdRng::seed_from_u64(h)
}

/// PatchMatch depth and normals of `views[reference]` against `sources` within the depth range
/// `[depth_min, depth_max]`; `view_index` seeds it.
pub fn patch_match(
    views: &[DenseView],
    reference: usize,
    sources: &[usize],
    depth_range: (f64, f64),
    options: &PatchMatchOptions,
) -> DepthMap {
    let r = &views[reference];
    let to_f32 = |m: &Matrix3<f64>| m.map(|v| v as f32);
    let ref_from_world = r.cam_from_world;
    let sources: Vec<Source> = sources
        .iter()
        .map(|&s| {
            let v = &views[s];
            let src_from_ref = v.cam_from_world * ref_from_world.inverse();
            Source {
                view: v,
                k: to_f32(&v.k_matrix()),
                r: to_f32(src_from_ref.rotation.to_rotation_matrix().matrix()),
                t: src_from_ref.translation.vector.map(|x| x as f32),
            }
        })
        .collect();
    let k_inv = to_f32(&r.k_matrix().try_inverse().unwrap_or_else(Matrix3::identity));
    let (dmin, dmax) = depth_range;
    let problem = Problem {
        reference: r,
        sources,
        k_inv,
        inv_depth_range: ((1.0 / dmax) as f32, (1.0 / dmin) as f32),
        options,
    };
    let (w, h) = (r.width, r.height);
    let mut state: Vec<Hypothesis> =
        vec![Hypothesis { depth: 1.0, normal: -Vector3::z(), cost: INVALID_COST }; w * h];
    state.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut rng = row_rng(options.seed, reference, 0, y);
        let mut win = new_window(options);
        for (x, hyp) in row.iter_mut().enumerate() {
            let depth = problem.random_depth(&mut rng);
            let normal = problem.random_normal(&problem.ray(x, y), &mut rng);
            let cost = if problem.window(x, y, &mut win) {
                problem.cost(x, y, depth, &normal, &win)
            } else {
                INVALID_COST
            };
            *hyp = Hypothesis { depth, normal, cost };
        }
    });
    if !problem.sources.is_empty() {
        for iteration in 0..options.iterations {
            for colour in 0..2 {
                let pass = 1 + 2 * iteration + colour;
                let previous = state.clone();
                state.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                    let mut rng = row_rng(options.seed, reference, pass, y);
                    let mut win = new_window(options);
                    for x in ((y + colour) % 2..w).step_by(2) {
                        row[x] = problem.update(x, y, &previous, iteration, &mut rng, &mut win);
                    }
                });
            }
        }
    }
    DepthMap {
        width: w,
        height: h,
        depth: state.iter().map(|s| if s.cost < INVALID_COST { s.depth } else { 0.0 }).collect(),
        normal: state.iter().map(|s| [s.normal.x, s.normal.y, s.normal.z]).collect(),
        cost: state.iter().map(|s| s.cost).collect(),
    }
}
