//! Measures of a mesh, each reported with its watertight and manifold status.

use heapscan_pointcloud::TriangleMesh;
use serde::Serialize;

use crate::topology::{Topology, topology};

/// What [`measure`] reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeshReport {
    /// Topology (watertight, manifold, components, Euler characteristic).
    pub topology: Topology,
    /// Enclosed volume (m³) by the divergence theorem; `None` unless the mesh is watertight, since an open
    /// mesh's "volume" depends on where the origin is.
    pub volume_m3: Option<f64>,
    /// The same volume by parry3d's mass properties, as an independent cross-check; `None` when open.
    pub volume_parry_m3: Option<f64>,
    /// Surface area (m²).
    pub area_m2: f64,
    /// Axis-aligned bounds `[min, max]`.
    pub bounds: Option<[[f64; 3]; 2]>,
}

/// Topology, volume and area of `mesh`.
pub fn measure(mesh: &TriangleMesh) -> MeshReport {
    let topology = topology(mesh);
    let bounds = mesh.vertices.first().map(|first| {
        mesh.vertices.iter().fold([[first.x, first.y, first.z]; 2], |[lo, hi], v| {
            [
                [lo[0].min(v.x), lo[1].min(v.y), lo[2].min(v.z)],
                [hi[0].max(v.x), hi[1].max(v.y), hi[2].max(v.z)],
            ]
        })
    });
    let watertight = topology.watertight;
    MeshReport {
        volume_m3: watertight.then(|| mesh.signed_volume()),
        volume_parry_m3: watertight.then(|| {
            parry3d_f64::mass_properties::details::trimesh_signed_volume_and_center_of_mass(
                &mesh.vertices,
                &mesh.faces,
            )
            .0
        }),
        area_m2: mesh.area(),
        bounds,
        topology,
    }
}
