//! Cloud operations: nearest neighbours, normals, voxel and Poisson-disk downsampling, outlier removal.

pub mod knn;
pub mod normals;
pub mod outliers;
pub mod poisson_disk;
pub mod ransac_plane;
pub mod voxel;

pub use knn::{KnnIndex, Neighbour};
pub use normals::{NormalOptions, NormalOrientation, estimate_normals, plane_fit, plane_normal};
pub use outliers::{OutlierOptions, remove_statistical_outliers, statistical_outlier_indices};
pub use poisson_disk::{PoissonDiskOptions, poisson_disk_indices, poisson_disk_subsample};
pub use ransac_plane::{NormalNear, PlaneFit, ransac_plane, ransac_plane_near};
pub use voxel::voxel_downsample;
