//! `heapscan volume`: photos of a heap → its metric volume, in one command, for one heap or a batch of them
//! (the library call is `heapscan_pipelines::volume::measure_heap`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_meshvol::heap_completion::Fill;
use heapscan_pipelines::batch::{BatchOptions, HeapOutcome, run_batch};
use heapscan_pipelines::volume::{
    CameraHeightPrior, HeapReport, RegionOptions, VolumeOptions, measure_heap, read_true_volume,
};
use heapscan_sfm::sheet::{FLAT_OBJECTS, FlatObject};

use super::dense::DenseSettings;
use super::heap_region::FinderArg;
use super::mesh::MethodArg;
use crate::progress::Bars;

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

impl From<FillArg> for Fill {
    fn from(f: FillArg) -> Self {
        match f {
            FillArg::Mean => Fill::Mean,
            FillArg::Profile => Fill::Profile,
            FillArg::Smooth => Fill::Smooth,
            FillArg::Repose => Fill::Repose,
        }
    }
}

/// A flat object of known size.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ObjectArg {
    /// A sheet of A4 paper (210 × 297 mm).
    A4,
    /// A sheet of US Letter paper (8.5 × 11 in).
    Letter,
    /// A credit-card-sized card (85.60 × 53.98 mm).
    Card,
}

impl From<ObjectArg> for FlatObject {
    fn from(o: ObjectArg) -> Self {
        match o {
            ObjectArg::A4 => FlatObject::A4,
            ObjectArg::Letter => FlatObject::Letter,
            ObjectArg::Card => FlatObject::Card,
        }
    }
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
    /// Side (m) of the printed square marker placed by the heap: the surest scale cue (GPS and the camera height
    /// are the others).
    #[arg(long)]
    marker_size: Option<f64>,
    /// The photographer's camera height above the ground (m), a scale cue; the default is an adult's, holding a
    /// phone a little below the eyes (body-height statistics; see the README).
    #[arg(long, default_value_t = CameraHeightPrior::default().mean_m, conflicts_with = "no_camera_height")]
    camera_height: f64,
    /// Its standard deviation (m): how sure the height is (0.03 for a height you measured).
    #[arg(long, default_value_t = CameraHeightPrior::default().sd_m, conflicts_with = "no_camera_height")]
    camera_height_sd: f64,
    /// Leave the camera height out of the scale (a drone, a tripod, photos from a window).
    #[arg(long)]
    no_camera_height: bool,
    /// The flat object of known size laid on the ground by the heap (a4, letter, card); without it all three
    /// are searched for.
    #[arg(long, value_enum, conflicts_with = "no_object")]
    object: Option<ObjectArg>,
    /// Do not search the photos for a sheet of paper or a card.
    #[arg(long)]
    no_object: bool,
    /// Surface method.
    #[arg(long, value_enum, default_value = "poisson")]
    surface: MethodArg,
    /// Poisson octree depth.
    #[arg(long, default_value_t = VolumeOptions::default().poisson_depth)]
    poisson_depth: u32,
    /// Samples the surface is made from (the cropped dense cloud is thinned to about this many).
    #[arg(long, default_value_t = VolumeOptions::default().surface_points)]
    surface_points: usize,
    /// Bootstrap rounds of the ground fit for the interval.
    #[arg(long, default_value_t = VolumeOptions::default().bootstrap)]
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
    /// Fail instead of giving a volume in model units when neither a marker nor GPS gives a scale.
    #[arg(long)]
    require_metric: bool,
    /// Find the heap in each photo first (`heapscan heap-region`'s finders); structure from motion then uses
    /// features inside the region grown by --region-margin only.
    #[arg(long, value_enum)]
    region: Option<FinderArg>,
    /// The trained model of the region finder (mlp, cnn, detector).
    #[arg(long, requires = "region")]
    region_model: Option<PathBuf>,
    /// Context kept around the heap region, as a share of its size on every side.
    #[arg(long, default_value_t = 0.25, value_parser = super::f64_in(0.0, 2.0))]
    region_margin: f64,
    /// With --batch: measure heaps again even when finished.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    dense: DenseSettings,
}

impl VolumeArgs {
    fn options(&self) -> VolumeOptions {
        VolumeOptions {
            marker_size_m: self.marker_size,
            surface: self.surface.into(),
            poisson_depth: self.poisson_depth,
            surface_points: self.surface_points,
            bootstrap: self.bootstrap,
            completion: (!self.no_completion).then_some(self.fill.into()),
            dense: self.dense.options(),
            region: self.region.map(|f| RegionOptions {
                finder: f.into(),
                model: self.region_model.clone(),
                margin: self.region_margin,
            }),
            refine_focal: self.refine_focal,
            require_metric_scale: self.require_metric,
            camera_height: (!self.no_camera_height)
                .then_some(CameraHeightPrior { mean_m: self.camera_height, sd_m: self.camera_height_sd }),
            objects: match (self.no_object, self.object) {
                (true, _) => Vec::new(),
                (false, Some(o)) => vec![o.into()],
                (false, None) => FLAT_OBJECTS.to_vec(),
            },
        }
    }
}

