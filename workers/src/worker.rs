//! A stateless worker of one cloud: it takes the next task from the
//! cloud's queue, computes it from what the job left in the object store,
//! stores the piece, records it (once, whoever finishes first), and acks.
//! While a task runs it tells the queue so every third of `ack_wait`; a
//! worker that dies sends nothing, and the task is delivered again.

use std::{future::Future, path::PathBuf, sync::Arc, time::Duration};

use crypt3d_queue::{Delivery, Queue, QueueConfig, Task};
use crypt3d_render::SealSecretKey;

use crate::{
    Error, Result,
    jobs::{self, MAX_JOB_BYTES, PieceRecord, PrivateJob, PublicJob},
    store::{Store, VolumeCache},
};

/// Which cloud's tasks a worker does.
#[derive(Debug)]
pub enum Role {
    /// The public cloud's ray casting, with the cloud's seal key (which
    /// opens the requests' permutation seeds), caching volumes in
    /// `cache_dir` up to `cache_bytes`.
    Public {
        /// The public cloud's seal key.
        seal: SealSecretKey,
        /// Where fetched volumes are kept.
        cache_dir: PathBuf,
        /// Their bound, in bytes.
        cache_bytes: u64,
    },
    /// The private cloud's compositing.
    Private,
}

/// How to run a worker.
#[derive(Debug)]
pub struct WorkerConfig {
    /// Its cloud's part.
    pub role: Role,
    /// Its cloud's queue.
    pub queue: QueueConfig,
    /// Its cloud's object store.
    pub store: Store,
    /// The largest input piece read.
    pub max_piece: u64,
    /// Stop after this many tasks (for tests and measurements; `None`:
    /// until shut down).
    pub max_tasks: Option<u64>,
}

/// What a worker did, when it stops.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorkerReport {
    /// Tasks it finished and recorded.
    pub done: u64,
    /// Tasks it found done already (a duplicate delivery) and acked.
    pub duplicates: u64,
    /// Tasks that failed here and were handed back.
    pub retried: u64,
    /// Tasks given up: their job had failed, or this was their last
    /// delivery.
    pub given_up: u64,
}

