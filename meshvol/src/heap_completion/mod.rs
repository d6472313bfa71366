//! The side of a heap no photo saw, completed as a height field over the ground plane. Photos taken from one
//! side (the garbage paper's 8 photos over ~180°) leave the far slope hidden behind the top; a surface made only
//! from what was seen stops at the ridge and misses a quarter or more of the volume.
//!
//! On a square grid in the ground plane around the heap: the observed height of each cell (median of the dense
//! points in it); the hidden cells filled by the smoothest surface through all observed cells — least squares
//! on the discrete Laplacian, a thin-plate fill that carries the slopes and curvature of the seen sides on
//! (solved with faer's sparse Cholesky), the grid's edge held at the ground; then clamped under the free space
//! the photos looked through: every sight line from a camera to a point it saw bounds the height of the cells it
//! passes over.

use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::ground::Plane;
use crate::heap_crop::plane_frame;

mod fill;
mod outline;

use crate::{Error, Result};
use fill::{radial_profile_fill, repose_fill, solve_fill, typical_slope};
use outline::fit_ellipse;

/// Options of [`complete_heap`].
#[derive(Debug, Clone, Copy)]
pub struct CompletionOptions {
    /// Cells along each side of the grid.
    pub grid: usize,
    /// Half the grid's side, as a multiple of the heap's equivalent radius.
    pub extent: f64,
    /// A sight line bounds the cells it crosses up to this many cells short of the point it hit.
    pub margin_cells: f64,
    /// Fewest points in a cell for its height to count as observed.
    pub min_points: usize,
    /// Fewest of its 8 neighbours that must be observed too for a cell to count as observed.
    pub min_seen_neighbours: usize,
    /// Which prior fills the hidden cells.
    pub fill: Fill,
    /// Cells lower than this share of the highest observed cell are ground (for finding the heap's foot).
    pub foot_height: f64,
    /// Unseen cells farther out than the ellipse fitted to the seen foot, scaled by 1 + this, are ground. The
    /// default, 0.2, leaves the hidden foot room to bulge past that ellipse as a dumped heap's irregular outline
    /// does; it was chosen on ten `heap` captures of 8 photos over 180° with the marker (seeds 101–110: the mean
    /// error of the completed height field, the scale taken from the true cameras, crosses zero at 0.17–0.2;
    /// 0.05 gave −4.5 %) and checked on ten others (111–120: median |error| 4.2 % at 0.05, 2.8 % at 0.2, mean
    /// −3.5 % and +0.8 %): `python3 ci/completion_check.py` over those captures' outputs gives these figures.
    pub foot_margin: f64,
}

/// The prior that fills the hidden side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fill {
    /// The smoothest surface through the observed cells (least squares on the Laplacian): carries the seen
    /// curvature on; a dome stays a dome. The default: the closest of the priors on the `heap` fixtures.
    Smooth,
    /// A pile at its angle of repose: every observed cell sheds material at the heap's typical observed slope,
    /// `h(x) = max_b (h_b − s·|x − b|)`; a cone-like flank, tends low on domes.
    Repose,
    /// The mean of the smooth and repose priors.
    Mean,
    /// The heap as a function of the elliptical radius from the seen foot's outline (piles are near
    /// symmetric about their axis): the median observed height per band of that radius, carried round to the
    /// unseen side. Falls back to `Mean` when no outline fits.
    Profile,
}

impl Default for CompletionOptions {
    fn default() -> Self {
        Self {
            grid: 128,
            extent: 2.0,
            margin_cells: 2.0,
            min_points: 3,
            min_seen_neighbours: 5,
            fill: Fill::Smooth,
            foot_height: 0.05,
            foot_margin: 0.2,
        }
    }
}

