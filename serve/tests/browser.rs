//! The capture page and the dashboard in a real browser: Debian's Chromium driven through its chromedriver
//! (WebDriver), at a phone's size (360 × 800) and a desk's (1280 × 800), against a real server on loopback. The
//! screenshots in `docs/` are written by this test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use fantoccini::{Client, ClientBuilder, Locator};
use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_pipelines::progress::Silent;
use heapscan_pipelines::volume::{VolumeOptions, measure_heap};
use heapscan_serve::Server;
use serde_json::Value;

/// Where Debian's packages put the browser and its driver (`HEAPSCAN_CHROMIUM`, `HEAPSCAN_CHROMEDRIVER` override).
const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// The volume the page shows against the pipeline's on the same photos with the same options: the same
/// computation, seeded, so the same number.
const SAME_VOLUME_REL: f64 = 1e-9;

fn tool(env: &str, default: &str, package: &str) -> PathBuf {
    let path = std::env::var_os(env).map(PathBuf::from).unwrap_or_else(|| PathBuf::from(default));
    assert!(
        path.exists(),
        "{} not found: the browser tests need Debian's `{package}` package (bash ci/setup-system.sh installs it; \
         {env} names another path)",
        path.display()
    );
    path
}

/// A chromedriver on a free loopback port, stopped when dropped.
struct Driver {
    child: Child,
    port: u16,
}

impl Driver {
    fn start() -> Driver {
        let exe = tool("HEAPSCAN_CHROMEDRIVER", CHROMEDRIVER, "chromium-driver");
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let child = Command::new(exe)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        let start = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(start.elapsed() < Duration::from_secs(20), "chromedriver did not listen on {port}");
            std::thread::sleep(Duration::from_millis(50));
        }
        Driver { child, port }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A headless Chromium session of `width` × `height`, with no network but loopback.
async fn browser(driver: &Driver, profile: &Path, width: u32, height: u32) -> Client {
    let chromium = tool("HEAPSCAN_CHROMIUM", CHROMIUM, "chromium");
    let args: Vec<String> = [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("--window-size={width},{height}"), format!("--user-data-dir={}", profile.display())])
    .collect();
    let mut caps = serde_json::Map::new();
    caps.insert("browserName".into(), "chrome".into());
    caps.insert("goog:chromeOptions".into(), serde_json::json!({"binary": chromium, "args": args}));
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", driver.port))
        .await
        .expect("a Chromium session")
}

