//! The watertight check (topology) and the self-intersection test on a 1M-face closed mesh, and repair of its
//! triangle soup.
#![allow(clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_fixtures::shapes::Shape;
use heapscan_meshvol::{RepairOptions, repair, self_intersections, topology};
use heapscan_pointcloud::TriangleMesh;

fn watertight(c: &mut Criterion) {
    // 1448 segments around, 724 rings: about 1.05M faces.
    let mesh = Shape::Sphere { r: 1.0 }.mesh(1448);
    assert!(mesh.faces.len() > 1_000_000);
    let mut g = c.benchmark_group("mesh_1m_faces");
    g.sample_size(10);
    g.bench_function("topology", |b| b.iter(|| topology(black_box(&mesh))));
    g.bench_function("self_intersections", |b| b.iter(|| self_intersections(black_box(&mesh))));
    let mut soup = TriangleMesh::default();
    for k in 0..mesh.faces.len() {
        let base = soup.vertices.len() as u32;
        soup.vertices.extend(mesh.triangle(k));
        soup.faces.push([base, base + 1, base + 2]);
    }
    g.bench_function("repair_soup", |b| {
        b.iter(|| {
            let mut m = soup.clone();
            repair(&mut m, &RepairOptions::default())
        })
    });
    g.finish();
}

criterion_group!(benches, watertight);
criterion_main!(benches);
