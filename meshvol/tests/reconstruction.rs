//! Screened Poisson and ball pivoting against analytic surfaces, the `shapes` fixtures and a `heap` fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::{fibonacci_sphere, heap_cloud};
use heapscan_fixtures::shapes::{ShapesOptions, catalogue, make_shape};
use heapscan_meshvol::{
    BallPivotingOptions, Boundary, GroundOptions, PoissonOptions, ball_pivoting, distances,
    fit_ground_to_points, poisson, sample_surface, topology, volume_above,
};
use heapscan_pointcloud::nalgebra::Point3;

/// Poisson volume error on exact samples of the unit sphere at depth 7 (measured: −0.005 %).
const POISSON_SPHERE_VOLUME_REL: f64 = 2e-4;
/// Poisson vertices lie within this many extraction-lattice cells of the true sphere (measured: 0.09 cells).
const POISSON_SPHERE_MAX_DEV_CELLS: f64 = 0.25;
/// Poisson volume error on the noisy `shapes` fixtures at depth 7: the goal (measured ≤ 0.019 %; 0.33 %
/// on the box while the normals were point masses, which the screening pulled off the flat faces).
const POISSON_SHAPES_VOLUME_REL: f64 = 1e-3;
/// The whole hierarchy's residual after the default iterations, over its value after the cascade (measured 0.12:
/// the inner solves are inexact, so it does not fall every iteration).
const HIERARCHY_RESIDUAL_REL: f64 = 0.3;
/// Chamfer distance to the true mesh over the shape's size, both methods (measured ≤ 0.0066).
const SHAPES_CHAMFER_REL: f64 = 0.01;
/// Ball-pivoting volume error on 20k exact samples of the unit sphere (inscribed chords; measured −0.029 %).
const BPA_SPHERE_VOLUME_REL: f64 = 5e-4;
/// Ball-pivoting volume error on exact samples of the torus and capsule fixtures, closed (measured −0.18 %, −0.08 %).
const BPA_CLEAN_VOLUME_REL: f64 = 0.005;
/// Ball-pivoting volume error on the noisy sphere fixture, which it closes but for a few small holes
/// (measured −0.17 % to −0.38 %).
const BPA_NOISY_VOLUME_REL: f64 = 0.01;
/// Heap volume above the ground fitted to the cloud by Poisson (measured: +0.008 % and +0.145 %; the cascade alone,
/// `hierarchy_iterations: 0`, leaves the ground of seed 3 2 mm high: +2.4 %).
const HEAP_POISSON_VOLUME_REL: f64 = 0.005;
/// The same by ball pivoting (measured: −0.021 % and −0.025 %).
const HEAP_BPA_VOLUME_REL: f64 = 0.015;

#[test]
fn poisson_recovers_the_unit_sphere() {
    let s = fibonacci_sphere(20_000, 1.0, false);
    let options = PoissonOptions { depth: 7, ..PoissonOptions::default() };
    let r = poisson(&s.points, &s.normals, &options).unwrap();
    let t = topology(&r.mesh);
    assert!(t.watertight && t.components == 1, "{t:?}");
    let exact = 4.0 / 3.0 * std::f64::consts::PI;
    let v = r.mesh.signed_volume();
    assert!((v / exact - 1.0).abs() < POISSON_SPHERE_VOLUME_REL, "{v} vs {exact}");
    let cell = 2.0 * options.scale / f64::from(1u32 << r.extraction_depth);
    let max_dev = r.mesh.vertices.iter().map(|p| (p.coords.norm() - 1.0).abs()).fold(0.0, f64::max);
    assert!(max_dev < POISSON_SPHERE_MAX_DEV_CELLS * cell, "{max_dev} vs cell {cell}");
    // The coarse depths are factored, the finer ones iterated to the tolerance in the cascade; the iterations over
    // the whole hierarchy then take its residual down.
    assert!(r.levels[0].direct && r.levels.iter().all(|l| l.relative_residual <= options.tolerance));
    assert_eq!(r.hierarchy_residuals.len(), options.hierarchy_iterations);
    assert!(
        r.hierarchy_residuals.last().is_some_and(|&x| x < HIERARCHY_RESIDUAL_REL),
        "{:?}",
        r.hierarchy_residuals
    );
    assert!((r.iso_value - 0.5).abs() < 0.05, "screening holds χ near ½ at the samples: {}", r.iso_value);
}

