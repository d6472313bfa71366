//! The camera model: COLMAP's `RADIAL` (one focal length, principal point, two radial coefficients), with
//! projection and its analytic Jacobians for bundle adjustment.

use heapscan_pointcloud::CameraIntrinsics;
use heapscan_pointcloud::colmap::ColmapCamera;
use nalgebra::{Matrix2x3, Point2, Point3, Vector2};

/// Number of intrinsic parameters: `f, cx, cy, k1, k2`.
pub const INTRINSIC_PARAMS: usize = 5;

/// A pinhole camera with two radial distortion coefficients, in heapscan's pixel convention (pixel centres at
/// integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Focal length (px).
    pub focal_px: f64,
    /// Principal point, column (px).
    pub cx: f64,
    /// Principal point, row (px).
    pub cy: f64,
    /// First radial coefficient.
    pub k1: f64,
    /// Second radial coefficient.
    pub k2: f64,
}

/// A projection with its derivatives.
#[derive(Debug, Clone, Copy)]
pub struct Projection {
    /// The pixel.
    pub pixel: Vector2<f64>,
    /// d pixel / d point in the camera frame.
    pub d_point: Matrix2x3<f64>,
    /// d pixel / d (f, cx, cy, k1, k2).
    pub d_intrinsics: nalgebra::SMatrix<f64, 2, INTRINSIC_PARAMS>,
}

impl Camera {
    /// An undistorted camera with the principal point at the image centre.
    pub fn centred(width: u32, height: u32, focal_px: f64) -> Self {
        Self {
            width,
            height,
            focal_px,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            k1: 0.0,
            k2: 0.0,
        }
    }

    /// The parameters as a vector `f, cx, cy, k1, k2`.
    pub fn params(&self) -> [f64; INTRINSIC_PARAMS] {
        [self.focal_px, self.cx, self.cy, self.k1, self.k2]
    }

    /// Sets the parameters from `f, cx, cy, k1, k2`.
    pub fn set_params(&mut self, p: &[f64; INTRINSIC_PARAMS]) {
        [self.focal_px, self.cx, self.cy, self.k1, self.k2] = *p;
    }

    fn distortion(&self, r2: f64) -> f64 {
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// The pixel of a point in the camera frame, `None` behind the camera.
    pub fn project(&self, point_in_cam: &Point3<f64>) -> Option<Point2<f64>> {
        if point_in_cam.z <= f64::EPSILON {
            return None;
        }
        let (x, y) = (point_in_cam.x / point_in_cam.z, point_in_cam.y / point_in_cam.z);
        let d = self.distortion(x * x + y * y);
        Some(Point2::new(self.focal_px * d * x + self.cx, self.focal_px * d * y + self.cy))
    }

    /// The pixel and its Jacobians with respect to the point and the intrinsics; `None` behind the camera.
    pub fn project_with_jacobians(&self, point_in_cam: &Point3<f64>) -> Option<Projection> {
        let z = point_in_cam.z;
        if z <= f64::EPSILON {
            return None;
        }
        let (x, y) = (point_in_cam.x / z, point_in_cam.y / z);
        let r2 = x * x + y * y;
        let d = self.distortion(r2);
        let g = self.k1 + 2.0 * self.k2 * r2;
        let f = self.focal_px;
        // d(u, v)/d(x, y) on the normalised plane.
        let duv_dxy = nalgebra::Matrix2::new(
            f * (d + 2.0 * x * x * g),
            f * 2.0 * x * y * g,
            f * 2.0 * x * y * g,
            f * (d + 2.0 * y * y * g),
        );
        let dxy_dp = Matrix2x3::new(1.0 / z, 0.0, -x / z, 0.0, 1.0 / z, -y / z);
        let d_intrinsics = nalgebra::SMatrix::<f64, 2, INTRINSIC_PARAMS>::from_row_slice(&[
            d * x,
            1.0,
            0.0,
            f * x * r2,
            f * x * r2 * r2,
            d * y,
            0.0,
            1.0,
            f * y * r2,
            f * y * r2 * r2,
        ]);
        Some(Projection {
            pixel: Vector2::new(f * d * x + self.cx, f * d * y + self.cy),
            d_point: duv_dxy * dxy_dp,
            d_intrinsics,
        })
    }

    /// The normalised image coordinates (z = 1) of a pixel, undoing the distortion by fixed-point iteration.
    pub fn unproject(&self, pixel: &Point2<f64>) -> Vector2<f64> {
        let xd = (pixel.x - self.cx) / self.focal_px;
        let yd = (pixel.y - self.cy) / self.focal_px;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let d = self.distortion(x * x + y * y);
            (x, y) = (xd / d, yd / d);
        }
        Vector2::new(x, y)
    }

    /// The 3×3 calibration matrix (distortion ignored).
    pub fn k_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.focal_px, 0.0, self.cx, 0.0, self.focal_px, self.cy, 0.0, 0.0, 1.0)
    }

    /// The camera as a COLMAP `RADIAL` camera (principal point shifted by half a pixel to COLMAP's convention).
    pub fn to_colmap(&self, id: u32) -> ColmapCamera {
        ColmapCamera {
            id,
            model: "RADIAL".into(),
            width: self.width,
            height: self.height,
            params: vec![self.focal_px, self.cx + 0.5, self.cy + 0.5, self.k1, self.k2],
        }
    }

    /// The camera as heapscan intrinsics (fx = fy = f, radial distortion).
    pub fn to_intrinsics(&self) -> CameraIntrinsics {
        let mut k = CameraIntrinsics::pinhole(
            self.width,
            self.height,
            self.focal_px,
            self.focal_px,
            self.cx,
            self.cy,
        );
        if self.k1 != 0.0 || self.k2 != 0.0 {
            k.distortion =
                Some(heapscan_pointcloud::Distortion { k1: self.k1, k2: self.k2, ..Default::default() });
        }
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera { width: 640, height: 480, focal_px: 500.0, cx: 321.0, cy: 238.5, k1: -0.08, k2: 0.015 }
    }

    #[test]
    fn centre_ray_hits_principal_point() {
        let c = camera();
        let p = c.project(&Point3::new(0.0, 0.0, 3.0)).unwrap();
        assert!((p.x - 321.0).abs() < 1e-12 && (p.y - 238.5).abs() < 1e-12);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn unproject_inverts_project() {
        let c = camera();
        let p = Point3::new(0.4, -0.3, 1.7);
        let px = c.project(&p).unwrap();
        let n = c.unproject(&px);
        assert!((n.x - p.x / p.z).abs() < 1e-10 && (n.y - p.y / p.z).abs() < 1e-10);
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let c = camera();
        let p = Point3::new(0.35, -0.2, 1.9);
        let j = c.project_with_jacobians(&p).unwrap();
        let h = 1e-6;
        for k in 0..3 {
            let (mut a, mut b) = (p, p);
            a[k] += h;
            b[k] -= h;
            let num = (c.project(&a).unwrap() - c.project(&b).unwrap()) / (2.0 * h);
            assert!((num - j.d_point.column(k)).norm() < 1e-5, "point column {k}");
        }
        for k in 0..INTRINSIC_PARAMS {
            let (mut a, mut b) = (c, c);
            let (mut pa, mut pb) = (c.params(), c.params());
            pa[k] += h;
            pb[k] -= h;
            a.set_params(&pa);
            b.set_params(&pb);
            let num = (a.project(&p).unwrap() - b.project(&p).unwrap()) / (2.0 * h);
            assert!((num - j.d_intrinsics.column(k)).norm() < 1e-4, "intrinsic column {k}");
        }
    }
}
