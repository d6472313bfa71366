//! RGB-D recordings in MCAP as a RealSense ROS 2 driver writes them: `sensor_msgs/msg/Image` colour (`rgb8`) and
//! depth aligned to the colour camera (`16UC1`, millimetres), and the aligned depth's `sensor_msgs/msg/CameraInfo`,
//! all CDR-encoded. [`RgbdRecording`] reads such a file into frames; [`write_rgbd_mcap`] writes one (the topics
//! of `realsense2_camera` 4.x under the `/camera/camera` namespace).

use std::collections::BTreeMap;
use std::path::Path;

use crate::camera::CameraIntrinsics;
use crate::color::ColorImage;
use crate::depth::DepthImage;
use crate::error::{Error, Result};
use crate::ros2::image::{RosImage, decode_camera_info, decode_image, encode_camera_info, encode_image};
use crate::ros2::pointcloud2::Stamp;
use crate::ros2::schemas::{CAMERA_INFO_SCHEMA, IMAGE_SCHEMA};

/// The colour topic `realsense2_camera` publishes.
pub const COLOR_TOPIC: &str = "/camera/camera/color/image_raw";
/// Its depth aligned to the colour camera.
pub const DEPTH_TOPIC: &str = "/camera/camera/aligned_depth_to_color/image_raw";
/// The aligned depth's intrinsics.
pub const CAMERA_INFO_TOPIC: &str = "/camera/camera/aligned_depth_to_color/camera_info";
/// Colour and depth messages pair when their stamps differ by at most this (ns).
pub const MAX_PAIR_SKEW_NS: u64 = 20_000_000;

/// One frame of a recording, not yet decoded.
#[derive(Debug, Clone, Copy)]
pub struct RecordedFrame {
    /// The depth message's stamp (ns).
    pub time_ns: u64,
    /// Index of the depth message.
    depth: usize,
    /// Index of the colour message.
    color: usize,
    /// Index of the camera info in force.
    info: usize,
}

/// Which topics a recording's frames come from.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RgbdTopics {
    /// Colour images (`None`: the one `Image` topic with a colour encoding).
    pub color: Option<String>,
    /// Depth images registered to the colour (`None`: the one `Image` topic with a depth encoding).
    pub depth: Option<String>,
    /// Intrinsics of the depth (`None`: the `CameraInfo` topic beside the depth topic, or the only one).
    pub camera_info: Option<String>,
}

/// An RGB-D recording read into memory, its frames paired by time.
pub struct RgbdRecording {
    path: std::path::PathBuf,
    images: Vec<(u64, Vec<u8>)>,
    infos: Vec<CameraIntrinsics>,
    /// The frames in time order.
    pub frames: Vec<RecordedFrame>,
    /// Colour, depth and camera-info topics used.
    pub topics: (String, String, String),
    /// PNG-style depth scale of `16UC1` depth (units per metre).
    pub depth_scale: f32,
}

/// A message as logged: log time (ns) and CDR bytes.
type Logged = (u64, Vec<u8>);

fn stamp_ns(s: Stamp) -> u64 {
    (s.sec.max(0) as u64) * 1_000_000_000 + s.nanosec as u64
}

fn is_color(encoding: &str) -> bool {
    matches!(encoding, "rgb8" | "bgr8" | "rgba8" | "bgra8")
}

fn is_depth(encoding: &str) -> bool {
    matches!(encoding, "16UC1" | "mono16" | "32FC1")
}

