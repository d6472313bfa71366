//! `sensor_msgs/msg/Image` and `sensor_msgs/msg/CameraInfo`: the colour and depth frames of an RGB-D camera as
//! its ROS 2 driver publishes them (RealSense: `rgb8` colour, `16UC1` depth in millimetres aligned to the colour
//! camera, `plumb_bob` intrinsics), and the overlay heapscan sends back.

use crate::camera::{CameraIntrinsics, Distortion};
use crate::color::ColorImage;
use crate::depth::DepthImage;
use crate::ros2::cdr::{CdrReader, CdrWriter};
use crate::ros2::pointcloud2::{Stamp, header};

/// A decoded `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq)]
pub struct RosImage {
    /// Header stamp.
    pub stamp: Stamp,
    /// Header frame id.
    pub frame_id: String,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `16UC1`, `mono16`, `32FC1`).
    pub encoding: String,
    /// Samples are big-endian.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, `step · height` bytes.
    pub data: Vec<u8>,
}

fn bytes_per_pixel(encoding: &str) -> Option<usize> {
    Some(match encoding {
        "mono8" | "8UC1" => 1,
        "16UC1" | "mono16" => 2,
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "32FC1" | "8UC4" => 4,
        _ => return None,
    })
}

impl RosImage {
    /// An `rgb8` image of a colour frame.
    pub fn from_color(image: &ColorImage, stamp: Stamp, frame_id: &str) -> Self {
        let data: Vec<u8> = image.as_slice().iter().flatten().copied().collect();
        RosImage {
            stamp,
            frame_id: frame_id.into(),
            width: image.width(),
            height: image.height(),
            encoding: "rgb8".into(),
            is_bigendian: false,
            step: 3 * image.width(),
            data,
        }
    }

    /// A `16UC1` image of a depth frame, `round(metres · depth_scale)` per pixel and 0 where invalid.
    ///
    /// # Errors
    /// When a depth does not fit 16 bits at this scale.
    pub fn from_depth(
        depth: &DepthImage,
        depth_scale: f32,
        stamp: Stamp,
        frame_id: &str,
    ) -> crate::Result<Self> {
        let data: Vec<u8> = depth.to_u16(depth_scale)?.iter().flat_map(|v| v.to_le_bytes()).collect();
        Ok(RosImage {
            stamp,
            frame_id: frame_id.into(),
            width: depth.width(),
            height: depth.height(),
            encoding: "16UC1".into(),
            is_bigendian: false,
            step: 2 * depth.width(),
            data,
        })
    }

    /// Checks that the encoding is known and the data holds `step · height` bytes with rows of whole pixels.
    fn rows(&self) -> Result<usize, String> {
        let bpp = bytes_per_pixel(&self.encoding)
            .ok_or_else(|| format!("image encoding '{}' is not one heapscan reads", self.encoding))?;
        let (w, h, step) = (self.width as usize, self.height as usize, self.step as usize);
        if w == 0 || h == 0 {
            return Err(format!("image of {w}x{h} pixels"));
        }
        if step < w * bpp || self.data.len() < step * h {
            return Err(format!(
                "a {w}x{h} {} image needs rows of {} bytes and {} bytes in all; it has step {step} and {} bytes",
                self.encoding,
                w * bpp,
                w * bpp * h,
                self.data.len()
            ));
        }
        Ok(bpp)
    }

    /// The colour frame of an `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8` image.
    ///
    /// # Errors
    /// Another encoding, or data that does not fill the image.
    pub fn to_color(&self) -> Result<ColorImage, String> {
        let bpp = self.rows()?;
        let (w, h, step) = (self.width as usize, self.height as usize, self.step as usize);
        let order: fn(&[u8]) -> [u8; 3] = match self.encoding.as_str() {
            "rgb8" | "rgba8" | "8UC3" | "8UC4" => |p| [p[0], p[1], p[2]],
            "bgr8" | "bgra8" => |p| [p[2], p[1], p[0]],
            "mono8" | "8UC1" => |p| [p[0]; 3],
            other => return Err(format!("a {other} image is not a colour frame")),
        };
        let mut rgb = Vec::with_capacity(w * h);
        for row in self.data.chunks(step).take(h) {
            rgb.extend(row[..w * bpp].chunks_exact(bpp).map(order));
        }
        ColorImage::from_pixels(self.width, self.height, rgb).map_err(|e| e.to_string())
    }

