//! # heapscan-meshvol
//!
//! Meshes for the third paper's volume stage (§6–7): reading and writing the formats users have (PLY, OBJ, STL
//! binary and ASCII, OFF), topology checks (boundary and non-manifold edges, non-manifold vertices, orientation,
//! components, Euler characteristic, watertightness; self-intersections on a BVH), repair (merge duplicate vertices, drop degenerate and
//! duplicate faces, orient consistently, keep the largest component), and exact measures (signed volume by the
//! divergence theorem, area).
//!
//! Heap volume: an open surface closed against a given or RANSAC-fitted ground plane ([`ground`]), as the
//! example below measures a heap.
//!
//! Surface reconstruction from oriented points, our own: screened Poisson ([`poisson`]: adaptive octree,
//! trilinear B-splines, one energy over every depth solved by a cascade and conjugate gradients over the whole
//! hierarchy (faer for the blocks), crack-free marching cubes, density
//! trimming) and ball pivoting ([`ball_pivoting`]: several radii from the sample spacing, on a k-d tree).
//! [`render`] draws a mesh to an RGB picture.
//!
//! ```
//! use heapscan_meshvol::{GroundOptions, MeshReport, fit_ground, measure, volume_above};
//! use heapscan_pointcloud::TriangleMesh;
//! use heapscan_pointcloud::nalgebra::Point3;
//!
//! // A closed box: its exact volume.
//! let cube = TriangleMesh::cuboid(Point3::new(0.0, 0.0, 0.0), Point3::new(2.0, 1.0, 1.0));
//! let report: MeshReport = measure(&cube);
//! assert!(report.topology.watertight);
//! assert!((report.volume_m3.unwrap() - 2.0).abs() < 1e-12);
//!
//! // A heap as the paper measures one: an open surface (a paraboloid of radius 2 m and height 1 m on flat
//! // ground, as a 121 × 121 height field), closed against the ground plane RANSAC fits to its rim.
//! let (n, r, h) = (121usize, 2.0f64, 1.0f64);
//! let side = 2.4 * r;
//! let mut heap = TriangleMesh::default();
//! for i in 0..n {
//!     for j in 0..n {
//!         let (x, y) = ((i as f64 / (n - 1) as f64 - 0.5) * side, (j as f64 / (n - 1) as f64 - 0.5) * side);
//!         heap.vertices.push(Point3::new(x, y, (h * (1.0 - (x * x + y * y) / (r * r))).max(0.0)));
//!     }
//! }
//! for i in 0..n as u32 - 1 {
//!     for j in 0..n as u32 - 1 {
//!         let v = |a: u32, b: u32| a * n as u32 + b;
//!         heap.faces.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
//!         heap.faces.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
//!     }
//! }
//! let ground = fit_ground(&heap, &GroundOptions::default())?;
//! let exact = std::f64::consts::PI * r * r * h / 2.0;
//! assert!((volume_above(&heap, &ground) / exact - 1.0).abs() < 0.01);
//! # Ok::<(), heapscan_meshvol::Error>(())
//! ```

pub mod ball_pivoting;
pub mod distance;
pub mod ground;
pub mod heap_completion;
pub mod heap_crop;
pub mod io;
pub mod measure;
pub mod poisson;
pub mod render;
pub mod repair;
pub mod self_intersection;
pub mod surface;
pub mod topology;
pub mod wall;

pub use ball_pivoting::{BallPivotingOptions, BallPivotingResult, ball_pivoting};
pub use distance::{SurfaceDistances, distances, sample_surface};
pub use ground::{GroundOptions, Plane, fit_ground, fit_ground_to_points, volume_above};
pub use heap_completion::{Completion, CompletionOptions, complete_heap, complete_heap_within};
pub use heap_crop::{Coverage, HeapCrop, HeapCropOptions, bootstrap_ground_volumes, coverage, crop_heap};
pub use measure::{MeshReport, measure};
pub use poisson::{Boundary, PoissonOptions, PoissonResult, poisson};
pub use render::{RenderOptions, Rendering, render};
pub use repair::{RepairOptions, RepairReport, remove_unused_vertices, repair};
pub use self_intersection::{SelfIntersections, self_intersections};
pub use surface::{SurfaceMethod, reconstruct_surface};
pub use topology::{Topology, topology};
pub use wall::{Wall, WallOptions, find_wall};

use std::path::PathBuf;

/// Everything that can go wrong in `heapscan-meshvol`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A data-model error (file reading, inconsistent input).
    #[error(transparent)]
    PointCloud(#[from] heapscan_pointcloud::Error),
    /// A mesh file's content is not what its format says.
    #[error("{path}: {reason}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An option out of its range.
    #[error("option {option}: {reason}")]
    InvalidOption {
        /// The option's name.
        option: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Input data that an algorithm cannot work with.
    #[error("{reason}")]
    Input {
        /// What is wrong.
        reason: String,
    },
    /// A linear solve that failed.
    #[error("solver: {reason}")]
    Solver {
        /// What failed.
        reason: String,
    },
}

/// Checks oriented samples for a reconstruction (`method` names it in messages): at least `min` points, one
/// finite non-zero normal per point.
pub(crate) fn check_oriented(
    points: &[heapscan_pointcloud::nalgebra::Point3<f32>],
    normals: &[heapscan_pointcloud::nalgebra::Vector3<f32>],
    min: usize,
    method: &str,
) -> Result<()> {
    let input = |reason: String| Err(Error::Input { reason });
    if points.len() < min {
        return input(format!("{} points; {method} needs at least {min}", points.len()));
    }
    if normals.len() != points.len() {
        return input(format!("{} points but {} normals", points.len(), normals.len()));
    }
    if let Some(i) = normals.iter().position(|n| n.iter().any(|c| !c.is_finite()) || n.norm() <= 1e-12) {
        return input(format!("normal {i} is zero or not finite"));
    }
    Ok(())
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
