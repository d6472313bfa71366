//! Back-projection of pixels with known depth, with a per-pixel ray table when the lens distorts.

use nalgebra::Point3;
use rayon::prelude::*;

use crate::camera::CameraIntrinsics;
use crate::cloud::PointCloud;
use crate::color::ColorImage;
use crate::depth::DepthImage;
use crate::error::Result;

/// Turns (pixel, depth) into camera-frame points. For a distorting lens the undistorted ray of every pixel is
/// computed once (Newton's method per pixel) and looked up afterwards, so a stream of frames pays it once.
#[derive(Debug, Clone)]
pub struct Backprojector {
    intrinsics: CameraIntrinsics,
    /// Normalised-plane (x, y) per pixel, row-major; empty for an ideal pinhole.
    rays: Vec<[f32; 2]>,
}

impl Backprojector {
    /// Prepares back-projection for `intrinsics`.
    ///
    /// # Errors
    /// [`crate::Error::Inconsistent`] for invalid intrinsics.
    pub fn new(intrinsics: &CameraIntrinsics) -> Result<Self> {
        intrinsics.validate()?;
        let distorts = intrinsics.distortion.is_some_and(|d| !d.is_zero());
        let rays = if distorts {
            let mut rays = Vec::with_capacity(intrinsics.width as usize * intrinsics.height as usize);
            for v in 0..intrinsics.height {
                for u in 0..intrinsics.width {
                    let n = intrinsics.pixel_to_normalized(u as f64, v as f64);
                    rays.push([n.x as f32, n.y as f32]);
                }
            }
            rays
        } else {
            Vec::new()
        };
        Ok(Self { intrinsics: *intrinsics, rays })
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    /// The point at depth `depth_m` seen at pixel (u, v), which must lie in the image.
    #[inline]
    pub fn point(&self, u: u32, v: u32, depth_m: f32) -> Point3<f32> {
        if self.rays.is_empty() {
            let k = &self.intrinsics;
            let x = ((u as f64 - k.cx) / k.fx) as f32;
            let y = ((v as f64 - k.cy) / k.fy) as f32;
            Point3::new(x * depth_m, y * depth_m, depth_m)
        } else {
            let [x, y] = self.rays[(v * self.intrinsics.width + u) as usize];
            Point3::new(x * depth_m, y * depth_m, depth_m)
        }
    }

    /// The whole frame as a cloud: every valid pixel's point (coloured when `color` is given), organized
    /// (one point per pixel, NaN where invalid) or dense (valid pixels only, row-major order).
    ///
    /// # Errors
    /// [`crate::Error::Inconsistent`] when the depth or colour image differs in size from the intrinsics.
    pub fn frame_cloud(
        &self,
        depth: &DepthImage,
        color: Option<&ColorImage>,
        organized: bool,
    ) -> Result<PointCloud> {
        let mut cloud = PointCloud::default();
        self.frame_cloud_into(depth, color, organized, &mut cloud)?;
        Ok(cloud)
    }

    /// As [`Backprojector::frame_cloud`], reusing `out`'s buffers: a stream of frames allocates (and faults in
    /// the pages of) its output once.
    ///
    /// # Errors
    /// As [`Backprojector::frame_cloud`].
    pub fn frame_cloud_into(
        &self,
        depth: &DepthImage,
        color: Option<&ColorImage>,
        organized: bool,
        out: &mut PointCloud,
    ) -> Result<()> {
        let k = &self.intrinsics;
        k.check_image_size(depth.width(), depth.height(), "depth")?;
        if let Some(c) = color {
            k.check_image_size(c.width(), c.height(), "colour")?;
        }
        let (w, h) = (k.width as usize, k.height as usize);
        // Per-column and per-row ray components: a pinhole back-projection is two multiplications per pixel.
        let (col, row): (Vec<f32>, Vec<f32>) = if self.rays.is_empty() {
            (
                (0..w).map(|u| ((u as f64 - k.cx) / k.fx) as f32).collect(),
                (0..h).map(|v| ((v as f64 - k.cy) / k.fy) as f32).collect(),
            )
        } else {
            (Vec::new(), Vec::new())
        };
        let depth_m = depth.as_slice();
        let colour = |i: usize| color.map_or([0; 3], |c| c.as_slice()[i]);
        if organized {
            let nan = Point3::new(f32::NAN, f32::NAN, f32::NAN);
            let mut positions = std::mem::take(&mut out.positions);
            positions.clear();
            positions.resize(w * h, nan);
            positions.par_chunks_mut(w).enumerate().for_each(|(v, row_out)| {
                for (u, p) in row_out.iter_mut().enumerate() {
                    let d = depth_m[v * w + u];
                    if d.is_finite() {
                        let [x, y] =
                            if self.rays.is_empty() { [col[u], row[v]] } else { self.rays[v * w + u] };
                        *p = Point3::new(x * d, y * d, d);
                    }
                }
            });
            let colors = color.map(|_| {
                (0..w * h).map(|i| if depth_m[i].is_finite() { colour(i) } else { [0; 3] }).collect()
            });
            *out = PointCloud {
                positions,
                colors,
                organized: Some((k.width, k.height)),
                ..PointCloud::default()
            };
            return Ok(());
        }
        // Dense: count valid pixels per band of rows, then fill each band's slice of the output in parallel.
        const BAND: usize = 16;
        let bands: Vec<usize> =
            depth_m.par_chunks(w * BAND).map(|b| b.iter().filter(|d| d.is_finite()).count()).collect();
        let total: usize = bands.iter().sum();
        let mut positions = std::mem::take(&mut out.positions);
        positions.clear();
        positions.resize(total, Point3::origin());
        let mut colors = color.map(|_| vec![[0u8; 3]; total]);
        let mut pos_slices = Vec::with_capacity(bands.len());
        let mut rest = positions.as_mut_slice();
        for &n in &bands {
            let (a, b) = rest.split_at_mut(n);
            pos_slices.push(a);
            rest = b;
        }
        pos_slices.into_par_iter().enumerate().for_each(|(band, band_out)| {
            let mut o = 0;
            for v in band * BAND..((band + 1) * BAND).min(h) {
                let depth_row = &depth_m[v * w..(v + 1) * w];
                for (u, &d) in depth_row.iter().enumerate() {
                    if d.is_finite() {
                        let [x, y] =
                            if self.rays.is_empty() { [col[u], row[v]] } else { self.rays[v * w + u] };
                        band_out[o] = Point3::new(x * d, y * d, d);
                        o += 1;
                    }
                }
            }
        });
        if let Some(cs) = &mut colors {
            let mut o = 0;
            for (i, d) in depth_m.iter().enumerate() {
                if d.is_finite() {
                    cs[o] = colour(i);
                    o += 1;
                }
            }
        }
        *out = PointCloud { positions, colors, ..PointCloud::default() };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Distortion;

    #[test]
    fn table_lookup_matches_the_distortion_model() -> Result<()> {
        let k = CameraIntrinsics {
            distortion: Some(Distortion { k1: -0.3, k2: 0.1, p1: 1e-3, p2: -5e-4, k3: 0.0 }),
            ..CameraIntrinsics::pinhole(64, 48, 50.0, 51.0, 31.7, 24.2)
        };
        let b = Backprojector::new(&k)?;
        for (u, v) in [(0, 0), (63, 47), (10, 30), (31, 24)] {
            let p = b.point(u, v, 1.25);
            // Projecting the point with the distorting model lands back on the pixel.
            let px = k.project(&p.coords.cast::<f64>()).expect("in front");
            assert!((px.x - u as f64).abs() < 1e-4 && (px.y - v as f64).abs() < 1e-4, "({u},{v}) -> {px}");
        }
        let pinhole = Backprojector::new(&CameraIntrinsics::pinhole(64, 48, 50.0, 51.0, 31.7, 24.2))?;
        let p = pinhole.point(40, 10, 2.0);
        assert!(
            (p.x - 2.0 * (40.0 - 31.7) / 50.0).abs() < 1e-6
                && (p.y - 2.0 * (10.0 - 24.2) / 51.0).abs() < 1e-6
        );
        let depth = DepthImage::from_metres(
            64,
            48,
            (0..64 * 48).map(|i| if i % 5 == 0 { 0.0 } else { 1.0 }).collect(),
        )?;
        let organized = pinhole.frame_cloud(&depth, None, true)?;
        assert_eq!(organized.len(), 64 * 48);
        assert!(!organized.is_dense());
        let dense = pinhole.frame_cloud(&depth, None, false)?;
        assert_eq!(dense.len(), depth.valid_count());
        assert_eq!(dense.positions, organized.dense().positions);
        let wrong = DepthImage::from_metres(32, 24, vec![1.0; 32 * 24])?;
        assert!(pinhole.frame_cloud(&wrong, None, false).is_err());
        Ok(())
    }
}
