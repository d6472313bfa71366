//! `heapscan volume --batch manifest.json`: many heaps, one job each, resumable; one row per heap in an embedded
//! SQLite database (`heaps.sqlite`) and its CSV export (`heaps.csv`).
//!
//! The manifest: `{"heaps": [{"id": "dump-01", "images": "dump-01/photos", "marker_size_m": 0.25}, ...]}`
//! (`marker_size_m` optional; `images` relative to the manifest's folder). A heap whose row says `ok` and whose
//! `report.json` exists is skipped on the next run; failed heaps are tried again.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use heapscan_pointcloud::io::write_atomic;
use rusqlite::{Connection, params};
use serde::Deserialize;

use super::heap::HeapReport;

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
/// Unreadable or malformed JSON, duplicate or unusable ids.
pub fn read_manifest(path: &Path) -> Result<Vec<Entry>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let m: Manifest = serde_json::from_str(&text).with_context(|| {
        format!("{}: not a heap manifest ({{\"heaps\": [{{\"id\": ..., \"images\": ...}}]}})", path.display())
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::with_capacity(m.heaps.len());
    for (k, mut e) in m.heaps.into_iter().enumerate() {
        if e.id.is_empty() || e.id.contains(['/', '\\']) || e.id == "." || e.id == ".." {
            bail!("{}: heap {k} has the id {:?}, which cannot name a folder", path.display(), e.id);
        }
        if !seen.insert(e.id.clone()) {
            bail!("{}: the id {:?} appears twice", path.display(), e.id);
        }
        if e.images.is_relative() {
            e.images = base.join(&e.images);
        }
        out.push(e);
    }
    if out.is_empty() {
        bail!("{}: the manifest lists no heap", path.display());
    }
    Ok(out)
}

/// The database of heaps.
pub struct Database {
    conn: Connection,
}

/// One row.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Row {
    /// Heap id.
    pub id: String,
    /// Photo folder.
    pub images: String,
    /// `ok` or `failed`.
    pub status: String,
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
        let conn = Connection::open(path).with_context(|| format!("opening {}", path.display()))?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS heaps (
                id TEXT PRIMARY KEY, images TEXT NOT NULL, status TEXT NOT NULL, error TEXT,
                lat_deg REAL, lon_deg REAL, volume_m3 REAL, volume_low_m3 REAL, volume_high_m3 REAL,
                scale_source TEXT, photos TEXT, seconds REAL,
                updated TEXT NOT NULL DEFAULT (datetime('now')))",
        )
        .with_context(|| format!("{}: not a heapscan heap database", path.display()))?;
        Ok(Self { conn })
    }

    /// The status of a heap, if it has a row.
    ///
    /// # Errors
    /// On a database error.
    pub fn status(&self, id: &str) -> Result<Option<String>> {
        let mut st = self.conn.prepare("SELECT status FROM heaps WHERE id = ?1")?;
        let mut rows = st.query(params![id])?;
        Ok(match rows.next()? {
            Some(r) => Some(r.get(0)?),
            None => None,
        })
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
                r.uncertainty.interval_m3[0],
                r.uncertainty.interval_m3[1],
                r.scale_source,
                format!("{}/{}", r.photos.registered, r.photos.given),
                r.seconds[3],
            ],
        )?;
        Ok(())
    }

    /// Records a heap that failed, with why.
    ///
    /// # Errors
    /// On a database error.
    pub fn record_failure(&self, e: &Entry, error: &str) -> Result<()> {
        self.conn.execute(
            "INSERT OR REPLACE INTO heaps (id, images, status, error, updated)
             VALUES (?1, ?2, 'failed', ?3, datetime('now'))",
            params![e.id, e.images.display().to_string(), error],
        )?;
        Ok(())
    }

    /// Every row, by id.
    ///
    /// # Errors
    /// On a database error.
    pub fn rows(&self) -> Result<Vec<Row>> {
        let mut st = self.conn.prepare(
            "SELECT id, images, status, error, lat_deg, lon_deg, volume_m3, volume_low_m3, volume_high_m3,
             scale_source, photos, seconds FROM heaps ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok(Row {
                id: r.get(0)?,
                images: r.get(1)?,
                status: r.get(2)?,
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
        Ok(rows.collect::<rusqlite::Result<Vec<Row>>>()?)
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
            csv.serialize(r).map_err(std::io::Error::other)?;
        }
        csv.flush()
    })
    .with_context(|| format!("writing {}", path.display()))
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
        ] {
            std::fs::write(&p, bad).unwrap();
            let e = format!("{:#}", read_manifest(&p).unwrap_err());
            assert!(e.contains(why) && e.contains("m.json"), "{bad}: {e}");
        }
    }

    #[test]
    fn failures_are_rows_and_csv_lists_them() {
        let dir = tempfile::tempdir().unwrap();
        let db = Database::open(&dir.path().join("h.sqlite")).unwrap();
        let e = Entry { id: "x".into(), images: "/nowhere".into(), marker_size_m: None };
        db.record_failure(&e, "no photos").unwrap();
        assert_eq!(db.status("x").unwrap().as_deref(), Some("failed"));
        assert_eq!(db.status("y").unwrap(), None);
        let rows = db.rows().unwrap();
        write_csv(&rows, &dir.path().join("h.csv")).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("h.csv")).unwrap();
        assert!(csv.starts_with("id,images,status,error,"), "{csv}");
        assert!(csv.contains("x,/nowhere,failed,no photos"), "{csv}");
        // Not a database: a clear error.
        std::fs::write(dir.path().join("bad.sqlite"), b"this is not sqlite at all, just text....").unwrap();
        let err = Database::open(&dir.path().join("bad.sqlite"))
            .err()
            .map(|e| format!("{e:#}"))
            .unwrap_or_default();
        assert!(err.contains("bad.sqlite"), "{err}");
    }
}
