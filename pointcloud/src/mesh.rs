//! Triangle meshes: vertices (f64, metres) and faces, with PLY I/O and the two measures every stage needs.

use std::path::Path;

use nalgebra::Point3;

use crate::error::{Error, Result};
use crate::io::ply::{self, PlyColumn, PlyEncoding, PlyOutElement, PlyType};
use crate::io::{read_bytes, write_atomic};

/// An indexed triangle mesh; faces wind counter-clockwise seen from outside.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Vertex indices of each triangle.
    pub faces: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// An axis-aligned box from `min` to `max`: 8 vertices, 12 outward-wound triangles.
    pub fn cuboid(min: Point3<f64>, max: Point3<f64>) -> Self {
        let vertices = (0..8)
            .map(|i| {
                Point3::new(
                    if i & 1 == 0 { min.x } else { max.x },
                    if i >> 1 & 1 == 0 { min.y } else { max.y },
                    if i >> 2 & 1 == 0 { min.z } else { max.z },
                )
            })
            .collect();
        let faces = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        Self { vertices, faces }
    }

    /// Checks that every vertex is finite and every face index refers to a vertex.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming the first bad vertex or face.
    pub fn validate(&self) -> Result<()> {
        if let Some(i) =
            self.vertices.iter().position(|v| !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()))
        {
            return Err(Error::inconsistent(
                "mesh",
                format!("vertex {i} {:?} is not finite", self.vertices[i].coords.as_slice()),
            ));
        }
        let n = self.vertices.len() as u32;
        match self.faces.iter().position(|f| f.iter().any(|&i| i >= n)) {
            Some(k) => Err(Error::inconsistent(
                "mesh",
                format!("face {k} {:?} refers past the last of {n} vertices", self.faces[k]),
            )),
            None => Ok(()),
        }
    }

    /// The three corners of face `k`.
    pub fn triangle(&self, k: usize) -> [Point3<f64>; 3] {
        self.faces[k].map(|i| self.vertices[i as usize])
    }

    /// Signed enclosed volume by the divergence theorem (sum of tetrahedra to the origin); positive for a
    /// closed, outward-oriented mesh. Meaningless for an open mesh.
    pub fn signed_volume(&self) -> f64 {
        // Shift to the centroid of the vertices to keep the tetrahedra small and the sum exact-ish.
        let c = self.vertices.iter().fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / self.vertices.len().max(1) as f64;
        self.faces
            .iter()
            .map(|f| {
                let [a, b, d] = f.map(|i| self.vertices[i as usize].coords - c);
                a.dot(&b.cross(&d))
            })
            .sum::<f64>()
            / 6.0
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|k| {
                let [a, b, c] = self.triangle(k);
                (b - a).cross(&(c - a)).norm() * 0.5
            })
            .sum()
    }

    /// Appends another mesh, shifting its indices.
    pub fn append(&mut self, other: &TriangleMesh) {
        let off = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.faces.extend(other.faces.iter().map(|f| f.map(|i| i + off)));
    }

    /// Reads a PLY mesh (a `vertex` element with x y z and a `face` element with `vertex_indices` or
    /// `vertex_index`); polygons with more than 3 corners are fanned into triangles.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file: not PLY, truncated, no faces, an index out of range.
    pub fn read_ply(path: &Path) -> Result<Self> {
        let bytes = read_bytes(path)?;
        let data = ply::parse(&bytes).map_err(|r| Error::malformed(path, r))?;
        let v =
            data.element("vertex").ok_or_else(|| Error::malformed(path, "PLY file has no vertex element"))?;
        let col = |n: &str| v.scalar(n).map(|(c, _)| c);
        let (Some(x), Some(y), Some(z)) = (col("x"), col("y"), col("z")) else {
            return Err(Error::malformed(path, "vertex element lacks one of x, y, z"));
        };
        let vertices = (0..v.count).map(|i| Point3::new(x[i], y[i], z[i])).collect();
        let f = data.element("face").ok_or_else(|| Error::malformed(path, "PLY file has no face element"))?;
        let (offsets, idx) = f
            .list("vertex_indices")
            .or_else(|| f.list("vertex_index"))
            .ok_or_else(|| Error::malformed(path, "face element has no vertex_indices list"))?;
        let mut faces = Vec::with_capacity(f.count);
        for k in 0..f.count {
            let poly = &idx[offsets[k]..offsets[k + 1]];
            if poly.len() < 3 {
                return Err(Error::malformed(path, format!("face {k} has {} corners", poly.len())));
            }
            if poly.iter().any(|&i| i < 0.0) {
                return Err(Error::malformed(path, format!("face {k} has a negative index")));
            }
            for j in 1..poly.len() - 1 {
                faces.push([poly[0] as u32, poly[j] as u32, poly[j + 1] as u32]);
            }
        }
        let mesh = Self { vertices, faces };
        mesh.validate().map_err(|e| Error::malformed(path, e.to_string()))?;
        Ok(mesh)
    }

    /// Writes a PLY mesh (vertices as doubles) atomically.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] for a bad face index, [`Error::Io`] when the file cannot be written.
    pub fn write_ply(&self, path: &Path, encoding: PlyEncoding) -> Result<()> {
        self.validate()?;
        let mut cols = Vec::new();
        for (k, name) in ["x", "y", "z"].into_iter().enumerate() {
            cols.push(PlyColumn::Scalar(name, PlyType::F64, self.vertices.iter().map(|p| p[k]).collect()));
        }
        let vertex = PlyOutElement { name: "vertex", count: self.vertices.len(), columns: cols };
        let faces = self.faces.iter().map(|f| f.iter().map(|&i| i as f64).collect()).collect();
        let face = PlyOutElement {
            name: "face",
            count: self.faces.len(),
            columns: vec![PlyColumn::List("vertex_indices", PlyType::I32, faces)],
        };
        write_atomic(path, |w| ply::write(w, encoding, &[vertex, face]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(side: f64, shift: [f64; 3]) -> TriangleMesh {
        let min = Point3::from(shift);
        TriangleMesh::cuboid(min, min + nalgebra::Vector3::repeat(side))
    }

    #[test]
    fn cube_volume_and_area_are_analytic_and_shift_invariant() {
        let c = cube(2.0, [0.0; 3]);
        assert!((c.signed_volume() - 8.0).abs() < 1e-12);
        assert!((c.area() - 24.0).abs() < 1e-12);
        let far = cube(2.0, [1e3, -2e3, 5e2]);
        assert!((far.signed_volume() - 8.0).abs() < 1e-9);
        let mut flipped = c.clone();
        flipped.faces.iter_mut().for_each(|f| f.swap(1, 2));
        assert!((flipped.signed_volume() + 8.0).abs() < 1e-12);
    }

    #[test]
    fn ply_round_trip_and_malformed_meshes() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        for (name, enc) in [("a.ply", PlyEncoding::Ascii), ("b.ply", PlyEncoding::BinaryLittleEndian)] {
            let p = dir.path().join(name);
            let c = cube(0.5, [0.1, 0.2, 0.3]);
            c.write_ply(&p, enc)?;
            assert_eq!(TriangleMesh::read_ply(&p)?, c);
        }
        let p = dir.path().join("quad.ply");
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n").expect("write");
        let q = TriangleMesh::read_ply(&p)?;
        assert_eq!(q.faces, vec![[0, 1, 2], [0, 2, 3]]);
        assert!((q.area() - 1.0).abs() < 1e-12);
        let p = dir.path().join("oob.ply");
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n3 0 1 7\n").expect("write");
        let err = TriangleMesh::read_ply(&p).expect_err("index").to_string();
        assert!(err.contains("oob.ply") && err.contains("face 0"), "{err}");
        let p = dir.path().join("cloud.ply");
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").expect("write");
        assert!(TriangleMesh::read_ply(&p).expect_err("no faces").to_string().contains("no face element"));
        // A NaN vertex would make every measure NaN: refused, named.
        let p = dir.path().join("nan.ply");
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 0 0\n1 1 0\n3 0 1 2\n").expect("write");
        let err = TriangleMesh::read_ply(&p).expect_err("nan").to_string();
        assert!(err.contains("nan.ply") && err.contains("vertex 1") && err.contains("not finite"), "{err}");
        Ok(())
    }
}
