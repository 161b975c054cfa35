//! What both servers share: their limits, the checks that bind a request
//! to an enrolled identity, routing helpers and start-up.

use std::{
    net::SocketAddr,
    path::{Path, PathBuf},
    sync::Arc,
    time::Duration,
};

use http::StatusCode;
use tokio::{net::TcpListener, sync::watch};

use crypt3d_protocol::{JobState, jobs, users};

use crate::{
    Error, Result,
    catalogue::{SqlJobs, SqlUsers},
    db::{Db, Value},
    http::{Refusal, Response, refuse},
    pki::{Credentials, Peer, Role},
};

/// Caps on what one server takes on.
#[derive(Debug, Clone)]
pub struct ServerLimits {
    /// The largest volume upload, in bytes.
    pub max_upload: u64,
    /// The largest partial render the private cloud fetches, in bytes.
    pub max_partial: u64,
    /// Render jobs running at once (others wait in the queue).
    pub concurrent_jobs: usize,
    /// Jobs one user may have queued or running.
    pub jobs_per_user: usize,
    /// Jobs queued or running in all.
    pub max_queued: usize,
    /// How long requests in flight may run on after SIGTERM.
    pub grace: Duration,
    /// How long a slow client is waited for.
    pub timeouts: crate::http::Timeouts,
    /// Connections served at once; the next gets `503` (each listener
    /// counts its own).
    pub max_connections: usize,
    /// How long the private cloud may go without word on a job it
    /// claimed (it renews the lease a few times per lease while it works)
    /// before the public cloud fails the job and frees its place.
    pub lease: Duration,
    /// How long the private cloud's claim of a job waits for one.
    pub poll_wait: Duration,
    /// How long an ended job's results (the image at the private cloud,
    /// the pre-decrypted pixels at the public cloud) are kept; then they
    /// are deleted and the job reads "expired".
    pub retain: Duration,
}

impl Default for ServerLimits {
    fn default() -> Self {
        Self {
            max_upload: 64 << 30,
            max_partial: 64 << 30,
            concurrent_jobs: 2,
            jobs_per_user: 4,
            max_queued: 64,
            grace: Duration::from_secs(30),
            timeouts: crate::http::Timeouts::default(),
            max_connections: 256,
            lease: Duration::from_secs(300),
            poll_wait: Duration::from_secs(20),
            retain: Duration::from_secs(24 * 3600),
        }
    }
}

/// A refusal for a request whose peer's role is not `want`.
pub fn require_role(peer: &Peer, want: Role) -> std::result::Result<(), Refusal> {
    if peer.identity.role == want {
        Ok(())
    } else {
        Err(refuse(
            StatusCode::FORBIDDEN,
            format!(
                "this endpoint answers the {} only, not {}",
                want.as_str(),
                peer.identity
            ),
        ))
    }
}

/// The peer as an enrolled user: its certificate must be the one the KMA
/// enrolled for its name, and the user not revoked.
pub fn require_user(db: &Db, peer: &Peer) -> std::result::Result<String, Refusal> {
    require_role(peer, Role::User)?;
    require_bound(
        db,
        peer,
        "SELECT cert FROM users WHERE name = $1",
        ("", "enrolled (revoked or replaced)"),
        "is not enrolled here (never, or revoked)",
    )
}

/// The authenticated owner of an upload or a policy change: an enrolled
/// user (as [`require_user`]) or a trusted writer whose certificate is
/// the one the KMA registered. Returns the name and whether it is a
/// writer.
pub fn require_owner(db: &Db, peer: &Peer) -> std::result::Result<(String, bool), Refusal> {
    if peer.identity.role != Role::Writer {
        return require_user(db, peer).map(|u| (u, false));
    }
    require_bound(
        db,
        peer,
        "SELECT cert FROM writers WHERE name = $1",
        ("writer ", "registered (removed or replaced)"),
        "is not a trusted writer here (never, or removed)",
    )
    .map(|w| (w, true))
}

/// The peer's name, if `query` (by name) finds the certificate
/// fingerprint it presented; a refusal naming why otherwise.
fn require_bound(
    db: &Db,
    peer: &Peer,
    query: &str,
    (prefix, not_the_one): (&str, &str),
    unknown: &str,
) -> std::result::Result<String, Refusal> {
    let name = peer.identity.name.clone();
    let rows = db
        .tx(|t| t.query(query, &[name.as_str().into()]))
        .map_err(internal)?;
    match rows.first().map(|r| r[0].opt_text("cert")) {
        Some(Ok(Some(cert))) if cert == peer.fingerprint_hex() => Ok(name),
        Some(Ok(_)) => Err(refuse(
            StatusCode::FORBIDDEN,
            format!("{prefix}{name}'s certificate is not the one {not_the_one}"),
        )),
        Some(Err(e)) => Err(internal(e)),
        None => Err(refuse(StatusCode::FORBIDDEN, format!("{name} {unknown}"))),
    }
}

