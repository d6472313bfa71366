//! Affine simulation (ASIFT, Morel and Yu 2009): the image is rotated, blurred along x and compressed along x
//! by a tilt t, so that SIFT run on the result finds the surface that another photo sees foreshortened by t.
//! Keypoints found in a simulated view are mapped back to the photo's pixels.
//!
//! Photos taken walking around a heap with the phone upright differ mostly by a turn about the vertical, which
//! foreshortens the heap's flanks along the image rows: [`TiltDirections::Rows`] simulates only that direction,
//! one view per tilt instead of ASIFT's ⌈180 t / 72⌉.

use nalgebra::{Matrix2, Matrix2x3, Point2, Vector2};
use opencv::core::{self as cv, Mat};
use opencv::prelude::*;

use crate::error::{Error, Result};

/// Which directions the simulated tilts compress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TiltDirections {
    /// Along the image rows only: the foreshortening between upright photos taken around a heap.
    Rows,
    /// ASIFT's ⌈180 t / 72⌉ rotations per tilt t, for photos turned in any direction.
    All,
}

/// One simulated view: the photo rotated by `rotation_deg`, then compressed by `tilt` along x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulatedView {
    /// Compression factor along x (> 1).
    pub tilt: f64,
    /// Rotation applied before the compression (degrees, counter-clockwise in the image).
    pub rotation_deg: f64,
}

/// Rotation step of the simulation at tilt t, times t (degrees; ASIFT's 72°).
const ROTATE_STEP_DEG: f64 = 72.0;

/// Blur along x before compressing by t: σ = this · √(t² − 1) (ASIFT's anti-aliasing constant).
const ANTIALIAS_SIGMA: f64 = 0.8;

/// Tilt √2^k, exact at even k.
pub fn tilt_of(k: u32) -> f64 {
    let whole = f64::from(1u32 << (k / 2));
    if k.is_multiple_of(2) { whole } else { whole * std::f64::consts::SQRT_2 }
}

/// The tilted views of tilts √2^k, k from `min_tilt` (at least 1, at most `max_tilt`) to `max_tilt`; the
/// untilted photo is not among them.
pub fn simulated_views(min_tilt: u32, max_tilt: u32, directions: TiltDirections) -> Vec<SimulatedView> {
    let mut views = Vec::new();
    for k in min_tilt.clamp(1, max_tilt.max(1))..=max_tilt {
        let tilt = tilt_of(k);
        let rotations = match directions {
            TiltDirections::Rows => 1,
            TiltDirections::All => (180.0 * tilt / ROTATE_STEP_DEG).ceil() as usize,
        };
        let step = ROTATE_STEP_DEG / tilt;
        views.extend((0..rotations).map(|r| SimulatedView { tilt, rotation_deg: r as f64 * step }));
    }
    views
}

/// A simulated view's image and detection mask, and the affine map from photo pixels to view pixels.
pub(crate) struct WarpedView {
    /// The simulated image.
    pub image: Mat,
    /// Where features may be found in it (255), so that nothing is found outside the warped photo.
    pub mask: Mat,
    /// `view_from_photo`: view pixel = A · (photo pixel, 1).
    pub view_from_photo: Matrix2x3<f64>,
}

impl WarpedView {
    /// Maps a keypoint of the view back to the photo.
    pub fn to_photo(&self, view: Point2<f64>) -> Point2<f64> {
        let a = self.view_from_photo.fixed_view::<2, 2>(0, 0).into_owned();
        let t = self.view_from_photo.column(2).into_owned();
        let inverse = a.try_inverse().unwrap_or_else(Matrix2::identity);
        Point2::from(inverse * (view.coords - t))
    }
}

