//! The images dense stereo works on: each registered photo downscaled (area filter) and undistorted into a
//! pinhole image with square pixels, grey levels in [0, 1] and colours, with its pose.

use std::path::Path;

use heapscan_pointcloud::colmap::{ColmapCamera, ColmapModel};
use image::imageops::FilterType;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector3};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::photo::Photo;
use crate::reconstruction::Reconstruction;

/// A calibrated image in pinhole form.
#[derive(Debug, Clone)]
pub struct DenseView {
    /// The photo's name in the model.
    pub name: String,
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Focal length (px).
    pub focal_px: f64,
    /// Principal point (px, pixel centres at integers).
    pub principal: Point2<f64>,
    /// Pose.
    pub cam_from_world: Isometry3<f64>,
    /// Grey levels in [0, 1], row-major.
    pub gray: Vec<f32>,
    /// Packed RGB, row-major.
    pub rgb: Vec<u8>,
}

/// A sparse point and the views that see it (indices into the view list).
#[derive(Debug, Clone)]
pub struct SparsePoint {
    /// Position in the world frame.
    pub point_in_world: Point3<f64>,
    /// Views observing it.
    pub views: Vec<usize>,
}

/// What dense stereo starts from: views and the sparse points that bound depths and choose source views.
#[derive(Debug, Clone)]
pub struct DenseInput {
    /// Views, in capture order.
    pub views: Vec<DenseView>,
    /// Sparse points.
    pub sparse: Vec<SparsePoint>,
}

impl DenseView {
    /// The 3×3 calibration matrix.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.focal_px,
            0.0,
            self.principal.x,
            0.0,
            self.focal_px,
            self.principal.y,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The camera centre in the world frame.
    pub fn centre(&self) -> Point3<f64> {
        self.cam_from_world.inverse() * Point3::origin()
    }

    /// The pixel of a point in the camera frame, `None` behind the camera.
    pub fn project(&self, point_in_cam: &Point3<f64>) -> Option<Point2<f64>> {
        (point_in_cam.z > 1e-12).then(|| {
            Point2::new(
                self.focal_px * point_in_cam.x / point_in_cam.z + self.principal.x,
                self.focal_px * point_in_cam.y / point_in_cam.z + self.principal.y,
            )
        })
    }

