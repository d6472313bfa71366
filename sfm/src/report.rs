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

/// Where the metric scale came from.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScaleReport {
    /// `marker`, `gps`, or `none` (arbitrary units).
    pub source: String,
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
    /// Seconds per stage: features, matching, mapping (with the keypoint refinement before it).
    pub seconds: [f64; 3],
    /// Track observations moved by the sub-pixel refinement, and dropped from their tracks as unaligned.
    pub refined: [usize; 2],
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
