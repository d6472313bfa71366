//! The COLMAP text model (`cameras.txt`, `images.txt`, `points3D.txt`), readable by COLMAP and pycolmap.
//!
//! Poses are world-to-camera (`cam_from_world`), rotation as a unit quaternion written `QW QX QY QZ`.
//! COLMAP puts the image origin at the top-left *corner* of the top-left pixel, so its principal point is ours
//! plus 0.5 (ours has pixel centres at integers); [`ColmapCamera::from_intrinsics`] and
//! [`ColmapCamera::to_intrinsics`] convert.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

use crate::camera::{CameraIntrinsics, Distortion};
use crate::error::{Error, Result};
use crate::io::{read_bytes, write_atomic};

/// One camera of a COLMAP model.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCamera {
    /// Camera id.
    pub id: u32,
    /// COLMAP model name (`SIMPLE_PINHOLE`, `PINHOLE`, `SIMPLE_RADIAL`, `RADIAL`, `OPENCV`, `FULL_OPENCV`).
    pub model: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Model parameters in COLMAP's order.
    pub params: Vec<f64>,
}

/// One registered image.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    /// Image id.
    pub id: u32,
    /// World-to-camera pose.
    pub cam_from_world: Isometry3<f64>,
    /// The camera it was taken with.
    pub camera_id: u32,
    /// File name relative to the image folder.
    pub name: String,
    /// Keypoints (COLMAP pixel convention) and the 3-D point each observes.
    pub points2d: Vec<([f64; 2], Option<u64>)>,
}

/// One triangulated point.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapPoint3D {
    /// Point id.
    pub id: u64,
    /// Position in the world frame.
    pub point_in_world: Point3<f64>,
    /// Colour.
    pub rgb: [u8; 3],
    /// Mean reprojection error in pixels.
    pub error: f64,
    /// Observations: (image id, index into that image's `points2d`).
    pub track: Vec<(u32, u32)>,
}

/// A whole model.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ColmapModel {
    /// Cameras by id.
    pub cameras: BTreeMap<u32, ColmapCamera>,
    /// Images by id.
    pub images: BTreeMap<u32, ColmapImage>,
    /// Points by id.
    pub points: BTreeMap<u64, ColmapPoint3D>,
}

fn param_count(model: &str) -> Option<usize> {
    Some(match model {
        "SIMPLE_PINHOLE" => 3,
        "PINHOLE" => 4,
        "SIMPLE_RADIAL" => 4,
        "RADIAL" => 5,
        "OPENCV" => 8,
        "FULL_OPENCV" => 12,
        _ => return None,
    })
}

impl ColmapCamera {
    /// A `PINHOLE` camera, or `OPENCV` when the intrinsics carry distortion.
    pub fn from_intrinsics(id: u32, k: &CameraIntrinsics) -> Self {
        let (cx, cy) = (k.cx + 0.5, k.cy + 0.5);
        match k.distortion.filter(|d| !d.is_zero()) {
            None => Self {
                id,
                model: "PINHOLE".into(),
                width: k.width,
                height: k.height,
                params: vec![k.fx, k.fy, cx, cy],
            },
            Some(d) if d.k3 == 0.0 => Self {
                id,
                model: "OPENCV".into(),
                width: k.width,
                height: k.height,
                params: vec![k.fx, k.fy, cx, cy, d.k1, d.k2, d.p1, d.p2],
            },
            Some(d) => Self {
                id,
                model: "FULL_OPENCV".into(),
                width: k.width,
                height: k.height,
                params: vec![k.fx, k.fy, cx, cy, d.k1, d.k2, d.p1, d.p2, d.k3, 0.0, 0.0, 0.0],
            },
        }
    }

    /// The intrinsics of this camera in heapscan's pixel convention.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] for a model this reader does not map or a wrong parameter count.
    pub fn to_intrinsics(&self) -> Result<CameraIntrinsics> {
        let p = &self.params;
        if param_count(&self.model) != Some(p.len()) {
            return Err(Error::inconsistent(
                format!("camera {}", self.id),
                format!("{} with {} params", self.model, p.len()),
            ));
        }
        let (fx, fy, cx, cy, dist) = match self.model.as_str() {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], None),
            "PINHOLE" => (p[0], p[1], p[2], p[3], None),
            "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], Some(Distortion { k1: p[3], ..Default::default() })),
            "RADIAL" => {
                (p[0], p[0], p[1], p[2], Some(Distortion { k1: p[3], k2: p[4], ..Default::default() }))
            }
            "OPENCV" => {
                (p[0], p[1], p[2], p[3], Some(Distortion { k1: p[4], k2: p[5], p1: p[6], p2: p[7], k3: 0.0 }))
            }
            _ => {
                if p[9..].iter().any(|&c| c != 0.0) {
                    return Err(Error::inconsistent(
                        format!("camera {}", self.id),
                        "FULL_OPENCV with k4..k6 (rational model) is not supported",
                    ));
                }
                (
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    Some(Distortion { k1: p[4], k2: p[5], p1: p[6], p2: p[7], k3: p[8] }),
                )
            }
        };
        Ok(CameraIntrinsics {
            width: self.width,
            height: self.height,
            fx,
            fy,
            cx: cx - 0.5,
            cy: cy - 0.5,
            distortion: dist,
        })
    }
}