    /// The ray through a pixel with unit depth (z = 1) in the camera frame.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.principal.x) / self.focal_px, (v - self.principal.y) / self.focal_px, 1.0)
    }

    /// The view at half the size: each pixel the mean of a 2×2 block (an odd last row or column is dropped);
    /// pixel centres map as `(x + 0.5)/2 − 0.5`.
    pub fn halved(&self) -> Self {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut gray = Vec::with_capacity(w * h);
        let mut rgb = Vec::with_capacity(3 * w * h);
        for y in 0..h {
            let (r0, r1) = (2 * y * self.width, (2 * y + 1) * self.width);
            for x in 0..w {
                let at = [r0 + 2 * x, r0 + 2 * x + 1, r1 + 2 * x, r1 + 2 * x + 1];
                gray.push(at.iter().map(|&i| self.gray[i]).sum::<f32>() * 0.25);
                for c in 0..3 {
                    let sum: u32 = at.iter().map(|&i| u32::from(self.rgb[3 * i + c])).sum();
                    rgb.push(((sum + 2) / 4) as u8);
                }
            }
        }
        Self {
            name: self.name.clone(),
            width: w,
            height: h,
            focal_px: self.focal_px / 2.0,
            principal: Point2::new(
                (self.principal.x + 0.5) / 2.0 - 0.5,
                (self.principal.y + 0.5) / 2.0 - 0.5,
            ),
            cam_from_world: self.cam_from_world,
            gray,
            rgb,
        }
    }

    /// Downscales `rgb` (`width`×`height`, packed) so that its longer side is at most `max_size` (never
    /// upscales) and undistorts it through `camera`.
    ///
    /// # Errors
    /// [`Error::Image`] when the pixels do not match the camera's size.
    pub fn from_rgb(
        name: &str,
        camera: &Camera,
        cam_from_world: Isometry3<f64>,
        rgb: &[u8],
        max_size: u32,
    ) -> Result<Self> {
        let (w, h) = (camera.width, camera.height);
        if rgb.len() != 3 * w as usize * h as usize {
            return Err(Error::Image {
                path: name.into(),
                reason: format!("{} bytes of RGB for a {w}x{h} camera", rgb.len()),
            });
        }
        let scale = (max_size as f64 / w.max(h) as f64).min(1.0);
        let (dw, dh) =
            (((w as f64 * scale).round() as u32).max(8), ((h as f64 * scale).round() as u32).max(8));
        let (sx, sy) = (dw as f64 / w as f64, dh as f64 / h as f64);
        let img = image::RgbImage::from_raw(w, h, rgb.to_vec())
            .ok_or_else(|| Error::Image { path: name.into(), reason: "bad RGB buffer".into() })?;
        let small = if dw == w && dh == h {
            img
        } else {
            image::imageops::resize(&img, dw, dh, FilterType::Triangle)
        };
        // The downscaled camera: the same distortion of normalised coordinates; pixel centres map as
        // (x + 0.5)·s − 0.5.
        let distorted = Camera {
            width: dw,
            height: dh,
            focal_px: camera.focal_px * sx,
            cx: (camera.cx + 0.5) * sx - 0.5,
            cy: (camera.cy + 0.5) * sy - 0.5,
            k1: camera.k1,
            k2: camera.k2,
        };
        let focal_px = camera.focal_px * (sx + sy) / 2.0;
        let principal = Point2::new(distorted.cx, distorted.cy);
        let (dw, dh) = (dw as usize, dh as usize);
        let src = small.as_raw();
        let mut out_rgb = vec![0u8; 3 * dw * dh];
        out_rgb.par_chunks_mut(3 * dw).enumerate().for_each(|(v, row)| {
            for u in 0..dw {
                let x = (u as f64 - principal.x) / focal_px;
                let y = (v as f64 - principal.y) / focal_px;
                let Some(p) = distorted.project(&Point3::new(x, y, 1.0)) else { continue };
                let c = bilinear_rgb(src, dw, dh, p.x, p.y);
                row[3 * u..3 * u + 3].copy_from_slice(&c);
            }
        });
        let gray = out_rgb
            .chunks_exact(3)
            .map(|c| (0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32) / 255.0)
            .collect();
        Ok(Self {
            name: name.to_string(),
            width: dw,
            height: dh,
            focal_px,
            principal,
            cam_from_world,
            gray,
            rgb: out_rgb,
        })
    }
}

fn bilinear_rgb(src: &[u8], w: usize, h: usize, x: f64, y: f64) -> [u8; 3] {
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let at = |xx: usize, yy: usize| src[3 * (yy * w + xx) + c] as f64;
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        *o = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
    }
    out
}

impl DenseInput {
    /// The registered images of a reconstruction with their photos (matched by name), downscaled to
    /// `max_size`, and the model's points.
    ///
    /// # Errors
    /// [`Error::Reconstruction`] when fewer than two registered images have a photo.
    pub fn from_reconstruction(rec: &Reconstruction, photos: &[Photo], max_size: u32) -> Result<Self> {
        let chosen: Vec<(usize, &Photo)> = rec
            .images
            .iter()
            .enumerate()
            .filter(|(_, im)| im.is_registered())
            .filter_map(|(i, im)| photos.iter().find(|p| p.name == im.name).map(|p| (i, p)))
            .collect();
        let views = chosen
            .par_iter()
            .map(|&(i, photo)| {
                let im = &rec.images[i];
                let pose = im.cam_from_world.unwrap_or_else(Isometry3::identity);
                DenseView::from_rgb(&im.name, &rec.cameras[im.camera], pose, &photo.rgb, max_size)
            })
            .collect::<Result<Vec<_>>>()?;
        let view_of = |image: usize| chosen.iter().position(|&(i, _)| i == image);
        let sparse = rec
            .points
            .values()
            .map(|p| SparsePoint {
                point_in_world: p.point_in_world,
                views: p.track.iter().filter_map(|o| view_of(o.image)).collect(),
            })
            .collect();
        Self::checked(Self { views, sparse })
    }

