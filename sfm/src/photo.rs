//! Photos and what their EXIF says: size, orientation, focal length, GPS, capture time.
//!
//! Focal length in pixels, the paper's `F(px) = W(px) · F(mm) / sensor width(mm)`, in this order of trust:
//! 1. `FocalLength` with the sensor width of a known phone ([`SENSOR_WIDTHS_MM`]);
//! 2. `FocalLengthIn35mmFilm`, the diagonal-equivalent focal length: `F(px) = F35 · diag(px) / 43.27 mm`;
//! 3. the prior `1.2 · max(W, H)` (COLMAP's default), which bundle adjustment then refines.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use exif::{In, Tag, Value};
use heapscan_pointcloud::geo::GeoPoint;
use image::DynamicImage;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// Sensor widths (mm) of the main camera of some phones, by EXIF make and model (the sensor's format, e.g.
/// 1/2.55" ≈ 5.6 mm wide).
pub const SENSOR_WIDTHS_MM: &[(&str, &str, f64)] = &[
    ("Apple", "iPhone 11", 5.6),
    ("Apple", "iPhone 12", 5.6),
    ("Apple", "iPhone XR", 5.6),
    ("Google", "Pixel 3", 5.6),
    ("Google", "Pixel 4", 5.6),
    ("samsung", "SM-G960F", 5.6),
];

/// Diagonal of a 35 mm film frame (mm).
const FILM_DIAGONAL_MM: f64 = 43.27;
/// Focal length prior as a multiple of the larger image side, when EXIF says nothing.
pub const FOCAL_PRIOR_FACTOR: f64 = 1.2;

/// Where a photo's focal length came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FocalSource {
    /// `FocalLength` and the phone's sensor width from [`SENSOR_WIDTHS_MM`].
    SensorTable,
    /// `FocalLengthIn35mmFilm`.
    Equivalent35mm,
    /// [`FOCAL_PRIOR_FACTOR`] times the larger side.
    Prior,
    /// Given by the user as a calibration.
    Calibration,
}

/// What a photo's EXIF says.
#[derive(Debug, Clone, Default)]
pub struct PhotoMetadata {
    /// Camera maker.
    pub make: Option<String>,
    /// Camera model.
    pub model: Option<String>,
    /// Lens focal length (mm).
    pub focal_length_mm: Option<f64>,
    /// 35 mm-equivalent focal length (mm).
    pub focal_length_35mm: Option<f64>,
    /// EXIF orientation (1 = upright, 3 = 180°, 6 = 90° clockwise, 8 = 90° counter-clockwise; 2, 4, 5, 7 mirrored).
    pub orientation: u16,
    /// GPS position.
    pub gps: Option<GeoPoint>,
    /// `GPSHPositioningError`: the phone's own estimate of its horizontal position error (m).
    pub gps_h_error_m: Option<f64>,
    /// Capture time as written (`YYYY:MM:DD HH:MM:SS`).
    pub date_time_original: Option<String>,
    /// EXIF values outside what a camera can record, left out (a focal length of 65535 mm, a latitude of 1000°),
    /// each in words.
    pub ignored: Vec<String>,
}

/// Lens focal lengths (mm) a camera can record; outside, EXIF's `FocalLength` is ignored.
pub const FOCAL_MM_RANGE: std::ops::RangeInclusive<f64> = 0.5..=2000.0;
/// 35 mm-equivalent focal lengths (mm) a camera can record (a 8 mm fisheye to a 2000 mm telephoto).
pub const FOCAL_35MM_RANGE: std::ops::RangeInclusive<f64> = 8.0..=2000.0;
/// Horizontal position errors (m) a GPS receiver reports for a fix it keeps.
pub const GPS_H_ERROR_RANGE_M: std::ops::RangeInclusive<f64> = 0.01..=1000.0;
/// Altitudes (m) GPS can report, the Dead Sea shore to above the highest mountains.
pub const ALTITUDE_RANGE_M: std::ops::RangeInclusive<f64> = -500.0..=10_000.0;

