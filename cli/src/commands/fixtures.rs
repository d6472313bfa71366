//! `heapscan fixtures <kind>`: synthetic scenes with exact ground truth.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use heapscan_fixtures::bin::{BinOptions, write_bin};
use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_fixtures::items::ItemClass;
use heapscan_fixtures::rgbd::write_rgbd;
use heapscan_fixtures::shapes::{ShapesOptions, write_shapes};
use serde_json::{Value, json};

use crate::progress::bar;

/// Arguments of `heapscan fixtures`.
#[derive(Args)]
pub struct FixturesArgs {
    #[command(subcommand)]
    kind: Kind,
}

/// Options shared by every kind.
#[derive(Args, Clone)]
pub struct Common {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed: the same seed writes byte-identical files.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// Options of the depth-camera scenes (bin and rgbd).
#[derive(Args, Clone)]
pub struct BinArgs {
    #[command(flatten)]
    pub common: Common,
    /// Number of scenes.
    #[arg(long, default_value_t = 1)]
    pub count: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Fewest items per scene.
    #[arg(long, default_value_t = 2)]
    pub items_min: usize,
    /// Most items per scene.
    #[arg(long, default_value_t = 30)]
    pub items_max: usize,
    /// Fill the sensor's missing pixels from their neighbours (as many drivers do).
    #[arg(long)]
    pub fill_holes: bool,
    /// Draw the items from these classes only (carrot, taro, chicken, fried_food; repeatable).
    #[arg(long = "class", value_parser = parse_class)]
    pub classes: Vec<ItemClass>,
}

fn parse_class(name: &str) -> std::result::Result<ItemClass, String> {
    ItemClass::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = ItemClass::ALL.iter().map(|c| c.name()).collect();
        format!("unknown class {name:?}; one of {}", names.join(", "))
    })
}

impl BinArgs {
    fn options(&self) -> BinOptions {
        let mut o = BinOptions {
            width: self.width,
            height: self.height,
            items_min: self.items_min,
            items_max: self.items_max,
            classes: self.classes.clone(),
            ..BinOptions::default()
        };
        o.sensor.fill_holes = self.fill_holes;
        o
    }
}

/// Options of the heap photo set.
#[derive(Args, Clone)]
pub struct HeapArgs {
    #[command(flatten)]
    pub common: Common,
    /// Photo width in pixels.
    #[arg(long, default_value_t = 1600)]
    pub width: u32,
    /// Photo height in pixels.
    #[arg(long, default_value_t = 1200)]
    pub height: u32,
    /// Number of photos.
    #[arg(long, default_value_t = 8)]
    pub views: u32,
    /// Arc walked around the heap, in degrees.
    #[arg(long, default_value_t = 180.0)]
    pub arc: f64,
    /// Leave out the printed square marker.
    #[arg(long)]
    pub no_marker: bool,
    /// GPS error per horizontal axis in metres (vertical: 1.5 times this).
    #[arg(long, default_value_t = 3.0)]
    pub gps_noise: f64,
}

impl HeapArgs {
    fn options(&self) -> HeapOptions {
        HeapOptions {
            width: self.width,
            height: self.height,
            views: self.views,
            arc_deg: self.arc,
            marker: !self.no_marker,
            gps_noise_m: self.gps_noise,
            ..HeapOptions::default()
        }
    }
}

/// Options of the analytic shapes.
#[derive(Args, Clone)]
pub struct ShapesArgs {
    #[command(flatten)]
    pub common: Common,
    /// Points sampled on each surface.
    #[arg(long, default_value_t = 20_000)]
    pub points: usize,
    /// Noise along the normal, as a fraction of each shape's size.
    #[arg(long, default_value_t = 0.002)]
    pub noise: f64,
}

#[derive(Subcommand)]
enum Kind {
    /// Depth images of food items piled in a bin, with instance labels.
    Bin(BinArgs),
    /// As bin, plus a registered colour image and COCO annotations (coco.json).
    Rgbd(BinArgs),
    /// Phone photos (JPEG + EXIF + GPS) around a garbage heap, with the true cameras, surface and volume.
    Heap(HeapArgs),
    /// Watertight meshes with analytic volume, and noisy sampled clouds with normals.
    Shapes(ShapesArgs),
}