/// Warps a grey photo (and its mask: 255 where features may be found) into one simulated view.
///
/// # Errors
/// [`Error::Option`] for a tilt below 1; [`Error::OpenCv`] when OpenCV fails.
pub(crate) fn warp(image: &Mat, mask: &Mat, view: &SimulatedView) -> Result<WarpedView> {
    if !(view.tilt.is_finite() && view.tilt >= 1.0) {
        return Err(Error::option("tilt", format!("{} (must be at least 1)", view.tilt)));
    }
    let (w, h) = (f64::from(image.cols()), f64::from(image.rows()));
    // Rotation onto a canvas that holds the whole rotated photo.
    let (s, c) = view.rotation_deg.to_radians().sin_cos();
    let rotation = Matrix2::new(c, s, -s, c);
    let corners = [(0.0, 0.0), (w - 1.0, 0.0), (w - 1.0, h - 1.0), (0.0, h - 1.0)]
        .map(|(x, y)| rotation * Vector2::new(x, y));
    let min = corners.iter().fold(Vector2::repeat(f64::INFINITY), |m, p| m.inf(p));
    let max = corners.iter().fold(Vector2::repeat(f64::NEG_INFINITY), |m, p| m.sup(p));
    let mut rotated_from_photo = Matrix2x3::zeros();
    rotated_from_photo.fixed_view_mut::<2, 2>(0, 0).copy_from(&rotation);
    rotated_from_photo.set_column(2, &(-min));
    let (mut rotated, mut rotated_mask) = (image.clone(), mask.clone());
    if view.rotation_deg != 0.0 {
        let size = cv::Size::new((max.x - min.x).round() as i32 + 1, (max.y - min.y).round() as i32 + 1);
        let m = Mat::from_slice_2d(&[
            rotated_from_photo.row(0).iter().copied().collect::<Vec<f64>>(),
            rotated_from_photo.row(1).iter().copied().collect::<Vec<f64>>(),
        ])
        .map_err(Error::opencv("rotation matrix"))?;
        opencv::imgproc::warp_affine(
            image,
            &mut rotated,
            &m,
            size,
            opencv::imgproc::INTER_LINEAR,
            cv::BORDER_REPLICATE,
            cv::Scalar::default(),
        )
        .map_err(Error::opencv("warpAffine image"))?;
        opencv::imgproc::warp_affine(
            mask,
            &mut rotated_mask,
            &m,
            size,
            opencv::imgproc::INTER_NEAREST,
            cv::BORDER_CONSTANT,
            cv::Scalar::all(0.0),
        )
        .map_err(Error::opencv("warpAffine mask"))?;
    }
    if view.tilt == 1.0 {
        return Ok(WarpedView { image: rotated, mask: rotated_mask, view_from_photo: rotated_from_photo });
    }
    // Anti-aliasing along x, then the compression: linear resampling maps view column x' to rotated column
    // (x' + ½) t − ½.
    let mut blurred = Mat::default();
    let sigma = ANTIALIAS_SIGMA * (view.tilt * view.tilt - 1.0).sqrt();
    opencv::imgproc::gaussian_blur(
        &rotated,
        &mut blurred,
        cv::Size::new(0, 0),
        sigma,
        0.01,
        cv::BORDER_REPLICATE,
    )
    .map_err(Error::opencv("GaussianBlur"))?;
    let width = ((f64::from(rotated.cols()) / view.tilt).round() as i32).max(1);
    let size = cv::Size::new(width, rotated.rows());
    let (mut tilted, mut tilted_mask) = (Mat::default(), Mat::default());
    opencv::imgproc::resize(&blurred, &mut tilted, size, 0.0, 0.0, opencv::imgproc::INTER_LINEAR)
        .map_err(Error::opencv("resize image"))?;
    opencv::imgproc::resize(&rotated_mask, &mut tilted_mask, size, 0.0, 0.0, opencv::imgproc::INTER_NEAREST)
        .map_err(Error::opencv("resize mask"))?;
    // The exact scale of the resampling is rotated width / view width.
    let scale = f64::from(rotated.cols()) / f64::from(width);
    let mut view_from_photo = rotated_from_photo;
    let row: Vec<f64> = view_from_photo.row(0).iter().copied().collect();
    view_from_photo[(0, 0)] = row[0] / scale;
    view_from_photo[(0, 1)] = row[1] / scale;
    view_from_photo[(0, 2)] = (row[2] + 0.5) / scale - 0.5;
    Ok(WarpedView { image: tilted, mask: tilted_mask, view_from_photo })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_simulate_one_view_per_tilt_and_all_follow_asift() {
        let rows = simulated_views(1, 2, TiltDirections::Rows);
        assert_eq!(rows.len(), 2);
        assert!(
            (rows[0].tilt - std::f64::consts::SQRT_2).abs() < 1e-12 && (rows[1].tilt - 2.0).abs() < 1e-12
        );
        assert!(rows.iter().all(|v| v.rotation_deg == 0.0));
        // ASIFT: ⌈180·√2/72⌉ = 4 rotations at √2, ⌈180·2/72⌉ = 5 at 2, 36° apart at tilt 2.
        let all = simulated_views(1, 2, TiltDirections::All);
        assert_eq!(all.len(), 9);
        assert!((all[5].rotation_deg - 36.0).abs() < 1e-9, "{:?}", all[5]);
        assert!(simulated_views(1, 0, TiltDirections::All).is_empty());
        // From tilt 2 on: one view, compressed by 2.
        assert_eq!(
            simulated_views(2, 2, TiltDirections::Rows),
            vec![SimulatedView { tilt: 2.0, rotation_deg: 0.0 }]
        );
        // A smallest tilt past the largest gives the largest alone.
        assert_eq!(simulated_views(2, 1, TiltDirections::Rows).len(), 1);
    }

    /// A grey image whose value encodes the photo position, to check where view pixels come from.
    fn ramp(width: i32, height: i32) -> Mat {
        let data: Vec<u8> = (0..width * height).map(|k| ((k % width) * 2 + (k / width)) as u8).collect();
        Mat::new_rows_cols_with_data(height, width, &data).unwrap().try_clone().unwrap()
    }

    #[test]
    fn view_pixels_map_back_to_the_photo_pixels_they_show() {
        let (w, h) = (90, 60);
        let image = ramp(w, h);
        let full = Mat::new_rows_cols_with_default(h, w, cv::CV_8UC1, cv::Scalar::all(255.0)).unwrap();
        for view in [
            SimulatedView { tilt: 2.0, rotation_deg: 0.0 },
            SimulatedView { tilt: std::f64::consts::SQRT_2, rotation_deg: 51.0 },
            SimulatedView { tilt: 2.0, rotation_deg: 90.0 },
        ] {
            let warped = warp(&image, &full, &view).unwrap();
            // Compression along the view's x: the map's x row has norm 1/t, its y row 1.
            let a = warped.view_from_photo.fixed_view::<2, 2>(0, 0).into_owned();
            assert!((a.row(0).norm() * view.tilt - 1.0).abs() < 0.02, "{view:?}: {a}");
            assert!((a.row(1).norm() - 1.0).abs() < 1e-9);
            // A photo point maps into the view and back.
            let p = Point2::new(37.3, 21.8);
            let q = warped.view_from_photo * p.to_homogeneous();
            let back = warped.to_photo(Point2::new(q.x, q.y));
            assert!((back - p).norm() < 1e-9);
            // The view's pixel at q shows the photo's value at p (a ramp is linear, so blur keeps it).
            let (u, v) = (q.x.round() as i32, q.y.round() as i32);
            let shown = f64::from(*warped.image.at_2d::<u8>(v, u).unwrap());
            let p_at = warped.to_photo(Point2::new(f64::from(u), f64::from(v)));
            let expected = p_at.x * 2.0 + p_at.y;
            assert!((shown - expected).abs() <= 1.5, "{view:?}: {shown} against {expected}");
            assert_eq!(*warped.mask.at_2d::<u8>(v, u).unwrap(), 255);
        }
    }

    #[test]
    fn rotated_canvas_corners_are_masked_out() {
        let (w, h) = (80, 40);
        let full = Mat::new_rows_cols_with_default(h, w, cv::CV_8UC1, cv::Scalar::all(255.0)).unwrap();
        let warped = warp(&ramp(w, h), &full, &SimulatedView { tilt: 2.0, rotation_deg: 45.0 }).unwrap();
        assert_eq!(*warped.mask.at_2d::<u8>(0, 0).unwrap(), 0, "the canvas corner lies outside the photo");
        assert!(warp(&ramp(w, h), &full, &SimulatedView { tilt: 0.5, rotation_deg: 0.0 }).is_err());
    }
}
