//! Shared by the service's tests: a server on a free loopback port over a temporary data folder, fixture
//! photos, and a real HTTP client.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_serve::{ServeOptions, Server};
use serde_json::Value;

/// The environment variable with a PostgreSQL admin URL (`ci/with-services.sh` sets it).
pub const POSTGRES_ENV: &str = "HEAPSCAN_TEST_POSTGRES";

/// Longest wait for a heap to be measured (a debug build on 2 busy cores).
pub const MEASURE_TIMEOUT: Duration = Duration::from_secs(600);

/// A fixture heap's photos (8 around 180°, a 0.25 m marker) and its true volume.
pub fn heap_photos(dir: &Path, seed: u64, width: u32, height: u32) -> (Vec<PathBuf>, f64) {
    let o = HeapOptions { width, height, ..HeapOptions::default() };
    write_heap(dir, seed, &o, &|_| {}).unwrap();
    let mut photos: Vec<PathBuf> =
        std::fs::read_dir(dir.join("images")).unwrap().map(|e| e.unwrap().path()).collect();
    photos.sort();
    let truth = heapscan_pipelines::volume::read_true_volume(&dir.join("truth/scene.json")).unwrap();
    (photos, truth)
}

/// Options for a test: a free loopback port, fast measurement, a short lease.
pub fn options(data: &Path, database: Option<String>, workers: usize) -> ServeOptions {
    let mut o = ServeOptions::new(data);
    o.listen = "127.0.0.1:0".parse().unwrap();
    o.database = database;
    o.workers = workers;
    o.worker.lease = Duration::from_secs(2);
    o.worker.poll = Duration::from_millis(100);
    o.worker.volume.bootstrap = 20;
    o.worker.volume.dense.max_image_size = 320;
    o
}

/// The databases to run on: SQLite (`None`: the data folder's file), and a fresh PostgreSQL database when
/// [`POSTGRES_ENV`] names a server.
pub async fn databases(tag: &str) -> Vec<Option<String>> {
    let mut out = vec![None];
    match std::env::var(POSTGRES_ENV) {
        Ok(admin) => {
            let name = format!("hs_{tag}_{}", uuid::Uuid::new_v4().simple());
            out.push(Some(heapscan_pipelines::store::create_postgres_database(&admin, &name).await.unwrap()));
        }
        Err(_) => eprintln!("{POSTGRES_ENV} not set: the PostgreSQL half of this test is skipped"),
    }
    out
}

/// A multipart form of photo files (and text fields).
pub fn form(photos: &[PathBuf], fields: &[(&str, &str)]) -> reqwest::multipart::Form {
    let mut f = reqwest::multipart::Form::new();
    for p in photos {
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let part = reqwest::multipart::Part::bytes(std::fs::read(p).unwrap()).file_name(name);
        f = f.part("photos", part);
    }
    for (k, v) in fields {
        f = f.text(k.to_string(), v.to_string());
    }
    f
}

/// The server's base URL.
pub fn base(server: &Server) -> String {
    format!("http://{}", server.addr())
}

/// Polls a heap's status until it is done or failed.
pub async fn wait_finished(client: &reqwest::Client, base: &str, id: &str) -> Value {
    let start = Instant::now();
    loop {
        let v: Value =
            client.get(format!("{base}/api/heaps/{id}")).send().await.unwrap().json().await.unwrap();
        if v["state"] == "done" || v["state"] == "failed" {
            return v;
        }
        assert!(start.elapsed() < MEASURE_TIMEOUT, "heap {id} still {v}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}
