//! `visualization_msgs/msg/MarkerArray` for the grasp planner: a DELETEALL marker, then per instance a sphere at
//! the centroid (namespace `centroids`, id = instance id), an arrow along the surface normal (namespace
//! `normals`) and, where it has one, its oriented box as a translucent cube (namespace `boxes`), coloured by
//! class.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::extract::OrientedBox;
use crate::ros2::cdr::CdrWriter;
use crate::ros2::pointcloud2::{Stamp, header};

const ARROW: i32 = 0;
const CUBE: i32 = 1;
const SPHERE: i32 = 2;
const ADD: i32 = 0;
const DELETEALL: i32 = 3;

/// One instance's centroid marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentroidMarker {
    /// Instance id (the marker id).
    pub id: u32,
    /// Centroid (m).
    pub centroid: [f32; 3],
    /// Unit surface normal at the centroid.
    pub normal: [f32; 3],
    /// Colour (0–255).
    pub color: [u8; 3],
    /// The instance's box along its principal axes.
    pub obb: Option<OrientedBox>,
}

/// Sphere diameter (m).
const SPHERE_DIAMETER_M: f64 = 0.015;
/// No rotation (x y z w).
const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];
/// Opacity of the boxes.
const BOX_ALPHA: f32 = 0.35;
/// Arrow length (m).
const ARROW_LENGTH_M: f32 = 0.05;

struct MarkerFields<'a> {
    ns: &'a str,
    id: i32,
    kind: i32,
    action: i32,
    position: [f64; 3],
    /// x y z w.
    orientation: [f64; 4],
    scale: [f64; 3],
    color: [f32; 4],
    points: &'a [[f64; 3]],
}

fn marker(w: &mut CdrWriter, stamp: Stamp, frame_id: &str, m: &MarkerFields) {
    header(w, stamp, frame_id);
    w.string(m.ns);
    w.i32(m.id);
    w.i32(m.kind);
    w.i32(m.action);
    for c in m.position {
        w.f64(c);
    }
    for c in m.orientation {
        w.f64(c);
    }
    for c in m.scale {
        w.f64(c);
    }
    for c in m.color {
        w.f32(c);
    }
    w.i32(0); // lifetime: forever
    w.u32(0);
    w.u8(0); // frame_locked
    w.u32(m.points.len() as u32);
    for p in m.points {
        for c in p {
            w.f64(*c);
        }
    }
    w.u32(0); // colors
    w.string(""); // texture_resource
    header(w, Stamp::default(), ""); // texture: CompressedImage
    w.string("");
    w.bytes(&[]);
    w.u32(0); // uv_coordinates
    w.string(""); // text
    w.string(""); // mesh_resource
    w.string(""); // mesh_file.filename
    w.bytes(&[]);
    w.u8(0); // mesh_use_embedded_materials
}

/// Encodes the centroid markers of one frame as a CDR `MarkerArray`, DELETEALL first.
pub fn encode_marker_array(markers: &[CentroidMarker], stamp: Stamp, frame_id: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    let boxes = markers.iter().filter(|m| m.obb.is_some()).count();
    w.u32((1 + 2 * markers.len() + boxes) as u32);
    let none = MarkerFields {
        ns: "",
        id: 0,
        kind: SPHERE,
        action: DELETEALL,
        position: [0.0; 3],
        orientation: IDENTITY,
        scale: [1.0; 3],
        color: [0.0; 4],
        points: &[],
    };
    marker(&mut w, stamp, frame_id, &none);
    for m in markers {
        let c = m.color.map(|v| v as f32 / 255.0);
        let position = m.centroid.map(|v| v as f64);
        let sphere = MarkerFields {
            ns: "centroids",
            id: m.id as i32,
            kind: SPHERE,
            action: ADD,
            position,
            orientation: IDENTITY,
            scale: [SPHERE_DIAMETER_M; 3],
            color: [c[0], c[1], c[2], 1.0],
            points: &[],
        };
        marker(&mut w, stamp, frame_id, &sphere);
        let tip = [0, 1, 2].map(|k| (m.centroid[k] + ARROW_LENGTH_M * m.normal[k]) as f64);
        let arrow = MarkerFields {
            ns: "normals",
            id: m.id as i32,
            kind: ARROW,
            action: ADD,
            position: [0.0; 3],
            orientation: IDENTITY,
            scale: [0.004, 0.008, 0.0],
            color: [c[0], c[1], c[2], 1.0],
            points: &[position, tip],
        };
        marker(&mut w, stamp, frame_id, &arrow);
    }
    for m in markers {
        let Some(b) = m.obb else { continue };
        let c = m.color.map(|v| v as f32 / 255.0);
        let q = box_orientation(&b);
        let cube = MarkerFields {
            ns: "boxes",
            id: m.id as i32,
            kind: CUBE,
            action: ADD,
            position: b.centre.map(|v| v as f64),
            orientation: [q.i, q.j, q.k, q.w],
            scale: b.half_extents.map(|h| (2.0 * h as f64).max(1e-3)),
            color: [c[0], c[1], c[2], BOX_ALPHA],
            points: &[],
        };
        marker(&mut w, stamp, frame_id, &cube);
    }
    w.finish()
}

/// The rotation whose columns are the box's axes, the third flipped if they are left-handed.
fn box_orientation(b: &OrientedBox) -> UnitQuaternion<f64> {
    let a = b.axes.map(|r| Vector3::new(r[0] as f64, r[1] as f64, r[2] as f64));
    let third = if a[0].cross(&a[1]).dot(&a[2]) < 0.0 { -a[2] } else { a[2] };
    let m = Matrix3::from_columns(&[a[0], a[1], third]);
    // Principal axes are orthonormal to f32 precision; the nearest rotation absorbs the rest.
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m))
}
