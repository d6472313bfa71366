//! How the service runs: where its data lives, which database, where it listens, how many workers, and the
//! limits on what a client may send.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use heapscan_pipelines::store::sqlite_url;
use heapscan_pipelines::volume::VolumeOptions;

use crate::{Error, Result};

/// The embedded database's file name in the data folder.
pub const SQLITE_FILE: &str = "heapscan.sqlite";

/// Limits on uploads.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Photos in one submission (the paper's capture is 8; 3 is the least structure from motion can use).
    pub max_photos: usize,
    /// Fewest photos in one submission.
    pub min_photos: usize,
    /// Bytes of one photo (25 MiB: a 50-megapixel phone JPEG).
    pub max_photo_bytes: usize,
    /// Bytes of one request, photos and fields together.
    pub max_request_bytes: usize,
    /// Pixels of one photo, decoded (a decompression bomb is refused before its pixels are allocated).
    pub max_photo_pixels: u64,
    /// Submissions per minute from one client address.
    pub submissions_per_minute: u32,
    /// Submissions one client may send at once before the per-minute rate applies.
    pub submission_burst: u32,
    /// Time for one request, upload included (a client that trickles its body is cut off).
    pub request_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_photos: 32,
            min_photos: 3,
            max_photo_bytes: 25 << 20,
            max_request_bytes: 200 << 20,
            max_photo_pixels: 100_000_000,
            submissions_per_minute: 30,
            submission_burst: 10,
            request_timeout: Duration::from_secs(120),
        }
    }
}

/// How the queue's workers measure.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// How long a claimed heap stays a worker's without its renewal; a dead worker's heap is taken again
    /// after this.
    pub lease: Duration,
    /// Attempts at one heap before it fails for good (only faults that may pass are retried).
    pub max_attempts: i64,
    /// How often an idle worker looks for queued heaps.
    pub poll: Duration,
    /// The measurement; a submission's marker size replaces `marker_size_m`.
    pub volume: VolumeOptions,
}

impl Default for WorkerOptions {
    fn default() -> Self {
        WorkerOptions {
            lease: Duration::from_secs(60),
            max_attempts: 3,
            poll: Duration::from_secs(1),
            volume: VolumeOptions::default(),
        }
    }
}

impl WorkerOptions {
    /// Rejects nonsense before the worker starts.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        if self.lease < Duration::from_millis(300) || self.lease > Duration::from_secs(24 * 3600) {
            return Err(Error::option("--lease", "must be between 0.3 s and a day"));
        }
        if !(1..=100).contains(&self.max_attempts) {
            return Err(Error::option("--max-attempts", "must be between 1 and 100"));
        }
        if self.poll < Duration::from_millis(10) || self.poll > Duration::from_secs(600) {
            return Err(Error::option("--poll", "must be between 0.01 and 600 s"));
        }
        self.volume.validate().map_err(Error::Pipeline)
    }
}

/// Everything `heapscan serve` needs.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The data folder: uploads, results and (by default) the SQLite database.
    pub data: PathBuf,
    /// The database URL (`sqlite://…`, `postgres://…`); `None`: `DATA/heapscan.sqlite`.
    pub database: Option<String>,
    /// Where to listen (loopback by default; port 0 picks a free one).
    pub listen: SocketAddr,
    /// Workers in this process (0: only separate `heapscan worker` processes measure).
    pub workers: usize,
    /// Upload limits.
    pub limits: Limits,
    /// The workers' settings.
    pub worker: WorkerOptions,
}

impl ServeOptions {
    /// Defaults for a data folder: loopback port 8080, one worker.
    pub fn new(data: impl Into<PathBuf>) -> Self {
        ServeOptions {
            data: data.into(),
            database: None,
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            workers: 1,
            limits: Limits::default(),
            worker: WorkerOptions::default(),
        }
    }

    /// Rejects nonsense before the server starts.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        let l = &self.limits;
        if l.min_photos < 2 || l.min_photos > l.max_photos || l.max_photos > 1000 {
            return Err(Error::option("--max-photos", "photos per heap must allow 2 ≤ min ≤ max ≤ 1000"));
        }
        if l.max_photo_bytes < 1024 || l.max_photo_bytes > l.max_request_bytes {
            return Err(Error::option(
                "--max-photo-mb",
                "a photo's limit must be 1 KiB or more and within a request's",
            ));
        }
        if l.max_request_bytes > 4 << 30 {
            return Err(Error::option("--max-request-mb", "must be at most 4 GiB"));
        }
        if l.submissions_per_minute == 0 || l.submission_burst == 0 {
            return Err(Error::option("--submissions-per-minute", "must be at least 1"));
        }
        if l.request_timeout < Duration::from_secs(1) {
            return Err(Error::option("--request-timeout", "must be at least 1 s"));
        }
        if self.workers > 64 {
            return Err(Error::option("--workers", "must be at most 64"));
        }
        self.worker.validate()
    }

    /// The database URL: the given one, or the SQLite file in the data folder.
    ///
    /// # Errors
    /// A data folder whose path cannot be an SQLite URL.
    pub fn database_url(&self) -> Result<String> {
        database_url(self.database.as_deref(), &self.data)
    }
}

/// `database`, or the SQLite file in `data`.
///
/// # Errors
/// A data folder whose path cannot be an SQLite URL.
pub fn database_url(database: Option<&str>, data: &Path) -> Result<String> {
    match database {
        Some(url) => Ok(url.to_string()),
        None => sqlite_url(&data.join(SQLITE_FILE)).map_err(Error::Pipeline),
    }
}
