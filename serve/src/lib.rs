//! # heapscan-serve
//!
//! The garbage paper's back end: citizens upload the photos of a heap over HTTP, a durable queue in the
//! database hands each heap to a worker, the volume pipeline measures it, and the city reads a data set of
//! heaps tagged with volumes (JSON, CSV, GeoJSON). The database is an embedded SQLite file by default and
//! PostgreSQL by URL, with one schema ([`heapscan_pipelines::store`]) that `heapscan volume --batch` writes too.
//!
//! - [`Server`]: the HTTP API ([`api`]) on axum, with `N` workers in the same process.
//! - [`worker::Worker`]: claims, measures, renews its lease, records; also run alone (`heapscan worker`) on
//!   other machines sharing the database and the data folder.
//! - [`auth`]: bearer tokens for deleting, re-running and reading citizens' photos, stored hashed.
//!
//! Data folder: `heapscan.sqlite` (the default database), `uploads/<id>/photo_NN.jpg` (photos as checked),
//! `results/<id>/<attempt>/` (report.json, sheet.png, mesh.ply, cloud.ply, dense.ply, sparse/).
//!
//! ```no_run
//! # async fn run() -> heapscan_serve::Result<()> {
//! use heapscan_serve::{ServeOptions, Server};
//!
//! let mut options = ServeOptions::new("/var/lib/heapscan");
//! options.listen = "127.0.0.1:0".parse().unwrap();
//! let server = Server::start(options).await?;
//! println!("listening on http://{}", server.addr());
//! server.stop().await;
//! # Ok(()) }
//! ```

pub mod api;
pub mod auth;
mod error;
pub mod live;
pub mod metrics;
pub mod options;
pub mod upload;
pub mod worker;

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

pub use error::{Error, Result};
use heapscan_pipelines::store::Store;
pub use options::{Limits, ServeOptions, WorkerOptions};
use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;

use crate::api::AppState;
use crate::metrics::Metrics;
use crate::worker::{Worker, worker_name};

/// Makes the data folder's subfolders.
///
/// # Errors
/// When they cannot be made.
pub fn prepare_data(data: &Path) -> Result<()> {
    for sub in ["uploads", "results"] {
        let dir = data.join(sub);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    }
    Ok(())
}

/// A running service: the listener and its in-process workers.
pub struct Server {
    addr: SocketAddr,
    store: Store,
    shutdown: watch::Sender<bool>,
    http: JoinHandle<()>,
    workers: Vec<JoinHandle<()>>,
}

impl Server {
    /// Checks the options, opens (migrating) the database, binds the address and starts serving and the
    /// workers.
    ///
    /// # Errors
    /// Invalid options, a data folder or database that cannot be used, an address that cannot be bound.
    pub async fn start(options: ServeOptions) -> Result<Server> {
        options.validate()?;
        prepare_data(&options.data)?;
        let store = Store::open(&options.database_url()?).await?;
        let listener = tokio::net::TcpListener::bind(options.listen)
            .await
            .map_err(|e| Error::Listen { addr: options.listen, source: e })?;
        let addr = listener.local_addr().map_err(|e| Error::Listen { addr: options.listen, source: e })?;
        let (shutdown, watch_rx) = watch::channel(false);
        let metrics = Arc::new(Metrics::new());
        let wake = Arc::new(Notify::new());
        let state = Arc::new(AppState::new(
            store.clone(),
            options.data.clone(),
            options.limits.clone(),
            metrics.clone(),
            wake.clone(),
        ));
        let app = api::router(state).into_make_service_with_connect_info::<SocketAddr>();
        let mut stop = watch_rx.clone();
        let http = tokio::spawn(async move {
            let served = axum::serve(listener, app)
                .with_graceful_shutdown(async move {
                    let _ = stop.wait_for(|s| *s).await;
                })
                .await;
            if let Err(e) = served {
                tracing::error!(error = %e, "the server stopped");
            }
        });
        let workers = (0..options.workers)
            .map(|k| {
                let w = Worker {
                    store: store.clone(),
                    data: options.data.clone(),
                    options: options.worker.clone(),
                    name: worker_name(k),
                    wake: wake.clone(),
                    metrics: Some(metrics.clone()),
                };
                tokio::spawn(w.run(watch_rx.clone()))
            })
            .collect();
        tracing::info!(%addr, database = store.location(), workers = options.workers, "listening");
        Ok(Server { addr, store, shutdown, http, workers })
    }

    /// The address it listens on (the port chosen when 0 was asked).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The database.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Stops in good order: no new connections, requests in flight answered, heaps in hand given back to the
    /// queue.
    pub async fn stop(self) {
        let _ = self.shutdown.send(true);
        for w in self.workers {
            let _ = w.await;
        }
        let _ = self.http.await;
        self.store.close().await;
    }
}

/// Runs until Ctrl-C or SIGTERM, then stops in good order.
///
/// # Errors
/// As [`Server::start`].
pub async fn serve(options: ServeOptions) -> Result<()> {
    let server = Server::start(options).await?;
    eprintln!("heapscan serve: listening on http://{} (Ctrl-C stops)", server.addr());
    shutdown_signal().await;
    eprintln!("heapscan serve: stopping");
    server.stop().await;
    Ok(())
}

/// Runs one worker process until Ctrl-C or SIGTERM.
///
/// # Errors
/// Invalid options; a database that cannot be opened.
pub async fn run_worker(database: &str, data: &Path, options: WorkerOptions) -> Result<()> {
    options.validate()?;
    prepare_data(data)?;
    let store = Store::open(database).await?;
    let (tx, rx) = watch::channel(false);
    let worker = Worker {
        store: store.clone(),
        data: data.to_path_buf(),
        options,
        name: worker_name(0),
        wake: Arc::new(Notify::new()),
        metrics: None,
    };
    eprintln!("heapscan worker {}: waiting for heaps in {} (Ctrl-C stops)", worker.name, store.location());
    let task = tokio::spawn(worker.run(rx));
    shutdown_signal().await;
    let _ = tx.send(true);
    let _ = task.await;
    store.close().await;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => {
                let _ = ctrl_c.await;
                return;
            }
        };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

/// Logs as JSON lines on stderr (`RUST_LOG` filters; `info` by default), once per process.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=info,sqlx=warn"));
    let _ = tracing_subscriber::fmt().json().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}
