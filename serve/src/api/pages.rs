//! The two pages, served from the binary: the citizen's capture page (`/`) and the city's dashboard
//! (`/dashboard`), hand-written HTML, CSS and JS with nothing fetched from elsewhere.

use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use crate::Error;

/// The assets by name, with their media types.
const ASSETS: &[(&str, &str, &str)] = &[
    ("style.css", "text/css; charset=utf-8", include_str!("../../assets/style.css")),
    ("exif.js", "text/javascript; charset=utf-8", include_str!("../../assets/exif.js")),
    ("capture.js", "text/javascript; charset=utf-8", include_str!("../../assets/capture.js")),
    ("dashboard.js", "text/javascript; charset=utf-8", include_str!("../../assets/dashboard.js")),
];

/// Only this server's own scripts, styles and images (blob: for thumbnails of photos not yet sent).
const CSP: &str = "default-src 'self'; img-src 'self' blob: data:; script-src 'self'; style-src 'self'; \
                   connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

fn page(html: &'static str) -> Response {
    let mut r = ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], html).into_response();
    r.headers_mut().insert(header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CSP));
    r.headers_mut().insert("x-content-type-options", HeaderValue::from_static("nosniff"));
    r
}

/// `GET /`: the capture page.
pub async fn capture() -> Response {
    page(include_str!("../../assets/capture.html"))
}

/// `GET /dashboard`: the dashboard.
pub async fn dashboard() -> Response {
    page(include_str!("../../assets/dashboard.html"))
}

/// `GET /assets/{name}`.
pub async fn asset(Path(name): Path<String>) -> Result<Response, Error> {
    let &(_, media, body) = ASSETS
        .iter()
        .find(|(n, _, _)| *n == name)
        .ok_or_else(|| Error::not_found(format!("no asset {name:?}")))?;
    let mut r = ([(header::CONTENT_TYPE, media)], body).into_response();
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    r.headers_mut().insert("x-content-type-options", HeaderValue::from_static("nosniff"));
    Ok(r)
}
