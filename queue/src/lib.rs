#![doc = include_str!("../README.md")]

use std::{fmt, future::Future, time::Duration};

use async_nats::jetstream::{
    self, AckKind,
    consumer::{AckPolicy, PullConsumer, pull},
    kv, stream,
};
use futures_util::StreamExt as _;
use serde::{Deserialize, Serialize};

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// What the queue can fail with: each names the step and the engine's
/// reason, on one line.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// No server of the cluster could be reached.
    Connect(String),
    /// The stream, consumer or bucket could not be made or found.
    Setup(String),
    /// A task was not stored by the stream.
    Publish(String),
    /// Tasks could not be fetched.
    Fetch(String),
    /// An acknowledgement was not taken.
    Ack(String),
    /// A result or a failure could not be recorded or read.
    Store(String),
    /// A key would not be a valid key of the bucket (a job id is 1–64
    /// letters, digits, `-` or `_`).
    BadJobId(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Connect(e) => write!(f, "the task queue cannot be reached: {e}"),
            Error::Setup(e) => write!(f, "the task queue cannot be set up: {e}"),
            Error::Publish(e) => write!(f, "a task was not queued: {e}"),
            Error::Fetch(e) => write!(f, "tasks cannot be fetched: {e}"),
            Error::Ack(e) => write!(f, "a task's acknowledgement was not taken: {e}"),
            Error::Store(e) => write!(f, "the task results cannot be read or written: {e}"),
            Error::BadJobId(id) => write!(
                f,
                "{id:?} is not a job id for the queue (1-64 letters, digits, '-' or '_')"
            ),
        }
    }
}

impl std::error::Error for Error {}

/// How one cloud's queue is set up. The clouds never share one: each has
/// its own cluster (services/SCALE-OUT.md).
#[derive(Debug, Clone)]
pub struct QueueConfig {
    /// The cluster's client URLs (`nats://HOST:PORT`).
    pub urls: Vec<String>,
    /// The stream's name (letters, digits, `_`); its subject is
    /// `NAME.tasks` and its bucket of results `NAME_results`.
    pub name: String,
    /// Copies of every task and result kept (1, or 3 on a three-node
    /// cluster).
    pub replicas: usize,
    /// How long a delivery may go without an acknowledgement or a
    /// [`Delivery::progress`] before it is delivered again.
    pub ack_wait: Duration,
    /// Deliveries of one task at most.
    pub max_deliver: i64,
    /// How long a task published twice is recognised as the same.
    pub duplicate_window: Duration,
    /// How long a recorded result or failure is kept (a job's gatherer
    /// reads them within its lease; then they are no longer needed).
    pub result_ttl: Duration,
}

impl QueueConfig {
    /// The defaults for `name` over `urls`: three replicas on a cluster of
    /// three or more (one otherwise), 30 s to acknowledge, five deliveries,
    /// duplicates recognised for ten minutes, results kept for a day.
    pub fn new(urls: Vec<String>, name: &str) -> Self {
        let replicas = if urls.len() >= 3 { 3 } else { 1 };
        Self {
            urls,
            name: name.into(),
            replicas,
            ack_wait: Duration::from_secs(30),
            max_deliver: 5,
            duplicate_window: Duration::from_secs(600),
            result_ttl: Duration::from_secs(24 * 3600),
        }
    }
}

/// One task: a range of consecutive slots of a job (slots are the rays in
/// permuted order, so a task names no pixel position).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    /// The job (its request's id, in hex).
    pub job: String,
    /// The task's number within the job, from 0.
    pub index: u32,
    /// The first slot of the range.
    pub first_slot: u64,
    /// Slots in the range.
    pub slots: u64,
}

/// One cloud's task queue.
pub struct Queue {
    js: jetstream::Context,
    consumer: PullConsumer,
    results: kv::Store,
    subject: String,
    stream: String,
    max_deliver: i64,
}

impl fmt::Debug for Queue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Queue")
            .field("stream", &self.stream)
            .finish_non_exhaustive()
    }
}

/// The key of task `index`'s result: every key of a job starts with its
/// id, so that one watch follows the job.
fn done_key(job: &str, index: u32) -> String {
    format!("{job}.done.{index}")
}

