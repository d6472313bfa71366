//! Sub-pixel agreement of each track's keypoints. SIFT places a keypoint to a few tenths of a pixel, and the
//! keypoints of one track are placed independently, so they do not quite see the same surface point. Each
//! track's first observation is kept as its reference; every other observation is moved to where a patch about
//! the reference best matches its own photo, by Gauss–Newton on an affine warp with gain and bias (Lucas–Kanade),
//! started from the similarity the two keypoints' scales give. A move is kept only when the alignment converged,
//! the patches correlate, and the keypoint moved less than [`RefineOptions::max_shift_px`]; the pipeline takes
//! the observations that do not align out of their tracks.

use nalgebra::{Point2, SMatrix, SVector};
use rayon::prelude::*;

use crate::features::{Features, Keypoint};
use crate::photo::Photo;
use crate::reconstruction::{Image, Observation};

/// Options of [`refine_tracks`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Half the side of the square patch (px; default 8: 17 × 17 samples).
    pub half_width: usize,
    /// Largest accepted move of a keypoint (px, default 1.5).
    pub max_shift_px: f64,
    /// Smallest zero-mean normalised cross-correlation of the aligned patches (default 0.8).
    pub min_correlation: f64,
    /// Gauss–Newton iterations at most (default 20).
    pub iterations: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self { half_width: 8, max_shift_px: 1.5, min_correlation: 0.8, iterations: 20 }
    }
}

/// What [`refine_tracks`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RefineReport {
    /// Observations moved.
    pub moved: usize,
    /// Observations left where SIFT put them (no convergence, low correlation, too far, near the border).
    pub kept: usize,
    /// Mean move of the moved ones (px).
    pub mean_shift_px: f64,
}

/// A borrowed 8-bit grey image, sampled bilinearly with central-difference gradients.
pub struct GradientImage<'a> {
    width: usize,
    height: usize,
    gray: &'a [u8],
}

impl<'a> GradientImage<'a> {
    /// Over 8-bit grey pixels, row-major; `None` when the buffer is not `width × height`.
    pub fn new(gray: &'a [u8], width: u32, height: u32) -> Option<Self> {
        let (width, height) = (width as usize, height as usize);
        (gray.len() == width * height && width >= 4 && height >= 4).then_some(Self { width, height, gray })
    }

    /// Bilinear value and gradient at `(x, y)` (pixel centres at integers), `None` within two pixels of the
    /// border.
    fn sample(&self, x: f64, y: f64) -> Option<(f64, f64, f64)> {
        if !(x >= 1.0 && y >= 1.0 && x < (self.width - 2) as f64 && y < (self.height - 2) as f64) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let w = self.width;
        let at = |i: usize| f64::from(self.gray[i]);
        let (mut v, mut gx, mut gy) = (0.0, 0.0, 0.0);
        for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
            for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                let i = (y0 + dy) * w + x0 + dx;
                let k = wx * wy;
                v += k * at(i);
                gx += k * 0.5 * (at(i + 1) - at(i - 1));
                gy += k * 0.5 * (at(i + w) - at(i - w));
            }
        }
        Some((v, gx, gy))
    }
}

/// Aligns the patch of `template` about `at` to `target`, starting from the warp `x ↦ start + s·R(θ)·(x − at)`;
/// returns where `at` lands in `target` when the alignment converged with a correlation of at least
/// `min_correlation`.
pub fn align_patch(
    template: &GradientImage,
    at: Point2<f64>,
    target: &GradientImage,
    start: Point2<f64>,
    scale: f64,
    rotation: f64,
    options: &RefineOptions,
) -> Option<Point2<f64>> {
    let r = options.half_width as i64;
    let sigma = 0.5 * options.half_width as f64;
    // The template's samples: offset, value, Gaussian weight.
    let mut samples = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    for dy in -r..=r {
        for dx in -r..=r {
            let (ox, oy) = (dx as f64, dy as f64);
            let (t, _, _) = template.sample(at.x + ox, at.y + oy)?;
            let weight = (-(ox * ox + oy * oy) / (2.0 * sigma * sigma)).exp();
            samples.push((ox, oy, t, weight));
        }
    }
    // A flat patch cannot be placed.
    let n = samples.len() as f64;
    let mean = samples.iter().map(|s| s.2).sum::<f64>() / n;
    let var = samples.iter().map(|s| (s.2 - mean).powi(2)).sum::<f64>() / n;
    if var < 4.0 {
        return None;
    }
    // Parameters: affine a (row-major 2 × 2), translation t, photometric gain and bias on the template.
    let (c, s) = (rotation.cos() * scale, rotation.sin() * scale);
    let mut p = SVector::<f64, 8>::from_column_slice(&[c, -s, s, c, start.x, start.y, 1.0, 0.0]);
    let mut converged = false;
    for _ in 0..options.iterations {
        let mut h = SMatrix::<f64, 8, 8>::zeros();
        let mut g = SVector::<f64, 8>::zeros();
        for &(ox, oy, t, weight) in &samples {
            let (x, y) = (p[0] * ox + p[1] * oy + p[4], p[2] * ox + p[3] * oy + p[5]);
            let (v, ix, iy) = target.sample(x, y)?;
            let residual = v - (p[6] * t + p[7]);
            let j =
                SVector::<f64, 8>::from_column_slice(&[ix * ox, ix * oy, iy * ox, iy * oy, ix, iy, -t, -1.0]);
            h += weight * j * j.transpose();
            g += weight * residual * j;
        }
        let step = h.cholesky()?.solve(&(-g));
        p += step;
        if step[4].hypot(step[5]) < 1e-3 {
            converged = true;
            break;
        }
    }
    let det = p[0] * p[3] - p[1] * p[2];
    if !converged || !(0.25..=4.0).contains(&(det / (scale * scale))) {
        return None;
    }
    // Zero-mean normalised cross-correlation of the aligned patches.
    let mut warped = Vec::with_capacity(samples.len());
    for &(ox, oy, _, _) in &samples {
        warped.push(target.sample(p[0] * ox + p[1] * oy + p[4], p[2] * ox + p[3] * oy + p[5])?.0);
    }
    let wmean = warped.iter().sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (s, w) in samples.iter().zip(&warped) {
        let (a, b) = (s.2 - mean, w - wmean);
        sab += a * b;
        saa += a * a;
        sbb += b * b;
    }
    let zncc = sab / (saa * sbb).sqrt().max(1e-12);
    (zncc >= options.min_correlation).then(|| Point2::new(p[4], p[5]))
}

