//! Ball pivoting (Bernardini et al. 1999), our own.
//!
//! A ball of radius ρ rests on three samples without holding any other (a seed triangle) and pivots about each
//! edge of the front until it touches a new sample: the touched sample and the edge make the next triangle.
//! Edges where the ball touches nothing become boundary; with several radii, each larger ball pivots again over
//! the boundary edges of the smaller ones and seeds the samples still unused. Normals decide the ball's side
//! and orient the triangles, so the mesh faces the way the normals point.
//!
//! At the end, the small holes are closed (`close_holes_max_edges`): a hole of three edges with its triangle (its
//! ball holds a fourth sample, so no pivot makes it; on clean samples of a smooth surface these are the only holes
//! left), slivers at sharp edges and corners by clipping ears, after taking out a face folded over the hole.
//!
//! A sample seeds only away from the mesh (none of its nearest samples within ρ is meshed): noise leaves samples
//! just under the surface that no ball reaches, and a seed among them would start a second sheet.
//!
//! The neighbourhoods (every sample within 2ρ of a sample: all that a pivot or an emptiness test can touch) are
//! found for the first ball all at once on a grid of cubes, for larger balls on a k-d tree when first needed.
//! Where a pivoting ball lands depends on the samples alone, so the front is worked in generations: the landings
//! of all its edges shared out among a team of threads that stays awake between generations (`team`), then the
//! faces added one by one in the order a single front would add them (the same mesh on any number of threads). A pivot looks only at the
//! samples within ρ of the circle the ball's centre runs on, and finds where the ball touches each in closed
//! form on that circle (`landing`).

mod front;
mod geometry;
mod landing;
mod neighbourhoods;
mod team;

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::KnnIndex;
use rayon::prelude::*;

use crate::{Error, Result};

/// Nearest samples kept per sample: a sample seeds only if none of these within the ball's radius is meshed.
const NEAREST: usize = 8;

/// Options of [`ball_pivoting`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BallPivotingOptions {
    /// Ball radii (m), used in increasing order; empty (the default) chooses them from the mean
    /// nearest-neighbour spacing `s` as `auto_radius_factors × s`.
    pub radii: Vec<f64>,
    /// Multiples of the mean spacing used when `radii` is empty (default 3 and 6: a first ball smaller than the gaps of a noisy cloud leaves holes that larger balls cannot close).
    pub auto_radius_factors: Vec<f64>,
    /// A triangle is refused when its normal and a corner's sample normal are further apart than this
    /// (degrees, default 90: they only have to face the same way).
    pub max_normal_angle_deg: f64,
    /// Close the holes of at most this many boundary edges left at the end (default 6; 0 or 1 or 2: none): those
    /// of three edges are triangles whose ball holds a fourth sample, so no pivot makes them, and they are what
    /// keeps clean samples of a smooth surface from closing; at sharp edges and corners, which the ball cannot
    /// roll over, the holes are slivers of three to six edges.
    pub close_holes_max_edges: usize,
}

impl Default for BallPivotingOptions {
    fn default() -> Self {
        Self {
            radii: Vec::new(),
            auto_radius_factors: vec![3.0, 6.0],
            max_normal_angle_deg: 90.0,
            close_holes_max_edges: 6,
        }
    }
}

impl BallPivotingOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a radius or factor that is not positive and finite, none at all, or an
    /// angle outside (0, 180].
    pub fn validate(&self) -> Result<()> {
        let positive = |v: &[f64]| v.iter().all(|r| *r > 0.0 && r.is_finite());
        if !positive(&self.radii) {
            return Err(Error::InvalidOption {
                option: "radii",
                reason: format!("{:?} must be positive", self.radii),
            });
        }
        if self.radii.is_empty()
            && (self.auto_radius_factors.is_empty() || !positive(&self.auto_radius_factors))
        {
            return Err(Error::InvalidOption {
                option: "auto_radius_factors",
                reason: format!("{:?} must be positive and not empty", self.auto_radius_factors),
            });
        }
        if !(self.max_normal_angle_deg > 0.0 && self.max_normal_angle_deg <= 180.0) {
            return Err(Error::InvalidOption {
                option: "max_normal_angle_deg",
                reason: format!("{} is outside (0, 180]", self.max_normal_angle_deg),
            });
        }
        Ok(())
    }
}

/// One radius's share of the work.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RadiusReport {
    /// Ball radius (m).
    pub radius: f64,
    /// Seed triangles found.
    pub seeds: usize,
    /// Triangles added with this radius.
    pub faces: usize,
}