/// The key of a job's failure.
fn failed_key(job: &str) -> String {
    format!("{job}.failed")
}

/// How long an operation is tried again while the cluster recovers from
/// the loss of a node (a stream's new leader is elected within seconds).
const RECOVERY: Duration = Duration::from_secs(20);

/// `op` until it succeeds, fails for good (`permanent`), or [`RECOVERY`]
/// has passed: the cluster answers "no responders" or "no stream" while
/// it elects a new leader for a stream whose leader went.
async fn again<T, E: fmt::Display, F: Future<Output = std::result::Result<T, E>>>(
    op: impl FnMut() -> F,
    permanent: impl Fn(&E) -> bool,
) -> std::result::Result<T, E> {
    again_for(RECOVERY, op, permanent).await
}

/// How long [`Queue::connect`] tries to make its streams while a cluster
/// that has just started elects its meta leader and learns its peers (a
/// stream of three replicas cannot be placed before three peers are known).
const SETUP: Duration = Duration::from_secs(45);

/// [`again`], for `within` rather than [`RECOVERY`].
async fn again_for<T, E: fmt::Display, F: Future<Output = std::result::Result<T, E>>>(
    within: Duration,
    mut op: impl FnMut() -> F,
    permanent: impl Fn(&E) -> bool,
) -> std::result::Result<T, E> {
    let deadline = tokio::time::Instant::now() + within;
    let mut pause = Duration::from_millis(100);
    loop {
        match op().await {
            Ok(v) => return Ok(v),
            Err(e) if permanent(&e) || tokio::time::Instant::now() + pause > deadline => {
                return Err(e);
            }
            Err(_) => {
                tokio::time::sleep(pause).await;
                pause = (pause * 2).min(Duration::from_secs(2));
            }
        }
    }
}

/// Whether a JetStream API error says the cluster is not ready yet (no
/// meta leader, peers still unknown, a leader being elected) rather than
/// that the request is wrong.
fn cluster_not_ready(e: &jetstream::Error) -> bool {
    use jetstream::ErrorCode as C;
    [
        C::CLUSTER_INCOMPLETE,
        C::CLUSTER_NO_PEERS,
        C::CLUSTER_NOT_ACTIVE,
        C::CLUSTER_NOT_ASSIGNED,
        C::CLUSTER_NOT_AVAILABLE,
        C::CLUSTER_NOT_LEADER,
        C::INSUFFICIENT_RESOURCES,
        C::PEER_REMAP,
    ]
    .contains(&e.error_code())
}

/// Whether making a stream failed for good (a name or configuration the
/// server refuses) rather than because the cluster is not ready.
fn stream_setup_permanent(e: &jetstream::context::CreateStreamError) -> bool {
    use jetstream::context::CreateStreamErrorKind as K;
    match e.kind() {
        K::TimedOut | K::JetStreamUnavailable | K::Response => false,
        K::JetStream(api) => !cluster_not_ready(&api),
        _ => true,
    }
}

/// [`stream_setup_permanent`], for the workers' consumer.
fn consumer_setup_permanent(e: &stream::ConsumerError) -> bool {
    use jetstream::stream::ConsumerErrorKind as K;
    match e.kind() {
        K::TimedOut | K::Request => false,
        K::JetStream(api) => !cluster_not_ready(&api),
        _ => true,
    }
}

/// A job id as it may appear in a key of the bucket.
fn check_job(job: &str) -> Result<()> {
    if !job.is_empty()
        && job.len() <= 64
        && job
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        Ok(())
    } else {
        Err(Error::BadJobId(job.into()))
    }
}

