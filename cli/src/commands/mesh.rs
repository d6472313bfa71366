//! `heapscan mesh`: a surface from an oriented point cloud, by screened Poisson or ball pivoting.

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_meshvol::io::write_mesh;
use heapscan_meshvol::{
    BallPivotingOptions, Boundary, PoissonOptions, RenderOptions, SurfaceMethod, ball_pivoting, measure,
    poisson, remove_unused_vertices, render,
};
use heapscan_pointcloud::io::png::write_rgb8;
use serde_json::json;

use super::cloud_ops::read_dense;
use crate::progress::spinner;

/// Surface reconstruction methods.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Screened Poisson: a watertight surface that fills gaps.
    Poisson,
    /// Ball pivoting: triangles through the samples themselves; leaves holes where samples are sparse.
    Bpa,
}

impl From<MethodArg> for SurfaceMethod {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Poisson => SurfaceMethod::Poisson,
            MethodArg::Bpa => SurfaceMethod::Bpa,
        }
    }
}

/// Boundary condition of the Poisson solve.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BoundaryArg {
    /// Zero normal derivative on the cube's faces (PoissonRecon's default).
    Neumann,
    /// The indicator is 0 on the cube's faces: every surface closes.
    Dirichlet,
}

/// Arguments of `heapscan mesh`.
#[derive(Args)]
pub struct MeshArgs {
    /// Point cloud with normals (.ply or .pcd); `heapscan normals` adds them.
    #[arg(long)]
    cloud: PathBuf,
    /// Reconstruction method.
    #[arg(long, value_enum, default_value = "poisson")]
    method: MethodArg,
    /// Output mesh (.ply, .obj, .stl, .off).
    #[arg(long)]
    out: PathBuf,
    /// Also draw the mesh to this PNG (red faces are seen from behind: holes, flipped faces).
    #[arg(long)]
    render: Option<PathBuf>,
    /// Poisson: maximum octree depth (the finest lattice has 2^depth cells along the cube).
    #[arg(long, default_value_t = 8)]
    depth: u32,
    /// Poisson: depths up to this one are complete grids.
    #[arg(long, default_value_t = 5)]
    full_depth: u32,
    /// Poisson: side of the reconstruction cube over the cloud's largest extent.
    #[arg(long, default_value_t = 1.1)]
    scale: f64,
    /// Poisson: a cell is split only while it holds more samples than this.
    #[arg(long, default_value_t = 1.5)]
    samples_per_node: f64,
    /// Poisson: screening weight (0: unscreened Poisson).
    #[arg(long, default_value_t = 4.0)]
    point_weight: f64,
    /// Poisson: boundary condition on the cube's faces.
    #[arg(long, value_enum, default_value = "neumann")]
    boundary: BoundaryArg,
    /// Poisson: most conjugate-gradient iterations per depth.
    #[arg(long, default_value_t = 200)]
    iters: usize,
    /// Poisson: conjugate-gradient iterations over all depths together after the coarse-to-fine cascade.
    #[arg(long, default_value_t = 4)]
    hierarchy_iters: usize,
    /// Poisson: remove triangles at vertices with fewer samples than this nearby (e.g. 1 under a heap).
    #[arg(long)]
    trim: Option<f32>,
    /// Poisson: drop pieces with fewer triangles than this fraction of the largest piece's.
    #[arg(long, default_value_t = 0.01)]
    min_piece: f64,
    /// Ball pivoting: ball radii in metres, comma-separated (default: 3 and 6 mean sample spacings).
    #[arg(long, value_delimiter = ',', value_parser = super::f64_in(1e-9, 1e3))]
    radii: Vec<f64>,
}

/// Runs `heapscan mesh`.
pub fn run(args: &MeshArgs, json_out: bool) -> Result<()> {
    let cloud = read_dense(&args.cloud)?;
    let Some(normals) = cloud.normals.as_ref() else {
        bail!("{}: the cloud has no normals; add them with `heapscan normals`", args.cloud.display());
    };
    let t = Instant::now();
    let (mesh, details) = match args.method {
        MethodArg::Poisson => {
            let options = PoissonOptions {
                depth: args.depth,
                full_depth: args.full_depth,
                base_depth: PoissonOptions::default().base_depth.min(args.full_depth),
                scale: args.scale,
                samples_per_node: args.samples_per_node,
                point_weight: args.point_weight,
                boundary: match args.boundary {
                    BoundaryArg::Neumann => Boundary::Neumann,
                    BoundaryArg::Dirichlet => Boundary::Dirichlet,
                },
                max_iterations: args.iters,
                hierarchy_iterations: args.hierarchy_iters,
                min_component_fraction: args.min_piece,
                trim_min_density: args.trim,
                ..PoissonOptions::default()
            };
            let pb = spinner(&format!("poisson depth {}", args.depth));
            let r = poisson(&cloud.positions, normals, &options)
                .with_context(|| format!("Poisson reconstruction of {}", args.cloud.display()))?;
            pb.finish_and_clear();
            let details = json!({
                "options": options, "iso_value": r.iso_value, "levels": r.levels,
                "hierarchy_residuals": r.hierarchy_residuals,
                "small_piece_faces_removed": r.small_component_faces, "trimmed_faces": r.trimmed_faces,
            });
            (r.mesh, details)
        }
        MethodArg::Bpa => {
            let options = BallPivotingOptions { radii: args.radii.clone(), ..BallPivotingOptions::default() };
            let pb = spinner("ball pivoting");
            let r = ball_pivoting(&cloud.positions, normals, &options)
                .with_context(|| format!("ball pivoting of {}", args.cloud.display()))?;
            pb.finish_and_clear();
            let details = json!({
                "mean_spacing_m": r.mean_spacing, "radii": r.radii, "unused_points": r.unused_points,
                "boundary_edges": r.boundary_edges, "closed_holes": r.closed_holes,
            });
            let mut mesh = r.mesh;
            // Every sample is a vertex; the file holds only those that faces use.
            remove_unused_vertices(&mut mesh);
            (mesh, details)
        }
    };
    let seconds = t.elapsed().as_secs_f64();
    if mesh.faces.is_empty() {
        bail!(
            "{}: the surface has no triangle left ({details}); nothing written to {}",
            args.cloud.display(),
            args.out.display()
        );
    }
    write_mesh(&args.out, &mesh).with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(png) = &args.render {
        let picture = render(&mesh, &RenderOptions::default());
        write_rgb8(png, picture.width, picture.height, &picture.rgb)
            .with_context(|| format!("writing {}", png.display()))?;
    }
    let report = measure(&mesh);
    if json_out {
        outln!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "cloud": shown(&args.cloud), "points": cloud.len(), "mesh": shown(&args.out), "seconds": seconds,
                "report": report, "details": details,
            }))?
        );
    } else {
        let t = &report.topology;
        let volume = report.volume_m3.map_or("open: no volume".to_string(), |v| format!("volume {v:.6e} m3"));
        outln!(
            "{} → {}: {} faces, {} vertices, watertight {}, boundary edges {}, {volume}, area {:.6e} m2, {seconds:.3} s",
            args.cloud.display(),
            args.out.display(),
            t.faces,
            t.vertices,
            t.watertight,
            t.boundary_edges,
            report.area_m2
        );
    }
    Ok(())
}

impl MeshArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("--out", Some(&self.out)), ("--render", self.render.as_deref())])
    }
}
