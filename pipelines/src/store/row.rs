//! A heap's row as the store reads and writes it: its state and origin, the figures of a measured heap, and
//! the filter of a listing.

use serde::{Deserialize, Serialize};
use sqlx::Row;
use sqlx::any::AnyRow;

use crate::volume::HeapReport;

/// A heap's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeapState {
    /// Waiting for a worker.
    Queued,
    /// Leased to a worker, being measured.
    Running,
    /// Measured.
    Done,
    /// Failed; the row's `error` says why.
    Failed,
}

impl HeapState {
    /// The name the database stores.
    pub fn name(self) -> &'static str {
        match self {
            HeapState::Queued => "queued",
            HeapState::Running => "running",
            HeapState::Done => "done",
            HeapState::Failed => "failed",
        }
    }

    /// The state named `s`.
    pub fn parse(s: &str) -> Option<Self> {
        [HeapState::Queued, HeapState::Running, HeapState::Done, HeapState::Failed]
            .into_iter()
            .find(|h| h.name() == s)
    }
}

/// Where a heap came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Origin {
    /// A batch manifest's entry.
    Batch,
    /// An upload to the service.
    Upload,
}

impl Origin {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Origin::Batch => "batch",
            Origin::Upload => "upload",
        }
    }
}

/// One heap's row.
#[derive(Debug, Clone, Serialize)]
pub struct HeapRow {
    /// Heap id.
    pub id: String,
    /// Where it came from.
    pub origin: Origin,
    /// Its photo folder (a batch's as given; an upload's relative to the service's data folder).
    pub images: String,
    /// Photos given.
    pub photo_count: i64,
    /// Queued, running, done or failed.
    pub state: HeapState,
    /// The stage a running heap is in.
    pub stage: Option<String>,
    /// The fraction of that stage done (0–1).
    pub progress: Option<f64>,
    /// Times a worker has taken it.
    pub attempts: i64,
    /// The result folder of a measured upload, relative to the data folder.
    #[serde(skip)]
    pub result: Option<String>,
    /// Why it failed.
    pub error: Option<String>,
    /// What to do about the failure or the result, one line each.
    pub advice: Option<String>,
    /// Latitude of the heap's centre (degrees, WGS 84).
    pub lat_deg: Option<f64>,
    /// Longitude (degrees).
    pub lon_deg: Option<f64>,
    /// Volume (m³, or cubed model units when no scale was found: see `scale_source`).
    pub volume_m3: Option<f64>,
    /// 95 % interval, low end.
    pub volume_low_m3: Option<f64>,
    /// 95 % interval, high end.
    pub volume_high_m3: Option<f64>,
    /// What set the scale (`marker`, `gps`, `none`).
    pub scale_source: Option<String>,
    /// Photos registered / given.
    pub photos: Option<String>,
    /// Wall time of the measurement (s).
    pub seconds: Option<f64>,
    /// When the row was made (ms since the Unix epoch).
    pub created_ms: i64,
    /// When it last changed.
    pub updated_ms: i64,
}

/// What a measured heap's row records of its report.
#[derive(Debug, Clone, PartialEq)]
pub struct HeapFigures {
    /// Latitude of the heap's centre (degrees).
    pub lat_deg: Option<f64>,
    /// Longitude (degrees).
    pub lon_deg: Option<f64>,
    /// Volume.
    pub volume_m3: f64,
    /// 95 % interval, low end.
    pub volume_low_m3: f64,
    /// 95 % interval, high end.
    pub volume_high_m3: f64,
    /// What set the scale.
    pub scale_source: String,
    /// Photos registered / given.
    pub photos: String,
    /// Wall time (s).
    pub seconds: f64,
    /// The report's advice, a line each.
    pub advice: Option<String>,
}

impl From<&HeapReport> for HeapFigures {
    fn from(r: &HeapReport) -> Self {
        HeapFigures {
            lat_deg: r.gps_centre.as_ref().map(|g| g.lat_deg),
            lon_deg: r.gps_centre.as_ref().map(|g| g.lon_deg),
            volume_m3: r.volume_m3,
            volume_low_m3: r.uncertainty.interval_m3.low,
            volume_high_m3: r.uncertainty.interval_m3.high,
            scale_source: r.scale_source.name().to_string(),
            photos: format!("{}/{}", r.photos.registered, r.photos.given),
            seconds: r.seconds.total,
            advice: if r.advice.is_empty() { None } else { Some(r.advice.join("\n")) },
        }
    }
}

/// The columns of [`HeapRow`], in the order [`HeapRow::from_row`] reads them.
pub(crate) const ROW_COLUMNS: &str = "id, origin, images, photo_count, state, stage, progress, attempts, result, \
     error, advice, lat_deg, lon_deg, volume_m3, volume_low_m3, volume_high_m3, scale_source, photos, seconds, \
     created_ms, updated_ms";

impl HeapRow {
    pub(crate) fn from_row(r: &AnyRow) -> std::result::Result<Self, sqlx::Error> {
        let state: String = r.try_get("state")?;
        let origin: String = r.try_get("origin")?;
        Ok(HeapRow {
            id: r.try_get("id")?,
            origin: if origin == "batch" { Origin::Batch } else { Origin::Upload },
            images: r.try_get("images")?,
            photo_count: r.try_get("photo_count")?,
            state: HeapState::parse(&state)
                .ok_or_else(|| sqlx::Error::Decode(format!("state {state:?}").into()))?,
            stage: r.try_get("stage")?,
            progress: r.try_get("progress")?,
            attempts: r.try_get("attempts")?,
            result: r.try_get("result")?,
            error: r.try_get("error")?,
            advice: r.try_get("advice")?,
            lat_deg: r.try_get("lat_deg")?,
            lon_deg: r.try_get("lon_deg")?,
            volume_m3: r.try_get("volume_m3")?,
            volume_low_m3: r.try_get("volume_low_m3")?,
            volume_high_m3: r.try_get("volume_high_m3")?,
            scale_source: r.try_get("scale_source")?,
            photos: r.try_get("photos")?,
            seconds: r.try_get("seconds")?,
            created_ms: r.try_get("created_ms")?,
            updated_ms: r.try_get("updated_ms")?,
        })
    }
}

/// Which rows a listing returns, newest first.
#[derive(Debug, Clone, Default)]
pub struct ListFilter {
    /// Only heaps whose centre lies in this box (degrees): west, south, east, north.
    pub bbox: Option<[f64; 4]>,
    /// Only heaps made at or after this time (ms since the epoch).
    pub since_ms: Option<i64>,
    /// Only heaps made before this time.
    pub until_ms: Option<i64>,
    /// Only heaps in this state.
    pub state: Option<HeapState>,
    /// At most this many rows (all when `None`).
    pub limit: Option<i64>,
    /// Skip this many first.
    pub offset: i64,
}