impl Queue {
    /// Connects to the cluster and makes (or finds, as configured) the
    /// stream of tasks, the workers' durable pull consumer and the bucket
    /// of results.
    pub async fn connect(c: &QueueConfig) -> Result<Self> {
        let addrs = c
            .urls
            .iter()
            .map(|u| u.parse::<async_nats::ServerAddr>())
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| Error::Connect(format!("a bad server URL: {e}")))?;
        let client = async_nats::ConnectOptions::new()
            .connection_timeout(Duration::from_secs(5))
            .connect(addrs)
            .await
            .map_err(|e| Error::Connect(e.to_string()))?;
        let js = jetstream::new(client);
        let subject = format!("{}.tasks", c.name);
        let stream = again_for(
            SETUP,
            || {
                js.get_or_create_stream(stream::Config {
                    name: c.name.clone(),
                    subjects: vec![subject.clone()],
                    retention: stream::RetentionPolicy::WorkQueue,
                    storage: stream::StorageType::File,
                    num_replicas: c.replicas,
                    duplicate_window: c.duplicate_window,
                    ..Default::default()
                })
            },
            stream_setup_permanent,
        )
        .await
        .map_err(|e| Error::Setup(format!("stream {}: {e}", c.name)))?;
        let consumer: PullConsumer = again_for(
            SETUP,
            || {
                stream.get_or_create_consumer(
                    "workers",
                    pull::Config {
                        durable_name: Some("workers".into()),
                        ack_policy: AckPolicy::Explicit,
                        ack_wait: c.ack_wait,
                        max_deliver: c.max_deliver,
                        ..Default::default()
                    },
                )
            },
            consumer_setup_permanent,
        )
        .await
        .map_err(|e| Error::Setup(format!("consumer workers: {e}")))?;
        let bucket = format!("{}_results", c.name);
        // The bucket's stream is made here, laid out as the client's own
        // `create_key_value` lays it out (NATS's key-value design, ADR-8):
        // that call first asks for the account's information, whose answer
        // from a 2.9 server this client cannot read.
        again_for(
            SETUP,
            || {
                js.get_or_create_stream(stream::Config {
                    name: format!("KV_{bucket}"),
                    subjects: vec![format!("$KV.{bucket}.>")],
                    max_messages_per_subject: 1,
                    storage: stream::StorageType::File,
                    num_replicas: c.replicas,
                    allow_rollup: true,
                    deny_delete: true,
                    allow_direct: true,
                    discard: stream::DiscardPolicy::New,
                    max_age: c.result_ttl,
                    ..Default::default()
                })
            },
            stream_setup_permanent,
        )
        .await
        .map_err(|e| Error::Setup(format!("bucket {bucket}: {e}")))?;
        // The bucket's stream exists by now: a failure to open it is the
        // cluster moving its leader.
        let results = again_for(SETUP, || js.get_key_value(&bucket), |_| false)
            .await
            .map_err(|e| Error::Setup(format!("bucket {bucket}: {e}")))?;
        Ok(Self {
            js,
            consumer,
            results,
            subject,
            stream: c.name.clone(),
            max_deliver: c.max_deliver,
        })
    }

    /// Queues `task`, once: published again with the same job and number
    /// within the duplicate window, it is not stored a second time.
    /// Returns when the stream has stored it.
    pub async fn publish(&self, task: &Task) -> Result<()> {
        check_job(&task.job)?;
        let body = bytes::Bytes::from(
            postcard::to_allocvec(task).map_err(|e| Error::Publish(e.to_string()))?,
        );
        again(
            || async {
                let msg = jetstream::message::PublishMessage::build()
                    .payload(body.clone())
                    .message_id(format!("{}.{}", task.job, task.index));
                self.js
                    .send_publish(self.subject.clone(), msg)
                    .await
                    .map_err(|e| Error::Publish(e.to_string()))?
                    .await
                    .map_err(|e| Error::Publish(e.to_string()))
            },
            |_| false,
        )
        .await?;
        Ok(())
    }

    /// The next task for a worker, waiting up to `wait` for one. A message
    /// that is no task (not written by [`Queue::publish`]) is removed from
    /// the queue and skipped.
    pub async fn next(&self, wait: Duration) -> Result<Option<Delivery>> {
        let deadline = tokio::time::Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let mut batch = self
                .consumer
                .fetch()
                .max_messages(1)
                .expires(left.max(Duration::from_millis(100)))
                .messages()
                .await
                .map_err(|e| Error::Fetch(e.to_string()))?;
            let Some(msg) = batch.next().await else {
                continue;
            };
            let msg = msg.map_err(|e| Error::Fetch(e.to_string()))?;
            let delivered = msg
                .info()
                .map_err(|e| Error::Fetch(e.to_string()))?
                .delivered;
            match postcard::from_bytes::<Task>(&msg.payload) {
                Ok(task) => {
                    return Ok(Some(Delivery {
                        msg,
                        task,
                        delivered,
                        max_deliver: self.max_deliver,
                    }));
                }
                Err(_) => {
                    msg.ack_with(AckKind::Term)
                        .await
                        .map_err(|e| Error::Ack(e.to_string()))?;
                }
            }
        }
    }

    /// Records task `index` of `job` as done with `result` (small: where
    /// its output is, and its digest), unless a result of that task is
    /// recorded already. Whether this call recorded it: the first result
    /// of a task counts, and a duplicate's changes nothing.
    pub async fn record(&self, job: &str, index: u32, result: &[u8]) -> Result<bool> {
        check_job(job)?;
        let value = bytes::Bytes::from(result.to_vec());
        match again(
            || self.results.create(done_key(job, index), value.clone()),
            |e| e.kind() == kv::CreateErrorKind::AlreadyExists,
        )
        .await
        {
            Ok(_) => Ok(true),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => Ok(false),
            Err(e) => Err(Error::Store(e.to_string())),
        }
    }

    /// The recorded result of task `index` of `job`, if any.
    pub async fn result(&self, job: &str, index: u32) -> Result<Option<Vec<u8>>> {
        check_job(job)?;
        again(|| self.results.get(done_key(job, index)), |_| false)
            .await
            .map(|v| v.map(|b| b.to_vec()))
            .map_err(|e| Error::Store(e.to_string()))
    }

    /// Records why `job` failed (a task failed on its last delivery); the
    /// first reason recorded stays.
    pub async fn fail(&self, job: &str, reason: &str) -> Result<()> {
        check_job(job)?;
        let value = bytes::Bytes::from(reason.as_bytes().to_vec());
        match again(
            || self.results.create(failed_key(job), value.clone()),
            |e| e.kind() == kv::CreateErrorKind::AlreadyExists,
        )
        .await
        {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => Ok(()),
            Err(e) => Err(Error::Store(e.to_string())),
        }
    }

    /// Why `job` failed, if a task recorded a reason.
    pub async fn failure(&self, job: &str) -> Result<Option<String>> {
        check_job(job)?;
        again(|| self.results.get(failed_key(job)), |_| false)
            .await
            .map(|v| v.map(|b| String::from_utf8_lossy(&b).into_owned()))
            .map_err(|e| Error::Store(e.to_string()))
    }

    /// Follows `job`'s results and failure as they are recorded, those
    /// recorded before this call first (a gatherer restarted mid-job
    /// sees every result so far).
    pub async fn watch(&self, job: &str) -> Result<JobWatch> {
        check_job(job)?;
        // One try: a caller can read results directly while the cluster
        // recovers ([`Queue::result`]).
        let watch = self
            .results
            .watch_with_history(format!("{job}.>"))
            .await
            .map_err(|e| Error::Store(e.to_string()))?;
        Ok(JobWatch {
            watch,
            results: self.results.clone(),
            prefix: format!("{job}."),
        })
    }

    /// Tasks stored and not yet acknowledged (done or given up).
    pub async fn queued(&self) -> Result<u64> {
        let mut s = self
            .js
            .get_stream(&self.stream)
            .await
            .map_err(|e| Error::Fetch(e.to_string()))?;
        Ok(s.info()
            .await
            .map_err(|e| Error::Fetch(e.to_string()))?
            .state
            .messages)
    }

    /// Deletes the stream and the bucket, with everything in them (a test's
    /// or a decommissioned cloud's queue).
    pub async fn destroy(self) -> Result<()> {
        self.js
            .delete_key_value(format!("{}_results", self.stream))
            .await
            .map_err(|e| Error::Setup(e.to_string()))?;
        self.js
            .delete_stream(&self.stream)
            .await
            .map_err(|e| Error::Setup(e.to_string()))?;
        Ok(())
    }
}

