//! A picture of a mesh: orthographic view from an azimuth and elevation, z-buffered, Lambert-shaded; faces seen
//! from behind are drawn red, so holes and flipped faces show at a glance.

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

/// Options of [`render`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Image width (px, default 800).
    pub width: u32,
    /// Image height (px, default 600).
    pub height: u32,
    /// Direction to the viewer about the up axis, from +x toward +y (degrees, default 30).
    pub azimuth_deg: f64,
    /// Height of the viewer above the horizon (degrees, default 35).
    pub elevation_deg: f64,
    /// The up axis (default +z, the ENU frame of the heaps).
    pub up: [f64; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { width: 800, height: 600, azimuth_deg: 30.0, elevation_deg: 35.0, up: [0.0, 0.0, 1.0] }
    }
}

/// An RGB picture, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendering {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

const FRONT: [f64; 3] = [170.0, 190.0, 215.0];
const BACK: [f64; 3] = [215.0, 60.0, 50.0];

/// Renders the mesh to fit the picture.
pub fn render(mesh: &TriangleMesh, options: &RenderOptions) -> Rendering {
    let (w, h) = (options.width.max(1) as usize, options.height.max(1) as usize);
    let mut rgb = vec![255u8; w * h * 3];
    let mut depth = vec![f64::NEG_INFINITY; w * h];
    if mesh.vertices.is_empty() {
        return Rendering { width: w as u32, height: h as u32, rgb };
    }
    let (az, el) = (options.azimuth_deg.to_radians(), options.elevation_deg.to_radians());
    let mut up = Vector3::from(options.up);
    if up.iter().any(|c| !c.is_finite()) || up.norm() <= 0.0 {
        up = Vector3::z();
    }
    let up = up.normalize();
    // A horizontal frame around `up`.
    let x0 = if up.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = (x0 - up * up.dot(&x0)).normalize();
    let e2 = up.cross(&e1);
    let to_viewer = (e1 * az.cos() + e2 * az.sin()) * el.cos() + up * el.sin();
    let right = {
        let r = up.cross(&to_viewer);
        if r.norm() > 1e-9 { r.normalize() } else { e2 }
    };
    let cam_up = to_viewer.cross(&right);
    let (lo, hi) =
        mesh.vertices.iter().fold((mesh.vertices[0], mesh.vertices[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let centre = Point3::from((lo.coords + hi.coords) / 2.0);
    let radius = ((hi - lo).norm() / 2.0).max(f64::MIN_POSITIVE);
    let scale = 0.92 * (w.min(h) as f64) / (2.0 * radius);
    let project = |p: &Point3<f64>| -> [f64; 3] {
        let d = p - centre;
        [w as f64 / 2.0 + scale * d.dot(&right), h as f64 / 2.0 - scale * d.dot(&cam_up), d.dot(&to_viewer)]
    };
    let screen: Vec<[f64; 3]> = mesh.vertices.iter().map(project).collect();
    // Light from over the viewer's left shoulder.
    let light = (to_viewer * 2.0 + cam_up - right).normalize();
    for (k, face) in mesh.faces.iter().enumerate() {
        let [a, b, c] = face.map(|i| screen[i as usize]);
        let [pa, pb, pc] = mesh.triangle(k);
        let normal = (pb - pa).cross(&(pc - pa));
        let Some(normal) = normal.try_normalize(0.0) else { continue };
        let facing = normal.dot(&to_viewer);
        // The picture starts white; front faces blue-grey, back faces red.
        let base = if facing >= 0.0 { FRONT } else { BACK };
        let shade = 0.3 + 0.7 * normal.dot(&light).abs();
        let colour = base.map(|c| (c * shade).clamp(0.0, 255.0) as u8);
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x_min = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
        let x_max = (a[0].max(b[0]).max(c[0]).ceil() as usize).min(w - 1);
        let y_min = a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize;
        let y_max = (a[1].max(b[1]).max(c[1]).ceil() as usize).min(h - 1);
        if a[0].max(b[0]).max(c[0]) < 0.0 || a[1].max(b[1]).max(c[1]) < 0.0 {
            continue;
        }
        for y in y_min..=y_max {
            for x in x_min..=x_max {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let wa = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) / area;
                let wb = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let z = wa * a[2] + wb * b[2] + wc * c[2];
                let i = y * w + x;
                if z > depth[i] {
                    depth[i] = z;
                    rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
                }
            }
        }
    }
    Rendering { width: w as u32, height: h as u32, rgb }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cube_fills_the_middle_and_shows_only_front_faces() {
        let cube = TriangleMesh::cuboid(Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0));
        let r = render(&cube, &RenderOptions { width: 64, height: 64, ..RenderOptions::default() });
        let px = |x: usize, y: usize| &r.rgb[3 * (y * 64 + x)..3 * (y * 64 + x) + 3];
        assert_eq!(px(0, 0), &[255, 255, 255], "the corner is background");
        let centre = px(32, 32);
        assert!(centre != [255, 255, 255] && centre[2] > centre[0], "front faces are blue-grey: {centre:?}");
        // Flipped, the cube shows its inside faces: red.
        let mut flipped = cube.clone();
        flipped.faces.iter_mut().for_each(|f| f.swap(1, 2));
        let r = render(&flipped, &RenderOptions { width: 64, height: 64, ..RenderOptions::default() });
        let c = &r.rgb[3 * (32 * 64 + 32)..3 * (32 * 64 + 32) + 3];
        assert!(c[0] > c[2], "back faces are red: {c:?}");
    }
}
