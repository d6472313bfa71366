//! Screened Poisson (depth 8) and ball pivoting (radii chosen, and given) on 20,000 noisy samples of the `shapes`
//! sphere and torus.
#![allow(clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_fixtures::shapes::{ShapesOptions, catalogue, make_shape};
use heapscan_meshvol::{BallPivotingOptions, PoissonOptions, ball_pivoting, poisson};

fn reconstruct(c: &mut Criterion) {
    let mut g = c.benchmark_group("reconstruct_20k");
    g.sample_size(10);
    for (name, shape, centre) in catalogue().into_iter().filter(|(n, _, _)| *n == "sphere" || *n == "torus") {
        let (_, cloud) = make_shape(&shape, centre, &ShapesOptions::default(), 3);
        let normals = cloud.normals.clone().expect("normals");
        g.bench_function(format!("poisson_depth8_{name}"), |b| {
            b.iter(|| {
                poisson(black_box(&cloud.positions), &normals, &PoissonOptions::default()).expect("poisson")
            })
        });
        g.bench_function(format!("ball_pivoting_{name}"), |b| {
            b.iter(|| {
                ball_pivoting(black_box(&cloud.positions), &normals, &BallPivotingOptions::default())
                    .expect("bpa")
            })
        });
        // As `ci/peers/surfaces.sh` calls it (and Open3D): the radii given.
        let radii = ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default())
            .expect("bpa")
            .radii
            .iter()
            .map(|r| r.radius)
            .collect();
        let given = BallPivotingOptions { radii, ..BallPivotingOptions::default() };
        g.bench_function(format!("ball_pivoting_given_radii_{name}"), |b| {
            b.iter(|| ball_pivoting(black_box(&cloud.positions), &normals, &given).expect("bpa"))
        });
    }
    g.finish();
}

criterion_group!(benches, reconstruct);
criterion_main!(benches);