fn print_heap(r: &HeapReport, out: &std::path::Path) {
    let u = &r.uncertainty;
    outln!(
        "{}: volume {:.3} m³ (95 %: {:.3}–{:.3}; ground ±{:.1} %, scale ±{:.1} %, completion ±{:.1} %, surface \
         ±{:.1} %), scale from {}",
        r.id,
        r.volume_m3,
        u.interval_m3.low,
        u.interval_m3.high,
        100.0 * u.ground_rel_std,
        100.0 * u.scale_rel_std,
        100.0 * u.completion_rel_std,
        100.0 * u.surface_rel_std,
        r.scale_source
    );
    for c in &r.scale_cues.cues {
        outln!("scale cue {}: {}", c.kind.name(), cue_line(c, r.volume_m3, r.scale_cues.factor));
    }
    if let Some(t) = &r.truth {
        outln!(
            "true volume {:.3} m³: error {:+.2} %, {}",
            t.volume_m3,
            t.error_pct,
            if t.covered { "inside the interval" } else { "outside the interval" }
        );
    }
    outln!(
        "heap: footprint {:.2} m², height {:.2} m; {} of {} photos; {} dense points, {} on the heap; {} {} faces",
        r.heap.footprint_area,
        r.heap.max_height,
        r.photos.registered,
        r.photos.given,
        r.points.dense,
        r.points.cropped,
        r.surface.faces,
        r.surface.method
    );
    let s = &r.seconds;
    outln!(
        "seconds: {:.1} (sfm {:.1} of which scale cues {:.1}, dense {:.1}, surface and volume {:.1})",
        s.total,
        s.sfm,
        s.scale,
        s.dense,
        s.surface
    );
    for a in &r.advice {
        outln!("note: {a}");
    }
    outln!("written to {} (report.json, sheet.png, mesh.ply, cloud.ply, dense.ply, sparse/)", out.display());
}

/// One cue in words: the volume it alone gives, its spread, its weight, or why it was left out.
fn cue_line(c: &heapscan_pipelines::volume::ScaleCue, volume: f64, fused: f64) -> String {
    if !c.factor.is_finite() {
        return format!("not used ({})", c.detail);
    }
    let alone = volume * (c.factor / fused).powi(3);
    let head = format!("{alone:.3} m³ alone (±{:.0} % on the volume)", 300.0 * c.rel_std);
    if c.used {
        format!("{head}, weight {:.0} %; {}", 100.0 * c.weight, c.detail)
    } else {
        format!("{head}, not used: {}", c.detail)
    }
}

/// Runs `heapscan volume`.
pub fn run(args: &VolumeArgs, json_out: bool) -> Result<()> {
    let options = args.options();
    options.validate()?;
    super::check_output_folder(&args.out)?;
    if let Some(manifest) = &args.batch {
        return run_many(args, manifest, options, json_out);
    }
    let Some(images) = &args.images else { bail!("--images or --batch is needed") };
    let truth = args.truth.as_deref().map(read_true_volume).transpose()?;
    let bars = Bars::default();
    let mut m = measure_heap(images, &options, &bars)?;
    if let Some(t) = truth {
        m.report.compare_with_truth(t);
    }
    m.write(&args.out).with_context(|| format!("writing the outputs into {}", args.out.display()))?;
    for w in &m.report.warnings {
        eprintln!("warning: {w}");
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&m.report)?);
    } else {
        print_heap(&m.report, &args.out);
    }
    Ok(())
}

fn run_many(
    args: &VolumeArgs,
    manifest: &std::path::Path,
    volume: VolumeOptions,
    json_out: bool,
) -> Result<()> {
    let options = BatchOptions { volume, force: args.force };
    let bars = Bars::default();
    let report = run_batch(manifest, &args.out, &options, &bars, &mut |e| {
        let (k, n, id) = (e.index + 1, e.total, &e.entry.id);
        match e.outcome {
            None => eprintln!("[{k}/{n}] {id}: {}", e.entry.images.display()),
            Some(HeapOutcome::Skipped) => eprintln!("[{k}/{n}] {id}: finished before, skipped"),
            Some(HeapOutcome::Measured { volume_m3, interval_m3, seconds }) => eprintln!(
                "    volume {volume_m3:.3} m³ (95 %: {:.3}–{:.3}) in {seconds:.1} s",
                interval_m3.low, interval_m3.high
            ),
            Some(HeapOutcome::Failed { reason }) => eprintln!("    failed: {reason}"),
        }
    })?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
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
        for r in &report.heaps {
            let f = |x: Option<f64>, p: usize| x.map_or("-".to_string(), |v| format!("{v:.p$}"));
            outln!(
                "{:<20} {:>8} {:>10} {:>10}–{:<10} {:>12} {:>12}",
                r.id,
                r.state.name(),
                f(r.volume_m3, 3),
                f(r.volume_low_m3, 3),
                f(r.volume_high_m3, 3),
                f(r.lat_deg, 6),
                f(r.lon_deg, 6)
            );
        }
        outln!(
            "{} measured, {} skipped (finished before), {} failed; {} and {}",
            report.measured,
            report.skipped,
            report.failed,
            report.database.display(),
            report.csv.display()
        );
    }
    if report.failed > 0 {
        bail!(
            "{} of {} heaps failed (their rows say why)",
            report.failed,
            report.measured + report.skipped + report.failed
        );
    }
    Ok(())
}

impl VolumeArgs {
    /// What the command writes: one heap's outputs in `--out`; a batch keeps its own record of what is done
    /// (its database), so its folder is not cleaned of earlier heaps.
    pub fn outputs(&self) -> super::Outputs<'_> {
        if self.batch.is_some() {
            super::Outputs::default()
        } else {
            super::Outputs::folder(&self.out, "volume")
        }
    }
}
