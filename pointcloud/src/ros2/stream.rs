//! One frame of the robot stream as ROS 2 messages, the same for a live WebSocket and an MCAP recording:
//!
//! | topic | type | what |
//! | --- | --- | --- |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | the camera's frame in the parent frame |
//! | `/pointcloud_<class id>` | `sensor_msgs/msg/PointCloud2` | the class's points (the food paper's naming) |
//! | `/centroids` | `visualization_msgs/msg/MarkerArray` | centroids, normals and oriented boxes |
//! | `/grasp_poses` | `geometry_msgs/msg/PoseArray` | one grasp pose per instance ([`grasp_pose`]) |
//! | `/overlay` | `sensor_msgs/msg/Image` | the colour frame with the instances tinted by class (`rgb8`) |

use nalgebra::Isometry3;

use crate::color::ColorImage;
use crate::draw::Canvas;
use crate::extract::{FrameExtraction, class_colour};
use crate::ros2::geometry::{Pose, encode_pose_array, encode_tf, grasp_pose};
use crate::ros2::image::{RosImage, encode_image};
use crate::ros2::marker::{CentroidMarker, encode_marker_array};
use crate::ros2::pointcloud2::{Stamp, encode_pointcloud2};
use crate::ros2::schemas::{
    IMAGE_SCHEMA, MARKER_ARRAY_SCHEMA, POINTCLOUD2_SCHEMA, POSE_ARRAY_SCHEMA, TF_MESSAGE_SCHEMA,
};

/// Topic of the centroid, normal and box markers.
pub const CENTROIDS_TOPIC: &str = "/centroids";
/// Topic of the grasp poses.
pub const GRASPS_TOPIC: &str = "/grasp_poses";
/// Topic of the overlay image.
pub const OVERLAY_TOPIC: &str = "/overlay";
/// Topic of the camera's transform.
pub const TF_TOPIC: &str = "/tf";
/// Opacity of the class tint in the overlay.
const OVERLAY_ALPHA: f32 = 0.45;

/// The topic of a class's cloud.
pub fn cloud_topic(class_id: u32) -> String {
    format!("/pointcloud_{class_id}")
}

/// A topic of the stream: its name and its message type with the type's `ros2msg` schema.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Topic {
    /// Topic name.
    pub name: String,
    /// ROS 2 type (`sensor_msgs/msg/PointCloud2`).
    pub schema_name: &'static str,
    /// Its `ros2msg` definition.
    pub schema: &'static str,
    /// The class a cloud topic carries.
    pub class: Option<String>,
}

/// One CDR-encoded message on its topic.
#[derive(Debug, Clone)]
pub struct StreamMessage {
    /// Where it goes.
    pub topic: Topic,
    /// CDR bytes.
    pub data: Vec<u8>,
}

/// A frame's messages, all stamped with the frame's time, in the order they are sent.
#[derive(Debug, Clone)]
pub struct FrameMessages {
    /// The frame's time (ns since the epoch): the messages' header stamps and log times.
    pub time_ns: u64,
    /// The messages.
    pub messages: Vec<StreamMessage>,
}

impl FrameMessages {
    /// Bytes of all messages.
    pub fn bytes(&self) -> usize {
        self.messages.iter().map(|m| m.data.len()).sum()
    }
}

/// Frames and names of the stream.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// `frame_id` of the camera, which every cloud, marker, pose and image is in.
    pub frame_id: String,
    /// The frame the camera's transform is given in (`/tf`).
    pub parent_frame_id: String,
    /// The camera's pose in the parent frame (`parent_from_camera`; identity by default).
    pub parent_from_camera: Isometry3<f64>,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self {
            frame_id: "camera_color_optical_frame".into(),
            parent_frame_id: "world".into(),
            parent_from_camera: Isometry3::identity(),
        }
    }
}

fn topic(name: &str, schema_name: &'static str, schema: &'static str) -> Topic {
    Topic { name: name.into(), schema_name, schema, class: None }
}

fn tf_topic() -> Topic {
    topic(TF_TOPIC, "tf2_msgs/msg/TFMessage", TF_MESSAGE_SCHEMA)
}

