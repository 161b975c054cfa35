//! The API servers' side of the scale-out: a job split into tasks, its
//! description and inputs stored, its tasks queued, and its pieces
//! gathered back in slot order as workers record them.

use std::{collections::BTreeMap, io::Write, path::Path, sync::Arc, time::Duration};

use crypt3d_protocol::{private as proto_private, with_size};
use crypt3d_queue::{JobEvent, Queue, QueueConfig, Task};
use crypt3d_render::{
    messages::{PartialRenderHead, PartialRenderReader, PartialRenderWriter},
    parties::{CompositingSeed, ImagePiece},
};

use crate::{
    Error, Result,
    jobs::{self, PieceRecord, PrivateJob, PublicJob},
    store::Store,
};

/// One cloud's scale-out, as its API server holds it: the queue, the
/// object store, and how jobs are cut.
#[derive(Debug, Clone)]
pub struct Scale {
    queue: Arc<Queue>,
    store: Store,
    /// Rays per task.
    pub rays_per_task: u64,
    /// How long a job may go without a task finishing before it fails.
    pub lease: Duration,
    /// The largest piece read back.
    pub max_piece: u64,
}

/// Rays per task by default: about ten seconds of one core at 1024-bit n
/// in the per-voxel layout for a view of a 256³ volume (a few hundred
/// samples a ray).
pub const DEFAULT_RAYS_PER_TASK: u64 = 1024;

/// How long a job waits for its next task by default.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(300);

/// How an API server scales out: its cloud's queue and object store, and
/// how jobs are cut.
#[derive(Debug, Clone)]
pub struct ScaleConfig {
    /// The cloud's queue.
    pub queue: QueueConfig,
    /// The cloud's object store (`s3://…`, or a directory).
    pub store: String,
    /// Rays per task.
    pub rays_per_task: u64,
    /// How long a job may go without a task finishing.
    pub lease: Duration,
}

impl ScaleConfig {
    /// Connects: the queue, and the store opened.
    pub async fn connect(&self) -> Result<Scale> {
        let mut s = Scale::connect(&self.queue, Store::open(&self.store)?).await?;
        s.rays_per_task = self.rays_per_task.max(1);
        s.lease = self.lease;
        Ok(s)
    }
}

impl Scale {
    /// Connects to the cloud's queue and opens its store.
    pub async fn connect(queue: &QueueConfig, store: Store) -> Result<Self> {
        Ok(Self {
            queue: Arc::new(Queue::connect(queue).await?),
            store,
            rays_per_task: DEFAULT_RAYS_PER_TASK,
            lease: DEFAULT_LEASE,
            max_piece: 4 << 30,
        })
    }

    /// The object store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The queue.
    pub fn queue(&self) -> &Queue {
        &self.queue
    }

    /// Ends job `id` for its workers (its remaining tasks are dropped
    /// unrun) with `reason`, and removes its objects: for a job cancelled
    /// or failed at the API server, or left behind by a restart.
    pub async fn end(&self, id: &str, reason: &str) -> Result<()> {
        self.queue.fail(id, reason).await?;
        self.store.delete_under(&jobs::job_prefix(id)).await
    }

    /// The stored volume at `key`, uploaded from the local file `local`
    /// unless the store has it at that size already (a local store rooted
    /// where the volume lies has it, without a copy). Returns its version.
    pub async fn ensure_volume(&self, key: &str, local: &Path) -> Result<crate::ObjectVersion> {
        let size = std::fs::metadata(local)
            .map_err(|e| Error::Io(format!("{}: {e}", local.display())))?
            .len();
        match self.store.version(key).await? {
            Some(v) if v.size == size => Ok(v),
            _ => {
                tracing::info!(
                    volume = key,
                    bytes = size,
                    "uploading the volume to the object store"
                );
                self.store.put_file(key, local).await?;
                self.store.version(key).await?.ok_or_else(|| Error::Store {
                    what: format!("uploading {key}"),
                    reason: "the object is not there after its upload".into(),
                })
            }
        }
    }

