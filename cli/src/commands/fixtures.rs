//! `heapscan fixtures <kind>`: synthetic scenes with exact ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use heapscan_fixtures::bin_scene::BinOptions;
use heapscan_fixtures::heap::{HeapOptions, ObjectKind};
use heapscan_fixtures::items::ItemClass;
use heapscan_fixtures::shapes::ShapesOptions;
use heapscan_pipelines::fixtures::{
    BinSummary, HeapFixtureSummary, ShapesSummary, record_rgbd, write_bins, write_heap_set, write_shape_set,
};

use super::volume::ObjectArg;
use crate::progress::Bars;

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
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100_000))]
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
    /// `rgbd` only: also write the scenes as one RGB-D MCAP recording, a frame every 1/30 s, on the topics a
    /// RealSense ROS 2 driver records (colour `rgb8`, aligned depth `16UC1`, its camera info): input for
    /// `heapscan extract --replay`.
    #[arg(long)]
    pub recording: Option<PathBuf>,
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
    /// GPS error of each photo on its own, per horizontal axis in metres (vertical: 1.5 times this).
    #[arg(long, default_value_t = 3.0, value_parser = super::f64_in(0.0, 1000.0))]
    pub gps_noise: f64,
    /// GPS bias shared by every photo of the capture, per horizontal axis in metres (vertical: 1.5 times this):
    /// how phones err over a few minutes at one spot.
    #[arg(long, default_value_t = 0.0, value_parser = super::f64_in(0.0, 1000.0))]
    pub gps_bias: f64,
    /// Write this GPSHPositioningError (m) into every photo's EXIF.
    #[arg(long, value_parser = super::f64_in(0.01, 1000.0))]
    pub gps_h_error: Option<f64>,
    /// Write no GPS into the photos.
    #[arg(long)]
    pub no_gps: bool,
    /// Write this photo's GPS (1 = the first) 3 km away, as a fix from another place.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=500))]
    pub stray_gps_photo: Option<u32>,
    /// Draw the photographer (stature from adult body-height statistics, the phone held by hand) instead of
    /// cameras at 1.45–1.7 m.
    #[arg(long)]
    pub photographer: bool,
    /// Slope of the ground in degrees (the scene tilted from East-North-Up about a random horizontal axis).
    #[arg(long, default_value_t = 0.0, value_parser = super::f64_in(0.0, 30.0))]
    pub ground_slope: f64,
    /// Lay an everyday object of known size by the heap.
    #[arg(long, value_enum)]
    pub object: Option<ObjectArg>,
    /// Scale the heap's heights by this (0: bare ground, a capture with no heap in it).
    #[arg(long, default_value_t = 1.0)]
    pub heap_height_factor: f64,
    /// Stand the heap against a wall across the far side of the walk (the arc at most 180 degrees).
    #[arg(long)]
    pub wall: bool,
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
            gps_bias_m: self.gps_bias,
            gps_h_error_m: self.gps_h_error,
            gps_written: !self.no_gps,
            gps_stray_photo: self.stray_gps_photo.map(|k| k - 1),
            photographer: self.photographer,
            ground_slope_deg: self.ground_slope,
            object: self.object.map(|o| match o {
                ObjectArg::A4 => ObjectKind::A4,
                ObjectArg::Letter => ObjectKind::Letter,
                ObjectArg::Card => ObjectKind::Card,
            }),
            heap_height_factor: self.heap_height_factor,
            wall: self.wall,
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

/// Prints a bin or rgbd set's summary.
pub fn print_bins(b: &BinSummary) {
    outln!("{} scene(s) in {}, {} items, {} visible", b.scenes, b.out.display(), b.items, b.visible_items);
}

/// Prints a heap set's summary.
pub fn print_heap(h: &HeapFixtureSummary) {
    outln!(
        "heap: {} photos in {}/images, true volume {:.4} m3, marker {}",
        h.photos,
        h.out.display(),
        h.volume_m3,
        if h.marker { "yes" } else { "no" }
    );
}

/// Prints the shapes' analytic and meshed volumes.
pub fn print_shapes(sh: &ShapesSummary) {
    outln!("{:<10} {:>14} {:>14} {:>10}", "shape", "volume m3", "mesh m3", "error %");
    for x in &sh.shapes {
        let e = 100.0 * (x.mesh_volume_m3 / x.volume_m3 - 1.0);
        outln!("{:<10} {:>14.6} {:>14.6} {:>10.4}", x.name, x.volume_m3, x.mesh_volume_m3, e);
    }
}

fn print(json: bool, value: &impl serde::Serialize, table: impl FnOnce()) -> Result<()> {
    if json {
        outln!("{}", serde_json::to_string_pretty(value)?);
    } else {
        table();
    }
    Ok(())
}

/// Runs `heapscan fixtures`.
pub fn run(args: &FixturesArgs, json: bool) -> Result<()> {
    let bars = Bars::default();
    match &args.kind {
        Kind::Bin(a) | Kind::Rgbd(a) => {
            let color = matches!(args.kind, Kind::Rgbd(_));
            let (out, seed) = (&a.common.out, a.common.seed);
            if a.recording.is_some() && !color {
                bail!("--recording needs colour frames: use `heapscan fixtures rgbd`");
            }
            let s = write_bins(out, seed, a.count, &a.options(), color, &bars)
                .with_context(|| format!("writing scenes to {}", out.display()))?;
            if let Some(r) = &a.recording {
                let n = record_rgbd(out, a.count, r, 33_333_333)?;
                if !json {
                    outln!("{n} frame(s) recorded to {}", r.display());
                }
            }
            print(json, &s, || print_bins(&s))
        }
        Kind::Heap(a) => {
            let out = &a.common.out;
            let s = write_heap_set(out, a.common.seed, &a.options(), &bars)
                .with_context(|| format!("writing the heap photo set to {}", out.display()))?;
            print(json, &s, || print_heap(&s))
        }
        Kind::Shapes(a) => {
            let out = &a.common.out;
            let options = ShapesOptions { points: a.points, noise_rel: a.noise, ..ShapesOptions::default() };
            let s = write_shape_set(out, a.common.seed, &options)
                .with_context(|| format!("writing shapes to {}", out.display()))?;
            print(json, &s, || print_shapes(&s))
        }
    }
}

impl FixturesArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        let (common, command) = match &self.kind {
            Kind::Bin(a) => (&a.common, "fixtures bin"),
            Kind::Rgbd(a) => (&a.common, "fixtures rgbd"),
            Kind::Heap(a) => (&a.common, "fixtures heap"),
            Kind::Shapes(a) => (&a.common, "fixtures shapes"),
        };
        super::Outputs::folder(&common.out, command)
    }
}
