//! `heapscan volume`: photos of a heap → its metric volume, in one command (the garbage paper's whole pipeline),
//! for one heap or a batch of them.

pub mod batch;
pub mod heap;
pub mod sheet;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_meshvol::heap_completion::Fill;
use heapscan_pointcloud::io::write_atomic;
use serde_json::json;

use super::dense::DenseSettings;
use super::heap_region::MethodArg;
use super::mesh::Method;
use heap::{HeapOutcome, VolumeSettings, measure_heap};

/// Prior of the hidden side's fill.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FillArg {
    /// The mean of the smooth and repose priors.
    Mean,
    /// The seen heights by elliptical radius from the foot's outline.
    Profile,
    /// The smoothest surface through what was seen.
    Smooth,
    /// The seen slope, as a pile at its angle of repose.
    Repose,
}

/// Arguments of `heapscan volume`.
#[derive(Args)]
pub struct VolumeArgs {
    /// Folder of photos of one heap (JPEG with EXIF: focal length, GPS), in capture order by name.
    #[arg(long, required_unless_present = "batch", conflicts_with = "batch")]
    images: Option<PathBuf>,
    /// A manifest of many heaps (`{"heaps": [{"id", "images", "marker_size_m"?}]}`): one job each, resumable,
    /// rows in OUT/heaps.sqlite and OUT/heaps.csv.
    #[arg(long)]
    batch: Option<PathBuf>,
    /// Output folder: report.json, sheet.png, mesh.ply, cloud.ply (the heap and its ring of ground), dense.ply,
    /// sparse/ (COLMAP model); one such folder per heap with --batch.
    #[arg(long)]
    out: PathBuf,
    /// Side (m) of the printed square marker placed by the heap: it sets the scale (otherwise GPS does).
    #[arg(long)]
    marker_size: Option<f64>,
    /// Surface method.
    #[arg(long, value_enum, default_value = "poisson")]
    surface: Method,
    /// Poisson octree depth.
    #[arg(long, default_value_t = 8)]
    poisson_depth: u32,
    /// Samples the surface is made from (the cropped dense cloud is thinned to about this many).
    #[arg(long, default_value_t = 40_000)]
    surface_points: usize,
    /// Bootstrap rounds of the ground fit for the interval.
    #[arg(long, default_value_t = 100)]
    bootstrap: usize,
    /// The fixture's truth/scene.json (or any JSON with `volume_m3`): prints the error against it.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Do not complete the side no photo saw (the volume then counts only what the photos show).
    #[arg(long)]
    no_completion: bool,
    /// Prior of the hidden side's fill: smooth (carries the seen curvature on), repose (the seen slope, as a pile
    /// at its angle of repose), mean (of those two), profile (the seen heights by elliptical radius, carried round).
    #[arg(long, value_enum, default_value = "smooth")]
    fill: FillArg,
    /// Refine the focal length in bundle adjustment even with few photos whose EXIF gives it through the sensor
    /// table (held by default below 12 photos).
    #[arg(long)]
    refine_focal: bool,
    /// Find the heap in each photo first (`heapscan heap-region`'s finders); structure from motion then uses
    /// features inside the region grown by --region-margin only.
    #[arg(long, value_enum)]
    region: Option<MethodArg>,
    /// The trained model of the region finder (mlp, cnn, detector).
    #[arg(long, requires = "region")]
    region_model: Option<PathBuf>,
    /// Context kept around the heap region, as a share of its size on every side.
    #[arg(long, default_value_t = 0.25)]
    region_margin: f64,
    /// With --batch: measure heaps again even when finished.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    dense: DenseSettings,
}

fn settings(args: &VolumeArgs, marker: Option<f64>) -> Result<VolumeSettings> {
    if let Some(m) = marker
        && !(m > 0.01 && m < 5.0)
    {
        bail!("--marker-size {m}: a marker's side must be between 0.01 and 5 m");
    }
    Ok(VolumeSettings {
        marker_size_m: marker,
        surface: args.surface,
        dense: args.dense.clone(),
        poisson_depth: args.poisson_depth,
        surface_points: args.surface_points,
        bootstrap: args.bootstrap,
        complete: !args.no_completion,
        refine_focal: args.refine_focal,
        region: args.region.map(|m| (m, args.region_model.clone(), args.region_margin)),
        fill: match args.fill {
            FillArg::Mean => Fill::Mean,
            FillArg::Smooth => Fill::Smooth,
            FillArg::Repose => Fill::Repose,
            FillArg::Profile => Fill::Profile,
        },
        write: true,
    })
}

/// The true volume from a JSON file with a `volume_m3` field.
pub fn read_truth(path: &Path) -> Result<f64> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    v.get("volume_m3")
        .and_then(serde_json::Value::as_f64)
        .with_context(|| format!("{}: no number volume_m3", path.display()))
}

/// Writes report.json and sheet.png of a measured heap.
pub fn write_report(o: &HeapOutcome, truth: Option<f64>, out: &Path) -> Result<()> {
    let path = out.join("report.json");
    let mut value = serde_json::to_value(&o.report)?;
    if let Some(t) = truth {
        value["truth"] = json!({ "volume_m3": t, "error_pct": 100.0 * (o.report.volume_m3 / t - 1.0) });
    }
    value["dense_views"] = serde_json::to_value(&o.dense.views)?;
    value["sfm"] = json!({ "summary": o.sfm.summary, "scale": o.sfm.scale });
    write_atomic(&path, |w| serde_json::to_writer_pretty(&mut *w, &value).map_err(std::io::Error::other))
        .with_context(|| format!("writing {}", path.display()))?;
    sheet::write_sheet(o, truth, &out.join("sheet.png"))
}