/// What [`ball_pivoting`] returns.
#[derive(Debug, Clone)]
pub struct BallPivotingResult {
    /// The mesh over the input samples (every sample is a vertex; unused ones are isolated).
    pub mesh: TriangleMesh,
    /// The mean nearest-neighbour spacing (m).
    pub mean_spacing: f64,
    /// Per radius, in the order used.
    pub radii: Vec<RadiusReport>,
    /// Samples that no triangle uses.
    pub unused_points: usize,
    /// Front edges no ball could close.
    pub boundary_edges: usize,
    /// Holes closed at the end (`close_holes_max_edges`).
    pub closed_holes: usize,
}

/// Meshes oriented samples by ball pivoting.
///
/// # Errors
/// [`Error::InvalidOption`] for bad options; [`Error::Input`] for fewer than 3 samples, a normal per sample
/// missing, or zero / non-finite normals.
pub fn ball_pivoting(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    options: &BallPivotingOptions,
) -> Result<BallPivotingResult> {
    options.validate()?;
    crate::check_oriented(points, normals, 3, "ball pivoting")?;
    let input = |reason: String| Err(Error::Input { reason });
    let index = KnnIndex::new(points)?;
    let spacing_of = |p: &Point3<f32>| index.nearest(p, 2).get(1).map_or(0.0, |n| f64::from(n.dist2).sqrt());
    let mean = |spacings: Vec<f64>| spacings.iter().sum::<f64>() / spacings.len() as f64;
    // Radii from the spacing need it first; given radii let it come from the first ball's neighbourhoods.
    let auto_spacing = options.radii.is_empty().then(|| mean(points.par_iter().map(spacing_of).collect()));
    let mut radii: Vec<f64> = match auto_spacing {
        Some(spacing) => options.auto_radius_factors.iter().map(|f| f * spacing).collect(),
        None => options.radii.clone(),
    };
    radii.sort_by(f64::total_cmp);
    radii.dedup();
    if !(radii.first().is_some_and(|r| *r > 0.0)) {
        return input("the samples have no spacing (all at one position?)".into());
    }

    let positions: Vec<Point3<f64>> = points.iter().map(|p| p.cast::<f64>()).collect();
    let unit_normals: Vec<Vector3<f64>> = normals.iter().map(|n| n.cast::<f64>().normalize()).collect();
    let nearest =
        neighbourhoods::Neighbourhoods::new(&index, points, neighbourhoods::Around::Nearest(NEAREST));
    let mut mesher = front::Mesher::new(
        &positions,
        &unit_normals,
        &nearest,
        options.max_normal_angle_deg.to_radians().cos(),
    );
    let mut reports = Vec::with_capacity(radii.len());
    let mut first_neighbourhoods = None;
    for &rho in &radii {
        if !mesher.has_work() {
            reports.push(RadiusReport { radius: rho, seeds: 0, faces: 0 });
            continue;
        }
        let neighbourhoods = neighbourhoods::Neighbourhoods::new(
            &index,
            points,
            neighbourhoods::Around::Within(2.0 * rho as f32),
        );
        // The first ball works on nearly every sample; larger ones only where it left holes.
        if first_neighbourhoods.is_none() {
            neighbourhoods.find_all();
        }
        let before = mesher.face_count();
        let seeds = mesher.run(rho, &neighbourhoods);
        reports.push(RadiusReport { radius: rho, seeds, faces: mesher.face_count() - before });
        first_neighbourhoods.get_or_insert(neighbourhoods);
    }
    // Every sample within 2ρ is in a neighbourhood list, so its nearest other sample is the true nearest.
    let mean_spacing = auto_spacing.unwrap_or_else(|| {
        let found = first_neighbourhoods.as_ref();
        mean(
            (0..points.len() as u32)
                .into_par_iter()
                .map(|i| {
                    found
                        .and_then(|n| n.nearest_distance(i))
                        .unwrap_or_else(|| spacing_of(&points[i as usize]))
                })
                .collect(),
        )
    });
    let closed_holes = mesher.close_small_holes(options.close_holes_max_edges);
    let (faces, unused_points, boundary_edges) = mesher.finish();
    Ok(BallPivotingResult {
        mesh: TriangleMesh { vertices: positions, faces },
        mean_spacing,
        radii: reports,
        unused_points,
        boundary_edges,
        closed_holes,
    })
}