/// Moves every non-reference observation of every track to where the reference's patch aligns in its photo
/// (see the module's doc). `keypoints[i]` are image `i`'s keypoint positions, changed in place; `sift[i]` the
/// detector's keypoints (for their scales); `images[i]` the photos. Returns what it did and the observations
/// that did not align (left in place).
pub fn refine_tracks(
    images: &[GradientImage],
    keypoints: &mut [Vec<Point2<f64>>],
    sift: &[&[Keypoint]],
    tracks: &[Vec<Observation>],
    options: &RefineOptions,
) -> (RefineReport, Vec<Observation>) {
    // (image, keypoint, new position or None) for each non-reference observation, in parallel over tracks.
    let moves: Vec<(usize, usize, Option<Point2<f64>>)> = tracks
        .par_iter()
        .flat_map_iter(|track| {
            let reference = track.first().copied();
            let keypoints = &*keypoints;
            track.iter().skip(1).map(move |o| {
                let Some(r) = reference else { return (o.image, o.keypoint, None) };
                let (ka, kb) = (&sift[r.image][r.keypoint], &sift[o.image][o.keypoint]);
                let scale = f64::from(kb.size / ka.size.max(1e-3));
                let at = keypoints[r.image][r.keypoint];
                let start = keypoints[o.image][o.keypoint];
                let found = align_patch(&images[r.image], at, &images[o.image], start, scale, 0.0, options)
                    .filter(|q| (q - start).norm() <= options.max_shift_px);
                (o.image, o.keypoint, found)
            })
        })
        .collect();
    let mut report = RefineReport::default();
    let mut unaligned = Vec::new();
    let mut total = 0.0;
    for (i, k, found) in moves {
        match found {
            Some(q) => {
                total += (q - keypoints[i][k]).norm();
                keypoints[i][k] = q;
                report.moved += 1;
            }
            None => {
                report.kept += 1;
                unaligned.push(Observation { image: i, keypoint: k });
            }
        }
    }
    report.mean_shift_px = if report.moved > 0 { total / report.moved as f64 } else { 0.0 };
    (report, unaligned)
}

