//! What each step of the demo reports: one typed summary per kind of step.

use std::path::PathBuf;

use heapscan_sfm::ScaleSource;
use serde::{Deserialize, Serialize};

use crate::clouds::CloudsReport;
use crate::fixtures::{BinSummary, HeapFixtureSummary, ShapesSummary};
use crate::volume::{CueKind, Interval};

/// A mesh's measured volume against the exact one.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MeshVolume {
    /// Name.
    pub name: String,
    /// Whether it is closed.
    pub watertight: bool,
    /// Its volume (m³), when it has one.
    pub volume_m3: Option<f64>,
    /// The exact volume (m³).
    pub analytic_m3: f64,
    /// Error (per cent).
    pub error_percent: Option<f64>,
}

/// Normals and Poisson-disk subsampling of a noisy cloud.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CloudOpsSummary {
    /// Points.
    pub points: usize,
    /// Mean angle of the estimated normals to the true ones (degrees).
    pub normal_error_mean_deg: f64,
    /// Points Poisson-disk subsampling kept (aiming at one in six).
    pub poisson_disk_kept: usize,
}

/// One segmentation method's scores.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodScore {
    /// The method.
    pub method: String,
    /// The paper's mean IoU.
    pub mean_iou: f64,
    /// Mean one-to-one matched IoU.
    pub matched_iou: f64,
    /// Instances segmented.
    pub instances: usize,
    /// Milliseconds per instance.
    pub ms_per_instance: f64,
}

/// Few-shot segmentation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GeodesicSummary {
    /// The class piled.
    pub class: String,
    /// Training images.
    pub train_images: usize,
    /// Held-out images.
    pub test_images: usize,
    /// Training time (s).
    pub train_seconds: f64,
    /// The epoch kept.
    pub best_epoch: usize,
    /// The accurate preset, the paper's procedure, then the baselines.
    pub methods: Vec<MethodScore>,
    /// The overlay of the first held-out scene.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub overlay: PathBuf,
}

/// A surface reconstructed from a noisy cloud.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SurfaceRow {
    /// Shape.
    pub name: String,
    /// `poisson` or `bpa+fill`.
    pub method: String,
    /// Triangles.
    pub faces: usize,
    /// Reconstruction time (s).
    pub seconds: f64,
    /// Boundary edges.
    pub boundary_edges: usize,
    /// Whether it is closed.
    pub watertight: bool,
    /// Its volume (m³), when closed.
    pub volume_m3: Option<f64>,
    /// The exact volume (m³).
    pub analytic_m3: f64,
    /// Error (per cent).
    pub error_percent: Option<f64>,
}

/// Structure from motion against the true cameras.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SfmStepSummary {
    /// Photos.
    pub images: usize,
    /// Registered.
    pub registered: usize,
    /// Points.
    pub points: usize,
    /// Mean reprojection error (px).
    pub mean_reprojection_error_px: f64,
    /// Mean rotation error against the true cameras (degrees).
    pub rotation_error_mean_deg: Option<f64>,
    /// Mean camera-centre error (per cent of the scene's size).
    pub centre_error_percent: Option<f64>,
    /// What set the scale.
    pub scale_source: ScaleSource,
    /// The scale's error against the truth (per cent).
    pub scale_error_percent: Option<f64>,
    /// What GPS alone would have given (per cent).
    pub gps_scale_error_percent: Option<f64>,
    /// The COLMAP model.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub model: PathBuf,
    /// The stages' warnings.
    pub warnings: Vec<String>,
}

/// Photos → volume against the exact volume.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VolumeStepSummary {
    /// The exact volume (m³).
    pub true_m3: f64,
    /// The estimate (m³).
    pub volume_m3: f64,
    /// Error (per cent).
    pub error_percent: f64,
    /// 95 % interval.
    pub interval_m3: Interval,
    /// Whether it holds the truth.
    pub covers: bool,
    /// What set the scale.
    pub scale_source: ScaleSource,
    /// Each scale cue and the volume it alone gives.
    pub cues: Vec<CueSummary>,
    /// Share of the estimate completed on the side no photo saw (per cent).
    pub completed_percent: f64,
    /// Wall time (s).
    pub seconds: f64,
    /// The sheet.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub sheet: PathBuf,
    /// The advice.
    pub advice: Vec<String>,
}

/// One scale cue of the demo heap.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CueSummary {
    /// Which.
    pub kind: CueKind,
    /// The volume with this cue's scale alone (m³), when it gave one.
    pub volume_alone_m3: Option<f64>,
    /// Its error against the truth (per cent).
    pub error_percent: Option<f64>,
    /// Relative standard deviation it puts on the volume.
    pub volume_rel_std: Option<f64>,
    /// Its weight in the fused scale.
    pub weight: f64,
    /// Its figure or why it was left out.
    pub detail: String,
}

/// The heap finders by box IoU with the true extent.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HeapRegionSummary {
    /// Photos scored.
    pub photos: usize,
    /// Photos the MLP was trained on (another heap's).
    pub trained_on: usize,
    /// The MLP's mean box IoU.
    pub mean_box_iou_mlp: f64,
    /// Edge density's mean box IoU.
    pub mean_box_iou_edges: f64,
}

/// The detector trained, scored and run frame by frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DetectorSummary {
    /// Training scenes.
    pub trained_on: usize,
    /// Training steps.
    pub steps: usize,
    /// Training time (s).
    pub train_seconds: f64,
    /// The last step's loss.
    pub final_loss: f64,
    /// Held-out scenes.
    pub held_out: usize,
    /// COCO mask AP@[.5:.95].
    pub mask_ap: f64,
    /// COCO mask AP50.
    pub mask_ap50: f64,
    /// COCO box AP@[.5:.95].
    pub box_ap: f64,
    /// `extract` over the held-out frames (frames per second).
    pub extract_fps: f64,
    /// The model.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub model: PathBuf,
}

/// One step's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepSummary {
    /// Depth bins.
    Bin(BinSummary),
    /// RGB-D bins.
    Rgbd(BinSummary),
    /// Masks to clouds.
    Cloud(CloudsReport),
    /// Heap photos.
    Heap(HeapFixtureSummary),
    /// Analytic shapes.
    Shapes(ShapesSummary),
    /// Mesh volumes.
    Measure {
        /// Each mesh.
        meshes: Vec<MeshVolume>,
    },
    /// Normals and subsampling.
    CloudOps(CloudOpsSummary),
    /// Few-shot segmentation.
    Geodesic(GeodesicSummary),
    /// Surfaces from noisy clouds.
    Mesh {
        /// Each surface.
        meshes: Vec<SurfaceRow>,
    },
    /// Structure from motion.
    Sfm(SfmStepSummary),
    /// Photos to volume.
    Volume(VolumeStepSummary),
    /// Heap finders.
    HeapRegion(HeapRegionSummary),
    /// The detector.
    Detector(DetectorSummary),
}

/// One step of the demo.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoStep {
    /// What it does.
    pub step: String,
    /// Wall time (s).
    pub seconds: f64,
    /// What it found.
    pub summary: StepSummary,
}

/// The whole demo.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoReport {
    /// Where its files are.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub out: PathBuf,
    /// Each step, in order.
    pub steps: Vec<DemoStep>,
}
