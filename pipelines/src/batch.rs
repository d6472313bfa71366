//! Many heaps, one job each, resumable (`heapscan volume --batch manifest.json`): one row per heap in an embedded
//! SQLite database (`heaps.sqlite`) and its CSV export (`heaps.csv`).
//!
//! The manifest: `{"heaps": [{"id": "dump-01", "images": "dump-01/photos", "marker_size_m": 0.25}, ...]}`
//! (`marker_size_m` optional; `images` relative to the manifest's folder). A heap whose row says `ok` and whose
//! `report.json` exists is skipped on the next run; failed heaps are tried again.

use std::path::{Path, PathBuf};

use heapscan_pointcloud::io::write_atomic;
use rusqlite::{Connection, params};
use serde::{Deserialize, Serialize};

use crate::progress::Progress;
use crate::volume::{HeapReport, VolumeOptions, measure_heap};
use crate::{Error, Result};

/// One heap of the manifest.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    /// Id, unique in the manifest; also the name of its output folder.
    pub id: String,
    /// Folder of its photos.
    pub images: PathBuf,
    /// Side (m) of the marker in its photos.
    #[serde(default)]
    pub marker_size_m: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    heaps: Vec<Entry>,
}

/// Reads a manifest, resolving folders against its own folder.
///
/// # Errors
/// [`Error::Io`] when unreadable; [`Error::BadInput`] for malformed JSON, duplicate or unusable ids, a marker
/// size out of range.
pub fn read_manifest(path: &Path) -> Result<Vec<Entry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| {
        Error::bad_input(
            path,
            format!("not a heap manifest ({{\"heaps\": [{{\"id\": ..., \"images\": ...}}]}}): {e}"),
        )
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::with_capacity(m.heaps.len());
    for (k, mut e) in m.heaps.into_iter().enumerate() {
        if e.id.is_empty() || e.id.contains(['/', '\\']) || e.id == "." || e.id == ".." {
            return Err(Error::bad_input(
                path,
                format!("heap {k} has the id {:?}, which cannot name a folder", e.id),
            ));
        }
        if !seen.insert(e.id.clone()) {
            return Err(Error::bad_input(path, format!("the id {:?} appears twice", e.id)));
        }
        if let Some(m) = e.marker_size_m
            && !(m > 0.01 && m < 5.0)
        {
            return Err(Error::bad_input(
                path,
                format!("heap {:?}: marker_size_m {m} is not between 0.01 and 5 m", e.id),
            ));
        }
        if e.images.is_relative() {
            e.images = base.join(&e.images);
        }
        out.push(e);
    }
    if out.is_empty() {
        return Err(Error::bad_input(path, "the manifest lists no heap"));
    }
    Ok(out)
}

/// The database of heaps.
pub struct Database {
    conn: Connection,
    path: PathBuf,
}

/// A heap's state in the database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RowStatus {
    /// Measured.
    Ok,
    /// Failed; the row's `error` says why.
    Failed,
}

impl RowStatus {
    /// `ok` or `failed`, as the database stores it.
    pub fn name(self) -> &'static str {
        match self {
            RowStatus::Ok => "ok",
            RowStatus::Failed => "failed",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        match s {
            "ok" => Some(RowStatus::Ok),
            "failed" => Some(RowStatus::Failed),
            _ => None,
        }
    }
}

/// One row.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Heap id.
    pub id: String,
    /// Photo folder.
    pub images: String,
    /// Measured or failed.
    pub status: RowStatus,
    /// The error of a failed heap.
    pub error: Option<String>,
    /// Latitude of the heap's centre (degrees).
    pub lat_deg: Option<f64>,
    /// Longitude (degrees).
    pub lon_deg: Option<f64>,
    /// Volume (m³).
    pub volume_m3: Option<f64>,
    /// 95 % interval, low end.
    pub volume_low_m3: Option<f64>,
    /// 95 % interval, high end.
    pub volume_high_m3: Option<f64>,
    /// Scale source.
    pub scale_source: Option<String>,
    /// Photos registered / given.
    pub photos: Option<String>,
    /// Wall time (s).
    pub seconds: Option<f64>,
}

