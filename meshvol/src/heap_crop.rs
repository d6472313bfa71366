//! The heap in a cloud of a heap and the ground around it (a dense reconstruction from photos): the ground plane
//! by RANSAC, the heap's footprint as the connected region of points standing above it (the one under a hint
//! such as where the cameras look, otherwise the largest), the cloud cropped to the footprint and a ring of
//! ground around it, the plane refitted to that ring; then the ground fit's uncertainty by bootstrap, and
//! where around the heap the photos leave a gap.

use std::collections::VecDeque;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::plane_fit;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::ground::{GroundOptions, Plane, fit_ground_to_points, volume_above};
use crate::{Error, Result};

/// Options of [`crop_heap`].
#[derive(Debug, Clone, Copy)]
pub struct HeapCropOptions {
    /// The first ground fit over the whole cloud.
    pub ground: GroundOptions,
    /// Points higher than this above the ground belong to something standing on it, as a multiple of the
    /// RANSAC inlier distance.
    pub min_height_factor: f64,
    /// Side of the footprint grid's cells as a fraction of the cloud's bounding-box diagonal.
    pub cell_rel: f64,
    /// Width of the ring of ground kept around the footprint, as a share of the heap's equivalent radius.
    pub ring: f64,
    /// Fewest points in a footprint cell for it to count (isolated outliers do not make a heap).
    pub min_cell_points: usize,
    /// Fewest points above the ground in a connected region for it to be a heap: a few stray points that dense
    /// stereo matched wrongly, even in one cell, are not one.
    pub min_heap_points: usize,
}

impl Default for HeapCropOptions {
    fn default() -> Self {
        Self {
            ground: GroundOptions::default(),
            min_height_factor: 3.0,
            cell_rel: 0.01,
            ring: 0.3,
            min_cell_points: 2,
            min_heap_points: 20,
        }
    }
}

/// What [`crop_heap`] found.
#[derive(Debug, Clone, Serialize)]
pub struct HeapCrop {
    /// The ground plane refitted to the ring around the heap, normal up.
    pub plane: Plane,
    /// Indices of the points kept: the heap and the ring of ground around it.
    #[serde(skip)]
    pub keep: Vec<usize>,
    /// Indices of the ring's points on the ground (within the inlier distance): what the plane was refitted to.
    #[serde(skip)]
    pub ground: Vec<usize>,
    /// Points above the ground inside the footprint.
    pub heap_points: usize,
    /// The footprint's centroid on the ground plane.
    pub centre: [f64; 3],
    /// Footprint area (m², in the cloud's units squared).
    pub footprint_area: f64,
    /// Radius of the disc of the same area.
    pub equivalent_radius: f64,
    /// Highest point above the ground.
    pub max_height: f64,
    /// The footprint's outline: centres of its boundary cells on the plane, in angular order around the centre.
    pub outline: Vec<[f64; 3]>,
    /// RANSAC inlier distance used.
    pub inlier_distance: f64,
}

/// An orthonormal frame (e1, e2) of the plane.
pub fn plane_frame(plane: &Plane) -> (Vector3<f64>, Vector3<f64>) {
    let n = Vector3::from(plane.normal);
    let e1 = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = (e1 - n * n.dot(&e1)).normalize();
    (e1, n.cross(&e1))
}

struct Grid {
    origin: (f64, f64),
    cell: f64,
    nx: usize,
    ny: usize,
}

impl Grid {
    fn index(&self, a: f64, b: f64) -> Option<usize> {
        let (i, j) = ((a - self.origin.0) / self.cell, (b - self.origin.1) / self.cell);
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }

    fn neighbours(&self, c: usize) -> impl Iterator<Item = usize> + '_ {
        let (i, j) = ((c % self.nx) as i64, (c / self.nx) as i64);
        (-1i64..=1)
            .flat_map(move |dj| (-1i64..=1).map(move |di| (i + di, j + dj)))
            .filter(move |&(a, b)| {
                a >= 0 && b >= 0 && (a as usize) < self.nx && (b as usize) < self.ny && (a, b) != (i, j)
            })
            .map(move |(a, b)| b as usize * self.nx + a as usize)
    }
}

