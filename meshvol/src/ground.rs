//! Heap volume: a surface open at its foot, closed against a ground plane. The plane is given or fitted by RANSAC
//! on the vertices of the mesh's boundary — the foot of an open heap surface — (on all vertices for a closed
//! mesh), refined by least squares on the inliers; the volume is the integral of the surface's height above the plane, with each
//! triangle clipped exactly at the plane (the parts below it do not count).

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::{NormalNear, ransac_plane_near};
use serde::Serialize;

use crate::topology::{edge_groups, edge_uses};
use crate::{Error, Result};

/// A plane `normal · p = offset`, normal of unit length pointing up (toward the heap).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Signed distance of the plane from the origin along the normal (m).
    pub offset: f64,
}

impl Plane {
    /// Height of `p` above the plane (m).
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        Vector3::from(self.normal).dot(&p.coords) - self.offset
    }
}

/// Options of [`fit_ground`].
#[derive(Debug, Clone, Copy)]
pub struct GroundOptions {
    /// Inlier distance as a fraction of the bounding-box diagonal.
    pub threshold_rel: f64,
    /// RANSAC iterations.
    pub iterations: usize,
    /// Seed of the sampling.
    pub seed: u64,
    /// Where up is, when known (the cameras' up): the ground's normal must lie within [`Self::max_tilt_deg`] of
    /// it, so that a wall with more points on it than the ground is not taken for the ground. `None`: any plane.
    pub up: Option<[f64; 3]>,
    /// Largest angle between the ground's normal and `up` (degrees).
    pub max_tilt_deg: f64,
}

impl Default for GroundOptions {
    fn default() -> Self {
        Self { threshold_rel: 0.002, iterations: 500, seed: 7, up: None, max_tilt_deg: 30.0 }
    }
}

/// Fits the ground plane to the mesh's boundary vertices (all vertices when it has fewer than 3); the normal is
/// oriented so that the mesh lies above.
///
/// # Errors
/// [`Error::PointCloud`] (inconsistent input) for fewer than 3 vertices or when no plane is found.
pub fn fit_ground(mesh: &TriangleMesh, options: &GroundOptions) -> Result<Plane> {
    let uses = edge_uses(mesh);
    let mut on_boundary = vec![false; mesh.vertices.len()];
    for g in edge_groups(&uses).filter(|g| g.len() == 1) {
        on_boundary[g[0].a as usize] = true;
        on_boundary[g[0].b as usize] = true;
    }
    let foot: Vec<Point3<f64>> =
        mesh.vertices.iter().zip(&on_boundary).filter(|(_, b)| **b).map(|(p, _)| *p).collect();
    let v: &[Point3<f64>] = if foot.len() >= 3 { &foot } else { &mesh.vertices };
    ransac_plane(v, &mesh.vertices, options)
}

/// Fits the ground plane to a cloud that shows the ground around the heap (the samples a surface was made from):
/// RANSAC takes the plane with the most samples on it, then least squares refines it; the normal is oriented so
/// that the samples lie above on average.
///
/// # Errors
/// [`Error::PointCloud`] (inconsistent input) for fewer than 3 points or when no plane is found.
pub fn fit_ground_to_points(points: &[Point3<f64>], options: &GroundOptions) -> Result<Plane> {
    ransac_plane(points, points, options)
}