/// What a job's watch reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobEvent {
    /// Task `index` recorded its result.
    Done {
        /// The task's number.
        index: u32,
        /// What it recorded.
        result: Vec<u8>,
    },
    /// The job failed, for this reason.
    Failed(String),
}

/// A job's results and failure as they are recorded ([`Queue::watch`]).
pub struct JobWatch {
    watch: kv::Watch,
    results: kv::Store,
    prefix: String,
}

impl fmt::Debug for JobWatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("JobWatch")
            .field("job", &self.prefix.trim_end_matches('.'))
            .finish_non_exhaustive()
    }
}

impl JobWatch {
    /// The next event, waiting up to `wait` for one (`None`: none came).
    /// Keys of the job that are neither a result nor a failure, and
    /// deletions, are skipped. A watch broken by the loss of a node is
    /// made again (and reports the job's events from the start again); if
    /// that fails too, the error is returned and the next call tries again.
    pub async fn next(&mut self, wait: Duration) -> Result<Option<JobEvent>> {
        let deadline = tokio::time::Instant::now() + wait;
        loop {
            let entry = match tokio::time::timeout_at(deadline, self.watch.next()).await {
                Err(_) => return Ok(None),
                Ok(Some(Ok(e))) => e,
                Ok(None | Some(Err(_))) => {
                    // Made again at once, or the caller hears of it (and
                    // may read results directly: [`Queue::result`]).
                    let key = format!("{}>", self.prefix);
                    self.watch =
                        self.results.watch_with_history(&key).await.map_err(|e| {
                            Error::Store(format!("the watch of the job broke: {e}"))
                        })?;
                    continue;
                }
            };
            if entry.operation != kv::Operation::Put {
                continue;
            }
            let Some(rest) = entry.key.strip_prefix(&self.prefix) else {
                continue;
            };
            if rest == "failed" {
                return Ok(Some(JobEvent::Failed(
                    String::from_utf8_lossy(&entry.value).into_owned(),
                )));
            }
            if let Some(index) = rest.strip_prefix("done.").and_then(|i| i.parse().ok()) {
                return Ok(Some(JobEvent::Done {
                    index,
                    result: entry.value.to_vec(),
                }));
            }
        }
    }
}

