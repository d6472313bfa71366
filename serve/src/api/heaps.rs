//! Submitting a heap, reading its status, deleting it and measuring it again.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::extract::{ConnectInfo, Multipart, Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use heapscan_pipelines::store::export::rfc3339_ms;
use heapscan_pipelines::store::queue::{NewHeap, Submitted};
use heapscan_pipelines::store::{HeapRow, HeapState, Origin};
use heapscan_pipelines::volume::Interval;
use serde::Serialize;

use super::{AppState, client_ip};
use crate::auth::require_token;
use crate::upload::{Incoming, receive};
use crate::{Error, Result};

/// Longest idempotency key accepted.
const MAX_KEY_LEN: usize = 200;

/// A heap as the API shows it.
#[derive(Debug, Serialize)]
pub struct HeapView {
    /// Its id.
    pub id: String,
    /// `upload` or `batch`.
    pub origin: Origin,
    /// queued, running, done, failed.
    pub state: HeapState,
    /// The stage a running heap is in, and the fraction of it done.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    /// Times a worker took it.
    pub attempts: i64,
    /// Why it failed (or why the last attempt did, while it is retried).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// What to do: retake photos, add a marker.
    pub advice: Vec<String>,
    /// Volume (m³, or cubed model units when `scale_source` is `none`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub volume_m3: Option<f64>,
    /// 95 % interval.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interval_m3: Option<Interval>,
    /// What set the scale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_source: Option<String>,
    /// The heap's centre (WGS 84).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub location: Option<Location>,
    /// Photos given.
    pub photo_count: i64,
    /// Photos registered / given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub photos_registered: Option<String>,
    /// Seconds the measurement took.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
    /// When it was submitted (RFC 3339, UTC).
    pub created: String,
    /// When it last changed.
    pub updated: String,
    /// Where to read it and its results.
    pub links: Links,
}

/// A running heap's stage.
#[derive(Debug, Serialize)]
pub struct Stage {
    /// What it is doing.
    pub name: String,
    /// Fraction done (0–1).
    pub progress: f64,
}

/// A point.
#[derive(Debug, Serialize)]
pub struct Location {
    /// Latitude (degrees).
    pub lat_deg: f64,
    /// Longitude (degrees).
    pub lon_deg: f64,
}

/// Links of a heap.
#[derive(Debug, Serialize)]
pub struct Links {
    /// This status.
    #[serde(rename = "self")]
    pub status: String,
    /// The report, sheet, mesh and cloud, once measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
    /// The one-page sheet (PNG).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sheet: Option<String>,
    /// The surface (PLY).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh: Option<String>,
    /// The heap's points (PLY).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cloud: Option<String>,
}

impl HeapView {
    /// The view of a row.
    pub fn of(r: &HeapRow) -> Self {
        let base = format!("/api/heaps/{}", r.id);
        let file = |name: &str| r.result.as_ref().map(|_| format!("{base}/{name}"));
        HeapView {
            id: r.id.clone(),
            origin: r.origin,
            state: r.state,
            stage: r
                .stage
                .clone()
                .filter(|_| r.state == HeapState::Running)
                .map(|name| Stage { name, progress: r.progress.unwrap_or(0.0) }),
            attempts: r.attempts,
            error: r.error.clone(),
            advice: r.advice.as_deref().map(|a| a.lines().map(str::to_string).collect()).unwrap_or_default(),
            volume_m3: r.volume_m3,
            interval_m3: r.volume_low_m3.zip(r.volume_high_m3).map(|(low, high)| Interval { low, high }),
            scale_source: r.scale_source.clone(),
            location: r.lat_deg.zip(r.lon_deg).map(|(lat_deg, lon_deg)| Location { lat_deg, lon_deg }),
            photo_count: r.photo_count,
            photos_registered: r.photos.clone(),
            seconds: r.seconds,
            created: rfc3339_ms(r.created_ms),
            updated: rfc3339_ms(r.updated_ms),
            links: Links {
                report: file("report.json"),
                sheet: file("sheet.png"),
                mesh: file("mesh.ply"),
                cloud: file("cloud.ply"),
                status: base,
            },
        }
    }
}

/// The answer to a submission.
#[derive(Debug, Serialize)]
pub struct Accepted {
    /// The heap's id.
    pub id: String,
    /// Its state now.
    pub state: HeapState,
    /// Where to follow it.
    pub status_url: String,
    /// Whether this submission repeated an earlier one's idempotency key.
    pub repeated: bool,
}

/// The `Idempotency-Key` header, checked.
fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>> {
    let Some(v) = headers.get("idempotency-key") else { return Ok(None) };
    let key = v.to_str().map_err(|_| Error::bad_request("the Idempotency-Key header is not text"))?.trim();
    if key.is_empty() || key.len() > MAX_KEY_LEN {
        return Err(Error::bad_request(format!("the Idempotency-Key must be 1 to {MAX_KEY_LEN} characters")));
    }
    Ok(Some(key.to_string()))
}

fn accepted(status: StatusCode, id: String, state: HeapState, repeated: bool) -> Response {
    let url = format!("/api/heaps/{id}");
    let body = Accepted { id, state, status_url: url.clone(), repeated };
    (status, [(header::LOCATION, url)], Json(body)).into_response()
}

