//! A measured heap's files, and (with a token) the citizen's photos without their metadata.

use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use heapscan_pipelines::store::{HeapRow, Origin};
use serde::Serialize;

use super::AppState;
use crate::auth::require_token;
use crate::upload::without_metadata;
use crate::{Error, Result};

/// The result files a heap serves, with their media types; no other name reaches the file system.
const RESULT_FILES: &[(&str, &str)] = &[
    ("report.json", "application/json"),
    ("sheet.png", "image/png"),
    ("mesh.ply", "application/octet-stream"),
    ("cloud.ply", "application/octet-stream"),
];

async fn upload_row(state: &AppState, id: &str) -> Result<HeapRow> {
    let row = state.store.get(id).await?.ok_or_else(|| Error::not_found(format!("no heap {id:?}")))?;
    if row.origin != Origin::Upload {
        return Err(Error::not_found(format!("heap {id} is a batch's: its files are in the batch's folder")));
    }
    Ok(row)
}

async fn read(path: std::path::PathBuf) -> Result<Vec<u8>> {
    tokio::fs::read(&path).await.map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::not_found("the file is gone"),
        _ => Error::io(path, e),
    })
}

/// `GET /api/heaps/{id}/{file}`: report.json, sheet.png, mesh.ply or cloud.ply of a measured heap.
pub async fn result_file(
    State(state): State<Arc<AppState>>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response> {
    let &(name, media) = RESULT_FILES.iter().find(|(n, _)| *n == file).ok_or_else(|| {
        Error::not_found(format!("no file {file:?} (a heap has report.json, sheet.png, mesh.ply, cloud.ply)"))
    })?;
    let row = upload_row(&state, &id).await?;
    let result = row
        .result
        .ok_or_else(|| Error::not_found(format!("heap {id} is {}, not measured", row.state.name())))?;
    let bytes = read(state.data.join(result).join(name)).await?;
    let disposition = format!("inline; filename=\"{id}-{name}\"");
    Ok(([(header::CONTENT_TYPE, media.to_string()), (header::CONTENT_DISPOSITION, disposition)], bytes)
        .into_response())
}

/// A heap's photo list.
#[derive(Serialize)]
pub struct PhotoList {
    /// Their URLs, in capture order.
    pub photos: Vec<String>,
}

fn photo_names(dir: &std::path::Path) -> Result<Vec<String>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("photo_") && (n.ends_with(".jpg") || n.ends_with(".png")))
        .collect();
    names.sort();
    Ok(names)
}

/// `GET /api/heaps/{id}/photos` (bearer token).
pub async fn photos(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Json<PhotoList>> {
    require_token(&state.store, &headers).await?;
    let row = upload_row(&state, &id).await?;
    let names = photo_names(&state.data.join(&row.images))?;
    Ok(Json(PhotoList { photos: names.into_iter().map(|n| format!("/api/heaps/{id}/photos/{n}")).collect() }))
}

/// `GET /api/heaps/{id}/photos/{name}` (bearer token): the photo without EXIF, XMP or text metadata.
pub async fn photo(
    State(state): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, name)): Path<(String, String)>,
) -> Result<Response> {
    require_token(&state.store, &headers).await?;
    let row = upload_row(&state, &id).await?;
    let dir = state.data.join(&row.images);
    // Only a name the server gave, found in the folder's listing, is opened.
    let name = photo_names(&dir)?
        .into_iter()
        .find(|n| *n == name)
        .ok_or_else(|| Error::not_found(format!("heap {id} has no photo {name:?}")))?;
    let png = name.ends_with(".png");
    let bytes = read(dir.join(&name)).await?;
    let clean =
        without_metadata(bytes, png).map_err(|e| Error::io(dir.join(&name), std::io::Error::other(e)))?;
    let media = if png { "image/png" } else { "image/jpeg" };
    Ok(([(header::CONTENT_TYPE, media)], clean).into_response())
}