/// What [`complete_heap`] made.
#[derive(Debug, Clone, Serialize)]
pub struct Completion {
    /// Cell side (m).
    pub cell: f64,
    /// Half the grid's side (m).
    pub half_extent: f64,
    /// Cells with observed points.
    pub observed_cells: usize,
    /// Cells filled (no point seen there).
    pub filled_cells: usize,
    /// Filled cells standing above the ground (the hidden part of the heap).
    pub hidden_heap_cells: usize,
    /// Filled cells whose height the free space seen by the photos lowered.
    pub carved_cells: usize,
    /// Volume of the filled cells above the ground (height field, m³).
    pub hidden_volume: f64,
    /// The same under each prior alone: smooth, repose, profile (the last equals the mean of the first two
    /// when no outline fits).
    pub hidden_volume_priors: [f64; 3],
    /// The typical slope of the observed flanks (rise over run) that the repose prior uses.
    pub slope: f64,
    /// Cells on the seen foot of the heap the outline was fitted to.
    pub foot_cells: usize,
    /// The fitted outline's centre and semi-axes (m, in the grid's frame), when the seen foot gave one.
    pub outline: Option<[f64; 4]>,
    /// Volume of the observed cells above the ground (height field, m³): a cross-check of the surface's.
    pub observed_volume: f64,
    /// Samples of every unseen cell off the grid's edge (filled, or ground outside the outline): cell centres at their
    /// heights, in the world frame.
    #[serde(skip)]
    pub samples: Vec<Point3<f64>>,
    /// Their unit normals (from the height field's gradient, up).
    #[serde(skip)]
    pub normals: Vec<Vector3<f64>>,
}

struct Frame {
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    n: Vector3<f64>,
    origin: Vector3<f64>,
    cell: f64,
    size: usize,
    half: f64,
}

impl Frame {
    /// (column, row) as reals, and the height above the plane.
    fn local(&self, p: &Point3<f64>, plane: &Plane) -> (f64, f64, f64) {
        let d = p.coords - self.origin;
        (
            (d.dot(&self.e1) + self.half) / self.cell,
            (d.dot(&self.e2) + self.half) / self.cell,
            plane.height(p),
        )
    }

    fn index(&self, a: f64, b: f64) -> Option<usize> {
        (a >= 0.0 && b >= 0.0 && (a as usize) < self.size && (b as usize) < self.size)
            .then(|| b as usize * self.size + a as usize)
    }

    fn world(&self, i: usize, j: usize, h: f64) -> Point3<f64> {
        let (x, y) = ((i as f64 + 0.5) * self.cell - self.half, (j as f64 + 0.5) * self.cell - self.half);
        Point3::from(self.origin + self.e1 * x + self.e2 * y + self.n * h)
    }
}

/// Completes the heap around `centre` (on the ground `plane`, equivalent radius `radius`) from the dense
/// `points` and the `sight_lines` (camera centre, point it saw).
///
/// # Errors
/// [`Error::InvalidOption`] for a grid under 8 cells or a non-positive extent; [`Error::Solver`] if the fill's
/// system cannot be factored.
pub fn complete_heap(
    points: &[Point3<f64>],
    plane: &Plane,
    centre: &Point3<f64>,
    radius: f64,
    sight_lines: &[(Point3<f64>, Point3<f64>)],
    options: &CompletionOptions,
) -> Result<Completion> {
    complete_heap_within(points, plane, centre, radius, sight_lines, &[], options)
}

