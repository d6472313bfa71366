//! Point clouds: positions in metres (f32) with optional colours, normals and labels; PLY and PCD files.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::error::{Error, Result};
use crate::io::pcd::{self, PcdData, PcdEncoding, PcdField};
use crate::io::ply::{self, PlyColumn, PlyEncoding, PlyOutElement};
use crate::io::{read_bytes, write_atomic};

/// A point cloud. Attribute vectors, when present, hold one entry per point.
///
/// An *organized* cloud (`organized = Some((width, height))`) keeps one point per pixel in row-major order, NaN
/// where a pixel has no point, as `sensor_msgs/PointCloud2` and PCD do.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Positions in metres.
    pub positions: Vec<Point3<f32>>,
    /// 8-bit RGB colours.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Unit normals.
    pub normals: Option<Vec<Vector3<f32>>>,
    /// Per-point labels (instance or class ids).
    pub labels: Option<Vec<u32>>,
    /// `(width, height)` for an organized cloud.
    pub organized: Option<(u32, u32)>,
}

/// Which file format to write, and how.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    /// PLY, ASCII body.
    PlyAscii,
    /// PLY, binary little-endian body.
    PlyBinary,
    /// PCD, ASCII body.
    PcdAscii,
    /// PCD, binary body.
    PcdBinary,
}

impl CloudFormat {
    /// The binary variant of the format that the extension names (`.ply` or `.pcd`).
    ///
    /// # Errors
    /// [`Error::Malformed`] for another extension.
    pub fn binary_for(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("ply") => Ok(Self::PlyBinary),
            Some("pcd") => Ok(Self::PcdBinary),
            _ => Err(Error::malformed(path, "point clouds are read and written as .ply or .pcd")),
        }
    }
}

/// Whether a float column holds 0–1 colours rather than 0–255.
fn to_u8_channel(v: f64, unit_range: bool) -> u8 {
    let x = if unit_range { v * 255.0 } else { v };
    x.round().clamp(0.0, 255.0) as u8
}

impl PointCloud {
    /// A cloud of bare positions.
    pub fn from_positions(positions: Vec<Point3<f32>>) -> Self {
        Self { positions, ..Self::default() }
    }

    /// Number of points (including NaN placeholders of an organized cloud).
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Whether every position is finite (PCL's and ROS's `is_dense`).
    pub fn is_dense(&self) -> bool {
        self.positions.iter().all(|p| p.coords.iter().all(|c| c.is_finite()))
    }