    /// The depth frame of a `16UC1`/`mono16` image (`value / depth_scale` metres, 0 invalid) or a `32FC1` image
    /// (metres).
    ///
    /// # Errors
    /// Another encoding, or data that does not fill the image.
    pub fn to_depth(&self, depth_scale: f32) -> Result<DepthImage, String> {
        self.rows()?;
        let (w, h, step) = (self.width as usize, self.height as usize, self.step as usize);
        let big = self.is_bigendian;
        let mut metres = Vec::with_capacity(w * h);
        for row in self.data.chunks(step).take(h) {
            match self.encoding.as_str() {
                "16UC1" | "mono16" => metres.extend(row[..2 * w].chunks_exact(2).map(|b| {
                    let v =
                        if big { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) };
                    if v == 0 { f32::NAN } else { v as f32 / depth_scale }
                })),
                "32FC1" => metres.extend(row[..4 * w].chunks_exact(4).map(|b| {
                    let a = [b[0], b[1], b[2], b[3]];
                    if big { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) }
                })),
                other => return Err(format!("a {other} image is not a depth frame")),
            }
        }
        DepthImage::from_metres(self.width, self.height, metres).map_err(|e| e.to_string())
    }
}

/// Encodes an image as a CDR `sensor_msgs/msg/Image`.
pub fn encode_image(image: &RosImage) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, image.stamp, &image.frame_id);
    w.u32(image.height);
    w.u32(image.width);
    w.string(&image.encoding);
    w.u8(image.is_bigendian as u8);
    w.u32(image.step);
    w.bytes(&image.data);
    w.finish()
}

/// Decodes a CDR `sensor_msgs/msg/Image`.
///
/// # Errors
/// A message that ends early or is not CDR.
pub fn decode_image(msg: &[u8]) -> Result<RosImage, String> {
    let mut r = CdrReader::new(msg)?;
    let (sec, nanosec) = (r.i32()?, r.u32()?);
    let frame_id = r.string()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?;
    let is_bigendian = r.u8()? != 0;
    let step = r.u32()?;
    let data = r.bytes()?.to_vec();
    Ok(RosImage {
        stamp: Stamp { sec, nanosec },
        frame_id,
        width,
        height,
        encoding,
        is_bigendian,
        step,
        data,
    })
}

/// Encodes intrinsics as a CDR `sensor_msgs/msg/CameraInfo` (`plumb_bob` with k1 k2 p1 p2 k3, identity `r`,
/// `p = [K | 0]`).
pub fn encode_camera_info(k: &CameraIntrinsics, stamp: Stamp, frame_id: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, stamp, frame_id);
    w.u32(k.height);
    w.u32(k.width);
    w.string("plumb_bob");
    let d = k.distortion.map_or([0.0; 5], |d| d.to_array());
    w.u32(d.len() as u32);
    for v in d {
        w.f64(v);
    }
    for v in [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0] {
        w.f64(v);
    }
    for v in [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] {
        w.f64(v);
    }
    for v in [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0] {
        w.f64(v);
    }
    for v in [0, 0, 0, 0, 0, 0] {
        w.u32(v); // binning x y; roi x_offset y_offset height width
    }
    w.u8(0); // roi.do_rectify
    w.finish()
}

