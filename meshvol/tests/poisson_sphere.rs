//! Screened Poisson reconstruction against analytic surfaces.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_meshvol::{Boundary, PoissonOptions, poisson, topology};
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

/// Points on a sphere by the Fibonacci lattice, with their exact outward normals.
fn fibonacci_sphere(n: usize, radius: f32) -> (Vec<Point3<f32>>, Vec<Vector3<f32>>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut points = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        let normal = Vector3::new(r * phi.cos(), r * phi.sin(), z).cast::<f32>();
        points.push(Point3::from(normal * radius));
        normals.push(normal);
    }
    (points, normals)
}

#[test]
fn sphere_print() {
    for depth in [6, 7, 8] {
        let (points, normals) = fibonacci_sphere(20_000, 1.0);
        let options = PoissonOptions { depth, ..Default::default() };
        let t = std::time::Instant::now();
        let result = poisson(&points, &normals, &options).unwrap();
        let el = t.elapsed();
        let topo = topology(&result.mesh);
        let exact = 4.0 / 3.0 * std::f64::consts::PI;
        let v = result.mesh.signed_volume();
        let maxdev = result.mesh.vertices.iter().map(|p| (p.coords.norm() - 1.0).abs()).fold(0.0, f64::max);
        println!("depth {depth}: {el:?} faces {} watertight {} comps {} vol err {:.4}% maxdev {maxdev:.4} iso {:.4}", result.mesh.faces.len(), topo.watertight, topo.components, (v-exact)/exact*100.0, result.iso_value);
        for l in &result.levels { println!("  {l:?}"); }
        let _ = Boundary::Dirichlet;
    }
}

#[test]
fn bpa_print() {
    use heapscan_meshvol::{BallPivotingOptions, ball_pivoting};
    for n in [2_000usize, 20_000] {
        let (points, normals) = fibonacci_sphere(n, 1.0);
        let t = std::time::Instant::now();
        let result = ball_pivoting(&points, &normals, &BallPivotingOptions::default()).unwrap();
        let el = t.elapsed();
        let topo = topology(&result.mesh);
        let exact = 4.0 / 3.0 * std::f64::consts::PI;
        let v = result.mesh.signed_volume();
        println!("bpa n {n}: {el:?} faces {} topo {topo:?} vol err {:.4}% unused {} boundary {} {:?}", result.mesh.faces.len(), (v-exact)/exact*100.0, result.unused_points, result.boundary_edges, result.radii);
    }
}
