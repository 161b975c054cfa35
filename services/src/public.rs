//! The public cloud as a server (Figure 3's Store Keeper, Access Request
//! Processor, Volume Renderer and Volume, Key and Policy Store). The Key
//! Store, trusted writers, volume catalogue, Policy Store, render jobs and
//! audit log are in its database; volumes are files under `volumes/`,
//! each written under a fresh name, synced and renamed into place before
//! the catalogue row that points at it is committed.
//!
//! | endpoint | who may call | what |
//! |---|---|---|
//! | `GET /health` | any enrolled party | liveness |
//! | `POST /v1/admin/users/NAME?cert=FP&bits=N` | the KMA | store a user's server-side keys |
//! | `DELETE /v1/admin/users/NAME` | the KMA | revoke: delete them, fail the user's jobs |
//! | `POST`/`DELETE /v1/admin/writers/NAME` | the KMA | trusted writers |
//! | `PUT /v1/volumes/NAME?allow=U,V&replace=1` | the volume's owner | upload (re-encrypted or validated) |
//! | `POST /v1/volumes/NAME/policy` | the volume's owner | allow / deny users |
//! | `GET /v1/volumes` | a user | the volumes it may render |
//! | `POST /v1/volumes/NAME/render` | a user (the request's) | start a render job |
//! | `GET /v1/jobs/ID` | the job's user | state and progress |
//! | `GET /v1/jobs/ID/pixels` | the job's user | pre-decrypted pixels (per-pixel mode) |
//! | `GET /v1/private/next` | the private cloud | claim the next job being rendered or rendered |
//! | `GET /v1/private/partials/ID` | the private cloud | its partial render, streamed as its rays are rendered |
//! | `POST /v1/private/pixels/ID` | the private cloud | pre-decrypt its pixels |
//! | `POST /v1/private/done/ID` | the private cloud | report it finished or failed |
//! | `POST /v1/private/restarted` | the private cloud | release the jobs it claimed before it restarted |

