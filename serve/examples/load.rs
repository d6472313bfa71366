//! Load on a running `heapscan serve`, from loopback only, with bounded counts and durations
//! (`ci/serve_load.sh` starts the servers and workers and calls this).
//!
//! ```text
//! load submit BASE PHOTO_DIR COUNT          COUNT concurrent submissions (each its own idempotency key);
//!                                           prints heaps made and the acceptance latency p50 / p99
//! load reads BASE SECONDS CONCURRENCY       status reads of one heap for SECONDS; prints reads per second
//! load drain BASE COUNT PHOTO_DIR...        COUNT submissions cycling over the photo folders, then waits until
//!                                           every heap is done or failed; prints the wall time and each heap's
//!                                           attempts
//! ```

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// The longest any phase may run.
const PHASE_LIMIT: Duration = Duration::from_secs(1800);

fn base_url(base: &str) -> Result<String> {
    let url = base.trim_end_matches('/').to_string();
    let host = url.trim_start_matches("http://").split([':', '/']).next().unwrap_or("");
    if !(host == "127.0.0.1" || host == "localhost" || host == "[::1]") {
        bail!("{base}: load is sent to loopback addresses only");
    }
    Ok(url)
}

fn photos_in(dir: &Path) -> Result<Vec<(String, Vec<u8>)>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| dir.display().to_string())?
        .filter_map(|e| Some(e.ok()?.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "jpg" || e == "png"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            Ok((name, std::fs::read(&p).with_context(|| p.display().to_string())?))
        })
        .collect()
}

fn form(photos: &[(String, Vec<u8>)]) -> reqwest::multipart::Form {
    photos.iter().fold(reqwest::multipart::Form::new(), |f, (name, bytes)| {
        f.part("photos", reqwest::multipart::Part::bytes(bytes.clone()).file_name(name.clone()))
    })
}

async fn submit_one(
    client: &reqwest::Client,
    base: &str,
    photos: &[(String, Vec<u8>)],
    key: &str,
) -> Result<String> {
    let r = client
        .post(format!("{base}/api/heaps"))
        .header("Idempotency-Key", key)
        .multipart(form(photos))
        .send()
        .await?;
    let status = r.status();
    let v: Value = r.json().await?;
    if status != reqwest::StatusCode::ACCEPTED {
        bail!("{key}: {status} {v}");
    }
    v["id"].as_str().map(str::to_string).context("no id")
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn submit(base: &str, dir: &Path, count: usize) -> Result<()> {
    let photos = std::sync::Arc::new(photos_in(dir)?);
    let client = reqwest::Client::new();
    let start = Instant::now();
    let tasks: Vec<_> = (0..count)
        .map(|k| {
            let (client, base, photos) = (client.clone(), base.to_string(), photos.clone());
            tokio::spawn(async move {
                let t = Instant::now();
                let id = submit_one(&client, &base, &photos, &format!("load-{k:05}")).await;
                (id, t.elapsed().as_secs_f64() * 1e3)
            })
        })
        .collect();
    let mut ms = Vec::new();
    let mut ids = std::collections::BTreeSet::new();
    for t in tasks {
        let (id, elapsed) = t.await?;
        ids.insert(id?);
        ms.push(elapsed);
    }
    let wall = start.elapsed().as_secs_f64();
    ms.sort_by(f64::total_cmp);
    let listed: Value = client.get(format!("{base}/api/heaps?limit=500")).send().await?.json().await?;
    let listed = listed["heaps"].as_array().map_or(0, Vec::len);
    println!(
        "submit: {count} concurrent submissions of {} photos: {} heaps ({} listed), acceptance p50 {:.0} ms, p99 {:.0} ms, \
         max {:.0} ms, {:.1} submissions/s",
        photos.len(),
        ids.len(),
        listed,
        percentile(&ms, 0.5),
        percentile(&ms, 0.99),
        ms.last().copied().unwrap_or(0.0),
        count as f64 / wall
    );
    Ok(())
}

async fn reads(base: &str, seconds: f64, concurrency: usize) -> Result<()> {
    let client = reqwest::Client::new();
    let listed: Value = client.get(format!("{base}/api/heaps?limit=1")).send().await?.json().await?;
    let id = listed["heaps"][0]["id"].as_str().context("no heap to read: submit first")?.to_string();
    let until = Instant::now() + Duration::from_secs_f64(seconds.min(PHASE_LIMIT.as_secs_f64()));
    let tasks: Vec<_> = (0..concurrency)
        .map(|_| {
            let (client, url) = (client.clone(), format!("{base}/api/heaps/{id}"));
            tokio::spawn(async move {
                let mut n = 0u64;
                while Instant::now() < until {
                    let r = client.get(&url).send().await?;
                    if !r.status().is_success() {
                        bail!("{url}: {}", r.status());
                    }
                    r.bytes().await?;
                    n += 1;
                }
                Ok::<u64, anyhow::Error>(n)
            })
        })
        .collect();
    let mut total = 0;
    for t in tasks {
        total += t.await??;
    }
    println!("reads: {:.0} status reads/s ({concurrency} clients, {seconds} s)", total as f64 / seconds);
    Ok(())
}

async fn drain(base: &str, count: usize, dirs: &[PathBuf]) -> Result<()> {
    let sets: Vec<_> = dirs.iter().map(|d| photos_in(d)).collect::<Result<_>>()?;
    if sets.is_empty() {
        bail!("no photo folders");
    }
    let client = reqwest::Client::new();
    let start = Instant::now();
    let mut ids = Vec::new();
    for k in 0..count {
        ids.push(submit_one(&client, base, &sets[k % sets.len()], &format!("drain-{k:05}")).await?);
    }
    let mut finished: Vec<Value> = Vec::new();
    while finished.len() < ids.len() {
        if start.elapsed() > PHASE_LIMIT {
            bail!("{} of {} heaps finished in {PHASE_LIMIT:?}", finished.len(), ids.len());
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        finished.clear();
        for id in &ids {
            let v: Value = client.get(format!("{base}/api/heaps/{id}")).send().await?.json().await?;
            if v["state"] == "done" || v["state"] == "failed" {
                finished.push(v);
            }
        }
    }
    let done = finished.iter().filter(|v| v["state"] == "done").count();
    let once = finished.iter().filter(|v| v["attempts"] == 1).count();
    println!(
        "drain: {count} heaps in {:.1} s: {done} done, {} failed, {once} on their first attempt",
        start.elapsed().as_secs_f64(),
        count - done
    );
    for v in &finished {
        println!("heap {} {} attempts {}", v["id"].as_str().unwrap_or(""), v["state"], v["attempts"]);
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: load submit BASE DIR COUNT | load reads BASE SECONDS CONCURRENCY | load drain BASE COUNT DIR...";
    match args.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["submit", base, dir, count] => submit(&base_url(base)?, Path::new(dir), count.parse()?).await,
        ["reads", base, seconds, conc] => reads(&base_url(base)?, seconds.parse()?, conc.parse()?).await,
        ["drain", base, count, dirs @ ..] => {
            let dirs: Vec<PathBuf> = dirs.iter().map(PathBuf::from).collect();
            drain(&base_url(base)?, count.parse()?, &dirs).await
        }
        _ => bail!("{usage}"),
    }
}
