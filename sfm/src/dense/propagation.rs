//! The plane search of PatchMatch for one reference view at one pyramid level: a pixel's hypothesis (a plane
//! as depth and normal) is replaced by the best of its neighbours' planes and random refinements, each scored
//! by the bilateral NCC ([`super::ncc`]) in every source view and aggregated over the best sources (robust to
//! occlusion).

use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand::rngs::StdRng;

use super::ncc::{self, Grid, PairImage, Window};
use super::patch_match::{INVALID_COST, PatchMatchOptions};
use super::view::DenseView;

/// Most source views a hypothesis is scored in.
const MAX_SOURCES: usize = 16;
/// Relative difference of two planes' offsets under which, with the same normal, they are one plane.
const SAME_PLANE_REL: f32 = 1e-6;

/// A pixel's plane: depth along z, unit normal (reference camera frame, facing the camera) and its cost.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hypothesis {
    /// Depth along z.
    pub depth: f32,
    /// Unit normal.
    pub normal: Vector3<f32>,
    /// Aggregated 1 − NCC.
    pub cost: f32,
}

/// What one iteration of the schedule tries besides the near neighbours.
#[derive(Debug, Clone, Copy)]
pub(super) struct Step {
    /// Also the four pixels five away (spreads planes quickly while they are poor).
    pub far_neighbours: bool,
    /// Also a fresh random plane.
    pub random_plane: bool,
    /// Size of the perturbations (a fraction of the inverse-depth range and of the normal).
    pub amount: f32,
}

impl Step {
    /// The first iteration of the schedule that is local: near neighbours and perturbations only.
    pub(super) const FIRST_LOCAL: usize = 2;

    /// Iteration `i` of the schedule: far neighbours and a random plane in the first two, perturbations
    /// halving from ½.
    pub(super) fn of_iteration(i: usize) -> Self {
        let global = i < Self::FIRST_LOCAL;
        Self { far_neighbours: global, random_plane: global, amount: 0.5f32.powi(i as i32 + 1) }
    }
}

/// A source view seen from the reference camera: `x_src = r·x_ref + t`, so a plane `n·x_ref = q` maps
/// reference pixels to source pixels by `H = K_s (r + t nᵀ / q) K⁻¹ = a + b (K⁻ᵀ n / q)ᵀ`.
struct Source {
    image: PairImage,
    /// `K_s r K⁻¹`.
    a: Matrix3<f32>,
    /// `K_s t`.
    b: Vector3<f32>,
}

pub(super) struct Problem<'a> {
    reference: &'a DenseView,
    sources: Vec<Source>,
    k_inv: Matrix3<f32>,
    grid: Grid,
    inv_depth_range: (f32, f32),
    options: &'a PatchMatchOptions,
    arch: pulp::Arch,
}

/// The aggregated cost of one hypothesis (the mean of the `best` lowest source costs), compiled for the CPU's
/// vector instructions.
struct SourceCosts<'p, 'a> {
    problem: &'p Problem<'a>,
    pixel: (usize, usize),
    /// `K⁻ᵀ n / q` of the hypothesis' plane.
    m: Vector3<f32>,
    win: &'p Window,
    best: usize,
}

impl pulp::WithSimd for SourceCosts<'_, '_> {
    type Output = f32;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> f32 {
        let p = self.problem;
        let (x, y) = (self.pixel.0 as f32, self.pixel.1 as f32);
        let min_variance = p.options.min_variance;
        let n = p.sources.len().min(MAX_SOURCES);
        let k = self.best.clamp(1, n.max(1));
        let mut costs = [INVALID_COST; MAX_SOURCES];
        for (j, src) in p.sources[..n].iter().enumerate() {
            let hm = src.a + src.b * self.m.transpose();
            let h = [
                hm[(0, 0)],
                hm[(0, 1)],
                hm[(0, 2)],
                hm[(1, 0)],
                hm[(1, 1)],
                hm[(1, 2)],
                hm[(2, 0)],
                hm[(2, 1)],
                hm[(2, 2)],
            ];
            costs[j] = ncc::cost(&src.image, &h, (x, y), &p.grid, self.win, min_variance, INVALID_COST);
        }
        let costs = &mut costs[..n];
        costs.sort_by(f32::total_cmp);
        costs[..k.min(n)].iter().sum::<f32>() / k as f32
    }
}

/// [`Window::fill`] compiled for the CPU's vector instructions.
struct FillWindow<'p, 'a> {
    problem: &'p Problem<'a>,
    pixel: (usize, usize),
    win: &'p mut Window,
}

impl pulp::WithSimd for FillWindow<'_, '_> {
    type Output = bool;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> bool {
        let p = self.problem;
        let r = p.reference;
        let o = p.options;
        self.win.fill(&p.grid, &r.gray, (r.width, r.height), self.pixel, (o.sigma_color, o.min_variance))
    }
}

