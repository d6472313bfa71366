//! The HTTP API: the router, the shared state, and the request metrics. Handlers are thin: they parse, call
//! the store, and let [`crate::Error`] choose the status.

mod files;
mod heaps;
mod list;
mod pages;

use std::net::{IpAddr, SocketAddr};
use std::num::NonZeroU32;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::extract::{ConnectInfo, DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};
use heapscan_pipelines::store::Store;
use tokio::sync::Notify;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::metrics::{Metrics, RequestLabels, StateLabels};
use crate::options::Limits;
use crate::{Error, Result};

/// What every handler shares.
pub struct AppState {
    /// The database.
    pub store: Store,
    /// The data folder.
    pub data: PathBuf,
    /// Upload limits.
    pub limits: Limits,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    /// Submissions per client address.
    pub limiter: DefaultKeyedRateLimiter<IpAddr>,
    /// Wakes this process's idle workers when a heap is queued.
    pub wake: Arc<Notify>,
}

impl AppState {
    /// The state for a store and data folder.
    pub fn new(
        store: Store,
        data: PathBuf,
        limits: Limits,
        metrics: Arc<Metrics>,
        wake: Arc<Notify>,
    ) -> Self {
        let per_minute = NonZeroU32::new(limits.submissions_per_minute).unwrap_or(NonZeroU32::MIN);
        let burst = NonZeroU32::new(limits.submission_burst).unwrap_or(NonZeroU32::MIN);
        let limiter = RateLimiter::keyed(Quota::per_minute(per_minute).allow_burst(burst));
        AppState { store, data, limits, metrics, limiter, wake }
    }

    /// 429 when `client` has submitted over its rate.
    fn check_rate(&self, client: IpAddr) -> Result<()> {
        self.limiter.check_key(&client).map_err(|_| {
            Error::request(
                StatusCode::TOO_MANY_REQUESTS,
                "too many submissions from this address; try again in a minute",
            )
        })?;
        // Forget addresses that are back to a full bucket, so that the table stays small.
        if self.limiter.len() > 10_000 {
            self.limiter.retain_recent();
        }
        Ok(())
    }
}

/// The router over `state`.
pub fn router(state: Arc<AppState>) -> Router {
    let timeout = state.limits.request_timeout;
    let body_limit = state.limits.max_request_bytes;
    Router::new()
        .route("/", get(pages::capture))
        .route("/dashboard", get(pages::dashboard))
        .route("/assets/{name}", get(pages::asset))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/heaps", post(heaps::submit).get(list::list))
        .route("/api/heaps.geojson", get(list::geojson))
        .route("/api/heaps.csv", get(list::csv))
        .route("/api/heaps/{id}", get(heaps::status).delete(heaps::delete))
        .route("/api/heaps/{id}/rerun", post(heaps::rerun))
        .route("/api/heaps/{id}/photos", get(files::photos))
        .route("/api/heaps/{id}/photos/{name}", get(files::photo))
        .route("/api/heaps/{id}/{file}", get(files::result_file))
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn_with_state(state.clone(), count_requests))
        .layer(TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, timeout))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Counts every answer by route pattern, method and status.
async fn count_requests(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let method = request.method().to_string();
    let response = next.run(request).await;
    let labels = RequestLabels { route, method, status: response.status().as_u16() };
    state.metrics.requests.get_or_create(&labels).inc();
    response
}

/// The client's address, for rate limits.
pub(crate) fn client_ip(connect: &ConnectInfo<SocketAddr>) -> IpAddr {
    connect.0.ip()
}

/// The health answer.
#[derive(serde::Serialize)]
struct Health {
    status: &'static str,
}

/// 200 when the database answers, 503 when it does not.
async fn healthz(State(state): State<Arc<AppState>>) -> Response {
    match state.store.ping().await {
        Ok(()) => (StatusCode::OK, axum::Json(Health { status: "ok" })).into_response(),
        Err(e) => {
            tracing::warn!(error = %e, "health check: database unavailable");
            Error::from(e).into_response()
        }
    }
}

/// The Prometheus text exposition, with the queue read now.
async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    if let Ok(c) = state.store.counts().await {
        for (name, n) in
            [("queued", c.queued), ("running", c.running), ("done", c.done), ("failed", c.failed)]
        {
            state.metrics.heaps.get_or_create(&StateLabels { state: name }).set(n);
        }
    }
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], state.metrics.encode())
        .into_response()
}