/// Finds the heap in `points`; `hint` (e.g. where the cameras' axes meet) picks the footprint under it.
///
/// # Errors
/// [`Error::Input`] when no ground plane is found or nothing stands on it.
pub fn crop_heap(
    points: &[Point3<f64>],
    hint: Option<Point3<f64>>,
    options: &HeapCropOptions,
) -> Result<HeapCrop> {
    if points.len() < 10 {
        return Err(Error::Input { reason: format!("{} points; a heap needs a cloud", points.len()) });
    }
    let first = fit_ground_to_points(points, &options.ground)?;
    let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let diag = (hi - lo).norm();
    let inlier = options.ground.threshold_rel * diag;
    let (e1, e2) = plane_frame(&first);
    let planar: Vec<(f64, f64)> = points.iter().map(|p| (p.coords.dot(&e1), p.coords.dot(&e2))).collect();
    let (a0, a1) =
        planar.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| (l.min(p.0), h.max(p.0)));
    let (b0, b1) =
        planar.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| (l.min(p.1), h.max(p.1)));
    let cell = (options.cell_rel * diag).max(1e-9);
    let grid = Grid {
        origin: (a0, b0),
        cell,
        nx: ((a1 - a0) / cell) as usize + 1,
        ny: ((b1 - b0) / cell) as usize + 1,
    };
    let min_height = options.min_height_factor * inlier;
    let mut count = vec![0usize; grid.nx * grid.ny];
    let cell_of: Vec<Option<usize>> = planar.iter().map(|&(a, b)| grid.index(a, b)).collect();
    for (p, c) in points.iter().zip(&cell_of) {
        if let Some(c) = c
            && first.height(p) > min_height
        {
            count[*c] += 1;
        }
    }
    let occupied: Vec<bool> = count.iter().map(|&k| k >= options.min_cell_points).collect();
    // Connected regions of occupied cells.
    let mut region = vec![usize::MAX; occupied.len()];
    let mut sizes = Vec::new();
    for start in 0..occupied.len() {
        if !occupied[start] || region[start] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        let mut queue = VecDeque::from([start]);
        region[start] = id;
        let mut size = 0;
        while let Some(c) = queue.pop_front() {
            size += count[c];
            for n in grid.neighbours(c) {
                if occupied[n] && region[n] == usize::MAX {
                    region[n] = id;
                    queue.push_back(n);
                }
            }
        }
        sizes.push(size);
    }
    let largest = (0..sizes.len()).max_by_key(|&r| sizes[r]);
    let Some(largest) = largest.filter(|&r| sizes[r] >= options.min_heap_points) else {
        let stray = largest.map_or(0, |r| sizes[r]);
        let why = if stray == 0 {
            String::new()
        } else {
            format!(
                " (at most {stray} stray points together, under the {} a heap needs)",
                options.min_heap_points
            )
        };
        return Err(Error::Input {
            reason: format!("nothing stands above the ground plane: no heap in the cloud{why}"),
        });
    };
    let chosen = hint
        .and_then(|h| {
            let (ha, hb) = (h.coords.dot(&e1), h.coords.dot(&e2));
            // The region nearest the hint, among those at least a tenth of the largest.
            (0..occupied.len())
                .filter(|&c| {
                    region[c] != usize::MAX
                        && sizes[region[c]] >= options.min_heap_points
                        && sizes[region[c]] * 10 >= sizes[largest]
                })
                .min_by(|&x, &y| {
                    let d = |c: usize| {
                        let (ca, cb) = cell_centre(&grid, c);
                        (ca - ha).powi(2) + (cb - hb).powi(2)
                    };
                    d(x).total_cmp(&d(y))
                })
                .map(|c| region[c])
        })
        .unwrap_or(largest);
    // The footprint: the chosen region with its holes filled (cells the outside cannot reach).
    let mut outside = vec![false; occupied.len()];
    let mut queue: VecDeque<usize> = (0..occupied.len())
        .filter(|&c| {
            let (i, j) = (c % grid.nx, c / grid.nx);
            (i == 0 || j == 0 || i + 1 == grid.nx || j + 1 == grid.ny) && region[c] != chosen
        })
        .collect();
    for &c in &queue {
        outside[c] = true;
    }
    while let Some(c) = queue.pop_front() {
        for n in grid.neighbours(c) {
            if !outside[n] && region[n] != chosen {
                outside[n] = true;
                queue.push_back(n);
            }
        }
    }
    let footprint: Vec<bool> = outside.iter().map(|o| !o).collect();
    let cells = footprint.iter().filter(|&&f| f).count();
    let footprint_area = cells as f64 * cell * cell;
    let equivalent_radius = (footprint_area / std::f64::consts::PI).sqrt();
    // Distance (in cells) from the footprint out to the ring's width: a breadth-first sweep that carries each
    // cell's nearest footprint cell along (Danielsson's propagation, close to Euclidean).
    let ring_cells = options.ring * equivalent_radius / cell;
    let mut dist = vec![usize::MAX; footprint.len()];
    let mut source = vec![usize::MAX; footprint.len()];
    let mut queue: VecDeque<usize> = (0..footprint.len()).filter(|&c| footprint[c]).collect();
    for &c in &queue {
        dist[c] = 0;
        source[c] = c;
    }
    let cells_apart = |a: usize, b: usize| {
        let (ai, aj, bi, bj) =
            ((a % grid.nx) as f64, (a / grid.nx) as f64, (b % grid.nx) as f64, (b / grid.nx) as f64);
        ((ai - bi).powi(2) + (aj - bj).powi(2)).sqrt()
    };
    while let Some(c) = queue.pop_front() {
        for n in grid.neighbours(c) {
            if dist[n] == usize::MAX {
                let d = cells_apart(n, source[c]);
                if d <= ring_cells {
                    dist[n] = d.ceil() as usize;
                    source[n] = source[c];
                    queue.push_back(n);
                }
            }
        }
    }
    // The ground ring leaves out the two cells next to the footprint (the heap's foot).
    let in_ring = |c: usize| dist[c] != usize::MAX && dist[c] > 2;
    let ring_ground: Vec<usize> = (0..points.len())
        .filter(|&i| cell_of[i].is_some_and(in_ring) && first.height(&points[i]).abs() <= inlier)
        .collect();
    // The local ground: least squares on the ring, oriented as the first fit.
    let plane = match plane_fit(ring_ground.iter().map(|&i| points[i])) {
        Some((n, centroid, _)) if ring_ground.len() >= 10 => {
            let n = if n.dot(&Vector3::from(first.normal)) < 0.0 { -n } else { n };
            Plane { normal: n.into(), offset: n.dot(&centroid.coords) }
        }
        _ => first,
    };
    let keep: Vec<usize> =
        (0..points.len()).filter(|&i| cell_of[i].is_some_and(|c| dist[c] != usize::MAX)).collect();
    let mut heap_points = 0;
    let mut max_height = 0.0f64;
    let mut centroid = Vector3::zeros();
    let n = Vector3::from(plane.normal);
    for &i in &keep {
        let h = plane.height(&points[i]);
        if cell_of[i].is_some_and(|c| footprint[c]) && h > min_height {
            heap_points += 1;
            max_height = max_height.max(h);
            centroid += points[i].coords - n * h;
        }
    }
    let centre = if heap_points > 0 { centroid / heap_points as f64 } else { Vector3::zeros() };
    let outline = outline(&grid, &footprint, &plane, (&e1, &e2), &first, &centre);
    Ok(HeapCrop {
        plane,
        keep,
        ground: ring_ground,
        heap_points,
        centre: centre.into(),
        footprint_area,
        equivalent_radius,
        max_height,
        outline,
        inlier_distance: inlier,
    })
}

