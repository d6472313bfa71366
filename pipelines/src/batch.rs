//! Many heaps, one job each, resumable (`heapscan volume --batch manifest.json`): one row per heap in an embedded
//! SQLite database (`heaps.sqlite`) and its CSV export (`heaps.csv`).
//!
//! The manifest: `{"heaps": [{"id": "dump-01", "images": "dump-01/photos", "marker_size_m": 0.25}, ...]}`
//! (`marker_size_m` optional; `images` relative to the manifest's folder). A heap whose row says `done` and whose
//! `report.json` exists is skipped on the next run; failed heaps are tried again.

use std::path::{Path, PathBuf};

use heapscan_pointcloud::io::write_atomic;
use serde::{Deserialize, Serialize};

use crate::progress::Progress;
use crate::store::{HeapRow, HeapState, Store, export};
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

/// The batch's heap database: the [`Store`] that the service shares, driven from synchronous code.
pub struct Database {
    store: Store,
    runtime: tokio::runtime::Runtime,
}

impl Database {
    /// Opens (creating if needed) the SQLite database at `path`.
    ///
    /// # Errors
    /// When the file is not a heapscan database or cannot be created.
    pub fn open(path: &Path) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| Error::io(path, e))?;
        let store = runtime.block_on(Store::open_sqlite(path))?;
        Ok(Self { store, runtime })
    }

    /// The state of a heap, if it has a row.
    ///
    /// # Errors
    /// On a database error.
    pub fn state(&self, id: &str) -> Result<Option<HeapState>> {
        Ok(self.runtime.block_on(self.store.get(id))?.map(|r| r.state))
    }

    /// Records a measured heap.
    ///
    /// # Errors
    /// On a database error.
    pub fn record_ok(&self, r: &HeapReport) -> Result<()> {
        self.runtime.block_on(self.store.record_batch_done(r))
    }

    /// Records a heap that failed, with why.
    ///
    /// # Errors
    /// On a database error.
    pub fn record_failure(&self, e: &Entry, error: &str) -> Result<()> {
        self.runtime.block_on(self.store.record_batch_failure(&e.id, &e.images.display().to_string(), error))
    }

    /// Every row, by id.
    ///
    /// # Errors
    /// On a database error.
    pub fn rows(&self) -> Result<Vec<HeapRow>> {
        self.runtime.block_on(self.store.all_by_id())
    }
}

impl Drop for Database {
    fn drop(&mut self) {
        self.runtime.block_on(self.store.close());
    }
}

/// Writes the rows as CSV (atomically): [`export::write_csv`]'s columns.
///
/// # Errors
/// When the file cannot be written.
pub fn write_csv(rows: &[HeapRow], path: &Path) -> Result<()> {
    write_atomic(path, |w| export::write_csv(rows, w)).map_err(Error::from)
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
    pub heaps: Vec<HeapRow>,
    /// The database.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub database: PathBuf,
    /// Its CSV export.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub csv: PathBuf,
}

/// Measures every heap of the manifest at `manifest` into `out/<id>/`, recording each in `out/heaps.sqlite`
/// and `out/heaps.csv`; a heap whose row says `done` and whose `report.json` exists is skipped unless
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
        if !options.force && db.state(&e.id)? == Some(HeapState::Done) && dir.join("report.json").exists() {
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
        assert_eq!(db.state("x").unwrap(), Some(HeapState::Failed));
        assert_eq!(db.state("y").unwrap(), None);
        // A second failure replaces the first, and counts the attempt.
        db.record_failure(&e, "no photos at all").unwrap();
        let rows = db.rows().unwrap();
        assert_eq!(
            (rows.len(), rows[0].attempts, rows[0].error.as_deref()),
            (1, 2, Some("no photos at all"))
        );
        write_csv(&rows, &dir.path().join("h.csv")).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("h.csv")).unwrap();
        assert!(csv.starts_with("id,state,created,"), "{csv}");
        assert!(csv.contains("x,failed,") && csv.contains(",no photos at all,/nowhere"), "{csv}");
        // Not a database: a clear error.
        std::fs::write(dir.path().join("bad.sqlite"), b"this is not sqlite at all, just text....").unwrap();
        let err =
            Database::open(&dir.path().join("bad.sqlite")).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("bad.sqlite"), "{err}");
    }
}