/// `value` when it lies in `range`; else `None`, noting in `ignored` what was left out.
fn plausible(
    value: Option<f64>,
    range: &std::ops::RangeInclusive<f64>,
    what: &str,
    ignored: &mut Vec<String>,
) -> Option<f64> {
    let v = value?;
    if range.contains(&v) {
        return Some(v);
    }
    ignored.push(format!("EXIF {what} {v} is outside {}..={}, ignored", range.start(), range.end()));
    None
}

/// A decoded photo, upright.
#[derive(Debug, Clone)]
pub struct Photo {
    /// File it came from.
    pub path: PathBuf,
    /// File name, the image's name in the model.
    pub name: String,
    /// Width after applying the orientation (px).
    pub width: u32,
    /// Height after applying the orientation (px).
    pub height: u32,
    /// Grey levels, row-major.
    pub gray: Vec<u8>,
    /// Packed RGB, row-major.
    pub rgb: Vec<u8>,
    /// Its EXIF.
    pub metadata: PhotoMetadata,
}

fn ascii(ex: &exif::Exif, tag: Tag) -> Option<String> {
    match &ex.get_field(tag, In::PRIMARY)?.value {
        Value::Ascii(v) => {
            let s = String::from_utf8_lossy(v.first()?).trim_matches(char::from(0)).trim().to_string();
            (!s.is_empty()).then_some(s)
        }
        _ => None,
    }
}

fn number(ex: &exif::Exif, tag: Tag) -> Option<f64> {
    let field = ex.get_field(tag, In::PRIMARY)?;
    match &field.value {
        Value::Rational(v) => v.first().map(|r| r.to_f64()),
        Value::SRational(v) => v.first().map(|r| r.to_f64()),
        _ => field.value.get_uint(0).map(f64::from),
    }
    .filter(|x| x.is_finite())
}

fn degrees(ex: &exif::Exif, tag: Tag, negative_ref: &str, ref_tag: Tag) -> Option<f64> {
    let Value::Rational(v) = &ex.get_field(tag, In::PRIMARY)?.value else { return None };
    if v.len() < 3 || v.iter().any(|r| r.denom == 0) {
        return None;
    }
    let deg = v[0].to_f64() + v[1].to_f64() / 60.0 + v[2].to_f64() / 3600.0;
    let sign =
        if ascii(ex, ref_tag).is_some_and(|r| r.eq_ignore_ascii_case(negative_ref)) { -1.0 } else { 1.0 };
    Some(sign * deg)
}

