//! Screened Poisson surface reconstruction (Kazhdan & Hoppe 2013), our own.
//!
//! From oriented points (positions with outward normals) it finds the indicator function `χ` (1 inside, 0 outside)
//! whose gradient best matches the normal field, screened toward ½ at the samples, and returns the iso-surface
//! `χ = mean of χ at the samples` as a triangle mesh.
//!
//! Stages, one file each: the adaptive octree ([`octree`](self) — a cell is split while it holds more than
//! `samples_per_node` points, to `depth`), the trilinear B-spline basis on the octree's lattice vertices
//! (`basis`), one screened Poisson energy over the hats of every depth from `base_depth` to the extraction depth
//! (at most `depth`) — a hierarchical basis, coarse hats everywhere and fine ones around the samples — solved by a
//! cascade from coarse to fine, then by conjugate gradients over the whole hierarchy (`multigrid`: a depth's block
//! by faer's sparse Cholesky where small and Jacobi-preconditioned conjugate gradients otherwise, the outer
//! iterations preconditioned by a block Gauss–Seidel sweep over the depths), marching cubes that trace each cube's
//! loops, following the surface on the lattice of the deepest depth that two thirds of the samples reach, with
//! every depth's correction evaluated there (`iso`: crack-free and manifold by construction), and trimming by
//! sample density (`trim`).
//!
//! Each sample stands for the surface area `π r_k² / k` around it (`r_k`: distance to its `k`-th neighbour), so
//! uneven sampling does not bias the surface; the normals are splatted into the basis as PoissonRecon splats them,
//! and the iso-value is read on the lattice the surface is extracted on, which keeps flat faces on their samples
//! (volumes within 0.1 % on the `shapes` fixtures). The finite elements are degree 1, as in PoissonRecon's default
//! (which Open3D uses), but the normals go into the same hats where PoissonRecon splats them into degree-2
//! B-splines; the options keep PoissonRecon's names and defaults otherwise.

mod basis;
mod iso;
mod multigrid;
mod octree;
mod solve;
mod trim;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::KnnIndex;
use rayon::prelude::*;

pub use solve::LevelReport;

use crate::{Error, Result};

/// What the indicator function is held to on the faces of the reconstruction cube.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Boundary {
    /// Zero normal derivative (PoissonRecon `--bType 3`, its default): surfaces may reach the cube's faces.
    #[default]
    Neumann,
    /// `χ = 0` on the faces (PoissonRecon `--bType 2`): every surface closes inside the cube.
    Dirichlet,
}

/// Deepest level that [`PoissonOptions::full_depth`] may make a complete grid (256³ cells; 1024³ would need
/// tens of gigabytes).
pub const MAX_FULL_DEPTH: u32 = 8;

/// Largest [`PoissonOptions::scale`]: past it the cloud spans under 1 % of the cube's side, and every level of
/// the octree is spent on empty space.
pub const MAX_SCALE: f64 = 100.0;

/// Largest [`PoissonOptions::samples_per_node`]: past it no cell of a cloud that fits in memory is ever split.
pub const MAX_SAMPLES_PER_NODE: f64 = 1e6;

/// Largest [`PoissonOptions::trim_min_density`] (samples near a vertex): past it every triangle is trimmed.
pub const MAX_TRIM_DENSITY: f32 = 1e6;

/// Options of [`poisson`], named after PoissonRecon's.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PoissonOptions {
    /// Maximum octree depth (`--depth`, default 8): the finest lattice has `2^depth` cells along the cube's side.
    /// The surface is extracted on the deepest depth that two thirds of the samples reach, and depths past that one,
    /// which exist only around clusters of samples, are not solved.
    pub depth: u32,
    /// Depths up to this one are complete grids (`--fullDepth`, default 5).
    pub full_depth: u32,
    /// The coarsest depth solved, directly (`--baseDepth`, default 3).
    pub base_depth: u32,
    /// Side of the reconstruction cube over the samples' bounding-box diagonal... over their largest extent
    /// (`--scale`, default 1.1).
    pub scale: f64,
    /// A cell is split only while it holds more than this many samples (`--samplesPerNode`, default 1.5).
    pub samples_per_node: f64,
    /// Screening weight α (`--pointWeight`, default 4 as in the screened-Poisson paper); 0 gives plain Poisson.
    pub point_weight: f64,
    /// Boundary condition on the cube's faces (`--bType`, default Neumann).
    pub boundary: Boundary,
    /// Most conjugate-gradient iterations of one depth's block in the cascade (`--iters`; default 200, a cap on
    /// a tolerance-driven solve).
    pub max_iterations: usize,
    /// A depth's block solve stops at this relative residual (default 1e-2: the iterations over the hierarchy
    /// correct what the blocks leave).
    pub tolerance: f64,
    /// Conjugate-gradient iterations over the whole hierarchy after the coarse-to-fine cascade (default 4). The
    /// cascade alone (0, PoissonRecon's scheme) leaves what a fine depth's few functions cannot hold to the
    /// coarse ones that never see it again: an open sheet of samples, a heap and its ground, kept its ground
    /// 2 mm off (+2.4 % of the heap's volume); four iterations bring that within 0.15 %.
    pub hierarchy_iterations: usize,
    /// Neighbours that define each sample's area weight (default 10).
    pub area_neighbours: usize,
    /// Remove the connected pieces of the surface with fewer triangles than this fraction of the largest
    /// piece's (default 0.01: the small closed bubbles that noise makes near the surface); 0 keeps all.
    pub min_component_fraction: f64,
    /// Remove the triangles touching a vertex with fewer samples than this within the density radius (two
    /// finest cells or three mean sample spacings, whichever is larger), and the vertices left unused (PoissonRecon's
    /// SurfaceTrimmer does the same on its own density scale). Trims the surface Poisson invents where there are no
    /// samples, such as under a heap or across the reconstruction cube. `None` (the default) keeps everything.
    pub trim_min_density: Option<f32>,
}

