//! Volumes of the `shapes` fixture meshes through every mesh format, against the analytic values.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::shapes::{ShapesOptions, catalogue, make_shape};
use heapscan_meshvol::io::{read_mesh, write_mesh};
use heapscan_meshvol::{RepairOptions, measure, repair};

/// Relative volume error of the meshed shapes at 256 segments (the meshes are inscribed polyhedra).
const MESH_VOLUME_REL_TOL: f64 = 1e-3;
/// Single-precision formats (STL) round coordinates: relative volume change allowed by the round trip.
const F32_ROUND_TRIP_REL: f64 = 1e-6;

#[test]
fn fixture_meshes_are_watertight_with_analytic_volumes_in_every_format() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = ShapesOptions { points: 10, ..ShapesOptions::default() };
    for (name, shape, centre) in catalogue() {
        let (mesh, _) = make_shape(&shape, centre, &opts, 1);
        let r = measure(&mesh);
        assert!(r.topology.watertight, "{name}: {:?}", r.topology);
        assert_eq!(heapscan_meshvol::self_intersections(&mesh).pairs, 0, "{name} does not cross itself");
        let genus_euler = if name == "torus" { 0 } else { 2 };
        assert_eq!(r.topology.euler_characteristic, genus_euler, "{name}");
        let v = r.volume_m3.expect("closed");
        let vp = r.volume_parry_m3.expect("closed");
        assert!((vp / v - 1.0).abs() < 1e-12, "{name}: parry3d's mass properties agree: {vp} vs {v}");
        assert!((v / shape.volume() - 1.0).abs() < MESH_VOLUME_REL_TOL, "{name}: {v} vs {}", shape.volume());
        for ext in ["ply", "obj", "stl", "off"] {
            let p = dir.path().join(format!("{name}.{ext}"));
            write_mesh(&p, &mesh).expect("write");
            let back = read_mesh(&p).expect("read");
            let rb = measure(&back);
            assert!(rb.topology.watertight, "{name}.{ext}");
            let vb = rb.volume_m3.expect("closed");
            assert!((vb / v - 1.0).abs() < F32_ROUND_TRIP_REL, "{name}.{ext}: {vb} vs {v}");
        }
        // Turned inside out, repair orients it outward again.
        let mut inside_out = mesh.clone();
        inside_out.faces.iter_mut().for_each(|f| f.swap(1, 2));
        repair(&mut inside_out, &RepairOptions::default());
        assert!((inside_out.signed_volume() - v).abs() < 1e-12 * v.max(1.0), "{name}");
    }
}