impl Database {
    /// Opens (creating if needed) the database at `path`.
    ///
    /// # Errors
    /// When the file is not an SQLite database or cannot be created.
    pub fn open(path: &Path) -> Result<Self> {
        let db_error = |source| Error::Database { path: path.to_path_buf(), source };
        let conn = Connection::open(path).map_err(db_error)?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS heaps (
                id TEXT PRIMARY KEY, images TEXT NOT NULL, status TEXT NOT NULL, error TEXT,
                lat_deg REAL, lon_deg REAL, volume_m3 REAL, volume_low_m3 REAL, volume_high_m3 REAL,
                scale_source TEXT, photos TEXT, seconds REAL,
                updated TEXT NOT NULL DEFAULT (datetime('now')))",
        )
        .map_err(|e| Error::bad_input(path, format!("not a heapscan heap database: {e}")))?;
        Ok(Self { conn, path: path.to_path_buf() })
    }

    fn error(&self, source: rusqlite::Error) -> Error {
        Error::Database { path: self.path.clone(), source }
    }

    /// The status of a heap, if it has a row.
    ///
    /// # Errors
    /// On a database error.
    pub fn status(&self, id: &str) -> Result<Option<RowStatus>> {
        let status: Option<String> = (|| {
            let mut st = self.conn.prepare("SELECT status FROM heaps WHERE id = ?1")?;
            let mut rows = st.query(params![id])?;
            match rows.next()? {
                Some(r) => r.get(0).map(Some),
                None => Ok(None),
            }
        })()
        .map_err(|e| self.error(e))?;
        Ok(status.as_deref().and_then(RowStatus::parse))
    }

    /// Records a measured heap.
    ///
    /// # Errors
    /// On a database error.
    pub fn record_ok(&self, r: &HeapReport) -> Result<()> {
        self.conn.execute(
            "INSERT OR REPLACE INTO heaps (id, images, status, error, lat_deg, lon_deg, volume_m3, volume_low_m3,
             volume_high_m3, scale_source, photos, seconds, updated)
             VALUES (?1, ?2, 'ok', NULL, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, datetime('now'))",
            params![
                r.id,
                r.images.display().to_string(),
                r.gps_centre.as_ref().map(|g| g.lat_deg),
                r.gps_centre.as_ref().map(|g| g.lon_deg),
                r.volume_m3,
                r.uncertainty.interval_m3.low,
                r.uncertainty.interval_m3.high,
                r.scale_source.name(),
                format!("{}/{}", r.photos.registered, r.photos.given),
                r.seconds.total,
            ],
        )
        .map_err(|e| self.error(e))?;
        Ok(())
    }

    /// Records a heap that failed, with why.
    ///
    /// # Errors
    /// On a database error.
    pub fn record_failure(&self, e: &Entry, error: &str) -> Result<()> {
        self.conn
            .execute(
                "INSERT OR REPLACE INTO heaps (id, images, status, error, updated)
             VALUES (?1, ?2, 'failed', ?3, datetime('now'))",
                params![e.id, e.images.display().to_string(), error],
            )
            .map_err(|e| self.error(e))?;
        Ok(())
    }

    /// Every row, by id.
    ///
    /// # Errors
    /// On a database error.
    pub fn rows(&self) -> Result<Vec<Row>> {
        self.read_rows().map_err(|e| self.error(e))
    }

    fn read_rows(&self) -> rusqlite::Result<Vec<Row>> {
        let mut st = self.conn.prepare(
            "SELECT id, images, status, error, lat_deg, lon_deg, volume_m3, volume_low_m3, volume_high_m3,
             scale_source, photos, seconds FROM heaps ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            let status: String = r.get(2)?;
            Ok(Row {
                id: r.get(0)?,
                images: r.get(1)?,
                status: RowStatus::parse(&status).unwrap_or(RowStatus::Failed),
                error: r.get(3)?,
                lat_deg: r.get(4)?,
                lon_deg: r.get(5)?,
                volume_m3: r.get(6)?,
                volume_low_m3: r.get(7)?,
                volume_high_m3: r.get(8)?,
                scale_source: r.get(9)?,
                photos: r.get(10)?,
                seconds: r.get(11)?,
            })
        })?;
        rows.collect()
    }
}