/// Writes bin scenes and returns a summary.
pub fn bin(args: &BinArgs, color: bool) -> Result<Value> {
    let out = &args.common.out;
    let pb = bar(args.count, if color { "rgbd" } else { "bin" });
    let progress = |i: u64| pb.set_position(i);
    if color {
        write_rgbd(out, args.common.seed, args.count, &args.options(), &progress)
    } else {
        write_bin(out, args.common.seed, args.count, &args.options(), &progress)
    }
    .with_context(|| format!("writing {} scenes to {}", if color { "rgbd" } else { "bin" }, out.display()))?;
    pb.finish_and_clear();
    let mut items = 0;
    let mut visible = 0;
    for index in 1..=args.count {
        let v = read_json(&out.join(format!("scene_{index:04}/scene.json")))?;
        let inst = v["instances"].as_array().map(Vec::as_slice).unwrap_or_default();
        items += inst.len();
        visible += inst.iter().filter(|i| i["visible_pixels"].as_u64().unwrap_or(0) > 0).count();
    }
    Ok(json!({
        "kind": if color { "rgbd" } else { "bin" },
        "out": out,
        "scenes": args.count,
        "items": items,
        "visible_items": visible,
    }))
}

/// Writes a heap photo set and returns a summary.
pub fn heap(args: &HeapArgs) -> Result<Value> {
    let out = &args.common.out;
    let pb = bar(args.views as u64, "heap photos");
    write_heap(out, args.common.seed, &args.options(), &|i| pb.set_position(i))
        .with_context(|| format!("writing the heap photo set to {}", out.display()))?;
    pb.finish_and_clear();
    let truth = read_json(&out.join("truth/scene.json"))?;
    Ok(json!({
        "kind": "heap",
        "out": out,
        "photos": args.views,
        "volume_m3": truth["volume_m3"],
        "marker": truth["marker"].is_object(),
    }))
}

/// Writes the shapes and returns a summary.
pub fn shapes(args: &ShapesArgs) -> Result<Value> {
    let out = &args.common.out;
    let options = ShapesOptions { points: args.points, noise_rel: args.noise, ..ShapesOptions::default() };
    write_shapes(out, args.common.seed, &options)
        .with_context(|| format!("writing shapes to {}", out.display()))?;
    let truth = read_json(&out.join("shapes.json"))?;
    Ok(json!({ "kind": "shapes", "out": out, "shapes": truth["shapes"] }))
}

