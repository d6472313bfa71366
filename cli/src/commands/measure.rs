//! `heapscan measure`: volume, area and topology of a mesh (PLY, OBJ, STL, OFF), optionally after repair.

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use heapscan_meshvol::io::{read_mesh, write_mesh};
use heapscan_meshvol::{GroundOptions, Plane, RepairOptions, fit_ground, measure, repair, volume_above};
use serde_json::json;

/// Arguments of `heapscan measure`.
/// Most points `--samples` may ask for (10 million points are 120 MB per mesh).
const MAX_SAMPLES: usize = 10_000_000;

#[derive(Args)]
pub struct MeasureArgs {
    /// Mesh files (.ply, .obj, .stl, .off).
    #[arg(long = "mesh", required = true)]
    meshes: Vec<PathBuf>,
    /// Repair first: merge duplicate vertices, drop degenerate and duplicate faces, orient consistently.
    #[arg(long)]
    repair: bool,
    /// Keep only the largest component (with --repair).
    #[arg(long, requires = "repair")]
    largest: bool,
    /// Close holes of at most this many boundary edges (with --repair).
    #[arg(long, requires = "repair", default_value_t = 0)]
    fill_holes: usize,
    /// Write the (repaired) mesh here (.ply, .obj, .stl, .off).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also test for self-intersections (on a BVH).
    #[arg(long)]
    self_intersections: bool,
    /// Chamfer and Hausdorff distances to this reference surface (mesh: .ply/.obj/.stl/.off; or cloud: .ply/.pcd).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Points sampled on each mesh for the distances (at most `MAX_SAMPLES`).
    #[arg(long, default_value_t = 100_000)]
    samples: usize,
    /// Heap volume above a ground plane: `auto` (RANSAC on the vertices) or `nx,ny,nz,d` (normal · p = d).
    #[arg(long)]
    ground: Option<String>,
}

fn ground_plane(spec: &str, mesh: &heapscan_pointcloud::TriangleMesh) -> Result<Plane> {
    if spec == "auto" {
        return Ok(fit_ground(mesh, &GroundOptions::default())?);
    }
    let v: Vec<f64> = spec
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--ground {spec:?}: expected auto or nx,ny,nz,d"))?;
    let [nx, ny, nz, d] = v[..] else { anyhow::bail!("--ground {spec:?}: expected four numbers nx,ny,nz,d") };
    let n = (nx * nx + ny * ny + nz * nz).sqrt();
    if !(n > 0.0 && n.is_finite()) {
        anyhow::bail!("--ground {spec:?}: the normal is zero");
    }
    Ok(Plane { normal: [nx / n, ny / n, nz / n], offset: d / n })
}

/// Runs `heapscan measure`.
pub fn run(args: &MeasureArgs, json_out: bool) -> Result<()> {
    if !(1..=MAX_SAMPLES).contains(&args.samples) {
        anyhow::bail!("--samples {} is outside 1..={MAX_SAMPLES}", args.samples);
    }
    let mut reports = Vec::new();
    for path in &args.meshes {
        let mut mesh = read_mesh(path)?;
        let repaired = args.repair.then(|| {
            repair(
                &mut mesh,
                &RepairOptions {
                    keep_largest_component: args.largest,
                    fill_holes_max_edges: args.fill_holes,
                    ..RepairOptions::default()
                },
            )
        });
        let r = measure(&mesh);
        let crossings = args.self_intersections.then(|| heapscan_meshvol::self_intersections(&mesh));
        let distance = match &args.reference {
            Some(reference) => {
                let other = match heapscan_meshvol::io::read_mesh(reference) {
                    Ok(m) => heapscan_meshvol::sample_surface(&m, args.samples, 2),
                    Err(_) => heapscan_pointcloud::PointCloud::read(reference)?.dense().positions,
                };
                let own = heapscan_meshvol::sample_surface(&mesh, args.samples, 1);
                Some(
                    heapscan_meshvol::distances(&own, &other)
                        .with_context(|| format!("distance to {}", reference.display()))?,
                )
            }
            None => None,
        };
        let heap = match &args.ground {
            Some(spec) => {
                let plane = ground_plane(spec, &mesh).with_context(|| format!("{}", path.display()))?;
                Some(json!({ "ground": plane, "volume_above_m3": volume_above(&mesh, &plane) }))
            }
            None => None,
        };
        if let Some(out) = &args.out {
            write_mesh(out, &mesh).with_context(|| format!("writing {}", out.display()))?;
        }
        if !json_out {
            let t = &r.topology;
            let volume = r.volume_m3.map_or("open: no volume".to_string(), |v| format!("volume {v:.9e}"));
            outln!(
                "{}: {volume}, area {:.6e}, {} faces, {} vertices, watertight {}, boundary edges {}, non-manifold edges {} / vertices {}, components {}, Euler {}",
                path.display(),
                r.area_m2,
                t.faces,
                t.vertices,
                t.watertight,
                t.boundary_edges,
                t.nonmanifold_edges,
                t.nonmanifold_vertices,
                t.components,
                t.euler_characteristic
            );
            if let Some(h) = &heap {
                outln!(
                    "  volume above the ground {}: {:.9e} m3",
                    h["ground"],
                    h["volume_above_m3"].as_f64().unwrap_or(f64::NAN)
                );
            }
            if let Some(d) = &distance {
                outln!("  to the reference: Chamfer {:.6e} m, Hausdorff {:.6e} m", d.chamfer, d.hausdorff);
            }
            if let Some(c) = &crossings {
                outln!("  self-intersecting face pairs: {} {:?}", c.pairs, c.examples);
            }
        }
        reports.push(json!({
            "file": shown(path), "report": r, "repair": repaired, "self_intersections": crossings, "heap": heap, "distance": distance,
        }));
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(())
}

impl MeasureArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("--out", self.out.as_deref())])
    }
}