    /// Checks that every attribute has one entry per point and the organization matches the length.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming the attribute.
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        let check = |name: &str, len: Option<usize>| match len {
            Some(l) if l != n => {
                Err(Error::inconsistent("point cloud", format!("{l} {name} for {n} points")))
            }
            _ => Ok(()),
        };
        check("colours", self.colors.as_ref().map(Vec::len))?;
        check("normals", self.normals.as_ref().map(Vec::len))?;
        check("labels", self.labels.as_ref().map(Vec::len))?;
        if let Some((w, h)) = self.organized
            && w as usize * h as usize != n
        {
            return Err(Error::inconsistent(
                "point cloud",
                format!("organized as {w}x{h} but has {n} points"),
            ));
        }
        Ok(())
    }

    /// Checks that every position is finite, for stages that cannot use NaN placeholders.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming `what` and the first bad point.
    pub fn check_finite(&self, what: &str) -> Result<()> {
        match self.positions.iter().position(|p| p.coords.iter().any(|c| !c.is_finite())) {
            Some(i) => {
                Err(Error::inconsistent(what, format!("point {i} is not finite ({:?})", self.positions[i])))
            }
            None => Ok(()),
        }
    }

    /// The points at `indices`, with their attributes; the result is unorganized.
    ///
    /// Indices must be in range (they come from this cloud's own queries).
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        PointCloud {
            positions: indices.iter().map(|&i| self.positions[i]).collect(),
            colors: self.colors.as_ref().map(|c| indices.iter().map(|&i| c[i]).collect()),
            normals: self.normals.as_ref().map(|n| indices.iter().map(|&i| n[i]).collect()),
            labels: self.labels.as_ref().map(|l| indices.iter().map(|&i| l[i]).collect()),
            organized: None,
        }
    }

    /// The cloud without its non-finite points (an organized cloud becomes dense and unorganized).
    pub fn dense(&self) -> PointCloud {
        let keep: Vec<usize> =
            (0..self.len()).filter(|&i| self.positions[i].coords.iter().all(|c| c.is_finite())).collect();
        self.select(&keep)
    }

    /// Reads a `.ply` or `.pcd` file.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file and the fault (truncated body, missing `x y z`, attribute counts
    /// that disagree, a format this reader does not know).
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = read_bytes(path)?;
        let cloud = match CloudFormat::binary_for(path)? {
            CloudFormat::PlyBinary | CloudFormat::PlyAscii => Self::from_ply_bytes(&bytes),
            CloudFormat::PcdBinary | CloudFormat::PcdAscii => Self::from_pcd_bytes(&bytes),
        }
        .map_err(|reason| Error::malformed(path, reason))?;
        Ok(cloud)
    }

    /// Writes the cloud atomically in `format`.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] for an invalid cloud, [`Error::Io`] when the file cannot be written.
    pub fn write(&self, path: &Path, format: CloudFormat) -> Result<()> {
        self.validate()?;
        match format {
            CloudFormat::PlyAscii | CloudFormat::PlyBinary => {
                let enc = if format == CloudFormat::PlyAscii {
                    PlyEncoding::Ascii
                } else {
                    PlyEncoding::BinaryLittleEndian
                };
                let el = self.ply_vertex_element();
                write_atomic(path, |w| ply::write(w, enc, &[el]))
            }
            CloudFormat::PcdAscii | CloudFormat::PcdBinary => {
                let enc =
                    if format == CloudFormat::PcdAscii { PcdEncoding::Ascii } else { PcdEncoding::Binary };
                let data = self.to_pcd(enc);
                write_atomic(path, |w| pcd::write(w, &data))
            }
        }
    }

    pub(crate) fn ply_vertex_element(&self) -> PlyOutElement<'static> {
        use crate::io::ply::PlyType::{F32, U8, U32};
        let mut cols = Vec::new();
        for (k, name) in ["x", "y", "z"].into_iter().enumerate() {
            cols.push(PlyColumn::Scalar(name, F32, self.positions.iter().map(|p| p[k] as f64).collect()));
        }
        if let Some(n) = &self.normals {
            for (k, name) in ["nx", "ny", "nz"].into_iter().enumerate() {
                cols.push(PlyColumn::Scalar(name, F32, n.iter().map(|v| v[k] as f64).collect()));
            }
        }
        if let Some(c) = &self.colors {
            for (k, name) in ["red", "green", "blue"].into_iter().enumerate() {
                cols.push(PlyColumn::Scalar(name, U8, c.iter().map(|v| v[k] as f64).collect()));
            }
        }
        if let Some(l) = &self.labels {
            cols.push(PlyColumn::Scalar("label", U32, l.iter().map(|&v| v as f64).collect()));
        }
        PlyOutElement { name: "vertex", count: self.len(), columns: cols }
    }

    /// Maps a PLY `vertex` element onto a cloud.
    pub(crate) fn from_ply_vertex(el: &ply::PlyElement) -> std::result::Result<Self, String> {
        let col = |name: &str| el.scalar(name).map(|(v, _)| v);
        let (Some(x), Some(y), Some(z)) = (col("x"), col("y"), col("z")) else {
            return Err("vertex element lacks one of the properties x, y, z".into());
        };
        let positions = (0..el.count).map(|i| Point3::new(x[i] as f32, y[i] as f32, z[i] as f32)).collect();
        let normals = match (col("nx"), col("ny"), col("nz")) {
            (Some(a), Some(b), Some(c)) => {
                Some((0..el.count).map(|i| Vector3::new(a[i] as f32, b[i] as f32, c[i] as f32)).collect())
            }
            (None, None, None) => None,
            _ => return Err("vertex element has some but not all of nx, ny, nz".into()),
        };
        let colour_names =
            [["red", "green", "blue"], ["r", "g", "b"], ["diffuse_red", "diffuse_green", "diffuse_blue"]];
        let mut colors = None;
        for names in colour_names {
            let cols: Vec<_> = names.iter().map(|n| el.scalar(n)).collect();
            match cols.as_slice() {
                [Some((r, t)), Some((g, _)), Some((b, _))] => {
                    let unit = matches!(t, ply::PlyType::F32 | ply::PlyType::F64);
                    colors = Some(
                        (0..el.count)
                            .map(|i| {
                                [
                                    to_u8_channel(r[i], unit),
                                    to_u8_channel(g[i], unit),
                                    to_u8_channel(b[i], unit),
                                ]
                            })
                            .collect(),
                    );
                    break;
                }
                [None, None, None] => {}
                _ => return Err(format!("vertex element has some but not all of {}", names.join(", "))),
            }
        }
        let labels = col("label").map(|l| l.iter().map(|&v| v.max(0.0) as u32).collect());
        Ok(Self { positions, colors, normals, labels, organized: None })
    }

    fn from_ply_bytes(bytes: &[u8]) -> std::result::Result<Self, String> {
        let data = ply::parse(bytes)?;
        let el = data.element("vertex").ok_or("PLY file has no vertex element")?;
        Self::from_ply_vertex(el)
    }

    fn to_pcd(&self, encoding: PcdEncoding) -> PcdData {
        let n = self.len();
        let field = |name: &str, size, kind, columns: Vec<Vec<f64>>| PcdField {
            name: name.to_string(),
            size,
            kind,
            count: columns.len(),
            columns,
        };
        let mut fields = Vec::new();
        for (k, name) in ["x", "y", "z"].into_iter().enumerate() {
            fields.push(field(name, 4, 'F', vec![self.positions.iter().map(|p| p[k] as f64).collect()]));
        }
        if let Some(c) = &self.colors {
            let packed = c
                .iter()
                .map(|c| f32::from_bits((c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32) as f64)
                .collect();
            fields.push(field("rgb", 4, 'F', vec![packed]));
        }
        if let Some(nrm) = &self.normals {
            for (k, name) in ["normal_x", "normal_y", "normal_z"].into_iter().enumerate() {
                fields.push(field(name, 4, 'F', vec![nrm.iter().map(|v| v[k] as f64).collect()]));
            }
        }
        if let Some(l) = &self.labels {
            fields.push(field("label", 4, 'U', vec![l.iter().map(|&v| v as f64).collect()]));
        }
        let (width, height) = match self.organized {
            Some((w, h)) => (w as usize, h as usize),
            None => (n, 1),
        };
        PcdData { width, height, fields, encoding }
    }

    fn from_pcd_bytes(bytes: &[u8]) -> std::result::Result<Self, String> {
        let d = pcd::parse(bytes)?;
        let n = d.len();
        let col = |name: &str| d.field(name).map(|f| &f.columns[0]);
        let (Some(x), Some(y), Some(z)) = (col("x"), col("y"), col("z")) else {
            return Err("PCD has no x, y, z fields".into());
        };
        let positions = (0..n).map(|i| Point3::new(x[i] as f32, y[i] as f32, z[i] as f32)).collect();
        let normals = match (col("normal_x"), col("normal_y"), col("normal_z")) {
            (Some(a), Some(b), Some(c)) => {
                Some((0..n).map(|i| Vector3::new(a[i] as f32, b[i] as f32, c[i] as f32)).collect())
            }
            (None, None, None) => None,
            _ => return Err("PCD has some but not all of normal_x, normal_y, normal_z".into()),
        };
        let colors = match d.field("rgb").or_else(|| d.field("rgba")) {
            Some(f) if f.size == 4 => Some(
                f.columns[0]
                    .iter()
                    .map(|&v| {
                        let bits = if f.kind == 'F' { (v as f32).to_bits() } else { v as u32 };
                        [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
                    })
                    .collect(),
            ),
            Some(f) => return Err(format!("field {} has SIZE {}; packed colour needs 4", f.name, f.size)),
            None => None,
        };
        let labels = col("label").map(|l| l.iter().map(|&v| v.max(0.0) as u32).collect());
        let organized = (d.height > 1).then_some((d.width as u32, d.height as u32));
        Ok(Self { positions, colors, normals, labels, organized })
    }
}

#[cfg(test)]
mod tests;
