//! The surface methods a pipeline chooses between: screened Poisson (watertight, fills gaps) and ball pivoting
//! (triangles through the samples themselves, holes where they are sparse).

use heapscan_pointcloud::TriangleMesh;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

use crate::{BallPivotingOptions, PoissonOptions, Result, ball_pivoting, poisson};

/// Which reconstruction makes a surface from oriented samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SurfaceMethod {
    /// Screened Poisson ([`crate::poisson`]).
    #[default]
    Poisson,
    /// Ball pivoting ([`crate::ball_pivoting`]).
    Bpa,
}

impl SurfaceMethod {
    /// `poisson` or `bpa`, as reports and the command line write it.
    pub fn name(self) -> &'static str {
        match self {
            SurfaceMethod::Poisson => "poisson",
            SurfaceMethod::Bpa => "bpa",
        }
    }
}

impl std::fmt::Display for SurfaceMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The surface through oriented samples by `method`, with that method's options.
///
/// # Errors
/// Those of [`poisson`] or [`ball_pivoting`]: too few points, normals missing or not finite.
pub fn reconstruct_surface(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    method: SurfaceMethod,
    poisson_options: &PoissonOptions,
    ball_pivoting_options: &BallPivotingOptions,
) -> Result<TriangleMesh> {
    Ok(match method {
        SurfaceMethod::Poisson => poisson(points, normals, poisson_options)?.mesh,
        SurfaceMethod::Bpa => ball_pivoting(points, normals, ball_pivoting_options)?.mesh,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both surfaces of 4000 exact samples lie within this of the sphere's volume (Poisson at depth 6 rounds
    /// inward by about a per cent; ball pivoting's triangles are chords).
    const VOLUME_REL: f64 = 0.05;

    #[test]
    fn both_methods_close_a_sphere_near_its_volume() {
        // 4000 samples of the unit sphere on a Fibonacci lattice, normals outward.
        let n = 4000;
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let points: Vec<Point3<f32>> = (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let r = (1.0 - y * y).sqrt();
                let t = golden * i as f32;
                Point3::new(r * t.cos(), y, r * t.sin())
            })
            .collect();
        let normals: Vec<Vector3<f32>> = points.iter().map(|p| p.coords).collect();
        let exact = 4.0 / 3.0 * std::f64::consts::PI;
        for method in [SurfaceMethod::Poisson, SurfaceMethod::Bpa] {
            let po = PoissonOptions { depth: 6, ..PoissonOptions::default() };
            let mesh =
                reconstruct_surface(&points, &normals, method, &po, &BallPivotingOptions::default()).unwrap();
            // Ball pivoting may leave a few holes on a lattice: the signed volume of the nearly closed surface.
            let v = mesh.signed_volume().abs();
            assert!((v / exact - 1.0).abs() < VOLUME_REL, "{method}: {v} against {exact}");
        }
    }
}
