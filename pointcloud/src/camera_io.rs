//! Reading and writing [`CameraIntrinsics`] as ROS `camera_info` YAML and Open3D pinhole JSON.
//!
//! - ROS (`*.yaml`, `*.yml`): the layout of `camera_calibration_parsers` (`image_width`, `camera_matrix`,
//!   `distortion_model: plumb_bob`, `distortion_coefficients`, `rectification_matrix`, `projection_matrix`).
//! - Open3D (`*.json`): `{"width", "height", "intrinsic_matrix"}` with the 3×3 matrix stored column-major, as
//!   `open3d.io.read_pinhole_camera_intrinsic` reads it. Open3D has no distortion; when present it is kept in an
//!   extra `"distortion_coefficients": [k1, k2, p1, p2, k3]` member, which Open3D ignores.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera::{CameraIntrinsics, Distortion};
use crate::error::{Error, Result};
use crate::io::{read_bytes, write_atomic};

#[derive(Debug, Serialize, Deserialize)]
struct RosMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
struct RosCameraInfo {
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    camera_name: Option<String>,
    camera_matrix: RosMatrix,
    #[serde(default)]
    distortion_model: Option<String>,
    #[serde(default)]
    distortion_coefficients: Option<RosMatrix>,
    #[serde(default)]
    rectification_matrix: Option<RosMatrix>,
    #[serde(default)]
    projection_matrix: Option<RosMatrix>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Open3dIntrinsics {
    width: u32,
    height: u32,
    intrinsic_matrix: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    distortion_coefficients: Option<Vec<f64>>,
}

/// Which file layout an intrinsics file uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntrinsicsFormat {
    /// ROS `camera_info` YAML.
    RosYaml,
    /// Open3D pinhole-camera JSON.
    Open3dJson,
}

impl IntrinsicsFormat {
    /// The layout that a file name's extension implies.
    ///
    /// # Errors
    /// [`Error::Malformed`] for an extension other than `.yaml`, `.yml` or `.json`.
    pub fn from_path(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("yaml" | "yml") => Ok(Self::RosYaml),
            Some("json") => Ok(Self::Open3dJson),
            _ => Err(Error::malformed(
                path,
                "intrinsics must be .yaml/.yml (ROS camera_info) or .json (Open3D)",
            )),
        }
    }
}

fn check_matrix(path: &Path, name: &str, m: &RosMatrix, rows: usize, cols: usize) -> Result<()> {
    if m.rows != rows || m.cols != cols || m.data.len() != rows * cols {
        return Err(Error::malformed(
            path,
            format!(
                "{name} must be {rows}x{cols} with {} values, found rows {} cols {} and {} values",
                rows * cols,
                m.rows,
                m.cols,
                m.data.len()
            ),
        ));
    }
    Ok(())
}

