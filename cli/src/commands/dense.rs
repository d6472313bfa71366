//! `heapscan dense`: a dense coloured cloud with normals from a sparse model and its photos (PatchMatch stereo
//! and fusion, on the CPU).

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use heapscan_pointcloud::CloudFormat;
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_pointcloud::io::write_atomic;
use heapscan_sfm::dense::{DenseInput, DenseOptions, densify};
use serde_json::json;

use crate::progress::bar;

/// Dense stereo settings, shared by `dense` and `volume`; the window radius sets the bilateral spread too
/// ([`heapscan_sfm::dense::patch_match::PatchMatchOptions::set_window_radius`]).
#[derive(Args, Clone)]
pub struct DenseSettings {
    /// Longer side (px) of the images stereo works on; photos are downscaled to it.
    #[arg(long, default_value_t = DenseOptions::default().max_image_size)]
    pub dense_size: u32,
    /// PatchMatch iterations (each a red and a black pass) at the coarsest level.
    #[arg(long, default_value_t = DenseOptions::default().patch_match.iterations)]
    pub dense_iterations: usize,
    /// Times the images are halved for coarse-to-fine PatchMatch (0: full resolution only, 5× slower).
    #[arg(long, default_value_t = DenseOptions::default().patch_match.coarse_levels)]
    pub coarse_levels: usize,
    /// PatchMatch iterations at each finer level, starting from the coarser level's planes.
    #[arg(long, default_value_t = DenseOptions::default().patch_match.fine_iterations)]
    pub fine_iterations: usize,
    /// Source views per reference view.
    #[arg(long, default_value_t = DenseOptions::default().max_sources)]
    pub dense_sources: usize,
    /// Half the matching window's side (px); samples every other pixel.
    #[arg(long, default_value_t = DenseOptions::default().patch_match.window_radius)]
    pub window_radius: usize,
    /// Fewest views (the reference included) that must agree on a fused point.
    #[arg(long, default_value_t = DenseOptions::default().fusion.min_views)]
    pub min_views: usize,
    /// Largest matching cost (1 − NCC) of a fused pixel.
    #[arg(long, default_value_t = DenseOptions::default().fusion.max_cost)]
    pub max_cost: f32,
    /// Seed of PatchMatch's random planes.
    #[arg(long, default_value_t = 0)]
    pub dense_seed: u64,
}

impl DenseSettings {
    /// The library options.
    pub fn options(&self) -> DenseOptions {
        let mut o = DenseOptions {
            max_image_size: self.dense_size,
            max_sources: self.dense_sources,
            ..DenseOptions::default()
        };
        o.patch_match.iterations = self.dense_iterations;
        o.patch_match.coarse_levels = self.coarse_levels;
        o.patch_match.fine_iterations = self.fine_iterations;
        o.patch_match.set_window_radius(self.window_radius);
        o.patch_match.seed = self.dense_seed;
        o.fusion.min_views = self.min_views;
        o.fusion.max_cost = self.max_cost;
        o
    }
}

/// Arguments of `heapscan dense`.
#[derive(Args)]
pub struct DenseArgs {
    /// COLMAP text model (cameras.txt, images.txt, points3D.txt), e.g. from `heapscan sfm`.
    #[arg(long)]
    model: PathBuf,
    /// Folder of the model's photos (by their names in images.txt).
    #[arg(long)]
    images: PathBuf,
    /// Output cloud (PLY or PCD, binary): positions, colours, normals.
    #[arg(long)]
    out: PathBuf,
    /// Also write a JSON report here.
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(flatten)]
    settings: DenseSettings,
}

/// Runs `heapscan dense`.
pub fn run(args: &DenseArgs, json_out: bool) -> Result<()> {
    let options = args.settings.options();
    options.validate()?;
    let model = ColmapModel::read_text(&args.model)?;
    let input = DenseInput::from_colmap(&model, &args.images, options.max_image_size).with_context(|| {
        format!("reading the photos of {} from {}", args.model.display(), args.images.display())
    })?;
    let pb = bar(input.views.len() as u64, "depth maps");
    let result = densify(&input, &options, &|done, _| pb.set_position(done as u64));
    pb.finish_and_clear();
    let result = result?;
    let out = &args.out;
    result
        .cloud
        .write(out, CloudFormat::binary_for(out)?)
        .with_context(|| format!("writing {}", out.display()))?;
    for w in &result.warnings {
        eprintln!("warning: {w}");
    }
    let report = json!({
        "model": shown(&args.model), "images": shown(&args.images), "out": shown(&args.out), "points": result.cloud.len(),
        "voxel": result.voxel, "seconds": result.seconds,
        "views": result.views, "warnings": result.warnings,
    });
    if let Some(path) = &args.report {
        write_atomic(path, |w| serde_json::to_writer_pretty(&mut *w, &report).map_err(std::io::Error::other))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    outln!("{:<16} {:>9} {:>8} {:>9}  sources", "view", "size", "matched", "confirmed");
    for v in &result.views {
        outln!(
            "{:<16} {:>4}x{:<4} {:>7.1}% {:>9}  {}",
            v.name,
            v.size[0],
            v.size[1],
            100.0 * v.matched_fraction,
            v.consistent_points,
            v.sources.join(" ")
        );
    }
    outln!(
        "{} points (merged on a {:.4} voxel) in {:.1} s (PatchMatch {:.1} s, fusion {:.1} s) → {}",
        result.cloud.len(),
        result.voxel,
        result.seconds.patch_match + result.seconds.fusion,
        result.seconds.patch_match,
        result.seconds.fusion,
        args.out.display()
    );
    Ok(())
}

impl DenseArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("--out", Some(&self.out)), ("--report", self.report.as_deref())])
    }
}
