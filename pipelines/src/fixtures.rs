//! Synthetic scenes written by `heapscan-fixtures` (`heapscan fixtures`, and the demo's scenes), with a summary
//! of each set read back from its truth files.

use std::path::{Path, PathBuf};

use heapscan_fixtures::bin_scene::{BinOptions, write_bin};
use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_fixtures::rgbd::write_rgbd;
use heapscan_fixtures::shapes::{ShapesOptions, write_shapes};
use serde::Deserialize;

use serde::Serialize;

use crate::progress::Progress;
use crate::{Error, Result};

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::bad_input(path, e.to_string()))
}

/// Scenes written by a depth-camera fixture.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BinSummary {
    /// Folder.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub out: PathBuf,
    /// Scenes.
    pub scenes: u64,
    /// Items dropped into the bins.
    pub items: usize,
    /// Items that some pixel sees.
    pub visible_items: usize,
}

/// A heap photo set.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HeapFixtureSummary {
    /// Folder.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub out: PathBuf,
    /// Photos.
    pub photos: u32,
    /// The exact volume above the ground (m³).
    pub volume_m3: f64,
    /// Whether a printed marker lies beside the heap.
    pub marker: bool,
}

/// One analytic shape.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShapeSummary {
    /// Name.
    pub name: String,
    /// Analytic volume (m³).
    pub volume_m3: f64,
    /// Its mesh's volume (m³).
    pub mesh_volume_m3: f64,
}

/// The shapes written.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShapesSummary {
    /// Folder.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub out: PathBuf,
    /// Each shape.
    pub shapes: Vec<ShapeSummary>,
}

/// Writes `count` depth-camera scenes (`rgbd`: with colour and COCO annotations) of seed `seed` into `out`, and
/// counts their items.
///
/// # Errors
/// Invalid options; files that cannot be written or read back.
pub fn write_bins(
    out: &Path,
    seed: u64,
    count: u64,
    options: &BinOptions,
    color: bool,
    progress: &dyn Progress,
) -> Result<BinSummary> {
    progress.begin(if color { "rgbd" } else { "bin" }, Some(count));
    let written = if color {
        write_rgbd(out, seed, count, options, &|i| progress.advance(i))
    } else {
        write_bin(out, seed, count, options, &|i| progress.advance(i))
    };
    progress.end();
    written?;
    #[derive(Deserialize)]
    struct Instance {
        visible_pixels: usize,
    }
    #[derive(Deserialize)]
    struct Scene {
        instances: Vec<Instance>,
    }
    let (mut items, mut visible) = (0, 0);
    for index in 1..=count {
        let s: Scene = read_json(&out.join(format!("scene_{index:04}/scene.json")))?;
        items += s.instances.len();
        visible += s.instances.iter().filter(|i| i.visible_pixels > 0).count();
    }
    Ok(BinSummary { out: out.to_path_buf(), scenes: count, items, visible_items: visible })
}

/// Writes a heap photo set of seed `seed` into `out`.
///
/// # Errors
/// Invalid options; files that cannot be written or read back.
pub fn write_heap_set(
    out: &Path,
    seed: u64,
    options: &HeapOptions,
    progress: &dyn Progress,
) -> Result<HeapFixtureSummary> {
    progress.begin("heap photos", Some(u64::from(options.views)));
    let written = write_heap(out, seed, options, &|i| progress.advance(i));
    progress.end();
    written?;
    #[derive(Deserialize)]
    struct Scene {
        volume_m3: f64,
        marker: Option<serde_json::Value>,
    }
    let s: Scene = read_json(&out.join("truth/scene.json"))?;
    Ok(HeapFixtureSummary {
        out: out.to_path_buf(),
        photos: options.views,
        volume_m3: s.volume_m3,
        marker: s.marker.is_some_and(|m| m.is_object()),
    })
}

/// Writes the analytic shapes of seed `seed` into `out`.
///
/// # Errors
/// Invalid options; files that cannot be written or read back.
pub fn write_shape_set(out: &Path, seed: u64, options: &ShapesOptions) -> Result<ShapesSummary> {
    write_shapes(out, seed, options)?;
    #[derive(Deserialize)]
    struct Truth {
        shapes: Vec<ShapeSummary>,
    }
    let t: Truth = read_json(&out.join("shapes.json"))?;
    Ok(ShapesSummary { out: out.to_path_buf(), shapes: t.shapes })
}

/// Writes the `count` scenes of an `rgbd` set in `dir` as one RGB-D MCAP recording at `path`
/// ([`heapscan_pointcloud::ros2::rgbd::write_rgbd_mcap`]), a frame every `period_ns`; the frames written.
///
/// # Errors
/// A scene that cannot be read, a file that cannot be written.
pub fn record_rgbd(dir: &Path, count: u64, path: &Path, period_ns: u64) -> Result<u64> {
    use heapscan_pointcloud::{CameraIntrinsics, ColorImage, DepthImage, DepthPngOptions};
    let mut frames = Vec::new();
    for index in 1..=count {
        let scene = dir.join(heapscan_fixtures::bin_scene::scene_dir_name(index));
        let k = CameraIntrinsics::read(&scene.join("intrinsics.json"))?;
        let color = ColorImage::read(&scene.join("color.png"))?;
        let depth = DepthImage::read_png_for(&scene.join("depth.png"), &DepthPngOptions::default(), &k)?;
        frames.push((k, color, depth));
    }
    let start = 1_700_000_000_000_000_000u64;
    let n = heapscan_pointcloud::ros2::rgbd::write_rgbd_mcap(
        path,
        frames.iter().enumerate().map(|(i, (k, c, d))| (k, c, d, start + i as u64 * period_ns)),
        heapscan_pointcloud::DEFAULT_DEPTH_SCALE,
    )?;
    Ok(n)
}
