//! The paper's first heap finder: Canny edges (OpenCV) counted in 100 × 100 windows; windows with more than 25
//! edge pixels are heap, and the largest connected group of them is the region.

use super::{HeapRegion, downscale, grey, region_from_windows};
use crate::{Error, Result};
use heapscan_pointcloud::ColorImage;
use opencv::core::Mat;
use opencv::prelude::*;

/// Options of the edge-density finder, defaulted to the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeDensityOptions {
    /// Width the photo is reduced to before edge detection (px).
    pub working_width: usize,
    /// Window side at that width (px): the paper's 100.
    pub window: usize,
    /// Window step (px).
    pub stride: usize,
    /// A window is heap with more than this many edge pixels: the paper's 25.
    pub min_edges: usize,
    /// Canny's lower hysteresis threshold (grey levels 0–255).
    pub canny_low: f64,
    /// Canny's upper threshold.
    pub canny_high: f64,
}

impl Default for EdgeDensityOptions {
    fn default() -> Self {
        EdgeDensityOptions {
            working_width: 640,
            window: 100,
            stride: 50,
            min_edges: 25,
            canny_low: 100.0,
            canny_high: 200.0,
        }
    }
}

impl EdgeDensityOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        if self.window == 0 || self.stride == 0 || self.window > self.working_width {
            return Err(Error::InvalidOption {
                option: "window",
                reason: "window and stride must be positive, the window at most the working width".into(),
            });
        }
        if !(self.canny_low >= 0.0 && self.canny_high >= self.canny_low) {
            return Err(Error::InvalidOption { option: "canny", reason: "need 0 ≤ low ≤ high".into() });
        }
        Ok(())
    }
}

/// Edge pixels (Canny) of a photo at the working width, row-major, with the working size.
///
/// # Errors
/// An OpenCV failure.
pub fn canny_edges(image: &ColorImage, o: &EdgeDensityOptions) -> Result<(Vec<bool>, usize, usize)> {
    let (chw, w, h) = downscale(image, o.working_width);
    let g: Vec<u8> =
        grey(&chw, w, h).into_iter().map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8).collect();
    let fail = |e: opencv::Error| Error::InvalidImage { what: "Canny".into(), reason: e.to_string() };
    let src =
        Mat::new_rows_cols_with_data(h as i32, w as i32, &g).and_then(|m| m.try_clone()).map_err(fail)?;
    let mut edges = Mat::default();
    opencv::imgproc::canny(&src, &mut edges, o.canny_low, o.canny_high, 3, false).map_err(fail)?;
    let bytes: &[u8] = edges.data_typed().map_err(fail)?;
    Ok((bytes.iter().map(|&b| b > 0).collect(), w, h))
}

/// Finds the heap by edge density; `None` when no window has enough edges.
///
/// # Errors
/// Bad options or an OpenCV failure.
pub fn find(image: &ColorImage, o: &EdgeDensityOptions) -> Result<Option<HeapRegion>> {
    o.validate()?;
    let (edges, w, h) = canny_edges(image, o)?;
    // Summed-area table of edge counts.
    let mut sat = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0u32;
        for x in 0..w {
            row += u32::from(edges[y * w + x]);
            sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
        }
    }
    let count = |x0: usize, y0: usize, x1: usize, y1: usize| {
        sat[y1 * (w + 1) + x1] + sat[y0 * (w + 1) + x0] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0]
    };
    let gw = if w >= o.window { (w - o.window) / o.stride + 1 } else { 0 };
    let gh = if h >= o.window { (h - o.window) / o.stride + 1 } else { 0 };
    let kept: Vec<bool> = (0..gw * gh)
        .map(|c| {
            let (x0, y0) = ((c % gw) * o.stride, (c / gw) * o.stride);
            count(x0, y0, x0 + o.window, y0 + o.window) as usize > o.min_edges
        })
        .collect();
    let scale = image.width() as f64 / w as f64;
    Ok(region_from_windows(&kept, (gw, gh), o.stride, o.window, scale, (image.width(), image.height())))
}