/// Runs a worker until `shutdown` completes (between tasks: a task in
/// hand is finished first) or `max_tasks` are done.
pub async fn run(config: WorkerConfig, shutdown: impl Future<Output = ()>) -> Result<WorkerReport> {
    let queue = Queue::connect(&config.queue).await?;
    let mut w = Worker {
        cache: match &config.role {
            Role::Public {
                cache_dir,
                cache_bytes,
                ..
            } => Some(VolumeCache::new(cache_dir, *cache_bytes)?),
            Role::Private => None,
        },
        config,
        queue,
        public: None,
        private: None,
        report: WorkerReport::default(),
    };
    tracing::info!(store = w.config.store.url(), "worker waiting for tasks");
    tokio::pin!(shutdown);
    loop {
        if w.config
            .max_tasks
            .is_some_and(|m| w.report.done + w.report.duplicates >= m)
        {
            break;
        }
        let next = tokio::select! {
            () = &mut shutdown => break,
            d = w.queue.next(Duration::from_secs(1)) => d,
        };
        match next {
            Ok(Some(d)) => w.handle(d).await,
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(error = %e, "cannot fetch tasks; retrying");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
    Ok(w.report)
}

struct Worker {
    config: WorkerConfig,
    queue: Queue,
    cache: Option<VolumeCache>,
    /// The last job's description (tasks of one job come in runs).
    public: Option<(String, Arc<PublicJob>)>,
    private: Option<(String, Arc<PrivateJob>)>,
    report: WorkerReport,
}

impl Worker {
    async fn handle(&mut self, d: Delivery) {
        let task = d.task().clone();
        let r = self.attempt(&d, &task).await;
        let acked = match r {
            Ok(Outcome::Done) => {
                self.report.done += 1;
                tracing::info!(job = %task.job, task = task.index, "task done");
                d.ack().await
            }
            Ok(Outcome::Duplicate) => {
                self.report.duplicates += 1;
                tracing::info!(job = %task.job, task = task.index, "task done already");
                d.ack().await
            }
            Ok(Outcome::JobOver) => {
                self.report.given_up += 1;
                d.give_up().await
            }
            Err(e) if d.is_last() => {
                self.report.given_up += 1;
                let reason = format!(
                    "task {} failed on each of its {} deliveries, the last: {e}",
                    task.index,
                    d.delivered()
                );
                tracing::warn!(job = %task.job, task = task.index, error = %e, "task failed for good");
                if let Err(e) = self.queue.fail(&task.job, &reason).await {
                    tracing::warn!(job = %task.job, error = %e, "could not record the failure");
                }
                d.give_up().await
            }
            Err(e) => {
                self.report.retried += 1;
                let delay = Duration::from_millis(500 * d.delivered().clamp(1, 20) as u64);
                tracing::warn!(job = %task.job, task = task.index, error = %e, "task failed; handed back");
                d.retry(delay).await
            }
        };
        if let Err(e) = acked {
            // The task comes back after ack_wait: its result, if
            // recorded, makes that delivery a duplicate.
            tracing::warn!(job = %task.job, task = task.index, error = %e, "acknowledgement lost");
        }
    }

    async fn attempt(&mut self, d: &Delivery, task: &Task) -> Result<Outcome> {
        if self.queue.failure(&task.job).await?.is_some() {
            return Ok(Outcome::JobOver);
        }
        if self.queue.result(&task.job, task.index).await?.is_some() {
            return Ok(Outcome::Duplicate);
        }
        tracing::info!(
            job = %task.job,
            task = task.index,
            delivery = d.delivered(),
            "task started"
        );
        let every = self.config.queue.ack_wait / 3;
        let piece = match &self.config.role {
            Role::Public { .. } => self.public_task(d, task, every).await?,
            Role::Private => self.private_task(d, task, every).await?,
        };
        let key = match self.config.role {
            Role::Public { .. } => jobs::rendered_key(&task.job, task.index),
            Role::Private => jobs::image_key(&task.job, task.index),
        };
        let record = postcard::to_allocvec(&PieceRecord::of(&piece))
            .map_err(|e| Error::Corrupt(e.to_string()))?;
        self.config.store.put(&key, piece).await?;
        // Counted once, whoever records first: a redelivered task writes
        // the same bytes under the same key (renders are deterministic
        // given the job), so the piece stored matches either record.
        if self.queue.record(&task.job, task.index, &record).await? {
            Ok(Outcome::Done)
        } else {
            Ok(Outcome::Duplicate)
        }
    }

    async fn public_task(&mut self, d: &Delivery, task: &Task, every: Duration) -> Result<Vec<u8>> {
        let job = described(&mut self.public, &self.config.store, &task.job).await?;
        let Role::Public { seal, .. } = &self.config.role else {
            return Err(Error::Corrupt("a public task at a private worker".into()));
        };
        let seal = seal.clone();
        let cache = self
            .cache
            .as_mut()
            .ok_or_else(|| Error::Io("no volume cache".into()))?;
        let (path, verified) = cache
            .get(&self.config.store, &job.volume, &job.version)
            .await?;
        let t = task.clone();
        let j = job.clone();
        let r = while_working(d, every, move || {
            j.render(&seal, &path, !verified, &t, |_, _| {})
        })
        .await;
        match &r {
            Ok(_) => cache.mark_verified(&job.volume),
            // A damaged copy is fetched again by the next delivery.
            Err(_) => cache.forget(&job.volume),
        }
        r
    }

    async fn private_task(
        &mut self,
        d: &Delivery,
        task: &Task,
        every: Duration,
    ) -> Result<Vec<u8>> {
        let job = described(&mut self.private, &self.config.store, &task.job).await?;
        let samples = self
            .config
            .store
            .get(
                &jobs::partial_key(&task.job, task.index),
                self.config.max_piece,
            )
            .await?;
        let t = task.clone();
        while_working(d, every, move || job.composite(&t, &samples, |_, _| {})).await
    }
}

enum Outcome {
    Done,
    Duplicate,
    JobOver,
}

/// Job `id`'s description: the one in `last` if it is that job's (tasks
/// of one job come in runs), else read from the store and kept there.
async fn described<T: serde::de::DeserializeOwned>(
    last: &mut Option<(String, Arc<T>)>,
    store: &Store,
    id: &str,
) -> Result<Arc<T>> {
    if let Some((held, j)) = last
        && held == id
    {
        return Ok(j.clone());
    }
    let j = Arc::new(decode::<T>(store, id).await?);
    *last = Some((id.to_string(), j.clone()));
    Ok(j)
}

/// Job `id`'s description from the store.
async fn decode<T: serde::de::DeserializeOwned>(store: &Store, id: &str) -> Result<T> {
    let bytes = store.get(&jobs::job_key(id), MAX_JOB_BYTES).await?;
    let r = postcard::from_bytes(&bytes)
        .map_err(|e| Error::Corrupt(format!("the job's description: {e}")));
    let mut bytes = bytes;
    zeroize::Zeroize::zeroize(&mut bytes);
    r
}

/// Runs `work` on a blocking thread, telling the queue the task is in
/// progress every `every` until it ends.
async fn while_working<T: Send + 'static>(
    d: &Delivery,
    every: Duration,
    work: impl FnOnce() -> Result<T> + Send + 'static,
) -> Result<T> {
    let job = tokio::task::spawn_blocking(work);
    tokio::pin!(job);
    let mut tick = tokio::time::interval(every.max(Duration::from_millis(100)));
    tick.tick().await;
    loop {
        tokio::select! {
            r = &mut job => {
                return r.map_err(|e| Error::Io(format!("the task's thread ended: {e}")))?;
            }
            _ = tick.tick() => {
                if let Err(e) = d.progress().await {
                    tracing::warn!(error = %e, "could not report progress");
                }
            }
        }
    }
}