/// `POST /api/heaps` (multipart: `photos` files, optional `marker_size_m` and `object` (a4, letter, card);
/// optional `Idempotency-Key` header): 202 with the new heap's id, or 200 with the earlier heap for a repeated key.
///
/// An answer given before the whole body was read (a refusal) says `Connection: close`: the server will not read
/// the rest, so the client must not send its next request on this connection. A repeated key's photos are read
/// (and dropped) before the answer, so that a retrying phone reads its 200 instead of a reset.
pub async fn submit(
    state: State<Arc<AppState>>,
    connect: ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    multipart: Multipart,
) -> Response {
    let (response, body_read) = match receive_submission(state, connect, headers, multipart).await {
        Ok((response, body_read)) => (response, body_read),
        Err(e) => (e.into_response(), false),
    };
    let mut response = response;
    if !body_read {
        response.headers_mut().insert(header::CONNECTION, header::HeaderValue::from_static("close"));
    }
    response
}

/// Reads a multipart body to its end, keeping nothing; whether it ended well.
async fn drain(mut multipart: Multipart) -> bool {
    loop {
        match multipart.next_field().await {
            Ok(Some(mut field)) => loop {
                match field.chunk().await {
                    Ok(Some(_)) => {}
                    Ok(None) => break,
                    Err(_) => return false,
                }
            },
            Ok(None) => return true,
            Err(_) => return false,
        }
    }
}

/// The submission; with whether its body was read to the end.
async fn receive_submission(
    State(state): State<Arc<AppState>>,
    connect: ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    multipart: Multipart,
) -> Result<(Response, bool)> {
    let start = Instant::now();
    state.check_rate(client_ip(&connect))?;
    let key = idempotency_key(&headers)?;
    if let Some(k) = &key
        && let Some(existing) = state.store.find_by_key(k).await?
    {
        // The retry's photos are still coming: read them to the end (the body limit still holds), so that the
        // client, still sending, gets this answer rather than a reset connection.
        let drained = drain(multipart).await;
        return Ok((accepted(StatusCode::OK, existing.id, existing.state, true), drained));
    }
    let uploads = state.data.join("uploads");
    let incoming = Incoming::new(&uploads)?;
    let received = receive(multipart, &state.limits, &incoming).await?;
    let id = uuid::Uuid::new_v4().simple().to_string();
    let images = format!("uploads/{id}");
    incoming.keep(&state.data.join(&images))?;
    let heap = NewHeap {
        id: id.clone(),
        images: images.clone(),
        idempotency_key: key,
        options_json: serde_json::to_string(&received.options)
            .map_err(|e| Error::bad_request(e.to_string()))?,
        photo_count: received.photos as i64,
        position: received.device_position,
    };
    let submitted = state.store.submit(&heap).await;
    let remove_photos = || {
        let _ = std::fs::remove_dir_all(state.data.join(&images));
    };
    match submitted {
        Ok(Submitted::Created) => {
            state.metrics.submissions.inc();
            state.metrics.accept_seconds.observe(start.elapsed().as_secs_f64());
            state.wake.notify_waiters();
            tracing::info!(heap = %id, photos = received.photos, "queued");
            Ok((accepted(StatusCode::ACCEPTED, id, HeapState::Queued, false), true))
        }
        Ok(Submitted::Existing(earlier)) => {
            // The same key raced in twice: the first one's heap stands.
            remove_photos();
            let state_now = state.store.get(&earlier).await?.map_or(HeapState::Queued, |r| r.state);
            Ok((accepted(StatusCode::OK, earlier, state_now, true), true))
        }
        Err(e) => {
            remove_photos();
            Err(e.into())
        }
    }
}

/// `GET /api/heaps/{id}`.
pub async fn status(State(state): State<Arc<AppState>>, Path(id): Path<String>) -> Result<Json<HeapView>> {
    let row = state.store.get(&id).await?.ok_or_else(|| Error::not_found(format!("no heap {id:?}")))?;
    Ok(Json(HeapView::of(&row)))
}

/// `DELETE /api/heaps/{id}` (bearer token): the row, its photos and results.
pub async fn delete(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<StatusCode> {
    let who = require_token(&state.store, &headers).await?;
    let row = state.store.get(&id).await?.ok_or_else(|| Error::not_found(format!("no heap {id:?}")))?;
    state.store.delete(&id).await?;
    if row.origin == Origin::Upload {
        for dir in [state.data.join(&row.images), state.data.join("results").join(&row.id)] {
            if let Err(e) = std::fs::remove_dir_all(&dir)
                && e.kind() != std::io::ErrorKind::NotFound
            {
                tracing::warn!(heap = %id, error = %e, "cannot remove {}", dir.display());
            }
        }
    }
    tracing::info!(heap = %id, by = %who, "deleted");
    Ok(StatusCode::NO_CONTENT)
}

/// `POST /api/heaps/{id}/rerun` (bearer token): a finished or failed upload queued again.
pub async fn rerun(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Response> {
    let who = require_token(&state.store, &headers).await?;
    let row = state.store.get(&id).await?.ok_or_else(|| Error::not_found(format!("no heap {id:?}")))?;
    if row.origin != Origin::Upload {
        return Err(Error::request(StatusCode::CONFLICT, "a batch's heap is measured again by its batch"));
    }
    if !state.store.requeue(&id).await? {
        return Err(Error::request(
            StatusCode::CONFLICT,
            format!("heap {id} is {} already", row.state.name()),
        ));
    }
    state.wake.notify_waiters();
    tracing::info!(heap = %id, by = %who, "queued again");
    Ok(accepted(StatusCode::ACCEPTED, id, HeapState::Queued, false))
}