/// Waits for an element, up to `timeout`.
async fn wait_for(c: &Client, css: &str, timeout: Duration) -> fantoccini::elements::Element {
    let start = Instant::now();
    loop {
        if let Ok(e) = c.find(Locator::Css(css)).await {
            return e;
        }
        assert!(
            start.elapsed() < timeout,
            "no {css} after {timeout:?}: {}",
            c.source().await.unwrap_or_default()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The ids (or tags) of the page's controls that have no accessible name: no label, no aria-label, no text.
async fn unlabelled(c: &Client) -> Vec<String> {
    let script = "return [...document.querySelectorAll('input, select, button, textarea')].filter(e => \
        !(e.labels && e.labels.length) && !e.getAttribute('aria-label') && !e.textContent.trim()) \
        .map(e => e.id || e.tagName);";
    let v = c.execute(script, vec![]).await.unwrap();
    serde_json::from_value(v).unwrap()
}

/// WCAG 2.1 AA: normal text needs a contrast ratio of 4.5:1 with its background, large text (24 px, or 18.66 px
/// bold) 3:1.
const CONTRAST_TEXT: f64 = 4.5;
const CONTRAST_LARGE_TEXT: f64 = 3.0;

/// Visible elements whose own text falls short of its contrast ratio (WCAG's relative luminance of the
/// computed colour against the first opaque background up the tree, white at the top): "text (ratio)".
async fn low_contrast(c: &Client) -> Vec<String> {
    let script = format!(
        "const lin = v => (v /= 255) <= 0.04045 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4);
         const rgb = s => (s.match(/[\\d.]+/g) || []).map(Number);
         const lum = c => 0.2126 * lin(c[0]) + 0.7152 * lin(c[1]) + 0.0722 * lin(c[2]);
         const background = e => {{
           for (; e; e = e.parentElement) {{
             const c = rgb(getComputedStyle(e).backgroundColor);
             if (c.length >= 3 && (c.length < 4 || c[3] > 0.99)) return c;
           }}
           return [255, 255, 255];
         }};
         const out = [];
         for (const e of document.querySelectorAll('body *')) {{
           const own = [...e.childNodes].filter(n => n.nodeType === 3).map(n => n.textContent).join('').trim();
           const st = getComputedStyle(e);
           if (!own || st.visibility === 'hidden' || e.getClientRects().length === 0) continue;
           const fg = rgb(st.color), bg = background(e);
           const [a, b] = [lum(fg), lum(bg)].sort((x, y) => y - x);
           const ratio = (a + 0.05) / (b + 0.05);
           const px = parseFloat(st.fontSize), bold = parseInt(st.fontWeight) >= 700;
           const need = px >= 24 || (bold && px >= 18.66) ? {CONTRAST_LARGE_TEXT} : {CONTRAST_TEXT};
           if (ratio < need) out.push(own.slice(0, 40) + ' (' + ratio.toFixed(2) + ')');
         }}
         return out;"
    );
    let v = c.execute(&script, vec![]).await.unwrap();
    serde_json::from_value(v).unwrap()
}

/// Walks the page with the Tab key from the top: the visible controls that never got the focus, and those that
/// got it without a visible focus outline (each named by its id, else its tag and text).
async fn keyboard_gaps(c: &Client) -> (Vec<String>, Vec<String>) {
    let controls = "return [...document.querySelectorAll('a[href], input, select, button, textarea')]\
        .filter(e => !e.disabled && e.getClientRects().length > 0 && getComputedStyle(e).visibility !== 'hidden')\
        .map((e, i) => { e.dataset.kb = String(i); \
          return e.id || (e.tagName + ' ' + (e.textContent || e.getAttribute('aria-label') || '').trim().slice(0, 30)); });";
    let all: Vec<String> = serde_json::from_value(c.execute(controls, vec![]).await.unwrap()).unwrap();
    // From the first control in the page's order (blurring would leave the walk's start where the last click was).
    c.execute("document.querySelector('[data-kb=\"0\"]').focus()", vec![]).await.unwrap();
    let here = "const e = document.activeElement; if (!e || e === document.body) return null; \
        const st = getComputedStyle(e); \
        const shown = (st.outlineStyle !== 'none' && parseFloat(st.outlineWidth) > 0) || st.boxShadow !== 'none' \
          || (e.type === 'file' && e.labels && e.labels.length > 0); \
        return [e.dataset.kb === undefined ? -1 : Number(e.dataset.kb), shown, 'outline ' + st.outlineStyle + ' ' + st.outlineWidth];";
    let mut reached = std::collections::BTreeSet::new();
    let mut unseen = Vec::new();
    // Key presses to the page (not sent to an element: to a file input WebDriver would hand them as a path).
    let tab = || {
        use fantoccini::actions::{InputSource, KeyAction, KeyActions};
        KeyActions::new("keyboard".into())
            .then(KeyAction::Down { value: '\u{E004}' })
            .then(KeyAction::Up { value: '\u{E004}' })
    };
    for _ in 0..(4 * all.len() + 20) {
        let v = c.execute(here, vec![]).await.unwrap();
        let Some((k, shown, dbg)) = serde_json::from_value::<Option<(i64, bool, String)>>(v).unwrap() else {
            break;
        };
        let name =
            usize::try_from(k).ok().and_then(|k| all.get(k)).cloned().unwrap_or_else(|| "another".into());
        let name = format!("{name} [{dbg}]");
        if !shown && !unseen.contains(&name) {
            unseen.push(name);
        }
        // Back at the first control: round the page. (A date field keeps the focus over its parts' Tabs.)
        if k == 0 && reached.len() > 1 {
            break;
        }
        reached.insert(k);
        c.perform_actions(tab()).await.unwrap();
    }
    c.execute("document.activeElement && document.activeElement.blur(); window.scrollTo(0, 0)", vec![])
        .await
        .unwrap();
    let missed = all
        .iter()
        .enumerate()
        .filter(|(k, _)| !reached.contains(&(*k as i64)))
        .map(|(_, n)| n.clone())
        .collect();
    (missed, unseen)
}

async fn screenshot(c: &Client, width: u32, height: u32, name: &str) {
    c.set_window_size(width, height).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let png = c.screenshot().await.unwrap();
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
    std::fs::create_dir_all(&docs).unwrap();
    std::fs::write(docs.join(name), png).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_citizen_reports_a_heap_from_a_phone_and_the_city_sees_it_on_the_dashboard() {
    let tmp = tempfile::tempdir().unwrap();
    let (photos, _) = heap_photos(&tmp.path().join("fixture"), 5, 640, 480);
    let data = tmp.path().join("data");
    let o = options(&data, None, 1);
    let volume_options = VolumeOptions { marker_size_m: Some(0.25), ..o.worker.volume.clone() };
    let server = Server::start(o).await.unwrap();
    let base = base(&server);
    let driver = Driver::start();
    let c = browser(&driver, &tmp.path().join("profile"), 360, 800).await;

    // The capture page at a phone's width: the photos from the gallery, the marker ticked, uploaded.
    c.goto(&format!("{base}/")).await.unwrap();
    let files: Vec<String> = photos.iter().map(|p| p.display().to_string()).collect();
    c.find(Locator::Id("gallery")).await.unwrap().send_keys(&files.join("\n")).await.unwrap();
    let start = Instant::now();
    while c.find_all(Locator::Css("#thumbs li")).await.unwrap().len() < photos.len() {
        assert!(start.elapsed() < Duration::from_secs(60), "the thumbnails did not appear");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let coverage = c.find(Locator::Id("coverage")).await.unwrap().text().await.unwrap();
    assert!(coverage.contains("8 of 8"), "{coverage}");
    let checks = c.find(Locator::Id("checks")).await.unwrap().text().await.unwrap();
    assert!(
        !checks.contains("dark") && !checks.contains("GPS position"),
        "the fixture photos pass: {checks}"
    );
    // A photo too dark to use is flagged before upload, and can be removed.
    let dark = tmp.path().join("dark.jpg");
    image::RgbImage::from_pixel(320, 240, image::Rgb([8, 8, 10])).save(&dark).unwrap();
    c.find(Locator::Id("gallery")).await.unwrap().send_keys(&dark.display().to_string()).await.unwrap();
    let flagged = wait_for(&c, "#thumbs li:nth-child(9) .warn", Duration::from_secs(10)).await;
    assert!(flagged.text().await.unwrap().contains("too dark"));
    let checks = c.find(Locator::Id("checks")).await.unwrap().text().await.unwrap();
    assert!(checks.contains("too dark or blurred"), "{checks}");
    c.find(Locator::Css("#thumbs li:nth-child(9) button")).await.unwrap().click().await.unwrap();
    assert_eq!(c.find_all(Locator::Css("#thumbs li")).await.unwrap().len(), photos.len());
    // The same photo twice is caught before upload.
    c.find(Locator::Id("gallery")).await.unwrap().send_keys(&files[0]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(c.find_all(Locator::Css("#thumbs li")).await.unwrap().len(), photos.len());
    c.find(Locator::Id("marker")).await.unwrap().click().await.unwrap();
    assert_eq!(unlabelled(&c).await, Vec::<String>::new(), "controls without an accessible name");
    assert_eq!(
        low_contrast(&c).await,
        Vec::<String>::new(),
        "text below WCAG AA contrast on the capture page"
    );
    let (missed, unseen) = keyboard_gaps(&c).await;
    assert!(
        missed.is_empty() && unseen.is_empty(),
        "by keyboard: not reached {missed:?}, focus not shown {unseen:?}"
    );
    c.execute("window.scrollTo(0, 0)", vec![]).await.unwrap();
    screenshot(&c, 1280, 800, "capture-1280.png").await;
    screenshot(&c, 360, 800, "capture-360.png").await;
    c.find(Locator::Id("send")).await.unwrap().click().await.unwrap();
    let shown = wait_for(&c, "#volume[data-volume]", MEASURE_TIMEOUT).await;
    let page_volume: f64 = shown.attr("data-volume").await.unwrap().unwrap().parse().unwrap();
    let text = shown.text().await.unwrap();
    assert!(text.contains("m³") && text.contains("95 %"), "{text}");
    wait_for(&c, "#sheet[src]", Duration::from_secs(10)).await;
    c.execute("document.getElementById('result').scrollIntoView()", vec![]).await.unwrap();
    screenshot(&c, 360, 800, "capture-result-360.png").await;

    // The same photos through the pipeline directly.
    let images = photos[0].parent().unwrap();
    let direct = measure_heap(images, &volume_options, &Silent).unwrap();
    assert!(
        (page_volume / direct.report.volume_m3 - 1.0).abs() < SAME_VOLUME_REL,
        "the page says {page_volume} m³, heapscan volume {} m³",
        direct.report.volume_m3
    );

    // The dashboard lists it; its page shows the same volume; the GeoJSON it links parses.
    c.goto(&format!("{base}/dashboard")).await.unwrap();
    let row = wait_for(&c, "#heaps tbody tr[data-id]", Duration::from_secs(30)).await;
    let id = row.attr("data-id").await.unwrap().unwrap();
    let listed = row.find(Locator::Css(".vol")).await.unwrap().text().await.unwrap();
    assert_eq!(listed, format!("{page_volume:.2}"));
    let month = c.find(Locator::Css("#by-month tbody tr")).await.unwrap().text().await.unwrap();
    assert!(month.contains(&format!("{page_volume:.2}")), "{month}");
    assert_eq!(c.find_all(Locator::Css("#map circle")).await.unwrap().len(), 1);
    assert_eq!(unlabelled(&c).await, Vec::<String>::new(), "controls without an accessible name");
    assert_eq!(low_contrast(&c).await, Vec::<String>::new(), "text below WCAG AA contrast on the dashboard");
    let (missed, unseen) = keyboard_gaps(&c).await;
    assert!(
        missed.is_empty() && unseen.is_empty(),
        "by keyboard: not reached {missed:?}, focus not shown {unseen:?}"
    );
    screenshot(&c, 1280, 800, "dashboard-1280.png").await;
    screenshot(&c, 360, 800, "dashboard-360.png").await;
    c.goto(&format!("{base}/dashboard?heap={id}")).await.unwrap();
    let detail = wait_for(&c, "#detail-volume", Duration::from_secs(30)).await;
    let detail_volume: f64 = detail.attr("data-volume").await.unwrap().unwrap().parse().unwrap();
    assert_eq!(detail_volume, page_volume);
    let href = c
        .find(Locator::Css("a[href='/api/heaps.geojson']"))
        .await
        .unwrap()
        .attr("href")
        .await
        .unwrap()
        .unwrap();
    let geo: Value = reqwest::get(format!("{base}{href}")).await.unwrap().json().await.unwrap();
    assert_eq!(geo["features"][0]["id"], id.as_str());
    assert_eq!(geo["features"][0]["properties"]["volume_m3"].as_f64(), Some(page_volume));

    // Photos without GPS: the page asks the browser where the phone is (the test grants it a fixed position in
    // place of the permission prompt and the receiver), says so, and the upload carries it, which places the heap.
    let no_gps = tmp.path().join("no_gps");
    let o = HeapOptions { width: 320, height: 240, gps_written: false, ..HeapOptions::default() };
    write_heap(&no_gps, 6, &o, &|_| {}).unwrap();
    let mut bare: Vec<String> = std::fs::read_dir(no_gps.join("images"))
        .unwrap()
        .map(|e| e.unwrap().path().display().to_string())
        .collect();
    bare.sort();
    c.goto(&format!("{base}/")).await.unwrap();
    let (lat, lon) = (47.376_9, 8.541_7);
    let fixed_position = format!(
        "Object.defineProperty(navigator, 'geolocation', {{ value: {{ getCurrentPosition: (ok) => \
         ok({{ coords: {{ latitude: {lat}, longitude: {lon}, accuracy: 12 }} }}) }} }});"
    );
    c.execute(&fixed_position, vec![]).await.unwrap();
    c.find(Locator::Id("gallery")).await.unwrap().send_keys(&bare.join("\n")).await.unwrap();
    let start = Instant::now();
    loop {
        let checks = c.find(Locator::Id("checks")).await.unwrap().text().await.unwrap();
        if checks.contains("your device's position") {
            assert!(checks.contains("±12 m"), "{checks}");
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "no word of the device's position: {checks}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    c.find(Locator::Id("send")).await.unwrap().click().await.unwrap();
    let link = wait_for(&c, "#heap-link[href*='heap=']", Duration::from_secs(60)).await;
    let href = link.attr("href").await.unwrap().unwrap();
    let id = href.rsplit('=').next().unwrap();
    let status: Value = reqwest::get(format!("{base}/api/heaps/{id}")).await.unwrap().json().await.unwrap();
    assert_eq!(
        (status["location"]["lat_deg"].as_f64(), status["location"]["lon_deg"].as_f64()),
        (Some(lat), Some(lon)),
        "{status}"
    );
    c.close().await.unwrap();
    server.stop().await;
}