    /// The images of a COLMAP model read from `images_dir` (by their names in the model), downscaled to
    /// `max_size`. Cameras of the models `SIMPLE_PINHOLE`, `PINHOLE` (square pixels), `SIMPLE_RADIAL` and
    /// `RADIAL`.
    ///
    /// # Errors
    /// [`Error::Io`]/[`Error::Image`] for a missing or unreadable photo or one of another size than its camera,
    /// [`Error::Reconstruction`] for an unsupported camera model or fewer than two images.
    pub fn from_colmap(model: &ColmapModel, images_dir: &Path, max_size: u32) -> Result<Self> {
        let images: Vec<_> = model.images.values().collect();
        let views = images
            .par_iter()
            .map(|im| {
                let cam = model.cameras.get(&im.camera_id).ok_or_else(|| {
                    Error::reconstruction(
                        format!("image {} names camera {}, which the model lacks", im.name, im.camera_id),
                        "check cameras.txt",
                    )
                })?;
                let camera = camera_from_colmap(cam)?;
                let path = images_dir.join(&im.name);
                let photo = Photo::read(&path)?;
                if (photo.width, photo.height) != (camera.width, camera.height) {
                    return Err(Error::Image {
                        path,
                        reason: format!(
                            "{}x{} but camera {} is {}x{}",
                            photo.width, photo.height, cam.id, camera.width, camera.height
                        ),
                    });
                }
                DenseView::from_rgb(&im.name, &camera, im.cam_from_world, &photo.rgb, max_size)
            })
            .collect::<Result<Vec<_>>>()?;
        let sparse = model
            .points
            .values()
            .map(|p| SparsePoint {
                point_in_world: p.point_in_world,
                views: p
                    .track
                    .iter()
                    .filter_map(|(id, _)| images.iter().position(|im| im.id == *id))
                    .collect(),
            })
            .collect();
        Self::checked(Self { views, sparse })
    }

    fn checked(self) -> Result<Self> {
        if self.views.len() < 2 {
            return Err(Error::reconstruction(
                format!("{} posed image(s) with photos", self.views.len()),
                "dense stereo needs at least two registered photos",
            ));
        }
        Ok(self)
    }
}