#[test]
fn poisson_with_dirichlet_boundary_and_without_screening() {
    let s = fibonacci_sphere(5_000, 1.0, false);
    let exact = 4.0 / 3.0 * std::f64::consts::PI;
    for options in [
        PoissonOptions { depth: 6, boundary: Boundary::Dirichlet, ..PoissonOptions::default() },
        PoissonOptions { depth: 6, point_weight: 0.0, ..PoissonOptions::default() },
    ] {
        let r = poisson(&s.points, &s.normals, &options).unwrap();
        assert!(topology(&r.mesh).watertight, "{options:?}");
        let v = r.mesh.signed_volume();
        // Unscreened Poisson shrinks the surface a little (the screening is what keeps it on the samples).
        assert!((v / exact - 1.0).abs() < 0.02, "{options:?}: {v} vs {exact}");
    }
}

#[test]
fn poisson_and_ball_pivoting_on_the_noisy_shapes() {
    for (name, shape, centre) in catalogue() {
        let (truth, cloud) = make_shape(&shape, centre, &ShapesOptions::default(), 5);
        let normals = cloud.normals.clone().unwrap();
        let size = shape.size();
        let truth_samples = sample_surface(&truth, 20_000, 2);

        let r =
            poisson(&cloud.positions, &normals, &PoissonOptions { depth: 7, ..PoissonOptions::default() })
                .unwrap();
        let t = topology(&r.mesh);
        assert!(t.watertight, "{name}: {t:?}");
        let expected_components = 1;
        assert_eq!(t.components, expected_components, "{name}: small pieces are dropped");
        let v = r.mesh.signed_volume();
        assert!(
            (v / shape.volume() - 1.0).abs() < POISSON_SHAPES_VOLUME_REL,
            "{name}: {v} vs {}",
            shape.volume()
        );
        let d = distances(&sample_surface(&r.mesh, 20_000, 1), &truth_samples).unwrap();
        assert!(d.chamfer < SHAPES_CHAMFER_REL * size, "{name} poisson: {d:?}");

        let b = ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default()).unwrap();
        let t = topology(&b.mesh);
        assert_eq!(t.nonmanifold_edges + t.inconsistent_edges, 0, "{name}: {t:?}");
        // One sheet: the noisy samples under the surface seed no second one.
        assert_eq!(t.components, 1, "{name}: {t:?}");
        let d = distances(&sample_surface(&b.mesh, 20_000, 1), &truth_samples).unwrap();
        assert!(d.chamfer < SHAPES_CHAMFER_REL * size, "{name} bpa: {d:?}");
        if name == "sphere" {
            let v = b.mesh.signed_volume();
            assert!((v / shape.volume() - 1.0).abs() < BPA_NOISY_VOLUME_REL, "{v} vs {}", shape.volume());
        }
    }
}

#[test]
fn poisson_past_the_samples_depth_keeps_the_volume() {
    // 20k noisy samples of the box reach depth 7 or 8 at most in half of the cloud: asking for depth 9 must not
    // move its flat faces (depth-9 corrections around clusters of samples did: +0.17 % to +0.28 %).
    let (name, shape, centre) = catalogue().into_iter().find(|(n, _, _)| *n == "box").unwrap();
    let (_, cloud) = make_shape(&shape, centre, &ShapesOptions::default(), 5);
    let normals = cloud.normals.clone().unwrap();
    let deep = PoissonOptions { depth: 9, ..PoissonOptions::default() };
    let r = poisson(&cloud.positions, &normals, &deep).unwrap();
    assert!(r.extraction_depth < 9, "{name}: extracted at {}", r.extraction_depth);
    assert_eq!(r.levels.last().map(|l| l.depth), Some(r.extraction_depth));
    let v = r.mesh.signed_volume();
    assert!(
        (v / shape.volume() - 1.0).abs() < POISSON_SHAPES_VOLUME_REL,
        "{name}: {v} vs {}",
        shape.volume()
    );
}