/// [`complete_heap`] for a heap that ends at `walls` (faces whose normal points to the heap's side, as
/// [`crate::find_wall`] gives them): cells behind a wall are no part of the heap, and the fill is free at the
/// wall (the Laplacians that would reach behind it are left out) instead of pulled down to the ground there,
/// since a heap dumped against a wall stands against it.
///
/// # Errors
/// As [`complete_heap`].
pub fn complete_heap_within(
    points: &[Point3<f64>],
    plane: &Plane,
    centre: &Point3<f64>,
    radius: f64,
    sight_lines: &[(Point3<f64>, Point3<f64>)],
    walls: &[Plane],
    options: &CompletionOptions,
) -> Result<Completion> {
    if options.grid < 8 || options.grid > 2048 {
        return Err(Error::InvalidOption { option: "grid", reason: "must be in 8..=2048 cells".into() });
    }
    if !(options.extent > 0.0 && radius > 0.0) {
        return Err(Error::InvalidOption {
            option: "extent",
            reason: "extent and radius must be positive".into(),
        });
    }
    let (e1, e2) = plane_frame(plane);
    let n = Vector3::from(plane.normal);
    let half = options.extent * radius;
    let size = options.grid;
    let f = Frame {
        e1,
        e2,
        n,
        origin: centre.coords - n * plane.height(centre),
        cell: 2.0 * half / size as f64,
        size,
        half,
    };
    let cells = size * size;
    // Observed heights: the median per cell.
    let mut heights: Vec<Vec<f32>> = vec![Vec::new(); cells];
    for p in points {
        let (a, b, h) = f.local(p, plane);
        if let Some(c) = f.index(a, b) {
            heights[c].push(h as f32);
        }
    }
    let medians: Vec<Option<f64>> = heights
        .into_iter()
        .map(|mut v| {
            (v.len() >= options.min_points.max(1)).then(|| {
                let k = v.len() / 2;
                *v.select_nth_unstable_by(k, f32::total_cmp).1 as f64
            })
        })
        .collect();
    // Cells behind a wall are no part of the heap (the caller left out what was seen there).
    let behind: Vec<bool> = (0..cells)
        .map(|c| {
            let p = f.world(c % size, c / size, 0.0);
            walls.iter().any(|w| w.height(&p) < 0.0)
        })
        .collect();
    // Speckle: a cell counts as seen only among seen neighbours (stray points in the hidden part would pin the
    // fill to themselves).
    let observed: Vec<Option<f64>> = (0..cells)
        .map(|c| {
            let (i, j) = ((c % size) as i64, (c / size) as i64);
            let seen_around = (-1i64..=1)
                .flat_map(|dj| (-1i64..=1).map(move |di| (i + di, j + dj)))
                .filter(|&(a, b)| (a, b) != (i, j) && a >= 0 && b >= 0 && a < size as i64 && b < size as i64)
                .filter(|&(a, b)| medians[b as usize * size + a as usize].is_some())
                .count();
            medians[c].filter(|_| seen_around >= options.min_seen_neighbours && !behind[c])
        })
        .collect();
    // Free space: the lowest sight line over each cell.
    let upper = sight_line_bound(&f, plane, sight_lines, options.margin_cells);
    // Unknowns: unobserved cells off the grid's edge (the edge is ground).
    let on_edge = |c: usize| {
        let (i, j) = (c % size, c / size);
        i == 0 || j == 0 || i + 1 == size || j + 1 == size
    };
    // The heap's foot where it was seen (heap cells next to seen ground), and the ellipse through it: outside,
    // unseen cells are ground.
    let top = observed.iter().flatten().fold(0.0f64, |m, &h| m.max(h));
    let foot_height = options.foot_height * top;
    let foot: Vec<(f64, f64)> = (0..cells)
        .filter(|&c| !on_edge(c) && observed[c].is_some_and(|h| h > foot_height))
        .filter(|&c| {
            [c - 1, c + 1, c - size, c + size].iter().any(|&n| observed[n].is_some_and(|h| h <= foot_height))
        })
        .map(|c| ((c % size) as f64, (c / size) as f64))
        .collect();
    let outline = fit_ellipse(&foot);
    let outside = |c: usize| {
        outline.as_ref().is_some_and(|e| e.outside((c % size) as f64, (c / size) as f64, options.foot_margin))
    };
    let known: Vec<Option<f64>> = (0..cells)
        .map(|c| observed[c].or_else(|| (on_edge(c) || outside(c) || behind[c]).then_some(0.0)))
        .collect();
    let unknown: Vec<usize> = (0..cells).filter(|&c| known[c].is_none()).collect();
    let mut slot = vec![usize::MAX; cells];
    for (k, &c) in unknown.iter().enumerate() {
        slot[c] = k;
    }
    let smooth = solve_fill(size, &known, &unknown, &slot, &behind)?;
    let slope = typical_slope(size, f.cell, &observed);
    let repose = repose_fill(size, f.cell, &observed, &unknown, slope);
    let profile: Vec<f64> = match &outline {
        Some(e) => radial_profile_fill(size, e, &observed, &unknown),
        None => smooth.iter().zip(&repose).map(|(a, b)| 0.5 * (a + b)).collect(),
    };
    let area = f.cell * f.cell;
    // Nothing hidden stands higher than the highest seen cell, nor above the free space seen over it.
    let clamp = |v: f64, c: usize| v.max(0.0).min(upper[c].max(0.0)).min(top);
    let (mut smooth_volume, mut repose_volume, mut profile_volume) = (0.0, 0.0, 0.0);
    let mut h: Vec<f64> = known.iter().map(|k| k.unwrap_or(0.0)).collect();
    let mut carved = 0;
    for (k, &c) in unknown.iter().enumerate() {
        smooth_volume += clamp(smooth[k], c) * area;
        repose_volume += clamp(repose[k], c) * area;
        profile_volume += clamp(profile[k], c) * area;
        let prior = match options.fill {
            Fill::Profile => profile[k],
            Fill::Smooth => smooth[k],
            Fill::Repose => repose[k],
            Fill::Mean => 0.5 * (smooth[k] + repose[k]),
        }
        .max(0.0);
        if prior > upper[c] {
            carved += 1;
        }
        h[c] = clamp(prior, c);
    }
    let (mut samples, mut normals) = (Vec::new(), Vec::new());
    let (mut hidden_volume, mut observed_volume, mut hidden_heap) = (0.0, 0.0, 0);
    for c in 0..cells {
        if observed[c].is_some() {
            observed_volume += h[c].max(0.0) * area;
            continue;
        }
        if on_edge(c) {
            continue;
        }
        let (i, j) = (c % size, c / size);
        hidden_volume += h[c] * area;
        if h[c] > 0.0 {
            hidden_heap += 1;
        }
        let dx = (h[c + 1] - h[c - 1]) / (2.0 * f.cell);
        let dy = (h[c + size] - h[c - size]) / (2.0 * f.cell);
        samples.push(f.world(i, j, h[c]));
        normals.push((n - e1 * dx - e2 * dy).normalize());
    }
    Ok(Completion {
        cell: f.cell,
        half_extent: half,
        observed_cells: observed.iter().filter(|o| o.is_some()).count(),
        filled_cells: unknown.len(),
        hidden_heap_cells: hidden_heap,
        carved_cells: carved,
        hidden_volume,
        hidden_volume_priors: [smooth_volume, repose_volume, profile_volume],
        slope,
        foot_cells: foot.len(),
        outline: outline.as_ref().map(|e| {
            let (a, b) = e.semi_axes();
            let to_m = |v: f64| v * f.cell;
            [to_m(e.centre.0 + 0.5) - half, to_m(e.centre.1 + 0.5) - half, to_m(a), to_m(b)]
        }),
        observed_volume,
        samples,
        normals,
    })
}

