//! Star-shaped masks: a region bounded, in each direction about a centre, by the farthest point kept in that
//! direction. Where the convex hull of the inside endpoints fills an item's concave bays (a bitten piece, a
//! bent carrot, the gap between two lobes of fried batter), the star follows the outline the endpoints trace.

use std::f32::consts::TAU;

use rayon::prelude::*;

/// A star about `centre`: the outline's distance from it in each of `sectors` equal angular sectors is the
/// farthest point given in that sector (0 where the sector has none); between sector middles the distance is
/// interpolated linearly in angle.
#[derive(Debug, Clone, PartialEq)]
pub struct Star {
    centre: [f32; 2],
    radius: Vec<f32>,
}

impl Star {
    /// The star of `points` about `centre` over `sectors` sectors (at least 1); non-finite points are skipped.
    pub fn new(centre: [f32; 2], points: &[[f32; 2]], sectors: usize) -> Self {
        let sectors = sectors.max(1);
        Self::from_polar(centre, points.iter().filter_map(|p| polar(centre, *p, sectors)), sectors)
    }

    /// The star from points already in polar form about `centre` ([`polar`]: sector and distance).
    pub fn from_polar(
        centre: [f32; 2],
        points: impl IntoIterator<Item = (usize, f32)>,
        sectors: usize,
    ) -> Self {
        let mut radius = vec![0.0f32; sectors.max(1)];
        for (s, d) in points {
            if let Some(r) = radius.get_mut(s) {
                *r = r.max(d);
            }
        }
        Self { centre, radius }
    }

    /// The centre.
    pub fn centre(&self) -> [f32; 2] {
        self.centre
    }

    /// The largest distance of the outline from the centre.
    pub fn reach(&self) -> f32 {
        self.radius.iter().copied().fold(0.0, f32::max)
    }

    /// The outline's distance from the centre in the direction of angle `a` (radians, image coordinates).
    pub fn radius_at(&self, a: f32) -> f32 {
        let n = self.radius.len();
        // Position in sector units measured from the first sector's middle.
        let x = a.rem_euclid(TAU) / TAU * n as f32 - 0.5;
        let lo = x.floor();
        let t = x - lo;
        let s0 = (lo as i64).rem_euclid(n as i64) as usize;
        let s1 = (s0 + 1) % n;
        self.radius[s0] * (1.0 - t) + self.radius[s1] * t
    }

    /// A distance within which every direction is inside: a little under the smallest sector's, since the
    /// outline between sector middles never comes nearer than the nearer of the two (the margin covers the
    /// interpolation's rounding).
    fn surely_inside(&self) -> f32 {
        self.radius.iter().copied().fold(f32::INFINITY, f32::min) * (1.0 - 1e-5)
    }

    /// Whether pixel centre `(u, v)` lies inside or on the outline (the centre always does).
    pub fn contains(&self, u: f32, v: f32) -> bool {
        let (dx, dy) = (u - self.centre[0], v - self.centre[1]);
        let d2 = dx * dx + dy * dy;
        if d2 == 0.0 {
            return true;
        }
        let r = self.radius_at(dy.atan2(dx));
        d2 <= r * r
    }
}

/// The sector (of `sectors` equal ones, counter-clockwise in image coordinates from the +u axis) and distance
/// of `p` about `centre`; `None` when not finite.
pub fn polar(centre: [f32; 2], p: [f32; 2], sectors: usize) -> Option<(usize, f32)> {
    let (dx, dy) = (p[0] - centre[0], p[1] - centre[1]);
    let d = (dx * dx + dy * dy).sqrt();
    d.is_finite()
        .then(|| (((dy.atan2(dx).rem_euclid(TAU) / TAU * sectors as f32) as usize).min(sectors - 1), d))
}

