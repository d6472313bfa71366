//! Receiving a submission: the multipart body read field by field under the limits, every photo decoded and
//! checked before it is kept, kept under names the server makes, in a folder that appears whole or not at all.

use std::path::{Path, PathBuf};

use axum::extract::Multipart;
use axum::extract::multipart::Field;
use axum::http::StatusCode;
use image::ImageFormat;
use serde::{Deserialize, Serialize};

use heapscan_pipelines::volume::FlatObject;

use crate::options::Limits;
use crate::{Error, Result};

/// What a submission asks of its measurement, kept with the heap as JSON.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmitOptions {
    /// Side (m) of a printed square marker in the photos.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker_size_m: Option<f64>,
    /// The flat object of known size the citizen says they laid by the heap (else all are searched for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<FlatObject>,
}

/// The marker sizes a submission may give (m).
const MARKER_RANGE_M: (f64, f64) = (0.01, 5.0);

/// A folder of a submission's photos being received: removed when dropped unless [`Incoming::keep`] moved it.
pub struct Incoming {
    dir: PathBuf,
    kept: bool,
}

impl Incoming {
    /// A new empty folder under `parent`.
    ///
    /// # Errors
    /// When it cannot be made.
    pub fn new(parent: &Path) -> Result<Self> {
        let dir = parent.join(format!(".incoming-{}", uuid::Uuid::new_v4().simple()));
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        Ok(Incoming { dir, kept: false })
    }

    /// Renames the folder to `to` (same file system: atomic).
    ///
    /// # Errors
    /// When the rename fails (the folder is then removed on drop).
    pub fn keep(mut self, to: &Path) -> Result<()> {
        std::fs::rename(&self.dir, to).map_err(|e| Error::io(to, e))?;
        self.kept = true;
        Ok(())
    }
}

impl Drop for Incoming {
    fn drop(&mut self) {
        if !self.kept {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// A received submission.
pub struct Received {
    /// Its measurement options.
    pub options: SubmitOptions,
    /// Photos kept.
    pub photos: usize,
    /// Where the submitting device was (latitude, longitude in degrees), sent when the photos carry no GPS: the
    /// heap's place until its photos' own positions replace it.
    pub device_position: Option<(f64, f64)>,
}

/// Reads a submission's fields: `photos` (repeated: JPEG or PNG files) and optionally `marker_size_m`,
/// keeping each photo as `photo_NN.jpg|png` in `into`.
///
/// # Errors
/// 400 for a malformed or cut-off body, an unknown field or a bad number; 413 for a photo or request over
/// its limit or too many photos; 422 for a photo that does not decode, or too few.
pub async fn receive(mut multipart: Multipart, limits: &Limits, into: &Incoming) -> Result<Received> {
    let mut options = SubmitOptions::default();
    let mut photos = 0;
    let (mut device_lat, mut device_lon) = (None, None);
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or("").to_string();
        match name.as_str() {
            "photos" | "photo" => {
                if photos == limits.max_photos {
                    return Err(Error::request(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        format!("more than {} photos in one submission", limits.max_photos),
                    ));
                }
                let label = format!("photo {} ({:?})", photos + 1, field.file_name().unwrap_or(""));
                let bytes = read_limited(field, limits.max_photo_bytes, &label).await?;
                let format = check_photo(bytes.clone(), limits.max_photo_pixels, label).await?;
                let ext = if format == ImageFormat::Png { "png" } else { "jpg" };
                let path = into.dir.join(format!("photo_{:02}.{ext}", photos + 1));
                tokio::fs::write(&path, &bytes).await.map_err(|e| Error::io(&path, e))?;
                photos += 1;
            }
            "marker_size_m" => {
                let text = read_limited(field, 64, "marker_size_m").await?;
                let text = String::from_utf8_lossy(&text);
                let m: f64 = text
                    .trim()
                    .parse()
                    .map_err(|_| Error::bad_request(format!("marker_size_m {text:?} is not a number")))?;
                if !(m > MARKER_RANGE_M.0 && m < MARKER_RANGE_M.1) {
                    return Err(Error::bad_request(format!(
                        "marker_size_m {m} is not between {} and {} m",
                        MARKER_RANGE_M.0, MARKER_RANGE_M.1
                    )));
                }
                options.marker_size_m = Some(m);
            }
            "object" => {
                let text = read_limited(field, 64, "object").await?;
                let text = String::from_utf8_lossy(&text);
                let kind = text.trim();
                options.object = match kind {
                    "" | "none" => None,
                    other => Some(serde_json::from_value(serde_json::Value::String(other.into())).map_err(
                        |_| Error::bad_request(format!("object {other:?} is not one of a4, letter, card")),
                    )?),
                };
            }
            "device_lat_deg" | "device_lon_deg" => {
                let text = read_limited(field, 64, &name).await?;
                let text = String::from_utf8_lossy(&text);
                let v: f64 = text
                    .trim()
                    .parse()
                    .map_err(|_| Error::bad_request(format!("{name} {text:?} is not a number")))?;
                let (slot, limit) =
                    if name == "device_lat_deg" { (&mut device_lat, 90.0) } else { (&mut device_lon, 180.0) };
                if !v.is_finite() || v.abs() > limit {
                    return Err(Error::bad_request(format!(
                        "{name} {v} is not between -{limit} and {limit}"
                    )));
                }
                *slot = Some(v);
            }
            other => {
                return Err(Error::bad_request(format!(
                    "unknown field {other:?} (a submission has `photos` files and optionally `marker_size_m`, \
                     `object`, `device_lat_deg`, `device_lon_deg`)"
                )));
            }
        }
    }
    let device_position = match (device_lat, device_lon) {
        (Some(lat), Some(lon)) => Some((lat, lon)),
        (None, None) => None,
        _ => return Err(Error::bad_request("device_lat_deg and device_lon_deg come together")),
    };
    if photos < limits.min_photos {
        return Err(Error::request(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "{photos} photos: a heap needs at least {} (the capture guide asks for 8)",
                limits.min_photos
            ),
        ));
    }
    // Everything is on disk before the folder is renamed into place.
    let dir = std::fs::File::open(&into.dir).map_err(|e| Error::io(&into.dir, e))?;
    dir.sync_all().map_err(|e| Error::io(&into.dir, e))?;
    Ok(Received { options, photos, device_position })
}

/// A field's bytes, refused past `limit`.
async fn read_limited(mut field: Field<'_>, limit: usize, label: &str) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    while let Some(chunk) = field.chunk().await.map_err(multipart_error)? {
        if out.len() + chunk.len() > limit {
            return Err(Error::request(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("{label} is over the {} byte limit", limit),
            ));
        }
        out.extend_from_slice(&chunk);
    }
    Ok(out)
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> Error {
    let status = e.status();
    let status = if status == StatusCode::PAYLOAD_TOO_LARGE { status } else { StatusCode::BAD_REQUEST };
    Error::request(status, format!("the upload is malformed or was cut off: {}", e.body_text()))
}

/// Decodes a photo (off the async threads) under a pixel limit; its format.
async fn check_photo(bytes: Vec<u8>, max_pixels: u64, label: String) -> Result<ImageFormat> {
    let unprocessable = |m: String| Error::request(StatusCode::UNPROCESSABLE_ENTITY, m);
    tokio::task::spawn_blocking(move || {
        let format = image::guess_format(&bytes)
            .ok()
            .filter(|f| matches!(f, ImageFormat::Jpeg | ImageFormat::Png))
            .ok_or_else(|| unprocessable(format!("{label} is not a JPEG or PNG photo")))?;
        if format == ImageFormat::Jpeg && !jpeg_has_end(&bytes) {
            return Err(unprocessable(format!("{label} is cut short (its JPEG data has no end marker)")));
        }
        let mut reader = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format);
        let (w, h) =
            reader.into_dimensions().map_err(|e| unprocessable(format!("{label} cannot be read: {e}")))?;
        if u64::from(w) * u64::from(h) > max_pixels {
            return Err(unprocessable(format!("{label} is {w}×{h}, over the {max_pixels}-pixel limit")));
        }
        reader = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format);
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(max_pixels.saturating_mul(4));
        reader.limits(limits);
        reader.decode().map_err(|e| unprocessable(format!("{label} does not decode: {e}")))?;
        Ok(format)
    })
    .await
    .map_err(|e| Error::request(StatusCode::INTERNAL_SERVER_ERROR, format!("photo check stopped: {e}")))?
}

