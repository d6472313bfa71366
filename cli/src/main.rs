//! `heapscan`: 3-D perception of piles, from the command line.
//!
//! One subcommand per stage and per pipeline; `heapscan <command> --help` describes each. Long work shows a
//! progress bar on stderr; results go to stdout as a table, or as JSON with `--json`.

/// `println!` that ends the program quietly when stdout is closed (`heapscan ... | head`) instead of panicking.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
        }
    }};
}

mod commands;
mod progress;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// heapscan: 3-D perception of piles (food in bins, garbage heaps)
#[derive(Parser)]
#[command(name = "heapscan", version, about, long_about = None)]
struct Cli {
    /// Print results as JSON instead of a table.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write synthetic scenes with exact ground truth (bin, rgbd, heap, shapes).
    Fixtures(commands::fixtures::FixturesArgs),
    /// Instance masks → per-class point clouds with centroids and grasp data (PLY, PCD, MCAP).
    Cloud(Box<commands::cloud::CloudArgs>),
    /// Few-shot instance segmentation of convex items in depth images (train, segment, eval).
    Geodesic(commands::geodesic::GeodesicArgs),
    /// Make one scene of each kind and run every pipeline on it end to end.
    Demo(commands::demo::DemoArgs),
    /// Estimate normals of a point cloud (PCA over k neighbours; viewpoint or spanning-tree orientation).
    Normals(commands::cloud_ops::NormalsArgs),
    /// Downsample a point cloud: statistical outliers, voxel grid, Poisson disk.
    Downsample(commands::cloud_ops::DownsampleArgs),
    /// Surface from an oriented point cloud: screened Poisson or ball pivoting.
    Mesh(Box<commands::mesh::MeshArgs>),
    /// Instance segmentation of RGB images with a (Cascade) Mask R-CNN checkpoint: COCO results and overlays.
    Detect(Box<commands::detect::DetectArgs>),
    /// The food paper's frame pipeline: detect → masks → per-class clouds with centroids (PLY, MCAP), fps.
    Extract(Box<commands::extract::ExtractArgs>),
    /// Find the garbage heap in photos (edge density, sliding-window MLP, box CNN); train and evaluate them.
    HeapRegion(commands::heap_region::HeapRegionArgs),
    /// Cameras and sparse points from overlapping photos (incremental SfM), as a COLMAP model.
    Sfm(Box<commands::sfm::SfmArgs>),
    /// Dense coloured cloud with normals from a COLMAP model and its photos (PatchMatch stereo, CPU).
    Dense(Box<commands::dense::DenseArgs>),
    /// Photos of a heap → its metric volume with an interval, a report and a sheet; or a batch of heaps.
    Volume(Box<commands::volume::VolumeArgs>),
    /// Volume, area and topology of meshes (PLY, OBJ, STL, OFF), optionally repaired.
    Measure(commands::measure::MeasureArgs),
    /// Convert a point cloud between PLY and PCD, ASCII and binary.
    Convert(commands::convert::ConvertArgs),
    /// Describe files in heapscan's formats (depth, labels, intrinsics, clouds, meshes, COCO, COLMAP).
    Info(commands::info::InfoArgs),
    /// The upload service: citizens' photos over HTTP, a durable queue, workers, the city's heap data.
    Serve(Box<commands::serve::ServeArgs>),
    /// A worker process for the service's queue, on a database and data folder shared with it.
    Worker(Box<commands::serve::WorkerArgs>),
}

impl Command {
    /// What the command writes, checked before it starts.
    fn outputs(&self) -> commands::Outputs<'_> {
        match self {
            Command::Fixtures(a) => a.outputs(),
            Command::Cloud(a) => a.outputs(),
            Command::Geodesic(a) => a.outputs(),
            Command::Demo(a) => a.outputs(),
            Command::Convert(a) => a.outputs(),
            Command::Mesh(a) => a.outputs(),
            Command::Sfm(a) => a.outputs(),
            Command::Dense(a) => a.outputs(),
            Command::Volume(a) => a.outputs(),
            Command::Detect(a) => a.outputs(),
            Command::Extract(a) => a.outputs(),
            Command::HeapRegion(a) => a.outputs(),
            Command::Measure(a) => a.outputs(),
            Command::Normals(a) => a.outputs(),
            Command::Downsample(a) => a.outputs(),
            Command::Info(_) | Command::Serve(_) | Command::Worker(_) => commands::Outputs::default(),
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = cli.command.outputs().run(|| match &cli.command {
        Command::Fixtures(args) => commands::fixtures::run(args, cli.json),
        Command::Cloud(args) => commands::cloud::run(args, cli.json),
        Command::Geodesic(args) => commands::geodesic::run(args, cli.json),
        Command::Demo(args) => commands::demo::run(args, cli.json),
        Command::Convert(args) => commands::convert::run(args, cli.json),
        Command::Mesh(args) => commands::mesh::run(args, cli.json),
        Command::Sfm(args) => commands::sfm::run(args, cli.json),
        Command::Dense(args) => commands::dense::run(args, cli.json),
        Command::Volume(args) => commands::volume::run(args, cli.json),
        Command::Detect(args) => commands::detect::run(args, cli.json),
        Command::Extract(args) => commands::extract::run(args, cli.json),
        Command::HeapRegion(args) => commands::heap_region::run(args, cli.json),
        Command::Measure(args) => commands::measure::run(args, cli.json),
        Command::Normals(args) => commands::cloud_ops::normals(args, cli.json),
        Command::Downsample(args) => commands::cloud_ops::downsample(args, cli.json),
        Command::Info(args) => commands::info::run(args, cli.json),
        Command::Serve(args) => commands::serve::run(args, cli.json),
        Command::Worker(args) => commands::serve::worker(args, cli.json),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", commands::error_chain(&e));
            ExitCode::FAILURE
        }
    }
}
