//! ROS 2 messages for the robot: `sensor_msgs/msg/PointCloud2` per class and a `visualization_msgs/msg/MarkerArray`
//! of the centroids, CDR-encoded, recorded to MCAP with `ros2msg` schemas so that Foxglove and `ros2 bag` open the
//! file with no ROS install.

mod cdr;
mod marker;
mod pointcloud2;
mod recorder;
mod schemas;

pub use cdr::{CdrReader, CdrWriter};
pub use marker::{CentroidMarker, encode_marker_array};
pub use pointcloud2::{Stamp, decode_pointcloud2, encode_pointcloud2};
pub use recorder::{McapRecorder, RecorderOptions};
pub use schemas::{MARKER_ARRAY_SCHEMA, POINTCLOUD2_SCHEMA};