/// Data lines of a COLMAP text file: comments and blank lines dropped, 1-based line numbers kept.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.starts_with('#'))
}

fn num<T: std::str::FromStr>(path: &Path, line: usize, tok: Option<&str>, what: &str) -> Result<T> {
    let t = tok.ok_or_else(|| Error::malformed(path, format!("line {line}: missing {what}")))?;
    t.parse().map_err(|_| Error::malformed(path, format!("line {line}: bad {what} {t:?}")))
}

fn read_text(path: &Path) -> Result<String> {
    String::from_utf8(read_bytes(path)?).map_err(|_| Error::malformed(path, "not UTF-8 text"))
}

impl ColmapModel {
    /// Reads `cameras.txt`, `images.txt` and `points3D.txt` from a folder.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file and line: bad numbers, unknown camera models, wrong parameter
    /// counts, images that refer to missing cameras, tracks that refer to missing images or keypoints.
    pub fn read_text(dir: &Path) -> Result<Self> {
        let mut model = Self::default();
        // The line each id was first given on, so that a second one names both.
        let mut first_line: BTreeMap<(u8, u64), usize> = BTreeMap::new();
        let mut once =
            |path: &Path, kind: u8, id: u64, ln: usize, what: &str| match first_line.insert((kind, id), ln) {
                Some(first) => {
                    Err(Error::malformed(path, format!("line {ln}: {what} {id} is already on line {first}")))
                }
                None => Ok(()),
            };
        let path = dir.join("cameras.txt");
        for (ln, line) in data_lines(&read_text(&path)?).filter(|(_, l)| !l.is_empty()) {
            let mut t = line.split_whitespace();
            let id: u32 = num(&path, ln, t.next(), "camera id")?;
            once(&path, 0, u64::from(id), ln, "camera id")?;
            let m = t.next().ok_or_else(|| Error::malformed(&path, format!("line {ln}: missing model")))?;
            let n = param_count(m)
                .ok_or_else(|| Error::malformed(&path, format!("line {ln}: unknown model {m:?}")))?;
            let width = num(&path, ln, t.next(), "width")?;
            let height = num(&path, ln, t.next(), "height")?;
            let params: Vec<f64> = t.map(|s| num(&path, ln, Some(s), "parameter")).collect::<Result<_>>()?;
            if params.len() != n {
                return Err(Error::malformed(
                    &path,
                    format!("line {ln}: {m} takes {n} parameters, found {}", params.len()),
                ));
            }
            model.cameras.insert(id, ColmapCamera { id, model: m.to_string(), width, height, params });
        }
        let path = dir.join("images.txt");
        let text = read_text(&path)?;
        let mut lines = data_lines(&text);
        while let Some((ln, line)) = lines.next() {
            if line.is_empty() {
                continue;
            }
            let mut t = line.split_whitespace();
            let id: u32 = num(&path, ln, t.next(), "image id")?;
            once(&path, 1, u64::from(id), ln, "image id")?;
            let q: Vec<f64> =
                (0..4).map(|_| num(&path, ln, t.next(), "quaternion")).collect::<Result<_>>()?;
            let tr: Vec<f64> =
                (0..3).map(|_| num(&path, ln, t.next(), "translation")).collect::<Result<_>>()?;
            let camera_id: u32 = num(&path, ln, t.next(), "camera id")?;
            let name = t.collect::<Vec<_>>().join(" ");
            if name.is_empty() {
                return Err(Error::malformed(&path, format!("line {ln}: missing image name")));
            }
            if !model.cameras.contains_key(&camera_id) {
                return Err(Error::malformed(
                    &path,
                    format!("line {ln}: camera {camera_id} is not in cameras.txt"),
                ));
            }
            let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
            if quat.norm() <= 1e-12 || !quat.norm().is_finite() {
                return Err(Error::malformed(&path, format!("line {ln}: zero quaternion")));
            }
            let cam_from_world = Isometry3::from_parts(
                Translation3::new(tr[0], tr[1], tr[2]),
                UnitQuaternion::from_quaternion(quat),
            );
            let (ln2, pts) = lines.next().unwrap_or((ln + 1, ""));
            let toks: Vec<&str> = pts.split_whitespace().collect();
            if !toks.len().is_multiple_of(3) {
                return Err(Error::malformed(&path, format!("line {ln2}: POINTS2D needs triples (x y id)")));
            }
            let mut points2d = Vec::with_capacity(toks.len() / 3);
            for c in toks.chunks(3) {
                let x: f64 = num(&path, ln2, Some(c[0]), "keypoint x")?;
                let y: f64 = num(&path, ln2, Some(c[1]), "keypoint y")?;
                let pid: i64 = num(&path, ln2, Some(c[2]), "point id")?;
                points2d.push(([x, y], u64::try_from(pid).ok()));
            }
            model.images.insert(id, ColmapImage { id, cam_from_world, camera_id, name, points2d });
        }
        let path = dir.join("points3D.txt");
        for (ln, line) in data_lines(&read_text(&path)?).filter(|(_, l)| !l.is_empty()) {
            let mut t = line.split_whitespace();
            let id: u64 = num(&path, ln, t.next(), "point id")?;
            once(&path, 2, id, ln, "point id")?;
            let xyz: Vec<f64> =
                (0..3).map(|_| num(&path, ln, t.next(), "coordinate")).collect::<Result<_>>()?;
            let rgb: Vec<u8> = (0..3).map(|_| num(&path, ln, t.next(), "colour")).collect::<Result<_>>()?;
            let error: f64 = num(&path, ln, t.next(), "error")?;
            let rest: Vec<&str> = t.collect();
            if !rest.len().is_multiple_of(2) {
                return Err(Error::malformed(
                    &path,
                    format!("line {ln}: TRACK needs pairs (image id, keypoint index)"),
                ));
            }
            let mut track = Vec::with_capacity(rest.len() / 2);
            for c in rest.chunks(2) {
                let img: u32 = num(&path, ln, Some(c[0]), "track image id")?;
                let kp: u32 = num(&path, ln, Some(c[1]), "track keypoint index")?;
                let ok = model.images.get(&img).is_some_and(|i| (kp as usize) < i.points2d.len());
                if !ok {
                    return Err(Error::malformed(
                        &path,
                        format!("line {ln}: track entry ({img}, {kp}) has no keypoint"),
                    ));
                }
                track.push((img, kp));
            }
            let point_in_world = Point3::new(xyz[0], xyz[1], xyz[2]);
            model.points.insert(
                id,
                ColmapPoint3D { id, point_in_world, rgb: [rgb[0], rgb[1], rgb[2]], error, track },
            );
        }
        Ok(model)
    }