fn cell_centre(grid: &Grid, c: usize) -> (f64, f64) {
    (
        grid.origin.0 + ((c % grid.nx) as f64 + 0.5) * grid.cell,
        grid.origin.1 + ((c / grid.nx) as f64 + 0.5) * grid.cell,
    )
}

/// Boundary cells of the footprint as points on `plane`, sorted by angle around `centre`.
fn outline(
    grid: &Grid,
    footprint: &[bool],
    plane: &Plane,
    frame: (&Vector3<f64>, &Vector3<f64>),
    first: &Plane,
    centre: &Vector3<f64>,
) -> Vec<[f64; 3]> {
    let (e1, e2) = frame;
    let n0 = Vector3::from(first.normal);
    let mut pts: Vec<Vector3<f64>> = (0..footprint.len())
        .filter(|&c| {
            footprint[c] && grid.neighbours(c).count() == 8 && grid.neighbours(c).any(|n| !footprint[n])
        })
        .map(|c| {
            let (a, b) = cell_centre(grid, c);
            let p = e1 * a + e2 * b + n0 * first.offset;
            p - Vector3::from(plane.normal) * plane.height(&Point3::from(p))
        })
        .collect();
    let (u1, u2) = plane_frame(plane);
    let angle = |p: &Vector3<f64>| (p - centre).dot(&u2).atan2((p - centre).dot(&u1));
    pts.sort_by(|a, b| angle(a).total_cmp(&angle(b)));
    pts.into_iter().map(Into::into).collect()
}

