//! Sub-pixel agreement of each track's keypoints. SIFT places a keypoint to a few tenths of a pixel, and the
//! keypoints of one track are placed independently, so they do not quite see the same surface point. Each
//! track keeps as its reference the observation whose photo shares the most correspondences with the photos of
//! the others (the middle of the track's viewpoints); every other observation is moved to where a patch about
//! the reference best matches its own photo, by Gauss–Newton on an affine warp with gain and bias (Lucas–Kanade).
//! The warp starts from the affine map that the pair's neighbouring correspondences follow (the local
//! foreshortening between the two views), or from the keypoints' scale ratio where there are too few. A move is
//! kept only when the alignment converged, the patches correlate, and the keypoint moved less than
//! [`RefineOptions::max_shift_px`]; the observations that do not align leave their tracks, except between photos
//! that share few aligned correspondences ([`RefineOptions::weak_link`]), where they may be all that links them.

use heapscan_pointcloud::ops::KnnIndex;
use nalgebra::{Matrix2, Point2, Point3, SMatrix, SVector, Vector2};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use crate::error::{Error, Result};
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
    /// Correspondences of the same two photos nearest to a keypoint that give the alignment its starting shape
    /// (default 12).
    pub affine_neighbours: usize,
    /// Farthest of those correspondences from the keypoint (px, default 64).
    pub affine_radius_px: f64,
    /// Correspondences farther than this from the fitted map leave the fit (px, default 1.5).
    pub affine_outlier_px: f64,
    /// A pair of photos with fewer aligned correspondences than this keeps its unaligned ones in their tracks
    /// (default 10): they may be most of what links the two photos, and a weak link is better than none.
    pub weak_link: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            half_width: 8,
            max_shift_px: 1.5,
            min_correlation: 0.8,
            iterations: 20,
            affine_neighbours: 12,
            affine_radius_px: 64.0,
            affine_outlier_px: 1.5,
            weak_link: 10,
        }
    }
}

impl RefineOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if !(2..=64).contains(&self.half_width) || self.iterations == 0 {
            return Err(Error::option(
                "refine half_width/iterations",
                "half width in 2..=64, iterations ≥ 1",
            ));
        }
        if !(self.min_correlation > -1.0 && self.min_correlation <= 1.0) {
            return Err(Error::option("refine min_correlation", "must be in (-1, 1]"));
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(self.max_shift_px)
            && positive(self.affine_radius_px)
            && positive(self.affine_outlier_px))
        {
            return Err(Error::option(
                "refine max_shift_px/affine_radius_px/affine_outlier_px",
                "must be positive and finite",
            ));
        }
        if self.affine_neighbours < 5 {
            return Err(Error::option("refine affine_neighbours", "an affine fit needs at least 5"));
        }
        Ok(())
    }
}

/// What [`refine_tracks`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RefineReport {
    /// Observations moved.
    pub moved: usize,
    /// Observations left where SIFT put them (no convergence, low correlation, too far, near the border).
    pub unaligned: usize,
    /// Of those, the ones to take out of their tracks: all but those of weakly linked photo pairs
    /// ([`RefineOptions::weak_link`]).
    pub dropped: usize,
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