impl RgbdRecording {
    /// Reads `path` and pairs each depth image with the colour image nearest in time (within
    /// [`MAX_PAIR_SKEW_NS`]) and the latest camera info before it.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file: not MCAP, no colour or no depth topic (or several, unnamed), a topic
    /// that is not the type it should be, an undecodable message, no frame that pairs.
    pub fn read(path: &Path, topics: &RgbdTopics, depth_scale: f32) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let bad = |r: String| Error::malformed(path, r);
        // Per topic: its schema and messages (log time, data).
        let mut by_topic: BTreeMap<String, (String, Vec<Logged>)> = BTreeMap::new();
        let stream = mcap::MessageStream::new(&bytes).map_err(|e| bad(format!("not an MCAP file: {e}")))?;
        for msg in stream {
            let msg = msg.map_err(|e| bad(format!("MCAP: {e}")))?;
            let schema = msg.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
            if msg.channel.message_encoding != "cdr" {
                continue;
            }
            let entry = by_topic.entry(msg.channel.topic.clone()).or_insert_with(|| (schema, Vec::new()));
            entry.1.push((msg.log_time, msg.data.into_owned()));
        }
        let of_type = |t: &str| -> Vec<&String> {
            by_topic.iter().filter(|(_, (s, _))| s == t).map(|(name, _)| name).collect()
        };
        let images = of_type("sensor_msgs/msg/Image");
        let encoding_of = |topic: &str| -> Option<String> {
            let first = by_topic.get(topic)?.1.first()?;
            decode_image(&first.1).ok().map(|i| i.encoding)
        };
        let pick = |named: &Option<String>, want: &str, test: fn(&str) -> bool| -> Result<String> {
            if let Some(n) = named {
                return match by_topic.get(n) {
                    Some((s, _)) if s == "sensor_msgs/msg/Image" => Ok(n.clone()),
                    Some((s, _)) => Err(bad(format!("topic {n} holds {s}, not sensor_msgs/msg/Image"))),
                    None => {
                        Err(bad(format!("no topic {n} (topics: {:?})", by_topic.keys().collect::<Vec<_>>())))
                    }
                };
            }
            let found: Vec<&String> =
                images.iter().copied().filter(|t| encoding_of(t).is_some_and(|e| test(&e))).collect();
            match found.as_slice() {
                [one] => Ok((*one).clone()),
                [] => Err(bad(format!("no {want} image topic (image topics: {images:?})"))),
                many => Err(bad(format!("several {want} image topics {many:?}: name one"))),
            }
        };
        let color_topic = pick(&topics.color, "colour", is_color)?;
        let depth_topic = pick(&topics.depth, "depth", is_depth)?;
        let info_topic = match &topics.camera_info {
            Some(n) if by_topic.get(n).is_some_and(|(s, _)| s == "sensor_msgs/msg/CameraInfo") => n.clone(),
            Some(n) => return Err(bad(format!("no sensor_msgs/msg/CameraInfo topic {n}"))),
            None => {
                let infos = of_type("sensor_msgs/msg/CameraInfo");
                let beside = depth_topic.rsplit_once('/').map(|(ns, _)| format!("{ns}/camera_info"));
                match (infos.iter().find(|t| Some(t.as_str()) == beside.as_deref()), infos.as_slice()) {
                    (Some(t), _) => (*t).clone(),
                    (None, [one]) => (*one).clone(),
                    (None, []) => return Err(bad("no sensor_msgs/msg/CameraInfo topic".into())),
                    (None, many) => {
                        return Err(bad(format!("several camera info topics {many:?}: name one")));
                    }
                }
            }
        };
        let mut take = |t: &str| by_topic.remove(t).map(|(_, m)| m).unwrap_or_default();
        let (colors, depths, infos_raw) = (take(&color_topic), take(&depth_topic), take(&info_topic));
        let stamp_of = |(log, data): &(u64, Vec<u8>)| -> u64 {
            // The header stamp when it decodes, else the log time.
            decode_image(data).map(|i| stamp_ns(i.stamp)).ok().filter(|&s| s > 0).unwrap_or(*log)
        };
        let color_times: Vec<u64> = colors.iter().map(stamp_of).collect();
        let mut infos = Vec::with_capacity(infos_raw.len());
        let mut info_times = Vec::with_capacity(infos_raw.len());
        for (k, (log, data)) in infos_raw.iter().enumerate() {
            infos.push(decode_camera_info(data).map_err(|e| bad(format!("{info_topic} message {k}: {e}")))?);
            info_times.push(*log);
        }
        if infos.is_empty() {
            return Err(bad(format!("{info_topic} has no messages")));
        }
        let mut images = Vec::with_capacity(colors.len() + depths.len());
        let mut frames = Vec::new();
        let n_colors = colors.len();
        images.extend(colors);
        for d in depths {
            let t = stamp_of(&d);
            let nearest = (0..n_colors).min_by_key(|&c| color_times[c].abs_diff(t));
            let Some(c) = nearest.filter(|&c| color_times[c].abs_diff(t) <= MAX_PAIR_SKEW_NS) else {
                continue;
            };
            // The latest camera info logged by this frame's time, else the first.
            let info = info_times.iter().rposition(|&it| it <= d.0).unwrap_or(0);
            images.push(d);
            frames.push(RecordedFrame { time_ns: t, depth: images.len() - 1, color: c, info });
        }
        if frames.is_empty() {
            return Err(bad(format!(
                "no {depth_topic} image has a {color_topic} image within {} ms",
                MAX_PAIR_SKEW_NS / 1_000_000
            )));
        }
        frames.sort_by_key(|f| f.time_ns);
        Ok(Self {
            path: path.to_path_buf(),
            images,
            infos,
            frames,
            topics: (color_topic, depth_topic, info_topic),
            depth_scale,
        })
    }

    /// Decodes one frame: intrinsics, colour and depth, checked against each other.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file and the frame's time when a message does not decode or the sizes
    /// differ (the depth must be registered to the colour).
    pub fn frame(&self, f: &RecordedFrame) -> Result<(CameraIntrinsics, ColorImage, DepthImage)> {
        let bad = |r: String| Error::malformed(&self.path, format!("frame at {} ns: {r}", f.time_ns));
        let k = self.infos[f.info];
        let color = decode_image(&self.images[f.color].1).and_then(|i| i.to_color()).map_err(bad)?;
        let depth =
            decode_image(&self.images[f.depth].1).and_then(|i| i.to_depth(self.depth_scale)).map_err(bad)?;
        if (color.width(), color.height()) != (depth.width(), depth.height()) {
            return Err(bad(format!(
                "colour {}x{} and depth {}x{} differ: the depth must be aligned to the colour",
                color.width(),
                color.height(),
                depth.width(),
                depth.height()
            )));
        }
        k.check_image_size(depth.width(), depth.height(), "depth").map_err(|e| bad(e.to_string()))?;
        Ok((k, color, depth))
    }
}

