//! What a reconstruction reports: per photo, per verified pair, the scale, the summary figures, and the
//! result that carries them with the model.

use heapscan_pointcloud::geo::GeoPoint;

use crate::mapper::MapperSummary;
use crate::marker::MarkerScale;
use crate::photo::FocalSource;
use crate::reconstruction::Reconstruction;
use crate::two_view::TwoViewConfig;

/// Per photo: what EXIF gave.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PhotoReport {
    /// File name.
    pub name: String,
    /// Size (px).
    pub size: [u32; 2],
    /// Keypoints found.
    pub keypoints: usize,
    /// Initial focal length (px).
    pub focal_px: f64,
    /// Its source.
    pub focal_source: FocalSource,
    /// GPS from EXIF.
    pub gps: Option<GeoPoint>,
    /// Registered in the model.
    pub registered: bool,
}

/// Per matched pair.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairReport {
    /// Image names.
    pub images: [String; 2],
    /// Putative matches.
    pub matches: usize,
    /// Verified inliers.
    pub inliers: usize,
    /// Configuration.
    pub config: TwoViewConfig,
}

/// What set the model's metric scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleSource {
    /// A printed square marker of known side.
    Marker,
    /// The photos' GPS positions.
    Gps,
    /// The photographer's camera height above the ground, from body-height statistics.
    CameraHeight,
    /// A sheet of paper or a card of known size lying by the heap.
    Object,
    /// Nothing: the model is in arbitrary units.
    None,
}

impl ScaleSource {
    /// `marker`, `gps` or `none`, as reports write it.
    pub fn name(self) -> &'static str {
        match self {
            ScaleSource::Marker => "marker",
            ScaleSource::Gps => "gps",
            ScaleSource::CameraHeight => "camera_height",
            ScaleSource::Object => "object",
            ScaleSource::None => "none",
        }
    }

    /// Whether lengths are in metres.
    pub fn is_metric(self) -> bool {
        self != ScaleSource::None
    }
}

impl std::fmt::Display for ScaleSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the metric scale came from.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScaleReport {
    /// Marker, GPS, or none (arbitrary units).
    pub source: ScaleSource,
    /// Factor applied to the reconstruction.
    pub scale: f64,
    /// Relative standard deviation of the scale.
    pub scale_rel_std: f64,
    /// Registered photos whose GPS fitted.
    pub inliers: usize,
    /// Root-mean-square camera–GPS distance after alignment (m).
    pub rms_m: f64,
    /// The ENU origin (GPS of the first photo that has one).
    pub origin: Option<GeoPoint>,
    /// The marker, when one set the scale.
    pub marker: Option<MarkerScale>,
    /// The scale GPS alone gave, when a marker then set it (for comparison).
    pub gps_scale: Option<f64>,
    /// That scale's relative standard deviation.
    pub gps_rel_std: Option<f64>,
    /// The per-photo GPS noise (m per horizontal axis) the alignment found, pooled with its prior.
    pub gps_noise_m: Option<f64>,
}

/// Summary figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SfmSummary {
    /// Photos given.
    pub images: usize,
    /// Photos registered.
    pub registered: usize,
    /// 3-D points.
    pub points: usize,
    /// Mean observations per point.
    pub mean_track_length: f64,
    /// Mean reprojection error (px).
    pub mean_reprojection_error_px: f64,
    /// Image pairs matched.
    pub pairs_matched: usize,
    /// Features came from affine-simulated SIFT.
    pub affine: bool,
    /// The sequential matcher's loop-closure pairs were left out because GPS shows an open walk.
    pub loop_closure_skipped: bool,
    /// Seconds per stage.
    pub seconds: SfmSeconds,
    /// What the sub-pixel refinement of the tracks did.
    pub refined: RefinedObservations,
}

/// Seconds of each stage of a reconstruction.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SfmSeconds {
    /// Feature extraction.
    pub features: f64,
    /// Matching and verification.
    pub matching: f64,
    /// Mapping, with the keypoint refinement before it.
    pub mapping: f64,
}

impl SfmSeconds {
    /// All stages.
    pub fn total(&self) -> f64 {
        self.features + self.matching + self.mapping
    }

    /// Adds another run's stage times (a first run whose answer was not kept still took its time).
    pub fn add(&mut self, other: &SfmSeconds) {
        self.features += other.features;
        self.matching += other.matching;
        self.mapping += other.mapping;
    }
}

/// Track observations the sub-pixel refinement changed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RefinedObservations {
    /// Moved into agreement with their track.
    pub moved: usize,
    /// Dropped from their tracks as unaligned.
    pub dropped: usize,
}

/// Fewer than half the photos (or fewer than three) registered: the capture cannot be measured, and a person
/// should retake it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct WeakCapture {
    /// Photos registered.
    pub registered: usize,
    /// Photos given.
    pub images: usize,
    /// Names of the photos that did not register.
    pub unregistered: Vec<String>,
}

impl WeakCapture {
    /// What to do about it.
    pub fn advice(&self) -> &'static str {
        "take photos closer together (at most about 25° apart around the heap), each overlapping the previous one \
         by more than half"
    }
}

impl std::fmt::Display for WeakCapture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "only {} of {} photos registered (unregistered: {}); the capture is too weak: {}",
            self.registered,
            self.images,
            self.unregistered.join(", "),
            self.advice()
        )
    }
}

/// The result of [`crate::pipeline::reconstruct`].
#[derive(Debug, Clone)]
pub struct SfmResult {
    /// The model (metric ENU when GPS scale was found).
    pub reconstruction: Reconstruction,
    /// Per photo.
    pub photos: Vec<PhotoReport>,
    /// Per matched pair.
    pub pairs: Vec<PairReport>,
    /// What the mapper did.
    pub mapper: MapperSummary,
    /// Metric scale.
    pub scale: ScaleReport,
    /// Summary.
    pub summary: SfmSummary,
    /// Things a user should know (dropped photos, weak pairs).
    pub warnings: Vec<String>,
}

impl SfmResult {
    /// The capture check: `Some` when fewer than half the photos, or fewer than three, registered.
    pub fn weak_capture(&self) -> Option<WeakCapture> {
        let s = &self.summary;
        if s.registered >= 3.min(s.images) && 2 * s.registered >= s.images {
            return None;
        }
        Some(WeakCapture {
            registered: s.registered,
            images: s.images,
            unregistered: self.photos.iter().filter(|p| !p.registered).map(|p| p.name.clone()).collect(),
        })
    }
}
