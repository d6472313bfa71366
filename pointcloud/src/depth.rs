//! Depth images: depth along the camera's z axis in metres, row-major.
//!
//! On disk a depth image is a 16-bit single-channel PNG of integer units; `metres = value / depth_scale`
//! (1000 by default: millimetres, as RealSense, Redwood and Open3D store them; TUM RGB-D uses 5000).
//! A pixel is *invalid* — never a point — when it is 0, NaN, negative, or beyond the truncation distance.

use std::path::Path;

use crate::camera::CameraIntrinsics;
use crate::error::{Error, Result};
use crate::io::png::{read_grey16, write_grey16};

/// Default depth scale: PNG units per metre (millimetres).
pub const DEFAULT_DEPTH_SCALE: f32 = 1000.0;

/// How the 16-bit samples of a depth file encode depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DepthEncoding {
    /// `metres = value / depth_scale` (RealSense, Redwood, Open3D, TUM with scale 5000).
    #[default]
    Linear,
    /// SUN RGB-D: the millimetres are stored rotated right by 3 bits, `mm = (v >> 3) | (v << 13)`.
    SunRgbd,
    /// NYU Depth v2 raw Kinect values (16-bit PGM): `metres = 351.3 / (1092.5 − v)`, invalid when ≤ 0. The NYU
    /// toolbox's PGMs hold the samples little-endian, against the format's big-endian rule; they are swapped back
    /// here (as Open3D's NYU reader does), so `v` is the file's sample with its bytes swapped.
    NyuKinectRaw,
}

/// How to turn a 16-bit depth image (PNG, or PGM for NYU) into metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthPngOptions {
    /// PNG units per metre (1000 = millimetres); used by [`DepthEncoding::Linear`].
    pub depth_scale: f32,
    /// Depths beyond this distance in metres are invalid; `None` keeps every non-zero depth.
    pub truncation_m: Option<f32>,
    /// How samples encode depth.
    pub encoding: DepthEncoding,
}

impl Default for DepthPngOptions {
    fn default() -> Self {
        Self { depth_scale: DEFAULT_DEPTH_SCALE, truncation_m: None, encoding: DepthEncoding::Linear }
    }
}

impl DepthEncoding {
    /// Metres of one sample (NaN where invalid).
    pub fn decode(self, v: u16, depth_scale: f32) -> f32 {
        match self {
            DepthEncoding::Linear if v == 0 => f32::NAN,
            DepthEncoding::Linear => v as f32 / depth_scale,
            DepthEncoding::SunRgbd => {
                let mm = v.rotate_right(3);
                if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }
            }
            DepthEncoding::NyuKinectRaw => {
                let d = 351.3 / (1092.5 - v.swap_bytes() as f32);
                if d > 0.0 { d } else { f32::NAN }
            }
        }
    }
}

impl DepthPngOptions {
    /// Rejects a non-positive depth scale or truncation distance.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming the bad option.
    pub fn validate(&self) -> Result<()> {
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            return Err(Error::inconsistent(
                "depth_scale",
                format!("{} is not a positive number", self.depth_scale),
            ));
        }
        if let Some(t) = self.truncation_m
            && !(t.is_finite() && t > 0.0)
        {
            return Err(Error::inconsistent("truncation_m", format!("{t} is not a positive distance")));
        }
        Ok(())
    }
}

/// A depth image in metres; invalid pixels are stored as NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    depth_m: Vec<f32>,
}

impl DepthImage {
    /// A depth image from row-major metres; 0, negative and non-finite values become invalid (NaN).
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when `depth_m` does not hold `width·height` values.
    pub fn from_metres(width: u32, height: u32, mut depth_m: Vec<f32>) -> Result<Self> {
        if depth_m.len() != width as usize * height as usize {
            return Err(Error::inconsistent(
                "depth image",
                format!("{} values for {width}x{height}", depth_m.len()),
            ));
        }
        for d in &mut depth_m {
            if !(d.is_finite() && *d > 0.0) {
                *d = f32::NAN;
            }
        }
        Ok(Self { width, height, depth_m })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// All depths, row-major, NaN where invalid.
    pub fn as_slice(&self) -> &[f32] {
        &self.depth_m
    }

    /// The depth at column `u`, row `v` in metres, or `None` where invalid or outside the image.
    pub fn get(&self, u: u32, v: u32) -> Option<f32> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let d = self.depth_m[(v * self.width + u) as usize];
        d.is_finite().then_some(d)
    }

    /// Number of valid pixels.
    pub fn valid_count(&self) -> usize {
        self.depth_m.iter().filter(|d| d.is_finite()).count()
    }

    /// Marks every depth beyond `max_m` as invalid.
    pub fn truncate(&mut self, max_m: f32) {
        for d in &mut self.depth_m {
            if *d > max_m {
                *d = f32::NAN;
            }
        }
    }

