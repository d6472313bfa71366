//! Pinhole camera intrinsics with Brown–Conrady distortion (OpenCV's `plumb_bob`).
//!
//! Camera frame: x right, y down, z forward. Pixel (u, v) is column u, row v, with pixel centres at integer
//! coordinates: the centre of the top-left pixel is (0, 0).

use nalgebra::{Point2, Vector3};

use crate::error::{Error, Result};

/// Brown–Conrady lens distortion, in OpenCV's order (k1, k2, p1, p2, k3).
///
/// A point (x, y) on the normalised image plane (z = 1) is moved to
/// `x' = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)` and
/// `y' = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y`, with r² = x² + y².
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// First radial coefficient.
    pub k1: f64,
    /// Second radial coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Third radial coefficient.
    pub k3: f64,
}

/// Largest number of Newton steps [`Distortion::undistort`] takes.
const UNDISTORT_MAX_ITERATIONS: usize = 30;
/// Residual (normalised-plane units) at which [`Distortion::undistort`] stops.
const UNDISTORT_TOLERANCE: f64 = 1e-14;

impl Distortion {
    /// The coefficients as OpenCV lists them: `[k1, k2, p1, p2, k3]`.
    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// Coefficients from OpenCV's order; 4, 5 or more values (extra rational terms must be zero).
    ///
    /// # Errors
    /// [`Error::Inconsistent`] when fewer than 4 values are given or a value past the fifth is not zero.
    pub fn from_slice(d: &[f64]) -> Result<Self> {
        if d.len() < 4 {
            return Err(Error::inconsistent(
                "distortion",
                format!("{} coefficients; plumb_bob needs k1 k2 p1 p2 [k3]", d.len()),
            ));
        }
        if d.iter().skip(5).any(|&c| c != 0.0) {
            return Err(Error::inconsistent(
                "distortion",
                "coefficients past k3 (rational model) are not supported".to_string(),
            ));
        }
        Ok(Self { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d.get(4).copied().unwrap_or(0.0) })
    }

    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.to_array().iter().all(|&c| c == 0.0)
    }

    /// Applies the distortion to a point on the normalised image plane.
    pub fn distort(&self, p: Point2<f64>) -> Point2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Point2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts [`Distortion::distort`] by Newton's method, starting from the distorted point.
    pub fn undistort(&self, distorted: Point2<f64>) -> Point2<f64> {
        let mut p = distorted;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let d = self.distort(p);
            let (ex, ey) = (d.x - distorted.x, d.y - distorted.y);
            if ex * ex + ey * ey < UNDISTORT_TOLERANCE * UNDISTORT_TOLERANCE {
                break;
            }
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            // d(radial)/d(r2)
            let dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
            let j00 = radial + 2.0 * x * x * dr + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j01 = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j10 = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j11 = radial + 2.0 * y * y * dr + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-300 || !det.is_finite() {
                break;
            }
            p.x -= (j11 * ex - j01 * ey) / det;
            p.y -= (-j10 * ex + j00 * ey) / det;
        }
        p
    }
}

/// Intrinsics of a pinhole camera: focal lengths and principal point in pixels, image size, distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point column, in pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point row, in pixels (pixel centres at integers).
    pub cy: f64,
    /// Lens distortion; `None` for an ideal pinhole.
    pub distortion: Option<Distortion>,
}

