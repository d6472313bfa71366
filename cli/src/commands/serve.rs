//! `heapscan serve` (the upload service with its workers), `heapscan serve token create`, and `heapscan worker`
//! (a worker process on a shared database and data folder). The library is `heapscan_serve`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use heapscan_pipelines::store::Store;
use heapscan_serve::options::database_url;
use heapscan_serve::{Limits, ServeOptions, WorkerOptions};

use super::dense::DenseSettings;

/// How the workers measure and lease.
#[derive(Args, Clone)]
pub struct WorkerSettings {
    /// Seconds a claimed heap stays a worker's without renewal; a dead worker's heap is taken again after it.
    #[arg(long, default_value_t = 60.0, value_parser = super::f64_in(0.3, 86_400.0))]
    lease: f64,
    /// Attempts at one heap before it fails for good (only faults that may pass are retried).
    #[arg(long, default_value_t = 3)]
    max_attempts: i64,
    /// Seconds between an idle worker's looks at the queue.
    #[arg(long, default_value_t = 1.0, value_parser = super::f64_in(0.01, 600.0))]
    poll: f64,
    /// Side (m) of the printed marker when a submission gives none.
    #[arg(long)]
    marker_size: Option<f64>,
    /// Bootstrap rounds of the ground fit for each heap's interval.
    #[arg(long, default_value_t = heapscan_pipelines::volume::VolumeOptions::default().bootstrap)]
    bootstrap: usize,
    #[command(flatten)]
    dense: DenseSettings,
}

impl WorkerSettings {
    fn options(&self) -> WorkerOptions {
        let mut o = WorkerOptions {
            lease: Duration::from_secs_f64(self.lease),
            max_attempts: self.max_attempts,
            poll: Duration::from_secs_f64(self.poll),
            ..WorkerOptions::default()
        };
        o.volume.marker_size_m = self.marker_size;
        o.volume.bootstrap = self.bootstrap;
        o.volume.dense = self.dense.options();
        o
    }
}

/// Arguments of `heapscan serve`.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct ServeArgs {
    #[command(subcommand)]
    command: Option<ServeCommand>,
    /// Data folder: uploads/, results/ and the default database heapscan.sqlite.
    #[arg(long, required = true)]
    data: Option<PathBuf>,
    /// Database URL (default: sqlite://DATA/heapscan.sqlite; postgres://user:pass@host/db when workers on
    /// several machines share it).
    #[arg(long)]
    database: Option<String>,
    /// Address to listen on (loopback by default; port 0 picks a free one, printed at start).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// Workers in this process (0: only `heapscan worker` processes measure).
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Most photos in one submission.
    #[arg(long, default_value_t = Limits::default().max_photos)]
    max_photos: usize,
    /// Most megabytes in one photo.
    #[arg(long, default_value_t = 25.0, value_parser = super::f64_in(0.001, 4096.0))]
    max_photo_mb: f64,
    /// Most megabytes in one request.
    #[arg(long, default_value_t = 200.0, value_parser = super::f64_in(0.001, 4096.0))]
    max_request_mb: f64,
    /// Submissions per minute from one client address, once its burst is spent.
    #[arg(long, default_value_t = Limits::default().submissions_per_minute)]
    submissions_per_minute: u32,
    /// Submissions one client address may send at once.
    #[arg(long, default_value_t = Limits::default().submission_burst)]
    submission_burst: u32,
    /// Seconds one request may take, its upload included.
    #[arg(long, default_value_t = 120.0, value_parser = super::f64_in(1.0, 86_400.0))]
    request_timeout: f64,
    #[command(flatten)]
    worker: WorkerSettings,
}

#[derive(Subcommand)]
enum ServeCommand {
    /// Bearer tokens for deleting, re-running and reading citizens' photos.
    Token {
        #[command(subcommand)]
        command: TokenCommand,
    },
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Make a token, store its hash, print the token (shown this once).
    Create(TokenArgs),
}

/// Arguments of `heapscan serve token create`.
#[derive(Args)]
struct TokenArgs {
    /// The service's data folder (for its default database).
    #[arg(long)]
    data: PathBuf,
    /// The database URL, when not the data folder's SQLite file.
    #[arg(long)]
    database: Option<String>,
    /// Who or what the token is for (kept beside its hash, shown in logs).
    #[arg(long)]
    label: String,
}

/// Arguments of `heapscan worker`.
#[derive(Args)]
pub struct WorkerArgs {
    /// The service's database URL (sqlite://… on a shared disk, or postgres://…).
    #[arg(long)]
    database: String,
    /// The service's data folder, as this machine sees it.
    #[arg(long)]
    data: PathBuf,
    #[command(flatten)]
    worker: WorkerSettings,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")
}

/// Runs `heapscan serve`.
pub fn run(args: &ServeArgs, json: bool) -> Result<()> {
    if let Some(ServeCommand::Token { command: TokenCommand::Create(t) }) = &args.command {
        return create_token(t, json);
    }
    let data = args.data.clone().context("--data is required")?;
    let mb = |m: f64| (m * 1024.0 * 1024.0) as usize;
    let options = ServeOptions {
        data,
        database: args.database.clone(),
        listen: args.listen,
        workers: args.workers,
        limits: Limits {
            max_photos: args.max_photos,
            max_photo_bytes: mb(args.max_photo_mb),
            max_request_bytes: mb(args.max_request_mb),
            submissions_per_minute: args.submissions_per_minute,
            submission_burst: args.submission_burst,
            request_timeout: Duration::from_secs_f64(args.request_timeout),
            ..Limits::default()
        },
        worker: args.worker.options(),
    };
    options.validate()?;
    heapscan_serve::init_logging();
    runtime()?.block_on(heapscan_serve::serve(options))?;
    Ok(())
}

fn create_token(t: &TokenArgs, json: bool) -> Result<()> {
    let url = database_url(t.database.as_deref(), &t.data)?;
    if t.database.is_none() {
        heapscan_serve::prepare_data(&t.data)?;
    }
    let token = runtime()?.block_on(async {
        let store = Store::open(&url).await?;
        let token = heapscan_serve::auth::create_token(&store, &t.label).await;
        store.close().await;
        token
    })?;
    if json {
        #[derive(serde::Serialize)]
        struct Created<'a> {
            token: &'a str,
            label: &'a str,
        }
        outln!("{}", serde_json::to_string(&Created { token: &token, label: &t.label })?);
    } else {
        outln!("{token}");
        eprintln!("token for {:?} stored (hashed); it is not shown again", t.label);
    }
    Ok(())
}

/// Runs `heapscan worker`.
pub fn worker(args: &WorkerArgs, _json: bool) -> Result<()> {
    let options = args.worker.options();
    options.validate()?;
    heapscan_serve::init_logging();
    runtime()?.block_on(heapscan_serve::run_worker(&args.database, &args.data, options))?;
    Ok(())
}