fn read_json(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Prints a summary as a short table (or JSON).
pub fn print_summary(summary: &Value, json: bool) {
    if json {
        outln!("{}", serde_json::to_string_pretty(summary).unwrap_or_default());
        return;
    }
    match summary["kind"].as_str() {
        Some("shapes") => {
            outln!("{:<10} {:>14} {:>14} {:>10}", "shape", "volume m3", "mesh m3", "error %");
            for s in summary["shapes"].as_array().map(Vec::as_slice).unwrap_or_default() {
                let (v, m) =
                    (s["volume_m3"].as_f64().unwrap_or(0.0), s["mesh_volume_m3"].as_f64().unwrap_or(0.0));
                outln!(
                    "{:<10} {:>14.6} {:>14.6} {:>10.4}",
                    s["name"].as_str().unwrap_or("?"),
                    v,
                    m,
                    100.0 * (m / v - 1.0)
                );
            }
        }
        Some("heap") => outln!(
            "heap: {} photos in {}/images, true volume {:.4} m3, marker {}",
            summary["photos"],
            summary["out"].as_str().unwrap_or(""),
            summary["volume_m3"].as_f64().unwrap_or(0.0),
            if summary["marker"].as_bool() == Some(true) { "yes" } else { "no" }
        ),
        Some("cloud") => super::cloud::print_report(summary),
        Some("cloud_ops") => outln!(
            "{} points: spanning-tree normals (k = 30) {:.2} deg from the true normals on average; Poisson disk 1:6 kept {}",
            summary["points"],
            summary["normal_error_mean_deg"].as_f64().unwrap_or(f64::NAN),
            summary["poisson_disk_kept"]
        ),
        Some("measure") => {
            outln!(
                "{:<10} {:>10} {:>14} {:>14} {:>10}",
                "mesh",
                "watertight",
                "volume m3",
                "analytic m3",
                "error %"
            );
            for m in summary["meshes"].as_array().map(Vec::as_slice).unwrap_or_default() {
                outln!(
                    "{:<10} {:>10} {:>14.6} {:>14.6} {:>10.4}",
                    m["name"].as_str().unwrap_or("?"),
                    m["watertight"].as_bool().unwrap_or(false),
                    m["volume_m3"].as_f64().unwrap_or(f64::NAN),
                    m["analytic_m3"].as_f64().unwrap_or(f64::NAN),
                    m["error_percent"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        Some("volume") => {
            let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
            outln!(
                "true volume {:.3} m3, estimated {:.3} m3 ({:+.1} %; 95 % interval {:.3}-{:.3}, {}), scale from {}, \
                 {:.0} % of the heap's volume completed on the unseen side; {:.1} s; sheet {}",
                f("true_m3"),
                f("volume_m3"),
                f("error_percent"),
                summary["interval_m3"][0].as_f64().unwrap_or(f64::NAN),
                summary["interval_m3"][1].as_f64().unwrap_or(f64::NAN),
                if summary["covers"].as_bool() == Some(true) {
                    "covers the truth"
                } else {
                    "misses the truth"
                },
                summary["scale_source"].as_str().unwrap_or("?"),
                f("completed_percent"),
                f("seconds"),
                summary["sheet"].as_str().unwrap_or("?")
            );
        }
        Some("sfm") => {
            let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
            outln!(
                "{}/{} photos registered, {} points, reprojection {:.3} px; against the true cameras: rotation {:.3}° \
                 mean, centre {:.3} % of the scene; scale from {} ({:+.1} % off; GPS alone {:+.1} %); model in {}",
                summary["registered"],
                summary["images"],
                summary["points"],
                f("mean_reprojection_error_px"),
                f("rotation_error_mean_deg"),
                f("centre_error_percent"),
                summary["scale_source"].as_str().unwrap_or("?"),
                f("scale_error_percent"),
                f("gps_scale_error_percent"),
                summary["model"].as_str().unwrap_or("?")
            );
        }
        Some("geodesic") => {
            outln!(
                "{}: trained on {} images in {:.1} s (epoch {} kept), {} held-out scenes; overlay {}",
                summary["class"].as_str().unwrap_or("?"),
                summary["train_images"],
                summary["train_seconds"].as_f64().unwrap_or(f64::NAN),
                summary["best_epoch"],
                summary["test_images"],
                summary["overlay"].as_str().unwrap_or("?")
            );
            outln!(
                "{:<16} {:>10} {:>12} {:>10} {:>12}",
                "method",
                "mean IoU",
                "matched IoU",
                "instances",
                "ms/instance"
            );
            for m in summary["methods"].as_array().map(Vec::as_slice).unwrap_or_default() {
                outln!(
                    "{:<16} {:>10.3} {:>12.3} {:>10} {:>12.2}",
                    m["method"].as_str().unwrap_or("?"),
                    m["mean_iou"].as_f64().unwrap_or(f64::NAN),
                    m["matched_iou"].as_f64().unwrap_or(f64::NAN),
                    m["instances"].as_u64().unwrap_or(0),
                    m["ms_per_instance"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        Some("mesh") => {
            outln!(
                "{:<10} {:<8} {:>8} {:>8} {:>10} {:>9} {:>12} {:>12} {:>9}",
                "shape",
                "method",
                "faces",
                "seconds",
                "watertight",
                "boundary",
                "volume m3",
                "analytic m3",
                "error %"
            );
            for m in summary["meshes"].as_array().map(Vec::as_slice).unwrap_or_default() {
                let volume = m["volume_m3"].as_f64().map_or("open".to_string(), |v| format!("{v:.6}"));
                let error = m["error_percent"].as_f64().map_or("-".to_string(), |v| format!("{v:.3}"));
                outln!(
                    "{:<10} {:<8} {:>8} {:>8.2} {:>10} {:>9} {:>12} {:>12.6} {:>9}",
                    m["name"].as_str().unwrap_or("?"),
                    m["method"].as_str().unwrap_or("?"),
                    m["faces"].as_u64().unwrap_or(0),
                    m["seconds"].as_f64().unwrap_or(f64::NAN),
                    m["watertight"].as_bool().unwrap_or(false),
                    m["boundary_edges"].as_u64().unwrap_or(0),
                    volume,
                    m["analytic_m3"].as_f64().unwrap_or(f64::NAN),
                    error
                );
            }
        }
        Some(kind) => outln!(
            "{kind}: {} scenes in {}, {} items, {} visible",
            summary["scenes"],
            summary["out"].as_str().unwrap_or(""),
            summary["items"],
            summary["visible_items"]
        ),
        None => outln!("{summary}"),
    }
}

/// Runs `heapscan fixtures`.
pub fn run(args: &FixturesArgs, json: bool) -> Result<()> {
    let summary = match &args.kind {
        Kind::Bin(a) => bin(a, false)?,
        Kind::Rgbd(a) => bin(a, true)?,
        Kind::Heap(a) => heap(a)?,
        Kind::Shapes(a) => shapes(a)?,
    };
    print_summary(&summary, json);
    Ok(())
}
