//! `sensor_msgs/msg/PointCloud2` with fields x, y, z (float32), rgb (float32 holding 0x00RRGGBB, PCL's packing,
//! which Foxglove and RViz colour by) and label (uint32), little-endian; organized clouds keep their height and
//! NaN points with `is_dense = false`.

use nalgebra::Point3;

use crate::cloud::PointCloud;
use crate::ros2::cdr::{CdrReader, CdrWriter};

/// PointField datatype codes.
const FLOAT32: u8 = 7;
const UINT32: u8 = 6;
/// Bytes per point: x y z rgb label.
const POINT_STEP: u32 = 20;

/// A ROS time stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stamp {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

impl Stamp {
    /// The stamp of a time in nanoseconds.
    pub fn from_nanos(ns: u64) -> Self {
        Self { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }
}

pub(crate) fn header(w: &mut CdrWriter, stamp: Stamp, frame_id: &str) {
    w.i32(stamp.sec);
    w.u32(stamp.nanosec);
    w.string(frame_id);
}

/// Encodes a cloud as a CDR `PointCloud2`; missing colours are white, missing labels 0.
pub fn encode_pointcloud2(cloud: &PointCloud, stamp: Stamp, frame_id: &str) -> Vec<u8> {
    let (width, height) = cloud.organized.unwrap_or((cloud.len() as u32, 1));
    let mut w = CdrWriter::new();
    header(&mut w, stamp, frame_id);
    w.u32(height);
    w.u32(width);
    let fields = [
        ("x", 0, FLOAT32),
        ("y", 4, FLOAT32),
        ("z", 8, FLOAT32),
        ("rgb", 12, FLOAT32),
        ("label", 16, UINT32),
    ];
    w.u32(fields.len() as u32);
    for (name, offset, datatype) in fields {
        w.string(name);
        w.u32(offset);
        w.u8(datatype);
        w.u32(1);
    }
    w.u8(0); // is_bigendian
    w.u32(POINT_STEP);
    w.u32(POINT_STEP * width);
    let mut data = Vec::with_capacity(cloud.len() * POINT_STEP as usize);
    for i in 0..cloud.len() {
        let p = cloud.positions[i];
        for c in [p.x, p.y, p.z] {
            data.extend_from_slice(&c.to_le_bytes());
        }
        let rgb = cloud.colors.as_ref().map_or([255; 3], |c| c[i]);
        let packed = (rgb[0] as u32) << 16 | (rgb[1] as u32) << 8 | rgb[2] as u32;
        data.extend_from_slice(&packed.to_le_bytes());
        let label = cloud.labels.as_ref().map_or(0, |l| l[i]);
        data.extend_from_slice(&label.to_le_bytes());
    }
    w.bytes(&data);
    w.u8(cloud.is_dense() as u8);
    w.finish()
}

/// Decodes a `PointCloud2` written by [`encode_pointcloud2`] (fields x y z rgb label at offsets 0 4 8 12 16).
///
/// # Errors
/// A message when the message is truncated or has another layout.
pub fn decode_pointcloud2(msg: &[u8]) -> Result<(PointCloud, String, bool), String> {
    let mut r = CdrReader::new(msg)?;
    let _sec = r.i32()?;
    let _nsec = r.u32()?;
    let frame_id = r.string()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let n_fields = r.u32()?;
    let mut layout = Vec::new();
    for _ in 0..n_fields {
        let name = r.string()?;
        let offset = r.u32()?;
        let datatype = r.u8()?;
        let _count = r.u32()?;
        layout.push((name, offset, datatype));
    }
    let expect = [
        ("x", 0, FLOAT32),
        ("y", 4, FLOAT32),
        ("z", 8, FLOAT32),
        ("rgb", 12, FLOAT32),
        ("label", 16, UINT32),
    ];
    if layout.len() != expect.len()
        || layout.iter().zip(expect).any(|(a, b)| a.0 != b.0 || a.1 != b.1 || a.2 != b.2)
    {
        return Err(format!("unexpected PointCloud2 fields {layout:?}"));
    }
    let _big = r.u8()?;
    let step = r.u32()?;
    let _row = r.u32()?;
    let data = r.bytes()?;
    let is_dense = r.u8()? != 0;
    let n = width as usize * height as usize;
    if step != POINT_STEP || data.len() != n * step as usize {
        return Err("PointCloud2 data length disagrees with width, height and point_step".into());
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let u = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let mut cloud = PointCloud {
        colors: Some(Vec::with_capacity(n)),
        labels: Some(Vec::with_capacity(n)),
        ..PointCloud::default()
    };
    for rec in data.chunks_exact(step as usize) {
        cloud.positions.push(Point3::new(f(&rec[0..4]), f(&rec[4..8]), f(&rec[8..12])));
        let c = u(&rec[12..16]);
        if let Some(cs) = &mut cloud.colors {
            cs.push([(c >> 16) as u8, (c >> 8) as u8, c as u8]);
        }
        if let Some(ls) = &mut cloud.labels {
            ls.push(u(&rec[16..20]));
        }
    }
    if height > 1 {
        cloud.organized = Some((width, height));
    }
    Ok((cloud, frame_id, is_dense))
}