/// `POST /v1/admin/users/NAME?cert=FP&bits=N[&reenrol=1]` at either cloud
/// (`at` names which, as [`SqlUsers::at`]; `remember` as
/// [`SqlUsers::remember`]): the KMA stores what this cloud keeps of a user
/// (the body, which `check` must accept at that size) bound to the
/// certificate fingerprint; a user enrolled already gets 409, and where
/// revocations are remembered so does a revoked id without `reenrol=1`
/// and `reenrol=1` for an id never revoked (the rule:
/// [`users::may_enrol`]). One transaction, audited (`enrol` or
/// `reenrol`).
pub async fn enrol_user(
    db: &Db,
    peer: &Peer,
    (name, q, body): (&str, &[(String, String)], crate::http::RequestBody),
    idle: Duration,
    check: impl FnOnce(u32, &[u8]) -> Result<()>,
    (at, remember): (&'static str, bool),
) -> std::result::Result<Response, Refusal> {
    require_role(peer, Role::Kma)?;
    crypt3d_protocol::check_name(name, "user id")
        .map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
    let how = match query_str(q, "reenrol") {
        None | Some("0") => users::Enrol::New,
        Some("1") => users::Enrol::Again,
        Some(other) => {
            return Err(refuse(
                StatusCode::BAD_REQUEST,
                format!("reenrol={other:?}: 0 or 1 expected"),
            ));
        }
    };
    let cert = query_cert(q)?;
    let bits =
        query_u32(q, "bits").ok_or_else(|| refuse(StatusCode::BAD_REQUEST, "bits=N is needed"))?;
    let keys = crate::http::read_body(body, 1 << 20, idle).await?;
    check(bits, &keys).map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
    let actor = peer.identity.to_string();
    db.tx(|t| {
        // Users and trusted writers share one namespace of owner ids
        // (the private cloud keeps no writers: the rule finds none).
        crypt3d_protocol::public::rules::admit_user(&mut crate::catalogue::SqlCatalogue(t), name)?;
        users::may_enrol(&mut SqlUsers { t, at, remember }, name, how)?;
        t.exec("DELETE FROM revoked_users WHERE name = $1", &[name.into()])?;
        t.exec(
            "INSERT INTO users (name, cert, bits, keys, enrolled_at) VALUES ($1, $2, $3, $4, $5)",
            &[
                name.into(),
                cert.into(),
                Value::Int(bits.into()),
                keys.into(),
                crate::db::now().into(),
            ],
        )?;
        crate::db::audit(t, &actor, how.as_str(), name, "")
    })
    .map_err(error_reply)?;
    Ok(crate::http::json(
        StatusCode::CREATED,
        &crate::api::Enrolled { enrolled: true },
    ))
}

/// The `cert=` query parameter: a certificate's SHA-256 fingerprint, 64
/// lowercase hex digits.
pub fn query_cert(q: &[(String, String)]) -> std::result::Result<String, Refusal> {
    query_str(q, "cert")
        .filter(|c| c.len() == 64 && c.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')))
        .map(String::from)
        .ok_or_else(|| {
            refuse(
                StatusCode::BAD_REQUEST,
                "cert=FINGERPRINT (64 lowercase hex digits) is needed",
            )
        })
}

/// A 500 that names the cause.
pub fn internal(e: impl std::fmt::Display) -> Refusal {
    tracing::error!(error = %e, "internal error");
    refuse(StatusCode::INTERNAL_SERVER_ERROR, e)
}

/// An error of the protocol library as a refusal: the one mapping from
/// the library's errors to HTTP statuses. A rule's refusal gets the status
/// that names it (no such volume 404; not the caller's to do 403; a
/// clash with what is stored 409); other bad input is the client's (400);
/// a full disk 507; a refused step 422; anything else the server's (500).
pub fn protocol_refusal(e: &Error) -> Refusal {
    use crypt3d_protocol::Error as P;
    let status = match e {
        Error::Protocol(p) => match p {
            P::NoSuchVolume { .. } => StatusCode::NOT_FOUND,
            P::NotTheUploader { .. }
            | P::WriterUploadsDirectOnly { .. }
            | P::NotVolumeOwner { .. }
            | P::NotYourVolume { .. }
            | P::MayNotRender { .. }
            | P::Render(crypt3d_render::Error::EarlierEnrolment { .. }) => StatusCode::FORBIDDEN,
            P::VolumeExists { .. }
            | P::IdTaken { .. }
            | P::WriterExists { .. }
            | P::JobExists
            | P::PredecryptedAlready
            | P::AlreadyEnrolled { .. }
            | P::RevokedId { .. }
            | P::NotRevoked { .. }
            | P::NoPendingRender => StatusCode::CONFLICT,
            P::NotEnrolled { .. } => StatusCode::NOT_FOUND,
            P::TooManyJobs { .. } => StatusCode::TOO_MANY_REQUESTS,
            P::QueueFull => StatusCode::SERVICE_UNAVAILABLE,
            P::Render(_)
            | P::Volume { .. }
            | P::NotATrustedWriter { .. }
            | P::InvalidName { .. } => StatusCode::BAD_REQUEST,
            // The server's disk cannot hold the upload: retry later or elsewhere.
            P::NoSpace { .. } => StatusCode::INSUFFICIENT_STORAGE,
            _ => StatusCode::UNPROCESSABLE_ENTITY,
        },
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    };
    refuse(status, e)
}

/// An error as the refusal it should become: one that carries its status
/// ([`Error::Refused`]) keeps it; the protocol library's get theirs from
/// [`protocol_refusal`]; anything else is the server's (500).
pub fn error_reply(e: Error) -> Refusal {
    match e {
        Error::Refused { status, reason } => refuse(
            StatusCode::from_u16(status).unwrap_or(StatusCode::BAD_REQUEST),
            reason,
        ),
        e @ Error::Protocol(_) => protocol_refusal(&e),
        e => internal(e),
    }
}

/// Loads a server's TLS identity from `dir` and checks its role.
pub fn server_credentials(dir: &Path, role: Role) -> Result<Credentials> {
    let c = Credentials::load(dir)?;
    let id = c.identity()?;
    if id.role != role {
        return Err(Error::Config(format!(
            "{} holds the TLS identity of {}, not of the {} cloud",
            dir.display(),
            id.words(),
            role.as_str()
        )));
    }
    Ok(c)
}

/// Binds `listen`; once it accepts connections, writes the base URL to
/// `ready_file` (atomically). Returns the listener and the URL.
pub async fn bind(listen: &str, ready_file: Option<&Path>) -> Result<(TcpListener, String)> {
    bind_as(listen, ready_file, "https", "", None).await
}

/// [`bind`] for a listener of `scheme` whose URL ends in `path`; `what`
/// names a listener other than the server's own in errors.
async fn bind_as(
    listen: &str,
    ready_file: Option<&Path>,
    scheme: &str,
    path: &str,
    what: Option<&str>,
) -> Result<(TcpListener, String)> {
    let addr: SocketAddr = listen.parse().map_err(|_| {
        let of = what.map(|w| format!("{w} ")).unwrap_or_default();
        Error::Config(format!("{of}{listen:?} is not an address (HOST:PORT)"))
    })?;
    let l = TcpListener::bind(addr).await.map_err(|e| {
        let of = what.map(|w| format!(" for {w}")).unwrap_or_default();
        Error::Network(format!("listening{of} on {addr}: {e}"))
    })?;
    let local = l.local_addr().map_err(|e| Error::Network(e.to_string()))?;
    let url = if local.ip().is_ipv6() {
        format!("{scheme}://[{}]:{}{path}", local.ip(), local.port())
    } else {
        format!("{scheme}://{}:{}{path}", local.ip(), local.port())
    };
    if let Some(f) = ready_file {
        crypt3d_protocol::fsio::write_atomic(f, format!("{url}\n").as_bytes())?;
    }
    Ok((l, url))
}

/// Where a cloud serves its Prometheus metrics: plain HTTP (bind it to
/// loopback or the monitoring network).
#[derive(Debug, Clone)]
pub struct MetricsListen {
    /// `HOST:PORT` (port 0: any free port).
    pub listen: String,
    /// Where to write its URL (`http://HOST:PORT/metrics`) once it
    /// accepts connections.
    pub ready_file: Option<PathBuf>,
}

/// Starts serving `render`'s metrics as [`MetricsListen`] says (none
/// without one), until `shutdown`.
pub async fn spawn_metrics(
    m: Option<&MetricsListen>,
    render: Arc<dyn Fn() -> Result<String> + Send + Sync>,
    shutdown: watch::Receiver<bool>,
) -> Result<Option<tokio::task::JoinHandle<()>>> {
    let Some(m) = m else { return Ok(None) };
    let (l, url) = bind_as(
        &m.listen,
        m.ready_file.as_deref(),
        "http",
        "/metrics",
        Some("metrics"),
    )
    .await?;
    tracing::info!(%url, "metrics serving");
    Ok(Some(tokio::spawn(crate::metrics::serve(
        l, render, shutdown,
    ))))
}

/// A watch that turns true on SIGTERM or SIGINT.
pub fn shutdown_signal() -> Result<watch::Receiver<bool>> {
    use tokio::signal::unix::{SignalKind, signal};
    let (tx, rx) = watch::channel(false);
    let mut term = signal(SignalKind::terminate()).map_err(|e| Error::Config(e.to_string()))?;
    let mut int = signal(SignalKind::interrupt()).map_err(|e| Error::Config(e.to_string()))?;
    tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
        tracing::info!("shutting down: no new connections, finishing those in flight");
        let _ = tx.send(true);
    });
    Ok(rx)
}

