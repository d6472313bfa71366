//! The service under load and with its database gone: many concurrent submissions with retried uploads, and
//! PostgreSQL cut off behind a proxy and brought back. Loopback only, bounded counts.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::*;
use heapscan_serve::Server;
use reqwest::StatusCode;
use serde_json::Value;
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;

/// Concurrent submissions, and how many of them are sent a second time with the same key (a phone retrying).
const SUBMISSIONS: usize = 200;
const RETRIES: usize = 50;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_submissions_and_their_retries_are_each_one_heap() {
    let tmp = tempfile::tempdir().unwrap();
    let (photos, _) = heap_photos(&tmp.path().join("fixture"), 11, 160, 120);
    for (k, database) in databases("load").await.into_iter().enumerate() {
        let data = tmp.path().join(format!("data{k}"));
        let mut o = options(&data, database.clone(), 0);
        o.limits.submission_burst = 10_000;
        o.limits.submissions_per_minute = 100_000;
        let server = Server::start(o).await.unwrap();
        let base = base(&server);
        let client = reqwest::Client::new();
        let keys: Vec<String> = (0..SUBMISSIONS).map(|i| format!("load-{i:04}")).collect();
        // Every key once, and the first RETRIES keys again, all at the same time.
        let sends = keys.iter().chain(keys.iter().take(RETRIES)).map(|key| {
            let (client, base, key, photos) = (client.clone(), base.clone(), key.clone(), photos.clone());
            tokio::spawn(async move {
                let start = Instant::now();
                let r = client
                    .post(format!("{base}/api/heaps"))
                    .header("Idempotency-Key", &key)
                    .multipart(form(&photos, &[]))
                    .send()
                    .await
                    .unwrap();
                let status = r.status();
                let v: Value = r.json().await.unwrap();
                (key, status, v["id"].as_str().unwrap_or("").to_string(), start.elapsed())
            })
        });
        let sends: Vec<JoinHandle<_>> = sends.collect();
        let mut answers = Vec::new();
        for s in sends {
            answers.push(s.await.unwrap());
        }
        let mut by_key = std::collections::BTreeMap::<String, Vec<String>>::new();
        for (key, status, id, _) in &answers {
            assert!(status == &StatusCode::ACCEPTED || status == &StatusCode::OK, "{key}: {status}");
            by_key.entry(key.clone()).or_default().push(id.clone());
        }
        assert_eq!(by_key.len(), SUBMISSIONS);
        for (key, ids) in &by_key {
            assert!(ids.iter().all(|i| i == &ids[0]), "{key} became two heaps: {ids:?}");
        }
        let accepted = answers.iter().filter(|a| a.1 == StatusCode::ACCEPTED).count();
        assert_eq!(accepted, SUBMISSIONS, "a retry was counted as a new heap");
        let page: Value =
            client.get(format!("{base}/api/heaps?limit=500")).send().await.unwrap().json().await.unwrap();
        assert_eq!(page["heaps"].as_array().unwrap().len(), SUBMISSIONS);
        let folders = std::fs::read_dir(data.join("uploads")).unwrap().count();
        assert_eq!(folders, SUBMISSIONS, "one photo folder per heap, none left from the retries");
        let mut ms: Vec<f64> = answers.iter().map(|a| a.3.as_secs_f64() * 1e3).collect();
        ms.sort_by(f64::total_cmp);
        eprintln!(
            "{} submissions ({:?}): acceptance p50 {:.0} ms, p99 {:.0} ms (a debug build; ci/serve_load.sh measures)",
            answers.len(),
            database.as_deref().map_or("sqlite", |_| "postgres"),
            ms[ms.len() / 2],
            ms[ms.len() * 99 / 100]
        );
        server.stop().await;
    }
}

/// A TCP proxy to the database that can be cut (every connection dropped, new ones refused) and restored.
struct Proxy {
    addr: std::net::SocketAddr,
    up: Arc<AtomicBool>,
    links: Arc<std::sync::Mutex<Vec<JoinHandle<()>>>>,
}

impl Proxy {
    async fn start(upstream: String) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let up = Arc::new(AtomicBool::new(true));
        let links = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (up2, links2) = (up.clone(), links.clone());
        tokio::spawn(async move {
            while let Ok((mut client, _)) = listener.accept().await {
                if !up2.load(Ordering::SeqCst) {
                    continue; // dropped: the connection is closed at once
                }
                let upstream = upstream.clone();
                let link = tokio::spawn(async move {
                    if let Ok(mut server) = TcpStream::connect(&upstream).await {
                        let _ = tokio::io::copy_bidirectional(&mut client, &mut server).await;
                    }
                });
                links2.lock().unwrap().push(link);
            }
        });
        Proxy { addr, up, links }
    }

    fn cut(&self) {
        self.up.store(false, Ordering::SeqCst);
        for l in self.links.lock().unwrap().drain(..) {
            l.abort();
        }
    }

    fn restore(&self) {
        self.up.store(true, Ordering::SeqCst);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_database_gone_it_answers_503_and_recovers_without_a_restart() {
    let Ok(admin) = std::env::var(POSTGRES_ENV) else {
        eprintln!("{POSTGRES_ENV} not set: skipped (the database outage is made on PostgreSQL)");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (photos, _) = heap_photos(&tmp.path().join("fixture"), 12, 160, 120);
    let name = format!("hs_outage_{}", uuid::Uuid::new_v4().simple());
    let direct = heapscan_pipelines::store::create_postgres_database(&admin, &name).await.unwrap();
    // postgres://user:pass@HOST:PORT/db → the same through the proxy.
    let (head, rest) = direct.split_once('@').unwrap();
    let (host_port, db) = rest.split_once('/').unwrap();
    let proxy = Proxy::start(host_port.to_string()).await;
    let via_proxy = format!("{head}@{}/{db}", proxy.addr);
    let data = tmp.path().join("data");
    let server = Server::start(options(&data, Some(via_proxy), 1)).await.unwrap();
    let base = base(&server);
    let client = reqwest::Client::builder().pool_max_idle_per_host(0).build().unwrap();
    let health = || async { client.get(format!("{base}/healthz")).send().await.unwrap().status() };
    assert_eq!(health().await, StatusCode::OK);

    proxy.cut();
    assert_eq!(health().await, StatusCode::SERVICE_UNAVAILABLE);
    let r = client.post(format!("{base}/api/heaps")).multipart(form(&photos, &[])).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert!(r.headers().contains_key("retry-after"));
    assert_eq!(
        std::fs::read_dir(data.join("uploads")).unwrap().count(),
        0,
        "no photos kept for a refused heap"
    );
    let r = client.get(format!("{base}/api/heaps")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);

    proxy.restore();
    let start = Instant::now();
    while health().await != StatusCode::OK {
        assert!(start.elapsed() < Duration::from_secs(30), "no recovery");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let r = client.post(format!("{base}/api/heaps")).multipart(form(&photos, &[])).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::ACCEPTED);
    // The worker, which waited the outage out, takes the heap (these tiny photos then fail to register).
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let v = wait_finished(&client, &base, &id).await;
    assert_eq!(v["attempts"], 1, "{v}");
    server.stop().await;
}
