//! 16-bit and 8-bit greyscale PNG reading and writing, with errors that name the file.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};

use crate::error::{Error, Result};
use crate::io::{read_bytes, write_atomic};

/// A decoded greyscale image: its size and samples, row-major.
pub struct Grey<T> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Samples, row-major.
    pub data: Vec<T>,
}

fn decode(path: &Path) -> Result<DynamicImage> {
    let bytes = read_bytes(path)?;
    // Binary PGM (P5) for raw sensor frames such as NYU Depth v2; PNG otherwise.
    let format = if bytes.starts_with(b"P5") { ImageFormat::Pnm } else { ImageFormat::Png };
    if format == ImageFormat::Png && !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(Error::malformed(path, "not a PNG file (bad signature)"));
    }
    image::load_from_memory_with_format(&bytes, format)
        .map_err(|e| Error::malformed(path, format!("cannot decode {format:?}: {e}")))
}

fn describe(img: &DynamicImage) -> String {
    format!("{:?}", img.color())
}

/// Reads a single-channel 16-bit PNG; `what` names the content in errors ("depth", "labels").
///
/// # Errors
/// [`Error::Malformed`] when the file is not a PNG, is truncated, or is not 16-bit greyscale.
pub fn read_grey16(path: &Path, what: &str) -> Result<Grey<u16>> {
    match decode(path)? {
        DynamicImage::ImageLuma16(img) => {
            Ok(Grey { width: img.width(), height: img.height(), data: img.into_raw() })
        }
        other => Err(Error::malformed(
            path,
            format!("{what} PNG must be 16-bit single-channel, this one is {}", describe(&other)),
        )),
    }
}

/// Reads a single-channel 8-bit PNG (1-, 2-, 4-bit greyscale are widened to 8).
///
/// # Errors
/// [`Error::Malformed`] when the file is not a PNG, is truncated, or is not 8-bit greyscale.
pub fn read_grey8(path: &Path, what: &str) -> Result<Grey<u8>> {
    match decode(path)? {
        DynamicImage::ImageLuma8(img) => {
            Ok(Grey { width: img.width(), height: img.height(), data: img.into_raw() })
        }
        other => Err(Error::malformed(
            path,
            format!("{what} PNG must be 8-bit single-channel, this one is {}", describe(&other)),
        )),
    }
}

fn encode_to(path: &Path, img: DynamicImage) -> Result<()> {
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| Error::malformed(path, format!("cannot encode PNG: {e}")))?;
    let bytes = buf.into_inner();
    write_atomic(path, |w| w.write_all(&bytes))
}

/// Writes a single-channel 16-bit PNG atomically.
///
/// # Errors
/// [`Error::Inconsistent`] when `data` does not hold `width·height` samples, [`Error::Io`] on write failure.
pub fn write_grey16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<()> {
    let img =
        ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(width, height, data.to_vec()).ok_or_else(|| {
            Error::inconsistent(
                path.display().to_string(),
                format!("{} samples for {width}x{height}", data.len()),
            )
        })?;
    encode_to(path, DynamicImage::ImageLuma16(img))
}

/// Writes a single-channel 8-bit PNG atomically.
///
/// # Errors
/// [`Error::Inconsistent`] when `data` does not hold `width·height` samples, [`Error::Io`] on write failure.
pub fn write_grey8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    let img = ImageBuffer::<Luma<u8>, Vec<u8>>::from_raw(width, height, data.to_vec()).ok_or_else(|| {
        Error::inconsistent(
            path.display().to_string(),
            format!("{} samples for {width}x{height}", data.len()),
        )
    })?;
    encode_to(path, DynamicImage::ImageLuma8(img))
}

/// Writes an 8-bit RGB PNG atomically.
///
/// # Errors
/// [`Error::Inconsistent`] when `rgb` does not hold `3·width·height` bytes, [`Error::Io`] on write failure.
pub fn write_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let img = image::RgbImage::from_raw(width, height, rgb.to_vec()).ok_or_else(|| {
        Error::inconsistent(
            path.display().to_string(),
            format!("{} bytes for {width}x{height} RGB", rgb.len()),
        )
    })?;
    encode_to(path, DynamicImage::ImageRgb8(img))
}

/// Reads an 8-bit colour image (PNG or JPEG) as packed RGB; greyscale and RGBA are converted.
///
/// # Errors
/// [`Error::Malformed`] when the file cannot be decoded.
pub fn read_rgb8(path: &Path) -> Result<Grey<[u8; 3]>> {
    let bytes = read_bytes(path)?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| Error::malformed(path, format!("cannot decode image: {e}")))?;
    let rgb = img.to_rgb8();
    let (width, height) = rgb.dimensions();
    let data = rgb.pixels().map(|p| p.0).collect();
    Ok(Grey { width, height, data })
}
