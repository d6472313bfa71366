//! `heapscan normals` and `heapscan downsample`: the cloud operations the meshing stage needs, on files.

use heapscan_pointcloud::io::path_json::shown;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::{
    NormalOptions, NormalOrientation, OutlierOptions, PoissonDiskOptions, estimate_normals,
    poisson_disk_subsample, remove_statistical_outliers, voxel_downsample,
};
use heapscan_pointcloud::{CloudFormat, PointCloud};
use serde_json::json;

/// Arguments of `heapscan normals`.
#[derive(Args)]
pub struct NormalsArgs {
    /// Input cloud (.ply or .pcd).
    input: PathBuf,
    /// Output cloud with normals (.ply or .pcd).
    output: PathBuf,
    /// Neighbours per point.
    #[arg(long, default_value_t = 30)]
    k: usize,
    /// Orient normals toward this point `x y z` (default: the origin, i.e. the camera of a depth cloud).
    #[arg(long, num_args = 3, allow_hyphen_values = true, conflicts_with = "tree")]
    viewpoint: Option<Vec<f32>>,
    /// Orient normals consistently by propagation along a minimum spanning tree instead.
    #[arg(long)]
    tree: bool,
}

/// Arguments of `heapscan downsample`.
#[derive(Args)]
pub struct DownsampleArgs {
    /// Input cloud (.ply or .pcd).
    input: PathBuf,
    /// Output cloud (.ply or .pcd).
    output: PathBuf,
    /// Voxel size in metres: one mean point per voxel.
    #[arg(long)]
    voxel: Option<f32>,
    /// Poisson-disk subsampling keeping one point in N (the garbage paper uses 6).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    poisson_ratio: Option<u32>,
    /// Remove statistical outliers first, with this std ratio (20 neighbours).
    #[arg(long, value_parser = super::f32_in(0.01, 100.0))]
    outliers: Option<f32>,
}

pub(crate) fn read_dense(path: &Path) -> Result<PointCloud> {
    let cloud = PointCloud::read(path)?;
    let dense = cloud.dense();
    if dense.is_empty() {
        bail!("{}: no finite points", path.display());
    }
    Ok(dense)
}

fn report(json_out: bool, what: &str, input: usize, output: usize, seconds: f64, path: &Path) -> Result<()> {
    if json_out {
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &json!({"op": what, "input_points": input, "output_points": output, "seconds": seconds, "output": shown(path)})
            )?
        );
    } else {
        outln!("{what}: {input} -> {output} points in {:.3} s -> {}", seconds, path.display());
    }
    Ok(())
}

/// Runs `heapscan normals`.
pub fn normals(args: &NormalsArgs, json_out: bool) -> Result<()> {
    if let Some(v) = &args.viewpoint
        && !v.iter().all(|c| c.is_finite())
    {
        bail!("--viewpoint {v:?} must be three finite coordinates");
    }
    let mut cloud = read_dense(&args.input)?;
    let orientation = if args.tree {
        NormalOrientation::SpanningTree
    } else {
        let v = args.viewpoint.as_deref().unwrap_or(&[0.0, 0.0, 0.0]);
        NormalOrientation::TowardViewpoint(Point3::new(v[0], v[1], v[2]))
    };
    let t = Instant::now();
    let n = estimate_normals(&cloud.positions, &NormalOptions { k: args.k, orientation })
        .with_context(|| format!("{}", args.input.display()))?;
    let seconds = t.elapsed().as_secs_f64();
    cloud.normals = Some(n);
    cloud.write(&args.output, CloudFormat::binary_for(&args.output)?)?;
    report(json_out, "normals", cloud.len(), cloud.len(), seconds, &args.output)
}

/// Runs `heapscan downsample`.
pub fn downsample(args: &DownsampleArgs, json_out: bool) -> Result<()> {
    if args.voxel.is_none() && args.poisson_ratio.is_none() && args.outliers.is_none() {
        bail!("give --voxel, --poisson-ratio and/or --outliers");
    }
    let input = read_dense(&args.input)?;
    let t = Instant::now();
    let mut cloud = input.clone();
    if let Some(r) = args.outliers {
        cloud = remove_statistical_outliers(&cloud, &OutlierOptions { k: 20, std_ratio: r })?;
    }
    if let Some(v) = args.voxel {
        cloud = voxel_downsample(&cloud, v)?;
    }
    if let Some(r) = args.poisson_ratio {
        cloud = poisson_disk_subsample(&cloud, &PoissonDiskOptions::ratio(cloud.len(), r as usize))?;
    }
    let seconds = t.elapsed().as_secs_f64();
    cloud.write(&args.output, CloudFormat::binary_for(&args.output)?)?;
    report(json_out, "downsample", input.len(), cloud.len(), seconds, &args.output)
}

impl NormalsArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("OUTPUT", Some(&self.output))])
    }
}

impl DownsampleArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("OUTPUT", Some(&self.output))])
    }
}
