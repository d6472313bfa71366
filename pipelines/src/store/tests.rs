//! The store on SQLite always, and on PostgreSQL when `HEAPSCAN_TEST_POSTGRES` names a server
//! (`postgres://user:pass@127.0.0.1/postgres`, a user who may create databases: `ci/with-services.sh` sets it).

use std::time::Duration;

use super::queue::{NewHeap, Retry, Submitted};
use super::*;

/// The environment variable with the PostgreSQL server's admin URL.
const POSTGRES_ENV: &str = "HEAPSCAN_TEST_POSTGRES";

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
}

/// A fresh store on each backend that is available: SQLite in `dir`, and a new PostgreSQL database.
async fn stores(dir: &Path, tag: &str) -> Vec<Store> {
    let mut out = vec![Store::open_sqlite(&dir.join(format!("{tag}.sqlite"))).await.unwrap()];
    match std::env::var(POSTGRES_ENV) {
        Ok(admin) => {
            let name = format!("hs_{tag}_{}", uuid::Uuid::new_v4().simple());
            let url = create_postgres_database(&admin, &name).await.unwrap();
            out.push(Store::open(&url).await.unwrap());
        }
        Err(_) => eprintln!("{POSTGRES_ENV} not set: the PostgreSQL half of this test is skipped"),
    }
    out
}

fn figures(volume_m3: f64, lat_deg: f64, lon_deg: f64) -> HeapFigures {
    HeapFigures {
        lat_deg: Some(lat_deg),
        lon_deg: Some(lon_deg),
        volume_m3,
        volume_low_m3: volume_m3 * 0.9,
        volume_high_m3: volume_m3 * 1.1,
        scale_source: "gps".into(),
        photos: "8/8".into(),
        seconds: 12.5,
        advice: None,
    }
}

fn upload(id: &str, key: Option<&str>) -> NewHeap {
    NewHeap {
        id: id.into(),
        images: format!("uploads/{id}"),
        idempotency_key: key.map(str::to_string),
        options_json: "{}".into(),
        photo_count: 8,
        position: None,
    }
}

const LEASE: Duration = Duration::from_secs(60);
const MAX_ATTEMPTS: i64 = 3;

#[test]
fn migrations_apply_once_and_foreign_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    runtime().block_on(async {
        let path = dir.path().join("h.sqlite");
        let s = Store::open_sqlite(&path).await.unwrap();
        s.record_batch_failure("a", "/photos/a", "no photos").await.unwrap();
        s.close().await;
        // Opening again keeps the rows (the migration is not run twice).
        let s = Store::open_sqlite(&path).await.unwrap();
        assert_eq!(s.get("a").await.unwrap().unwrap().state, HeapState::Failed);
        assert_eq!(s.backend(), Backend::Sqlite);
        // Text is not a database; a pre-migration heaps table is named as such.
        std::fs::write(dir.path().join("text.sqlite"), b"this is not sqlite at all, just text....").unwrap();
        let e = Store::open_sqlite(&dir.path().join("text.sqlite")).await.unwrap_err().to_string();
        assert!(e.contains("text.sqlite"), "{e}");
        let old = dir.path().join("old.sqlite");
        let s = Store::open_sqlite(&dir.path().join("scratch.sqlite")).await.unwrap();
        sqlx::query(&format!("VACUUM INTO '{}'", old.display())).execute(s.pool()).await.unwrap();
        drop(s);
        let o = Store::open(&sqlite_url(&old).unwrap()).await.unwrap();
        sqlx::query("DROP TABLE _sqlx_migrations").execute(o.pool()).await.unwrap();
        o.close().await;
        let e = Store::open_sqlite(&old).await.unwrap_err().to_string();
        assert!(e.contains("old.sqlite") && e.contains("older"), "{e}");
        assert!(Store::open("mysql://x").await.unwrap_err().to_string().contains("--database"));
        // A file name a URL would misread still names that file.
        let odd = dir.path().join("heaps 100% #1?.sqlite");
        Store::open_sqlite(&odd).await.unwrap().close().await;
        assert!(odd.exists());
    });
}

#[test]
fn passwords_are_not_shown() {
    assert_eq!(redact("postgres://hs:secret@db:5432/heaps"), "postgres://hs:***@db:5432/heaps");
    assert_eq!(redact("postgres://hs@db/heaps"), "postgres://hs@db/heaps");
    assert_eq!(redact("sqlite:///data/heaps.sqlite"), "sqlite:///data/heaps.sqlite");
}