#[test]
fn ball_pivoting_closes_the_unit_sphere() {
    let s = fibonacci_sphere(20_000, 1.0, false);
    let r = ball_pivoting(&s.points, &s.normals, &BallPivotingOptions::default()).unwrap();
    let t = topology(&r.mesh);
    assert!(t.watertight && t.components == 1 && t.euler_characteristic == 2, "{t:?}");
    assert_eq!((r.unused_points, r.boundary_edges), (0, 0));
    // Every sample is a vertex: V − E + F = 2 with E = 3F/2 gives F = 2V − 4.
    assert_eq!(r.mesh.faces.len(), 2 * s.points.len() - 4);
    let exact = 4.0 / 3.0 * std::f64::consts::PI;
    let v = r.mesh.signed_volume();
    assert!(v < exact && (v / exact - 1.0).abs() < BPA_SPHERE_VOLUME_REL, "{v} vs {exact}");
}

#[test]
fn ball_pivoting_closes_clean_samples_of_the_box_at_its_sharp_edges() {
    // The ball cannot roll over the box's edges and corners and leaves slivers of three to six edges there (some
    // touching at a vertex, some under a face folded over them: seeds 4, 5 and 10); closing them leaves the box
    // watertight on 14 of the seeds 0–15 (seed 1 keeps 6 boundary edges, seed 11 a pinched vertex).
    let (_, shape, centre) = catalogue().into_iter().find(|(n, _, _)| *n == "box").unwrap();
    let exact = ShapesOptions { noise_rel: 0.0, ..ShapesOptions::default() };
    for seed in [3, 4, 5, 10] {
        let (_, cloud) = make_shape(&shape, centre, &exact, seed);
        let normals = cloud.normals.clone().unwrap();
        let raw = BallPivotingOptions { close_holes_max_edges: 0, ..BallPivotingOptions::default() };
        let open = ball_pivoting(&cloud.positions, &normals, &raw).unwrap();
        assert!(
            open.boundary_edges > 40,
            "seed {seed}: {} boundary edges before closing",
            open.boundary_edges
        );
        let r = ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default()).unwrap();
        let t = topology(&r.mesh);
        assert!(t.watertight && t.components == 1 && t.nonmanifold_vertices == 0, "seed {seed}: {t:?}");
        let v = r.mesh.signed_volume();
        assert!(
            (v / shape.volume() - 1.0).abs() < BPA_CLEAN_VOLUME_REL,
            "seed {seed}: {v} vs {}",
            shape.volume()
        );
    }
}

#[test]
fn ball_pivoting_makes_the_same_mesh_on_any_number_of_threads() {
    // The noisy sphere: seeds, boundary edges and the second ball all come into play.
    let (_, shape, centre) = catalogue().into_iter().find(|(n, _, _)| *n == "sphere").unwrap();
    let (_, cloud) = make_shape(&shape, centre, &ShapesOptions::default(), 5);
    let normals = cloud.normals.clone().unwrap();
    let faces_on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default()).unwrap())
            .mesh
            .faces
    };
    let alone = faces_on(1);
    assert!(alone.len() > cloud.len(), "{} faces", alone.len());
    for threads in [2, 3] {
        assert!(faces_on(threads) == alone, "{threads} threads");
    }
}

#[test]
fn ball_pivoting_closes_clean_samples_of_the_torus_and_capsule() {
    for name in ["torus", "capsule"] {
        let (_, shape, centre) = catalogue().into_iter().find(|(n, _, _)| *n == name).unwrap();
        let exact = ShapesOptions { noise_rel: 0.0, ..ShapesOptions::default() };
        let (_, cloud) = make_shape(&shape, centre, &exact, 3);
        let normals = cloud.normals.clone().unwrap();
        let raw = BallPivotingOptions { close_holes_max_edges: 0, ..BallPivotingOptions::default() };
        let open = ball_pivoting(&cloud.positions, &normals, &raw).unwrap();
        assert!(open.boundary_edges > 0, "{name}: pivoting alone leaves three-edge holes");
        let r = ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default()).unwrap();
        let t = topology(&r.mesh);
        assert!(t.watertight && t.components == 1, "{name}: {t:?}");
        assert_eq!(r.closed_holes * 3, open.boundary_edges, "{name}: only three-edge holes");
        // Inscribed chords: a little smaller than the shape.
        let v = r.mesh.signed_volume();
        assert!(v < shape.volume() && (v / shape.volume() - 1.0).abs() < BPA_CLEAN_VOLUME_REL, "{name}: {v}");
    }
}

