//! An MCAP recording of the robot stream ([`crate::ros2::stream`]: `/tf`, one `PointCloud2` topic per class,
//! `/centroids`, `/grasp_poses` and, when the colour frame is given, `/overlay`), written to a temporary file and
//! renamed into place on `finish`.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;

use crate::error::{Error, Result};
use crate::extract::FrameExtraction;
use crate::ros2::stream::{FrameMessages, StreamOptions, frame_messages};

/// Options of an MCAP recording.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Frames and names of the messages.
    pub stream: StreamOptions,
    /// Time of the first frame (ns since the epoch) for [`McapRecorder::add_frame`].
    pub start_ns: u64,
    /// Time between frames (ns) for [`McapRecorder::add_frame`].
    pub period_ns: u64,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self { stream: StreamOptions::default(), start_ns: 1_700_000_000_000_000_000, period_ns: 33_333_333 }
    }
}

/// Records frames to an MCAP file.
pub struct McapRecorder {
    path: PathBuf,
    tmp: Option<tempfile::TempPath>,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    options: RecorderOptions,
    frames: u64,
    sequence: u32,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    Error::io(path, std::io::Error::other(e.to_string()))
}

impl McapRecorder {
    /// Starts a recording that will become `path` on [`McapRecorder::finish`].
    ///
    /// # Errors
    /// [`Error::Io`] when the folder cannot be written.
    pub fn create(path: &Path, options: RecorderOptions) -> Result<Self> {
        let tmp = crate::io::temp_beside(path)?;
        let file = tmp.reopen().map_err(|e| Error::io(path, e))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("ros2")
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp: Some(tmp.into_temp_path()),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            options,
            frames: 0,
            sequence: 0,
        })
    }

    /// Appends one frame's messages, each on its topic (channels and schemas are added as topics first appear).
    ///
    /// # Errors
    /// [`Error::Io`] when writing fails.
    pub fn add_messages(&mut self, frame: &FrameMessages) -> Result<()> {
        for m in &frame.messages {
            let channel_id = match self.channels.get(&m.topic.name) {
                Some(&c) => c,
                None => {
                    let schema = match self.schemas.get(m.topic.schema_name) {
                        Some(&s) => s,
                        None => {
                            let s = self
                                .writer
                                .add_schema(m.topic.schema_name, "ros2msg", m.topic.schema.as_bytes())
                                .map_err(|e| mcap_err(&self.path, e))?;
                            self.schemas.insert(m.topic.schema_name, s);
                            s
                        }
                    };
                    let meta: BTreeMap<String, String> =
                        m.topic.class.iter().map(|c| ("class".to_string(), c.clone())).collect();
                    let c = self
                        .writer
                        .add_channel(schema, &m.topic.name, "cdr", &meta)
                        .map_err(|e| mcap_err(&self.path, e))?;
                    self.channels.insert(m.topic.name.clone(), c);
                    c
                }
            };
            self.sequence += 1;
            let header = MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: frame.time_ns,
                publish_time: frame.time_ns,
            };
            self.writer.write_to_known_channel(&header, &m.data).map_err(|e| mcap_err(&self.path, e))?;
        }
        self.frames += 1;
        Ok(())
    }

    /// Appends one frame without its colour image, stamped `start_ns + k · period_ns` for the k-th frame.
    ///
    /// # Errors
    /// [`Error::Io`] when writing fails.
    pub fn add_frame(&mut self, frame: &FrameExtraction) -> Result<()> {
        let time = self.options.start_ns + self.frames * self.options.period_ns;
        let messages = frame_messages(frame, None, time, &self.options.stream);
        self.add_messages(&messages)
    }

    /// Finishes the file and renames it into place.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be completed or renamed.
    pub fn finish(mut self) -> Result<u64> {
        self.writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        if let Some(tmp) = self.tmp.take() {
            tmp.persist(&self.path).map_err(|e| Error::io(&self.path, e.error))?;
        }
        Ok(self.frames)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PointCloud;
    use crate::extract::{ClassCloud, InstanceCloud, InstanceSummary, OrientedBox};
    use crate::ros2::cdr::CdrReader;
    use crate::ros2::pointcloud2::decode_pointcloud2;
    use nalgebra::Point3;

    fn frame(shift: f32) -> FrameExtraction {
        let cloud = PointCloud {
            positions: vec![Point3::new(0.1 + shift, 0.2, 0.8), Point3::new(-0.1, 0.0, 0.9)],
            colors: Some(vec![[255, 0, 0], [0, 10, 250]]),
            labels: Some(vec![4, 4]),
            ..PointCloud::default()
        };
        let summary = InstanceSummary {
            points: 2,
            centroid: [shift, 0.1, 0.85],
            normal: [0.0, 0.0, -1.0],
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            spread: [0.1, 0.1, 0.0],
            obb: OrientedBox {
                centre: [0.0; 3],
                axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                half_extents: [0.1; 3],
            },
            depth_min: 0.8,
            depth_max: 0.9,
        };
        let inst = InstanceCloud {
            id: 4,
            class_id: 2,
            class_name: "taro".into(),
            score: None,
            mask_pixels: 2,
            pixels: vec![0, 1],
            cloud: cloud.clone(),
            summary: Some(summary),
        };
        FrameExtraction {
            instances: vec![inst],
            classes: vec![ClassCloud { class_id: 2, class_name: "taro".into(), cloud }],
            warnings: vec![],
        }
    }

    #[test]
    fn recording_decodes_to_the_same_points_and_centroids() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tmp"), e))?;
        let path = dir.path().join("out.mcap");
        let mut rec = McapRecorder::create(&path, RecorderOptions::default())?;
        rec.add_frame(&frame(0.0))?;
        rec.add_frame(&frame(0.5))?;
        assert_eq!(rec.finish()?, 2);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let mut clouds = 0;
        let mut markers = Vec::new();
        for msg in mcap::MessageStream::new(&bytes).map_err(|e| mcap_err(&path, e))? {
            let msg = msg.map_err(|e| mcap_err(&path, e))?;
            let schema = msg.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
            match msg.channel.topic.as_str() {
                "/pointcloud_2" => {
                    assert_eq!(schema, "sensor_msgs/msg/PointCloud2");
                    let (cloud, frame_id, dense) =
                        decode_pointcloud2(&msg.data).map_err(|e| Error::malformed(&path, e))?;
                    assert_eq!(frame_id, "camera_color_optical_frame");
                    assert!(dense);
                    let want = frame(if clouds == 0 { 0.0 } else { 0.5 }).classes[0].cloud.clone();
                    assert_eq!(cloud.positions, want.positions);
                    assert_eq!(cloud.colors, want.colors);
                    assert_eq!(cloud.labels, want.labels);
                    clouds += 1;
                }
                "/centroids" => {
                    assert_eq!(schema, "visualization_msgs/msg/MarkerArray");
                    let mut r = CdrReader::new(&msg.data).map_err(|e| Error::malformed(&path, e))?;
                    let count = r.u32().map_err(|e| Error::malformed(&path, e))?;
                    let (_s, _n) = (r.i32(), r.u32());
                    let _frame = r.string();
                    let _ns = r.string();
                    let _id = r.i32();
                    let _type = r.i32();
                    let action = r.i32().map_err(|e| Error::malformed(&path, e))?;
                    markers.push((count, action));
                }
                "/tf" => assert_eq!(schema, "tf2_msgs/msg/TFMessage"),
                "/grasp_poses" => assert_eq!(schema, "geometry_msgs/msg/PoseArray"),
                other => panic!("unexpected topic {other}"),
            }
        }
        assert_eq!(clouds, 2);
        assert_eq!(markers, vec![(4, 3), (4, 3)], "DELETEALL, then sphere, arrow and box per instance");
        Ok(())
    }
}
