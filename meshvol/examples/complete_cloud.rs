//! Completes the hidden side of a heap in a dense cloud (as `heapscan volume` writes `dense.ply`) and prints the
//! height field's volumes under each prior, without sight lines:
//! `cargo run --release -p heapscan-meshvol --example complete_cloud -- dense.ply NX NY NZ OFFSET CX CY CZ RADIUS`
//! (the ground plane `n · p = offset`, the heap's centre and equivalent radius, as in the report's `heap`).
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_meshvol::{CompletionOptions, Plane, complete_heap};
use heapscan_pointcloud::PointCloud;
use heapscan_pointcloud::nalgebra::Point3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let v: Vec<f64> = args[1..].iter().map(|a| a.parse()).collect::<Result<_, _>>()?;
    let cloud = PointCloud::read(std::path::Path::new(&args[0]))?;
    let points: Vec<Point3<f64>> = cloud.positions.iter().map(|p| p.cast::<f64>()).collect();
    let plane = Plane { normal: [v[0], v[1], v[2]], offset: v[3] };
    let mut options = CompletionOptions::default();
    if let Ok(m) = std::env::var("FOOT_MARGIN") {
        options.foot_margin = m.parse()?;
    }
    if let Ok(m) = std::env::var("FOOT_HEIGHT") {
        options.foot_height = m.parse()?;
    }
    let c = complete_heap(&points, &plane, &Point3::new(v[4], v[5], v[6]), v[7], &[], &options)?;
    println!(
        "observed {:.4} hidden {:.4} priors {:.4} {:.4} {:.4} outline {:?}",
        c.observed_volume,
        c.hidden_volume,
        c.hidden_volume_priors[0],
        c.hidden_volume_priors[1],
        c.hidden_volume_priors[2],
        c.outline
    );
    Ok(())
}
