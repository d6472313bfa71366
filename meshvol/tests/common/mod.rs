//! Oriented samples of analytic and fixture surfaces for the reconstruction tests.
#![allow(clippy::expect_used, clippy::unwrap_used, dead_code)]

use heapscan_fixtures::heap::{HeapOptions, HeapScene, generate};
use heapscan_fixtures::raycast::Ray;
use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Oriented samples.
pub struct Oriented {
    pub points: Vec<Point3<f32>>,
    pub normals: Vec<Vector3<f32>>,
}

/// Points on a sphere by the Fibonacci lattice, with exact outward normals; `sparse_top` keeps only every
/// fourth point of the upper half (uneven sampling).
pub fn fibonacci_sphere(n: usize, radius: f32, sparse_top: bool) -> Oriented {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut out = Oriented { points: Vec::with_capacity(n), normals: Vec::with_capacity(n) };
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        if sparse_top && z > 0.0 && i % 4 != 0 {
            continue;
        }
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        let normal = Vector3::new(r * phi.cos(), r * phi.sin(), z).cast::<f32>();
        out.points.push(Point3::from(normal * radius));
        out.normals.push(normal);
    }
    out
}

/// `count` area-uniform samples of a mesh's faces with the faces' unit normals (seeded).
pub fn sample_faces(mesh: &TriangleMesh, count: usize, seed: u64) -> Oriented {
    let areas: Vec<f64> = (0..mesh.faces.len())
        .map(|k| {
            let [a, b, c] = mesh.triangle(k);
            (b - a).cross(&(c - a)).norm() / 2.0
        })
        .collect();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut total = 0.0;
    for a in &areas {
        total += a;
        cumulative.push(total);
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Oriented { points: Vec::with_capacity(count), normals: Vec::with_capacity(count) };
    for _ in 0..count {
        let x = rng.random::<f64>() * total;
        let k = cumulative.partition_point(|&c| c < x).min(areas.len() - 1);
        let [a, b, c] = mesh.triangle(k);
        let (mut u, mut v) = (rng.random::<f64>(), rng.random::<f64>());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let p = a + (b - a) * u + (c - a) * v;
        let n = (b - a).cross(&(c - a)).normalize();
        out.points.push(p.cast::<f32>());
        out.normals.push(n.cast::<f32>());
    }
    out
}

/// A heap fixture and a cloud of its surface with the ground around it (normals up), at about `per_m2`
/// samples per square metre.
pub fn heap_cloud(seed: u64, per_m2: f64) -> (HeapScene, Oriented) {
    let scene = generate(seed, &HeapOptions { width: 64, height: 48, views: 1, ..HeapOptions::default() })
        .expect("heap");
    let area = scene.mesh.area();
    let mut cloud = sample_faces(&scene.mesh, (area * per_m2) as usize, seed);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in &scene.mesh.vertices {
        lo = lo.min(v.x.min(v.y));
        hi = hi.max(v.x.max(v.y));
    }
    let (lo, hi) = (lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo));
    let mut rng = StdRng::seed_from_u64(seed + 1);
    let ground = ((hi - lo) * (hi - lo) * per_m2) as usize;
    for _ in 0..ground {
        let (x, y) = (rng.random_range(lo..hi), rng.random_range(lo..hi));
        let ray = Ray { origin: Point3::new(x, y, 50.0), dir: -Vector3::z() };
        if scene.trace(&ray).is_some_and(|(object, _, _)| object == 0) {
            cloud.points.push(Point3::new(x as f32, y as f32, 0.0));
            cloud.normals.push(Vector3::z());
        }
    }
    (scene, cloud)
}
