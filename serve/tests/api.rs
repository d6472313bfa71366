//! The service as a client sees it: a real server on a free loopback port, a real HTTP client, SQLite and
//! (when `HEAPSCAN_TEST_POSTGRES` is set) PostgreSQL.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{Read, Write};
use std::time::Duration;

use common::*;
use heapscan_serve::Server;
use heapscan_serve::auth::create_token;
use reqwest::StatusCode;
use serde_json::Value;

/// How far the volume from the uploaded photos may be from the fixture's truth (the marker sets the scale;
/// 640×480 photos, 320 px stereo: the pipeline's own tests bound it tighter at higher resolution).
const VOLUME_REL: f64 = 0.25;

/// Distance (degrees) within which the heap's GPS centre must lie of the fixture's origin (3 m GPS noise).
const GPS_DEG: f64 = 1e-4;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_heap_goes_from_upload_to_volume_and_into_the_exports() {
    let tmp = tempfile::tempdir().unwrap();
    let (photos, truth) = heap_photos(&tmp.path().join("fixture"), 5, 640, 480);
    for (k, database) in databases("flow").await.into_iter().enumerate() {
        let data = tmp.path().join(format!("data{k}"));
        let server = Server::start(options(&data, database.clone(), 1)).await.unwrap();
        let base = base(&server);
        let client = reqwest::Client::new();

        // Submitted with an idempotency key; the retried upload is the same heap.
        let submit = || {
            client
                .post(format!("{base}/api/heaps"))
                .header("Idempotency-Key", "phone-7f3a-0001")
                .multipart(form(&photos, &[("marker_size_m", "0.25")]))
                .send()
        };
        let first = submit().await.unwrap();
        assert_eq!(first.status(), StatusCode::ACCEPTED);
        let first: Value = first.json().await.unwrap();
        let id = first["id"].as_str().unwrap().to_string();
        assert_eq!(first["status_url"], format!("/api/heaps/{id}"));
        let again = submit().await.unwrap();
        assert_eq!(again.status(), StatusCode::OK);
        let again: Value = again.json().await.unwrap();
        assert_eq!((again["id"].as_str(), again["repeated"].as_bool()), (Some(id.as_str()), Some(true)));

        let done = wait_finished(&client, &base, &id).await;
        assert_eq!(done["state"], "done", "{done}");
        let v = done["volume_m3"].as_f64().unwrap();
        assert!((v / truth - 1.0).abs() < VOLUME_REL, "{v} m³ against the true {truth} m³ ({database:?})");
        let (low, high) =
            (done["interval_m3"]["low"].as_f64().unwrap(), done["interval_m3"]["high"].as_f64().unwrap());
        assert!(low < v && v < high, "{done}");
        assert_eq!(done["scale_source"], "marker");
        assert_eq!((done["photo_count"].as_i64(), done["attempts"].as_i64()), (Some(8), Some(1)));
        let (lat, lon) =
            (done["location"]["lat_deg"].as_f64().unwrap(), done["location"]["lon_deg"].as_f64().unwrap());
        assert!((lat - 48.8566).abs() < GPS_DEG && (lon - 2.3522).abs() < GPS_DEG, "{lat} {lon}");

        // The result files.
        let get = |path: String| client.get(format!("{base}{path}")).send();
        let report: Value =
            get(done["links"]["report"].as_str().unwrap().into()).await.unwrap().json().await.unwrap();
        assert_eq!(report["volume_m3"].as_f64(), Some(v));
        let sheet = get(format!("/api/heaps/{id}/sheet.png")).await.unwrap();
        assert_eq!(sheet.headers()["content-type"], "image/png");
        assert!(sheet.bytes().await.unwrap().starts_with(b"\x89PNG"));
        for ply in ["mesh.ply", "cloud.ply"] {
            let b = get(format!("/api/heaps/{id}/{ply}")).await.unwrap().bytes().await.unwrap();
            assert!(b.starts_with(b"ply\n"), "{ply}");
        }
        assert_eq!(get(format!("/api/heaps/{id}/dense.ply")).await.unwrap().status(), StatusCode::NOT_FOUND);
        assert_eq!(
            get(format!("/api/heaps/{id}/..%2Fheapscan.sqlite")).await.unwrap().status(),
            StatusCode::NOT_FOUND
        );

        // Listing, filters and exports.
        let page: Value = get("/api/heaps?limit=10".into()).await.unwrap().json().await.unwrap();
        assert_eq!(page["heaps"].as_array().unwrap().len(), 1);
        assert!(page["next_offset"].is_null());
        let inside: Value =
            get("/api/heaps?bbox=2.3,48.8,2.4,48.9".into()).await.unwrap().json().await.unwrap();
        assert_eq!(inside["heaps"][0]["id"], id.as_str());
        let outside: Value = get("/api/heaps?bbox=139,35,140,36".into()).await.unwrap().json().await.unwrap();
        assert!(outside["heaps"].as_array().unwrap().is_empty());
        let later: Value = get("/api/heaps?since=2999-01-01".into()).await.unwrap().json().await.unwrap();
        assert!(later["heaps"].as_array().unwrap().is_empty());
        let geo = get("/api/heaps.geojson".into()).await.unwrap();
        assert_eq!(geo.headers()["content-type"], "application/geo+json");
        let geo: Value = geo.json().await.unwrap();
        let c = &geo["features"][0]["geometry"]["coordinates"];
        assert!((c[0].as_f64().unwrap() - lon).abs() < 1e-12 && (c[1].as_f64().unwrap() - lat).abs() < 1e-12);
        assert_eq!(geo["features"][0]["properties"]["volume_m3"].as_f64(), Some(v));
        let csv = get("/api/heaps.csv".into()).await.unwrap().text().await.unwrap();
        assert!(csv.lines().nth(1).unwrap().starts_with(&format!("{id},done,")), "{csv}");

        // The citizen's photos need a token, and come without their EXIF.
        let listing = format!("{base}/api/heaps/{id}/photos");
        let anonymous = client.get(&listing).send().await.unwrap();
        assert_eq!(anonymous.status(), StatusCode::UNAUTHORIZED);
        assert!(anonymous.headers().contains_key("www-authenticate"));
        let wrong = client.get(&listing).bearer_auth("hst_0000").send().await.unwrap();
        assert_eq!(wrong.status(), StatusCode::UNAUTHORIZED);
        let token = create_token(server.store(), "test staff").await.unwrap();
        let list: Value =
            client.get(&listing).bearer_auth(&token).send().await.unwrap().json().await.unwrap();
        let urls = list["photos"].as_array().unwrap();
        assert_eq!(urls.len(), 8);
        let original = std::fs::read(&photos[0]).unwrap();
        assert!(contains(&original, b"Exif\0\0"), "the fixture photo carries EXIF");
        let served = client
            .get(format!("{base}{}", urls[0].as_str().unwrap()))
            .bearer_auth(&token)
            .send()
            .await
            .unwrap();
        assert_eq!(served.headers()["content-type"], "image/jpeg");
        let served = served.bytes().await.unwrap();
        assert!(
            !contains(&served, b"Exif\0\0") && !contains(&served, b"GPS"),
            "EXIF left in the served photo"
        );
        let a = image::load_from_memory(&original).unwrap().to_rgb8();
        let b = image::load_from_memory(&served).unwrap().to_rgb8();
        assert_eq!(a.as_raw(), b.as_raw(), "the pixels are unchanged");

        // Health and metrics.
        assert_eq!(get("/healthz".into()).await.unwrap().status(), StatusCode::OK);
        let metrics = get("/metrics".into()).await.unwrap().text().await.unwrap();
        assert!(metrics.contains("heapscan_submissions_total 1"), "{metrics}");
        assert!(metrics.contains("heapscan_heaps_measured_total 1"), "{metrics}");
        assert!(metrics.contains("heapscan_heaps{state=\"done\"} 1"), "{metrics}");
        assert!(metrics.contains("route=\"/api/heaps/{id}\""), "{metrics}");

        // Re-run and delete are the token's; deleting removes photos and results.
        let rerun = format!("{base}/api/heaps/{id}/rerun");
        assert_eq!(client.post(&rerun).send().await.unwrap().status(), StatusCode::UNAUTHORIZED);
        let delete = format!("{base}/api/heaps/{id}");
        assert_eq!(client.delete(&delete).send().await.unwrap().status(), StatusCode::UNAUTHORIZED);
        let r = client.delete(&delete).bearer_auth(&token).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::NO_CONTENT);
        assert_eq!(get(format!("/api/heaps/{id}")).await.unwrap().status(), StatusCode::NOT_FOUND);
        assert!(!data.join("uploads").join(&id).exists() && !data.join("results").join(&id).exists());
        server.stop().await;
    }
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    haystack.windows(needle.len()).any(|w| w == needle)
}

