//! Listing heaps with paging and filters, and the exports of every heap (GeoJSON, CSV).

use std::sync::Arc;

use axum::Json;
use axum::extract::{Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use heapscan_pipelines::store::{HeapState, ListFilter, export};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::heaps::HeapView;
use crate::{Error, Result};

/// Rows a page holds unless asked (and at most).
const DEFAULT_PAGE: i64 = 50;
const MAX_PAGE: i64 = 500;

/// The query of a listing or an export.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    /// Rows per page.
    pub limit: Option<i64>,
    /// Rows to skip.
    pub offset: Option<i64>,
    /// `west,south,east,north` in degrees.
    pub bbox: Option<String>,
    /// Made at or after (RFC 3339, or a date `2026-12-01`).
    pub since: Option<String>,
    /// Made before.
    pub until: Option<String>,
    /// queued, running, done, failed.
    pub state: Option<String>,
}

fn parse_time(name: &str, text: &str) -> Result<i64> {
    let full = if text.len() == 10 { format!("{text}T00:00:00Z") } else { text.to_string() };
    let t = humantime::parse_rfc3339_weak(full.trim_end_matches('Z'))
        .map_err(|e| Error::bad_request(format!("{name} {text:?} is not an RFC 3339 time or a date: {e}")))?;
    let ms = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_err(|_| Error::bad_request(format!("{name} is before 1970")))?;
    Ok(ms.as_millis() as i64)
}

fn parse_bbox(text: &str) -> Result<[f64; 4]> {
    let bad = || Error::bad_request(format!("bbox {text:?} is not west,south,east,north in degrees"));
    let v: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad())?;
    let [w, s, e, n] = <[f64; 4]>::try_from(v).map_err(|_| bad())?;
    let lon = -180.0..=180.0;
    let lat = -90.0..=90.0;
    if !(lon.contains(&w) && lon.contains(&e) && lat.contains(&s) && lat.contains(&n) && w <= e && s <= n) {
        return Err(bad());
    }
    Ok([w, s, e, n])
}

impl ListQuery {
    /// The store's filter; `page` bounds the limit.
    fn filter(&self, page: bool) -> Result<ListFilter> {
        let limit = match (self.limit, page) {
            (Some(l), _) if !(1..=MAX_PAGE).contains(&l) => {
                return Err(Error::bad_request(format!("limit {l} is not between 1 and {MAX_PAGE}")));
            }
            (Some(l), _) => Some(l),
            (None, true) => Some(DEFAULT_PAGE),
            (None, false) => None,
        };
        let offset = self.offset.unwrap_or(0);
        if offset < 0 {
            return Err(Error::bad_request("offset must not be negative"));
        }
        Ok(ListFilter {
            bbox: self.bbox.as_deref().map(parse_bbox).transpose()?,
            since_ms: self.since.as_deref().map(|t| parse_time("since", t)).transpose()?,
            until_ms: self.until.as_deref().map(|t| parse_time("until", t)).transpose()?,
            state: self
                .state
                .as_deref()
                .map(|s| {
                    HeapState::parse(s).ok_or_else(|| {
                        Error::bad_request(format!("state {s:?} is not queued, running, done or failed"))
                    })
                })
                .transpose()?,
            limit,
            offset,
        })
    }
}

/// A page of heaps.
#[derive(Serialize)]
pub struct Page {
    /// The heaps, newest first.
    pub heaps: Vec<HeapView>,
    /// Rows per page.
    pub limit: i64,
    /// Rows skipped.
    pub offset: i64,
    /// The next page's offset, when this page was full.
    pub next_offset: Option<i64>,
}

/// `GET /api/heaps?limit&offset&bbox&since&until&state`.
pub async fn list(State(state): State<Arc<AppState>>, Query(q): Query<ListQuery>) -> Result<Json<Page>> {
    let filter = q.filter(true)?;
    let rows = state.store.list(&filter).await?;
    let limit = filter.limit.unwrap_or(DEFAULT_PAGE);
    let full = rows.len() as i64 == limit;
    Ok(Json(Page {
        heaps: rows.iter().map(HeapView::of).collect(),
        limit,
        offset: filter.offset,
        next_offset: full.then_some(filter.offset + limit),
    }))
}

/// `GET /api/heaps.geojson` (the listing's filters; every heap by default).
pub async fn geojson(State(state): State<Arc<AppState>>, Query(q): Query<ListQuery>) -> Result<Response> {
    let rows = state.store.list(&q.filter(false)?).await?;
    let mut body = Vec::new();
    export::write_geojson(&rows, &mut body).map_err(|e| Error::io("heaps.geojson", e))?;
    Ok(([(header::CONTENT_TYPE, "application/geo+json")], body).into_response())
}

/// `GET /api/heaps.csv`.
pub async fn csv(State(state): State<Arc<AppState>>, Query(q): Query<ListQuery>) -> Result<Response> {
    let rows = state.store.list(&q.filter(false)?).await?;
    let mut body = Vec::new();
    export::write_csv(&rows, &mut body).map_err(|e| Error::io("heaps.csv", e))?;
    let headers = [
        (header::CONTENT_TYPE, "text/csv; charset=utf-8"),
        (header::CONTENT_DISPOSITION, "attachment; filename=\"heaps.csv\""),
    ];
    Ok((headers, body).into_response())
}