impl CameraIntrinsics {
    /// An ideal pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, fx, fy, cx, cy, distortion: None }
    }

    /// Checks that the size is non-zero and the focal lengths and principal point are finite and sensible.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] saying which value is wrong.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(Error::inconsistent(
                "intrinsics",
                format!("image size {}x{}", self.width, self.height),
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::inconsistent(
                    "intrinsics",
                    format!("{name} = {v} is not a positive number"),
                ));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(Error::inconsistent("intrinsics", format!("{name} = {v} is not finite")));
            }
        }
        if let Some(d) = self.distortion
            && d.to_array().iter().any(|c| !c.is_finite())
        {
            return Err(Error::inconsistent("intrinsics", "distortion coefficient is not finite"));
        }
        Ok(())
    }

    /// Checks that an image of `width`×`height` was taken with these intrinsics.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming `what` when the sizes differ.
    pub fn check_image_size(&self, width: u32, height: u32, what: &str) -> Result<()> {
        if (width, height) != (self.width, self.height) {
            return Err(Error::inconsistent(
                what,
                format!(
                    "image is {width}x{height} but the intrinsics are for {}x{}",
                    self.width, self.height
                ),
            ));
        }
        Ok(())
    }

    /// Distortion that is present and not all zero.
    pub fn active_distortion(&self) -> Option<&Distortion> {
        self.distortion.as_ref().filter(|d| !d.is_zero())
    }

    /// Projects a point in the camera frame to a pixel; `None` behind or on the camera plane.
    pub fn project(&self, point_in_cam: &Vector3<f64>) -> Option<Point2<f64>> {
        if point_in_cam.z <= 0.0 {
            return None;
        }
        let mut n = Point2::new(point_in_cam.x / point_in_cam.z, point_in_cam.y / point_in_cam.z);
        if let Some(d) = self.active_distortion() {
            n = d.distort(n);
        }
        Some(Point2::new(self.fx * n.x + self.cx, self.fy * n.y + self.cy))
    }

    /// The point on the normalised image plane (z = 1) seen at pixel (u, v), distortion removed.
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Point2<f64> {
        let n = Point2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        match self.active_distortion() {
            Some(d) => d.undistort(n),
            None => n,
        }
    }

    /// The point at depth `depth_m` (along z) seen at pixel (u, v).
    pub fn unproject(&self, u: f64, v: f64, depth_m: f64) -> Vector3<f64> {
        let n = self.pixel_to_normalized(u, v);
        Vector3::new(n.x * depth_m, n.y * depth_m, depth_m)
    }

    /// The intrinsics of the same camera with images scaled by `factor` (pixel centres kept at integers).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            width: ((self.width as f64) * factor).round() as u32,
            height: ((self.height as f64) * factor).round() as u32,
            fx: self.fx * factor,
            fy: self.fy * factor,
            cx: (self.cx + 0.5) * factor - 0.5,
            cy: (self.cy + 0.5) * factor - 0.5,
            distortion: self.distortion,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted_camera() -> CameraIntrinsics {
        CameraIntrinsics {
            distortion: Some(Distortion { k1: -0.28, k2: 0.09, p1: 1.2e-3, p2: -8e-4, k3: -0.01 }),
            ..CameraIntrinsics::pinhole(640, 480, 600.0, 605.0, 319.5, 241.0)
        }
    }

    #[test]
    fn pinhole_projection_is_analytic() {
        let cam = CameraIntrinsics::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let p = cam.project(&Vector3::new(0.2, -0.1, 2.0)).expect("in front");
        assert_eq!((p.x, p.y), (370.0, 215.0));
        let back = cam.unproject(370.0, 215.0, 2.0);
        assert!((back - Vector3::new(0.2, -0.1, 2.0)).norm() < 1e-12);
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let cam = distorted_camera();
        for v in (0..480).step_by(40) {
            for u in (0..640).step_by(40) {
                let p = cam.unproject(u as f64, v as f64, 1.5);
                let q = cam.project(&p).expect("in front");
                assert!((q.x - u as f64).abs() < 1e-8 && (q.y - v as f64).abs() < 1e-8, "({u},{v}) -> {q}");
            }
        }
    }

    #[test]
    fn validate_rejects_nonsense() {
        let mut cam = distorted_camera();
        assert!(cam.validate().is_ok());
        cam.fx = 0.0;
        assert!(cam.validate().is_err());
        let cam = CameraIntrinsics { width: 0, ..distorted_camera() };
        assert!(cam.validate().is_err());
        assert!(distorted_camera().check_image_size(640, 480, "depth").is_ok());
        assert!(distorted_camera().check_image_size(320, 240, "depth").is_err());
    }

    #[test]
    fn scaling_keeps_rays() {
        let cam = CameraIntrinsics::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        let half = cam.scaled(0.5);
        assert_eq!((half.width, half.height), (320, 240));
        assert!((half.cx - 159.5).abs() < 1e-12);
    }
}