/// Entries of the uploads folder (a refused upload must leave none, not even a half-received folder).
fn uploads(data: &std::path::Path) -> usize {
    std::fs::read_dir(data.join("uploads")).unwrap().count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_uploads_are_refused_with_the_reason_and_leave_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let (photos, _) = heap_photos(&tmp.path().join("fixture"), 3, 160, 120);
    let data = tmp.path().join("data");
    // No worker: nothing is measured here.
    let mut o = options(&data, None, 0);
    o.limits.max_photo_bytes = 64 << 10;
    o.limits.max_photos = 10;
    o.limits.submission_burst = 16;
    o.limits.request_timeout = Duration::from_secs(2);
    let server = Server::start(o).await.unwrap();
    let base = base(&server);
    // A refused upload is answered before its body is read with `Connection: close`: the pooled client then
    // opens a new connection for the next request.
    let client = reqwest::Client::new();
    let post =
        |form: reqwest::multipart::Form| client.post(format!("{base}/api/heaps")).multipart(form).send();
    let refused = |status: StatusCode, why: &'static str| {
        move |r: reqwest::Response| async move {
            let got = r.status();
            let v: Value = r.json().await.unwrap();
            assert_eq!(got, status, "{why}: {v}");
            let e = v["error"].as_str().unwrap().to_string();
            assert!(e.contains(why), "{e}");
        }
    };

    // A photo that is not an image, and one cut short, named by their place and file name.
    let garbage = tmp.path().join("IMG_9999.jpg");
    std::fs::write(&garbage, b"\xff\xd8\xff\xe0 this is not really a jpeg").unwrap();
    let mut with_garbage = photos[..4].to_vec();
    with_garbage.push(garbage);
    refused(StatusCode::UNPROCESSABLE_ENTITY, "photo 5 (\"IMG_9999.jpg\")")(
        post(form(&with_garbage, &[])).await.unwrap(),
    )
    .await;
    let bytes = std::fs::read(&photos[0]).unwrap();
    let cut = tmp.path().join("cut.jpg");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let mut with_cut = photos[..4].to_vec();
    with_cut.push(cut);
    refused(StatusCode::UNPROCESSABLE_ENTITY, "photo 5")(post(form(&with_cut, &[])).await.unwrap()).await;
    let text = tmp.path().join("notes.txt");
    std::fs::write(&text, b"hello").unwrap();
    refused(StatusCode::UNPROCESSABLE_ENTITY, "not a JPEG or PNG")(post(form(&[text], &[])).await.unwrap())
        .await;
    // Counts, sizes and fields.
    refused(StatusCode::UNPROCESSABLE_ENTITY, "at least 3")(post(form(&photos[..2], &[])).await.unwrap())
        .await;
    let many: Vec<_> = photos.iter().chain(photos.iter()).cloned().collect();
    refused(StatusCode::PAYLOAD_TOO_LARGE, "more than 10 photos")(post(form(&many, &[])).await.unwrap())
        .await;
    let big = tmp.path().join("big.png");
    image::RgbImage::from_fn(400, 400, |x, y| {
        image::Rgb([((x * 7) ^ (y * 13)) as u8, (x * y) as u8, (x + y) as u8])
    })
    .save(&big)
    .unwrap();
    refused(StatusCode::PAYLOAD_TOO_LARGE, "byte limit")(post(form(&[big], &[])).await.unwrap()).await;
    refused(StatusCode::BAD_REQUEST, "not between")(
        post(form(&photos, &[("marker_size_m", "0")])).await.unwrap(),
    )
    .await;
    refused(StatusCode::BAD_REQUEST, "not a number")(
        post(form(&photos, &[("marker_size_m", "big")])).await.unwrap(),
    )
    .await;
    refused(StatusCode::BAD_REQUEST, "not one of a4, letter, card")(
        post(form(&photos, &[("object", "banana")])).await.unwrap(),
    )
    .await;
    refused(StatusCode::BAD_REQUEST, "unknown field \"path\"")(
        post(form(&photos, &[("path", "/etc/passwd")])).await.unwrap(),
    )
    .await;
    assert_eq!(uploads(&data), 0);

    // A body cut off mid-photo (the client goes away): no heap, no files.
    let mut stream = std::net::TcpStream::connect(server.addr()).unwrap();
    let head = "POST /api/heaps HTTP/1.1\r\nHost: localhost\r\nContent-Type: multipart/form-data; boundary=XyZ\r\n\
         Content-Length: 100000\r\n\r\n--XyZ\r\nContent-Disposition: form-data; name=\"photos\"; filename=\"a.jpg\"\r\n\
         Content-Type: image/jpeg\r\n\r\n";
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(&bytes[..bytes.len().min(4000)]).unwrap();
    stream.shutdown(std::net::Shutdown::Write).unwrap();
    let mut answer = String::new();
    let _ = stream.read_to_string(&mut answer);
    assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");
    // The handler may still be unwinding when the socket closes.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(uploads(&data), 0);

    // A client that sends part of its body and then nothing: cut off at the request time-out, nothing kept.
    let mut stream = std::net::TcpStream::connect(server.addr()).unwrap();
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(&bytes[..bytes.len().min(4000)]).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let start = std::time::Instant::now();
    let mut answer = String::new();
    let _ = stream.read_to_string(&mut answer);
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(start.elapsed() < Duration::from_secs(10));
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(uploads(&data), 0);

    // Query and path nonsense.
    let get = |path: &str| client.get(format!("{base}{path}")).send();
    for bad in [
        "/api/heaps?limit=0",
        "/api/heaps?limit=100000",
        "/api/heaps?bbox=1,2,3",
        "/api/heaps?bbox=10,0,5,1",
        "/api/heaps?since=yesterday",
        "/api/heaps?state=lost",
        "/api/heaps?offset=-1",
        "/api/heaps?colour=red",
    ] {
        assert_eq!(get(bad).await.unwrap().status(), StatusCode::BAD_REQUEST, "{bad}");
    }
    assert_eq!(get("/api/heaps/nope").await.unwrap().status(), StatusCode::NOT_FOUND);
    assert_eq!(get("/api/heaps/nope/report.json").await.unwrap().status(), StatusCode::NOT_FOUND);

    // The pages and their assets come from the server itself, under a policy that allows nothing else.
    let page = get("/").await.unwrap();
    assert_eq!(page.headers()["content-type"], "text/html; charset=utf-8");
    assert!(page.headers()["content-security-policy"].to_str().unwrap().starts_with("default-src 'self'"));
    assert!(page.text().await.unwrap().contains("capture=\"environment\""));
    assert!(get("/dashboard").await.unwrap().text().await.unwrap().contains("id=\"heaps\""));
    for asset in ["style.css", "exif.js", "capture.js", "dashboard.js"] {
        assert_eq!(get(&format!("/assets/{asset}")).await.unwrap().status(), StatusCode::OK, "{asset}");
    }
    assert_eq!(get("/assets/..%2Fheapscan.sqlite").await.unwrap().status(), StatusCode::NOT_FOUND);
    refused(StatusCode::BAD_REQUEST, "come together")(
        post(form(&photos, &[("device_lat_deg", "35.5")])).await.unwrap(),
    )
    .await;
    refused(StatusCode::BAD_REQUEST, "between -90 and 90")(
        post(form(&photos, &[("device_lat_deg", "135.5"), ("device_lon_deg", "1")])).await.unwrap(),
    )
    .await;

    // A good submission is accepted (and stays queued: no worker), whole; the device's position places it
    // until its photos are measured.
    let ok = post(form(&photos, &[("device_lat_deg", "35.5"), ("device_lon_deg", "139.25")])).await.unwrap();
    assert_eq!(ok.status(), StatusCode::ACCEPTED);
    let id = ok.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let kept: Vec<_> =
        std::fs::read_dir(data.join("uploads").join(&id)).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(kept.len(), 8);
    let status: Value = get(&format!("/api/heaps/{id}")).await.unwrap().json().await.unwrap();
    assert_eq!(status["state"], "queued");
    assert_eq!(status["location"]["lat_deg"], 35.5);
    assert_eq!(status["location"]["lon_deg"], 139.25);
    assert!(status["links"]["report"].is_null());
    assert_eq!(get(&format!("/api/heaps/{id}/report.json")).await.unwrap().status(), StatusCode::NOT_FOUND);

    // The rate limit: the burst (16) is all but spent by now; soon one is refused with Retry-After.
    let mut limited = None;
    for _ in 0..4 {
        let r = post(form(&photos[..3], &[])).await.unwrap();
        if r.status() == StatusCode::TOO_MANY_REQUESTS {
            limited = Some(r);
            break;
        }
    }
    let limited = limited.expect("no 429 after the burst");
    assert!(limited.headers().contains_key("retry-after"));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_that_cannot_be_measured_fails_with_its_reason_and_advice_and_the_next_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let server = Server::start(options(&data, None, 1)).await.unwrap();
    let base = base(&server);
    let client = reqwest::Client::new();
    // Three photos of the heap and five of unrelated noise: they decode, but too few register.
    let (photos, _) = heap_photos(&tmp.path().join("fixture"), 5, 640, 480);
    let noise: Vec<_> = (0..5u32)
        .map(|k| {
            let p = tmp.path().join(format!("noise_{k}.jpg"));
            image::RgbImage::from_fn(320, 240, |x, y| {
                let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ (k * 97))
                    .wrapping_mul(2_246_822_519);
                image::Rgb([(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8])
            })
            .save(&p)
            .unwrap();
            p
        })
        .collect();
    let weak: Vec<_> = photos[..3].iter().chain(noise.iter()).cloned().collect();
    let r = client.post(format!("{base}/api/heaps")).multipart(form(&weak, &[])).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::ACCEPTED);
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    // A good heap queued behind it is measured all the same.
    let good = client
        .post(format!("{base}/api/heaps"))
        .multipart(form(&photos, &[("marker_size_m", "0.25")]))
        .send()
        .await
        .unwrap();
    let good = good.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let v = wait_finished(&client, &base, &id).await;
    assert_eq!(v["state"], "failed", "{v}");
    assert_eq!(v["attempts"], 1, "the input's fault is not retried: {v}");
    let e = v["error"].as_str().unwrap();
    assert!(e.contains("only 3 of 8 photos registered"), "{e}");
    assert!(!e.contains(&data.display().to_string()), "the server's paths stay inside: {e}");
    assert!(!v["advice"].as_array().unwrap().is_empty(), "what to retake: {v}");
    assert_eq!(wait_finished(&client, &base, &good).await["state"], "done");
    server.stop().await;
}
