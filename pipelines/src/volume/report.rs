//! What one heap's measurement reports: typed, serialisable, the same in `report.json`, on stdout and in the
//! batch database.

use std::path::PathBuf;

use heapscan_meshvol::{Completion, Coverage, HeapCrop, SurfaceMethod};
use heapscan_pointcloud::geo::GeoPoint;
use heapscan_sfm::ScaleSource;
use heapscan_sfm::dense::DenseViewReport;
use heapscan_sfm::report::{ScaleReport, SfmSummary};
use serde::Serialize;

/// A volume interval (m³, or cubed model units without a scale).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Interval {
    /// Low end.
    pub low: f64,
    /// High end.
    pub high: f64,
}

impl Interval {
    /// Whether `value` lies in the interval, ends included.
    pub fn contains(&self, value: f64) -> bool {
        self.low <= value && value <= self.high
    }
}

/// The volume's uncertainty, as relative standard deviations and a 95 % interval.
#[derive(Debug, Clone, Serialize)]
pub struct Uncertainty {
    /// From the ground fit (bootstrap of the ring's points).
    pub ground_rel_std: f64,
    /// From the scale (three times the scale's relative standard deviation: volume goes with its cube).
    pub scale_rel_std: f64,
    /// From the completed hidden side: half the difference of its two priors' volumes, and a share of the
    /// hidden volume itself.
    pub completion_rel_std: f64,
    /// From dense stereo and the surface.
    pub surface_rel_std: f64,
    /// Combined.
    pub total_rel_std: f64,
    /// 95 % interval, log-normal.
    pub interval_m3: Interval,
}

/// Units of the report's lengths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Units {
    /// Metres (a marker or GPS set the scale).
    #[serde(rename = "m")]
    Metres,
    /// The reconstruction's own arbitrary units.
    #[serde(rename = "model units")]
    ModelUnits,
}

impl Units {
    /// `m` or `model units`.
    pub fn name(self) -> &'static str {
        match self {
            Units::Metres => "m",
            Units::ModelUnits => "model units",
        }
    }
}

/// Photo counts.
#[derive(Debug, Clone, Serialize)]
pub struct PhotoCounts {
    /// Photos read.
    pub given: usize,
    /// Registered in the model.
    pub registered: usize,
    /// Names of those not registered.
    pub unregistered: Vec<String>,
}

/// A box in a photo's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PhotoBox {
    /// Left column.
    pub x: u32,
    /// Top row.
    pub y: u32,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
}

/// Dense points at each step to the surface.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PointCounts {
    /// The whole fused dense cloud.
    pub dense: usize,
    /// Those over the heap and its ring of ground.
    pub cropped: usize,
    /// The surface's samples (thinned crop plus the completed cells).
    pub surface_samples: usize,
}

/// The surface made.
#[derive(Debug, Clone, Serialize)]
pub struct SurfaceReport {
    /// Method.
    pub method: SurfaceMethod,
    /// Triangles.
    pub faces: usize,
    /// Boundary edges (the open foot of the heap surface has some).
    pub boundary_edges: usize,
}

/// Wall time of each stage (s).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StageSeconds {
    /// Reading the photos, the heap finder and structure from motion.
    pub sfm: f64,
    /// Of those, the scale cues (the ground under the cameras, the object search, the fusion).
    pub scale: f64,
    /// Dense stereo and fusion.
    pub dense: f64,
    /// Crop, completion, surface, volume and its interval.
    pub surface: f64,
    /// The whole measurement.
    pub total: f64,
}

/// Structure from motion's figures and scale.
#[derive(Debug, Clone, Serialize)]
pub struct SfmSection {
    /// Registered photos, points, errors, stage times.
    pub summary: SfmSummary,
    /// Where the scale came from and how sure it is.
    pub scale: ScaleReport,
}

/// The estimate against a known true volume (a fixture's).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TruthComparison {
    /// The true volume (m³).
    pub volume_m3: f64,
    /// The estimate's error (per cent of the truth).
    pub error_pct: f64,
    /// Whether the 95 % interval holds the truth.
    pub covered: bool,
}

/// Everything measured for one heap.
#[derive(Debug, Clone, Serialize)]
pub struct HeapReport {
    /// The heap's id (folder name or manifest entry).
    pub id: String,
    /// Folder of photos.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub images: PathBuf,
    /// Volume above the ground (m³, or cubed model units without a scale).
    pub volume_m3: f64,
    /// Its uncertainty.
    pub uncertainty: Uncertainty,
    /// What set the scale: the cue with the largest weight.
    pub scale_source: ScaleSource,
    /// Every scale cue, its estimate, and how they were fused.
    pub scale_cues: crate::volume::FusedScale,
    /// Units of lengths.
    pub units: Units,
    /// Where the heap is (GPS), when the model has a GPS origin and a metric scale.
    pub gps_centre: Option<GeoPoint>,
    /// The heap's footprint and height.
    pub heap: HeapCrop,
    /// The wall the heap stands against, when one was found (the heap ends at it).
    pub wall: Option<heapscan_meshvol::Wall>,
    /// The completed hidden side.
    pub completion: Option<Completion>,
    /// Photos given / registered, and those left out.
    pub photos: PhotoCounts,
    /// The heap region found in each photo (with the margin), in photo order, when a finder was used.
    pub regions: Vec<Option<PhotoBox>>,
    /// Where around the heap the photos are.
    pub coverage: Option<Coverage>,
    /// Dense cloud points.
    pub points: PointCounts,
    /// Surface.
    pub surface: SurfaceReport,
    /// Stage times.
    pub seconds: StageSeconds,
    /// Structure from motion.
    pub sfm: SfmSection,
    /// Dense stereo, per view.
    pub dense_views: Vec<DenseViewReport>,
    /// What a person should know, and what photo to add.
    pub advice: Vec<String>,
    /// Warnings of the stages.
    pub warnings: Vec<String>,
    /// Against the true volume, when one was given ([`HeapReport::compare_with_truth`]).
    pub truth: Option<TruthComparison>,
}

impl HeapReport {
    /// Records the true volume and the estimate's error against it.
    pub fn compare_with_truth(&mut self, true_m3: f64) {
        self.truth = Some(TruthComparison {
            volume_m3: true_m3,
            error_pct: 100.0 * (self.volume_m3 / true_m3 - 1.0),
            covered: self.uncertainty.interval_m3.contains(true_m3),
        });
    }
}
