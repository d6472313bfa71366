//! The heap fixture's true surface, open at its foot: volume against the RANSAC-fitted ground equals the exact
//! volume the fixture reports.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::heap::{HeapOptions, generate};
use heapscan_meshvol::{GroundOptions, fit_ground, measure, volume_above};
use heapscan_pointcloud::nalgebra::Vector3;

/// Relative agreement of the heap volume with the fixture's exact figure (both integrate the same mesh).
const HEAP_VOLUME_REL_TOL: f64 = 1e-9;

#[test]
fn heap_volume_against_the_fitted_ground_is_exact() {
    for seed in [3, 7] {
        let scene =
            generate(seed, &HeapOptions { width: 64, height: 48, views: 1, ..HeapOptions::default() })
                .expect("heap");
        let r = measure(&scene.mesh);
        assert!(!r.topology.watertight && r.volume_m3.is_none(), "the heap surface is open at its foot");
        let plane = fit_ground(&scene.mesh, &GroundOptions::default()).expect("ground");
        assert!(
            (Vector3::from(plane.normal) - Vector3::z()).norm() < 1e-9 && plane.offset.abs() < 1e-9,
            "{plane:?}"
        );
        let v = volume_above(&scene.mesh, &plane);
        assert!(
            (v / scene.volume_m3 - 1.0).abs() < HEAP_VOLUME_REL_TOL,
            "seed {seed}: {v} vs {}",
            scene.volume_m3
        );
    }
}