/// Writes the rows as CSV (atomically).
///
/// # Errors
/// When the file cannot be written.
pub fn write_csv(rows: &[Row], path: &Path) -> Result<()> {
    write_atomic(path, |w| {
        let mut csv = csv::Writer::from_writer(w);
        for r in rows {
            let safe = Row {
                id: spreadsheet_text(&r.id),
                images: spreadsheet_text(&r.images),
                error: r.error.as_deref().map(spreadsheet_text),
                ..r.clone()
            };
            csv.serialize(safe).map_err(std::io::Error::other)?;
        }
        csv.flush()
    })
    .map_err(Error::from)
}

/// A text cell that a spreadsheet will not run: one starting with `=`, `+`, `-`, `@`, a tab or a carriage
/// return (a formula to Excel, LibreOffice and Google Sheets) gets a leading `'`, as OWASP advises against CSV
/// injection; other text is unchanged.
pub fn spreadsheet_text(text: &str) -> String {
    if text.starts_with(['=', '+', '-', '@', '\t', '\r']) { format!("'{text}") } else { text.to_string() }
}

/// How a batch runs.
#[derive(Debug, Clone, Default)]
pub struct BatchOptions {
    /// How each heap is measured (a manifest entry's marker size replaces `marker_size_m`).
    pub volume: VolumeOptions,
    /// Measure heaps again even when finished.
    pub force: bool,
}

/// What happened to one heap of a batch, as it happens.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "outcome", rename_all = "lowercase")]
pub enum HeapOutcome {
    /// Measured now.
    Measured {
        /// Volume (m³).
        volume_m3: f64,
        /// 95 % interval.
        interval_m3: crate::volume::Interval,
        /// Wall time (s).
        seconds: f64,
    },
    /// Finished in an earlier run, not measured again.
    Skipped,
    /// Failed now.
    Failed {
        /// Why.
        reason: String,
    },
}

/// One heap's event: its place in the manifest and what happened; `None` when it begins.
#[derive(Debug, Clone)]
pub struct BatchEvent<'a> {
    /// 0-based position in the manifest.
    pub index: usize,
    /// Heaps in the manifest.
    pub total: usize,
    /// The entry.
    pub entry: &'a Entry,
    /// `None` as the heap begins; then its outcome.
    pub outcome: Option<&'a HeapOutcome>,
}

/// What a batch did.
#[derive(Debug, Clone, Serialize)]
pub struct BatchReport {
    /// Heaps measured in this run.
    pub measured: usize,
    /// Heaps finished before and skipped.
    pub skipped: usize,
    /// Heaps that failed in this run.
    pub failed: usize,
    /// Every row of the database, by id.
    pub heaps: Vec<Row>,
    /// The database.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub database: PathBuf,
    /// Its CSV export.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub csv: PathBuf,
}