/// A [`Camera`] from a COLMAP camera (COLMAP's pixel origin is the corner: centres move by half a pixel).
///
/// # Errors
/// [`Error::Reconstruction`] for models other than `SIMPLE_PINHOLE`, `PINHOLE` with fx = fy, `SIMPLE_RADIAL`
/// and `RADIAL`, or too few parameters.
pub fn camera_from_colmap(cam: &ColmapCamera) -> Result<Camera> {
    let p = &cam.params;
    let need = match cam.model.as_str() {
        "SIMPLE_PINHOLE" => 3,
        "PINHOLE" | "SIMPLE_RADIAL" => 4,
        "RADIAL" => 5,
        other => {
            return Err(Error::reconstruction(
                format!("camera {} has the model {other}", cam.id),
                "dense stereo reads SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL and RADIAL cameras",
            ));
        }
    };
    if p.len() < need {
        return Err(Error::reconstruction(
            format!("camera {} ({}) has {} parameters, not {need}", cam.id, cam.model, p.len()),
            "check cameras.txt",
        ));
    }
    let (f, cx, cy, k1, k2) = match cam.model.as_str() {
        "SIMPLE_PINHOLE" => (p[0], p[1], p[2], 0.0, 0.0),
        "PINHOLE" => {
            if (p[0] - p[1]).abs() > 1e-6 * p[0].abs() {
                return Err(Error::reconstruction(
                    format!("camera {} has fx {} and fy {}", cam.id, p[0], p[1]),
                    "dense stereo assumes square pixels",
                ));
            }
            (p[0], p[2], p[3], 0.0, 0.0)
        }
        "SIMPLE_RADIAL" => (p[0], p[1], p[2], p[3], 0.0),
        _ => (p[0], p[1], p[2], p[3], p[4]),
    };
    Ok(Camera { width: cam.width, height: cam.height, focal_px: f, cx: cx - 0.5, cy: cy - 0.5, k1, k2 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(model: &str, params: Vec<f64>) -> ColmapCamera {
        ColmapCamera { id: 3, model: model.into(), width: 64, height: 48, params }
    }

    #[test]
    fn colmap_cameras_convert_with_the_half_pixel_shift_or_are_refused() {
        let c = camera_from_colmap(&cam("SIMPLE_RADIAL", vec![50.0, 32.0, 24.0, 0.1])).unwrap();
        assert_eq!((c.focal_px, c.cx, c.cy, c.k1, c.k2), (50.0, 31.5, 23.5, 0.1, 0.0));
        let c = camera_from_colmap(&cam("RADIAL", vec![50.0, 32.0, 24.0, 0.1, -0.02])).unwrap();
        assert_eq!((c.k1, c.k2), (0.1, -0.02));
        let c = camera_from_colmap(&cam("PINHOLE", vec![50.0, 50.0, 32.0, 24.0])).unwrap();
        assert_eq!((c.focal_px, c.k1), (50.0, 0.0));
        let e = camera_from_colmap(&cam("PINHOLE", vec![50.0, 55.0, 32.0, 24.0])).unwrap_err().to_string();
        assert!(e.contains("camera 3") && e.contains("square pixels"), "{e}");
        let e = camera_from_colmap(&cam("OPENCV", vec![0.0; 8])).unwrap_err().to_string();
        assert!(e.contains("OPENCV"), "{e}");
        let e = camera_from_colmap(&cam("RADIAL", vec![50.0, 32.0])).unwrap_err().to_string();
        assert!(e.contains("2 parameters, not 5"), "{e}");
    }

    #[test]
    fn downscaling_keeps_the_projection() {
        // A point's pixel in the 64×48 camera, halved by the downscaled view (centres move as (x + 0.5)/2 − 0.5).
        let camera = Camera { k1: 0.0, k2: 0.0, ..Camera::centred(64, 48, 50.0) };
        let rgb = vec![128u8; 64 * 48 * 3];
        let v = DenseView::from_rgb("a", &camera, Isometry3::identity(), &rgb, 32).unwrap();
        assert_eq!((v.width, v.height), (32, 24));
        let p = Point3::new(0.3, -0.2, 2.0);
        let full = camera.project(&p).unwrap();
        let half = v.project(&p).unwrap();
        assert!(
            ((full.x + 0.5) / 2.0 - 0.5 - half.x).abs() < 1e-9
                && ((full.y + 0.5) / 2.0 - 0.5 - half.y).abs() < 1e-9
        );
        assert!(v.gray.iter().all(|g| (g - 128.0 / 255.0).abs() < 1e-3));
        let e = DenseView::from_rgb("b.jpg", &camera, Isometry3::identity(), &rgb[..10], 32)
            .unwrap_err()
            .to_string();
        assert!(e.contains("b.jpg"), "{e}");
    }

    #[test]
    fn halving_keeps_the_projection_and_averages_blocks() {
        // A 6×4 view whose grey level is x + 10·y: the halved pixel (1, 1) averages (2..4, 2..4).
        let (w, h) = (6, 4);
        let gray: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 + 10.0 * (i / w) as f32).collect();
        let v = DenseView {
            name: "a".into(),
            width: w,
            height: h,
            focal_px: 40.0,
            principal: Point2::new(2.7, 1.6),
            cam_from_world: Isometry3::identity(),
            gray,
            rgb: (0..3 * w * h).map(|i| (i % 251) as u8).collect(),
        };
        let half = v.halved();
        assert_eq!((half.width, half.height, half.gray.len(), half.rgb.len()), (3, 2, 6, 18));
        assert!((half.gray[4] - (2.5 + 25.0)).abs() < 1e-5, "{}", half.gray[4]);
        let p = Point3::new(0.03, -0.02, 2.0);
        let (full_px, half_px) = (v.project(&p).unwrap(), half.project(&p).unwrap());
        assert!(((full_px.x + 0.5) / 2.0 - 0.5 - half_px.x).abs() < 1e-12);
        assert!(((full_px.y + 0.5) / 2.0 - 0.5 - half_px.y).abs() < 1e-12);
    }
}
