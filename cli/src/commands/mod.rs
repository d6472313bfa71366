//! One module per subcommand.

pub mod cloud;
pub mod cloud_ops;
pub mod convert;
pub mod demo;
pub mod dense;
pub mod detect;
pub mod detect_train;
pub mod extract;
pub mod fixtures;
pub mod geodesic;
pub mod heap_region;
pub mod info;
pub mod measure;
pub mod mesh;
pub mod sfm;
pub mod volume;