/// Whether a JPEG's entropy-coded data, after its first scan header, reaches the end-of-image marker (`FF D9`;
/// inside that data a `FF` byte is always followed by `00` or a restart marker, so the first `FF D9` there is
/// the end). The decoder accepts a file cut short and fills the rest with grey; a cut photo is refused here.
fn jpeg_has_end(bytes: &[u8]) -> bool {
    let Ok(jpeg) = img_parts::jpeg::Jpeg::from_bytes(img_parts::Bytes::copy_from_slice(bytes)) else {
        return false;
    };
    let Some(scan) = jpeg.segments().iter().find(|s| s.has_entropy()) else { return false };
    let entropy = scan.len_with_entropy() - scan.len();
    bytes[bytes.len().saturating_sub(entropy)..].windows(2).any(|w| w == [0xFF, 0xD9])
}

/// A stored photo with its metadata removed: EXIF and XMP (APP1), comments and other application segments of
/// a JPEG; EXIF and text chunks of a PNG. The pixels are unchanged.
///
/// # Errors
/// When the stored file is not the JPEG or PNG it was when checked.
pub fn without_metadata(bytes: Vec<u8>, png: bool) -> std::result::Result<Vec<u8>, String> {
    use img_parts::{Bytes, ImageEXIF};
    let bytes = Bytes::from(bytes);
    if png {
        let mut p = img_parts::png::Png::from_bytes(bytes).map_err(|e| e.to_string())?;
        p.set_exif(None);
        p.chunks_mut().retain(|c| !matches!(&c.kind(), b"tEXt" | b"iTXt" | b"zTXt" | b"tIME"));
        Ok(p.encoder().bytes().to_vec())
    } else {
        let mut j = img_parts::jpeg::Jpeg::from_bytes(bytes).map_err(|e| e.to_string())?;
        // Keep APP0 (JFIF) and APP2 (ICC colour profile); drop every other application segment and comments.
        j.segments_mut().retain(|s| {
            let m = s.marker();
            !((img_parts::jpeg::markers::APP1..=img_parts::jpeg::markers::APP15).contains(&m)
                && m != img_parts::jpeg::markers::APP2
                || m == img_parts::jpeg::markers::COM)
        });
        Ok(j.encoder().bytes().to_vec())
    }
}
