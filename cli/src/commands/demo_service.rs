//! The demo's last step: `heapscan serve` on a free loopback port, the demo heap's photos submitted as a
//! citizen's phone would (multipart over HTTP), followed to its volume, and the city's GeoJSON read back.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use heapscan_pipelines::volume::{Interval, read_marker_size, read_true_volume};
use heapscan_serve::{ServeOptions, Server};
use serde::{Deserialize, Serialize};

/// Longest wait for the heap to be measured.
const TIMEOUT: Duration = Duration::from_secs(1800);

/// What the service step did.
#[derive(Debug, Serialize)]
pub struct ServiceSummary {
    /// Where the service listened.
    pub url: String,
    /// The heap's id.
    pub id: String,
    /// Seconds from the first byte of the upload to its 202.
    pub accept_seconds: f64,
    /// Seconds from the 202 to the heap's `done`.
    pub measure_seconds: f64,
    /// The volume the service reported (m³).
    pub volume_m3: f64,
    /// Its 95 % interval.
    pub interval_m3: Interval,
    /// The fixture's true volume.
    pub true_m3: f64,
    /// Features in the GeoJSON export.
    pub geojson_features: usize,
}

#[derive(Deserialize)]
struct Accepted {
    id: String,
}

#[derive(Deserialize)]
struct Status {
    state: String,
    error: Option<String>,
    volume_m3: Option<f64>,
    interval_m3: Option<Interval>,
}

#[derive(Deserialize)]
struct Geo {
    features: Vec<serde::de::IgnoredAny>,
}

/// Serves `root/service` and measures the heap of `root/heap` through it.
pub fn run(root: &Path, quick: bool) -> Result<ServiceSummary> {
    let heap = root.join("heap");
    let scene = heap.join("truth/scene.json");
    let true_m3 = read_true_volume(&scene)?;
    let marker = read_marker_size(&scene)?;
    let mut options = ServeOptions::new(root.join("service"));
    options.listen = "127.0.0.1:0".parse().context("loopback address")?;
    if quick {
        options.worker.volume.dense.max_image_size = 320;
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let server = Server::start(options).await?;
        let result = round_trip(&server, &heap, marker, true_m3).await;
        server.stop().await;
        result
    })
}

async fn round_trip(
    server: &Server,
    heap: &Path,
    marker: Option<f64>,
    true_m3: f64,
) -> Result<ServiceSummary> {
    let base = format!("http://{}", server.addr());
    let client = reqwest::Client::new();
    let mut form = reqwest::multipart::Form::new();
    let mut photos: Vec<_> =
        std::fs::read_dir(heap.join("images"))?.filter_map(|e| Some(e.ok()?.path())).collect();
    photos.sort();
    for p in &photos {
        let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        form = form.part("photos", reqwest::multipart::Part::bytes(std::fs::read(p)?).file_name(name));
    }
    if let Some(m) = marker {
        form = form.text("marker_size_m", m.to_string());
    }
    let start = Instant::now();
    let r = client.post(format!("{base}/api/heaps")).multipart(form).send().await?;
    if r.status() != reqwest::StatusCode::ACCEPTED {
        bail!("the service refused the demo heap: {} {}", r.status(), r.text().await.unwrap_or_default());
    }
    let accepted: Accepted = r.json().await?;
    let accept_seconds = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let status = loop {
        let s: Status = client.get(format!("{base}/api/heaps/{}", accepted.id)).send().await?.json().await?;
        match s.state.as_str() {
            "done" => break s,
            "failed" => bail!("the service could not measure the demo heap: {}", s.error.unwrap_or_default()),
            _ if start.elapsed() > TIMEOUT => bail!("the demo heap was not measured in {TIMEOUT:?}"),
            _ => tokio::time::sleep(Duration::from_millis(250)).await,
        }
    };
    let geo: Geo = client.get(format!("{base}/api/heaps.geojson")).send().await?.json().await?;
    Ok(ServiceSummary {
        url: base,
        id: accepted.id,
        accept_seconds,
        measure_seconds: start.elapsed().as_secs_f64(),
        volume_m3: status.volume_m3.context("a done heap without a volume")?,
        interval_m3: status.interval_m3.context("a done heap without an interval")?,
        true_m3,
        geojson_features: geo.features.len(),
    })
}

/// Prints the step.
pub fn print(s: &ServiceSummary) {
    outln!("service at {} (loopback, a free port; stopped after this step)", s.url);
    outln!("heap {} accepted in {:.2} s, measured in {:.1} s", s.id, s.accept_seconds, s.measure_seconds);
    outln!(
        "volume {:.3} m³ (95 %: {:.3}–{:.3}), true volume {:.3} m³: error {:+.2} %",
        s.volume_m3,
        s.interval_m3.low,
        s.interval_m3.high,
        s.true_m3,
        100.0 * (s.volume_m3 / s.true_m3 - 1.0)
    );
    outln!("GeoJSON export: {} heap(s) with their volumes", s.geojson_features);
}