#[test]
fn rows_filter_by_box_time_and_state_newest_first() {
    let dir = tempfile::tempdir().unwrap();
    runtime().block_on(async {
        for s in stores(dir.path(), "list").await {
            // Three uploads, measured at three places; one left queued.
            for (k, (id, lat, lon)) in
                [("a", 35.0, 139.0), ("b", 35.5, 139.5), ("c", -33.9, 18.4)].iter().enumerate()
            {
                assert_eq!(s.submit(&upload(id, None)).await.unwrap(), Submitted::Created);
                let c = s.claim("w", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
                assert_eq!(c.id, *id, "claims go oldest first");
                assert!(s.complete(id, "w", &figures(k as f64 + 1.0, *lat, *lon), id).await.unwrap());
                tokio::time::sleep(Duration::from_millis(3)).await;
            }
            s.submit(&upload("d", None)).await.unwrap();
            let ids = |rows: Vec<HeapRow>| rows.into_iter().map(|r| r.id).collect::<Vec<_>>();
            assert_eq!(ids(s.list(&ListFilter::default()).await.unwrap()), ["d", "c", "b", "a"]);
            let japan = ListFilter { bbox: Some([138.0, 34.0, 140.0, 36.0]), ..ListFilter::default() };
            assert_eq!(ids(s.list(&japan).await.unwrap()), ["b", "a"]);
            let done = ListFilter {
                state: Some(HeapState::Done),
                limit: Some(2),
                offset: 1,
                ..ListFilter::default()
            };
            assert_eq!(ids(s.list(&done).await.unwrap()), ["b", "a"]);
            let b = s.get("b").await.unwrap().unwrap();
            let since = ListFilter { since_ms: Some(b.created_ms), ..ListFilter::default() };
            assert_eq!(ids(s.list(&since).await.unwrap()), ["d", "c", "b"]);
            let until = ListFilter { until_ms: Some(b.created_ms), ..ListFilter::default() };
            assert_eq!(ids(s.list(&until).await.unwrap()), ["a"]);
            assert_eq!(b.volume_m3, Some(2.0));
            assert_eq!(b.volume_low_m3, Some(1.8));
            assert_eq!((b.lat_deg, b.lon_deg), (Some(35.5), Some(139.5)));
            assert_eq!(b.result.as_deref(), Some("b"));
            let counts = s.counts().await.unwrap();
            assert_eq!((counts.queued, counts.done), (1, 3));
        }
    });
}

#[test]
fn queue_leases_retries_and_owners() {
    let dir = tempfile::tempdir().unwrap();
    runtime().block_on(async {
        for s in stores(dir.path(), "queue").await {
            // The same idempotency key is the same heap.
            assert_eq!(s.submit(&upload("h1", Some("k-1"))).await.unwrap(), Submitted::Created);
            assert_eq!(s.submit(&upload("h2", Some("k-1"))).await.unwrap(), Submitted::Existing("h1".into()));
            assert!(s.get("h2").await.unwrap().is_none());

            // A lease that lapses is taken by another worker; the first can no longer touch the heap.
            let short = Duration::from_millis(30);
            let c = s.claim("w1", short, MAX_ATTEMPTS).await.unwrap().unwrap();
            assert_eq!((c.id.as_str(), c.attempt), ("h1", 1));
            assert!(s.claim("w2", LEASE, MAX_ATTEMPTS).await.unwrap().is_none(), "leased");
            assert!(s.renew("h1", "w1", short, "dense stereo", 0.5).await.unwrap());
            let r = s.get("h1").await.unwrap().unwrap();
            assert_eq!(
                (r.state, r.stage.as_deref(), r.progress),
                (HeapState::Running, Some("dense stereo"), Some(0.5))
            );
            tokio::time::sleep(Duration::from_millis(60)).await;
            let c2 = s.claim("w2", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
            assert_eq!((c2.id.as_str(), c2.attempt), ("h1", 2));
            assert!(!s.renew("h1", "w1", LEASE, "surface", 0.9).await.unwrap());
            assert!(!s.complete("h1", "w1", &figures(1.0, 0.0, 0.0), "h1/1").await.unwrap());
            assert_eq!(s.fail("h1", "w1", "late", None, Retry::Never, MAX_ATTEMPTS).await.unwrap(), None);
            assert!(s.complete("h1", "w2", &figures(4.0, 0.0, 0.0), "h1/2").await.unwrap());
            let r = s.get("h1").await.unwrap().unwrap();
            assert_eq!(
                (r.state, r.volume_m3, r.result.as_deref()),
                (HeapState::Done, Some(4.0), Some("h1/2"))
            );

            // A passing fault is retried until the attempts run out; the reason stays.
            s.submit(&upload("h3", None)).await.unwrap();
            for attempt in 1..=MAX_ATTEMPTS {
                let c = s.claim("w1", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
                assert_eq!((c.id.as_str(), c.attempt), ("h3", attempt));
                let state = s.fail("h3", "w1", "disk full", None, Retry::WhileAttemptsRemain, MAX_ATTEMPTS);
                let want = if attempt < MAX_ATTEMPTS { HeapState::Queued } else { HeapState::Failed };
                assert_eq!(state.await.unwrap(), Some(want));
            }
            assert!(s.claim("w1", LEASE, MAX_ATTEMPTS).await.unwrap().is_none());
            assert_eq!(s.get("h3").await.unwrap().unwrap().error.as_deref(), Some("disk full"));

            // The input's fault fails at once, with its advice; a re-run starts the count again.
            s.submit(&upload("h4", None)).await.unwrap();
            s.claim("w1", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
            let state = s.fail("h4", "w1", "weak capture", Some("retake"), Retry::Never, MAX_ATTEMPTS).await;
            assert_eq!(state.unwrap(), Some(HeapState::Failed));
            assert_eq!(s.get("h4").await.unwrap().unwrap().advice.as_deref(), Some("retake"));
            assert!(s.requeue("h4").await.unwrap());
            assert!(!s.requeue("h4").await.unwrap(), "already queued");
            assert_eq!(s.claim("w1", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap().attempt, 1);

            // A worker that dies on its last attempt: the heap fails once its lease lapses.
            s.submit(&upload("h5", None)).await.unwrap();
            for _ in 0..MAX_ATTEMPTS {
                s.claim("dies", short, MAX_ATTEMPTS).await.unwrap().unwrap();
                tokio::time::sleep(Duration::from_millis(40)).await;
            }
            assert!(s.claim("w1", LEASE, MAX_ATTEMPTS).await.unwrap().is_none());
            assert_eq!(s.fail_exhausted(MAX_ATTEMPTS).await.unwrap(), 1);
            assert_eq!(s.get("h5").await.unwrap().unwrap().state, HeapState::Failed);

            assert!(s.delete("h5").await.unwrap());
            assert!(!s.delete("h5").await.unwrap());
            s.add_token("abc", "city staff").await.unwrap();
            assert_eq!(s.token_label("abc").await.unwrap().as_deref(), Some("city staff"));
            assert_eq!(s.token_label("abd").await.unwrap(), None);
        }
    });
}

#[test]
fn exports_open_as_csv_and_geojson() {
    let dir = tempfile::tempdir().unwrap();
    let rows = runtime().block_on(async {
        let s = Store::open_sqlite(&dir.path().join("e.sqlite")).await.unwrap();
        s.submit(&upload("=cmd|' /C calc'!A0", None)).await.unwrap();
        s.submit(&upload("b", None)).await.unwrap();
        let c = s.claim("w", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
        s.fail(&c.id, "w", "-2+3", None, Retry::Never, MAX_ATTEMPTS).await.unwrap();
        let c = s.claim("w", LEASE, MAX_ATTEMPTS).await.unwrap().unwrap();
        s.complete(&c.id, "w", &figures(3.25, 35.68, 139.76), "b").await.unwrap();
        s.all_by_id().await.unwrap()
    });
    let mut csv = Vec::new();
    export::write_csv(&rows, &mut csv).unwrap();
    let csv = String::from_utf8(csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "id,state,created,lat_deg,lon_deg,volume_m3,volume_low_m3,volume_high_m3,scale_source,photos,seconds,error,images"
    );
    assert!(lines[1].starts_with("'=cmd|' /C calc'!A0,failed,"), "{}", lines[1]);
    assert!(lines[1].contains(",'-2+3,"), "formula-like text is quoted: {}", lines[1]);
    assert!(lines[2].starts_with("b,done,20") && lines[2].contains(",35.68,139.76,3.25,"), "{}", lines[2]);
    let mut empty = Vec::new();
    export::write_csv(&[], &mut empty).unwrap();
    assert_eq!(String::from_utf8(empty).unwrap().trim(), lines[0]);

    let mut geo = Vec::new();
    export::write_geojson(&rows, &mut geo).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&geo).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    let f = &v["features"];
    assert!(f[0]["geometry"].is_null(), "not located yet");
    assert_eq!(f[1]["geometry"]["coordinates"], serde_json::json!([139.76, 35.68]), "longitude first");
    assert_eq!(f[1]["properties"]["volume_m3"], 3.25);
    assert_eq!(f[1]["properties"]["state"], "done");
    assert_eq!(export::rfc3339_ms(1_766_594_621_123), "2025-12-24T16:43:41.123Z");
}
