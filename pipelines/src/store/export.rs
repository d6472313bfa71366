//! The heap rows as a city's staff open them: CSV (spreadsheets; QGIS reads its `lon_deg`/`lat_deg` columns
//! as points) and GeoJSON (RFC 7946; QGIS and Leaflet open it as a point layer). One record per heap: where,
//! how much with its 95 % interval, when, and its state.

use std::time::{Duration, UNIX_EPOCH};

use serde::Serialize;

use super::{HeapRow, HeapState};

/// A time in ms since the Unix epoch as RFC 3339 UTC (`2026-12-24T16:43:41.123Z`).
pub fn rfc3339_ms(ms: i64) -> String {
    let t = UNIX_EPOCH + Duration::from_millis(ms.max(0) as u64);
    humantime::format_rfc3339_millis(t).to_string()
}

/// A text cell that a spreadsheet will not run: one starting with `=`, `+`, `-`, `@`, a tab or a carriage
/// return (a formula to Excel, LibreOffice and Google Sheets) gets a leading `'`, as OWASP advises against CSV
/// injection; other text is unchanged.
pub fn spreadsheet_text(text: &str) -> String {
    if text.starts_with(['=', '+', '-', '@', '\t', '\r']) { format!("'{text}") } else { text.to_string() }
}

/// One CSV record.
#[derive(Serialize)]
struct CsvRecord {
    id: String,
    state: HeapState,
    created: String,
    lat_deg: Option<f64>,
    lon_deg: Option<f64>,
    volume_m3: Option<f64>,
    volume_low_m3: Option<f64>,
    volume_high_m3: Option<f64>,
    scale_source: Option<String>,
    photos: Option<String>,
    seconds: Option<f64>,
    error: Option<String>,
    images: String,
}

/// Writes `rows` as CSV with a header line: id, state, created, lat_deg, lon_deg, volume_m3, volume_low_m3,
/// volume_high_m3, scale_source, photos, seconds, error, images. Text a spreadsheet would run is quoted as text.
///
/// # Errors
/// When `out` fails.
pub fn write_csv(rows: &[HeapRow], out: impl std::io::Write) -> std::io::Result<()> {
    let mut csv = csv::Writer::from_writer(out);
    for r in rows {
        let record = CsvRecord {
            id: spreadsheet_text(&r.id),
            state: r.state,
            created: rfc3339_ms(r.created_ms),
            lat_deg: r.lat_deg,
            lon_deg: r.lon_deg,
            volume_m3: r.volume_m3,
            volume_low_m3: r.volume_low_m3,
            volume_high_m3: r.volume_high_m3,
            scale_source: r.scale_source.clone(),
            photos: r.photos.clone(),
            seconds: r.seconds,
            error: r.error.as_deref().map(spreadsheet_text),
            images: spreadsheet_text(&r.images),
        };
        csv.serialize(record).map_err(std::io::Error::other)?;
    }
    if rows.is_empty() {
        // A header alone still tells a reader the columns.
        csv.write_record([
            "id",
            "state",
            "created",
            "lat_deg",
            "lon_deg",
            "volume_m3",
            "volume_low_m3",
            "volume_high_m3",
            "scale_source",
            "photos",
            "seconds",
            "error",
            "images",
        ])?;
    }
    csv.flush()
}

/// A GeoJSON feature collection.
#[derive(Serialize)]
struct FeatureCollection<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    features: Vec<Feature<'a>>,
}

#[derive(Serialize)]
struct Feature<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    id: &'a str,
    geometry: Option<Point>,
    properties: Properties<'a>,
}

#[derive(Serialize)]
struct Point {
    #[serde(rename = "type")]
    kind: &'static str,
    /// Longitude, latitude (RFC 7946 order).
    coordinates: [f64; 2],
}

#[derive(Serialize)]
struct Properties<'a> {
    id: &'a str,
    state: HeapState,
    created: String,
    volume_m3: Option<f64>,
    volume_low_m3: Option<f64>,
    volume_high_m3: Option<f64>,
    scale_source: Option<&'a str>,
    photos: Option<&'a str>,
    error: Option<&'a str>,
}

/// Writes `rows` as a GeoJSON FeatureCollection of points (a heap not yet located has a null geometry, as
/// RFC 7946 allows).
///
/// # Errors
/// When `out` fails.
pub fn write_geojson(rows: &[HeapRow], out: impl std::io::Write) -> std::io::Result<()> {
    let features = rows
        .iter()
        .map(|r| Feature {
            kind: "Feature",
            id: &r.id,
            geometry: r
                .lat_deg
                .zip(r.lon_deg)
                .map(|(lat, lon)| Point { kind: "Point", coordinates: [lon, lat] }),
            properties: Properties {
                id: &r.id,
                state: r.state,
                created: rfc3339_ms(r.created_ms),
                volume_m3: r.volume_m3,
                volume_low_m3: r.volume_low_m3,
                volume_high_m3: r.volume_high_m3,
                scale_source: r.scale_source.as_deref(),
                photos: r.photos.as_deref(),
                error: r.error.as_deref(),
            },
        })
        .collect();
    serde_json::to_writer(out, &FeatureCollection { kind: "FeatureCollection", features })
        .map_err(std::io::Error::other)
}
