//! `heapscan measure`: volume, area and topology of a mesh (PLY, OBJ, STL, OFF), optionally after repair.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use heapscan_meshvol::io::{read_mesh, write_mesh};
use heapscan_meshvol::{RepairOptions, measure, repair};
use serde_json::json;

/// Arguments of `heapscan measure`.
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
    /// Write the (repaired) mesh here (.ply, .obj, .stl, .off).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also test for self-intersections (on a BVH).
    #[arg(long)]
    self_intersections: bool,
}

/// Runs `heapscan measure`.
pub fn run(args: &MeasureArgs, json_out: bool) -> Result<()> {
    let mut reports = Vec::new();
    for path in &args.meshes {
        let mut mesh = read_mesh(path)?;
        let repaired = args.repair.then(|| {
            repair(
                &mut mesh,
                &RepairOptions { keep_largest_component: args.largest, ..RepairOptions::default() },
            )
        });
        let r = measure(&mesh);
        let crossings = args.self_intersections.then(|| heapscan_meshvol::self_intersections(&mesh));
        if let Some(out) = &args.out {
            write_mesh(out, &mesh).with_context(|| format!("writing {}", out.display()))?;
        }
        if !json_out {
            let t = &r.topology;
            let volume = r.volume_m3.map_or("open: no volume".to_string(), |v| format!("volume {v:.9e}"));
            println!(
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
            if let Some(c) = &crossings {
                println!("  self-intersecting face pairs: {} {:?}", c.pairs, c.examples);
            }
        }
        reports
            .push(json!({ "file": path, "report": r, "repair": repaired, "self_intersections": crossings }));
    }
    if json_out {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(())
}