impl Default for PoissonOptions {
    fn default() -> Self {
        Self {
            depth: 8,
            full_depth: 5,
            base_depth: 3,
            scale: 1.1,
            samples_per_node: 1.5,
            point_weight: 4.0,
            boundary: Boundary::Neumann,
            max_iterations: 200,
            tolerance: 1e-2,
            hierarchy_iterations: 4,
            area_neighbours: 10,
            min_component_fraction: 0.01,
            trim_min_density: None,
        }
    }
}

impl PoissonOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the first option out of range.
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &'static str, reason: String| Err(Error::InvalidOption { option, reason });
        if !(1..=12).contains(&self.depth) {
            return bad("depth", format!("{} is outside 1..=12", self.depth));
        }
        if self.full_depth > MAX_FULL_DEPTH {
            return bad(
                "full_depth",
                format!(
                    "{} is over {MAX_FULL_DEPTH} (a complete grid of 2^depth cells a side)",
                    self.full_depth
                ),
            );
        }
        if self.full_depth > self.depth || self.base_depth > self.full_depth {
            return bad(
                "full_depth",
                format!(
                    "need base_depth ≤ full_depth ≤ depth, got {} ≤ {} ≤ {}",
                    self.base_depth, self.full_depth, self.depth
                ),
            );
        }
        if !(1.0..=MAX_SCALE).contains(&self.scale) {
            return bad("scale", format!("{} must be in 1..={MAX_SCALE}", self.scale));
        }
        if !(self.samples_per_node > 0.0 && self.samples_per_node <= MAX_SAMPLES_PER_NODE) {
            return bad(
                "samples_per_node",
                format!("{} must be positive and at most {MAX_SAMPLES_PER_NODE}", self.samples_per_node),
            );
        }
        if !(self.point_weight >= 0.0 && self.point_weight.is_finite()) {
            return bad("point_weight", format!("{} must be ≥ 0", self.point_weight));
        }
        if self.max_iterations == 0 || self.tolerance.is_nan() || self.tolerance <= 0.0 {
            return bad("max_iterations", "iterations and tolerance must be positive".into());
        }
        if self.area_neighbours < 2 {
            return bad("area_neighbours", format!("{} must be at least 2", self.area_neighbours));
        }
        if !(0.0..=1.0).contains(&self.min_component_fraction) {
            return bad(
                "min_component_fraction",
                format!("{} is outside [0, 1]", self.min_component_fraction),
            );
        }
        if let Some(t) = self.trim_min_density
            && !(0.0..=MAX_TRIM_DENSITY).contains(&t)
        {
            return bad("trim_min_density", format!("{t} must be in 0..={MAX_TRIM_DENSITY}"));
        }
        Ok(())
    }
}

/// What [`poisson`] returns.
#[derive(Debug, Clone)]
pub struct PoissonResult {
    /// The surface, in the samples' frame; outward-facing triangles.
    pub mesh: TriangleMesh,
    /// The depth whose lattice the surface was extracted on: the deepest that two thirds of the samples reach.
    pub extraction_depth: u32,
    /// Sample density at each vertex: samples within the density radius of it (see `trim_min_density`).
    pub densities: Vec<f32>,
    /// The iso-value: the area-weighted mean of χ at the samples, interpolated on the extraction lattice (the
    /// function the surface follows, so that a flat face passes through its samples wherever it cuts the cells).
    pub iso_value: f64,
    /// How each depth was solved (its block in the cascade and inside the preconditioner).
    pub levels: Vec<LevelReport>,
    /// The residual of the whole hierarchy's system after each iteration over it, over its value after the cascade.
    pub hierarchy_residuals: Vec<f64>,
    /// Triangles removed with the small pieces (`min_component_fraction`).
    pub small_component_faces: usize,
    /// Triangles removed by trimming.
    pub trimmed_faces: usize,
}