/// The pixels (row-major indices) of a `width × height` image inside any of the stars, each once, in row-major
/// order, visiting only the stars' bounding boxes (a pixel's angle is computed only between a star's smallest
/// sector distance and its reach, and only until one star holds it).
pub fn star_pixels(stars: &[Star], width: u32, height: u32) -> impl Iterator<Item = usize> {
    let clip = |l: f32, h: f32, n: u32| -> (u32, u32) {
        if n == 0 || l.is_nan() || h.is_nan() || l > h || h < 0.0 || l > (n - 1) as f32 {
            return (0, 0);
        }
        (l.ceil().max(0.0) as u32, (h.floor() as u32).min(n - 1) + 1)
    };
    let boxes: Vec<((u32, u32), (u32, u32))> = stars
        .iter()
        .map(|s| {
            let r = s.reach();
            (clip(s.centre[0] - r, s.centre[0] + r, width), clip(s.centre[1] - r, s.centre[1] + r, height))
        })
        .collect();
    // The union of the boxes, and a flag per pixel of it.
    let (u0, u1) =
        boxes.iter().filter(|b| b.0.0 < b.0.1).fold((u32::MAX, 0), |a, b| (a.0.min(b.0.0), a.1.max(b.0.1)));
    let (v0, v1) =
        boxes.iter().filter(|b| b.1.0 < b.1.1).fold((u32::MAX, 0), |a, b| (a.0.min(b.1.0), a.1.max(b.1.1)));
    let (bw, bh) = (u1.saturating_sub(u0) as usize, v1.saturating_sub(v0) as usize);
    let mut inside = vec![false; bw * bh];
    // Within a star's smallest sector distance no angle is needed.
    let radii: Vec<(f32, f32)> =
        stars.iter().map(|s| (s.reach() * s.reach(), s.surely_inside().powi(2))).collect();
    inside.par_chunks_mut(bw.max(1)).enumerate().for_each(|(row, flags)| {
        let v = v0 + row as u32;
        for ((s, ((su0, su1), (sv0, sv1))), &(reach2, sure2)) in stars.iter().zip(&boxes).zip(&radii) {
            if v < *sv0 || v >= *sv1 {
                continue;
            }
            let dy = v as f32 - s.centre[1];
            for u in *su0..*su1 {
                let k = (u - u0) as usize;
                let dx = u as f32 - s.centre[0];
                let d2 = dx * dx + dy * dy;
                if !flags[k] && d2 <= reach2 && (d2 <= sure2 || s.contains(u as f32, v as f32)) {
                    flags[k] = true;
                }
            }
        }
    });
    inside
        .into_iter()
        .enumerate()
        .filter(|&(_, f)| f)
        .map(move |(k, _)| (v0 as usize + k / bw.max(1)) * width as usize + u0 as usize + k % bw.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the outline of an "L" (the union of two 20 × 6 bars at a right angle, corner at the origin
    /// shifted to (10, 10)), traced densely, as the inside endpoints of a round centred in the corner square.
    fn l_outline() -> Vec<[f32; 2]> {
        let mut pts = Vec::new();
        let inside = |u: f32, v: f32| {
            (10.0..=30.0).contains(&u) && (10.0..=16.0).contains(&v)
                || (10.0..=16.0).contains(&u) && (10.0..=30.0).contains(&v)
        };
        for i in 0..=80 {
            for j in 0..=80 {
                let (u, v) = (10.0 + i as f32 * 0.25, 10.0 + j as f32 * 0.25);
                if inside(u, v) {
                    pts.push([u, v]);
                }
            }
        }
        pts
    }

    #[test]
    fn a_star_follows_a_concave_outline_that_the_hull_fills() {
        let pts = l_outline();
        let star = Star::new([13.0, 13.0], &pts, 72);
        let mask: Vec<usize> = star_pixels(std::slice::from_ref(&star), 40, 40).collect();
        let has = |u: u32, v: u32| mask.contains(&((v * 40 + u) as usize));
        // The two bars' far ends and the corner are in.
        assert!(has(28, 13) && has(13, 28) && has(13, 13) && has(20, 15));
        // The bay between the bars (which the convex hull fills) is out.
        assert!(!has(20, 20) && !has(22, 22) && !has(25, 20));
        let hull = crate::hull::rasterise(&crate::hull::convex_hull(&pts), 40, 40);
        assert!(hull[20 * 40 + 20] && hull[22 * 40 + 22] && hull[20 * 40 + 25]);
        // Nothing outside the L is in, and the star covers most of it: 2 · 21 · 7 − 7 · 7 = 245 pixel centres.
        let truth = 2 * 21 * 7 - 7 * 7;
        let outside = mask.iter().filter(|&&i| !(pts.contains(&[(i % 40) as f32, (i / 40) as f32]))).count();
        assert!(outside <= truth / 20, "{outside} pixels outside the L");
        assert!(mask.len() >= truth * 8 / 10, "{} of {truth} pixels", mask.len());
    }

    #[test]
    fn a_disc_of_points_gives_its_disc() {
        // Points on a circle of radius 10 about (20, 20), one per degree: the star is the disc.
        let pts: Vec<[f32; 2]> = (0..360)
            .map(|k| {
                let a = (k as f32).to_radians();
                [20.0 + 10.0 * a.cos(), 20.0 + 10.0 * a.sin()]
            })
            .collect();
        let star = Star::new([20.0, 20.0], &pts, 36);
        assert!((star.reach() - 10.0).abs() < 1e-4);
        for k in 0..100 {
            let a = k as f32 * 0.0628;
            // Between sector middles the chord of two points on the circle lies inside it by ≤ 1 − cos 5°.
            let r = star.radius_at(a);
            assert!(r <= 10.0 + 1e-4 && r >= 10.0 * (5.0f32.to_radians().cos()) - 1e-3, "{a}: {r}");
        }
        let n = star_pixels(std::slice::from_ref(&star), 40, 40).count();
        // π · 10² ≈ 314 pixel centres, give or take the rim.
        assert!((290..=330).contains(&n), "{n}");
    }

    #[test]
    fn the_union_counts_each_pixel_once_and_clips_to_the_image() {
        let ring = |c: [f32; 2]| -> Vec<[f32; 2]> {
            (0..72)
                .map(|k| (k as f32 * 5.0).to_radians())
                .map(|a| [c[0] + 6.0 * a.cos(), c[1] + 6.0 * a.sin()])
                .collect()
        };
        let a = Star::new([2.0, 2.0], &ring([2.0, 2.0]), 36);
        let b = Star::new([5.0, 2.0], &ring([5.0, 2.0]), 36);
        let both: Vec<usize> = star_pixels(&[a.clone(), b], 20, 10).collect();
        let mut sorted = both.clone();
        sorted.dedup();
        assert_eq!(sorted, both, "row-major, no repeats");
        let one = star_pixels(std::slice::from_ref(&a), 20, 10).count();
        assert!(both.len() > one && both.iter().all(|&i| i < 200));
        // A star with no points is its centre pixel; none at all is empty.
        assert_eq!(
            star_pixels(&[Star::new([3.0, 4.0], &[], 36)], 20, 10).collect::<Vec<_>>(),
            vec![4 * 20 + 3]
        );
        assert_eq!(star_pixels(&[], 20, 10).count(), 0);
    }

    #[test]
    fn the_raster_holds_exactly_the_pixels_the_stars_contain() {
        // Stars with every sector filled (ragged radii between 6 and 14 px) and one with an empty sector.
        let mut stars = Vec::new();
        for (k, c) in [[20.0f32, 18.0], [31.5, 22.25], [12.0, 30.0]].into_iter().enumerate() {
            let pts: Vec<[f32; 2]> = (0..36)
                .map(|j| {
                    let a = (j as f32 * 10.0 + 5.0).to_radians();
                    let r = 6.0 + ((j * 7 + k * 3) % 9) as f32;
                    [c[0] + r * a.cos(), c[1] + r * a.sin()]
                })
                .collect();
            let pts = if k == 2 { pts[1..].to_vec() } else { pts };
            stars.push(Star::new(c, &pts, 36));
        }
        let (w, h) = (48u32, 44u32);
        let raster: Vec<usize> = star_pixels(&stars, w, h).collect();
        let brute: Vec<usize> = (0..w * h)
            .filter(|&i| stars.iter().any(|s| s.contains((i % w) as f32, (i / w) as f32)))
            .map(|i| i as usize)
            .collect();
        assert_eq!(raster, brute);
        assert!(stars[0].surely_inside() > 5.9 && stars[2].surely_inside() == 0.0);
    }
}
