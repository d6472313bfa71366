//! `heapscan convert`: point clouds between PLY and PCD, ASCII and binary.

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use heapscan_pointcloud::{CloudFormat, PointCloud};
use serde_json::json;

/// Arguments of `heapscan convert`.
#[derive(Args)]
pub struct ConvertArgs {
    /// Input cloud (.ply or .pcd).
    input: PathBuf,
    /// Output cloud (.ply or .pcd); the format follows the extension.
    output: PathBuf,
    /// Write an ASCII body instead of binary.
    #[arg(long)]
    ascii: bool,
}

/// Runs `heapscan convert`.
pub fn run(args: &ConvertArgs, json_out: bool) -> Result<()> {
    let cloud = PointCloud::read(&args.input).with_context(|| "reading the input cloud".to_string())?;
    let format = match (CloudFormat::binary_for(&args.output)?, args.ascii) {
        (CloudFormat::PlyBinary, true) => CloudFormat::PlyAscii,
        (CloudFormat::PcdBinary, true) => CloudFormat::PcdAscii,
        (f, _) => f,
    };
    cloud.write(&args.output, format).with_context(|| "writing the output cloud".to_string())?;
    let summary = json!({
        "input": shown(&args.input),
        "output": shown(&args.output),
        "format": format!("{format:?}"),
        "points": cloud.len(),
        "colors": cloud.colors.is_some(),
        "normals": cloud.normals.is_some(),
        "labels": cloud.labels.is_some(),
        "organized": cloud.organized,
        "is_dense": cloud.is_dense(),
    });
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        outln!(
            "{} -> {} ({format:?}): {} points{}{}{}{}",
            args.input.display(),
            args.output.display(),
            cloud.len(),
            if cloud.colors.is_some() { ", colours" } else { "" },
            if cloud.normals.is_some() { ", normals" } else { "" },
            if cloud.labels.is_some() { ", labels" } else { "" },
            if cloud.is_dense() { "" } else { ", not dense" },
        );
    }
    Ok(())
}

impl ConvertArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("OUTPUT", Some(&self.output))])
    }
}