fn centroids_topic() -> Topic {
    topic(CENTROIDS_TOPIC, "visualization_msgs/msg/MarkerArray", MARKER_ARRAY_SCHEMA)
}

fn grasps_topic() -> Topic {
    topic(GRASPS_TOPIC, "geometry_msgs/msg/PoseArray", POSE_ARRAY_SCHEMA)
}

fn overlay_topic() -> Topic {
    topic(OVERLAY_TOPIC, "sensor_msgs/msg/Image", IMAGE_SCHEMA)
}

/// The topics every frame has, known before the first frame (the clouds' topics depend on the classes seen):
/// `/tf`, `/centroids`, `/grasp_poses` and, when frames carry one, `/overlay`.
pub fn fixed_topics(overlay: bool) -> Vec<Topic> {
    let mut t = vec![tf_topic(), centroids_topic(), grasps_topic()];
    if overlay {
        t.push(overlay_topic());
    }
    t
}

/// The colour frame with each instance's pixels tinted by its class colour.
pub fn overlay_image(color: &ColorImage, frame: &FrameExtraction) -> ColorImage {
    let mut canvas = Canvas::from_image(color);
    let w = i64::from(color.width());
    for inst in &frame.instances {
        let c = class_colour(inst.class_id);
        for &p in &inst.pixels {
            canvas.blend(i64::from(p) % w, i64::from(p) / w, c, OVERLAY_ALPHA);
        }
    }
    // The canvas has the image's own size.
    canvas.into_image().unwrap_or_else(|_| color.clone())
}

/// One frame's messages (see the module's table); `/overlay` (the colour frame tinted by
/// [`overlay_image`]) only when the colour frame is given; a grasp pose per instance from its summary.
pub fn frame_messages(
    frame: &FrameExtraction,
    color: Option<&ColorImage>,
    time_ns: u64,
    options: &StreamOptions,
) -> FrameMessages {
    let overlay = color.map(|c| overlay_image(c, frame));
    let grasps: Vec<Pose> =
        frame.instances.iter().filter_map(|i| i.summary.as_ref().and_then(grasp_pose)).collect();
    frame_messages_with(frame, overlay.as_ref(), &grasps, time_ns, options)
}

/// As [`frame_messages`] with an overlay already drawn and the grasp poses given (the geodesic picker sends its
/// own pick order and points).
pub fn frame_messages_with(
    frame: &FrameExtraction,
    overlay: Option<&ColorImage>,
    grasps: &[Pose],
    time_ns: u64,
    options: &StreamOptions,
) -> FrameMessages {
    let stamp = Stamp::from_nanos(time_ns);
    let camera = options.frame_id.as_str();
    let mut messages = vec![StreamMessage {
        topic: tf_topic(),
        data: encode_tf(&options.parent_from_camera, stamp, &options.parent_frame_id, camera),
    }];
    for class in &frame.classes {
        let mut t = topic(&cloud_topic(class.class_id), "sensor_msgs/msg/PointCloud2", POINTCLOUD2_SCHEMA);
        t.class = Some(class.class_name.clone());
        messages.push(StreamMessage { topic: t, data: encode_pointcloud2(&class.cloud, stamp, camera) });
    }
    let markers: Vec<CentroidMarker> = frame
        .instances
        .iter()
        .filter_map(|i| {
            i.summary.map(|s| CentroidMarker {
                id: i.id,
                centroid: s.centroid,
                normal: s.normal,
                color: class_colour(i.class_id),
                obb: Some(s.obb),
            })
        })
        .collect();
    messages
        .push(StreamMessage { topic: centroids_topic(), data: encode_marker_array(&markers, stamp, camera) });
    messages.push(StreamMessage { topic: grasps_topic(), data: encode_pose_array(grasps, stamp, camera) });
    if let Some(image) = overlay {
        messages.push(StreamMessage {
            topic: overlay_topic(),
            data: encode_image(&RosImage::from_color(image, stamp, camera)),
        });
    }
    FrameMessages { time_ns, messages }
}