/// The pipeline's step: refines the tracks' keypoints in `images` (from the photos and their features) and takes
/// the observations that do not align out of `tracks`, dropping tracks left with fewer than two; returns the
/// observations moved and dropped. Photos whose grey buffer does not match their size leave everything as it is.
pub fn refine_and_prune(
    photos: &[Photo],
    features: &[Features],
    images: &mut [Image],
    tracks: &mut Vec<Vec<Observation>>,
    options: &RefineOptions,
) -> [usize; 2] {
    let grey: Option<Vec<GradientImage>> =
        photos.iter().map(|p| GradientImage::new(&p.gray, p.width, p.height)).collect();
    let Some(grey) = grey else { return [0, 0] };
    let sift: Vec<&[Keypoint]> = features.iter().map(|f| f.keypoints.as_slice()).collect();
    let mut keypoints: Vec<Vec<Point2<f64>>> = images.iter().map(|im| im.keypoints.clone()).collect();
    let (report, unaligned) = refine_tracks(&grey, &mut keypoints, &sift, tracks, options);
    for (im, k) in images.iter_mut().zip(keypoints) {
        im.keypoints = k;
    }
    // An observation whose patch does not align with the reference's does not see the same point precisely
    // enough to sit beside the aligned ones: it leaves the track.
    let unaligned: std::collections::HashSet<Observation> = unaligned.into_iter().collect();
    for t in tracks.iter_mut() {
        t.retain(|o| !unaligned.contains(o));
    }
    tracks.retain(|t| t.len() >= 2);
    [report.moved, report.kept]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture: a sum of seeded sinusoids, evaluated anywhere (so that a warped copy is exact).
    fn texture(x: f64, y: f64) -> f64 {
        let waves = [
            (0.21, 0.13, 0.3, 40.0),
            (-0.17, 0.29, 1.1, 30.0),
            (0.37, -0.11, 2.0, 25.0),
            (0.07, 0.41, 0.7, 20.0),
            (0.45, 0.33, 1.7, 15.0),
        ];
        128.0 + waves.iter().map(|&(a, b, ph, amp)| amp * (a * x + b * y + ph).sin()).sum::<f64>()
    }

    fn pixels(w: u32, h: u32, f: impl Fn(f64, f64) -> f64) -> Vec<u8> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| f(f64::from(x), f64::from(y)).round().clamp(0.0, 255.0) as u8)
            .collect()
    }

    fn image(gray: &[u8], w: u32) -> GradientImage<'_> {
        GradientImage::new(gray, w, gray.len() as u32 / w).expect("size")
    }

    #[test]
    fn a_keypoint_off_by_half_a_pixel_is_brought_to_the_true_correspondence() {
        // Target = template under x_t = A (x_s − c) + c + d: a 10 % zoom with a slight shear and a shift.
        let (a, c, d) = ([[1.1, 0.05], [-0.03, 1.08]], [60.0, 60.0], [3.3, -2.7]);
        let src_px = pixels(120, 120, texture);
        let src = image(&src_px, 120);
        let inverse = |x: f64, y: f64| {
            let (u, v) = (x - c[0] - d[0], y - c[1] - d[1]);
            let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            let xs = (a[1][1] * u - a[0][1] * v) / det + c[0];
            let ys = (-a[1][0] * u + a[0][0] * v) / det + c[1];
            0.9 * texture(xs, ys) + 10.0
        };
        let dst_px = pixels(120, 120, inverse);
        let dst = image(&dst_px, 120);
        for &(px, py) in &[(60.0, 60.0), (50.0, 66.0), (70.0, 52.0)] {
            let truth = Point2::new(
                a[0][0] * (px - c[0]) + a[0][1] * (py - c[1]) + c[0] + d[0],
                a[1][0] * (px - c[0]) + a[1][1] * (py - c[1]) + c[1] + d[1],
            );
            let start = truth + nalgebra::Vector2::new(0.45, -0.35);
            let found =
                align_patch(&src, Point2::new(px, py), &dst, start, 1.1, 0.0, &RefineOptions::default())
                    .expect("aligned");
            // 8-bit rounding of both images limits the answer to a few hundredths of a pixel.
            assert!((found - truth).norm() < 0.05, "{found} vs {truth}");
        }
    }

    #[test]
    fn flat_and_unrelated_patches_are_left_alone() {
        let (src_px, flat_px) = (pixels(80, 80, texture), pixels(80, 80, |_, _| 100.0));
        let (src, flat) = (image(&src_px, 80), image(&flat_px, 80));
        let at = Point2::new(40.0, 40.0);
        assert!(align_patch(&src, at, &flat, at, 1.0, 0.0, &RefineOptions::default()).is_none());
        assert!(align_patch(&flat, at, &src, at, 1.0, 0.0, &RefineOptions::default()).is_none());
        // Near the border there is no whole patch.
        assert!(
            align_patch(&src, Point2::new(3.0, 40.0), &src, at, 1.0, 0.0, &RefineOptions::default())
                .is_none()
        );
        // A different texture does not correlate.
        let other_px = pixels(80, 80, |x, y| texture(1.7 * y + 13.0, 0.6 * x - 5.0));
        let other = image(&other_px, 80);
        assert!(align_patch(&src, at, &other, at, 1.0, 0.0, &RefineOptions::default()).is_none());
    }

    #[test]
    fn tracks_move_their_followers_and_keep_their_reference() {
        let (src_px, shifted_px) =
            (pixels(100, 100, texture), pixels(100, 100, |x, y| texture(x - 2.0, y - 1.0)));
        let (src, shifted) = (image(&src_px, 100), image(&shifted_px, 100));
        let kp = |x: f32, y: f32| Keypoint { x, y, size: 4.0, angle: 0.0 };
        let (a, b) = ([kp(50.0, 50.0)], [kp(52.3, 50.8)]);
        let sift: [&[Keypoint]; 2] = [&a, &b];
        let mut keypoints = vec![vec![Point2::new(50.0, 50.0)], vec![Point2::new(52.3, 50.8)]];
        let track = vec![Observation { image: 0, keypoint: 0 }, Observation { image: 1, keypoint: 0 }];
        let (report, unaligned) =
            refine_tracks(&[src, shifted], &mut keypoints, &sift, &[track], &RefineOptions::default());
        assert_eq!((report.moved, report.kept), (1, 0));
        assert!(unaligned.is_empty());
        assert!(unaligned.is_empty());
        assert_eq!(keypoints[0][0], Point2::new(50.0, 50.0));
        assert!((keypoints[1][0] - Point2::new(52.0, 51.0)).norm() < 0.05, "{}", keypoints[1][0]);
    }
}