/// Writes frames (intrinsics, colour, depth, time in ns) as a RealSense-style RGB-D recording: colour `rgb8`,
/// depth `16UC1` at `depth_scale` units per metre, the camera info with every depth image; temporary file,
/// renamed into place.
///
/// # Errors
/// [`Error::Io`] when the file cannot be written; [`Error::Inconsistent`] for a depth that does not fit 16 bits.
pub fn write_rgbd_mcap<'a>(
    path: &Path,
    frames: impl IntoIterator<Item = (&'a CameraIntrinsics, &'a ColorImage, &'a DepthImage, u64)>,
    depth_scale: f32,
) -> Result<u64> {
    let err = |e: mcap::McapError| Error::io(path, std::io::Error::other(e.to_string()));
    let tmp = crate::io::temp_beside(path)?;
    let file = tmp.reopen().map_err(|e| Error::io(path, e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("ros2")
        .create(std::io::BufWriter::new(file))
        .map_err(err)?;
    let image_schema =
        w.add_schema("sensor_msgs/msg/Image", "ros2msg", IMAGE_SCHEMA.as_bytes()).map_err(err)?;
    let info_schema =
        w.add_schema("sensor_msgs/msg/CameraInfo", "ros2msg", CAMERA_INFO_SCHEMA.as_bytes()).map_err(err)?;
    let meta = BTreeMap::new();
    let color_ch = w.add_channel(image_schema, COLOR_TOPIC, "cdr", &meta).map_err(err)?;
    let depth_ch = w.add_channel(image_schema, DEPTH_TOPIC, "cdr", &meta).map_err(err)?;
    let info_ch = w.add_channel(info_schema, CAMERA_INFO_TOPIC, "cdr", &meta).map_err(err)?;
    let (mut sequence, mut count) = (0u32, 0u64);
    for (k, color, depth, time) in frames {
        let stamp = Stamp::from_nanos(time);
        let messages = [
            (info_ch, encode_camera_info(k, stamp, "camera_color_optical_frame")),
            (color_ch, encode_image(&RosImage::from_color(color, stamp, "camera_color_optical_frame"))),
            (
                depth_ch,
                encode_image(&RosImage::from_depth(depth, depth_scale, stamp, "camera_color_optical_frame")?),
            ),
        ];
        for (channel_id, data) in messages {
            sequence += 1;
            let header =
                mcap::records::MessageHeader { channel_id, sequence, log_time: time, publish_time: time };
            w.write_to_known_channel(&header, &data).map_err(err)?;
        }
        count += 1;
    }
    w.finish().map_err(err)?;
    drop(w);
    tmp.into_temp_path().persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(k: u8) -> (CameraIntrinsics, ColorImage, DepthImage) {
        let cam = CameraIntrinsics::pinhole(4, 3, 5.0, 5.0, 1.5, 1.0);
        let color = ColorImage::from_pixels(4, 3, (0..12).map(|i| [i, k, 3]).collect()).expect("colour");
        let depth =
            DepthImage::from_metres(4, 3, (0..12).map(|i| 0.5 + 0.001 * (i + k as u32) as f32).collect())
                .expect("depth");
        (cam, color, depth)
    }

    #[test]
    fn a_recording_reads_back_frame_for_frame() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tmp"), e))?;
        let path = dir.path().join("rgbd.mcap");
        let frames: Vec<_> = (0..3).map(frame).collect();
        let times = [1_000_000_000u64, 1_033_333_333, 1_066_666_666];
        let n = write_rgbd_mcap(&path, frames.iter().zip(times).map(|((k, c, d), t)| (k, c, d, t)), 1000.0)?;
        assert_eq!(n, 3);
        let rec = RgbdRecording::read(&path, &RgbdTopics::default(), 1000.0)?;
        assert_eq!(rec.topics, (COLOR_TOPIC.into(), DEPTH_TOPIC.into(), CAMERA_INFO_TOPIC.into()));
        assert_eq!(rec.frames.iter().map(|f| f.time_ns).collect::<Vec<_>>(), times);
        for (f, (k, c, d)) in rec.frames.iter().zip(&frames) {
            let (k2, c2, d2) = rec.frame(f)?;
            assert_eq!((&k2, &c2), (k, c));
            for (a, b) in d2.as_slice().iter().zip(d.as_slice()) {
                assert!((a - b).abs() < 0.5e-3, "millimetre steps: {a} vs {b}");
            }
        }
        // Named topics that are not there, and a file that is not MCAP.
        let wrong = RgbdTopics { depth: Some("/nope".into()), ..RgbdTopics::default() };
        assert!(RgbdRecording::read(&path, &wrong, 1000.0).is_err_and(|e| e.to_string().contains("/nope")));
        std::fs::write(dir.path().join("x.mcap"), b"not mcap").map_err(|e| Error::io(&path, e))?;
        let e = RgbdRecording::read(&dir.path().join("x.mcap"), &RgbdTopics::default(), 1000.0);
        assert!(e.is_err_and(|e| e.to_string().contains("x.mcap")));
        Ok(())
    }
}
