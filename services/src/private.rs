//! The private cloud as a server (Figure 3's Rendering Finisher). It
//! claims each job from the public cloud as its render starts (so only it
//! ever receives a partial render), composites the partial render as it
//! streams in, sends per-pixel colour
//! pixels back for pre-decryption, and hands the encrypted image to the
//! job's user only. Its users (with the opacity keys and colour master
//! public keys the KMA gave it), jobs and audit log are in its database.
//!
//! | endpoint | who may call | what |
//! |---|---|---|
//! | `GET /health` | any enrolled party | liveness |
//! | `POST /v1/admin/users/NAME?cert=FP&bits=N` | the KMA | serve a user |
//! | `DELETE /v1/admin/users/NAME` | the KMA | stop serving them, fail their jobs |
//! | `GET /v1/jobs/ID` | the job's user | state and progress |
//! | `GET /v1/images/ID` | the job's user | the encrypted image |

use std::{
    path::PathBuf,
    sync::Arc,
    time::{Duration, Instant},
};

use axum::{
    Extension, Router,
    extract::{Path as UrlPath, State},
};
use crypt3d_protocol::{FinishJob, JobState, PrivateShare, jobs, private as proto, with_size};
use http::{Method, StatusCode};
use tokio::sync::Semaphore;

use crate::{
    Error, Result,
    catalogue::{SqlJobs, SqlUsers},
    common::{self, ServerLimits, internal, refuse_job, require_role, require_user},
    db::{self, Db, Value},
    http::{
        self as h, Client, PeerOf, QueryPairs, Refusal, Reply, RequestBody, Response, json, refuse,
    },
    pki::{Peer, Role},
};

/// How to run a private cloud server.
#[derive(Debug, Clone)]
pub struct PrivateConfig {
    /// Its directory (TLS identity, database by default, images).
    pub dir: PathBuf,
    /// `HOST:PORT` to listen on (port 0: any free port).
    pub listen: String,
    /// The public cloud's URL.
    pub public: String,
    /// A database URL (`sqlite:PATH`); `DIR/cloud.db` by default.
    pub db: Option<String>,
    /// Where to write the base URL once it accepts connections.
    pub ready_file: Option<PathBuf>,
    /// Its caps.
    pub limits: ServerLimits,
    /// The browser viewer's listener, if it serves one.
    pub viewer: Option<crate::viewer::ViewerConfig>,
    /// A record of every byte this cloud receives (tests and audits; see
    /// [`crate::http::Tap`]); `None` in service.
    pub tap: Option<crate::http::Tap>,
    /// Composite on workers (services/SCALE-OUT.md) rather than in this
    /// process.
    pub scale: Option<crypt3d_workers::ScaleConfig>,
    /// Where to serve Prometheus metrics ([`crate::metrics`]), if at all.
    pub metrics: Option<common::MetricsListen>,
}

/// A running private cloud's state.
#[derive(Debug)]
pub struct PrivateServer {
    dir: PathBuf,
    db: Db,
    limits: ServerLimits,
    public: Client,
    slots: Arc<Semaphore>,
    /// The deployment's CA, which signed viewer requests' certificates
    /// must chain to.
    anchors: Vec<rustls::pki_types::TrustAnchor<'static>>,
    /// The workers' queue and store, when compositing is scaled out.
    scale: Option<crypt3d_workers::Scale>,
    /// Its Prometheus metrics.
    metrics: Arc<crate::metrics::Metrics>,
    /// This server's hold on its directory while it runs.
    _lock: crypt3d_protocol::fsio::ServerLock,
}

