//! `heapscan info`: what a file in one of heapscan's formats holds, checked by the same readers the stages use.

use heapscan_pointcloud::io::path_json::shown;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_pointcloud::{
    CameraIntrinsics, DepthImage, DepthPngOptions, LabelImage, PointCloud, TriangleMesh,
};
use serde_json::{Value, json};

/// Arguments of `heapscan info`.
#[derive(Args)]
pub struct InfoArgs {
    /// Files to describe: depth or label PNG, intrinsics (.json/.yaml), cloud (.ply/.pcd), mesh (.ply with
    /// faces, .obj, .stl, .off), COCO (.json with "annotations"), or a COLMAP text-model folder.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Read PNGs as label images (16-bit instance ids) instead of depth.
    #[arg(long)]
    labels: bool,
    /// PNG units per metre for depth images (1000 = millimetres; TUM uses 5000).
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f32,
    /// Depths beyond this distance (m) count as invalid.
    #[arg(long)]
    truncation: Option<f32>,
    /// How depth images encode depth.
    #[arg(long, value_enum, default_value = "linear")]
    encoding: super::cloud::Encoding,
}

fn ext(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

fn describe(path: &Path, args: &InfoArgs) -> Result<Value> {
    if path.is_dir() {
        let m = ColmapModel::read_text(path)?;
        let obs: usize = m.points.values().map(|p| p.track.len()).sum();
        return Ok(json!({
            "file": shown(path), "kind": "colmap model", "cameras": m.cameras.len(), "images": m.images.len(),
            "points": m.points.len(), "mean_track_length": obs as f64 / m.points.len().max(1) as f64,
        }));
    }
    match ext(path).as_str() {
        "png" | "pgm" if args.labels => {
            let l = LabelImage::read_png(path)?;
            let ids = l.instance_ids();
            Ok(
                json!({ "file": shown(path), "kind": "label image", "width": l.width(), "height": l.height(), "instances": ids.len(), "ids": ids }),
            )
        }
        "png" | "pgm" => {
            let opts = DepthPngOptions {
                depth_scale: args.depth_scale,
                truncation_m: args.truncation,
                encoding: args.encoding.into(),
            };
            let d = DepthImage::read_png(path, &opts)?;
            let valid: Vec<f32> = d.as_slice().iter().copied().filter(|v| v.is_finite()).collect();
            let (lo, hi) =
                valid.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            let n = d.as_slice().len();
            Ok(json!({
                "file": shown(path), "kind": "depth image", "width": d.width(), "height": d.height(),
                "valid_fraction": valid.len() as f64 / n.max(1) as f64,
                "min_m": if valid.is_empty() { Value::Null } else { json!(lo) },
                "max_m": if valid.is_empty() { Value::Null } else { json!(hi) },
            }))
        }
        "yaml" | "yml" => intrinsics(path),
        "json" => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            if text.contains("\"annotations\"") {
                let c = CocoDataset::read(path)?;
                Ok(
                    json!({ "file": shown(path), "kind": "coco", "images": c.images.len(), "annotations": c.annotations.len(), "categories": c.categories.iter().map(|c| c.name.clone()).collect::<Vec<_>>() }),
                )
            } else {
                intrinsics(path)
            }
        }
        "ply" | "pcd" => {
            if ext(path) == "ply"
                && let Ok(mesh) = TriangleMesh::read_ply(path)
            {
                return Ok(json!({
                    "file": shown(path), "kind": "mesh", "vertices": mesh.vertices.len(), "faces": mesh.faces.len(),
                    "area_m2": mesh.area(), "signed_volume_m3": mesh.signed_volume(),
                }));
            }
            let c = PointCloud::read(path)?;
            Ok(json!({
                "file": shown(path), "kind": "point cloud", "points": c.len(), "colors": c.colors.is_some(),
                "normals": c.normals.is_some(), "labels": c.labels.is_some(), "organized": c.organized, "is_dense": c.is_dense(),
            }))
        }
        "obj" | "stl" | "off" => {
            let mesh = heapscan_meshvol::io::read_mesh(path)?;
            let r = heapscan_meshvol::measure(&mesh);
            Ok(json!({
                "file": shown(path), "kind": "mesh", "vertices": mesh.vertices.len(), "faces": mesh.faces.len(),
                "area_m2": r.area_m2, "watertight": r.topology.watertight, "volume_m3": r.volume_m3,
            }))
        }
        other => bail!("{}: no reader for .{other} files", path.display()),
    }
}

fn intrinsics(path: &Path) -> Result<Value> {
    let k = CameraIntrinsics::read(path)?;
    Ok(json!({
        "file": shown(path), "kind": "intrinsics", "width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy,
        "cx": k.cx, "cy": k.cy, "distortion": k.distortion.map(|d| d.to_array().to_vec()),
    }))
}

/// Runs `heapscan info`; fails (after describing the rest) if any file is unreadable.
pub fn run(args: &InfoArgs, json_out: bool) -> Result<()> {
    let mut reports = Vec::new();
    let mut failures = Vec::new();
    for f in &args.files {
        match describe(f, args) {
            Ok(v) => reports.push(v),
            Err(e) => failures.push(super::error_chain(&e)),
        }
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            let mut fields: Vec<String> = Vec::new();
            if let Some(obj) = r.as_object() {
                for (k, v) in obj.iter().filter(|(k, _)| *k != "file" && *k != "kind") {
                    fields.push(format!("{k}={v}"));
                }
            }
            outln!(
                "{}: {}: {}",
                r["file"].as_str().unwrap_or("?"),
                r["kind"].as_str().unwrap_or("?"),
                fields.join(" ")
            );
        }
    }
    if !failures.is_empty() {
        bail!("{}", failures.join("\n"));
    }
    Ok(())
}