    /// Writes the three text files into `dir` (created if missing), each atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the folder or a file cannot be written.
    pub fn write_text(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let mut s = String::from(
            "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
        );
        let _ = writeln!(s, "# Number of cameras: {}", self.cameras.len());
        for c in self.cameras.values() {
            let _ = write!(s, "{} {} {} {}", c.id, c.model, c.width, c.height);
            for p in &c.params {
                let _ = write!(s, " {p}");
            }
            s.push('\n');
        }
        write_atomic(&dir.join("cameras.txt"), |w| w.write_all(s.as_bytes()))?;

        let mut s = String::from(
            "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
        );
        let obs: usize = self.images.values().map(|i| i.points2d.len()).sum();
        let _ = writeln!(
            s,
            "# Number of images: {}, mean observations per image: {}",
            self.images.len(),
            obs as f64 / self.images.len().max(1) as f64
        );
        for i in self.images.values() {
            let q = i.cam_from_world.rotation.quaternion();
            let t = i.cam_from_world.translation.vector;
            let _ = writeln!(
                s,
                "{} {} {} {} {} {} {} {} {} {}",
                i.id, q.w, q.i, q.j, q.k, t.x, t.y, t.z, i.camera_id, i.name
            );
            let pts: Vec<String> = i
                .points2d
                .iter()
                .map(|(xy, id)| format!("{} {} {}", xy[0], xy[1], id.map_or(-1, |v| v as i64)))
                .collect();
            let _ = writeln!(s, "{}", pts.join(" "));
        }
        write_atomic(&dir.join("images.txt"), |w| w.write_all(s.as_bytes()))?;

        let mut s = String::from(
            "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
        );
        let track: usize = self.points.values().map(|p| p.track.len()).sum();
        let _ = writeln!(
            s,
            "# Number of points: {}, mean track length: {}",
            self.points.len(),
            track as f64 / self.points.len().max(1) as f64
        );
        for p in self.points.values() {
            let w = p.point_in_world;
            let _ = write!(
                s,
                "{} {} {} {} {} {} {} {}",
                p.id, w.x, w.y, w.z, p.rgb[0], p.rgb[1], p.rgb[2], p.error
            );
            for (img, kp) in &p.track {
                let _ = write!(s, " {img} {kp}");
            }
            s.push('\n');
        }
        write_atomic(&dir.join("points3D.txt"), |w| w.write_all(s.as_bytes()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn sample() -> ColmapModel {
        let k = CameraIntrinsics::pinhole(1600, 1200, 1180.5, 1180.5, 799.5, 599.5);
        let mut m = ColmapModel::default();
        m.cameras.insert(1, ColmapCamera::from_intrinsics(1, &k));
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, -1.0, 4.0),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.7),
        );
        m.images.insert(
            3,
            ColmapImage {
                id: 3,
                cam_from_world: pose,
                camera_id: 1,
                name: "IMG_0003.jpg".into(),
                points2d: vec![([10.5, 20.25], Some(7)), ([1.0, 2.0], None)],
            },
        );
        m.points.insert(
            7,
            ColmapPoint3D {
                id: 7,
                point_in_world: Point3::new(0.1, 0.2, 0.3),
                rgb: [1, 2, 3],
                error: 0.25,
                track: vec![(3, 0)],
            },
        );
        m
    }