impl<'a> Problem<'a> {
    /// The problem of `reference` against `sources` (all at one pyramid level) within `depth_range`,
    /// with the window `grid`.
    pub(super) fn new(
        reference: &'a DenseView,
        sources: &[&DenseView],
        depth_range: (f64, f64),
        grid: Grid,
        options: &'a PatchMatchOptions,
    ) -> Self {
        let to_f32 = |m: &Matrix3<f64>| m.map(|v| v as f32);
        let k_inv = reference.k_matrix().try_inverse().unwrap_or_else(Matrix3::identity);
        let ref_from_world = reference.cam_from_world.inverse();
        let sources = sources
            .iter()
            .map(|v| {
                let src_from_ref = v.cam_from_world * ref_from_world;
                let k = v.k_matrix();
                let r_src = src_from_ref.rotation.to_rotation_matrix().into_inner();
                Source {
                    image: PairImage::new(&v.gray, v.width, v.height),
                    a: to_f32(&(k * r_src * k_inv)),
                    b: (k * src_from_ref.translation.vector).map(|x| x as f32),
                }
            })
            .collect();
        let (dmin, dmax) = depth_range;
        Self {
            reference,
            sources,
            k_inv: to_f32(&k_inv),
            grid,
            inv_depth_range: ((1.0 / dmax) as f32, (1.0 / dmin) as f32),
            options,
            arch: pulp::Arch::new(),
        }
    }

    /// Width and height of the reference image.
    pub(super) fn size(&self) -> (usize, usize) {
        (self.reference.width, self.reference.height)
    }

    /// Whether any source view is there to match against.
    pub(super) fn has_sources(&self) -> bool {
        !self.sources.is_empty()
    }

    /// An empty window of this problem's shape.
    pub(super) fn new_window(&self) -> Window {
        Window::new(&self.grid)
    }

    pub(super) fn ray(&self, x: usize, y: usize) -> Vector3<f32> {
        self.k_inv * Vector3::new(x as f32, y as f32, 1.0)
    }

    /// Fills `win` around (x, y); false when the window is textureless.
    pub(super) fn window(&self, x: usize, y: usize, win: &mut Window) -> bool {
        self.arch.dispatch(FillWindow { problem: self, pixel: (x, y), win })
    }

    /// The aggregated cost of the plane (depth, normal) at (x, y); [`INVALID_COST`] where it is out of the
    /// depth range.
    pub(super) fn cost(
        &self,
        (x, y): (usize, usize),
        depth: f32,
        normal: &Vector3<f32>,
        win: &Window,
    ) -> f32 {
        let (lo, hi) = self.inv_depth_range;
        let inv = 1.0 / depth;
        if depth.is_nan() || depth <= 0.0 || inv < lo * 0.999 || inv > hi * 1.001 {
            return INVALID_COST;
        }
        // Plane n·X = q through the point at `depth` on the ray.
        let q = depth * normal.dot(&self.ray(x, y));
        if q >= -1e-9 {
            return INVALID_COST;
        }
        let m = self.k_inv.transpose() * normal / q;
        let best = self.options.best_sources;
        self.arch.dispatch(SourceCosts { problem: self, pixel: (x, y), m, win, best })
    }

    pub(super) fn random_normal(&self, ray: &Vector3<f32>, rng: &mut StdRng) -> Vector3<f32> {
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

    pub(super) fn random_depth(&self, rng: &mut StdRng) -> f32 {
        let (lo, hi) = self.inv_depth_range;
        1.0 / (lo + (hi - lo) * rng.random::<f32>())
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
    pub(super) fn update(
        &self,
        x: usize,
        y: usize,
        state: &[Hypothesis],
        step: &Step,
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
            let cost = self.cost((x, y), depth, &normal, win);
            if cost < best.cost {
                *best = Hypothesis { depth, normal, cost };
            }
        };
        // Propagation from the other colour: the four neighbours and four pixels five away.
        // The far pixels spread planes quickly over the first iterations; later the near ones suffice.
        // A neighbour whose plane the pixel already holds, or another neighbour offered, would score the same:
        // it is skipped (in converged regions most neighbours share a plane).
        let reach = if step.far_neighbours { 8 } else { 4 };
        let mut planes = [(Vector3::zeros(), 0.0f32); 9];
        planes[0] = (best.normal, best.depth * best.normal.dot(&ray));
        let mut offered = 1;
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
            let q = n.depth * n.normal.dot(&self.ray(nx, ny));
            let same = |&(normal, offset): &(Vector3<f32>, f32)| {
                normal == n.normal && (offset - q).abs() <= SAME_PLANE_REL * q.abs()
            };
            if planes[..offered].iter().any(same) {
                continue;
            }
            planes[offered] = (n.normal, q);
            offered += 1;
            let along = n.normal.dot(&ray);
            let d = if along.abs() < 1e-9 { -1.0 } else { q / along };
            if d > 0.0 {
                consider(d, n.normal, &mut best);
            }
        }
        // Refinement: a fresh random plane, then perturbations of the best with steps halving per iteration.
        let amount = step.amount;
        let (lo, hi) = self.inv_depth_range;
        if step.random_plane {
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