/// Runs the private cloud until SIGTERM.
pub async fn run(config: PrivateConfig) -> Result<()> {
    // First: a second server on this directory would clean up under the
    // one running there.
    let lock = crypt3d_protocol::fsio::ServerLock::acquire(&config.dir, "private cloud")?;
    let creds = common::server_credentials(&config.dir, Role::PrivateCloud)?;
    let tls = creds.server_config()?;
    let public =
        Client::new(&creds, &config.public, Role::PublicCloud)?.with_tap(config.tap.clone());
    let mut db = Db::open(config.db.as_deref(), &config.dir)?;
    db.hold_for("private cloud")?;
    // Jobs it was finishing when it stopped are done again from the
    // start: the public cloud gives them out anew (below).
    common::fail_interrupted(
        &db,
        &[FinishJob::Finishing, FinishJob::Predecrypting],
        FinishJob::Failed,
    )?;
    common::private_subdir(&config.dir, "images")?;
    // (A job given out again is a new attempt on the queue: nothing of
    // the interrupted one is taken for it.)
    let scale = match &config.scale {
        Some(c) => Some(common::connect_scale(c, &mut Vec::new(), "private").await?),
        None => None,
    };
    let server = Arc::new(PrivateServer {
        dir: config.dir.clone(),
        db,
        slots: Arc::new(Semaphore::new(config.limits.concurrent_jobs.max(1))),
        limits: config.limits.clone(),
        public,
        anchors: creds.trust_anchors()?,
        scale,
        metrics: Arc::new(crate::metrics::Metrics::new(
            "private",
            FinishJob::ALL.iter().map(|s| s.as_str()).collect(),
            None,
        )),
        _lock: lock,
    });
    // Partial renders are composited as they stream in; an earlier
    // version kept them here first.
    let _ = std::fs::remove_dir_all(config.dir.join("partials"));
    // Whatever it had claimed before it stopped goes back to be claimed
    // again, its partial render sent again from the start.
    match server
        .public
        .call_json::<crate::api::Released>(Method::POST, "/v1/private/restarted", Vec::new())
        .await
    {
        Ok((_, v)) => tracing::info!(released = v.released, "claims of the last run released"),
        Err(e) => {
            tracing::warn!(error = %e, "could not release the last run's claims at the public cloud")
        }
    }
    let shutdown = common::shutdown_signal()?;
    let (listener, url) = common::bind(&config.listen, config.ready_file.as_deref()).await?;
    tracing::info!(%url, public = %config.public, db = server.db.url(), "private cloud serving");
    let worker = tokio::spawn(server.clone().pull(shutdown.clone()));
    let s = server.clone();
    let expiry = common::spawn_expiry(
        move || {
            common::expire(&s.db, FinishJob::Expired, s.limits.retain, |id| {
                let _ = std::fs::remove_file(s.image_path(id));
            })
        },
        config.limits.retain,
    );
    let viewer = match &config.viewer {
        Some(v) => Some(
            crate::viewer::start(
                server.clone(),
                &creds,
                v,
                shutdown.clone(),
                config.tap.clone(),
            )
            .await?,
        ),
        None => None,
    };
    let s = server.clone();
    let render_metrics = Arc::new(move || s.metrics.render(&s.db));
    let metrics =
        common::spawn_metrics(config.metrics.as_ref(), render_metrics, shutdown.clone()).await?;
    let routes = router(server.clone());
    h::serve_tapped(
        listener,
        tls,
        move |peer, req| {
            let routes = routes.clone();
            async move { h::route(&routes, peer, req).await }
        },
        shutdown,
        config.limits.grace,
        config.limits.timeouts,
        config.limits.max_connections,
        config.tap.clone(),
    )
    .await;
    if let Some(v) = viewer {
        let _ = v.await;
    }
    worker.abort();
    expiry.abort();
    if let Some(m) = metrics {
        let _ = m.await;
    }
    tracing::info!("private cloud stopped");
    Ok(())
}

/// The private cloud's endpoints.
fn router(server: Arc<PrivateServer>) -> Router {
    use axum::routing::{get, post};
    Router::new()
        .route(
            "/health",
            get(|| async { crate::public::health("private") }),
        )
        .route("/v1/admin/users/{name}", post(enrol).delete(revoke))
        .route("/v1/jobs/{id}", get(status))
        .route("/v1/images/{id}", get(image))
        .route_layer(axum::middleware::from_fn_with_state(
            server.metrics.clone(),
            crate::metrics::measure,
        ))
        .fallback(h::no_private_endpoint)
        .method_not_allowed_fallback(h::no_private_endpoint)
        .with_state(server)
}

/// The endpoints of this cloud a signed request from the browser viewer
/// may reach.
fn viewer_router(server: Arc<PrivateServer>) -> Router {
    use axum::routing::get;
    Router::new()
        .route("/v1/jobs/{id}", get(status))
        .route("/v1/images/{id}", get(image))
        .fallback(h::viewer_cannot)
        .method_not_allowed_fallback(h::viewer_cannot)
        .with_state(server)
}

type Server = State<Arc<PrivateServer>>;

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

async fn status(State(s): Server, Extension(peer): PeerOf, UrlPath(id): UrlPath<String>) -> Reply {
    s.status(&peer, &id).await
}

async fn image(State(s): Server, Extension(peer): PeerOf, UrlPath(id): UrlPath<String>) -> Reply {
    s.image(&peer, &id).await
}

impl PrivateServer {
    fn image_path(&self, id: &str) -> PathBuf {
        self.dir.join("images").join(format!("{id}.3dei"))
    }