impl CameraIntrinsics {
    /// Reads intrinsics from a ROS YAML or Open3D JSON file, chosen by extension.
    ///
    /// # Errors
    /// [`Error::Io`] when unreadable, [`Error::Malformed`] naming the file and the fault otherwise.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = read_bytes(path)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| Error::malformed(path, "not UTF-8 text"))?;
        let cam = match IntrinsicsFormat::from_path(path)? {
            IntrinsicsFormat::RosYaml => Self::from_ros_yaml(path, text)?,
            IntrinsicsFormat::Open3dJson => Self::from_open3d_json(path, text)?,
        };
        cam.validate().map_err(|e| Error::malformed(path, e.to_string()))?;
        Ok(cam)
    }

    /// Writes intrinsics in the layout that the extension names, atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be written, [`Error::Malformed`] for an unknown extension.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = match IntrinsicsFormat::from_path(path)? {
            IntrinsicsFormat::RosYaml => self.to_ros_yaml(),
            IntrinsicsFormat::Open3dJson => self.to_open3d_json(),
        };
        write_atomic(path, |w| w.write_all(text.as_bytes()))
    }

    fn from_ros_yaml(path: &Path, text: &str) -> Result<Self> {
        // A camera_info nests two deep; the YAML parser's time grows with the square of the nesting, so a file
        // of deeply nested brackets is refused before it is parsed.
        let depth = flow_nesting(text);
        if depth > MAX_YAML_NESTING {
            return Err(Error::malformed(
                path,
                format!("brackets nest {depth} deep, over the {MAX_YAML_NESTING} a camera_info could need"),
            ));
        }
        let info: RosCameraInfo = serde_yaml_ng::from_str(text)
            .map_err(|e| Error::malformed(path, format!("ROS camera_info: {e}")))?;
        check_matrix(path, "camera_matrix", &info.camera_matrix, 3, 3)?;
        let k = &info.camera_matrix.data;
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(Error::malformed(
                path,
                "camera_matrix is not [fx 0 cx; 0 fy cy; 0 0 1] (skew unsupported)",
            ));
        }
        let distortion = match &info.distortion_coefficients {
            None => None,
            Some(d) => {
                match info.distortion_model.as_deref() {
                    None | Some("plumb_bob" | "rational_polynomial") => {}
                    Some(other) => {
                        return Err(Error::malformed(
                            path,
                            format!("distortion_model {other:?} is not supported"),
                        ));
                    }
                }
                if d.data.len() != d.rows * d.cols {
                    return Err(Error::malformed(
                        path,
                        format!("distortion_coefficients: {} values for {}x{}", d.data.len(), d.rows, d.cols),
                    ));
                }
                if d.data.is_empty() {
                    None
                } else {
                    Some(Distortion::from_slice(&d.data).map_err(|e| Error::malformed(path, e.to_string()))?)
                }
            }
        };
        for (name, m, r, c) in [
            ("rectification_matrix", &info.rectification_matrix, 3, 3),
            ("projection_matrix", &info.projection_matrix, 3, 4),
        ] {
            if let Some(m) = m {
                check_matrix(path, name, m, r, c)?;
            }
        }
        Ok(Self {
            width: info.image_width,
            height: info.image_height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            distortion,
        })
    }

    fn from_open3d_json(path: &Path, text: &str) -> Result<Self> {
        let j: Open3dIntrinsics = serde_json::from_str(text)
            .map_err(|e| Error::malformed(path, format!("Open3D intrinsics: {e}")))?;
        let m = &j.intrinsic_matrix;
        if m.len() != 9 {
            return Err(Error::malformed(
                path,
                format!("intrinsic_matrix has {} values, expected 9", m.len()),
            ));
        }
        // Column-major: [fx, 0, 0, 0, fy, 0, cx, cy, 1].
        if m[1] != 0.0 || m[2] != 0.0 || m[3] != 0.0 || m[5] != 0.0 || m[8] != 1.0 {
            return Err(Error::malformed(path, "intrinsic_matrix is not a column-major pinhole matrix"));
        }
        let distortion = match &j.distortion_coefficients {
            Some(d) if !d.is_empty() => {
                Some(Distortion::from_slice(d).map_err(|e| Error::malformed(path, e.to_string()))?)
            }
            _ => None,
        };
        Ok(Self { width: j.width, height: j.height, fx: m[0], fy: m[4], cx: m[6], cy: m[7], distortion })
    }

    /// The ROS `camera_info` YAML text of these intrinsics.
    pub fn to_ros_yaml(&self) -> String {
        let d = self.distortion.unwrap_or_default().to_array();
        let info = RosCameraInfo {
            image_width: self.width,
            image_height: self.height,
            camera_name: Some("heapscan".to_string()),
            camera_matrix: RosMatrix {
                rows: 3,
                cols: 3,
                data: vec![self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0],
            },
            distortion_model: Some("plumb_bob".to_string()),
            distortion_coefficients: Some(RosMatrix { rows: 1, cols: 5, data: d.to_vec() }),
            rectification_matrix: Some(RosMatrix {
                rows: 3,
                cols: 3,
                data: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            }),
            projection_matrix: Some(RosMatrix {
                rows: 3,
                cols: 4,
                data: vec![self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            }),
        };
        serde_yaml_ng::to_string(&info).unwrap_or_default()
    }

    /// The Open3D pinhole JSON text of these intrinsics.
    pub fn to_open3d_json(&self) -> String {
        let j = Open3dIntrinsics {
            width: self.width,
            height: self.height,
            intrinsic_matrix: vec![self.fx, 0.0, 0.0, 0.0, self.fy, 0.0, self.cx, self.cy, 1.0],
            distortion_coefficients: self.distortion.filter(|d| !d.is_zero()).map(|d| d.to_array().to_vec()),
        };
        serde_json::to_string_pretty(&j).unwrap_or_default()
    }
}

