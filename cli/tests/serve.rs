//! The service's faults as processes meet them: a worker killed mid-heap, a server killed with heaps queued
//! and one running. Real `heapscan serve` and `heapscan worker` processes on loopback, a real HTTP client.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::heapscan;
use serde_json::Value;

/// Longest wait for a state (a debug build on 2 busy cores).
const TIMEOUT: Duration = Duration::from_secs(600);

/// The lease the processes run with: a killed worker's heap is taken again this soon.
const LEASE_S: &str = "2";

/// Fast measurement settings for every worker.
const FAST: &[&str] = &["--bootstrap", "20", "--dense-size", "320", "--poll", "0.1", "--lease", LEASE_S];

/// A process of the binary whose stderr (JSON log lines) is collected.
struct Proc {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl Proc {
    fn start(args: &[&str]) -> Proc {
        let mut child = Command::new(env!("CARGO_BIN_EXE_heapscan"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start heapscan");
        let log = Arc::new(Mutex::new(Vec::new()));
        let lines = BufReader::new(child.stderr.take().unwrap());
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in lines.lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Proc { child, log }
    }

    /// Waits for a log line containing `what`, and returns it.
    fn wait_line(&self, what: &str) -> String {
        let start = Instant::now();
        loop {
            if let Some(l) = self.log.lock().unwrap().iter().find(|l| l.contains(what)) {
                return l.clone();
            }
            assert!(start.elapsed() < TIMEOUT, "no {what:?} in {:?}", self.log.lock().unwrap());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Heaps this process recorded as measured.
    fn measured(&self) -> Vec<String> {
        self.log
            .lock()
            .unwrap()
            .iter()
            .filter(|l| l.contains("\"message\":\"measured\""))
            .filter_map(|l| {
                serde_json::from_str::<Value>(l).ok()?["fields"]["heap"].as_str().map(str::to_string)
            })
            .collect()
    }

    fn kill(&mut self) {
        // SIGKILL: no clean-up, no lease given back.
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `heapscan serve` on a free loopback port; its base URL.
fn serve(data: &Path, workers: &str) -> (Proc, String) {
    let data = data.to_str().unwrap();
    let mut args = vec!["serve", "--data", data, "--listen", "127.0.0.1:0", "--workers", workers];
    args.extend_from_slice(FAST);
    let p = Proc::start(&args);
    let line = p.wait_line("listening on http://");
    let addr = line.split("http://").nth(1).unwrap().split_whitespace().next().unwrap().to_string();
    (p, format!("http://{addr}"))
}

fn worker(data: &Path) -> Proc {
    let url = format!("sqlite://{}", data.join("heapscan.sqlite").display());
    let mut args = vec!["worker", "--database", &url, "--data", data.to_str().unwrap()];
    args.extend_from_slice(FAST);
    Proc::start(&args)
}

fn photos(dir: &Path, seed: &str) -> Vec<PathBuf> {
    let out = dir.to_str().unwrap();
    let o =
        heapscan(&["fixtures", "heap", "--out", out, "--seed", seed, "--width", "640", "--height", "480"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut p: Vec<PathBuf> =
        std::fs::read_dir(dir.join("images")).unwrap().map(|e| e.unwrap().path()).collect();
    p.sort();
    p
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
}

async fn submit(client: &reqwest::Client, base: &str, photos: &[PathBuf]) -> String {
    let mut form = reqwest::multipart::Form::new().text("marker_size_m", "0.25");
    for p in photos {
        let part = reqwest::multipart::Part::bytes(std::fs::read(p).unwrap()).file_name("p.jpg");
        form = form.part("photos", part);
    }
    let r = client.post(format!("{base}/api/heaps")).multipart(form).send().await.unwrap();
    assert_eq!(r.status(), reqwest::StatusCode::ACCEPTED);
    r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
}

async fn status(client: &reqwest::Client, base: &str, id: &str) -> Value {
    client.get(format!("{base}/api/heaps/{id}")).send().await.unwrap().json().await.unwrap()
}

async fn wait_state(client: &reqwest::Client, base: &str, id: &str, states: &[&str]) -> Value {
    let start = Instant::now();
    loop {
        let v = status(client, base, id).await;
        if states.iter().any(|s| v["state"] == *s) {
            return v;
        }
        assert!(start.elapsed() < TIMEOUT, "{id}: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn a_worker_killed_mid_heap_loses_nothing_and_another_finishes_it_once() {
    let tmp = tempfile::tempdir().unwrap();
    let photos = photos(&tmp.path().join("fixture"), "5");
    let data = tmp.path().join("data");
    // The server measures nothing itself; two worker processes share its database and data folder.
    let (_server, base) = serve(&data, "0");
    let mut first = worker(&data);
    first.wait_line("worker started");
    let client = reqwest::Client::new();
    runtime().block_on(async {
        let id = submit(&client, &base, &photos).await;
        let running = wait_state(&client, &base, &id, &["running"]).await;
        assert_eq!(running["attempts"], 1);
        first.kill();
        let second = worker(&data);
        let done = wait_state(&client, &base, &id, &["done", "failed"]).await;
        assert_eq!(done["state"], "done", "{done}");
        assert_eq!(done["attempts"], 2, "the killed worker's attempt, then the second's: {done}");
        assert!(first.measured().is_empty());
        assert_eq!(
            second.measured(),
            std::slice::from_ref(&id),
            "measured exactly once, by the second worker"
        );
        // The killed attempt's folder is never the recorded one.
        let report = client.get(format!("{base}/api/heaps/{id}/report.json")).send().await.unwrap();
        assert_eq!(report.status(), reqwest::StatusCode::OK);
    });
}

#[test]
fn a_server_killed_with_heaps_queued_and_one_running_finishes_every_heap_once() {
    let tmp = tempfile::tempdir().unwrap();
    let photos = photos(&tmp.path().join("fixture"), "5");
    let data = tmp.path().join("data");
    let client = reqwest::Client::new();
    runtime().block_on(async {
        let (mut server, base) = serve(&data, "1");
        let mut ids = Vec::new();
        for _ in 0..3 {
            ids.push(submit(&client, &base, &photos).await);
        }
        wait_state(&client, &base, &ids[0], &["running"]).await;
        server.kill();
        let before = server.measured();
        let (again, base) = serve(&data, "1");
        for id in &ids {
            let v = wait_state(&client, &base, id, &["done", "failed"]).await;
            assert_eq!(v["state"], "done", "{v}");
        }
        let mut all: Vec<String> = before.into_iter().chain(again.measured()).collect();
        all.sort();
        let mut want = ids.clone();
        want.sort();
        assert_eq!(all, want, "each heap measured exactly once across both servers");
    });
}

#[test]
fn serve_options_are_checked_before_it_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    let d = tmp.path().to_str().unwrap();
    for (args, why) in [
        (vec!["serve", "--data", d, "--workers", "100"], "--workers"),
        (vec!["serve", "--data", d, "--max-photos", "1"], "--max-photos"),
        (vec!["serve", "--data", d, "--lease", "0.01"], "--lease"),
        (vec!["serve", "--data", d, "--database", "mysql://x"], "--database"),
        (vec!["serve", "--data", file.to_str().unwrap(), "--listen", "127.0.0.1:0"], "file"),
        (vec!["worker", "--database", "sqlite:///nonexistent-dir/x/y.sqlite", "--data", d], "y.sqlite"),
    ] {
        let o = heapscan(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(why), "{args:?}: {e}");
    }
    // A token is printed once and stored hashed.
    let o = heapscan(&["serve", "token", "create", "--data", d, "--label", "staff"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let token = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert!(token.starts_with("hst_") && token.len() == 68, "{token}");
    let db = std::fs::read(tmp.path().join("heapscan.sqlite")).unwrap();
    assert!(!db.windows(token.len()).any(|w| w == token.as_bytes()), "the token itself is not stored");
}
