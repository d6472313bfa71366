//! `heapscan demo`: every pipeline end to end on scenes it makes itself (the library call is
//! `heapscan_pipelines::demo::run_demo`); this file prints each step's figures.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use heapscan_pipelines::demo::{DemoOptions, DemoStep, StepSummary, run_demo};

use super::fixtures::{print_bins, print_heap, print_shapes};
use crate::progress::Bars;

/// Arguments of `heapscan demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Folder for the demo's files (default: a temporary folder, removed afterwards).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Random seed of the scenes.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Smaller images (320x240 depth, 800x600 photos) for a shorter run.
    #[arg(long)]
    quick: bool,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

fn signed(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:+.1}"))
}

/// Prints one step's figures.
fn print_step(s: &DemoStep) {
    outln!("\n== {} ({:.1} s)", s.step, s.seconds);
    match &s.summary {
        StepSummary::Bin(b) | StepSummary::Rgbd(b) => print_bins(b),
        StepSummary::Cloud(r) => super::cloud::print_report(r),
        StepSummary::Heap(h) => print_heap(h),
        StepSummary::Shapes(sh) => print_shapes(sh),
        StepSummary::Measure { meshes } => {
            outln!(
                "{:<10} {:>10} {:>14} {:>14} {:>10}",
                "mesh",
                "watertight",
                "volume m3",
                "analytic m3",
                "error %"
            );
            for m in meshes {
                outln!(
                    "{:<10} {:>10} {:>14} {:>14.6} {:>10}",
                    m.name,
                    m.watertight,
                    opt(m.volume_m3, 6),
                    m.analytic_m3,
                    opt(m.error_percent, 4)
                );
            }
        }
        StepSummary::CloudOps(c) => outln!(
            "{} points: spanning-tree normals (k = 30) {:.2}° from the true normals on average; Poisson disk 1:6 kept {}",
            c.points,
            c.normal_error_mean_deg,
            c.poisson_disk_kept
        ),
        StepSummary::Geodesic(g) => {
            outln!(
                "{}: trained on {} images in {:.1} s (epoch {} kept), {} held-out scenes; overlay {}",
                g.class,
                g.train_images,
                g.train_seconds,
                g.best_epoch,
                g.test_images,
                g.overlay.display()
            );
            outln!(
                "{:<16} {:>10} {:>12} {:>10} {:>12}",
                "method",
                "mean IoU",
                "matched IoU",
                "instances",
                "ms/instance"
            );
            for m in &g.methods {
                outln!(
                    "{:<16} {:>10.3} {:>12.3} {:>10} {:>12.2}",
                    m.method,
                    m.mean_iou,
                    m.matched_iou,
                    m.instances,
                    m.ms_per_instance
                );
            }
        }
        StepSummary::Mesh { meshes } => {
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
            for m in meshes {
                outln!(
                    "{:<10} {:<8} {:>8} {:>8.2} {:>10} {:>9} {:>12} {:>12.6} {:>9}",
                    m.name,
                    m.method,
                    m.faces,
                    m.seconds,
                    m.watertight,
                    m.boundary_edges,
                    m.volume_m3.map_or("open".to_string(), |v| format!("{v:.6}")),
                    m.analytic_m3,
                    opt(m.error_percent, 3)
                );
            }
        }
        StepSummary::Sfm(x) => outln!(
            "{}/{} photos registered, {} points, reprojection {:.3} px; against the true cameras: rotation {}° mean, \
             centre {} % of the scene; scale from {} ({} % off; GPS alone {} %); model in {}",
            x.registered,
            x.images,
            x.points,
            x.mean_reprojection_error_px,
            opt(x.rotation_error_mean_deg, 3),
            opt(x.centre_error_percent, 3),
            x.scale_source,
            signed(x.scale_error_percent),
            signed(x.gps_scale_error_percent),
            x.model.display()
        ),
        StepSummary::Volume(v) => {
            outln!(
                "true volume {:.3} m3, estimated {:.3} m3 ({:+.1} %; 95 % interval {:.3}-{:.3}, {}), scale from {}, \
             {:.0} % of the heap's volume completed on the unseen side; {:.1} s; sheet {}",
                v.true_m3,
                v.volume_m3,
                v.error_percent,
                v.interval_m3.low,
                v.interval_m3.high,
                if v.covers { "covers the truth" } else { "misses the truth" },
                v.scale_source,
                v.completed_percent,
                v.seconds,
                v.sheet.display()
            );
            for c in &v.cues {
                match (c.volume_alone_m3, c.volume_rel_std) {
                    (Some(alone), Some(sd)) => outln!(
                        "  scale cue {}: {alone:.3} m3 alone ({} %, ±{:.0} %), weight {:.0} %; {}",
                        c.kind.name(),
                        signed(c.error_percent),
                        100.0 * sd,
                        100.0 * c.weight,
                        c.detail
                    ),
                    _ => outln!("  scale cue {}: not used ({})", c.kind.name(), c.detail),
                }
            }
        }
        StepSummary::HeapRegion(h) => outln!(
            "box IoU with the true heap over {} photos: sliding-window MLP (trained on {} photos of another heap) \
             {:.3}, edge density {:.3}",
            h.photos,
            h.trained_on,
            h.mean_box_iou_mlp,
            h.mean_box_iou_edges
        ),
        StepSummary::Detector(d) => outln!(
            "trained on {} scenes, {} steps in {:.1} s (loss {:.3}); on {} held-out scenes mask AP {:.3} (AP50 {:.3}), \
             box AP {:.3}; extract {:.1} frames/s; model {} (a short demo training: BENCHMARKS.md has the full run)",
            d.trained_on,
            d.steps,
            d.train_seconds,
            d.final_loss,
            d.held_out,
            d.mask_ap,
            d.mask_ap50,
            d.box_ap,
            d.extract_fps,
            d.model.display()
        ),
    }
}