    #[test]
    fn round_trip_and_principal_point_convention() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = sample();
        m.write_text(dir.path())?;
        let back = ColmapModel::read_text(dir.path())?;
        assert_eq!(back.cameras, m.cameras);
        assert_eq!(back.points, m.points);
        let (a, b) = (&back.images[&3], &m.images[&3]);
        assert_eq!(a.points2d, b.points2d);
        assert!((a.cam_from_world.to_homogeneous() - b.cam_from_world.to_homogeneous()).norm() < 1e-12);
        assert_eq!(back.cameras[&1].params[2], 800.0, "COLMAP's principal point is ours + 0.5");
        let k = back.cameras[&1].to_intrinsics()?;
        assert_eq!((k.cx, k.cy), (799.5, 599.5));
        Ok(())
    }

    #[test]
    fn rejects_inconsistent_models() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        sample().write_text(dir.path())?;
        let cams = dir.path().join("cameras.txt");
        std::fs::write(&cams, "1 PINHOLE 1600 1200 1180.5 1180.5 800\n").expect("write");
        let err = ColmapModel::read_text(dir.path()).expect_err("params").to_string();
        assert!(err.contains("cameras.txt") && err.contains("4 parameters"), "{err}");
        std::fs::write(&cams, "2 PINHOLE 1600 1200 1180.5 1180.5 800 600\n").expect("write");
        let err = ColmapModel::read_text(dir.path()).expect_err("camera").to_string();
        assert!(err.contains("images.txt") && err.contains("camera 1"), "{err}");
        std::fs::write(&cams, "1 FISHEYE 1600 1200 1 2 3\n").expect("write");
        assert!(ColmapModel::read_text(dir.path()).expect_err("model").to_string().contains("unknown model"));
        sample().write_text(dir.path())?;
        std::fs::write(dir.path().join("points3D.txt"), "7 0.1 0.2 0.3 1 2 3 0.25 3 5\n").expect("write");
        assert!(ColmapModel::read_text(dir.path()).expect_err("track").to_string().contains("no keypoint"));
        std::fs::write(dir.path().join("points3D.txt"), "7 0.1 0.2\n").expect("write");
        assert!(ColmapModel::read_text(dir.path()).expect_err("short").to_string().contains("missing"));
        // An id given twice is refused with both lines, not the last one silently kept.
        sample().write_text(dir.path())?;
        std::fs::write(&cams, "1 PINHOLE 1600 1200 1 1 800 600\n\n1 PINHOLE 1600 1200 2 2 800 600\n")
            .expect("write");
        let err = ColmapModel::read_text(dir.path()).expect_err("camera twice").to_string();
        assert!(
            err.contains("cameras.txt") && err.contains("line 3: camera id 1 is already on line 1"),
            "{err}"
        );
        sample().write_text(dir.path())?;
        let points = dir.path().join("points3D.txt");
        let text = std::fs::read_to_string(&points).expect("read");
        let line = text.lines().find(|l| !l.starts_with('#')).expect("a point").to_string();
        std::fs::write(&points, format!("{text}{line}\n")).expect("write");
        let err = ColmapModel::read_text(dir.path()).expect_err("point twice").to_string();
        assert!(err.contains("points3D.txt") && err.contains("is already on line"), "{err}");
        Ok(())
    }
}
