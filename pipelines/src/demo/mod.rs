//! `heapscan demo` as a library call: makes one scene of each kind with `heapscan-fixtures` and runs every stage
//! and pipeline on it, each against the scene's exact truth.

mod steps;
mod summary;

use std::path::PathBuf;
use std::time::Instant;

pub use summary::{
    CloudOpsSummary, DemoReport, DemoStep, DetectorSummary, GeodesicSummary, HeapRegionSummary, MeshVolume,
    MethodScore, SfmStepSummary, StepSummary, SurfaceRow, VolumeStepSummary,
};

use heapscan_fixtures::bin_scene::BinOptions;
use heapscan_fixtures::heap::{HeapOptions, ObjectKind};
use heapscan_fixtures::shapes::ShapesOptions;

use crate::clouds::{CloudsOptions, frames_in, run_clouds};
use crate::fixtures::{write_bins, write_heap_set, write_shape_set};
use crate::progress::Progress;
use crate::{Error, Result};

/// What the demo makes and where.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Folder for its files (created).
    pub out: PathBuf,
    /// Seed of the scenes.
    pub seed: u64,
    /// Smaller images (320 × 240 depth, 800 × 600 photos) and shorter training, for a shorter run.
    pub quick: bool,
}

/// The typed report's file in the demo's folder (JSON of [`DemoReport`]).
pub const REPORT_FILE: &str = "demo.json";

/// Runs the demo; `on_step` hears of each step as it finishes. The report is also written to
/// [`REPORT_FILE`] in the demo's folder.
///
/// # Errors
/// The first step that fails, with its stage's error.
pub fn run_demo(
    options: &DemoOptions,
    progress: &dyn Progress,
    on_step: &mut dyn FnMut(&DemoStep),
) -> Result<DemoReport> {
    let root = &options.out;
    std::fs::create_dir_all(root).map_err(|e| Error::io(root, e))?;
    let (seed, quick) = (options.seed, options.quick);
    let mut report = DemoReport { out: root.clone(), steps: Vec::new() };
    let mut step = |name: &str, run: &mut dyn FnMut() -> Result<StepSummary>| -> Result<()> {
        progress.begin(name, None);
        let t = Instant::now();
        let summary = run();
        progress.end();
        let s = DemoStep { step: name.into(), seconds: t.elapsed().as_secs_f64(), summary: summary? };
        on_step(&s);
        report.steps.push(s);
        Ok(())
    };
    let (width, height) = if quick { (320, 240) } else { (640, 480) };
    let bins = BinOptions { width, height, ..BinOptions::default() };
    step("fixtures bin", &mut || {
        Ok(StepSummary::Bin(write_bins(&root.join("bin"), seed, 1, &bins, false, progress)?))
    })?;
    step("fixtures rgbd", &mut || {
        Ok(StepSummary::Rgbd(write_bins(&root.join("rgbd"), seed, 1, &bins, true, progress)?))
    })?;
    step("cloud (masks -> per-class clouds, MCAP)", &mut || {
        let frames = frames_in(&root.join("rgbd"))?;
        Ok(StepSummary::Cloud(run_clouds(
            &frames,
            &CloudsOptions::ply_and_mcap(root.join("clouds")),
            progress,
        )?))
    })?;
    let heap = root.join("heap");
    let (width, height) = if quick { (800, 600) } else { (1600, 1200) };
    // The marker and an A4 sheet beside it: the volume step shows what each scale cue gives on its own.
    let photos = HeapOptions { width, height, object: Some(ObjectKind::A4), ..HeapOptions::default() };
    step("fixtures heap", &mut || Ok(StepSummary::Heap(write_heap_set(&heap, seed, &photos, progress)?)))?;
    step("heap volume (true surface above the fitted ground)", &mut || steps::true_heap_volume(&heap))?;
    let shapes_dir = root.join("shapes");
    let shape_options = ShapesOptions {
        points: if quick { 2_000 } else { 20_000 },
        noise_rel: 0.002,
        ..ShapesOptions::default()
    };
    let mut written = None;
    step("fixtures shapes", &mut || {
        let s = write_shape_set(&shapes_dir, seed, &shape_options)?;
        written = Some(s.clone());
        Ok(StepSummary::Shapes(s))
    })?;
    let shapes = written.ok_or_else(|| Error::option("demo", "the shapes step wrote nothing"))?;
    step("measure (meshes -> volume, watertight)", &mut || steps::measure_shapes(&shapes))?;
    step("cloud ops (normals, Poisson disk 1:6)", &mut || steps::cloud_ops(&shapes_dir))?;
    step("geodesic (train on 3 depth images, segment held-out ones)", &mut || {
        steps::geodesic(root, seed, quick)
    })?;
    step("mesh (screened Poisson and ball pivoting of the noisy clouds)", &mut || {
        steps::reconstruct_shapes(&shapes, if quick { 6 } else { 8 })
    })?;
    step("sfm (8 heap photos -> cameras and points, COLMAP model)", &mut || steps::sfm(&heap))?;
    step("volume (photos -> dense cloud -> surface -> metric volume, one command)", &mut || {
        steps::volume(&heap, quick, progress)
    })?;
    step("heap region (MLP trained on another heap's photos; edge density)", &mut || {
        steps::heap_region(root, seed)
    })?;
    step("detector (compact Cascade Mask R-CNN trained on rgbd scenes; COCO AP; extract)", &mut || {
        steps::detector(root, seed, quick, progress)
    })?;
    crate::volume::write_json(&root.join(REPORT_FILE), &report)?;
    Ok(report)
}
