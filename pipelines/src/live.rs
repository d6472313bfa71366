//! The robot stream as a library: each frame's ROS 2 messages ([`FrameMessages`]: `/tf`, a `PointCloud2` per
//! class, `/centroids` markers, `/grasp_poses`, `/overlay`) handed to a [`FrameSink`] as `extract` makes them
//! ([`crate::extract::run_extract_to`]). `heapscan-serve`'s live server is the sink that speaks the Foxglove
//! WebSocket protocol; the MCAP recording holds the same messages.

use std::time::Instant;

use serde::{Deserialize, Serialize};

pub use heapscan_pointcloud::ros2::rgbd::RgbdTopics;
pub use heapscan_pointcloud::ros2::stream::{
    CENTROIDS_TOPIC, FrameMessages, GRASPS_TOPIC, OVERLAY_TOPIC, StreamMessage, StreamOptions, TF_TOPIC,
    Topic, cloud_topic, fixed_topics,
};

/// Takes each frame's messages as they are made; must never wait for its consumers.
pub trait FrameSink: Send + Sync {
    /// One frame's messages; `read_at` is when the frame was read, for latency.
    fn publish(&self, frame: FrameMessages, read_at: Instant);

    /// Topics known before the first frame ([`fixed_topics`]), so that a consumer can subscribe to them before
    /// it comes; nothing by default.
    fn announce(&self, _topics: &[Topic]) {}
}

/// Latency of a frame (ms): median, 99th percentile, largest.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Default)]
pub struct Latency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl Latency {
    /// The percentiles of `samples` (ms).
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
        Self { p50: at(0.5), p99: at(0.99), max: s[s.len() - 1] }
    }
}