/// Deepest nesting of YAML flow brackets (`[`, `{`) accepted in a camera_info file.
const MAX_YAML_NESTING: usize = 16;

/// The deepest nesting of `[`/`{` in `text` (quotes are not special: a bracket inside a string counts too,
/// which a camera_info never has).
fn flow_nesting(text: &str) -> usize {
    let (mut depth, mut deepest) = (0usize, 0usize);
    for b in text.bytes() {
        match b {
            b'[' | b'{' => {
                depth += 1;
                deepest = deepest.max(depth);
            }
            b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    deepest
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> CameraIntrinsics {
        CameraIntrinsics {
            distortion: Some(Distortion { k1: 0.1, k2: -0.02, p1: 1e-3, p2: 2e-3, k3: 0.003 }),
            ..CameraIntrinsics::pinhole(640, 480, 615.25, 616.5, 318.75, 241.125)
        }
    }

    fn write_text(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).expect("write test file");
        p
    }

    #[test]
    fn round_trips_both_layouts() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        for name in ["cam.yaml", "cam.json"] {
            let p = dir.path().join(name);
            sample().write(&p)?;
            assert_eq!(CameraIntrinsics::read(&p)?, sample(), "{name}");
        }
        Ok(())
    }

    #[test]
    fn reads_open3d_primesense_layout() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = write_text(
            dir.path(),
            "primesense.json",
            r#"{ "width" : 640, "height" : 480, "intrinsic_matrix" : [ 525.0, 0, 0, 0, 525.0, 0, 319.5, 239.5, 1 ] }"#,
        );
        let cam = CameraIntrinsics::read(&p)?;
        assert_eq!(cam, CameraIntrinsics::pinhole(640, 480, 525.0, 525.0, 319.5, 239.5));
        Ok(())
    }

    #[test]
    fn rejects_malformed_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cases = [
            ("truncated.json", r#"{ "width" : 640, "height" : 480, "intrinsic_matr"#, "Open3D intrinsics"),
            ("short.json", r#"{ "width" : 640, "height" : 480, "intrinsic_matrix" : [1, 0, 0] }"#, "9"),
            ("type.json", r#"{ "width" : "wide", "height" : 480, "intrinsic_matrix" : [] }"#, "Open3D"),
            (
                "zero.json",
                r#"{ "width" : 640, "height" : 480, "intrinsic_matrix" : [0,0,0,0,5,0,1,1,1] }"#,
                "fx",
            ),
            (
                "truncated.yaml",
                "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n",
                "camera_info",
            ),
            (
                "bad_k.yaml",
                "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 2]\n",
                "camera_matrix must be 3x3",
            ),
            (
                "fisheye.yaml",
                "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\ndistortion_model: equidistant\ndistortion_coefficients: {rows: 1, cols: 4, data: [0, 0, 0, 0]}\n",
                "equidistant",
            ),
            ("cam.txt", "fx 500", "must be .yaml"),
        ];
        let nested = format!("image_width: {}{}", "[".repeat(200_000), "]".repeat(200_000));
        let err = CameraIntrinsics::read(&write_text(dir.path(), "deep.yaml", &nested)).expect_err("deep");
        assert!(err.to_string().contains("200000 deep"), "refused before parsing: {err}");
        for (name, text, needle) in cases {
            let p = write_text(dir.path(), name, text);
            let err = CameraIntrinsics::read(&p).expect_err(name).to_string();
            assert!(err.contains(name), "error names the file: {err}");
            assert!(err.contains(needle), "{name}: {err}");
        }
    }
}