/// Volumes of `mesh` above planes refitted to bootstrap resamples of the ground points (`ground` indices into
/// `points`), `rounds` of them, seeded; the spread of these is the ground fit's share of the uncertainty.
pub fn bootstrap_ground_volumes(
    mesh: &TriangleMesh,
    points: &[Point3<f64>],
    ground: &[usize],
    plane: &Plane,
    rounds: usize,
    seed: u64,
) -> Vec<f64> {
    if ground.len() < 3 {
        return Vec::new();
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let up = Vector3::from(plane.normal);
    (0..rounds)
        .filter_map(|_| {
            let sample: Vec<Point3<f64>> =
                (0..ground.len()).map(|_| points[ground[rng.random_range(0..ground.len())]]).collect();
            let (n, c, _) = plane_fit(sample.into_iter())?;
            let n = if n.dot(&up) < 0.0 { -n } else { n };
            Some(volume_above(mesh, &Plane { normal: n.into(), offset: n.dot(&c.coords) }))
        })
        .collect()
}

/// How the photos surround the heap: camera azimuths around `centre` on the ground plane.
#[derive(Debug, Clone, Serialize)]
pub struct Coverage {
    /// Azimuth of each camera (degrees, in the plane's frame), in the order given.
    pub azimuths_deg: Vec<f64>,
    /// Largest angle around the heap with no photo (degrees).
    pub largest_gap_deg: f64,
    /// The middle of that gap (degrees): where a photo would help most.
    pub gap_centre_deg: f64,
    /// The two cameras (indices in the order given) either side of the gap.
    pub gap_between: [usize; 2],
}

/// Camera azimuths around the heap and the largest gap between them.
pub fn coverage(centres: &[Point3<f64>], plane: &Plane, centre: &Point3<f64>) -> Option<Coverage> {
    if centres.is_empty() {
        return None;
    }
    let (e1, e2) = plane_frame(plane);
    let az: Vec<f64> = centres
        .iter()
        .map(|c| {
            let d = c - centre;
            d.dot(&e2).atan2(d.dot(&e1)).to_degrees().rem_euclid(360.0)
        })
        .collect();
    let mut order: Vec<usize> = (0..az.len()).collect();
    order.sort_by(|&a, &b| az[a].total_cmp(&az[b]));
    let mut best = (360.0, order[0], order[0]);
    if order.len() > 1 {
        best = (0.0, order[0], order[0]);
        for k in 0..order.len() {
            let (a, b) = (order[k], order[(k + 1) % order.len()]);
            let gap = (az[b] - az[a]).rem_euclid(360.0);
            let gap = if k + 1 == order.len() && gap == 0.0 { 360.0 } else { gap };
            if gap > best.0 {
                best = (gap, a, b);
            }
        }
    }
    let (gap, a, b) = best;
    Some(Coverage {
        azimuths_deg: az.clone(),
        largest_gap_deg: gap,
        gap_centre_deg: (az[a] + gap / 2.0).rem_euclid(360.0),
        gap_between: [a, b],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cone of radius 1 and height 1 on a flat ground of 6 × 6, sampled on a grid, with a small box standing
    /// apart.
    fn scene() -> Vec<Point3<f64>> {
        let mut pts = Vec::new();
        let n = 240;
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (-3.0 + 6.0 * i as f64 / (n - 1) as f64, -3.0 + 6.0 * j as f64 / (n - 1) as f64);
                let r = (x * x + y * y).sqrt();
                let mut z = (1.0 - r).max(0.0);
                if (x - 2.2).abs() < 0.4 && (y - 2.2).abs() < 0.4 {
                    z = 0.3;
                }
                pts.push(Point3::new(x, y, z + 2.0));
            }
        }
        pts
    }

    #[test]
    fn the_cone_is_found_cropped_and_its_ground_refitted() {
        let pts = scene();
        let crop = crop_heap(&pts, Some(Point3::new(0.1, 0.0, 2.5)), &HeapCropOptions::default()).unwrap();
        assert!(
            (crop.plane.normal[2] - 1.0).abs() < 1e-9 && (crop.plane.offset - 2.0).abs() < 1e-6,
            "{:?}",
            crop.plane
        );
        // Footprint ≈ the unit disc (grid cells of 0.085 make it coarse).
        assert!((crop.equivalent_radius - 1.0).abs() < 0.1, "{}", crop.equivalent_radius);
        assert!((crop.max_height - 1.0).abs() < 0.02);
        assert!(
            crop.centre[0].abs() < 0.05 && crop.centre[1].abs() < 0.05 && (crop.centre[2] - 2.0).abs() < 1e-9
        );
        // The box stands apart: not kept; the ring reaches ~1.3 from the centre, not the corners.
        let kept: Vec<&Point3<f64>> = crop.keep.iter().map(|&i| &pts[i]).collect();
        assert!(kept.iter().all(|p| (p.x * p.x + p.y * p.y).sqrt() < 1.6), "the crop stays near the cone");
        assert!(kept.iter().any(|p| (p.x * p.x + p.y * p.y).sqrt() > 1.2), "with a ring of ground");
        // With the hint over the box, the box is chosen instead.
        let other = crop_heap(&pts, Some(Point3::new(2.2, 2.2, 2.0)), &HeapCropOptions::default()).unwrap();
        assert!(other.centre[0] > 1.9 && other.max_height < 0.35, "{:?}", other.centre);
        // Flat ground only: no heap.
        let mut flat: Vec<Point3<f64>> = pts.iter().map(|p| Point3::new(p.x, p.y, 2.0)).collect();
        assert!(crop_heap(&flat, None, &HeapCropOptions::default()).is_err());
        // Two stray points high above it, in one cell: still no heap, and the error says why.
        flat.extend([Point3::new(1.0, 1.0, 3.4), Point3::new(1.001, 1.0, 3.4)]);
        let e = crop_heap(&flat, None, &HeapCropOptions::default()).unwrap_err().to_string();
        assert!(e.contains("2 stray points"), "{e}");
        let one_cell = HeapCropOptions { min_heap_points: 2, ..HeapCropOptions::default() };
        assert!(crop_heap(&flat, None, &one_cell).is_ok(), "two points make a heap when allowed to");
    }

    #[test]
    fn coverage_finds_the_missing_side() {
        let plane = Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 };
        // Cameras from 0° to 180° every 30°: the gap is the other half, centred at 270°.
        let cams: Vec<Point3<f64>> = (0..7)
            .map(|k| {
                let a = (30.0 * k as f64).to_radians();
                Point3::new(5.0 * a.cos(), 5.0 * a.sin(), 1.5)
            })
            .collect();
        let c = coverage(&cams, &plane, &Point3::origin()).unwrap();
        assert!((c.largest_gap_deg - 180.0).abs() < 1e-9, "{c:?}");
        assert!((c.gap_centre_deg - 270.0).abs() < 1e-9, "{c:?}");
        assert_eq!(c.gap_between, [6, 0]);
    }
}