/// Runs `heapscan demo`.
pub fn run(args: &DemoArgs, json_out: bool) -> Result<()> {
    let tmp;
    let out = match &args.out {
        Some(p) => p.clone(),
        None => {
            tmp = tempfile::tempdir().context("creating a temporary folder")?;
            tmp.path().to_path_buf()
        }
    };
    let options = DemoOptions { out, seed: args.seed, quick: args.quick };
    if !json_out {
        outln!("heapscan demo in {}", options.out.display());
    }
    let report = run_demo(&options, &Bars::default(), &mut |step| {
        if !json_out {
            print_step(step);
        }
    })?;
    let start = std::time::Instant::now();
    let service = super::demo_service::run(&options.out, args.quick)?;
    if !json_out {
        outln!(
            "\n== serve (the heap's photos uploaded over HTTP, measured by a worker) ({:.1} s)",
            start.elapsed().as_secs_f64()
        );
        super::demo_service::print(&service);
    }
    let start = std::time::Instant::now();
    let live = super::demo_live::run(&options.out)?;
    if !json_out {
        outln!(
            "\n== live (the detector's frames replayed from an RGB-D recording, streamed over the Foxglove \
             WebSocket protocol to a client) ({:.1} s)",
            start.elapsed().as_secs_f64()
        );
        super::demo_live::print(&live);
    }
    if json_out {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            #[serde(flatten)]
            report: &'a heapscan_pipelines::demo::DemoReport,
            service: &'a super::demo_service::ServiceSummary,
            live: &'a super::demo_live::LiveSummary,
        }
        outln!("{}", serde_json::to_string_pretty(&Out { report: &report, service: &service, live: &live })?);
    } else if args.out.is_none() {
        outln!("\n(files removed; pass --out DIR to keep them)");
    }
    Ok(())
}

impl DemoArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        self.out.as_deref().map(|d| super::Outputs::folder(d, "demo")).unwrap_or_default()
    }
}
