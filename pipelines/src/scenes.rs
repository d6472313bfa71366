//! Annotated depth scenes for few-shot segmentation: frame folders with `depth.png` and `labels.png`, the
//! workspace from `roi.png` or, for a `bin` fixture, from the tray opening its `scene.json` describes.

use std::path::{Path, PathBuf};

use heapscan_geodesic::AnnotatedDepth;
use heapscan_pointcloud::frames::{FrameFiles, list_frames};
use heapscan_pointcloud::{CameraIntrinsics, DepthImage, DepthPngOptions, LabelImage, Mask};

use crate::{Error, Result};

/// One annotated scene from its frame folder.
///
/// # Errors
/// A missing `labels.png`; files that cannot be read or disagree in size, named.
pub fn load_annotated(frame: &FrameFiles) -> Result<AnnotatedDepth> {
    let depth = DepthImage::read_png(&frame.depth, &DepthPngOptions::default())?;
    let labels_path = frame
        .labels
        .as_ref()
        .ok_or_else(|| Error::bad_input(&frame.dir, "no labels.png (the annotation)"))?;
    let labels = LabelImage::read_png(labels_path)?;
    let intrinsics = frame.intrinsics.as_deref().map(CameraIntrinsics::read).transpose()?;
    let bad = |e: heapscan_geodesic::Error| Error::bad_input(&frame.dir, e.to_string());
    let scene = AnnotatedDepth::new(frame.name.clone(), depth, labels, intrinsics).map_err(bad)?;
    let roi = workspace(&frame.dir, intrinsics.as_ref(), scene.depth.width(), scene.depth.height())?;
    Ok(match roi {
        Some(r) => scene.with_roi(r).map_err(bad)?,
        None => scene,
    })
}

/// The workspace of the frame in `dir` (`width` × `height`): its `roi.png`, else the tray opening a `bin`
/// fixture's `scene.json` describes (with the intrinsics); `None` when it has neither.
///
/// # Errors
/// A `roi.png` or `scene.json` that cannot be read, named.
pub fn workspace(
    dir: &Path,
    intrinsics: Option<&CameraIntrinsics>,
    width: u32,
    height: u32,
) -> Result<Option<Mask>> {
    let roi = dir.join("roi.png");
    if roi.is_file() {
        return Ok(Some(Mask::read_png(&roi)?));
    }
    let scene = dir.join("scene.json");
    let (Some(k), true) = (intrinsics, scene.is_file()) else { return Ok(None) };
    let bytes = std::fs::read(&scene).map_err(|e| Error::io(&scene, e))?;
    match heapscan_fixtures::bin_scene::opening_mask_from_scene_json(&bytes, *k) {
        Some(pixels) => Ok(Some(Mask::from_bools(width, height, &pixels)?)),
        None => Ok(None),
    }
}

/// The annotated scenes under `paths` (frame folders, or folders of them), at most `limit` of them.
///
/// # Errors
/// As [`list_frames`] and [`load_annotated`].
pub fn load_annotated_scenes(paths: &[PathBuf], limit: Option<usize>) -> Result<Vec<AnnotatedDepth>> {
    let mut frames = list_frames(paths)?;
    if let Some(n) = limit {
        frames.truncate(n);
    }
    frames.iter().map(load_annotated).collect()
}