/// Bits from a query pair.
pub fn query_u32(q: &[(String, String)], key: &str) -> Option<u32> {
    q.iter()
        .find(|(k, _)| k == key)
        .and_then(|(_, v)| v.parse().ok())
}

/// Text from a query pair.
pub fn query_str<'q>(q: &'q [(String, String)], key: &str) -> Option<&'q str> {
    q.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
}

/// A job id: 32 hex digits.
pub fn check_job_id(id: &str) -> std::result::Result<(), Refusal> {
    if id.len() == 32
        && id
            .bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
    {
        Ok(())
    } else {
        Err(refuse(
            StatusCode::BAD_REQUEST,
            format!("{id:?} is not a job id"),
        ))
    }
}

/// A job's row: its user, volume, mode, state, progress and error.
#[derive(Debug, Clone)]
pub struct JobRow {
    /// Whose.
    pub user: String,
    /// Which volume.
    pub volume: String,
    /// `per-sample` or `per-pixel`.
    pub mode: String,
    /// Where it stands.
    pub state: String,
    /// Work done.
    pub done: i64,
    /// Work in all.
    pub total: i64,
    /// Samples its partial render holds (once rendered).
    pub samples: i64,
    /// Why it failed.
    pub error: Option<String>,
}

/// The job `id`, if there is one.
pub fn job(db: &Db, id: &str) -> Result<Option<JobRow>> {
    let rows = db.tx(|t| {
        t.query(
            "SELECT user_id, volume, mode, state, done, total, error, samples FROM jobs WHERE id = $1",
            &[id.into()],
        )
    })?;
    rows.first()
        .map(|r| {
            Ok(JobRow {
                user: r[0].text("user_id")?,
                volume: r[1].text("volume")?,
                mode: r[2].text("mode")?,
                state: r[3].text("state")?,
                done: r[4].int("done")?,
                total: r[5].int("total")?,
                error: r[6].opt_text("error")?,
                samples: r[7].int("samples")?,
            })
        })
        .transpose()
}