    /// Claims jobs being rendered (or rendered) from the public cloud
    /// while a slot is free.
    async fn pull(self: Arc<Self>, shutdown: tokio::sync::watch::Receiver<bool>) {
        let mut backoff = Duration::from_millis(200);
        loop {
            if *shutdown.borrow() {
                return;
            }
            let Ok(permit) = self.slots.clone().acquire_owned().await else {
                return;
            };
            match self
                .public
                .call_json::<crate::api::Claim>(Method::GET, "/v1/private/next", Vec::new())
                .await
            {
                Ok((_, claim)) => {
                    backoff = Duration::from_millis(200);
                    if let Some(id) = claim.job {
                        let lease = claim
                            .lease_s
                            .filter(|s| s.is_finite() && *s > 0.0)
                            .map(Duration::from_secs_f64);
                        let s = self.clone();
                        tokio::spawn(async move {
                            let renewing = lease.map(|l| s.clone().renew(id.clone(), l));
                            s.process(&id).await;
                            if let Some(r) = renewing {
                                r.abort();
                            }
                            drop(permit);
                        });
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::warn!(error = %e, "cannot reach the public cloud; retrying");
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(5));
                }
            }
        }
    }

    /// Renews the lease on job `id` four times per `lease` until aborted,
    /// so that the public cloud does not fail a job that is being worked on.
    fn renew(self: Arc<Self>, id: String, lease: Duration) -> tokio::task::JoinHandle<()> {
        let every = (lease / 4).max(Duration::from_millis(250));
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                if let Err(e) = self
                    .public
                    .call(Method::POST, &format!("/v1/private/lease/{id}"), Vec::new())
                    .await
                {
                    tracing::warn!(job = %id, error = %e, "could not renew the job's lease");
                }
            }
        })
    }

    async fn process(self: &Arc<Self>, id: &str) {
        if common::check_job_id(id).is_err() {
            return;
        }
        let r = self.process_inner(id).await;
        match r {
            Ok(()) => {
                let _ = common::set_job_state(&self.db, id, FinishJob::Done, None);
                self.metrics.finished();
                self.report(id, None).await;
                tracing::info!(job = %id, "finished");
            }
            Err(e) => {
                tracing::warn!(job = %id, error = %e, "finishing failed");
                let msg = e.to_string();
                let _ = common::set_job_state(&self.db, id, FinishJob::Failed, Some(&msg));
                let _ = std::fs::remove_file(self.image_path(id));
                self.report(id, Some(&msg)).await;
            }
        }
    }

    async fn report(&self, id: &str, error: Option<&str>) {
        let report = crate::api::DoneReport {
            error: error.map(String::from),
        };
        let body = serde_json::to_vec(&report).unwrap_or_default();
        if let Err(e) = self
            .public
            .call(Method::POST, &format!("/v1/private/done/{id}"), body)
            .await
        {
            tracing::warn!(job = %id, error = %e, "could not report to the public cloud");
        }
    }

    async fn process_inner(self: &Arc<Self>, id: &str) -> Result<()> {
        let resp = self
            .public
            .send(
                Method::GET,
                &format!("/v1/private/partials/{id}"),
                h::full(Vec::new()),
                Some(0),
            )
            .await?;
        if !resp.status().is_success() {
            h::read_answer(resp).await?;
            return Err(Error::BadResponse("the partial render was not sent".into()));
        }
        // Composited as it arrives: each batch of rays while the public
        // cloud renders the next.
        let s = self.clone();
        let jid = id.to_string();
        let (finished, _) = h::body_to_reader(
            resp.into_body(),
            self.limits.max_partial,
            PARTIAL_STALL,
            false,
            move |reader| s.finish_incoming(&jid, reader),
        )
        .await
        .map_err(|r| {
            Error::Network(format!(
                "receiving the partial render failed: {}",
                match r.status() {
                    StatusCode::PAYLOAD_TOO_LARGE => "it is larger than this server's limit",
                    StatusCode::REQUEST_TIMEOUT => "the public cloud's stream stalled",
                    _ => "the public cloud's stream broke off",
                }
            ))
        })?;
        let (finished, user) = finished?;
        // The user may have been revoked while it ran.
        if common::job(&self.db, id)?.is_none_or(|j| j.state != FinishJob::Finishing.as_str()) {
            return Err(Error::Config("the job was cancelled".into()));
        }
        if let Some(pixels) = finished.pixels {
            common::set_job_state(&self.db, id, FinishJob::Predecrypting, None)?;
            self.public
                .call(Method::POST, &format!("/v1/private/pixels/{id}"), pixels)
                .await?;
        }
        crypt3d_protocol::fsio::write_atomic(&self.image_path(id), &finished.image)?;
        self.db
            .audit("private private-cloud", "finish", id, &user)?;
        Ok(())
    }

    /// Job `id`'s partial render, read from `body` as it arrives →
    /// the encrypted image (and pixels), and the job's user.
    fn finish_incoming(&self, id: &str, body: h::BodyReader) -> Result<(proto::Finished, String)> {
        let reader = proto::open_partial(std::io::BufReader::with_capacity(1 << 20, body))?;
        proto::check_partial_size(&reader, self.limits.max_partial)?;
        let header = reader.head().header().clone();
        let user = header.user().to_string();
        let per_pixel = header.colour_predecryption()
            == crypt3d_render::messages::ColourPredecryption::PerPixel;
        let bits = header.modulus_bits();
        let now = db::now();
        let mode = if per_pixel { "per-pixel" } else { "per-sample" };
        let rows = self.db.tx(|t| {
            // A job given out again (after a restart of either cloud)
            // starts afresh, if the life cycle allows that from where it
            // stands.
            let known = !t.query("SELECT 1 FROM jobs WHERE id = $1", &[id.into()])?.is_empty();
            if known {
                if !jobs::move_job(&mut SqlJobs::new(t), id, FinishJob::Finishing, None)? {
                    return Err(Error::Config(
                        "the job was given out again, but it cannot start again here".into(),
                    ));
                }
                t.exec(
                    "UPDATE jobs SET error = NULL, done = 0, total = 0 WHERE id = $1",
                    &[id.into()],
                )?;
            } else {
                t.exec(
                    "INSERT INTO jobs (id, user_id, volume, request, mode, state, done, total, error, created_at, updated_at)
                     VALUES ($1, $2, '', $3, $4, $5, 0, 0, NULL, $6, $6)",
                    &[id.into(), user.as_str().into(), Vec::new().into(), mode.into(), FinishJob::Finishing.as_str().into(), now.into()],
                )?;
            }
            t.query(
                "SELECT name, keys FROM users WHERE bits = $1",
                &[Value::Int(bits.into())],
            )
        })?;
        let mut rng = crypt3d_protocol::os_rng()?;
        let mut last = Instant::now();
        let progress = |d: u64, t: u64| {
            if last.elapsed() > Duration::from_millis(500) || d == t {
                last = Instant::now();
                let _ = common::set_job_progress(&self.db, id, d, t);
            }
        };
        let finished: Result<proto::Finished> = match &self.scale {
            None => with_size!(
                bits,
                finish_rows,
                (&rows, reader, per_pixel, &mut rng, progress)
            ),
            Some(scale) => {
                let share = rows
                    .iter()
                    .find(|r| r[0].text("name").is_ok_and(|n| n == user))
                    .map(|r| r[1].blob("keys"))
                    .transpose()?
                    .ok_or_else(|| {
                        Error::from(crypt3d_render::Error::NoOpacityKey { user: user.clone() })
                    })?;
                // Each attempt at a job is a job of its own on the queue.
                let attempt = format!("{id}-{}", crate::pki::hex(&rand_nonce()?));
                let seed = crypt3d_render::parties::CompositingSeed::generate(&mut rng);
                scale
                    .finish_blocking(
                        &tokio::runtime::Handle::current(),
                        &attempt,
                        reader,
                        share,
                        seed,
                        progress,
                        || false,
                    )
                    .map_err(|e| Error::Config(e.to_string()))
            }
        };
        Ok((finished?, user))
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
            |bits, share| with_size!(bits, decode_share, (share)),
            (PRIVATE_CLOUD, false),
        )
        .await
    }

    async fn revoke(self: &Arc<Self>, peer: &Peer, name: &str) -> Reply {
        require_role(peer, Role::Kma)?;
        let actor = peer.identity.to_string();
        let jobs = self
            .db
            .tx(|t| {
                let mut users = SqlUsers {
                    t,
                    at: PRIVATE_CLOUD,
                    remember: false,
                };
                common::revoke_user(&mut users, (name, &actor), FinishJob::Failed)
            })
            .map_err(common::error_reply)?;
        for id in &jobs {
            let _ = std::fs::remove_file(self.image_path(id));
        }
        Ok(json(
            StatusCode::OK,
            &crate::api::Revoked {
                revoked: true,
                jobs_failed: None,
            },
        ))
    }

    async fn user_job(
        &self,
        peer: &Peer,
        id: &str,
    ) -> std::result::Result<common::JobRow, Refusal> {
        let user = require_user(&self.db, peer)?;
        common::check_job_id(id)?;
        match common::job(&self.db, id).map_err(internal)? {
            Some(j) if j.user == user => Ok(j),
            _ => Err(refuse_job()),
        }
    }

    /// A request signed in the browser viewer for this cloud (verified
    /// by the caller): the user endpoints the viewer needs, answered as
    /// the user's own calls.
    pub(crate) async fn viewer_call(
        self: &Arc<Self>,
        peer: Peer,
        method: &Method,
        inner: &str,
    ) -> Response {
        match http::Request::builder()
            .method(method)
            .uri(inner)
            .body(RequestBody::empty())
        {
            Ok(req) => h::route(&viewer_router(self.clone()), Some(Arc::new(peer)), req).await,
            Err(_) => refuse(StatusCode::BAD_REQUEST, "an unreadable path").response(),
        }
    }

    /// Whether `peer` is a user this cloud serves (a signed request for
    /// the public cloud is checked here first, so that no unauthenticated
    /// request is passed on).
    pub(crate) fn serves(&self, peer: &Peer) -> std::result::Result<String, Refusal> {
        require_user(&self.db, peer)
    }

    /// The deployment's CA certificates.
    pub(crate) fn anchors(&self) -> &[rustls::pki_types::TrustAnchor<'static>] {
        &self.anchors
    }

    /// The client of the public cloud.
    pub(crate) fn public(&self) -> &Client {
        &self.public
    }

    /// Its caps.
    pub(crate) fn limits(&self) -> &ServerLimits {
        &self.limits
    }

    async fn status(self: &Arc<Self>, peer: &Peer, id: &str) -> Reply {
        // A job the public cloud has not handed over yet is not known
        // here: the user asks the public cloud first.
        let j = self.user_job(peer, id).await?;
        Ok(json(StatusCode::OK, &common::job_json(id, &j)))
    }

    async fn image(self: &Arc<Self>, peer: &Peer, id: &str) -> Reply {
        let j = self.user_job(peer, id).await?;
        match FinishJob::parse(&j.state) {
            Some(FinishJob::Done) => {
                let (body, len) = h::file_body(&self.image_path(id)).await.map_err(internal)?;
                let mut r = hyper::Response::new(body);
                r.headers_mut()
                    .insert(http::header::CONTENT_LENGTH, len.into());
                Ok(r)
            }
            Some(FinishJob::Failed) => Err(refuse(
                StatusCode::CONFLICT,
                format!("the job failed: {}", j.error.unwrap_or_default()),
            )),
            Some(FinishJob::Expired) => Err(crate::public::expired(self.limits.retain)),
            _ => Ok(json(StatusCode::ACCEPTED, &common::job_json(id, &j))),
        }
    }
}