fn print_heap(o: &HeapOutcome, truth: Option<f64>, out: &Path) {
    let r = &o.report;
    outln!(
        "{}: volume {:.3} m³ (95 %: {:.3}–{:.3}; ground ±{:.1} %, scale ±{:.1} %), scale from {}",
        r.id,
        r.volume_m3,
        r.uncertainty.interval_m3[0],
        r.uncertainty.interval_m3[1],
        100.0 * r.uncertainty.ground_rel_std,
        100.0 * r.uncertainty.scale_rel_std,
        r.scale_source
    );
    if let Some(t) = truth {
        outln!("true volume {t:.3} m³: error {:+.2} %", 100.0 * (r.volume_m3 / t - 1.0));
    }
    outln!(
        "heap: footprint {:.2} m², height {:.2} m; {} of {} photos; {} dense points, {} on the heap; {} faces",
        r.heap.footprint_area,
        r.heap.max_height,
        r.photos.registered,
        r.photos.given,
        r.points[0],
        r.points[1],
        r.surface.faces
    );
    outln!(
        "seconds: {:.1} (sfm {:.1}, dense {:.1}, surface and volume {:.1})",
        r.seconds[3],
        r.seconds[0],
        r.seconds[1],
        r.seconds[2]
    );
    for a in &r.advice {
        outln!("note: {a}");
    }
    outln!("written to {} (report.json, sheet.png, mesh.ply, cloud.ply, dense.ply, sparse/)", out.display());
}

/// Runs `heapscan volume`.
pub fn run(args: &VolumeArgs, json_out: bool) -> Result<()> {
    if let Some(manifest) = &args.batch {
        return run_batch(args, manifest, json_out);
    }
    let Some(images) = &args.images else { bail!("--images or --batch is needed") };
    let truth = args.truth.as_deref().map(read_truth).transpose()?;
    let settings = settings(args, args.marker_size)?;
    let id = images
        .canonicalize()
        .ok()
        .and_then(|p| {
            let name = p.file_name()?.to_string_lossy().into_owned();
            // A fixture's photos sit in <heap>/images: name the heap, not the folder.
            if name == "images" {
                p.parent()?.file_name().map(|n| n.to_string_lossy().into_owned())
            } else {
                Some(name)
            }
        })
        .unwrap_or_else(|| "heap".into());
    let o = measure_heap(&id, images, &args.out, &settings)?;
    write_report(&o, truth, &args.out)?;
    for w in &o.report.warnings {
        eprintln!("warning: {w}");
    }
    if json_out {
        let mut v = serde_json::to_value(&o.report)?;
        if let Some(t) = truth {
            v["truth"] = json!({ "volume_m3": t, "error_pct": 100.0 * (o.report.volume_m3 / t - 1.0) });
        }
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_heap(&o, truth, &args.out);
    }
    Ok(())
}

fn run_batch(args: &VolumeArgs, manifest: &Path, json_out: bool) -> Result<()> {
    let entries = batch::read_manifest(manifest)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let db = batch::Database::open(&args.out.join("heaps.sqlite"))?;
    let (mut done, mut skipped, mut failed) = (0, 0, 0);
    for (k, e) in entries.iter().enumerate() {
        let out = args.out.join(&e.id);
        if !args.force && db.status(&e.id)?.as_deref() == Some("ok") && out.join("report.json").exists() {
            eprintln!("[{}/{}] {}: finished before, skipped", k + 1, entries.len(), e.id);
            skipped += 1;
            continue;
        }
        eprintln!("[{}/{}] {}: {}", k + 1, entries.len(), e.id, e.images.display());
        let result = settings(args, e.marker_size_m.or(args.marker_size))
            .and_then(|s| measure_heap(&e.id, &e.images, &out, &s))
            .and_then(|o| write_report(&o, None, &out).map(|()| o));
        match result {
            Ok(o) => {
                db.record_ok(&o.report)?;
                eprintln!(
                    "    volume {:.3} m³ (95 %: {:.3}–{:.3}) in {:.1} s",
                    o.report.volume_m3,
                    o.report.uncertainty.interval_m3[0],
                    o.report.uncertainty.interval_m3[1],
                    o.report.seconds[3]
                );
                done += 1;
            }
            Err(err) => {
                let why = format!("{err:#}");
                eprintln!("    failed: {why}");
                db.record_failure(e, &why)?;
                failed += 1;
            }
        }
    }
    let rows = db.rows()?;
    batch::write_csv(&rows, &args.out.join("heaps.csv"))?;
    if json_out {
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &json!({ "measured": done, "skipped": skipped, "failed": failed, "heaps": rows })
            )?
        );
    } else {
        outln!(
            "{:<20} {:>8} {:>10} {:>21} {:>12} {:>12}",
            "heap",
            "status",
            "volume m³",
            "95 % interval",
            "lat",
            "lon"
        );
        for r in &rows {
            let f = |x: Option<f64>, p: usize| x.map_or("-".to_string(), |v| format!("{v:.p$}"));
            outln!(
                "{:<20} {:>8} {:>10} {:>10}–{:<10} {:>12} {:>12}",
                r.id,
                r.status,
                f(r.volume_m3, 3),
                f(r.volume_low_m3, 3),
                f(r.volume_high_m3, 3),
                f(r.lat_deg, 6),
                f(r.lon_deg, 6)
            );
        }
        outln!(
            "{done} measured, {skipped} skipped (finished before), {failed} failed; {} and {}",
            args.out.join("heaps.sqlite").display(),
            args.out.join("heaps.csv").display()
        );
    }
    if failed > 0 {
        bail!("{failed} of {} heaps failed (their rows say why)", entries.len());
    }
    Ok(())
}