/// Revokes `user` at this cloud in the transaction `t`
/// ([`users::revoke`]: its keys deleted, the id remembered where `users`
/// says), every job of the user that can still fail moved to `failed`
/// ([`jobs::fail_jobs_of`]), and the change audited as `actor`'s. Returns
/// the user's job ids (their files are the caller's to remove).
pub fn revoke_user<S: JobState>(
    users: &mut SqlUsers<'_>,
    (user, actor): (&str, &str),
    failed: S,
) -> Result<Vec<String>> {
    users::revoke(users, user)?;
    let jobs = jobs::fail_jobs_of(&mut SqlJobs::new(users.t), user, failed)?;
    crate::db::audit(
        users.t,
        actor,
        "revoke",
        user,
        &format!("{} jobs", jobs.len()),
    )?;
    Ok(jobs)
}

/// [`jobs::move_job`] in a transaction of its own.
pub fn set_job_state<S: JobState>(db: &Db, id: &str, to: S, error: Option<&str>) -> Result<bool> {
    db.tx(|t| jobs::move_job(&mut SqlJobs::new(t), id, to, error))
}

/// Records a job's progress.
pub fn set_job_progress(db: &Db, id: &str, done: u64, total: u64) -> Result<()> {
    db.tx(|t| {
        t.exec(
            "UPDATE jobs SET done = $1, total = $2, updated_at = $3 WHERE id = $4",
            &[
                Value::Int(done as i64),
                Value::Int(total as i64),
                crate::db::now().into(),
                id.into(),
            ],
        )
    })?;
    Ok(())
}

