//! The service's durable job queue: an uploaded heap is a row in state `queued`; a worker claims the oldest
//! with a lease (a time until which it is the worker's alone), renews the lease as it reports progress, and
//! finishes the row as `done` or `failed`. A worker that dies stops renewing; once its lease lapses another
//! worker claims the row again, up to a bounded number of attempts. Every change of a leased row names its
//! owner, so a worker whose lease was taken from it cannot overwrite the new owner's work.
//!
//! On PostgreSQL the claim's inner `SELECT` locks with `FOR UPDATE SKIP LOCKED`, so workers on many machines
//! never wait on each other's rows; on SQLite each claim is one atomic `UPDATE … RETURNING`.

use std::time::Duration;

use sqlx::Row;

use super::{HeapFigures, HeapState, Origin, Store, now_ms};
use crate::Result;

/// A heap to queue.
#[derive(Debug, Clone)]
pub struct NewHeap {
    /// Its id (the server makes it).
    pub id: String,
    /// Its photo folder, relative to the data folder.
    pub images: String,
    /// The client's key for this submission: a second submission with the same key is the same heap.
    pub idempotency_key: Option<String>,
    /// The measurement options, as JSON.
    pub options_json: String,
    /// Photos stored.
    pub photo_count: i64,
    /// Its place until measured (the submitting device's), latitude and longitude in degrees.
    pub position: Option<(f64, f64)>,
}

/// What a submission did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Submitted {
    /// A new heap was queued.
    Created,
    /// The idempotency key was seen before: the heap with this id is that submission.
    Existing(String),
}

/// A heap a worker has claimed.
#[derive(Debug, Clone)]
pub struct Claim {
    /// Heap id.
    pub id: String,
    /// Its photo folder, relative to the data folder.
    pub images: String,
    /// The measurement options, as JSON.
    pub options_json: String,
    /// This claim's attempt, from 1.
    pub attempt: i64,
}

/// How a failed attempt ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retry {
    /// The input is at fault (a weak capture, no heap, a bad photo): the heap fails now.
    Never,
    /// The fault may pass (a full disk, a lost file): queued again while attempts remain.
    WhileAttemptsRemain,
}

fn lease_until(lease: Duration) -> i64 {
    now_ms().saturating_add(lease.as_millis() as i64)
}