impl PhotoMetadata {
    /// Reads the EXIF of a JPEG, PNG or TIFF held in `bytes`; a file without EXIF gives the empty metadata.
    ///
    /// # Errors
    /// [`Error::Exif`] when an EXIF block is present but cannot be parsed.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let ex = match exif::Reader::new().read_from_container(&mut Cursor::new(bytes)) {
            Ok(ex) => ex,
            Err(exif::Error::NotFound(_)) | Err(exif::Error::BlankValue(_)) => {
                return Ok(Self { orientation: 1, ..Default::default() });
            }
            Err(e) => return Err(Error::Exif { path: path.to_path_buf(), reason: e.to_string() }),
        };
        let mut ignored = Vec::new();
        let lat = degrees(&ex, Tag::GPSLatitude, "S", Tag::GPSLatitudeRef);
        let lon = degrees(&ex, Tag::GPSLongitude, "W", Tag::GPSLongitudeRef);
        let lat = plausible(lat, &(-90.0..=90.0), "GPS latitude (degrees)", &mut ignored);
        let lon = plausible(lon, &(-180.0..=180.0), "GPS longitude (degrees)", &mut ignored);
        let alt = number(&ex, Tag::GPSAltitude).map(|a| {
            let below =
                ex.get_field(Tag::GPSAltitudeRef, In::PRIMARY).and_then(|f| f.value.get_uint(0)) == Some(1);
            if below { -a } else { a }
        });
        let alt = plausible(alt, &ALTITUDE_RANGE_M, "GPS altitude (m)", &mut ignored);
        let gps = match (lat, lon) {
            (Some(lat_deg), Some(lon_deg)) => Some(GeoPoint { lat_deg, lon_deg, alt_m: alt.unwrap_or(0.0) }),
            _ => None,
        };
        let focal_length_mm = number(&ex, Tag::FocalLength).filter(|f| *f > 0.0);
        let focal_length_35mm = number(&ex, Tag::FocalLengthIn35mmFilm).filter(|f| *f > 0.0);
        let orientation = number(&ex, Tag::Orientation).map_or(1, |o| o as u16);
        Ok(Self {
            make: ascii(&ex, Tag::Make),
            model: ascii(&ex, Tag::Model),
            focal_length_mm: plausible(focal_length_mm, &FOCAL_MM_RANGE, "focal length (mm)", &mut ignored),
            focal_length_35mm: plausible(
                focal_length_35mm,
                &FOCAL_35MM_RANGE,
                "35 mm-equivalent focal length (mm)",
                &mut ignored,
            ),
            orientation: if (1..=8).contains(&orientation) { orientation } else { 1 },
            gps,
            gps_h_error_m: plausible(
                number(&ex, Tag::GPSHPositioningError),
                &GPS_H_ERROR_RANGE_M,
                "GPS horizontal positioning error (m)",
                &mut ignored,
            ),
            date_time_original: ascii(&ex, Tag::DateTimeOriginal),
            ignored,
        })
    }

    /// The sensor width of this phone, if it is in [`SENSOR_WIDTHS_MM`].
    pub fn sensor_width_mm(&self) -> Option<f64> {
        let (make, model) = (self.make.as_deref()?, self.model.as_deref()?);
        SENSOR_WIDTHS_MM
            .iter()
            .find(|(m, n, _)| m.eq_ignore_ascii_case(make) && n.eq_ignore_ascii_case(model))
            .map(|(_, _, w)| *w)
    }

    /// Focal length (px) of an upright image of `width` × `height`, and where it came from.
    pub fn focal_px(&self, width: u32, height: u32) -> (f64, FocalSource) {
        let (w, h) = (width as f64, height as f64);
        // The sensor's long side is the image's long side whatever the orientation.
        let long = w.max(h);
        if let (Some(f_mm), Some(sensor)) = (self.focal_length_mm, self.sensor_width_mm()) {
            return (long * f_mm / sensor, FocalSource::SensorTable);
        }
        if let Some(f35) = self.focal_length_35mm {
            return (f35 * (w * w + h * h).sqrt() / FILM_DIAGONAL_MM, FocalSource::Equivalent35mm);
        }
        (FOCAL_PRIOR_FACTOR * long, FocalSource::Prior)
    }
}

fn orient(img: DynamicImage, orientation: u16) -> DynamicImage {
    match orientation {
        2 => img.fliph(),
        3 => img.rotate180(),
        4 => img.flipv(),
        5 => img.rotate90().fliph(),
        6 => img.rotate90(),
        7 => img.rotate270().fliph(),
        8 => img.rotate270(),
        _ => img,
    }
}

/// Reads the photos of a folder (JPEG, PNG, TIFF by extension) in name order, which is capture order for
/// phone file names; unreadable photos are skipped with a warning.
///
/// # Errors
/// [`Error::Io`] when the folder cannot be listed.
pub fn read_photo_dir(dir: &Path) -> Result<(Vec<Photo>, Vec<String>)> {
    let entries = std::fs::read_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png" | "tif" | "tiff")
            })
        })
        .collect();
    paths.sort();
    read_photos(&paths)
}

/// Reads photos in the given order, skipping unreadable ones and exact duplicates with a warning.
///
/// # Errors
/// Never for a single bad photo; the `Result` is for symmetry with [`read_photo_dir`].
pub fn read_photos(paths: &[PathBuf]) -> Result<(Vec<Photo>, Vec<String>)> {
    let decoded: Vec<Result<Photo>> = paths.par_iter().map(|p| Photo::read(p)).collect();
    let mut photos: Vec<Photo> = Vec::new();
    let mut warnings = Vec::new();
    for r in decoded {
        match r {
            Ok(p) => {
                warnings.extend(p.metadata.ignored.iter().map(|w| format!("{}: {w}", p.path.display())));
                if let Some(q) =
                    photos.iter().find(|q| q.width == p.width && q.height == p.height && q.gray == p.gray)
                {
                    warnings.push(format!("{}: same pixels as {}, skipped", p.path.display(), q.name));
                } else {
                    photos.push(p);
                }
            }
            Err(e) => warnings.push(format!("{e}; skipped")),
        }
    }
    Ok((photos, warnings))
}