/// [`jobs::fail_interrupted`] in a transaction of its own.
pub fn fail_interrupted<S: JobState>(db: &Db, running: &[S], failed: S) -> Result<u64> {
    db.tx(|t| jobs::fail_interrupted(&mut SqlJobs::new(t), running, failed))
}

/// Expires the jobs that ended more than `retain` ago
/// ([`jobs::expirable`]): `remove(id)` deletes their files, then each
/// moves to `expired` and its stored request is dropped. Returns how many.
pub fn expire<S: JobState>(
    db: &Db,
    expired: S,
    retain: Duration,
    remove: impl Fn(&str),
) -> Result<usize> {
    let before = jobs::cutoff(crate::db::now(), retain);
    let ids = db.tx(|t| jobs::expirable(&mut SqlJobs::new(t), expired, before))?;
    for id in &ids {
        remove(id);
        db.tx(|t| {
            if jobs::move_job(&mut SqlJobs::new(t), id, expired, None)? {
                t.exec(
                    "UPDATE jobs SET request = $1 WHERE id = $2",
                    &[Vec::new().into(), id.as_str().into()],
                )?;
            }
            Ok(())
        })?;
    }
    Ok(ids.len())
}

/// Runs [`expire`] now and then (a quarter of `retain`, between a second
/// and ten minutes) until the server stops.
pub fn spawn_expiry(
    sweep: impl Fn() -> Result<usize> + Send + Sync + 'static,
    retain: Duration,
) -> tokio::task::JoinHandle<()> {
    spawn_sweep("ended jobs' results expired", sweep, retain)
}

/// Runs `sweep` every quarter of `period` (between a second and ten
/// minutes) until the server stops, logging `what` when it did something.
pub fn spawn_sweep(
    what: &'static str,
    sweep: impl Fn() -> Result<usize> + Send + Sync + 'static,
    period: Duration,
) -> tokio::task::JoinHandle<()> {
    let retain = period;
    let every = (retain / 4).clamp(Duration::from_secs(1), Duration::from_secs(600));
    let sweep = Arc::new(sweep);
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(every).await;
            let s = sweep.clone();
            match tokio::task::spawn_blocking(move || s()).await {
                Ok(Ok(0)) => {}
                Ok(Ok(n)) => tracing::info!(jobs = n, "{what}"),
                Ok(Err(e)) => tracing::warn!(error = %e, "{what}: the sweep failed"),
                Err(e) => tracing::warn!(error = %e, "the expiry task failed"),
            }
        }
    })
}

/// A job's status, as both clouds answer `GET /v1/jobs/ID`.
pub fn job_json(id: &str, j: &JobRow) -> crate::api::JobStatus {
    let n = |v: i64| u64::try_from(v).unwrap_or(0);
    crate::api::JobStatus {
        job: id.into(),
        volume: j.volume.clone(),
        mode: j.mode.clone(),
        state: j.state.clone(),
        done: n(j.done),
        total: n(j.total),
        samples: n(j.samples),
        error: j.error.clone(),
    }
}

/// A directory of the server's, made owner-only.
pub fn private_subdir(dir: &Path, name: &str) -> Result<PathBuf> {
    let d = dir.join(name);
    crypt3d_protocol::fsio::ensure_private_dir(&d)?;
    Ok(d)
}

/// Shared server state handed to handlers.
pub type Shared<T> = Arc<T>;

/// The refusal for a job that is not the caller's or does not exist (the
/// same, so that job ids of others cannot be probed).
pub fn refuse_job() -> Refusal {
    refuse(StatusCode::NOT_FOUND, "no such job of yours")
}

/// Connects a server to its cloud's queue and object store, and tells
/// the workers that the jobs in `interrupted` (left running by a stop,
/// failed on opening) are over.
pub(crate) async fn connect_scale(
    c: &crypt3d_workers::ScaleConfig,
    interrupted: &mut Vec<String>,
    cloud: &str,
) -> Result<crypt3d_workers::Scale> {
    let scale = c.connect().await.map_err(|e| {
        Error::Config(format!(
            "the {cloud} cloud's workers cannot be reached: {e}"
        ))
    })?;
    for id in std::mem::take(interrupted) {
        if let Err(e) = scale
            .end(
                &id,
                &format!("the {cloud} cloud restarted while the job ran"),
            )
            .await
        {
            tracing::warn!(job = %id, error = %e, "could not end an interrupted job's tasks");
        }
    }
    tracing::info!(store = scale.store().url(), "rendering on workers");
    Ok(scale)
}