    /// Public cloud: job `id`'s render by the workers. The job's
    /// description is stored, its tasks queued, and the partial render
    /// written to `out`: `head`, then each task's piece in slot order as
    /// it is recorded, `out` flushed after each (so that it streams on as
    /// the single-process render's does). `progress(done, total)` counts
    /// rays; `cancelled` is asked between pieces.
    pub async fn render<Wr: Write>(
        &self,
        id: &str,
        job: &PublicJob,
        head: &PartialRenderHead,
        out: Wr,
        mut progress: impl FnMut(u64, u64),
        cancelled: impl Fn() -> bool,
    ) -> Result<Wr> {
        let rays = head.ray_lengths().len() as u64;
        let ranges = jobs::split(rays, self.rays_per_task);
        let body = postcard::to_allocvec(job).map_err(|e| Error::Corrupt(e.to_string()))?;
        self.store.put(&jobs::job_key(id), body).await?;
        self.publish(id, 0, &ranges).await?;
        let per = head.sample_bytes() as u64;
        let mut writer = PartialRenderWriter::new(head, out)?;
        writer.flush()?;
        let mut done = 0u64;
        let r = self
            .gather(
                id,
                &ranges,
                &cancelled,
                |k, piece| {
                    let (first, count) = ranges[k as usize];
                    let mut off = 0usize;
                    for l in &head.ray_lengths()[first as usize..(first + count) as usize] {
                        let n = (u64::from(*l) * per) as usize;
                        let ray = piece.get(off..off + n).ok_or_else(|| {
                            Error::Corrupt(format!("rendered piece {k} is short"))
                        })?;
                        writer.write_ray(ray)?;
                        off += n;
                    }
                    if off != piece.len() {
                        return Err(Error::Corrupt(format!("rendered piece {k} is long")));
                    }
                    writer.flush()?;
                    done += count;
                    progress(done, rays);
                    Ok(())
                },
                |k| jobs::rendered_key(id, k),
            )
            .await;
        self.finish(id, r.is_err()).await;
        r?;
        Ok(writer.finish()?)
    }

    /// Private cloud: job `id`'s partial render, read from `reader` as it
    /// arrives, composited by the workers: each piece of
    /// [`Scale::rays_per_task`] rays is stored and queued as it comes in,
    /// then the pieces of the image are gathered in slot order and
    /// assembled. `share` is the user's private share (encoded) and `seed`
    /// the render's compositing seed. Runs on a blocking thread (the reader
    /// blocks), driving the queue on `rt`.
    #[allow(clippy::too_many_arguments)]
    pub fn finish_blocking<R: std::io::Read>(
        &self,
        rt: &tokio::runtime::Handle,
        id: &str,
        mut reader: PartialRenderReader<R>,
        share: Vec<u8>,
        seed: CompositingSeed,
        mut progress: impl FnMut(u64, u64),
        cancelled: impl Fn() -> bool,
    ) -> Result<proto_private::Finished> {
        let head = reader.head().clone();
        let bits = head.header().modulus_bits();
        let job = PrivateJob {
            head: head.clone().into(),
            bits,
            share,
            seed,
        };
        let rays = head.ray_lengths().len() as u64;
        let ranges = jobs::split(rays, self.rays_per_task);
        let r = (|| -> Result<Vec<ImagePiece>> {
            let body = postcard::to_allocvec(&job).map_err(|e| Error::Corrupt(e.to_string()))?;
            rt.block_on(self.store.put(&jobs::job_key(id), body))?;
            let mut buf = Vec::new();
            for (k, (_, count)) in ranges.iter().enumerate() {
                let n = reader.read_rays(*count as usize, &mut buf)?;
                if n as u64 != *count {
                    return Err(Error::Corrupt("the partial render ended early".into()));
                }
                if cancelled() {
                    return Err(Error::Cancelled);
                }
                let k = k as u32;
                rt.block_on(async {
                    self.store
                        .put(&jobs::partial_key(id, k), std::mem::take(&mut buf))
                        .await?;
                    self.publish(id, k, &ranges[k as usize..k as usize + 1])
                        .await
                })?;
            }
            reader.finish()?;
            let mut pieces = Vec::with_capacity(ranges.len());
            let mut done = 0u64;
            rt.block_on(self.gather(
                id,
                &ranges,
                &cancelled,
                |k, bytes| {
                    let p: ImagePiece = postcard::from_bytes(&bytes)
                        .map_err(|e| Error::Corrupt(format!("image piece {k}: {e}")))?;
                    done += ranges[k as usize].1;
                    progress(done, rays);
                    pieces.push(p);
                    Ok(())
                },
                |k| jobs::image_key(id, k),
            ))?;
            Ok(pieces)
        })();
        rt.block_on(self.finish(id, r.is_err()));
        let pieces = r?;
        with_size!(bits, assemble_at, (&job, &head, pieces))
    }

    /// Queues tasks `from, from + 1, …` of job `id`, one per range (a
    /// task queued twice is stored once).
    async fn publish(&self, id: &str, from: u32, ranges: &[(u64, u64)]) -> Result<()> {
        for (i, r) in ranges.iter().enumerate() {
            self.queue.publish(&task(id, from + i as u32, *r)).await?;
        }
        Ok(())
    }

