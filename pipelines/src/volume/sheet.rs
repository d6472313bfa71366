//! The one-page picture of a heap's measurement: the photos with the heap's outline, a top view of the dense
//! cloud with the footprint and the cameras, a render of the surface, and the volume with its interval.

use heapscan_meshvol::heap_crop::plane_frame;
use heapscan_meshvol::{RenderOptions, render};
use heapscan_pointcloud::ColorImage;
use heapscan_pointcloud::draw::Canvas;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

use super::HeapMeasurement;
use crate::Result;

const WIDTH: u32 = 1600;
const HEIGHT: u32 = 1000;
const RED: [u8; 3] = [220, 30, 30];
const BLUE: [u8; 3] = [30, 90, 220];
const INK: [u8; 3] = [20, 20, 20];
const PAPER: [u8; 3] = [250, 250, 248];

fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// Draws the sheet (with the true volume when the report has one).
///
/// # Errors
/// Only on an internal size mismatch.
pub fn sheet(o: &HeapMeasurement) -> Result<ColorImage> {
    let r = &o.report;
    let mut c = Canvas::new(WIDTH, HEIGHT, PAPER);
    let title = format!(
        "{}: {:.3} m3 (95 %: {:.3} - {:.3}), {} of {} photos, scale from {}",
        r.id,
        r.volume_m3,
        r.uncertainty.interval_m3.low,
        r.uncertainty.interval_m3.high,
        r.photos.registered,
        r.photos.given,
        r.scale_source
    );
    c.text_scaled(16, 12, &title, INK, None, 2);

    // Photos with the footprint's outline projected.
    let rec = &o.sfm.reconstruction;
    let outline: Vec<Point3<f64>> = r.heap.outline.iter().map(|p| Point3::from(Vector3::from(*p))).collect();
    let n = o.photos.len().clamp(1, 8);
    let tile_w = (WIDTH as i64 - 16) / n as i64;
    for (k, photo) in o.photos.iter().take(8).enumerate() {
        let (x, y) = (8 + k as i64 * tile_w, 44);
        let pixels: Vec<[u8; 3]> = photo.rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        let img = ColorImage::from_pixels(photo.width, photo.height, pixels)?;
        let (s, ox, oy) = c.paste_fit(&img, x + 2, y, tile_w - 4, 150);
        if let Some(Some(b)) = r.regions.get(k) {
            let f = |v: u32| (v as f64 * s) as i64;
            c.rect(ox + f(b.x), oy + f(b.y), ox + f(b.x + b.width), oy + f(b.y + b.height), BLUE, 2);
        }
        if let Some(im) = rec.images.iter().find(|im| im.name == photo.name)
            && let Some(pose) = im.cam_from_world
        {
            let cam = &rec.cameras[im.camera];
            let px: Vec<Option<(f64, f64)>> = outline
                .iter()
                .map(|p| cam.project(&(pose * p)).map(|q| (ox as f64 + q.x * s, oy as f64 + q.y * s)))
                .collect();
            for i in 0..px.len() {
                if let (Some(a), Some(b)) = (px[i], px[(i + 1) % px.len()]) {
                    c.line(a.0, a.1, b.0, b.1, RED, 2);
                }
            }
        } else {
            c.text(x + 6, y + 6, "not registered", [255, 255, 255], RED);
        }
        c.text(x + 4, y + 154, &photo.name, INK, PAPER);
    }

    // Top view of the dense cloud in the ground plane's frame, centred on the heap.
    let (e1, e2) = plane_frame(&r.heap.plane);
    let centre = Vector3::from(r.heap.centre);
    let (vx, vy, vw, vh) = (16i64, 220i64, 560i64, 560i64);
    c.rect(vx - 1, vy - 1, vx + vw, vy + vh, INK, 1);
    let span = 4.0 * r.heap.equivalent_radius.max(1e-6);
    let to_px = |p: &Vector3<f64>| {
        let d = p - centre;
        (vx as f64 + (0.5 + d.dot(&e1) / span) * vw as f64, vy as f64 + (0.5 - d.dot(&e2) / span) * vh as f64)
    };
    let colours = o.dense.cloud.colors.as_deref();
    for (i, p) in o.dense.cloud.positions.iter().enumerate() {
        let (u, v) = to_px(&p.cast::<f64>().coords);
        if u >= vx as f64 && v >= vy as f64 && u < (vx + vw) as f64 && v < (vy + vh) as f64 {
            c.blend(u as i64, v as i64, colours.map_or([120, 120, 120], |cs| cs[i]), 1.0);
        }
    }
    for i in 0..outline.len() {
        let (a, b) = (to_px(&outline[i].coords), to_px(&outline[(i + 1) % outline.len()].coords));
        c.line(a.0, a.1, b.0, b.1, RED, 2);
    }
    for im in rec.images.iter().filter(|im| im.is_registered()) {
        if let Some(centre) = im.centre() {
            let (u, v) = to_px(&centre.coords);
            let (u, v) = (u.clamp(vx as f64, (vx + vw) as f64), v.clamp(vy as f64, (vy + vh) as f64));
            c.dot(u, v, 4, BLUE);
        }
    }
    c.text(vx + 4, vy + vh + 6, "top view: dense cloud, heap footprint (red), cameras (blue)", INK, PAPER);
    if r.regions.iter().any(Option::is_some) {
        c.text(8, 208, "blue boxes: heap region found in the photo (features only there)", INK, PAPER);
    }

    // The surface.
    let up = r.heap.plane.normal;
    let render = render(&o.mesh, &RenderOptions { width: 480, height: 400, up, ..RenderOptions::default() });
    let pixels: Vec<[u8; 3]> = render.rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    let img = ColorImage::from_pixels(render.width, render.height, pixels)?;
    c.paste_fit(&img, 600, 220, 480, 400);
    c.rect(599, 219, 1080, 620, INK, 1);
    c.text(604, 626, &format!("surface: {} ({} faces)", r.surface.method, r.surface.faces), INK, PAPER);

    // The figures.
    let mut lines = vec![
        format!("volume       {:.3} m3", r.volume_m3),
        format!(
            "95 % range   {:.3} - {:.3} m3",
            r.uncertainty.interval_m3.low, r.uncertainty.interval_m3.high
        ),
        format!(
            "rel. std     ground {:.1} %, scale {:.1} %, completion {:.1} %",
            100.0 * r.uncertainty.ground_rel_std,
            100.0 * r.uncertainty.scale_rel_std,
            100.0 * r.uncertainty.completion_rel_std
        ),
    ];
    for cue in &r.scale_cues.cues {
        let alone = r.volume_m3 * (cue.factor / r.scale_cues.factor).powi(3);
        lines.push(match (cue.used, cue.factor.is_finite()) {
            (true, _) => format!(
                "  {:<15}{:.3} m3 alone, +-{:.0} %, weight {:.0} %",
                cue.kind.name(),
                alone,
                300.0 * cue.rel_std,
                100.0 * cue.weight
            ),
            (false, true) => format!("  {:<15}{:.3} m3 alone, not used", cue.kind.name(), alone),
            (false, false) => format!("  {:<15}not found", cue.kind.name()),
        });
    }
    if let Some(t) = &r.truth {
        lines.push(format!("true volume  {:.3} m3 ({:+.1} %)", t.volume_m3, t.error_pct));
    }
    lines.extend([
        format!("footprint    {:.2} m2, height {:.2} m", r.heap.footprint_area, r.heap.max_height),
        match &r.wall {
            Some(w) => {
                format!("wall         behind the heap, {:.2} m high: the heap ends at it", w.height_span)
            }
            None => "wall         none found".into(),
        },
        format!("photos       {} of {} registered", r.photos.registered, r.photos.given),
        format!("scale        {} ({})", r.scale_source, r.units.name()),
        format!("points       {} dense, {} on the heap", r.points.dense, r.points.cropped),
        format!(
            "seconds      {:.1} (sfm {:.1}, dense {:.1}, surface {:.1})",
            r.seconds.total, r.seconds.sfm, r.seconds.dense, r.seconds.surface
        ),
    ]);
    if let Some(g) = &r.gps_centre {
        lines.push(format!("where        {:.6}, {:.6}", g.lat_deg, g.lon_deg));
    }
    let mut y = 220;
    for l in &lines {
        c.text_scaled(1100, y, l, INK, None, 1);
        y += 16;
    }
    y += 10;
    for a in &r.advice {
        // The bitmap font has no degree sign.
        for (k, l) in wrap(&a.replace('°', " deg"), 58).iter().enumerate() {
            c.text(1100, y, &format!("{}{l}", if k == 0 { "! " } else { "  " }), RED, PAPER);
            y += 12;
        }
        y += 4;
    }
    Ok(c.into_image()?)
}