#[test]
fn given_radii_give_the_same_mesh_and_spacing_as_chosen_ones() {
    let s = fibonacci_sphere(5_000, 1.0, true);
    let auto = ball_pivoting(&s.points, &s.normals, &BallPivotingOptions::default()).unwrap();
    let radii = auto.radii.iter().map(|r| r.radius).collect();
    let given = ball_pivoting(
        &s.points,
        &s.normals,
        &BallPivotingOptions { radii, ..BallPivotingOptions::default() },
    )
    .unwrap();
    assert_eq!(given.mesh.faces, auto.mesh.faces);
    // The spacing comes from the neighbourhood lists instead of its own pass: the same nearest neighbours.
    assert!(
        (given.mean_spacing / auto.mean_spacing - 1.0).abs() < 1e-12,
        "{} vs {}",
        given.mean_spacing,
        auto.mean_spacing
    );
}

#[test]
fn larger_balls_close_what_a_small_one_leaves_open() {
    // The upper half is four times sparser: one ball sized for the lower half leaves it open.
    let s = fibonacci_sphere(8_000, 1.0, true);
    let spacing_lower = (4.0 * std::f64::consts::PI / 8_000.0).sqrt();
    let one = BallPivotingOptions { radii: vec![1.2 * spacing_lower], ..BallPivotingOptions::default() };
    let r1 = ball_pivoting(&s.points, &s.normals, &one).unwrap();
    assert!(r1.boundary_edges > 0 && r1.unused_points > 0, "{:?}", r1.radii);
    let several = BallPivotingOptions {
        radii: vec![1.2 * spacing_lower, 2.4 * spacing_lower],
        ..BallPivotingOptions::default()
    };
    let r2 = ball_pivoting(&s.points, &s.normals, &several).unwrap();
    let t = topology(&r2.mesh);
    assert!(t.watertight, "{t:?} {:?}", r2.radii);
    assert!(r2.radii[1].faces > 0);
}

#[test]
fn heap_volume_from_a_cloud_of_the_heap_and_its_ground() {
    for seed in [3, 7] {
        let (scene, cloud) = heap_cloud(seed, 400.0);
        let plane = fit_ground_to_points(
            &cloud.points.iter().map(|p| p.cast::<f64>()).collect::<Vec<Point3<f64>>>(),
            &GroundOptions::default(),
        )
        .unwrap();
        assert!(plane.offset.abs() < 1e-3 && plane.normal[2] > 0.999_999, "{plane:?}");
        let options = PoissonOptions { trim_min_density: Some(1.0), ..PoissonOptions::default() };
        let p = poisson(&cloud.points, &cloud.normals, &options).unwrap();
        assert!(p.trimmed_faces > 0, "the invented underside is trimmed");
        let b = ball_pivoting(&cloud.points, &cloud.normals, &BallPivotingOptions::default()).unwrap();
        for (method, mesh, tolerance) in
            [("poisson", &p.mesh, HEAP_POISSON_VOLUME_REL), ("bpa", &b.mesh, HEAP_BPA_VOLUME_REL)]
        {
            let v = volume_above(mesh, &plane);
            assert!(
                (v / scene.volume_m3 - 1.0).abs() < tolerance,
                "seed {seed} {method}: {v} vs {}",
                scene.volume_m3
            );
        }
    }
}

#[test]
fn bad_input_is_refused_with_the_reason() {
    let s = fibonacci_sphere(100, 1.0, false);
    let err = poisson(&s.points, &s.normals[..99], &PoissonOptions::default()).unwrap_err();
    assert!(err.to_string().contains("100 points but 99 normals"), "{err}");
    let mut zero = s.normals.clone();
    zero[7] *= 0.0;
    let err = ball_pivoting(&s.points, &zero, &BallPivotingOptions::default()).unwrap_err();
    assert!(err.to_string().contains("normal 7"), "{err}");
    let err = poisson(&s.points, &s.normals, &PoissonOptions { depth: 0, ..PoissonOptions::default() })
        .unwrap_err();
    assert!(err.to_string().contains("depth"), "{err}");
    let err = ball_pivoting(
        &s.points,
        &s.normals,
        &BallPivotingOptions { radii: vec![-1.0], ..Default::default() },
    )
    .unwrap_err();
    assert!(err.to_string().contains("radii"), "{err}");
    let same = vec![Point3::new(1.0f32, 1.0, 1.0); 10];
    assert!(poisson(&same, &s.normals[..10], &PoissonOptions::default()).is_err());
}