    /// Reads each recorded piece of job `id` in task order, checks it
    /// against its record, and hands it to `take`; fails on a task's
    /// recorded failure, on `cancelled`, or when no task finishes within
    /// the lease.
    async fn gather(
        &self,
        id: &str,
        ranges: &[(u64, u64)],
        cancelled: &impl Fn() -> bool,
        mut take: impl FnMut(u32, Vec<u8>) -> Result<()>,
        key: impl Fn(u32) -> String,
    ) -> Result<()> {
        let tasks = ranges.len() as u32;
        let mut repeated = 0u32;
        // Results are followed by a watch; while the cluster cannot give
        // one (a node lost), they are read directly, twice a second.
        let mut watch = self.queue.watch(id).await.ok();
        let mut recorded: BTreeMap<u32, PieceRecord> = BTreeMap::new();
        let mut next = 0u32;
        let mut since = tokio::time::Instant::now();
        while next < tasks {
            if cancelled() {
                return Err(Error::Cancelled);
            }
            let left = self.lease.saturating_sub(since.elapsed());
            if left.is_zero() {
                return Err(Error::Stalled {
                    lease_s: self.lease.as_secs(),
                    done: next,
                    tasks,
                });
            }
            let event = match &mut watch {
                Some(w) => match w.next(left.min(Duration::from_secs(1))).await {
                    Ok(e) => e,
                    Err(e) => {
                        tracing::warn!(job = id, error = %e, "the job's watch broke; reading its results directly");
                        watch = None;
                        None
                    }
                },
                None => self.poll(id, next).await?,
            };
            match event {
                None => {
                    if watch.is_none() {
                        watch = self.queue.watch(id).await.ok();
                    }
                    continue;
                }
                Some(JobEvent::Failed(reason)) => return Err(Error::JobFailed(reason)),
                // A task taken already, or recorded already, is not taken
                // again: the first record counts (a watch made again
                // reports old records again, and nats-server before 2.9.21
                // could let two concurrent creates of one key both succeed,
                // nats-io/nats-server#4320; either piece has the same bytes).
                Some(JobEvent::Done { index, .. })
                    if index < next || recorded.contains_key(&index) =>
                {
                    repeated += 1;
                }
                Some(JobEvent::Done { index, result }) if index < tasks => {
                    let rec: PieceRecord = postcard::from_bytes(&result)
                        .map_err(|e| Error::Corrupt(format!("task {index}'s record: {e}")))?;
                    recorded.insert(index, rec);
                    since = tokio::time::Instant::now();
                }
                Some(JobEvent::Done { .. }) => continue,
            }
            while let Some(rec) = recorded.remove(&next) {
                let piece = self.store.get(&key(next), self.max_piece).await?;
                if !rec.matches(&piece) {
                    return Err(Error::Corrupt(format!(
                        "piece {next} differs from what its task recorded"
                    )));
                }
                take(next, piece)?;
                next += 1;
            }
        }
        tracing::info!(job = id, tasks, repeated, "pieces gathered, one per task");
        Ok(())
    }

    /// Without a watch: task `next`'s result or the job's failure, read
    /// directly, after a pause (`None`: neither yet; errors of a cluster
    /// that is recovering count as neither).
    async fn poll(&self, id: &str, next: u32) -> Result<Option<JobEvent>> {
        tokio::time::sleep(Duration::from_millis(500)).await;
        if let Ok(Some(reason)) = self.queue.failure(id).await {
            return Ok(Some(JobEvent::Failed(reason)));
        }
        Ok(match self.queue.result(id, next).await {
            Ok(Some(result)) => Some(JobEvent::Done {
                index: next,
                result,
            }),
            _ => None,
        })
    }

    /// After the job's end: on failure its workers are told (remaining
    /// tasks are dropped), and its objects are removed either way.
    async fn finish(&self, id: &str, failed: bool) {
        let r = if failed {
            self.end(id, "the job was ended by its API server").await
        } else {
            self.store.delete_under(&jobs::job_prefix(id)).await
        };
        if let Err(e) = r {
            tracing::warn!(job = id, error = %e, "could not clean up after the job");
        }
    }
}

fn assemble_at<const H: usize, const L: usize, const W: usize>(
    job: &PrivateJob,
    head: &PartialRenderHead,
    pieces: Vec<ImagePiece>,
) -> Result<proto_private::Finished> {
    Ok(proto_private::assemble_pieces::<H, L, W>(
        job.keys::<H, L, W>()?,
        head,
        pieces,
        true,
    )?)
}

/// The task of `ranges[k]`.
pub(crate) fn task(id: &str, k: u32, (first, count): (u64, u64)) -> Task {
    Task {
        job: id.into(),
        index: k,
        first_slot: first,
        slots: count,
    }
}