/// RANSAC and least-squares plane through `v`, oriented so that `above` lies on its positive side on average.
fn ransac_plane(v: &[Point3<f64>], above: &[Point3<f64>], options: &GroundOptions) -> Result<Plane> {
    let bad = |why: &str| Error::PointCloud(heapscan_pointcloud::Error::inconsistent("ground plane", why));
    if v.len() < 3 {
        return Err(bad("fewer than 3 vertices"));
    }
    let (lo, hi) = v.iter().fold((v[0], v[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let threshold = options.threshold_rel * (hi - lo).norm();
    let near =
        options.up.map(|up| NormalNear { axis: Vector3::from(up), max_angle_deg: options.max_tilt_deg });
    let fit = ransac_plane_near(v, threshold, options.iterations, options.seed, near.as_ref()).ok_or_else(
        || {
            bad(if near.is_some() {
                "no plane within the tilt limit of up, or all vertex triples are collinear"
            } else {
                "all vertex triples are collinear"
            })
        },
    )?;
    let (mut normal, mut offset) = (fit.normal, fit.offset);
    // Up is where the mesh is (or the up given).
    let side = match options.up {
        Some(up) => normal.dot(&Vector3::from(up)),
        None => above.iter().map(|p| normal.dot(&p.coords) - offset).sum::<f64>(),
    };
    if side < 0.0 {
        normal = -normal;
        offset = -offset;
    }
    Ok(Plane { normal: normal.into(), offset })
}

/// Volume between the surface and the plane, counting only what lies above the plane. Faces must wind
/// counter-clockwise seen from above (outward for a heap); the result is then positive.
pub fn volume_above(mesh: &TriangleMesh, plane: &Plane) -> f64 {
    let n = Vector3::from(plane.normal);
    // An orthonormal frame (e1, e2, n) to measure projected areas in.
    let e1 = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = (e1 - n * n.dot(&e1)).normalize();
    let e2 = n.cross(&e1);
    let mut total = 0.0;
    for k in 0..mesh.faces.len() {
        let tri = mesh.triangle(k);
        let h = tri.map(|p| plane.height(&p));
        // Clip the triangle to h >= 0 (Sutherland–Hodgman against one plane).
        let mut poly: Vec<(Point3<f64>, f64)> = Vec::with_capacity(4);
        for i in 0..3 {
            let (p, hp) = (tri[i], h[i]);
            let (q, hq) = (tri[(i + 1) % 3], h[(i + 1) % 3]);
            if hp >= 0.0 {
                poly.push((p, hp));
            }
            if (hp >= 0.0) != (hq >= 0.0) {
                let t = hp / (hp - hq);
                poly.push((p + (q - p) * t, 0.0));
            }
        }
        for j in 1..poly.len().saturating_sub(1) {
            let (a, b, c) = (poly[0], poly[j], poly[j + 1]);
            let (ab, ac) = (b.0 - a.0, c.0 - a.0);
            let area = 0.5 * (ab.dot(&e1) * ac.dot(&e2) - ac.dot(&e1) * ab.dot(&e2));
            total += area * (a.1 + b.1 + c.1) / 3.0;
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tilted_pyramid_on_a_tilted_ground() {
        // Square pyramid of base 2 x 2 and height 1 (volume 4/3) with a skirt of ground around it, all in a
        // frame rotated 20° about x and shifted.
        let mut verts =
            vec![[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut faces = vec![[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]];
        // Ground ring: 8 vertices at ±2 around, triangulated to the base square.
        let ring = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]];
        for r in ring {
            verts.push([r[0], r[1], 0.0]);
        }
        for i in 0..4u32 {
            let (b0, b1, r0, r1) = (i, (i + 1) % 4, 5 + i, 5 + (i + 1) % 4);
            faces.push([r0, r1, b1]);
            faces.push([r0, b1, b0]);
        }
        let (c, s) = (20f64.to_radians().cos(), 20f64.to_radians().sin());
        let mesh = TriangleMesh {
            vertices: verts
                .iter()
                .map(|p| Point3::new(p[0] + 3.0, c * p[1] - s * p[2] - 1.0, s * p[1] + c * p[2] + 5.0))
                .collect(),
            faces,
        };
        let plane = fit_ground(&mesh, &GroundOptions::default()).expect("plane");
        let n = Vector3::from(plane.normal);
        assert!((n - Vector3::new(0.0, -s, c)).norm() < 1e-9, "{n}");
        let v = volume_above(&mesh, &plane);
        assert!((v - 4.0 / 3.0).abs() < 1e-9, "{v}");
        // A plane half-way up cuts the pyramid: only the top (a pyramid of half the size) counts.
        let up = Plane { normal: plane.normal, offset: plane.offset + 0.5 };
        assert!((volume_above(&mesh, &up) - 4.0 / 3.0 / 8.0).abs() < 1e-9);
    }
}