use std::{
    collections::{BTreeSet, HashMap},
    io::Write as _,
    path::{Path, PathBuf},
    sync::{
        Arc,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use axum::{
    Extension, Router,
    extract::{Path as UrlPath, State},
};
use crypt3d_core::{KeyStore, ServerKeyBundle};
use crypt3d_protocol::{
    JobState, RenderJob, check_name,
    jobs::{self, JobLimits, JobStore},
    public::{self as proto, Uploader, rules},
    with_size,
};
use crypt3d_render::{
    messages::{
        ColourPredecryption, MAX_REQUEST_BYTES, Message, PartialRenderHead,
        PixelPredecryptionRequest, RenderRequest,
    },
    parties::AccessPolicy,
};
use http::StatusCode;
use tokio::sync::{Notify, Semaphore, watch};

use crate::{
    Error, Result, api,
    catalogue::{SqlCatalogue, SqlJobs, SqlUsers},
    common::{
        self, JobRow, ServerLimits, error_reply, internal, refuse_job, require_role, require_user,
    },
    db::{self, Db, Value},
    http::{self as h, PeerOf, QueryPairs, Refusal, Reply, RequestBody, Response, json, refuse},
    metrics::Metrics,
    pki::{Peer, Role, hex},
};

/// Where this cloud keeps users' keys, for refusals.
const PUBLIC_CLOUD: &str = "at the public cloud";

/// How to run a public cloud server.
#[derive(Debug, Clone)]
pub struct PublicConfig {
    /// Its directory (TLS identity, database by default, volumes).
    pub dir: PathBuf,
    /// `HOST:PORT` to listen on (port 0: any free port).
    pub listen: String,
    /// A database URL (`sqlite:PATH`); `DIR/cloud.db` by default.
    pub db: Option<String>,
    /// Where to write the base URL once it accepts connections.
    pub ready_file: Option<PathBuf>,
    /// Its caps.
    pub limits: ServerLimits,
    /// Render on workers (services/SCALE-OUT.md) rather than in this
    /// process.
    pub scale: Option<crypt3d_workers::ScaleConfig>,
    /// Where to serve Prometheus metrics ([`crate::metrics`]), if at all.
    pub metrics: Option<common::MetricsListen>,
}

/// A running public cloud's state.
#[derive(Debug)]
pub struct PublicServer {
    dir: PathBuf,
    db: Db,
    /// The seal key that opens the requests' permutation seeds.
    seal: crypt3d_render::SealSecretKey,
    /// The deployment's CA, which signed viewer requests' certificates
    /// must chain to (none until [`run`] loads it: then every signed
    /// request is refused).
    anchors: Vec<rustls::pki_types::TrustAnchor<'static>>,
    limits: ServerLimits,
    slots: Semaphore,
    /// Told when a job can be claimed by the private cloud.
    claimable: Notify,
    /// Told of every job's change of state or progress (long polls).
    changed: Notify,
    /// Set at SIGTERM: long polls answer at once, so that a stop does not
    /// wait on them.
    stopping: AtomicBool,
    /// The renders in progress, by job id: how far their partial render
    /// is written, and their cancellation.
    live: std::sync::Mutex<HashMap<String, Live>>,
    /// The workers' queue and store, when rendering is scaled out.
    scale: Option<crypt3d_workers::Scale>,
    /// Jobs a stop left running (failed on opening): their workers are
    /// told once the queue is reached.
    interrupted: Vec<String>,
    /// Its Prometheus metrics.
    metrics: Arc<Metrics>,
    /// This server's hold on its directory while it runs.
    _lock: crypt3d_protocol::fsio::ServerLock,
}

/// A render in progress.
#[derive(Debug, Clone)]
struct Live {
    flow: watch::Receiver<Flow>,
    cancel: Arc<AtomicBool>,
}

/// How much of a partial render is written (and flushed) so far. The
/// sender dropped before [`Flow::Done`] means the render failed.
#[derive(Debug, Clone, Copy)]
enum Flow {
    Writing(u64),
    Done(u64),
}

/// The partial render's file as the render writes it: every flush (one
/// per ray batch) publishes the bytes written so far, and fails once the
/// job is cancelled, which stops the render.
struct Published {
    out: std::io::BufWriter<std::fs::File>,
    written: u64,
    flow: watch::Sender<Flow>,
    cancel: Arc<AtomicBool>,
}

impl std::io::Write for Published {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let n = self.out.write(b)?;
        self.written += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.cancel.load(Ordering::Relaxed) {
            return Err(std::io::Error::other("the render job was cancelled"));
        }
        self.out.flush()?;
        self.flow.send_replace(Flow::Writing(self.written));
        Ok(())
    }
}

/// Runs the public cloud until SIGTERM.
pub async fn run(config: PublicConfig) -> Result<()> {
    let creds = common::server_credentials(&config.dir, Role::PublicCloud)?;
    let tls = creds.server_config()?;
    let mut server = PublicServer::open(&config.dir, config.db.as_deref(), config.limits.clone())?;
    server.anchors = creds.trust_anchors()?;
    if let Some(c) = &config.scale {
        server.scale = Some(common::connect_scale(c, &mut server.interrupted, "public").await?);
    }
    let server = Arc::new(server);
    let shutdown = common::shutdown_signal()?;
    let (listener, url) = common::bind(&config.listen, config.ready_file.as_deref()).await?;
    tracing::info!(%url, db = server.db.url(), "public cloud serving");
    let (s, mut stop) = (server.clone(), shutdown.clone());
    tokio::spawn(async move {
        if stop.wait_for(|v| *v).await.is_ok() {
            s.stopping.store(true, Ordering::Relaxed);
            s.changed.notify_waiters();
            s.claimable.notify_waiters();
        }
    });
    let (grace, timeouts) = (config.limits.grace, config.limits.timeouts);
    let s = server.clone();
    let expiry = common::spawn_expiry(
        move || {
            common::expire(&s.db, RenderJob::Expired, s.limits.retain, |id| {
                let _ = std::fs::remove_file(s.pixels_path(id));
            })
        },
        config.limits.retain,
    );
    let s = server.clone();
    let leases = common::spawn_sweep(
        "jobs failed: the private cloud's lease ran out",
        move || s.expire_leases(),
        config.limits.lease,
    );
    let s = server.clone();
    let render_metrics = Arc::new(move || s.metrics.render(&s.db));
    let metrics =
        common::spawn_metrics(config.metrics.as_ref(), render_metrics, shutdown.clone()).await?;
    let routes = router(server);
    h::serve(
        listener,
        tls,
        move |peer, req| {
            let routes = routes.clone();
            async move { h::route(&routes, peer, req).await }
        },
        shutdown,
        grace,
        timeouts,
        config.limits.max_connections,
    )
    .await;
    expiry.abort();
    leases.abort();
    if let Some(m) = metrics {
        let _ = m.await;
    }
    tracing::info!("public cloud stopped");
    Ok(())
}

/// The public cloud's endpoints (the table at the top of this module).
pub(crate) fn router(server: Arc<PublicServer>) -> Router {
    use axum::routing::{any, get, post, put};
    Router::new()
        .route("/health", get(|| async { health("public") }))
        .route("/v1/admin/users/{name}", post(enrol).delete(revoke))
        .route(
            "/v1/admin/writers/{name}",
            post(add_writer).delete(remove_writer),
        )
        .route("/v1/volumes", get(list))
        .route("/v1/volumes/{name}", put(upload))
        .route("/v1/volumes/{name}/policy", post(policy))
        .route("/v1/volumes/{name}/render", post(render))
        .route("/v1/jobs/{id}", get(job_status))
        .route("/v1/jobs/{id}/pixels", get(pixels))
        .route("/v1/private/next", get(next))
        .route("/v1/private/partials/{id}", get(partial))
        .route("/v1/private/pixels/{id}", post(predecrypt))
        .route("/v1/private/done/{id}", post(done))
        .route("/v1/private/restarted", post(restarted))
        .route("/v1/private/lease/{id}", post(renew))
        .route("/v1/relay/{*inner}", any(relay))
        .route_layer(axum::middleware::from_fn_with_state(
            server.metrics.clone(),
            crate::metrics::measure,
        ))
        .fallback(h::no_public_endpoint)
        .method_not_allowed_fallback(h::no_public_endpoint)
        .with_state(server)
}

/// The endpoints a signed request from the browser viewer may reach
/// through the private cloud's relay, answered as its user's own calls.
fn viewer_router(server: Arc<PublicServer>) -> Router {
    use axum::routing::{get, post};
    Router::new()
        .route("/v1/volumes", get(list))
        .route("/v1/volumes/{name}/render", post(render))
        .route("/v1/jobs/{id}", get(job_status))
        .route("/v1/jobs/{id}/pixels", get(pixels))
        .fallback(h::viewer_cannot)
        .method_not_allowed_fallback(h::viewer_cannot)
        .with_state(server)
}

/// `GET /health` at either cloud.
pub(crate) fn health(role: &str) -> Response {
    json(
        StatusCode::OK,
        &api::Health {
            status: "ok".into(),
            role: role.into(),
        },
    )
}

type Server = State<Arc<PublicServer>>;

async fn enrol(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
    QueryPairs(q): QueryPairs,
    body: RequestBody,
) -> Reply {
    s.enrol(&peer, &name, &q, body).await
}

async fn revoke(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
) -> Reply {
    s.revoke(&peer, &name).await
}

async fn add_writer(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
    QueryPairs(q): QueryPairs,
) -> Reply {
    s.writer(&peer, &name, Some(&q)).await
}

async fn remove_writer(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
) -> Reply {
    s.writer(&peer, &name, None).await
}

async fn list(State(s): Server, Extension(peer): PeerOf) -> Reply {
    s.list(&peer).await
}

async fn upload(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
    QueryPairs(q): QueryPairs,
    body: RequestBody,
) -> Reply {
    s.upload(&peer, &name, &q, body).await
}

async fn policy(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
    body: RequestBody,
) -> Reply {
    s.policy(&peer, &name, body).await
}

async fn render(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(name): UrlPath<String>,
    body: RequestBody,
) -> Reply {
    s.render(&peer, &name, body).await
}

async fn job_status(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(id): UrlPath<String>,
    QueryPairs(q): QueryPairs,
) -> Reply {
    s.job_status(&peer, &id, &q).await
}

async fn pixels(State(s): Server, Extension(peer): PeerOf, UrlPath(id): UrlPath<String>) -> Reply {
    s.pixels(&peer, &id).await
}

async fn next(State(s): Server, Extension(peer): PeerOf) -> Reply {
    s.next(&peer).await
}

async fn partial(State(s): Server, Extension(peer): PeerOf, UrlPath(id): UrlPath<String>) -> Reply {
    s.partial(&peer, &id).await
}

async fn predecrypt(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(id): UrlPath<String>,
    body: RequestBody,
) -> Reply {
    s.predecrypt(&peer, &id, body).await
}

async fn done(
    State(s): Server,
    Extension(peer): PeerOf,
    UrlPath(id): UrlPath<String>,
    body: RequestBody,
) -> Reply {
    s.done(&peer, &id, body).await
}

async fn restarted(State(s): Server, Extension(peer): PeerOf) -> Reply {
    s.restarted(&peer).await
}

async fn renew(State(s): Server, Extension(peer): PeerOf, UrlPath(id): UrlPath<String>) -> Reply {
    s.renew(&peer, &id).await
}

async fn relay(State(s): Server, Extension(peer): PeerOf, req: axum::extract::Request) -> Reply {
    s.relay(&peer, req).await
}

impl PublicServer {
    /// Opens the state at `dir`: the database (migrated), jobs a stopped
    /// server left running marked failed, leftover uploads and volume
    /// files no catalogue row names removed.
    pub fn open(dir: &Path, db_url: Option<&str>, limits: ServerLimits) -> Result<Self> {
        // First: a second server on this directory would clean up under
        // the one running there.
        let lock = crypt3d_protocol::fsio::ServerLock::acquire(dir, "public cloud")?;
        // Before anything else: without it no request can be rendered.
        let seal = proto::load_seal(dir)?;
        let mut db = Db::open(db_url, dir)?;
        db.hold_for("public cloud")?;
        let running = [
            RenderJob::Queued,
            RenderJob::Rendering,
            RenderJob::Streaming,
        ];
        let interrupted =
            db.tx(|t| JobStore::<RenderJob>::in_states(&mut SqlJobs::new(t), &running, None))?;
        let n = common::fail_interrupted(&db, &running, RenderJob::Failed)?;
        if n > 0 {
            tracing::warn!(jobs = n, "jobs interrupted by a stop were marked failed");
        }
        // A job the private cloud had claimed goes back to be claimed again.
        db.tx(|t| jobs::release_claims(&mut SqlJobs::new(t)))?;
        for sub in ["volumes", "partials", "pixels"] {
            common::private_subdir(dir, sub)?;
        }
        // Uploads are re-encrypted as they arrive, into volumes/; an
        // earlier version spooled them here first.
        remove_all(&dir.join("uploads"));
        // Only complete partial renders waiting for the private cloud stay.
        let waiting: BTreeSet<String> = db
            .tx(|t| {
                JobStore::<RenderJob>::in_states(&mut SqlJobs::new(t), &[RenderJob::Rendered], None)
            })?
            .iter()
            .map(|id| format!("{id}.3dpr"))
            .collect();
        if let Ok(rd) = std::fs::read_dir(dir.join("partials")) {
            for e in rd.flatten() {
                if !waiting.contains(&*e.file_name().to_string_lossy()) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let named: BTreeSet<String> = db
            .tx(|t| t.query("SELECT file FROM volumes", &[]))?
            .iter()
            .filter_map(|r| r[0].text("file").ok())
            .collect();
        if let Ok(rd) = std::fs::read_dir(dir.join("volumes")) {
            for e in rd.flatten() {
                let f = e.file_name().to_string_lossy().into_owned();
                if !named.contains(&f) {
                    tracing::info!(file = %f, "removing a volume file no catalogue entry names");
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            db,
            seal,
            anchors: Vec::new(),
            slots: Semaphore::new(limits.concurrent_jobs.max(1)),
            limits,
            claimable: Notify::new(),
            stopping: AtomicBool::new(false),
            changed: Notify::new(),
            live: std::sync::Mutex::new(HashMap::new()),
            scale: None,
            interrupted,
            metrics: Arc::new(Metrics::new(
                "public",
                RenderJob::ALL.iter().map(|s| s.as_str()).collect(),
                Some(RenderJob::Queued.as_str()),
            )),
            _lock: lock,
        })
    }

    pub(crate) fn db(&self) -> &Db {
        &self.db
    }

    async fn blocking<T: Send + 'static>(
        self: &Arc<Self>,
        f: impl FnOnce(&PublicServer) -> Result<T> + Send + 'static,
    ) -> Result<T> {
        let s = self.clone();
        tokio::task::spawn_blocking(move || f(&s))
            .await
            .map_err(|e| Error::Config(format!("a worker failed: {e}")))?
    }

    async fn enrol(
        self: &Arc<Self>,
        peer: &Peer,
        name: &str,
        q: &[(String, String)],
        body: RequestBody,
    ) -> Reply {
        common::enrol_user(
            &self.db,
            peer,
            (name, q, body),
            self.limits.timeouts.idle,
            |bits, keys| with_size!(bits, decode_server_keys, (keys)),
            (PUBLIC_CLOUD, true),
        )
        .await
    }

    async fn revoke(self: &Arc<Self>, peer: &Peer, name: &str) -> Reply {
        require_role(peer, Role::Kma)?;
        let (name, actor) = (name.to_string(), peer.identity.to_string());
        let jobs = self
            .blocking(move |s| {
                s.db.tx(|t| {
                    let mut users = SqlUsers {
                        t,
                        at: PUBLIC_CLOUD,
                        remember: true,
                    };
                    common::revoke_user(&mut users, (&name, &actor), RenderJob::Failed)
                })
            })
            .await
            .map_err(error_reply)?;
        for id in &jobs {
            if let Some(l) = self.live_render(id) {
                l.cancel.store(true, Ordering::Relaxed);
            }
            let _ = std::fs::remove_file(self.partial_path(id));
            let _ = std::fs::remove_file(self.pixels_path(id));
        }
        Ok(json(
            StatusCode::OK,
            &api::Revoked {
                revoked: true,
                jobs_failed: Some(jobs.len() as u64),
            },
        ))
    }

    /// Adds (with the query's `cert=`) or removes a trusted writer.
    async fn writer(
        self: &Arc<Self>,
        peer: &Peer,
        name: &str,
        add: Option<&[(String, String)]>,
    ) -> Reply {
        require_role(peer, Role::Kma)?;
        check_name(name, "writer id").map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
        let cert = add.map(common::query_cert).transpose()?;
        let add = cert.is_some();
        let (name, actor) = (name.to_string(), peer.identity.to_string());
        self.blocking(move |s| {
            s.db.tx(|t| {
                if let Some(cert) = cert {
                    rules::admit_writer(&mut SqlCatalogue(t), &name)?;
                    t.exec(
                        "INSERT INTO writers (name, added_at, cert) VALUES ($1, $2, $3)",
                        &[name.as_str().into(), db::now().into(), cert.into()],
                    )?;
                } else if t.exec(
                    "DELETE FROM writers WHERE name = $1",
                    &[name.as_str().into()],
                )? == 0
                {
                    return Err(refused(
                        StatusCode::NOT_FOUND,
                        "no trusted writer of that id",
                    ));
                }
                db::audit(
                    t,
                    &actor,
                    if add { "add-writer" } else { "revoke-writer" },
                    &name,
                    "",
                )
            })
        })
        .await
        .map_err(error_reply)?;
        Ok(json(StatusCode::OK, &api::Changed { changed: true }))
    }

    async fn upload(
        self: &Arc<Self>,
        peer: &Peer,
        name: &str,
        q: &[(String, String)],
        body: RequestBody,
    ) -> Reply {
        let checked = (|| {
            let (user, writer) = common::require_owner(&self.db, peer)?;
            check_name(name, "volume name").map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
            let allow: Vec<String> = common::query_str(q, "allow")
                .unwrap_or("")
                .split(',')
                .filter(|s| !s.is_empty())
                .map(String::from)
                .collect();
            for u in &allow {
                check_name(u, "user id").map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
            }
            Ok((user, writer, allow))
        })();
        let (user, writer, allow) = match checked {
            Ok(v) => v,
            Err(r) => {
                // Refused before its body was read: the client may still be
                // writing it, and should get the refusal, not a broken write.
                h::drain_body(body, self.limits.timeouts.idle).await;
                return Err(r);
            }
        };
        let replace = common::query_str(q, "replace").is_some_and(|v| v == "1" || v == "true");
        let token = hex(&rand_token());
        let name = name.to_string();
        let s = self.clone();
        let (r, bytes) = h::body_to_reader(
            body,
            self.limits.max_upload,
            self.limits.timeouts.idle,
            true,
            move |reader| s.store(&user, writer, &name, reader, &token, &allow, replace),
        )
        .await?;
        let mut v = r.map_err(error_reply)?;
        v.uploaded_bytes = bytes;
        Ok(json(StatusCode::CREATED, &v))
    }

    /// The upload, re-encrypted as it arrives, → `volumes/NAME.TOKEN.3dcv`
    /// and its catalogue row, or nothing at all.
    #[allow(clippy::too_many_arguments)]
    fn store(
        &self,
        user: &str,
        writer: bool,
        name: &str,
        upload: h::BodyReader,
        token: &str,
        allow: &[String],
        replace: bool,
    ) -> Result<api::Uploaded> {
        let file = format!("{name}.{token}.3dcv");
        let out = self.dir.join("volumes").join(&file);
        let r = self.store_inner(user, writer, name, upload, &file, &out, allow, replace);
        if r.is_err() {
            let _ = std::fs::remove_file(&out);
        }
        r
    }

    #[allow(clippy::too_many_arguments)]
    fn store_inner(
        &self,
        user: &str,
        writer: bool,
        name: &str,
        upload: h::BodyReader,
        file: &str,
        out: &Path,
        allow: &[String],
        replace: bool,
    ) -> Result<api::Uploaded> {
        // The header first: who owns the volume and what it costs are
        // known before any record is read.
        let incoming = proto::IncomingVolume::open(upload, Path::new("the uploaded volume"))?;
        let info = incoming.info().clone();
        if incoming.file_bytes() > self.limits.max_upload {
            return Err(refused(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "the volume is {} bytes, more than this server's limit of {} bytes",
                    incoming.file_bytes(),
                    self.limits.max_upload
                ),
            ));
        }
        let by = if writer {
            Uploader::Writer(user)
        } else {
            Uploader::User(user)
        };
        let bits = info.modulus_bits;
        let (keys, writers) = self.db.tx(|t| {
            let _ = rules::admit_volume(&mut SqlCatalogue(t), name, &info, by, replace)?;
            let keys = t.query(
                "SELECT name, keys FROM users WHERE bits = $1",
                &[Value::Int(bits.into())],
            )?;
            let writers: BTreeSet<String> = t
                .query("SELECT name FROM writers", &[])?
                .iter()
                .filter_map(|r| r[0].text("name").ok())
                .collect();
            Ok((keys, writers))
        })?;
        let ingested: Result<()> = with_size!(bits, ingest_rows, (&keys, &writers, incoming, out));
        ingested?;
        let info_json = serde_json::to_string(&info).map_err(|e| Error::Db(e.to_string()))?;
        let (old_file, allowed) = self.db.tx(|t| {
            let mut c = SqlCatalogue(t);
            let admitted = rules::admit_volume(&mut c, name, &info, by, replace)?;
            let grants = rules::grant_stored(&mut c, name, &admitted, allow)?;
            let old_file = t
                .query("SELECT file FROM volumes WHERE name = $1", &[name.into()])?
                .first()
                .map(|r| r[0].text("file"))
                .transpose()?;
            t.exec(
                "INSERT INTO volumes (name, owner, file, info, stored_at) VALUES ($1, $2, $3, $4, $5)
                 ON CONFLICT (name) DO UPDATE SET owner = $2, file = $3, info = $4, stored_at = $5",
                &[name.into(), user.into(), file.into(), info_json.clone().into(), db::now().into()],
            )?;
            db::audit(t, &format!("user {user}"), if old_file.is_some() { "replace" } else { "store" }, name, &format!("{} bits, {:?}", bits, info.dims))?;
            Ok((old_file, grants.users().map(String::from).collect::<Vec<_>>()))
        })?;
        if let Some(old_file) = &old_file {
            let _ = std::fs::remove_file(self.dir.join("volumes").join(old_file));
        }
        Ok(api::Uploaded {
            volume: name.into(),
            replaced: old_file.is_some(),
            allowed,
            info,
            uploaded_bytes: 0,
        })
    }

    async fn policy(self: &Arc<Self>, peer: &Peer, name: &str, body: RequestBody) -> Reply {
        let (user, _) = common::require_owner(&self.db, peer)?;
        let body = h::read_body(body, 1 << 16, self.limits.timeouts.idle).await?;
        let api::PolicyChange { allow, deny } = serde_json::from_slice(&body).map_err(|e| {
            refuse(
                StatusCode::BAD_REQUEST,
                format!("the policy change is not {{\"allow\": [ids], \"deny\": [ids]}}: {e}"),
            )
        })?;

        let name = name.to_string();
        let volume = name.clone();
        let r = self
            .blocking(move |s| {
                s.db.tx(|t| {
                    let grants = rules::change_grants(
                        &mut SqlCatalogue(t),
                        &name,
                        Uploader::User(&user),
                        &allow,
                        &deny,
                    )?;
                    db::audit(
                        t,
                        &format!("user {user}"),
                        "policy",
                        &name,
                        &format!("allow {allow:?} deny {deny:?}"),
                    )?;
                    Ok(grants.users().map(String::from).collect::<Vec<_>>())
                })
            })
            .await;
        match r {
            Ok(allowed) => Ok(json(StatusCode::OK, &api::Grants { volume, allowed })),
            Err(e) => Err(error_reply(e)),
        }
    }

    async fn list(self: &Arc<Self>, peer: &Peer) -> Reply {
        let user = require_user(&self.db, peer)?;
        let rows = self
            .blocking(move |s| {
                s.db.tx(|t| {
                    t.query(
                        "SELECT v.name, v.owner, v.info FROM volumes v JOIN grants g ON g.volume = v.name WHERE g.user_id = $1 ORDER BY v.name",
                        &[user.as_str().into()],
                    )
                })
            })
            .await
            .map_err(internal)?;
        let mut volumes = Vec::new();
        for r in rows {
            let info: proto::VolumeInfo =
                serde_json::from_str(&r[2].text("info").map_err(internal)?).map_err(internal)?;
            let mut entry = api::VolumeEntry::of(&r[0].text("name").map_err(internal)?, &info);
            entry.owner = r[1].text("owner").map_err(internal)?;
            volumes.push(entry);
        }
        Ok(json(StatusCode::OK, &api::VolumeList { volumes }))
    }

    async fn render(self: Arc<Self>, peer: &Peer, name: &str, body: RequestBody) -> Reply {
        require_user(&self.db, peer)?;
        let bytes = h::read_body(body, MAX_REQUEST_BYTES as u64, self.limits.timeouts.idle).await?;
        self.render_bytes(peer, name, bytes).await
    }

    /// A request signed in the browser viewer, passed on by the private
    /// cloud (its only caller): verified here against the user's enrolled
    /// certificate ([`crate::signed`]), so the private cloud cannot speak
    /// for a user, then answered as if the user had called the endpoint
    /// itself. Only the endpoints the viewer needs are reachable.
    async fn relay(self: Arc<Self>, peer: &Peer, req: axum::extract::Request) -> Reply {
        require_role(peer, Role::PrivateCloud)?;
        let (parts, body) = req.into_parts();
        let full = parts.uri.path_and_query().map_or("", |p| p.as_str());
        let inner = full
            .strip_prefix("/v1/relay")
            .filter(|p| p.starts_with("/v1/"))
            .ok_or_else(|| {
                refuse(
                    StatusCode::NOT_FOUND,
                    format!("the public cloud relays no {full}"),
                )
            })?
            .to_string();
        let body = h::read_body(body, MAX_REQUEST_BYTES as u64, self.limits.timeouts.idle).await?;
        let user = crate::signed::verify(
            &parts.headers,
            ("public", parts.method.as_str(), &inner),
            &body,
            &self.anchors,
        )?;
        let req = http::Request::builder()
            .method(parts.method)
            .uri(inner)
            .body(RequestBody::from(body))
            .map_err(|_| refuse(StatusCode::BAD_REQUEST, "an unreadable path"))?;
        Ok(h::route(&viewer_router(self), Some(Arc::new(user)), req).await)
    }

    async fn render_bytes(self: Arc<Self>, peer: &Peer, name: &str, bytes: Vec<u8>) -> Reply {
        let user = require_user(&self.db, peer)?;
        let req = RenderRequest::decode(&bytes, MAX_REQUEST_BYTES)
            .map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
        if req.user() != user {
            return Err(refuse(
                StatusCode::FORBIDDEN,
                format!(
                    "the request is {}'s, but this connection is {user}'s",
                    req.user()
                ),
            ));
        }
        let id = hex(&req.request_id());
        let mode = match req.colour_predecryption() {
            ColourPredecryption::PerPixel => "per-pixel",
            _ => "per-sample",
        };
        let (name, limits) = (name.to_string(), self.limits.clone());
        // The work is counted before the job is accepted: a request over
        // the limits is refused now, not accepted and failed later.
        let (n, u, r) = (name.clone(), user.clone(), req.clone());
        let samples = self
            .blocking(move |s| {
                let (file, _) = s.db.tx(|t| {
                    rules::authorise_render(&mut SqlCatalogue(t), &n, &u)?;
                    check_enrolment(t, &u, &r)?;
                    stored_volume(t, &n)?.ok_or_else(|| {
                        Error::Db("a catalogue row vanished in its transaction".into())
                    })
                })?;
                let volume = s.dir.join("volumes").join(file);
                Ok(proto::request_samples(
                    &volume,
                    &r,
                    crypt3d_render::RenderLimits::DEFAULT,
                )?)
            })
            .await
            .map_err(error_reply)?;
        let (uid, jid) = (user.clone(), id.clone());
        let r = self
            .blocking(move |s| {
                s.db.tx(|t| {
                    rules::authorise_render(&mut SqlCatalogue(t), &name, &uid)?;
                    let stored = stored_volume(t, &name)?
                        .ok_or_else(|| Error::Db("a catalogue row vanished in its transaction".into()))?;
                    jobs::admit_job::<RenderJob, _>(
                        &mut SqlJobs::new(t),
                        &jid,
                        &uid,
                        JobLimits {
                            per_user: limits.jobs_per_user,
                            queued: limits.max_queued,
                        },
                    )?;
                    let now = db::now();
                    t.exec(
                        "INSERT INTO jobs (id, user_id, volume, request, mode, state, done, total, error, created_at, updated_at, samples)
                         VALUES ($1, $2, $3, $4, $5, $6, 0, 0, NULL, $7, $7, $8)",
                        &[jid.as_str().into(), uid.as_str().into(), name.as_str().into(), bytes.into(), mode.into(), RenderJob::Queued.as_str().into(), now.into(), i64::try_from(samples).unwrap_or(i64::MAX).into()],
                    )?;
                    db::audit(t, &format!("user {uid}"), "render", &name, &jid)?;
                    Ok(stored)
                })
            })
            .await
            .map_err(error_reply)?;
        let s = self.clone();
        let job_id = id.clone();
        tokio::spawn(async move { s.run_job(job_id, r, req).await });
        Ok(json(
            StatusCode::ACCEPTED,
            &api::Accepted {
                job: id,
                state: RenderJob::Queued.as_str().into(),
            },
        ))
    }

    async fn run_job(self: Arc<Self>, id: String, (file, bits): (String, u32), req: RenderRequest) {
        let Ok(_permit) = self.slots.acquire().await else {
            return;
        };
        let (tx, rx) = watch::channel(Flow::Writing(0));
        let cancel = Arc::new(AtomicBool::new(false));
        let out = match create_private(&self.partial_path(&id)) {
            Ok(f) => f,
            Err(e) => {
                let _ =
                    common::set_job_state(&self.db, &id, RenderJob::Failed, Some(&e.to_string()));
                self.changed.notify_waiters();
                return;
            }
        };
        self.lock_live().insert(
            id.clone(),
            Live {
                flow: rx,
                cancel: cancel.clone(),
            },
        );
        if !self.transition(&id, RenderJob::Rendering) {
            self.lock_live().remove(&id);
            let _ = std::fs::remove_file(self.partial_path(&id));
            return;
        }
        self.claimable.notify_waiters();
        let out = Published {
            out: std::io::BufWriter::with_capacity(1 << 20, out),
            written: 0,
            flow: tx,
            cancel,
        };
        let r = match self.scale.clone() {
            Some(scale) => {
                self.clone()
                    .render_scaled(scale, &id, (&file, bits), req, out)
                    .await
            }
            None => {
                let jid = id.clone();
                self.blocking(move |s| {
                    let volume = s.dir.join("volumes").join(&file);
                    let (keys, policy) = s.keys_and_policy(&jid, bits)?;
                    let progress = s.progress_of(&jid);
                    let r: Result<Published> = with_size!(
                        bits,
                        render_rows,
                        (&keys, &policy, &s.seal, &volume, &req, out, progress)
                    );
                    s.complete_partial(&jid, r?)
                })
                .await
            }
        };
        self.lock_live().remove(&id);
        match r {
            Ok((true, bytes)) => {
                tracing::info!(job = %id, bytes, "rendered");
                self.changed.notify_waiters();
                self.claimable.notify_waiters();
            }
            Ok((false, _)) => {
                let _ = std::fs::remove_file(self.partial_path(&id));
            }
            Err(e) => {
                tracing::warn!(job = %id, error = %e, "render failed");
                let _ = std::fs::remove_file(self.partial_path(&id));
                let _ =
                    common::set_job_state(&self.db, &id, RenderJob::Failed, Some(&e.to_string()));
                self.changed.notify_waiters();
            }
        }
    }

    /// Job `id`'s render by the workers: the head made here, the job's
    /// description (the request, the user's server keys) and the volume
    /// put in the store, the pieces written to `out` as they are gathered.
    async fn render_scaled(
        self: Arc<Self>,
        scale: crypt3d_workers::Scale,
        id: &str,
        (file, bits): (&str, u32),
        req: RenderRequest,
        out: Published,
    ) -> Result<(bool, u64)> {
        let volume = self.dir.join("volumes").join(file);
        let (jid, v, r) = (id.to_string(), volume.clone(), req.clone());
        let key = format!("volumes/{file}");
        let (head, mut job) = self
            .blocking(move |s| {
                let (keys, policy) = s.keys_and_policy(&jid, bits)?;
                let head: Result<PartialRenderHead> =
                    with_size!(bits, head_rows, (&keys, &policy, &s.seal, &v, &r));
                let user = r.user();
                let server_keys = keys
                    .iter()
                    .find(|k| k[0].text("name").is_ok_and(|n| n == user))
                    .map(|k| k[1].blob("keys"))
                    .transpose()?
                    .ok_or_else(|| Error::Db(format!("no Key Store row for {user}")))?;
                Ok((
                    head?,
                    crypt3d_workers::PublicJob {
                        request: r.encode()?,
                        user: user.to_string(),
                        bits,
                        server_keys,
                        volume: key,
                        version: crypt3d_workers::ObjectVersion {
                            size: 0,
                            e_tag: None,
                        },
                    },
                ))
            })
            .await?;
        let scaled = |e: crypt3d_workers::Error| Error::Config(e.to_string());
        job.version = scale
            .ensure_volume(&job.volume, &volume)
            .await
            .map_err(scaled)?;
        let cancel = out.cancel.clone();
        // Pieces are written as they come (one flush each, to a local
        // file), as the single process's batches are.
        let out = scale
            .render(id, &job, &head, out, self.progress_of(id), || {
                cancel.load(Ordering::Relaxed)
            })
            .await
            .map_err(scaled)?;
        let jid = id.to_string();
        self.blocking(move |s| s.complete_partial(&jid, out)).await
    }

    /// Reports job `id`'s progress `(done, total)` to the database and
    /// the long polls, at most twice a second (and at the end).
    fn progress_of<'a>(&'a self, id: &'a str) -> impl FnMut(u64, u64) + 'a {
        let mut last = Instant::now();
        move |d: u64, t: u64| {
            if last.elapsed() > Duration::from_millis(500) || d == t {
                last = Instant::now();
                let _ = common::set_job_progress(&self.db, id, d, t);
                self.changed.notify_waiters();
            }
        }
    }

    /// A partial render written whole: flushed, made durable, and the job
    /// moved on (claimable, or, claimed while it streamed, sent); the
    /// stream's end is told after the state has moved. Whether the job
    /// moved (it was cancelled otherwise), and the bytes written.
    fn complete_partial(&self, id: &str, mut out: Published) -> Result<(bool, u64)> {
        let path = self.partial_path(id);
        let io = |e| Error::Protocol(crypt3d_protocol::Error::io("writing", &path, e));
        out.out.flush().map_err(io)?;
        out.out.get_ref().sync_all().map_err(io)?;
        // (Both moves are tried: one of them is allowed from the state the
        // job is in.)
        let moved = self.transition_db(id, RenderJob::Rendered)
            || self.transition_db(id, RenderJob::Sending);
        if moved && let Ok(Some(row)) = common::job(&self.db, id) {
            self.metrics
                .rendered(u64::try_from(row.samples).unwrap_or(0));
        }
        out.flow.send_replace(Flow::Done(out.written));
        Ok((moved, out.written))
    }

    fn lock_live(&self) -> std::sync::MutexGuard<'_, HashMap<String, Live>> {
        // A panic elsewhere while it was held leaves the map usable.
        self.live
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn live_render(&self, id: &str) -> Option<Live> {
        self.lock_live().get(id).cloned()
    }

    /// The Key Store rows of size `bits` and the policy of job `id`'s volume.
    fn keys_and_policy(&self, id: &str, bits: u32) -> Result<(Vec<db::Row>, AccessPolicy)> {
        self.db.tx(|t| {
            let keys = t.query(
                "SELECT name, keys FROM users WHERE bits = $1",
                &[Value::Int(bits.into())],
            )?;
            let volume = t.query(
                "SELECT volume, user_id FROM jobs WHERE id = $1",
                &[id.into()],
            )?;
            let r = volume
                .first()
                .ok_or_else(|| Error::Db("the job vanished".into()))?;
            let (volume, user) = (r[0].text("volume")?, r[1].text("user_id")?);
            // Access again, now: a user denied since the job was accepted
            // is not served.
            let policy = rules::authorise_render(&mut SqlCatalogue(t), &volume, &user)?;
            Ok((keys, policy))
        })
    }

    /// Moves job `id` to `to` (from a state that allows it), telling the
    /// long polls; false if the job was in no such state.
    fn transition(&self, id: &str, to: RenderJob) -> bool {
        let moved = self.transition_db(id, to);
        if moved {
            self.changed.notify_waiters();
        }
        moved
    }

    fn transition_db(&self, id: &str, to: RenderJob) -> bool {
        self.db
            .tx(|t| jobs::move_job(&mut SqlJobs::new(t), id, to, None))
            .unwrap_or(false)
    }

    fn partial_path(&self, id: &str) -> PathBuf {
        self.dir.join("partials").join(format!("{id}.3dpr"))
    }

    fn pixels_path(&self, id: &str) -> PathBuf {
        self.dir.join("pixels").join(format!("{id}.3dpx"))
    }

    async fn user_job(
        self: &Arc<Self>,
        peer: &Peer,
        id: &str,
    ) -> std::result::Result<JobRow, Refusal> {
        let user = require_user(&self.db, peer)?;
        common::check_job_id(id)?;
        let id = id.to_string();
        let j = self
            .blocking(move |s| common::job(&s.db, &id))
            .await
            .map_err(internal)?;
        match j {
            Some(j) if j.user == user => Ok(j),
            _ => Err(refuse_job()),
        }
    }

    /// A job's state; with `after=STATE&done=N&wait_ms=T`, the answer
    /// waits (up to T ms, at most 10 s) until the state or the progress
    /// differs from those.
    async fn job_status(self: &Arc<Self>, peer: &Peer, id: &str, q: &[(String, String)]) -> Reply {
        let wait = common::query_u32(q, "wait_ms").map_or(0, |w| w.min(10_000));
        let deadline = Instant::now() + Duration::from_millis(wait.into());
        let after = common::query_str(q, "after").map(String::from);
        let done = common::query_str(q, "done").and_then(|d| d.parse::<i64>().ok());
        loop {
            let notified = self.changed.notified();
            let j = self.user_job(peer, id).await?;
            let same =
                after.as_deref() == Some(j.state.as_str()) && done.is_none_or(|d| d == j.done);
            let left = deadline.saturating_duration_since(Instant::now());
            if !same || left.is_zero() || self.stopping.load(Ordering::Relaxed) {
                return Ok(json(StatusCode::OK, &common::job_json(id, &j)));
            }
            let _ = tokio::time::timeout(left.min(Duration::from_secs(1)), notified).await;
        }
    }

    async fn pixels(self: &Arc<Self>, peer: &Peer, id: &str) -> Reply {
        let j = self.user_job(peer, id).await?;
        if j.mode != "per-pixel" {
            return Err(refuse(
                StatusCode::CONFLICT,
                "this job pre-decrypts per sample: its image needs no pixels from here",
            ));
        }
        match h::file_body(&self.pixels_path(id)).await {
            Ok((body, len)) => {
                let mut r = hyper::Response::new(body);
                r.headers_mut()
                    .insert(http::header::CONTENT_LENGTH, len.into());
                Ok(r)
            }
            Err(_) if j.state == RenderJob::Failed.as_str() => Err(refuse(
                StatusCode::CONFLICT,
                format!("the job failed: {}", j.error.unwrap_or_default()),
            )),
            Err(_) if j.state == RenderJob::Expired.as_str() => Err(expired(self.limits.retain)),
            Err(_) => Ok(json(StatusCode::ACCEPTED, &common::job_json(id, &j))),
        }
    }

    async fn next(self: &Arc<Self>, peer: &Peer) -> Reply {
        require_role(peer, Role::PrivateCloud)?;
        let deadline = Instant::now() + self.limits.poll_wait;
        loop {
            let notified = self.claimable.notified();
            let claimed = self
                .blocking(|s| {
                    // A job being rendered is claimed too: its partial
                    // render streams to the private cloud as it is made.
                    s.db.tx(|t| jobs::claim_next(&mut SqlJobs::new(t)))
                })
                .await
                .map_err(internal)?;
            if let Some(id) = claimed {
                // The job's user, long-polling, hears of the claim.
                self.changed.notify_waiters();
                return Ok(json(
                    StatusCode::OK,
                    &api::Claim {
                        job: Some(id),
                        lease_s: Some(self.limits.lease.as_secs_f64()),
                    },
                ));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || self.stopping.load(Ordering::Relaxed) {
                return Ok(json(
                    StatusCode::OK,
                    &api::Claim {
                        job: None,
                        lease_s: None,
                    },
                ));
            }
            let _ = tokio::time::timeout(left.min(Duration::from_secs(2)), notified).await;
        }
    }

    /// The private cloud started afresh: the jobs it had claimed and not
    /// reported go back to be claimed again (a rendered one from its file;
    /// one still rendering streams again from its start).
    async fn restarted(self: &Arc<Self>, peer: &Peer) -> Reply {
        require_role(peer, Role::PrivateCloud)?;
        let n = self
            .blocking(|s| {
                s.db.tx(|t| {
                    let n = jobs::release_claims(&mut SqlJobs::new(t))?;
                    db::audit(
                        t,
                        "private private-cloud",
                        "restarted",
                        "",
                        &format!("{n} jobs released"),
                    )?;
                    Ok(n)
                })
            })
            .await
            .map_err(internal)?;
        self.changed.notify_waiters();
        self.claimable.notify_waiters();
        Ok(json(StatusCode::OK, &api::Released { released: n }))
    }

    /// The private cloud renews its lease on a job it works on.
    async fn renew(self: &Arc<Self>, peer: &Peer, id: &str) -> Reply {
        self.private_job(peer, id).await?;
        let id = id.to_string();
        let renewed = self
            .blocking(move |s| s.db.tx(|t| jobs::renew_lease(&mut SqlJobs::new(t), &id)))
            .await
            .map_err(internal)?;
        if !renewed {
            return Err(refuse(
                StatusCode::CONFLICT,
                "the job is not claimed by the private cloud",
            ));
        }
        Ok(json(StatusCode::OK, &api::Ack { ok: true }))
    }

    /// Fails the jobs the private cloud claimed and then went silent on
    /// for longer than the lease (a private cloud that never comes back
    /// would otherwise hold their places forever). Returns how many.
    fn expire_leases(&self) -> Result<usize> {
        let lease = self.limits.lease;
        let before = jobs::cutoff(db::now(), lease);
        let msg = format!(
            "the private cloud claimed the job and then sent no word for {} s; \
             render it again",
            lease.as_secs()
        );
        let ids = self.db.tx(|t| {
            let ids = jobs::lapsed_leases(&mut SqlJobs::new(t), before)?;
            for id in &ids {
                jobs::move_job(&mut SqlJobs::new(t), id, RenderJob::Failed, Some(&msg))?;
                db::audit(t, "public public-cloud", "lease-expired", id, &msg)?;
            }
            Ok(ids)
        })?;
        for id in &ids {
            let _ = std::fs::remove_file(self.partial_path(id));
        }
        if !ids.is_empty() {
            self.changed.notify_waiters();
        }
        Ok(ids.len())
    }

    async fn private_job(
        self: &Arc<Self>,
        peer: &Peer,
        id: &str,
    ) -> std::result::Result<JobRow, Refusal> {
        require_role(peer, Role::PrivateCloud)?;
        common::check_job_id(id)?;
        let id = id.to_string();
        let j = self
            .blocking(move |s| common::job(&s.db, &id))
            .await
            .map_err(internal)?;
        match j {
            Some(j) if RenderJob::parse(&j.state).is_some_and(RenderJob::is_claimed) => Ok(j),
            Some(j) if j.state == RenderJob::Failed.as_str() => Err(refuse(
                StatusCode::CONFLICT,
                format!("the job failed: {}", j.error.unwrap_or_default()),
            )),
            Some(_) => Err(refuse(
                StatusCode::CONFLICT,
                "the job is not claimed by the private cloud",
            )),
            None => Err(refuse_job()),
        }
    }

    async fn partial(self: &Arc<Self>, peer: &Peer, id: &str) -> Reply {
        // The render's progress first: if it is gone, the file is whole.
        let live = self.live_render(id);
        self.private_job(peer, id).await?;
        let path = self.partial_path(id);
        if let Some(live) = live {
            let f = tokio::fs::File::open(&path).await.map_err(internal)?;
            return Ok(hyper::Response::new(h::follow_body(
                f,
                live.flow,
                |f| match f {
                    Flow::Writing(n) => (*n, false),
                    Flow::Done(n) => (*n, true),
                },
            )));
        }
        let (body, len) = h::file_body(&path).await.map_err(internal)?;
        let mut r = hyper::Response::new(body);
        r.headers_mut()
            .insert(http::header::CONTENT_LENGTH, len.into());
        Ok(r)
    }

    async fn predecrypt(self: &Arc<Self>, peer: &Peer, id: &str, body: RequestBody) -> Reply {
        let j = match self.private_job(peer, id).await {
            Ok(j) if j.mode != "per-pixel" => Err(refuse(
                StatusCode::CONFLICT,
                "the job pre-decrypts per sample",
            )),
            r => r,
        };
        if let Err(r) = j {
            // The pixels (megabytes) may still be on their way.
            h::drain_body(body, self.limits.timeouts.idle).await;
            return Err(r);
        }
        // One pre-decryption per job, claimed before the body is read: a
        // second submission (a retry, or pixels the private cloud chose)
        // is refused, even while the first is still being worked on.
        let claimed = self
            .db
            .tx(|t| jobs::claim_predecryption::<RenderJob, _>(&mut SqlJobs::new(t), id));
        if let Err(e) = claimed {
            h::drain_body(body, self.limits.timeouts.idle).await;
            return Err(error_reply(e));
        }
        let max = crypt3d_protocol::user::MAX_MESSAGE;
        let bytes = h::read_body(body, max, self.limits.timeouts.idle).await?;
        let id = id.to_string();
        self.blocking(move |s| {
            let req = PixelPredecryptionRequest::decode(
                &bytes,
                usize::try_from(max).unwrap_or(usize::MAX),
            )?;
            if hex(&req.header().request_id()) != id {
                return Err(refused(
                    StatusCode::BAD_REQUEST,
                    "the pixels are of another job",
                ));
            }
            let (rows, (file, bits)) = s.db.tx(|t| {
                let rows = t.query(
                    "SELECT request, volume FROM jobs WHERE id = $1",
                    &[id.as_str().into()],
                )?;
                let r = rows
                    .first()
                    .ok_or_else(|| Error::Db("the job vanished".into()))?;
                let (request, volume) = (r[0].blob("request")?, r[1].text("volume")?);
                let stored = stored_volume(t, &volume)?
                    .ok_or_else(|| refused(StatusCode::CONFLICT, "the volume was removed"))?;
                Ok((request, stored))
            })?;
            let rendered = RenderRequest::decode(&rows, MAX_REQUEST_BYTES)?;
            let volume = s.dir.join("volumes").join(file);
            // Access and keys again, now: a revoked user's pixels are not
            // pre-decrypted.
            let (keys, policy) = s.keys_and_policy(&id, bits)?;
            let out: Result<Vec<u8>> = with_size!(
                bits,
                predecrypt_rows,
                (&keys, &policy, &volume, &rendered, &req)
            );
            let out = out?;
            crypt3d_protocol::fsio::write_atomic(&s.pixels_path(&id), &out)?;
            s.db.audit("private private-cloud", "predecrypt", &id, "")?;
            Ok(())
        })
        .await
        .map_err(error_reply)?;
        Ok(json(
            StatusCode::OK,
            &api::Predecrypted { predecrypted: true },
        ))
    }

    async fn done(self: &Arc<Self>, peer: &Peer, id: &str, body: RequestBody) -> Reply {
        self.private_job(peer, id).await?;
        let body = h::read_body(body, 1 << 16, self.limits.timeouts.idle).await?;
        let api::DoneReport { error } =
            serde_json::from_slice(&body).map_err(|e| refuse(StatusCode::BAD_REQUEST, e))?;
        let id = id.to_string();
        self.blocking(move |s| {
            let _ = std::fs::remove_file(s.partial_path(&id));
            match error {
                None => common::set_job_state(&s.db, &id, RenderJob::Finished, None),
                Some(e) => common::set_job_state(
                    &s.db,
                    &id,
                    RenderJob::Failed,
                    Some(&format!("the private cloud: {e}")),
                ),
            }
        })
        .await
        .map_err(internal)?;
        self.changed.notify_waiters();
        Ok(json(StatusCode::OK, &api::Ack { ok: true }))
    }
}

/// The refusal for an expired job's results.
pub(crate) fn expired(retain: Duration) -> Refusal {
    refuse(
        StatusCode::GONE,
        format!(
            "the job's results were deleted: this server keeps them {} s after the job ends",
            retain.as_secs()
        ),
    )
}

/// An error that carries the HTTP refusal it should become.
fn refused(status: StatusCode, reason: impl Into<String>) -> Error {
    Error::Refused {
        status: status.as_u16(),
        reason: reason.into(),
    }
}

/// The catalogue's file of volume `name` and its modulus size (from the
/// header, recorded when it was stored), if it is stored.
fn stored_volume(t: &mut dyn db::Sql, name: &str) -> Result<Option<(String, u32)>> {
    let rows = t.query(
        "SELECT file, info FROM volumes WHERE name = $1",
        &[name.into()],
    )?;
    let Some(r) = rows.first() else {
        return Ok(None);
    };
    let info: proto::VolumeInfo = serde_json::from_str(&r[1].text("info")?)
        .map_err(|e| Error::Db(format!("a catalogue entry does not decode: {e}")))?;
    Ok(Some((r[0].text("file")?, info.modulus_bits)))
}

fn rand_token() -> [u8; 16] {
    let mut t = [0u8; 16];
    // A name for a temporary file, not a secret: on failure the clock
    // makes one unique enough (create_new refuses a clash).
    if getrandom::fill(&mut t).is_err() {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        t = n.to_le_bytes();
    }
    t
}

fn remove_all(dir: &Path) {
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Refuses, before a job is made, a request of `user` made under the keys
/// of an earlier enrolment of the id (its enrolment id is not that of the
/// server shares held now).
fn check_enrolment(t: &mut dyn db::Sql, user: &str, req: &RenderRequest) -> Result<()> {
    let rows = t.query(
        "SELECT bits, keys FROM users WHERE name = $1",
        &[user.into()],
    )?;
    let Some(row) = rows.first() else {
        return Err(
            crypt3d_protocol::Error::Render(crypt3d_render::Error::Revoked { user: user.into() })
                .into(),
        );
    };
    let bits = u32::try_from(row[0].int("bits")?)
        .map_err(|_| Error::Db("a users row has no key size".into()))?;
    let keys = row[1].blob("keys")?;
    let held = with_size!(bits, enrolment_of, (&keys, user))?;
    if held != req.enrolment() {
        return Err(
            crypt3d_protocol::Error::Render(crypt3d_render::Error::EarlierEnrolment {
                user: user.into(),
            })
            .into(),
        );
    }
    Ok(())
}

fn enrolment_of<const H: usize, const L: usize, const W: usize>(
    bytes: &[u8],
    user: &str,
) -> Result<crypt3d_core::EnrolmentId> {
    Ok(server_keys_row::<W>(bytes)?.enrolment_id(user))
}

/// A `users` row's server-side keys.
fn server_keys_row<const W: usize>(bytes: &[u8]) -> Result<ServerKeyBundle<W>> {
    postcard::from_bytes(bytes)
        .map_err(|e| Error::Db(format!("a Key Store row does not decode: {e}")))
}

fn decode_server_keys<const H: usize, const L: usize, const W: usize>(bytes: &[u8]) -> Result<()> {
    postcard::from_bytes::<ServerKeyBundle<W>>(bytes)
        .map(drop)
        .map_err(|e| {
            Error::Config(format!(
                "the server-side keys do not decode at that size: {e}"
            ))
        })
}

fn keystore<const W: usize>(rows: &[db::Row]) -> Result<KeyStore<W>> {
    let mut ks = KeyStore::<W>::new();
    for r in rows {
        let keys = server_keys_row::<W>(&r[1].blob("keys")?)?;
        ks.insert(&r[0].text("name")?, keys)
            .map_err(|e| Error::Db(e.to_string()))?;
    }
    Ok(ks)
}

fn ingest_rows<const H: usize, const L: usize, const W: usize>(
    rows: &[db::Row],
    writers: &BTreeSet<String>,
    incoming: proto::IncomingVolume<h::BodyReader>,
    out: &Path,
) -> Result<()> {
    let keys = keystore::<W>(rows)?;
    Ok(incoming.ingest::<H, L, W>(&keys, |o| writers.contains(o), out, |_, _| {})?)
}

#[allow(clippy::too_many_arguments)]
fn head_rows<const H: usize, const L: usize, const W: usize>(
    rows: &[db::Row],
    policy: &AccessPolicy,
    seal: &crypt3d_render::SealSecretKey,
    volume: &Path,
    req: &RenderRequest,
) -> Result<PartialRenderHead> {
    let keys = keystore::<W>(rows)?;
    Ok(proto::stored_head::<H, L, W>(
        volume, &keys, policy, seal, req,
    )?)
}

#[allow(clippy::too_many_arguments)]
fn render_rows<const H: usize, const L: usize, const W: usize>(
    rows: &[db::Row],
    policy: &AccessPolicy,
    seal: &crypt3d_render::SealSecretKey,
    volume: &Path,
    req: &RenderRequest,
    out: Published,
    progress: impl FnMut(u64, u64),
) -> Result<Published> {
    let keys = keystore::<W>(rows)?;
    Ok(proto::render_stored_stream::<H, L, W, _>(
        volume, &keys, policy, seal, req, out, progress,
    )?)
}

/// A new owner-only file (replacing any earlier one).
fn create_private(path: &Path) -> Result<std::fs::File> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut o, 0o600);
    o.open(path)
        .map_err(|e| Error::Protocol(crypt3d_protocol::Error::io("creating", path, e)))
}

fn predecrypt_rows<const H: usize, const L: usize, const W: usize>(
    rows: &[db::Row],
    policy: &AccessPolicy,
    volume: &Path,
    rendered: &RenderRequest,
    req: &PixelPredecryptionRequest,
) -> Result<Vec<u8>> {
    let keys = keystore::<W>(rows)?;
    Ok(proto::predecrypt_stored::<H, L, W>(
        volume, &keys, policy, rendered, req,
    )?)
}