/// Measures every heap of the manifest at `manifest` into `out/<id>/`, recording each in `out/heaps.sqlite`
/// and `out/heaps.csv`; a heap whose row says `ok` and whose `report.json` exists is skipped unless
/// `options.force`. A heap that fails is recorded with its reason and the batch goes on; `on_event` hears of each
/// heap as it begins and ends.
///
/// # Errors
/// A manifest that cannot be read, invalid options, or a database or output folder that cannot be written;
/// never a single heap's failure (see [`BatchReport::failed`]).
pub fn run_batch(
    manifest: &Path,
    out: &Path,
    options: &BatchOptions,
    progress: &dyn Progress,
    on_event: &mut dyn FnMut(BatchEvent<'_>),
) -> Result<BatchReport> {
    let entries = read_manifest(manifest)?;
    options.volume.validate()?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let database = out.join("heaps.sqlite");
    let db = Database::open(&database)?;
    let (mut measured, mut skipped, mut failed) = (0, 0, 0);
    for (index, e) in entries.iter().enumerate() {
        let event = |outcome| BatchEvent { index, total: entries.len(), entry: e, outcome };
        let dir = out.join(&e.id);
        if !options.force && db.status(&e.id)? == Some(RowStatus::Ok) && dir.join("report.json").exists() {
            skipped += 1;
            on_event(event(Some(&HeapOutcome::Skipped)));
            continue;
        }
        on_event(event(None));
        let volume = VolumeOptions {
            marker_size_m: e.marker_size_m.or(options.volume.marker_size_m),
            ..options.volume.clone()
        };
        let result = measure_heap(&e.images, &volume, progress).and_then(|mut m| {
            m.report.id = e.id.clone();
            m.write(&dir).map(|()| m.report)
        });
        let outcome = match result {
            Ok(r) => {
                db.record_ok(&r)?;
                measured += 1;
                HeapOutcome::Measured {
                    volume_m3: r.volume_m3,
                    interval_m3: r.uncertainty.interval_m3,
                    seconds: r.seconds.total,
                }
            }
            Err(err) => {
                let reason = err.to_string();
                db.record_failure(e, &reason)?;
                failed += 1;
                HeapOutcome::Failed { reason }
            }
        };
        on_event(event(Some(&outcome)));
    }
    let heaps = db.rows()?;
    let csv = out.join("heaps.csv");
    write_csv(&heaps, &csv)?;
    Ok(BatchReport { measured, skipped, failed, heaps, database, csv })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifests_are_checked_and_resolved() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.json");
        std::fs::write(&p, r#"{"heaps": [{"id": "a", "images": "a/img"}, {"id": "b", "images": "/abs", "marker_size_m": 0.2}]}"#).unwrap();
        let m = read_manifest(&p).unwrap();
        assert_eq!(m[0].images, dir.path().join("a/img"));
        assert_eq!(m[1].images, PathBuf::from("/abs"));
        assert_eq!(m[1].marker_size_m, Some(0.2));
        for (bad, why) in [
            (r#"{"heaps": [{"id": "a", "images": "x"}, {"id": "a", "images": "y"}]}"#, "twice"),
            (r#"{"heaps": [{"id": "../up", "images": "x"}]}"#, "cannot name a folder"),
            (r#"{"heaps": []}"#, "no heap"),
            (r#"{"heaps": [{"id": "a"}]}"#, "not a heap manifest"),
            (r#"{"heaps": [{"id": "a", "images": "x", "colour": 1}]}"#, "not a heap manifest"),
            (r#"{"heaps": [{"id": "a", "ima"#, "not a heap manifest"),
            (r#"{"heaps": [{"id": "a", "images": "x", "marker_size_m": 0}]}"#, "not between"),
        ] {
            std::fs::write(&p, bad).unwrap();
            let e = read_manifest(&p).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains("m.json"), "{bad}: {e}");
        }
    }

    #[test]
    fn failures_are_rows_and_csv_lists_them() {
        let dir = tempfile::tempdir().unwrap();
        let db = Database::open(&dir.path().join("h.sqlite")).unwrap();
        let e = Entry { id: "x".into(), images: "/nowhere".into(), marker_size_m: None };
        db.record_failure(&e, "no photos").unwrap();
        assert_eq!(db.status("x").unwrap(), Some(RowStatus::Failed));
        assert_eq!(db.status("y").unwrap(), None);
        let rows = db.rows().unwrap();
        write_csv(&rows, &dir.path().join("h.csv")).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("h.csv")).unwrap();
        assert!(csv.starts_with("id,images,status,error,"), "{csv}");
        assert!(csv.contains("x,/nowhere,failed,no photos"), "{csv}");
        // An id, folder or error a spreadsheet would run as a formula is written as text.
        let e = Entry { id: "=cmd|' /C calc'!A0".into(), images: "@SUM(1)".into(), marker_size_m: None };
        db.record_failure(&e, "-2+3").unwrap();
        write_csv(&db.rows().unwrap(), &dir.path().join("h.csv")).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("h.csv")).unwrap();
        let line = csv.lines().find(|l| l.contains("cmd")).unwrap();
        assert!(line.starts_with("'=cmd|' /C calc'!A0,'@SUM(1),failed,'-2+3,"), "{line}");
        assert_eq!(spreadsheet_text("heap 7"), "heap 7");
        // Not a database: a clear error.
        std::fs::write(dir.path().join("bad.sqlite"), b"this is not sqlite at all, just text....").unwrap();
        let err =
            Database::open(&dir.path().join("bad.sqlite")).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("bad.sqlite"), "{err}");
    }
}