/// Feature masks of `photos` from `dir`: `<stem>.png` per photo (non-zero = detect features there, as
/// `heapscan heap-region find` writes them); a photo without one uses its whole frame.
///
/// # Errors
/// [`Error::Io`] when `dir` is not a folder; [`Error::Image`] for a mask that cannot be read or whose size is not
/// its photo's.
pub fn read_feature_masks(dir: &Path, photos: &[Photo]) -> Result<Vec<Option<Vec<bool>>>> {
    if !dir.is_dir() {
        let source = std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder of masks");
        return Err(Error::Io { path: dir.to_path_buf(), source });
    }
    photos
        .iter()
        .map(|p| {
            let stem =
                Path::new(&p.name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let path = dir.join(format!("{stem}.png"));
            if !path.exists() {
                return Ok(None);
            }
            let bad = |reason: String| Error::Image { path: path.clone(), reason };
            let img = image::open(&path).map_err(|e| bad(e.to_string()))?.to_luma8();
            if (img.width(), img.height()) != (p.width, p.height) {
                return Err(bad(format!(
                    "a mask of {}x{} for a photo of {}x{}",
                    img.width(),
                    img.height(),
                    p.width,
                    p.height
                )));
            }
            Ok(Some(img.into_raw().into_iter().map(|v| v != 0).collect()))
        })
        .collect()
}

impl Photo {
    /// Reads and decodes a photo, turned upright as its EXIF orientation says.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be read, [`Error::Image`] when it does not decode, [`Error::Exif`]
    /// when its EXIF is malformed.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        Self::from_bytes(path, &bytes)
    }

    /// Decodes a photo held in memory; `path` names it in errors and in the model.
    ///
    /// # Errors
    /// As [`Photo::read`].
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let metadata = PhotoMetadata::from_bytes(path, bytes)?;
        let img = image::load_from_memory(bytes)
            .map_err(|e| Error::Image { path: path.to_path_buf(), reason: e.to_string() })?;
        let img = orient(img, metadata.orientation);
        let (width, height) = (img.width(), img.height());
        if width < 16 || height < 16 {
            return Err(Error::Image {
                path: path.to_path_buf(),
                reason: format!("{width}x{height} is too small"),
            });
        }
        let name = path.file_name().map_or_else(|| "image".into(), |n| n.to_string_lossy().into_owned());
        Ok(Self {
            path: path.to_path_buf(),
            name,
            width,
            height,
            gray: img.to_luma8().into_raw(),
            rgb: img.to_rgb8().into_raw(),
            metadata,
        })
    }

    /// The colour at a pixel (nearest), black outside the image.
    pub fn colour_at(&self, x: f64, y: f64) -> [u8; 3] {
        let (u, v) = (x.round(), y.round());
        if u < 0.0 || v < 0.0 || u >= self.width as f64 || v >= self.height as f64 {
            return [0, 0, 0];
        }
        let i = 3 * (v as usize * self.width as usize + u as usize);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_masks_are_read_per_photo_and_checked() {
        let tmp = tempfile::tempdir().unwrap();
        let photo = tmp.path().join("IMG_1.png");
        image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([(x * 7) as u8, (y * 9) as u8, 7]))
            .save(&photo)
            .unwrap();
        let other = tmp.path().join("IMG_2.png");
        std::fs::copy(&photo, &other).unwrap();
        let photos = [Photo::read(&photo).unwrap(), Photo::read(&other).unwrap()];
        let masks = tmp.path().join("masks");
        std::fs::create_dir_all(&masks).unwrap();
        // The left half of the first photo; none for the second.
        image::GrayImage::from_fn(32, 24, |x, _| image::Luma([if x < 16 { 255 } else { 0 }]))
            .save(masks.join("IMG_1.png"))
            .unwrap();
        let m = read_feature_masks(&masks, &photos).unwrap();
        let first = m[0].as_ref().unwrap();
        assert_eq!(first.iter().filter(|&&b| b).count(), 16 * 24);
        assert!(first[0] && !first[31]);
        assert!(m[1].is_none());
        // A mask of another size, and a folder that is not there, are named.
        image::GrayImage::new(4, 4).save(masks.join("IMG_2.png")).unwrap();
        let e = read_feature_masks(&masks, &photos).unwrap_err().to_string();
        assert!(e.contains("IMG_2.png") && e.contains("4x4"), "{e}");
        let e = read_feature_masks(&tmp.path().join("nowhere"), &photos).unwrap_err().to_string();
        assert!(e.contains("nowhere"), "{e}");
    }

    #[test]
    fn implausible_exif_values_are_left_out_and_named() {
        use heapscan_fixtures::exif::{PhotoExif, jpeg_with_exif};
        let rgb = vec![128u8; 32 * 24 * 3];
        let exif = |focal_35: u16, lat_deg: f64| PhotoExif {
            make: "Apple".into(),
            model: "iPhone 12".into(),
            focal_length_mm: 4.2,
            focal_length_35mm: focal_35,
            width: 32,
            height: 24,
            date_time_original: "2026:05:01 10:00:00".into(),
            gps: Some(GeoPoint { lat_deg, lon_deg: 2.35, alt_m: 35.0 }),
            gps_h_error_m: Some(if focal_35 == 26 { 4.5 } else { 1e6 }),
        };
        let p = Path::new("IMG_1.jpg");
        let good = PhotoMetadata::from_bytes(p, &jpeg_with_exif(&rgb, 32, 24, 90, &exif(26, 48.85)).unwrap())
            .unwrap();
        assert!(
            good.ignored.is_empty()
                && good.gps.is_some()
                && good.focal_length_35mm == Some(26.0)
                && good.gps_h_error_m == Some(4.5),
            "{good:?}"
        );
        let bad =
            PhotoMetadata::from_bytes(p, &jpeg_with_exif(&rgb, 32, 24, 90, &exif(65535, 1000.0)).unwrap())
                .unwrap();
        assert!(
            bad.gps.is_none() && bad.focal_length_35mm.is_none() && bad.gps_h_error_m.is_none(),
            "{bad:?}"
        );
        assert_eq!(bad.ignored.len(), 3, "{:?}", bad.ignored);
        assert!(
            bad.ignored.iter().any(|w| w.contains("latitude") && w.contains("1000")),
            "{:?}",
            bad.ignored
        );
        assert!(bad.ignored.iter().any(|w| w.contains("65535")), "{:?}", bad.ignored);
    }

    #[test]
    fn focal_sources_in_order_of_trust() {
        let mut m = PhotoMetadata {
            make: Some("Apple".into()),
            model: Some("iPhone 12".into()),
            focal_length_mm: Some(4.2),
            focal_length_35mm: Some(26.0),
            orientation: 1,
            ..Default::default()
        };
        let (f, s) = m.focal_px(1600, 1200);
        assert_eq!(s, FocalSource::SensorTable);
        assert!((f - 1200.0).abs() < 1e-9);
        m.model = Some("Unknown phone".into());
        let (f, s) = m.focal_px(1600, 1200);
        assert_eq!(s, FocalSource::Equivalent35mm);
        assert!((f - 26.0 * 2000.0 / 43.27).abs() < 1e-9);
        m.focal_length_35mm = None;
        assert_eq!(m.focal_px(1600, 1200), (1920.0, FocalSource::Prior));
    }

    #[test]
    fn truncated_and_foreign_files_are_clear_errors() {
        let p = Path::new("broken.jpg");
        let err = Photo::from_bytes(p, &[0xFF, 0xD8, 0xFF, 0xE0, 0, 16]).unwrap_err().to_string();
        assert!(err.contains("broken.jpg"), "{err}");
        let err = Photo::from_bytes(p, b"ply\nformat ascii 1.0\n").unwrap_err().to_string();
        assert!(err.contains("broken.jpg"), "{err}");
    }
}
