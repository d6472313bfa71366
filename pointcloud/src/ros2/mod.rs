//! ROS 2 messages for the robot, CDR-encoded with `ros2msg` schemas so that Foxglove and `ros2 bag` read them with
//! no ROS install: per frame `sensor_msgs/msg/PointCloud2` per class, a `visualization_msgs/msg/MarkerArray` of
//! centroids, normals and boxes, a `geometry_msgs/msg/PoseArray` of grasp poses, the overlay as a
//! `sensor_msgs/msg/Image` and the camera's `tf2_msgs/msg/TFMessage` ([`stream`]), recorded to MCAP
//! ([`McapRecorder`]); and the camera's own `Image` and `CameraInfo` messages read back ([`image`]), from RGB-D
//! recordings as a RealSense driver writes them ([`rgbd`]).

mod cdr;
mod geometry;
pub mod image;
mod marker;
mod pointcloud2;
mod recorder;
pub mod rgbd;
mod schemas;
pub mod stream;

pub use cdr::{CdrReader, CdrWriter};
pub use geometry::{Pose, encode_pose_array, encode_tf, grasp_pose};
pub use image::{RosImage, decode_camera_info, decode_image, encode_camera_info, encode_image};
pub use marker::{CentroidMarker, encode_marker_array};
pub use pointcloud2::{Stamp, decode_pointcloud2, encode_pointcloud2};
pub use recorder::{McapRecorder, RecorderOptions};
pub use schemas::{
    CAMERA_INFO_SCHEMA, IMAGE_SCHEMA, MARKER_ARRAY_SCHEMA, POINTCLOUD2_SCHEMA, POSE_ARRAY_SCHEMA,
    TF_MESSAGE_SCHEMA,
};
pub use stream::{
    FrameMessages, StreamMessage, StreamOptions, Topic, fixed_topics, frame_messages, frame_messages_with,
};