fn decode_share<const H: usize, const L: usize, const W: usize>(bytes: &[u8]) -> Result<()> {
    postcard::from_bytes::<PrivateShare<H, L, W>>(bytes)
        .map(drop)
        .map_err(|e| {
            Error::Config(format!(
                "the private share does not decode at that size: {e}"
            ))
        })
}

fn finish_rows<const H: usize, const L: usize, const W: usize>(
    rows: &[db::Row],
    partial: Partial,
    per_pixel: bool,
    rng: &mut crypt3d_protocol::Rng,
    progress: impl FnMut(u64, u64),
) -> Result<proto::Finished> {
    let mut keys = proto::FinishKeys::<H, L, W>::default();
    for r in rows {
        let share: PrivateShare<H, L, W> = postcard::from_bytes(&r[1].blob("keys")?)
            .map_err(|e| Error::Db(format!("a user row does not decode: {e}")))?;
        keys.serve(r[0].text("name")?, share);
    }
    Ok(proto::finish_from::<H, L, W, _>(
        partial, keys, per_pixel, rng, progress,
    )?)
}

/// Eight random bytes.
fn rand_nonce() -> Result<[u8; 8]> {
    let mut b = [0u8; 8];
    getrandom::fill(&mut b).map_err(|e| Error::Config(format!("no randomness: {e}")))?;
    Ok(b)
}

/// A partial render as it streams in from the public cloud.
type Partial = crypt3d_render::messages::PartialRenderReader<std::io::BufReader<h::BodyReader>>;

/// Where this cloud keeps users' keys, for refusals.
const PRIVATE_CLOUD: &str = "at the private cloud";

/// How long the partial render's stream may pause (the public cloud
/// renders a batch of rays between two pieces of it).
const PARTIAL_STALL: Duration = Duration::from_secs(600);