/// Decodes a CDR `sensor_msgs/msg/CameraInfo` into intrinsics (from `k`; `plumb_bob` and `rational_polynomial`
/// distortion keep their first five coefficients, an empty `d` is none).
///
/// # Errors
/// A message that ends early, a `k` that is not a pinhole matrix, or a distortion model heapscan cannot apply.
pub fn decode_camera_info(msg: &[u8]) -> Result<CameraIntrinsics, String> {
    let mut r = CdrReader::new(msg)?;
    let _stamp = (r.i32()?, r.u32()?);
    let _frame_id = r.string()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let model = r.string()?;
    let n = r.u32()? as usize;
    if n > 64 {
        return Err(format!("CameraInfo with {n} distortion coefficients"));
    }
    let d: Vec<f64> = (0..n).map(|_| r.f64()).collect::<Result<_, _>>()?;
    let k: Vec<f64> = (0..9).map(|_| r.f64()).collect::<Result<_, _>>()?;
    // r, p, binning x and y, roi: read so that a cut message is refused.
    for _ in 0..21 {
        r.f64()?;
    }
    for _ in 0..6 {
        r.u32()?;
    }
    r.u8()?;
    if !(k[0] > 0.0 && k[4] > 0.0 && k[8] == 1.0) {
        return Err(format!("CameraInfo k = {k:?} is not a camera matrix"));
    }
    let distortion = match (model.as_str(), d.len()) {
        (_, 0) => None,
        ("plumb_bob" | "rational_polynomial", n) if n >= 5 => {
            Some(Distortion::from_slice(&d[..5]).map_err(|e| e.to_string())?)
        }
        (m, n) => {
            return Err(format!("distortion model '{m}' with {n} coefficients is not one heapscan applies"));
        }
    };
    let mut intrinsics = CameraIntrinsics::pinhole(width, height, k[0], k[4], k[2], k[5]);
    intrinsics.distortion = distortion.filter(|d| !d.is_zero());
    intrinsics.validate().map_err(|e| e.to_string())?;
    Ok(intrinsics)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_and_depth_round_trip_through_cdr() {
        let color =
            ColorImage::from_pixels(3, 2, (0..6).map(|i| [i as u8, 10 * i as u8, 255 - i as u8]).collect())
                .expect("image");
        let stamp = Stamp { sec: 7, nanosec: 9 };
        let msg = decode_image(&encode_image(&RosImage::from_color(&color, stamp, "cam"))).expect("decode");
        assert_eq!((msg.stamp, msg.frame_id.as_str(), msg.encoding.as_str()), (stamp, "cam", "rgb8"));
        assert_eq!(msg.to_color().expect("colour"), color);
        // bgr8 with padded rows reads to the same pixels.
        let mut bgr = msg.clone();
        bgr.encoding = "bgr8".into();
        bgr.step = 12;
        bgr.data = color
            .as_slice()
            .chunks(3)
            .flat_map(|row| row.iter().flat_map(|p| [p[2], p[1], p[0]]).chain([0, 0, 0]))
            .collect();
        assert_eq!(bgr.to_color().expect("bgr"), color);

        let depth = DepthImage::from_metres(3, 2, vec![0.5, f32::NAN, 1.25, 2.0, 0.001, 3.0]).expect("depth");
        let msg =
            decode_image(&encode_image(&RosImage::from_depth(&depth, 1000.0, stamp, "cam").expect("16")))
                .expect("decode");
        assert_eq!(msg.encoding, "16UC1");
        let back = msg.to_depth(1000.0).expect("depth");
        assert_eq!(
            back.as_slice().iter().map(|d| d.to_bits()).collect::<Vec<_>>(),
            depth.as_slice().iter().map(|d| d.to_bits()).collect::<Vec<_>>()
        );
        assert!(msg.to_color().is_err(), "a depth image is not a colour frame");
        let mut short = msg;
        short.data.truncate(5);
        assert!(short.to_depth(1000.0).unwrap_err().contains("bytes"));
    }

    #[test]
    fn camera_info_round_trips_and_bad_ones_are_refused() {
        let mut k = CameraIntrinsics::pinhole(640, 480, 615.5, 616.25, 319.75, 241.5);
        k.distortion = Some(Distortion { k1: 0.1, k2: -0.05, p1: 0.001, p2: 0.0, k3: 0.01 });
        let bytes = encode_camera_info(&k, Stamp::default(), "cam");
        assert_eq!(decode_camera_info(&bytes).expect("decode"), k);
        assert!(decode_camera_info(&bytes[..bytes.len() - 30]).is_err());
        let zero =
            encode_camera_info(&CameraIntrinsics::pinhole(4, 3, 0.0, 1.0, 1.0, 1.0), Stamp::default(), "c");
        assert!(decode_camera_info(&zero).unwrap_err().contains("camera matrix"));
    }
}