/// Aligns the patch of `template` about `at` to `target`, starting from the warp `x ↦ start + warp·(x − at)`;
/// returns where `at` lands in `target` when the alignment converged with a correlation of at least
/// `min_correlation`.
pub fn align_patch(
    template: &GradientImage,
    at: Point2<f64>,
    target: &GradientImage,
    start: Point2<f64>,
    warp: &Matrix2<f64>,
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
    let start_det = warp.determinant();
    if start_det.abs() < 1e-6 {
        return None;
    }
    let mut p = SVector::<f64, 8>::from_column_slice(&[
        warp[(0, 0)],
        warp[(0, 1)],
        warp[(1, 0)],
        warp[(1, 1)],
        start.x,
        start.y,
        1.0,
        0.0,
    ]);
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
    if !converged || !(0.25..=4.0).contains(&(det / start_det)) {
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

/// Correspondences between two photos `a < b` gathered from the tracks, with a k-d tree over each side's
/// positions (z = 0).
struct PairLinks {
    points: [Vec<Point2<f64>>; 2],
    index: [KnnIndex; 2],
}

/// The tracks' correspondences for every pair of photos that share a track, keyed `(a, b)` with `a < b`.
fn pair_links(
    keypoints: &[Vec<Point2<f64>>],
    tracks: &[Vec<Observation>],
) -> FxHashMap<(usize, usize), PairLinks> {
    let mut pairs: FxHashMap<(usize, usize), [Vec<Point2<f64>>; 2]> = FxHashMap::default();
    for track in tracks {
        for (i, a) in track.iter().enumerate() {
            for b in &track[i + 1..] {
                let (a, b) = if a.image < b.image { (a, b) } else { (b, a) };
                if a.image != b.image {
                    let sides = pairs.entry((a.image, b.image)).or_default();
                    sides[0].push(keypoints[a.image][a.keypoint]);
                    sides[1].push(keypoints[b.image][b.keypoint]);
                }
            }
        }
    }
    let flat = |side: &[Point2<f64>]| -> Vec<Point3<f32>> {
        side.iter().map(|p| Point3::new(p.x as f32, p.y as f32, 0.0)).collect()
    };
    pairs
        .into_par_iter()
        .filter_map(|(key, points)| {
            let index = [KnnIndex::new(&flat(&points[0])).ok()?, KnnIndex::new(&flat(&points[1])).ok()?];
            Some((key, PairLinks { points, index }))
        })
        .collect()
}

/// The observation of `track` whose photo shares the most correspondences with the photos of the others: the
/// one nearest to them all in viewpoint, so that no alignment spans the track's whole baseline.
fn reference_of(track: &[Observation], links: &FxHashMap<(usize, usize), PairLinks>) -> usize {
    let shared = |a: usize, b: usize| links.get(&(a.min(b), a.max(b))).map_or(0, |l| l.points[0].len());
    let score = |o: &Observation| -> usize { track.iter().map(|q| shared(o.image, q.image)).sum() };
    // The first of the best, so that ties keep the order of the track.
    let mut best = 0;
    for (k, o) in track.iter().enumerate().skip(1) {
        if score(o) > score(&track[best]) {
            best = k;
        }
    }
    best
}

/// The linear map taking offsets about `at` in photo `from` to offsets about `start` in photo `to`, fitted by
/// least squares to the pair's nearest correspondences within [`RefineOptions::affine_radius_px`], twice, the
/// second time without those the first fit misplaces by more than [`RefineOptions::affine_outlier_px`] (or a tenth
/// of their distance); `None` with fewer than 5 of them or when they do not span two directions.
fn local_affine(
    links: &FxHashMap<(usize, usize), PairLinks>,
    from: usize,
    to: usize,
    at: Point2<f64>,
    start: Point2<f64>,
    options: &RefineOptions,
) -> Option<Matrix2<f64>> {
    const MIN_NEIGHBOURS: usize = 5;
    let pair = links.get(&(from.min(to), from.max(to)))?;
    let (side, other) = if from < to { (0, 1) } else { (1, 0) };
    let q = Point3::new(at.x as f32, at.y as f32, 0.0);
    let radius2 = (options.affine_radius_px * options.affine_radius_px) as f32;
    let mut offsets: Vec<(Vector2<f64>, Vector2<f64>)> = pair.index[side]
        .nearest(&q, options.affine_neighbours + 1)
        .into_iter()
        .filter(|n| n.dist2 <= radius2)
        .map(|n| (pair.points[side][n.index as usize] - at, pair.points[other][n.index as usize] - start))
        // The observation itself (and its twins) carry no shape.
        .filter(|(d, _)| d.norm() > 1.0)
        .collect();
    let mut fit = None;
    for _ in 0..2 {
        if offsets.len() < MIN_NEIGHBOURS {
            return None;
        }
        let (mut m, mut n) = (Matrix2::<f64>::zeros(), Matrix2::<f64>::zeros());
        for (d_from, d_to) in &offsets {
            m += d_from * d_from.transpose();
            n += d_to * d_from.transpose();
        }
        // The offsets must spread in both directions (a spread of at least 2 px).
        let spread = m.symmetric_eigenvalues().min() / offsets.len() as f64;
        if spread < 4.0 {
            return None;
        }
        let a = n * m.try_inverse()?;
        offsets.retain(|(d_from, d_to)| {
            (d_to - a * d_from).norm() <= options.affine_outlier_px.max(0.1 * d_from.norm())
        });
        fit = Some(a);
    }
    fit
}

/// Moves every non-reference observation of every track to where the reference's patch aligns in its photo
/// (see the module's doc). `keypoints[i]` are image `i`'s keypoint positions, changed in place; `sift[i]` the
/// detector's keypoints (for their scales); `images[i]` the photos. Returns what it did and the observations
/// to take out of their tracks: those that did not align (left in place), but for weakly linked photo pairs.
pub fn refine_tracks(
    images: &[GradientImage],
    keypoints: &mut [Vec<Point2<f64>>],
    sift: &[&[Keypoint]],
    tracks: &[Vec<Observation>],
    options: &RefineOptions,
) -> (RefineReport, Vec<Observation>) {
    let links = pair_links(keypoints, tracks);
    // (image, keypoint, new position or None) for each non-reference observation, in parallel over tracks.
    let moves: Vec<(usize, Observation, Option<Point2<f64>>)> = tracks
        .par_iter()
        .flat_map_iter(|track| {
            let reference = reference_of(track, &links);
            let r = track.get(reference).copied();
            let keypoints = &*keypoints;
            let links = &links;
            track.iter().enumerate().filter(move |(k, _)| *k != reference).map(move |(_, o)| {
                let Some(r) = r else { return (o.image, *o, None) };
                let at = keypoints[r.image][r.keypoint];
                let start = keypoints[o.image][o.keypoint];
                let warp = local_affine(links, r.image, o.image, at, start, options).unwrap_or_else(|| {
                    let (ka, kb) = (&sift[r.image][r.keypoint], &sift[o.image][o.keypoint]);
                    Matrix2::identity() * f64::from(kb.size / ka.size.max(1e-3))
                });
                let found = align_patch(&images[r.image], at, &images[o.image], start, &warp, options)
                    .filter(|q| (q - start).norm() <= options.max_shift_px);
                (r.image, *o, found)
            })
        })
        .collect();
    // Aligned correspondences per pair of photos: where a pair has few, its unaligned ones are kept.
    let mut aligned: FxHashMap<(usize, usize), usize> = FxHashMap::default();
    for (r, o, found) in &moves {
        if found.is_some() {
            *aligned.entry(((*r).min(o.image), (*r).max(o.image))).or_default() += 1;
        }
    }
    let mut report = RefineReport::default();
    let mut dropped = Vec::new();
    let mut total = 0.0;
    for (r, o, found) in moves {
        match found {
            Some(q) => {
                total += (q - keypoints[o.image][o.keypoint]).norm();
                keypoints[o.image][o.keypoint] = q;
                report.moved += 1;
            }
            None => {
                report.unaligned += 1;
                let links = aligned.get(&(r.min(o.image), r.max(o.image))).copied().unwrap_or(0);
                if links >= options.weak_link {
                    dropped.push(o);
                }
            }
        }
    }
    report.dropped = dropped.len();
    report.mean_shift_px = if report.moved > 0 { total / report.moved as f64 } else { 0.0 };
    (report, dropped)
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
    let (report, dropped) = refine_tracks(&grey, &mut keypoints, &sift, tracks, options);
    for (im, k) in images.iter_mut().zip(keypoints) {
        im.keypoints = k;
    }
    // An observation whose patch does not align with the reference's does not see the same point precisely
    // enough to sit beside the aligned ones: it leaves the track.
    let dropped: std::collections::HashSet<Observation> = dropped.into_iter().collect();
    for t in tracks.iter_mut() {
        t.retain(|o| !dropped.contains(o));
    }
    tracks.retain(|t| t.len() >= 2);
    [report.moved, report.dropped]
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
            let found = align_patch(
                &src,
                Point2::new(px, py),
                &dst,
                start,
                &(Matrix2::identity() * 1.1),
                &RefineOptions::default(),
            )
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
        assert!(align_patch(&src, at, &flat, at, &Matrix2::identity(), &RefineOptions::default()).is_none());
        assert!(align_patch(&flat, at, &src, at, &Matrix2::identity(), &RefineOptions::default()).is_none());
        // Near the border there is no whole patch.
        assert!(
            align_patch(
                &src,
                Point2::new(3.0, 40.0),
                &src,
                at,
                &Matrix2::identity(),
                &RefineOptions::default()
            )
            .is_none()
        );
        // A different texture does not correlate.
        let other_px = pixels(80, 80, |x, y| texture(1.7 * y + 13.0, 0.6 * x - 5.0));
        let other = image(&other_px, 80);
        assert!(align_patch(&src, at, &other, at, &Matrix2::identity(), &RefineOptions::default()).is_none());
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
        assert_eq!((report.moved, report.unaligned, report.dropped), (1, 0, 0));
        assert!(unaligned.is_empty());
        assert_eq!(keypoints[0][0], Point2::new(50.0, 50.0));
        assert!((keypoints[1][0] - Point2::new(52.0, 51.0)).norm() < 0.05, "{}", keypoints[1][0]);
    }

    #[test]
    fn an_unaligned_observation_leaves_its_track_only_where_the_photos_are_well_linked() {
        let (src_px, shifted_px) =
            (pixels(100, 100, texture), pixels(100, 100, |x, y| texture(x - 2.0, y - 1.0)));
        let images = || [image(&src_px, 100), image(&shifted_px, 100)];
        let kp = |x: f32, y: f32| Keypoint { x, y, size: 4.0, angle: 0.0 };
        // One track aligns; the other's second keypoint sits at the border, where no patch fits.
        let (a, b) = ([kp(50.0, 50.0), kp(40.0, 40.0)], [kp(52.3, 50.8), kp(1.0, 40.0)]);
        let sift: [&[Keypoint]; 2] = [&a, &b];
        let keypoints = vec![
            vec![Point2::new(50.0, 50.0), Point2::new(40.0, 40.0)],
            vec![Point2::new(52.3, 50.8), Point2::new(1.0, 40.0)],
        ];
        let tracks: Vec<Vec<Observation>> = (0..2)
            .map(|k| vec![Observation { image: 0, keypoint: k }, Observation { image: 1, keypoint: k }])
            .collect();
        // One aligned correspondence is a weak link: the unaligned observation stays.
        let (report, dropped) =
            refine_tracks(&images(), &mut keypoints.clone(), &sift, &tracks, &RefineOptions::default());
        assert_eq!((report.moved, report.unaligned, report.dropped), (1, 1, 0));
        assert!(dropped.is_empty());
        let options = RefineOptions { weak_link: 1, ..RefineOptions::default() };
        let (report, dropped) = refine_tracks(&images(), &mut keypoints.clone(), &sift, &tracks, &options);
        assert_eq!((report.moved, report.unaligned, report.dropped), (1, 1, 1));
        assert_eq!(dropped, vec![Observation { image: 1, keypoint: 1 }]);
    }

    #[test]
    fn the_start_shape_is_the_affine_map_of_the_neighbouring_correspondences() {
        let a = Matrix2::new(0.8, 0.15, -0.1, 1.2);
        let d = Vector2::new(30.0, -12.0);
        let to = |p: Point2<f64>| Point2::from(a * p.coords + d);
        // A 20 × 20 grid of correspondences 8 px apart, two of them mismatched by 6 px.
        let from: Vec<Point2<f64>> = (0..400)
            .map(|k| Point2::new(100.0 + 8.0 * f64::from(k % 20), 100.0 + 8.0 * f64::from(k / 20)))
            .collect();
        let mut onto: Vec<Point2<f64>> = from.iter().map(|&p| to(p)).collect();
        onto[189].x += 6.0;
        onto[191].y -= 6.0;
        let keypoints = vec![from.clone(), onto];
        let tracks: Vec<Vec<Observation>> = (0..from.len())
            .map(|k| vec![Observation { image: 0, keypoint: k }, Observation { image: 1, keypoint: k }])
            .collect();
        let links = pair_links(&keypoints, &tracks);
        let options = RefineOptions::default();
        let at = from[190];
        let found = local_affine(&links, 0, 1, at, to(at), &options).expect("fitted");
        assert!((found - a).norm() < 1e-9, "{found} vs {a}");
        // The other way round: the inverse map.
        let back = local_affine(&links, 1, 0, to(at), at, &options).expect("fitted");
        assert!((back - a.try_inverse().expect("invertible")).norm() < 1e-9, "{back}");
        // Far from every correspondence there is no shape to fit.
        assert!(
            local_affine(&links, 0, 1, Point2::new(900.0, 900.0), Point2::new(0.0, 0.0), &options).is_none()
        );
    }

    #[test]
    fn the_reference_is_the_photo_that_shares_most_with_the_others() {
        let obs = |image: usize, keypoint: usize| Observation { image, keypoint };
        let mut keypoints = vec![Vec::new(); 3];
        let mut tracks = Vec::new();
        // Photos 0–1 and 1–2 share ten tracks each, 0–2 only the long one.
        for k in 0..10 {
            for (i, j) in [(0, 1), (1, 2)] {
                let (ki, kj) = (keypoints[i].len(), keypoints[j].len());
                keypoints[i].push(Point2::new(f64::from(k as u32), 0.0));
                keypoints[j].push(Point2::new(f64::from(k as u32), 1.0));
                tracks.push(vec![obs(i, ki), obs(j, kj)]);
            }
        }
        let long = vec![obs(0, keypoints[0].len()), obs(2, keypoints[2].len()), obs(1, keypoints[1].len())];
        for k in &mut keypoints {
            k.push(Point2::new(50.0, 50.0));
        }
        tracks.push(long.clone());
        let links = pair_links(&keypoints, &tracks);
        assert_eq!(reference_of(&long, &links), 2, "photo 1, third in the track");
    }

    #[test]
    fn nonsense_options_are_refused_by_name() {
        assert!(RefineOptions::default().validate().is_ok());
        let bad = [
            RefineOptions { iterations: 0, ..RefineOptions::default() },
            RefineOptions { half_width: 1, ..RefineOptions::default() },
            RefineOptions { max_shift_px: f64::NAN, ..RefineOptions::default() },
            RefineOptions { min_correlation: 1.5, ..RefineOptions::default() },
            RefineOptions { affine_neighbours: 3, ..RefineOptions::default() },
        ];
        for options in bad {
            let err = options.validate().expect_err("refused").to_string();
            assert!(err.contains("refine"), "{err}");
        }
    }
}
