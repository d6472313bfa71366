//! A worker: claims queued heaps from the database, measures each with the volume pipeline off the async
//! threads, renews its lease with the stage it is in, and records the result or the reason it failed. Many
//! workers, in one process (`serve --workers N`) or in many (`heapscan worker`) on machines that share the
//! database and the data folder, each take a heap no other holds.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use heapscan_pipelines::progress::Progress;
use heapscan_pipelines::store::queue::{Claim, Retry};
use heapscan_pipelines::store::{HeapFigures, Store};
use heapscan_pipelines::volume::{VolumeOptions, measure_heap};
use tokio::sync::{Notify, watch};

use crate::metrics::Metrics;
use crate::options::WorkerOptions;
use crate::upload::SubmitOptions;

/// What a worker runs with.
#[derive(Clone)]
pub struct Worker {
    /// The database.
    pub store: Store,
    /// The data folder (photos under `uploads/`, results under `results/`).
    pub data: PathBuf,
    /// Its settings.
    pub options: WorkerOptions,
    /// Its name in the leases it takes (unique among the workers of one database).
    pub name: String,
    /// Woken by a submission in the same process, so that it need not wait for its next poll.
    pub wake: Arc<Notify>,
    /// Where it counts what it did.
    pub metrics: Option<Arc<Metrics>>,
}

/// A unique worker name: host, process and index.
pub fn worker_name(index: usize) -> String {
    let host = std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
    let host = if host.is_empty() { "host".to_string() } else { host };
    format!("{host}:{}:{index}:{}", std::process::id(), &uuid::Uuid::new_v4().simple().to_string()[..8])
}

/// The stage and fraction a measurement is at, as its progress reports them.
#[derive(Default)]
struct StageProgress {
    now: Mutex<(String, f64, Option<u64>)>,
}

impl StageProgress {
    fn get(&self) -> (String, f64) {
        let g = self.now.lock().unwrap_or_else(|e| e.into_inner());
        (g.0.clone(), g.1)
    }
}

impl Progress for StageProgress {
    fn begin(&self, what: &str, total: Option<u64>) {
        *self.now.lock().unwrap_or_else(|e| e.into_inner()) = (what.to_string(), 0.0, total);
    }

    fn advance(&self, done: u64) {
        let mut g = self.now.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(total) = g.2.filter(|&t| t > 0) {
            g.1 = (done as f64 / total as f64).clamp(0.0, 1.0);
        }
    }
}

/// How an attempt ended.
enum Outcome {
    Measured(HeapFigures),
    Failed { error: String, advice: Option<String>, retry: Retry },
}

/// Whether a pipeline error is the input's (fail now) or may pass (try again).
fn classify(e: &heapscan_pipelines::Error) -> (Option<String>, Retry) {
    use heapscan_pipelines::Error as E;
    match e {
        E::WeakCapture { capture, .. } => (Some(capture.advice().to_string()), Retry::Never),
        E::NoMetricScale { advice, .. } => (Some(advice.clone()), Retry::Never),
        E::Io { .. } | E::Database { .. } => (None, Retry::WhileAttemptsRemain),
        _ => (None, Retry::Never),
    }
}

/// The data folder's path relative names, shown in errors instead of the server's own paths.
fn relative_error(e: &heapscan_pipelines::Error, data: &Path) -> String {
    let text = e.to_string();
    let prefix = format!("{}/", data.display());
    text.replace(&prefix, "")
}

impl Worker {
    /// Measures heaps until `shutdown` says so; a heap in hand when it does is given back to the queue.
    /// Database errors are logged and waited out: the worker goes on when the database is back.
    pub async fn run(self, mut shutdown: watch::Receiver<bool>) {
        tracing::info!(worker = %self.name, "worker started");
        loop {
            if *shutdown.borrow() {
                break;
            }
            let claimed = async {
                self.store.fail_exhausted(self.options.max_attempts).await?;
                self.store.claim(&self.name, self.options.lease, self.options.max_attempts).await
            }
            .await;
            match claimed {
                Ok(Some(claim)) => {
                    if !self.attempt(claim, &mut shutdown).await {
                        break;
                    }
                }
                Ok(None) => {
                    tokio::select! {
                        _ = tokio::time::sleep(self.options.poll) => {}
                        _ = self.wake.notified() => {}
                        _ = shutdown.changed() => {}
                    }
                }
                Err(e) => {
                    tracing::warn!(worker = %self.name, error = %e, "cannot reach the queue; waiting");
                    tokio::select! {
                        _ = tokio::time::sleep(self.options.poll.max(std::time::Duration::from_secs(1))) => {}
                        _ = shutdown.changed() => {}
                    }
                }
            }
        }
        tracing::info!(worker = %self.name, "worker stopped");
    }

