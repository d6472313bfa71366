//! 8-bit RGB images (PNG or JPEG), row-major.

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::png::{read_rgb8, write_rgb8};

/// An RGB image, one `[r, g, b]` per pixel, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColorImage {
    width: u32,
    height: u32,
    rgb: Vec<[u8; 3]>,
}

impl ColorImage {
    /// An image from row-major pixels.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when `rgb` does not hold `width·height` pixels.
    pub fn from_pixels(width: u32, height: u32, rgb: Vec<[u8; 3]>) -> Result<Self> {
        if rgb.len() != width as usize * height as usize {
            return Err(Error::inconsistent(
                "colour image",
                format!("{} pixels for {width}x{height}", rgb.len()),
            ));
        }
        Ok(Self { width, height, rgb })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The pixel at (u, v); black outside the image.
    pub fn get(&self, u: u32, v: u32) -> [u8; 3] {
        if u >= self.width || v >= self.height { [0; 3] } else { self.rgb[(v * self.width + u) as usize] }
    }

    /// All pixels, row-major.
    pub fn as_slice(&self) -> &[[u8; 3]] {
        &self.rgb
    }

    /// Reads a PNG or JPEG (greyscale and RGBA are converted to RGB).
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file when it cannot be decoded.
    pub fn read(path: &Path) -> Result<Self> {
        let g = read_rgb8(path)?;
        Self::from_pixels(g.width, g.height, g.data)
    }

    /// Writes a PNG atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be written.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let bytes: Vec<u8> = self.rgb.iter().flatten().copied().collect();
        write_rgb8(path, self.width, self.height, &bytes)
    }
}
