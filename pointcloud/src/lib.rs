//! # heapscan-pointcloud
//!
//! The data model that every heapscan stage shares, and the file formats that users already have tools for:
//!
//! - [`CameraIntrinsics`] (pinhole + Brown–Conrady [`Distortion`]), read and written as ROS `camera_info` YAML and
//!   Open3D pinhole JSON;
//! - [`DepthImage`]: depth along z in metres; 16-bit PNG on disk with a configurable depth scale
//!   (1000 = millimetres by default); 0, NaN and depths past a truncation distance are invalid, never points;
//! - [`Mask`] (one instance, a bit per pixel) and [`LabelImage`] (16-bit instance ids, 0 = background);
//! - [`PointCloud`] (f32 positions, optional colours, normals, labels, organized or not) with PLY (ASCII and
//!   binary) and PCD (ASCII and binary) files that Open3D, PCL, CloudCompare and MeshLab read;
//! - [`TriangleMesh`] with PLY files, signed volume and area;
//! - COCO instance annotations with RLE masks ([`coco`], [`rle`]) and the COLMAP text model ([`colmap`]).
//!
//! Conventions: camera frame x right, y down, z forward (OpenCV); pixel (u, v) is column u, row v with pixel
//! centres at integer coordinates; world poses are world-to-camera (`cam_from_world`), as COLMAP stores them.
//! f32 for images and clouds, f64 for cameras, poses and meshes. Every reader names the file and the fault when
//! the input is malformed, and every writer writes a temporary file and renames it into place.
//!
//! ```
//! use heapscan_pointcloud::{CameraIntrinsics, DepthImage};
//!
//! let cam = CameraIntrinsics::pinhole(4, 3, 2.0, 2.0, 1.5, 1.0);
//! let depth = DepthImage::from_metres(4, 3, vec![0.5; 12]).unwrap();
//! let p = cam.unproject(3.0, 2.0, depth.get(3, 2).unwrap() as f64);
//! assert_eq!((p.x, p.y, p.z), (0.375, 0.25, 0.5));
//! ```

pub mod bvh;
pub mod camera;
pub mod camera_io;
pub mod cloud;
pub mod coco;
pub mod coco_eval;
pub mod colmap;
pub mod color;
pub mod depth;
pub mod draw;
pub mod error;
pub mod extract;
pub mod frames;
pub mod geo;
pub mod io;
pub mod mask;
pub mod mesh;
pub mod ops;
pub mod parallel;
pub mod rle;
pub mod ros2;
pub mod simd_state;

pub use camera::{CameraIntrinsics, Distortion};
pub use cloud::{CloudFormat, PointCloud};
pub use color::ColorImage;
pub use depth::{DEFAULT_DEPTH_SCALE, DepthEncoding, DepthImage, DepthPngOptions};
pub use error::{Error, Result};
pub use io::ply::PlyEncoding;
pub use mask::{LabelImage, Mask, PixelBox};
pub use mesh::TriangleMesh;

/// Geometry types used across the workspace.
pub use nalgebra;