    /// One attempt at a claimed heap; `false` when the worker was told to stop during it.
    async fn attempt(&self, claim: Claim, shutdown: &mut watch::Receiver<bool>) -> bool {
        let id = claim.id.clone();
        tracing::info!(worker = %self.name, heap = %id, attempt = claim.attempt, "measuring");
        let progress = Arc::new(StageProgress::default());
        // A folder of this attempt's own: an abandoned attempt's thread may still be writing into its folder.
        let result_rel =
            format!("results/{id}/{}-{}", claim.attempt, &uuid::Uuid::new_v4().simple().to_string()[..8]);
        let result_dir = self.data.join(&result_rel);
        let task = {
            let (progress, data, base, claim) =
                (progress.clone(), self.data.clone(), self.options.volume.clone(), claim.clone());
            let result_dir = result_dir.clone();
            tokio::task::spawn_blocking(move || measure(&claim, &data, &base, &result_dir, &*progress))
        };
        tokio::pin!(task);
        let renew_every = self.options.lease / 3;
        let outcome = loop {
            tokio::select! {
                joined = &mut task => {
                    break match joined {
                        Ok(outcome) => outcome,
                        Err(e) => Outcome::Failed {
                            error: format!("internal error: the measurement stopped ({e})"),
                            advice: None,
                            retry: Retry::WhileAttemptsRemain,
                        },
                    };
                }
                _ = tokio::time::sleep(renew_every) => {
                    let (stage, fraction) = progress.get();
                    match self.store.renew(&id, &self.name, self.options.lease, &stage, fraction).await {
                        Ok(true) => {}
                        Ok(false) => tracing::warn!(worker = %self.name, heap = %id, "lease lost"),
                        Err(e) => tracing::warn!(worker = %self.name, heap = %id, error = %e, "cannot renew"),
                    }
                }
                _ = shutdown.changed() => {
                    // The measurement thread cannot be interrupted; the heap goes back to the queue, and
                    // its half-made result folder is never recorded.
                    match self.store.release(&id, &self.name).await {
                        Ok(_) => tracing::info!(worker = %self.name, heap = %id, "given back to the queue"),
                        Err(e) => tracing::warn!(worker = %self.name, heap = %id, error = %e, "lease left to lapse"),
                    }
                    return false;
                }
            }
        };
        self.finish(&claim, outcome, &result_rel, &result_dir).await;
        true
    }

    async fn finish(&self, claim: &Claim, outcome: Outcome, result_rel: &str, result_dir: &Path) {
        let id = &claim.id;
        let recorded = match &outcome {
            Outcome::Measured(figures) => self.store.complete(id, &self.name, figures, result_rel).await,
            Outcome::Failed { error, advice, retry } => self
                .store
                .fail(id, &self.name, error, advice.as_deref(), *retry, self.options.max_attempts)
                .await
                .map(|s| s.is_some()),
        };
        match (&outcome, recorded) {
            (Outcome::Measured(f), Ok(true)) => {
                tracing::info!(worker = %self.name, heap = %id, volume_m3 = f.volume_m3, "measured");
                if let Some(m) = &self.metrics {
                    m.measured.inc();
                }
            }
            (Outcome::Failed { error, .. }, Ok(true)) => {
                tracing::info!(worker = %self.name, heap = %id, error = %error, "failed");
                if let Some(m) = &self.metrics {
                    m.failed.inc();
                }
            }
            (_, Ok(false)) => {
                // Another worker holds the heap now (this one stalled past its lease); its work stands.
                tracing::warn!(worker = %self.name, heap = %id, "lease lost before recording: result dropped");
                let _ = std::fs::remove_dir_all(result_dir);
            }
            (_, Err(e)) => {
                // The lease will lapse and another attempt will be made.
                tracing::warn!(worker = %self.name, heap = %id, error = %e, "cannot record the result");
            }
        }
    }
}

/// The measurement itself, on a blocking thread.
fn measure(
    claim: &Claim,
    data: &Path,
    base: &VolumeOptions,
    result_dir: &Path,
    progress: &dyn Progress,
) -> Outcome {
    let options: SubmitOptions = match serde_json::from_str(&claim.options_json) {
        Ok(o) => o,
        Err(e) => {
            return Outcome::Failed {
                error: format!("the heap's stored options are unreadable: {e}"),
                advice: None,
                retry: Retry::Never,
            };
        }
    };
    let volume = VolumeOptions {
        marker_size_m: options.marker_size_m.or(base.marker_size_m),
        objects: options.object.map_or_else(|| base.objects.clone(), |o| vec![o]),
        ..base.clone()
    };
    let images = data.join(&claim.images);
    let measured = measure_heap(&images, &volume, progress).and_then(|mut m| {
        m.report.id = claim.id.clone();
        m.write(result_dir)?;
        Ok(HeapFigures::from(&m.report))
    });
    match measured {
        Ok(f) => Outcome::Measured(f),
        Err(e) => {
            let (advice, retry) = classify(&e);
            Outcome::Failed { error: relative_error(&e, data), advice, retry }
        }
    }
}