/// A task delivered to a worker, until it is acknowledged.
pub struct Delivery {
    msg: jetstream::Message,
    task: Task,
    delivered: i64,
    max_deliver: i64,
}

impl fmt::Debug for Delivery {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Delivery")
            .field("task", &self.task)
            .field("delivered", &self.delivered)
            .finish_non_exhaustive()
    }
}

impl Delivery {
    /// The task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// Which delivery of the task this is, from 1.
    pub fn delivered(&self) -> i64 {
        self.delivered
    }

    /// Whether no further delivery will follow if this one is not
    /// acknowledged: a worker failing on it records the job's failure.
    pub fn is_last(&self) -> bool {
        self.delivered >= self.max_deliver
    }

    /// Tells the queue the task is still being worked on: its
    /// acknowledgement time starts again.
    pub async fn progress(&self) -> Result<()> {
        self.msg
            .ack_with(AckKind::Progress)
            .await
            .map_err(|e| Error::Ack(e.to_string()))
    }

    /// Acknowledges the task (its result is recorded): it is removed from
    /// the queue. Waits for the server to confirm.
    pub async fn ack(self) -> Result<()> {
        self.msg
            .double_ack()
            .await
            .map_err(|e| Error::Ack(e.to_string()))
    }

    /// Hands the task back after a failure that another try may not
    /// meet: it is delivered again after `delay` (rather than after
    /// `ack_wait`).
    pub async fn retry(self, delay: Duration) -> Result<()> {
        self.msg
            .ack_with(AckKind::Nak(Some(delay)))
            .await
            .map_err(|e| Error::Ack(e.to_string()))
    }

    /// Gives the task up for good (its job failed): it is not delivered
    /// again.
    pub async fn give_up(self) -> Result<()> {
        self.msg
            .ack_with(AckKind::Term)
            .await
            .map_err(|e| Error::Ack(e.to_string()))
    }
}