/// Reconstructs a surface from oriented points.
///
/// # Errors
/// [`Error::InvalidOption`] for bad options; [`Error::Input`] for fewer than 4 points, a normal per point
/// missing, non-finite values, zero normals or all points in one spot; [`Error::Solver`] if a factorisation fails.
pub fn poisson(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    options: &PoissonOptions,
) -> Result<PoissonResult> {
    options.validate()?;
    crate::check_oriented(points, normals, 4, "Poisson reconstruction")?;
    let input = |reason: String| Err(Error::Input { reason });
    let index = KnnIndex::new(points)?;
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for p in points {
        let p = p.coords.cast::<f64>();
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    let extent = (hi - lo).max();
    if extent.is_nan() || extent <= 0.0 {
        return input("all points are at the same position".into());
    }
    let side = extent * options.scale;
    let centre = (lo + hi) / 2.0;
    let to_unit =
        |p: &Point3<f32>| -> [f64; 3] { std::array::from_fn(|a| (f64::from(p[a]) - centre[a]) / side + 0.5) };
    let k = options.area_neighbours.min(points.len() - 1);
    let area: Vec<f64> = points
        .par_iter()
        .map(|p| {
            let nn = index.nearest(p, k + 1);
            let r2 = nn.last().map_or(0.0, |n| f64::from(n.dist2));
            std::f64::consts::PI * r2 / k as f64 / (side * side)
        })
        .collect();
    let samples = solve::Samples {
        unit: points.iter().map(to_unit).collect(),
        normal: normals
            .iter()
            .map(|n| {
                let n = n.cast::<f64>().normalize();
                [n.x, n.y, n.z]
            })
            .collect(),
        area,
    };
    let tree =
        octree::Octree::build(&samples.unit, options.depth, options.full_depth, options.samples_per_node);
    // Depths past the extraction depth hold functions only around clusters of samples, finer than the lattice the
    // surface is drawn on: they would only move it where they happen to exist (a flat face by 0.2 % of the
    // volume), so they are not solved.
    let e = tree.effective_depth().max(options.base_depth);
    let settings = multigrid::Settings {
        base_depth: options.base_depth,
        depth: e,
        point_weight: options.point_weight,
        dirichlet: options.boundary == Boundary::Dirichlet,
        max_iterations: options.max_iterations,
        tolerance: options.tolerance,
        hierarchy_iterations: options.hierarchy_iterations,
    };
    let multigrid::Solution { hierarchy, levels, hierarchy_residuals } =
        multigrid::solve(&tree, &samples, &settings)?;

    // The indicator with every solved depth's correction, at the lattice of the extraction depth (the finest solved).
    let indicator = |v: [u32; 3]| hierarchy.value(e, v);
    let (weighted, total) = samples
        .unit
        .iter()
        .zip(&samples.area)
        .map(|(u, a)| (a * hierarchy.at_point(e, u), *a))
        .fold((0.0, 0.0), |acc, x| (acc.0 + x.0, acc.1 + x.1));
    let iso_value = if total > 0.0 { weighted / total } else { 0.5 };
    let mut seeds: Vec<u64> = samples
        .unit
        .iter()
        .map(|u| {
            let (c, _) = octree::locate(u, e);
            octree::pack(c[0], c[1], c[2])
        })
        .collect();
    seeds.sort_unstable();
    seeds.dedup();
    let surface = iso::extract(e, &seeds, indicator, iso_value);
    let mut mesh = TriangleMesh {
        vertices: surface
            .vertices
            .iter()
            .map(|u| Point3::from(Vector3::from_fn(|a, _| (u[a] - 0.5) * side + centre[a])))
            .collect(),
        faces: surface.faces,
    };
    let small_component_faces = if options.min_component_fraction > 0.0 {
        crate::repair::drop_small_components(&mut mesh, options.min_component_fraction)
    } else {
        0
    };
    let mean_spacing = samples.area.iter().map(|a| a.sqrt()).sum::<f64>() / samples.area.len() as f64 * side;
    let radius = (2.0 * side / f64::from(1u32 << e)).max(3.0 * mean_spacing) as f32;
    let mut densities = trim::vertex_densities(&mesh, &index, radius);
    let trimmed_faces = match options.trim_min_density {
        Some(t) => trim::trim(&mut mesh, &mut densities, t),
        None => 0,
    };
    Ok(PoissonResult {
        mesh,
        extraction_depth: e,
        densities,
        iso_value,
        levels,
        hierarchy_residuals,
        small_component_faces,
        trimmed_faces,
    })
}