impl Store {
    /// Queues a heap, unless its idempotency key was seen: then the earlier heap's id.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn submit(&self, heap: &NewHeap) -> Result<Submitted> {
        let now = now_ms();
        let inserted = sqlx::query(
            "INSERT INTO heaps (id, origin, images, idempotency_key, options, photo_count, state, attempts,
                 lat_deg, lon_deg, created_ms, updated_ms)
             VALUES ($1, $2, $3, $4, $5, $6, 'queued', 0, $8, $9, $7, $7)
             ON CONFLICT (idempotency_key) DO NOTHING",
        )
        .bind(&heap.id)
        .bind(Origin::Upload.name())
        .bind(&heap.images)
        .bind(heap.idempotency_key.as_deref())
        .bind(&heap.options_json)
        .bind(heap.photo_count)
        .bind(now)
        .bind(heap.position.map(|p| p.0))
        .bind(heap.position.map(|p| p.1))
        .execute(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        if inserted.rows_affected() == 1 {
            return Ok(Submitted::Created);
        }
        let row = sqlx::query("SELECT id FROM heaps WHERE idempotency_key = $1")
            .bind(heap.idempotency_key.as_deref())
            .fetch_one(self.pool())
            .await
            .map_err(|e| self.error(e))?;
        Ok(Submitted::Existing(row.try_get(0).map_err(|e| self.error(e))?))
    }

    /// The heap submitted with this idempotency key, if any.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn find_by_key(&self, key: &str) -> Result<Option<super::HeapRow>> {
        let sql = format!("SELECT {} FROM heaps WHERE idempotency_key = $1", super::ROW_COLUMNS);
        let row = sqlx::query(&sql).bind(key).fetch_optional(self.pool()).await.map_err(|e| self.error(e))?;
        row.as_ref().map(super::HeapRow::from_row).transpose().map_err(|e| self.error(e))
    }

    /// Claims the oldest queued heap, or a running one whose lease lapsed with attempts left, for `worker`
    /// until `lease` from now.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn claim(&self, worker: &str, lease: Duration, max_attempts: i64) -> Result<Option<Claim>> {
        let now = now_ms();
        let sql = format!(
            "UPDATE heaps SET state = 'running', lease_owner = $1, lease_until_ms = $2, attempts = attempts + 1,
                 stage = 'waiting', progress = 0, updated_ms = $3
             WHERE id = (SELECT id FROM heaps
                         WHERE origin = 'upload' AND attempts < $4
                           AND (state = 'queued' OR (state = 'running' AND lease_until_ms < $3))
                         ORDER BY created_ms, id LIMIT 1{lock})
             RETURNING id, images, options, attempts",
            lock = self.backend().lock_clause()
        );
        let row = sqlx::query(&sql)
            .bind(worker)
            .bind(lease_until(lease))
            .bind(now)
            .bind(max_attempts)
            .fetch_optional(self.pool())
            .await
            .map_err(|e| self.error(e))?;
        let Some(r) = row else { return Ok(None) };
        let get = |c: &str| r.try_get::<String, _>(c).map_err(|e| self.error(e));
        Ok(Some(Claim {
            id: get("id")?,
            images: get("images")?,
            options_json: get("options")?,
            attempt: r.try_get("attempts").map_err(|e| self.error(e))?,
        }))
    }

    /// Fails the running heaps whose lease lapsed after their last attempt (their workers died every time).
    /// Returns how many.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn fail_exhausted(&self, max_attempts: i64) -> Result<u64> {
        let now = now_ms();
        let done = sqlx::query(
            "UPDATE heaps SET state = 'failed', stage = NULL, lease_owner = NULL, lease_until_ms = NULL,
                 error = 'its worker stopped before finishing, on every attempt', updated_ms = $1
             WHERE origin = 'upload' AND state = 'running' AND lease_until_ms < $1 AND attempts >= $2",
        )
        .bind(now)
        .bind(max_attempts)
        .execute(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        Ok(done.rows_affected())
    }

    /// Renews `worker`'s lease on a heap and records its stage and progress. Returns `false` when the lease
    /// is no longer the worker's (it lapsed and another worker took the heap, or the heap was deleted).
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn renew(
        &self,
        id: &str,
        worker: &str,
        lease: Duration,
        stage: &str,
        progress: f64,
    ) -> Result<bool> {
        let done = sqlx::query(
            "UPDATE heaps SET lease_until_ms = $3, stage = $4, progress = $5, updated_ms = $6
             WHERE id = $1 AND state = 'running' AND lease_owner = $2",
        )
        .bind(id)
        .bind(worker)
        .bind(lease_until(lease))
        .bind(stage)
        .bind(progress)
        .bind(now_ms())
        .execute(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        Ok(done.rows_affected() == 1)
    }

    /// Marks `worker`'s heap measured, with its results in `result` (a folder relative to the data folder).
    /// Returns `false` when the lease was no longer the worker's: nothing was changed.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn complete(
        &self,
        id: &str,
        worker: &str,
        figures: &HeapFigures,
        result: &str,
    ) -> Result<bool> {
        self.set_results(id, figures, Some(result), Some(worker)).await
    }

    /// Ends `worker`'s attempt at a heap with `error`: failed, or queued again when `retry` allows and
    /// attempts remain. Returns the state the heap is in now, `None` when the lease was no longer the worker's.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn fail(
        &self,
        id: &str,
        worker: &str,
        error: &str,
        advice: Option<&str>,
        retry: Retry,
        max_attempts: i64,
    ) -> Result<Option<HeapState>> {
        let again = retry == Retry::WhileAttemptsRemain;
        let done = sqlx::query(
            "UPDATE heaps SET state = CASE WHEN $4 AND attempts < $5 THEN 'queued' ELSE 'failed' END,
                 stage = NULL, progress = NULL, lease_owner = NULL, lease_until_ms = NULL, error = $3,
                 advice = $6, updated_ms = $7
             WHERE id = $1 AND state = 'running' AND lease_owner = $2
             RETURNING state",
        )
        .bind(id)
        .bind(worker)
        .bind(error)
        .bind(again)
        .bind(max_attempts)
        .bind(advice)
        .bind(now_ms())
        .fetch_optional(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        let Some(row) = done else { return Ok(None) };
        let state: String = row.try_get(0).map_err(|e| self.error(e))?;
        Ok(HeapState::parse(&state))
    }

    /// Gives a heap back to the queue unfinished (a worker stopping in good order): queued again, the attempt
    /// not counted. Returns `false` when the lease was no longer the worker's.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn release(&self, id: &str, worker: &str) -> Result<bool> {
        let done = sqlx::query(
            "UPDATE heaps SET state = 'queued', attempts = attempts - 1, stage = NULL, progress = NULL,
                 lease_owner = NULL, lease_until_ms = NULL, updated_ms = $3
             WHERE id = $1 AND state = 'running' AND lease_owner = $2",
        )
        .bind(id)
        .bind(worker)
        .bind(now_ms())
        .execute(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        Ok(done.rows_affected() == 1)
    }

    /// Queues a finished or failed upload again, with a fresh count of attempts. Returns `false` when there
    /// is no such upload, or it is queued or running.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn requeue(&self, id: &str) -> Result<bool> {
        let done = sqlx::query(
            "UPDATE heaps SET state = 'queued', attempts = 0, stage = NULL, progress = NULL, error = NULL,
                 advice = NULL, updated_ms = $2
             WHERE id = $1 AND origin = 'upload' AND state IN ('done', 'failed')",
        )
        .bind(id)
        .bind(now_ms())
        .execute(self.pool())
        .await
        .map_err(|e| self.error(e))?;
        Ok(done.rows_affected() == 1)
    }

    /// Deletes a heap's row. Returns whether it existed.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn delete(&self, id: &str) -> Result<bool> {
        let done = sqlx::query("DELETE FROM heaps WHERE id = $1")
            .bind(id)
            .execute(self.pool())
            .await
            .map_err(|e| self.error(e))?;
        Ok(done.rows_affected() == 1)
    }

    /// Heaps in each state.
    ///
    /// # Errors
    /// [`crate::Error::Database`].
    pub async fn counts(&self) -> Result<StateCounts> {
        let rows = sqlx::query("SELECT state, COUNT(*) AS n FROM heaps GROUP BY state")
            .fetch_all(self.pool())
            .await
            .map_err(|e| self.error(e))?;
        let mut out = StateCounts::default();
        for r in rows {
            let state: String = r.try_get("state").map_err(|e| self.error(e))?;
            let n: i64 = r.try_get("n").map_err(|e| self.error(e))?;
            let slot = match HeapState::parse(&state) {
                Some(HeapState::Queued) => &mut out.queued,
                Some(HeapState::Running) => &mut out.running,
                Some(HeapState::Done) => &mut out.done,
                Some(HeapState::Failed) | None => &mut out.failed,
            };
            *slot += n;
        }
        Ok(out)
    }
}

/// How many heaps are in each state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StateCounts {
    /// Waiting for a worker.
    pub queued: i64,
    /// Being measured.
    pub running: i64,
    /// Measured.
    pub done: i64,
    /// Failed.
    pub failed: i64,
}