    /// Reads a 16-bit depth PNG (or 16-bit PGM, as NYU Depth v2 stores raw frames).
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file when it is not a 16-bit single-channel PNG/PGM (an 8-bit or colour
    /// image is refused, not rescaled), or is truncated; [`Error::Inconsistent`] for bad options.
    pub fn read_png(path: &Path, options: &DepthPngOptions) -> Result<Self> {
        options.validate()?;
        let g = read_grey16(path, "depth")?;
        let mut depth_m: Vec<f32> =
            g.data.iter().map(|&v| options.encoding.decode(v, options.depth_scale)).collect();
        if let Some(t) = options.truncation_m {
            depth_m.iter_mut().filter(|d| **d > t).for_each(|d| *d = f32::NAN);
        }
        Ok(Self { width: g.width, height: g.height, depth_m })
    }

    /// Reads a depth PNG and checks that its size matches `intrinsics`.
    ///
    /// # Errors
    /// As [`DepthImage::read_png`], plus [`Error::Malformed`] when the sizes differ.
    pub fn read_png_for(
        path: &Path,
        options: &DepthPngOptions,
        intrinsics: &CameraIntrinsics,
    ) -> Result<Self> {
        let depth = Self::read_png(path, options)?;
        intrinsics
            .check_image_size(depth.width, depth.height, "depth")
            .map_err(|e| Error::malformed(path, e.to_string()))?;
        Ok(depth)
    }

    /// The 16-bit samples this image is stored as: `round(metres · depth_scale)`, 0 where invalid.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when a depth does not fit in 16 bits at this scale.
    pub fn to_u16(&self, depth_scale: f32) -> Result<Vec<u16>> {
        self.depth_m
            .iter()
            .map(|&d| {
                if !d.is_finite() {
                    return Ok(0);
                }
                let v = (d * depth_scale).round();
                if v > u16::MAX as f32 {
                    Err(Error::inconsistent(
                        "depth image",
                        format!("depth {d} m does not fit 16 bits at scale {depth_scale}"),
                    ))
                } else {
                    Ok(v as u16)
                }
            })
            .collect()
    }

    /// Writes a 16-bit depth PNG atomically.
    ///
    /// # Errors
    /// As [`DepthImage::to_u16`], and [`Error::Io`] when the file cannot be written.
    pub fn write_png(&self, path: &Path, depth_scale: f32) -> Result<()> {
        let data = self.to_u16(depth_scale)?;
        write_grey16(path, self.width, self.height, &data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::png::write_grey8;

    #[test]
    fn png_round_trip_in_millimetres() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("d.png");
        let img = DepthImage::from_metres(3, 2, vec![0.5, 0.0, 1.2345, f32::NAN, 65.535, 2.0])?;
        img.write_png(&p, DEFAULT_DEPTH_SCALE)?;
        let back = DepthImage::read_png(&p, &DepthPngOptions::default())?;
        assert_eq!(back.get(0, 0), Some(0.5));
        assert_eq!(back.get(1, 0), None);
        assert!((back.get(2, 0).expect("valid") - 1.235).abs() < 1e-6, "rounded to the millimetre");
        assert_eq!(back.get(0, 1), None);
        assert_eq!(back.valid_count(), 4);
        let truncated =
            DepthImage::read_png(&p, &DepthPngOptions { truncation_m: Some(1.5), ..Default::default() })?;
        assert_eq!(truncated.valid_count(), 2);
        let tum = DepthImage::read_png(&p, &DepthPngOptions { depth_scale: 5000.0, ..Default::default() })?;
        assert_eq!(tum.get(0, 0), Some(0.1));
        Ok(())
    }

    #[test]
    fn sun_and_nyu_encodings() {
        // 1234 mm rotated left by 3 bits, as SUN RGB-D stores it.
        assert_eq!(DepthEncoding::SunRgbd.decode(1234u16.rotate_left(3), 1000.0), 1.234);
        assert!(DepthEncoding::SunRgbd.decode(0, 1000.0).is_nan());
        assert!(
            (DepthEncoding::NyuKinectRaw.decode(800u16.swap_bytes(), 1000.0) - 351.3 / 292.5).abs() < 1e-6
        );
        assert!(
            (DepthEncoding::NyuKinectRaw.decode(1000u16.swap_bytes(), 1000.0) - 351.3 / 92.5).abs() < 1e-6
        );
        assert!(
            DepthEncoding::NyuKinectRaw.decode(2047u16.swap_bytes(), 1000.0).is_nan(),
            "Kinect no-data value"
        );
        assert!(DepthEncoding::NyuKinectRaw.decode(1100u16.swap_bytes(), 1000.0).is_nan());
    }

    #[test]
    fn refuses_depth_that_does_not_fit() -> Result<()> {
        let img = DepthImage::from_metres(1, 1, vec![70.0])?;
        assert!(img.to_u16(DEFAULT_DEPTH_SCALE).is_err());
        Ok(())
    }

    #[test]
    fn rejects_wrong_type_truncated_and_mismatched_files() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let eight = dir.path().join("eight.png");
        write_grey8(&eight, 4, 4, &[7; 16])?;
        let err = DepthImage::read_png(&eight, &DepthPngOptions::default()).expect_err("8-bit").to_string();
        assert!(err.contains("eight.png") && err.contains("16-bit"), "{err}");

        let good = dir.path().join("good.png");
        DepthImage::from_metres(64, 48, vec![1.0; 64 * 48])?.write_png(&good, 1000.0)?;
        let bytes = std::fs::read(&good).expect("read");
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
        let err = DepthImage::read_png(&cut, &DepthPngOptions::default()).expect_err("truncated").to_string();
        assert!(err.contains("cut.png"), "{err}");

        let text = dir.path().join("text.png");
        std::fs::write(&text, b"not a png").expect("write");
        let err = DepthImage::read_png(&text, &DepthPngOptions::default()).expect_err("text").to_string();
        assert!(err.contains("signature"), "{err}");

        let cam = CameraIntrinsics::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let err =
            DepthImage::read_png_for(&good, &DepthPngOptions::default(), &cam).expect_err("size").to_string();
        assert!(err.contains("good.png") && err.contains("64x48"), "{err}");

        let bad = DepthPngOptions { depth_scale: 0.0, ..Default::default() };
        assert!(DepthImage::read_png(&good, &bad).is_err());
        Ok(())
    }
}