/// Per cell, the lowest height of a sight line over it (∞ where none passes).
fn sight_line_bound(
    f: &Frame,
    plane: &Plane,
    lines: &[(Point3<f64>, Point3<f64>)],
    margin_cells: f64,
) -> Vec<f64> {
    let cells = f.size * f.size;
    lines
        .par_chunks(4096)
        .map(|chunk| {
            let mut upper = vec![f64::INFINITY; cells];
            for (from, to) in chunk {
                let (a0, b0, h0) = f.local(from, plane);
                let (a1, b1, h1) = f.local(to, plane);
                let len = ((a1 - a0).powi(2) + (b1 - b0).powi(2)).sqrt();
                if len <= margin_cells {
                    continue;
                }
                let t_end = 1.0 - margin_cells / len;
                let steps = (2.0 * len).ceil() as usize;
                for s in 0..=steps {
                    let t = t_end * s as f64 / steps as f64;
                    if let Some(c) = f.index(a0 + (a1 - a0) * t, b0 + (b1 - b0) * t) {
                        let h = h0 + (h1 - h0) * t;
                        if h < upper[c] {
                            upper[c] = h;
                        }
                    }
                }
            }
            upper
        })
        .reduce(|| vec![f64::INFINITY; cells], |a, b| a.iter().zip(&b).map(|(x, y)| x.min(*y)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A heap `h(r)` of radius 1 on flat ground z = 0, sampled on a fine grid, with the part x > 0.2 hidden.
    fn half_seen(h: impl Fn(f64) -> f64) -> Vec<Point3<f64>> {
        let mut pts = Vec::new();
        let n = 300;
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (-2.5 + 5.0 * i as f64 / (n - 1) as f64, -2.5 + 5.0 * j as f64 / (n - 1) as f64);
                let r = (x * x + y * y).sqrt();
                if r < 1.15 && x > 0.2 {
                    continue;
                }
                pts.push(Point3::new(x, y, h(r).max(0.0)));
            }
        }
        pts
    }

    const PLANE: Plane = Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 };

    fn run(pts: &[Point3<f64>], fill: Fill, lines: &[(Point3<f64>, Point3<f64>)]) -> Completion {
        let options = CompletionOptions { grid: 100, fill, ..CompletionOptions::default() };
        complete_heap(pts, &PLANE, &Point3::origin(), 1.0, lines, &options).unwrap()
    }

    #[test]
    fn a_cone_is_completed_by_its_slope_and_a_dome_by_its_curvature() {
        // Cone h = 1 − r (volume π/3, slope 1): the repose prior continues it exactly.
        let cone = half_seen(|r| 1.0 - r);
        let c = run(&cone, Fill::Repose, &[]);
        let exact = std::f64::consts::PI / 3.0;
        assert!(
            (c.observed_volume / exact - 1.0).abs() > 0.2,
            "the hidden part matters: {}",
            c.observed_volume
        );
        assert!((c.slope - 1.0).abs() < 0.05, "{}", c.slope);
        let total = c.observed_volume + c.hidden_volume;
        assert!((total / exact - 1.0).abs() < 0.03, "cone {total} vs {exact}");
        // A dome meeting the ground tangentially, h = (1 − r²)² (volume π/3): the smooth prior carries its
        // curvature on.
        let dome = half_seen(|r| (1.0 - r * r).max(0.0).powi(2));
        let d = run(&dome, Fill::Smooth, &[]);
        let exact = std::f64::consts::PI / 3.0;
        let total = d.observed_volume + d.hidden_volume;
        assert!((d.observed_volume / exact - 1.0).abs() > 0.2, "the hidden part matters");
        assert!((total / exact - 1.0).abs() < 0.05, "dome {total} vs {exact}");
        // The mean lies between the priors, which it reports.
        let m = run(&dome, Fill::Mean, &[]);
        let [a, b, _] = m.hidden_volume_priors;
        assert!((m.hidden_volume - 0.5 * (a + b)).abs() < 1e-9 && a != b, "{m:?}");
        assert!(
            m.samples.len() >= m.filled_cells,
            "a sample per unseen cell: the filled ones and the ground"
        );
        assert!(m.normals.iter().all(|n| n.z > 0.0 && (n.norm() - 1.0).abs() < 1e-9));
    }

    #[test]
    fn stray_points_in_the_hidden_part_do_not_pin_the_fill() {
        // Mismatched dense points: three at one spot high over the hidden side, enough to make a cell "seen".
        let mut cone = half_seen(|r| 1.0 - r);
        cone.extend([Point3::new(0.61, -0.2, 2.5); 3]);
        let c = run(&cone, Fill::Repose, &[]);
        let exact = std::f64::consts::PI / 3.0;
        let total = c.observed_volume + c.hidden_volume;
        assert!((total / exact - 1.0).abs() < 0.03, "cone with strays {total} vs {exact}");
    }

    #[test]
    fn sight_lines_carve_the_fill() {
        let dome = half_seen(|r| 1.0 - r * r);
        let free = run(&dome, Fill::Mean, &[]);
        // Sight lines skimming at 0.2 over the hidden part lower it there.
        let lines: Vec<(Point3<f64>, Point3<f64>)> = (0..250)
            .map(|k| {
                let y = -2.5 + 0.02 * k as f64;
                (Point3::new(0.3, y, 0.2), Point3::new(2.4, y, 0.2))
            })
            .collect();
        let carved = run(&dome, Fill::Mean, &lines);
        assert!(carved.carved_cells > 0 && carved.hidden_volume < free.hidden_volume, "{carved:?}");
        assert!(carved.samples.iter().all(|p| p.z >= 0.0));
        assert!(
            carved
                .samples
                .iter()
                .filter(|p| p.x > 0.35 && p.x < 2.3 && p.y.abs() < 1.9)
                .all(|p| p.z <= 0.2 + 1e-9)
        );
    }

    #[test]
    fn a_heap_against_a_wall_is_completed_up_to_the_wall_and_not_behind_it() {
        // The dome h = 1 − r² cut by a wall along y = −0.5 (its face towards +y); the cameras on the +y side
        // saw it down to y = 0.3, and nothing behind the wall.
        let h = |x: f64, y: f64| (1.0 - x * x - y * y).max(0.0);
        let n = 300;
        let mut pts = Vec::new();
        let mut truth = 0.0;
        let step = 5.0 / (n - 1) as f64;
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (-2.5 + step * i as f64, -2.5 + step * j as f64);
                if y < -0.5 {
                    continue;
                }
                truth += h(x, y) * step * step;
                if (x * x + y * y).sqrt() < 1.15 && y < 0.3 {
                    continue;
                }
                pts.push(Point3::new(x, y, h(x, y)));
            }
        }
        let wall = Plane { normal: [0.0, 1.0, 0.0], offset: -0.5 };
        let options = CompletionOptions { grid: 100, ..CompletionOptions::default() };
        let within =
            complete_heap_within(&pts, &PLANE, &Point3::origin(), 1.0, &[], &[wall], &options).unwrap();
        let open = complete_heap(&pts, &PLANE, &Point3::origin(), 1.0, &[], &options).unwrap();
        let total = |c: &Completion| c.observed_volume + c.hidden_volume;
        // Nothing is made behind the wall.
        assert!(within.samples.iter().filter(|p| p.y < -0.52).all(|p| p.z.abs() < 1e-12));
        eprintln!(
            "truth {truth}: within {} ({} hidden, priors {:?}, outline {:?}), open {} ({} hidden, {} behind the wall)",
            total(&within),
            within.hidden_volume,
            within.hidden_volume_priors,
            within.outline,
            total(&open),
            open.hidden_volume,
            open.samples.iter().filter(|p| p.y < -0.5).map(|p| p.z).sum::<f64>() * open.cell * open.cell
        );
        let err = |c: &Completion| total(c) / truth - 1.0;
        // 58 % of this dome is hidden, and the ellipse through the seen quarter of its foot comes out 7–17 %
        // small (an algebraic fit on a short arc): −19 % with the wall, −32 % without.
        assert!(err(&within).abs() < 0.22, "{} for {truth}", total(&within));
        assert!(err(&within).abs() < err(&open).abs() - 0.1, "within {} open {}", err(&within), err(&open));
    }
}
