//! The clients of the two servers: the KMA's enrolments and revocations
//! over the network, and the user's uploads, policies, volume list and
//! one-call renders. Everything async; [`block_on`] runs one call from
//! synchronous code.

use std::{path::Path, time::Duration};

use http::{Method, StatusCode};

use crypt3d_core::EnrolmentId;
use crypt3d_protocol::{JobState, Kma, RenderJob, UserDir, users::Enrol, with_size};
use crypt3d_render::{Image, View, messages::ColourPredecryption};

use crate::{
    Error, Result, api,
    http::{self as h, Client},
    pki::{Ca, Credentials, Identity, Role, hex},
};

/// Runs one async call to completion on a fresh runtime.
pub fn block_on<F: Future>(f: F) -> Result<F::Output> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::Config(format!("cannot start the async runtime: {e}")))?;
    Ok(rt.block_on(f))
}

/// The KMA's own TLS identity (`KMA/tls/`), issued by its CA on first use.
pub fn kma_credentials(kma_dir: &Path) -> Result<Credentials> {
    if Credentials::exist(kma_dir) {
        return Credentials::load(kma_dir);
    }
    let ca = Ca::open_or_create(kma_dir)?;
    let c = ca.issue(&Identity::new(Role::Kma, "kma"), &[])?;
    c.save(kma_dir)?;
    Ok(c)
}

/// `kma server`: issues a cloud server's TLS identity into `server_dir`
/// (its certificate names `hosts`, the names and addresses clients reach
/// it at). Refuses to replace one unless `replace`.
pub fn issue_server(
    kma_dir: &Path,
    role: Role,
    server_dir: &Path,
    hosts: &[String],
    replace: bool,
) -> Result<Identity> {
    let name = match role {
        Role::PublicCloud => "public-cloud",
        Role::PrivateCloud => "private-cloud",
        _ => return Err(Error::Config("only the two clouds are servers".into())),
    };
    if hosts.is_empty() {
        return Err(Error::Config(
            "a server needs at least one --host it is reached at".into(),
        ));
    }
    if Credentials::exist(server_dir) && !replace {
        return Err(Error::Config(format!(
            "{} holds a TLS identity already (--force replaces it)",
            server_dir.display()
        )));
    }
    let ca = Ca::open_or_create(kma_dir)?;
    let id = Identity::new(role, name);
    if role == Role::PublicCloud {
        // The public cloud's seal key goes with its identity: it opens
        // the permutation seeds users seal to it (SECURITY.md).
        let kma = Kma::open(kma_dir)?;
        let seal = kma.public_cloud_seal_key(&mut crypt3d_protocol::os_rng()?)?;
        crypt3d_protocol::public::save_seal_into(server_dir, &seal, kma.bits())?;
    }
    ca.issue(&id, hosts)?.save(server_dir)?;
    Ok(id)
}

/// `kma add-user` over the network: enrols `user` (`how`: a new id, or
/// a revoked one again), delivers the user's keys and a TLS identity to
/// `user_dir`, the opacity share to the private cloud (for an image user)
/// and then the server-side keys to the public cloud, which holds the
/// rules of enrolment (a revoked id only with [`Enrol::Again`]). Undone
/// everywhere if any step fails; logged in the KMA's `enrolments.log`
/// once done.
pub async fn add_user(
    kma: &Kma,
    user: &str,
    how: Enrol,
    user_dir: &UserDir,
    public: &str,
    private: Option<&str>,
    rng: &mut crypt3d_protocol::Rng,
) -> Result<()> {
    let kma_creds = kma_credentials(kma.dir())?;
    let public = Client::new(&kma_creds, public, Role::PublicCloud)?;
    let private = private
        .map(|p| Client::new(&kma_creds, p, Role::PrivateCloud))
        .transpose()?;
    // Both servers answer before anything is made.
    public.call(Method::GET, "/health", Vec::new()).await?;
    if let Some(p) = &private {
        p.call(Method::GET, "/health", Vec::new()).await?;
    }
    let ca = Ca::open_or_create(kma.dir())?;
    let (server_keys, share, enrolment) =
        with_size!(kma.bits(), enrol_encoded, (kma, user, user_dir, rng))?;
    let undo_user = || {
        user_dir.discard();
        let _ = std::fs::remove_dir_all(Credentials::dir_of(user_dir.dir()));
    };
    let r: Result<()> = async {
        let creds = ca.issue(&Identity::new(Role::User, user), &[])?;
        creds.save(user_dir.dir())?;
        with_size!(kma.bits(), write_viewer_key, (user_dir, user, &creds))?;
        let mut q = format!("cert={}&bits={}", hex(&creds.fingerprint()?), kma.bits());
        if how == Enrol::Again {
            q.push_str("&reenrol=1");
        }
        // The private cloud first: it remembers no revocation, so taking
        // its enrolment back (below) leaves nothing; the public cloud,
        // which remembers, is the last step and is never undone.
        if let Some(p) = &private {
            p.call(Method::POST, &format!("/v1/admin/users/{user}?{q}"), share)
                .await?;
        }
        if let Err(e) = public
            .call(
                Method::POST,
                &format!("/v1/admin/users/{user}?{q}"),
                server_keys,
            )
            .await
        {
            if let Some(p) = &private {
                let _ = p
                    .call(
                        Method::DELETE,
                        &format!("/v1/admin/users/{user}"),
                        Vec::new(),
                    )
                    .await;
            }
            return Err(e);
        }
        Ok(())
    }
    .await;
    if r.is_err() {
        undo_user();
        return r;
    }
    Ok(kma.log_enrolment(user, how, &enrolment)?)
}

/// The KMA's enrolment of `user` into `user_dir`, at its key size: the
/// user's server-side keys (for the public cloud) and the private cloud's
/// share, each encoded as its enrolment endpoint takes it.
fn enrol_encoded<const H: usize, const L: usize, const W: usize>(
    kma: &Kma,
    user: &str,
    user_dir: &UserDir,
    rng: &mut crypt3d_protocol::Rng,
) -> Result<(Vec<u8>, Vec<u8>, EnrolmentId)> {
    let (server_keys, share) = kma.enrol_into::<H, L, W>(user, user_dir, rng)?;
    let encode = |e: postcard::Error| Error::Config(e.to_string());
    Ok((
        postcard::to_allocvec(&server_keys).map_err(encode)?,
        postcard::to_allocvec(&share).map_err(encode)?,
        server_keys.enrolment_id(user),
    ))
}

/// Writes the user's viewer key file (`viewer.3dk`, owner-only): what the
/// browser viewer's page loads, the colour key and the TLS certificate
/// with its key, with which the page signs its requests.
pub fn write_viewer_key<const H: usize, const L: usize, const W: usize>(
    user_dir: &UserDir,
    user: &str,
    creds: &Credentials,
) -> Result<()> {
    let (_, keys) = user_dir.load::<H, L, W>(user)?;
    let file = crypt3d_viewer::ViewerKeyFile::<W> {
        user: user.into(),
        colour: keys.colour().clone(),
        opacity_params: keys.encryption().opacity.fingerprint(),
        enrolment: keys.enrolment(),
        seal: user_dir.load_seal(crypt3d_core::Params::<H, L>::MODULUS_BITS)?,
        cert_der: creds.cert_der()?,
        signing_key_pkcs8: creds.key_pkcs8_der()?,
    };
    let bytes = crypt3d_viewer::encode_key_file(crypt3d_core::Params::<H, L>::MODULUS_BITS, &file)
        .map_err(|e| Error::Config(e.to_string()))?;
    crypt3d_protocol::fsio::write_atomic(&user_dir.viewer_key_path(), &bytes)?;
    Ok(())
}

/// `kma add-writer` over the network: delivers the writer's keys (params
/// and the master public keys) and a TLS identity (`writer:NAME`) to
/// `writer_dir`, and registers the writer and its certificate with the
/// public cloud, which from then on accepts its server-encrypted uploads.
/// Undone if the public cloud refuses.
pub async fn add_writer(kma: &Kma, writer: &str, writer_dir: &UserDir, public: &str) -> Result<()> {
    let kma_creds = kma_credentials(kma.dir())?;
    let public = Client::new(&kma_creds, public, Role::PublicCloud)?;
    public.call(Method::GET, "/health", Vec::new()).await?;
    let ca = Ca::open_or_create(kma.dir())?;
    kma.add_writer_into(writer, writer_dir)?;
    let r: Result<()> = async {
        let creds = ca.issue(&Identity::new(Role::Writer, writer), &[])?;
        creds.save(writer_dir.dir())?;
        let q = format!("cert={}", hex(&creds.fingerprint()?));
        public
            .call(
                Method::POST,
                &format!("/v1/admin/writers/{writer}?{q}"),
                Vec::new(),
            )
            .await?;
        Ok(())
    }
    .await;
    if r.is_err() {
        let _ = std::fs::remove_file(writer_dir.writer_path());
        let _ = std::fs::remove_dir_all(Credentials::dir_of(writer_dir.dir()));
    }
    r
}

/// `kma revoke-writer` over the network: the public cloud no longer
/// accepts the writer's server-encrypted volumes, nor its certificate.
pub async fn revoke_writer(kma_dir: &Path, writer: &str, public: &str) -> Result<()> {
    let creds = kma_credentials(kma_dir)?;
    kma_delete(
        &creds,
        public,
        Role::PublicCloud,
        &format!("/v1/admin/writers/{writer}"),
    )
    .await
}

/// `DELETE path` at `server` (which must answer as `role`), as the KMA.
async fn kma_delete(creds: &Credentials, server: &str, role: Role, path: &str) -> Result<()> {
    Client::new(creds, server, role)?
        .call(Method::DELETE, path, Vec::new())
        .await?;
    Ok(())
}

/// `kma revoke` over the network: the public cloud deletes the user's
/// server-side keys and fails their jobs; the private cloud (unless
/// `None`) stops serving them.
pub async fn revoke(kma_dir: &Path, user: &str, public: &str, private: Option<&str>) -> Result<()> {
    let creds = kma_credentials(kma_dir)?;
    let path = format!("/v1/admin/users/{user}");
    let earlier = match kma_delete(&creds, public, Role::PublicCloud, &path).await {
        Ok(()) => None,
        // Revoked there before (at the public cloud alone): the private
        // cloud's part is what is left to do.
        Err(Error::Refused {
            status: 404,
            reason,
        }) if private.is_some() && reason.contains("was revoked already") => {
            tracing::info!(
                user,
                "revoked at the public cloud before; finishing at the private cloud"
            );
            Some(Error::Refused {
                status: 404,
                reason,
            })
        }
        Err(e) => return Err(e),
    };
    if let Some(p) = private {
        match (
            kma_delete(&creds, p, Role::PrivateCloud, &path).await,
            earlier,
        ) {
            // Nothing left at either cloud: the public cloud's words.
            (Err(Error::Refused { status: 404, .. }), Some(e)) => return Err(e),
            (r, _) => r?,
        }
    }
    Ok(())
}

pub use crate::api::VolumeEntry;

/// Where a render stands, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Stage {
    /// Waiting for a render slot at the public cloud.
    Queued,
    /// The public cloud casts rays (`done`/`total` rays).
    Rendering,
    /// The public cloud casts rays (`done`/`total` rays) and streams them
    /// to the private cloud, which composites each batch as it arrives.
    Streaming,
    /// The private cloud composites (`done`/`total` rays).
    Finishing,
    /// Fetching and decrypting the image.
    Decrypting,
    /// The public cloud is out of reach (a restart, a lost connection):
    /// asked again every second for a minute.
    Reconnecting,
}

/// How long a client following a job tries again to reach the public
/// cloud (a restart takes seconds).
pub const RECONNECT: Duration = Duration::from_secs(60);

/// A render the public cloud accepted ([`UserClient::submit`]).
#[derive(Debug)]
pub struct Submitted {
    /// The job's id.
    pub job: String,
    /// The request's secret state, which decrypting the answer needs.
    pub pending: crypt3d_protocol::PendingFile,
}

/// A job id as the public cloud gives them (hex), before it becomes part
/// of a path or a URL.
fn check_job_id(job: &str) -> Result<()> {
    if !job.is_empty() && job.len() <= 64 && job.bytes().all(|b| b.is_ascii_hexdigit()) {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{:?} is not a job id (the hex id `view` printed)",
            job.chars().take(80).collect::<String>()
        )))
    }
}

/// A render and what came over the wire for it.
#[derive(Debug)]
pub struct Rendered {
    /// The decrypted image.
    pub image: Image,
    /// The encrypted image as the private cloud sent it.
    pub encrypted: Vec<u8>,
    /// The request's secret state (the permutation seed).
    pub pending: crypt3d_protocol::PendingFile,
    /// The job's id.
    pub job: String,
    /// Samples the public cloud cast.
    pub samples: u64,
}

/// A user's client: its keys and TLS identity (from its key directory),
/// the public cloud and, for renders, the private cloud. A trusted
/// writer's directory makes a client that uploads (and sets policies)
/// only.
#[derive(Debug)]
pub struct UserClient {
    user: String,
    dir: UserDir,
    public: Client,
    private: Option<Client>,
}

impl UserClient {
    /// The client of the user whose key directory is `keys`.
    pub fn new(keys: &Path, public: &str, private: Option<&str>) -> Result<Self> {
        let creds = Credentials::load(keys)?;
        let id = creds.identity()?;
        if !matches!(id.role, Role::User | Role::Writer) {
            return Err(Error::Config(format!(
                "{} holds the identity of {id}, not of a user or a writer",
                keys.display()
            )));
        }
        Ok(Self {
            user: id.name,
            dir: UserDir::new(keys),
            public: Client::new(&creds, public, Role::PublicCloud)?,
            private: private
                .map(|p| Client::new(&creds, p, Role::PrivateCloud))
                .transpose()?,
        })
    }

    /// The user's id (from its certificate).
    pub fn user(&self) -> &str {
        &self.user
    }

    /// Uploads the packed volume `file` as `name`, streamed; returns the
    /// public cloud's answer.
    pub async fn upload(
        &self,
        name: &str,
        file: &Path,
        allow: &[String],
        replace: bool,
    ) -> Result<api::Uploaded> {
        self.upload_with_progress(name, file, allow, replace, |_, _| {})
            .await
    }

    /// [`UserClient::upload`], calling `progress(sent, total)` as the
    /// bytes go out (the public cloud re-encrypts them as they arrive, so
    /// this is the store's progress too).
    pub async fn upload_with_progress(
        &self,
        name: &str,
        file: &Path,
        allow: &[String],
        replace: bool,
        mut progress: impl FnMut(u64, u64) + Send + Sync + 'static,
    ) -> Result<api::Uploaded> {
        // The names are checked here, before a byte of the volume is sent.
        crypt3d_protocol::check_name(name, "volume name")?;
        for u in allow {
            crypt3d_protocol::check_name(u, "user id")?;
        }
        let (body, len) = h::file_body(file)
            .await
            .map_err(|e| Error::Config(format!("reading {}: {e}", file.display())))?;
        let mut sent = 0u64;
        let body = http_body_util::BodyExt::boxed_unsync(http_body_util::BodyExt::map_frame(
            body,
            move |f| {
                if let Some(d) = f.data_ref() {
                    sent += d.len() as u64;
                    progress(sent, len);
                }
                f
            },
        ));
        let mut path = format!("/v1/volumes/{name}?allow={}", allow.join(","));
        if replace {
            path.push_str("&replace=1");
        }
        let resp = self
            .public
            .send(Method::PUT, &path, body, Some(len))
            .await?;
        let (_, bytes) = h::read_answer(resp).await?;
        serde_json::from_slice(&bytes).map_err(|e| Error::BadResponse(e.to_string()))
    }

    /// Changes who may render `name` (its owner only); returns who may now.
    pub async fn policy(
        &self,
        name: &str,
        allow: &[String],
        deny: &[String],
    ) -> Result<Vec<String>> {
        crypt3d_protocol::check_name(name, "volume name")?;
        for u in allow.iter().chain(deny) {
            crypt3d_protocol::check_name(u, "user id")?;
        }
        let change = api::PolicyChange {
            allow: allow.to_vec(),
            deny: deny.to_vec(),
        };
        let body = serde_json::to_vec(&change).map_err(|e| Error::Config(e.to_string()))?;
        let (_, g): (_, api::Grants) = self
            .public
            .call_json(Method::POST, &format!("/v1/volumes/{name}/policy"), body)
            .await?;
        Ok(g.allowed)
    }

    /// The volumes this user may render.
    pub async fn volumes(&self) -> Result<Vec<VolumeEntry>> {
        let (_, list): (_, api::VolumeList) = self
            .public
            .call_json(Method::GET, "/v1/volumes", Vec::new())
            .await?;
        Ok(list.volumes)
    }

    /// Renders `view` of `volume` through both clouds and decrypts it:
    /// the request is made here, its answer decrypted here. `progress`
    /// hears where it stands.
    pub async fn render(
        &self,
        volume: &str,
        view: View,
        mode: ColourPredecryption,
        background: [u8; 3],
        progress: impl FnMut(Stage, u64, u64),
    ) -> Result<Image> {
        Ok(self
            .render_detailed(volume, view, mode, background, progress)
            .await?
            .image)
    }

    /// [`UserClient::render`], keeping what came over the wire.
    pub async fn render_detailed(
        &self,
        volume: &str,
        view: View,
        mode: ColourPredecryption,
        background: [u8; 3],
        progress: impl FnMut(Stage, u64, u64),
    ) -> Result<Rendered> {
        let submitted = self.submit(volume, view, mode).await?;
        self.follow(&submitted.job, submitted.pending, background, progress)
            .await
    }

    /// Asks the public cloud to render `view` of `volume`: the job it
    /// accepted and the request's secret state, which decrypting the answer
    /// needs. Keep both ([`UserClient::save_pending`]): [`UserClient::follow`]
    /// picks the job up again after a lost connection or a restart.
    pub async fn submit(
        &self,
        volume: &str,
        view: View,
        mode: ColourPredecryption,
    ) -> Result<Submitted> {
        if self.private.is_none() {
            return Err(Error::Config(
                "a render needs the private cloud's URL".into(),
            ));
        }
        let mut rng = crypt3d_protocol::os_rng()?;
        let (req, pending) = self.dir.request(&self.user, view, mode, &mut rng)?;
        let (_, accepted): (_, api::Accepted) = self
            .public
            .call_json(Method::POST, &format!("/v1/volumes/{volume}/render"), req)
            .await?;
        Ok(Submitted {
            job: accepted.job,
            pending,
        })
    }

    /// Follows job `job` (submitted with `pending`) until it is finished,
    /// then fetches and decrypts its image. A lost connection to the
    /// public cloud is tried again for a minute (a restart), saying so
    /// through `progress`'s stage.
    pub async fn follow(
        &self,
        job: &str,
        pending: crypt3d_protocol::PendingFile,
        background: [u8; 3],
        mut progress: impl FnMut(Stage, u64, u64),
    ) -> Result<Rendered> {
        check_job_id(job)?;
        let private = self
            .private
            .as_ref()
            .ok_or_else(|| Error::Config("a render needs the private cloud's URL".into()))?;
        let (samples, mode) = self.wait_finished(private, job, &mut progress).await?;
        progress(Stage::Decrypting, 0, 0);
        let (image, pixels) = self.results(private, job, mode).await?;
        let decrypted = self
            .dir
            .decrypt(&pending, &image, pixels.as_deref(), background)?;
        Ok(Rendered {
            image: decrypted,
            encrypted: image,
            pending,
            job: job.to_string(),
            samples,
        })
    }

    /// Where the secret state of job `job`'s request is kept while it runs
    /// (the user's directory, `jobs/JOB.3dk`, owner-only).
    pub fn pending_path(&self, job: &str) -> Result<std::path::PathBuf> {
        check_job_id(job)?;
        Ok(self.dir.dir().join("jobs").join(format!("{job}.3dk")))
    }

    /// Keeps `s`'s secret state at [`UserClient::pending_path`].
    pub fn save_pending(&self, s: &Submitted) -> Result<std::path::PathBuf> {
        let path = self.pending_path(&s.job)?;
        if let Some(dir) = path.parent() {
            crypt3d_protocol::fsio::ensure_private_dir(dir)?;
        }
        s.pending.save(&path, self.dir.bits()?)?;
        Ok(path)
    }

    /// The secret state kept for job `job` ([`UserClient::save_pending`]).
    pub fn load_pending(&self, job: &str) -> Result<crypt3d_protocol::PendingFile> {
        let path = self.pending_path(job)?;
        if std::fs::symlink_metadata(&path).is_err() {
            return Err(Error::Config(format!(
                "no request of job {job} is kept in {} (it was made elsewhere, or its image was \
                 fetched already)",
                path.display()
            )));
        }
        Ok(crypt3d_protocol::PendingFile::load(
            &path,
            self.dir.bits()?,
        )?)
    }

    /// Follows job `id` by long poll at the public cloud (and, once the
    /// private cloud has it, asks that one for its progress) until it is
    /// finished: the samples its partial render held, and its mode. A
    /// failed or expired job is an error; the public cloud out of reach is
    /// tried again for [`RECONNECT`].
    async fn wait_finished(
        &self,
        private: &Client,
        id: &str,
        progress: &mut impl FnMut(Stage, u64, u64),
    ) -> Result<(u64, ColourPredecryption)> {
        let (mut last_state, mut last_done) = (String::new(), 0u64);
        let mut reached = std::time::Instant::now();
        loop {
            // A long poll: answered as soon as the state or the progress
            // moves, or after a second (so that the private cloud's
            // progress is asked for too).
            let path = format!("/v1/jobs/{id}?after={last_state}&done={last_done}&wait_ms=1000");
            let j: api::JobStatus = match self
                .public
                .call_json(Method::GET, &path, Vec::new())
                .await
            {
                Ok((_, j)) => {
                    reached = std::time::Instant::now();
                    j
                }
                Err(Error::Network(e)) if reached.elapsed() < RECONNECT => {
                    tracing::info!(job = id, error = %e, "the public cloud is out of reach; trying again");
                    progress(Stage::Reconnecting, 0, 0);
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    continue;
                }
                Err(e) => return Err(e),
            };
            let mode = if j.mode == "per-pixel" {
                ColourPredecryption::PerPixel
            } else {
                ColourPredecryption::PerSample
            };
            let (done, total) = (j.done, j.total);
            (last_state, last_done) = (j.state.clone(), done);
            let Some(state) = RenderJob::parse(&j.state) else {
                return Err(Error::BadResponse(format!(
                    "unknown job state {:?}",
                    j.state
                )));
            };
            match state {
                RenderJob::Queued => progress(Stage::Queued, 0, 0),
                RenderJob::Rendering => progress(Stage::Rendering, done, total),
                RenderJob::Streaming => progress(Stage::Streaming, done, total),
                RenderJob::Rendered | RenderJob::Sending => {
                    // The private cloud's progress, once it has the job.
                    if let Ok((_, p)) = private
                        .call_json::<api::JobStatus>(
                            Method::GET,
                            &format!("/v1/jobs/{id}"),
                            Vec::new(),
                        )
                        .await
                    {
                        progress(Stage::Finishing, p.done, p.total);
                    }
                }
                RenderJob::Finished => return Ok((j.samples, mode)),
                RenderJob::Failed => {
                    return Err(Error::Refused {
                        status: 409,
                        reason: format!(
                            "the render failed: {}",
                            j.error.as_deref().unwrap_or("no reason given")
                        ),
                    });
                }
                RenderJob::Expired => {
                    return Err(Error::Refused {
                        status: 410,
                        reason: "the job's results were deleted (kept for a while after it ended)"
                            .into(),
                    });
                }
                // A state this client does not know (a newer server).
                other => {
                    return Err(Error::BadResponse(format!(
                        "job state {other} is not known to this client"
                    )));
                }
            }
        }
    }

    /// A finished job's encrypted image (from the private cloud) and, per
    /// pixel, its pre-decrypted pixels (from the public cloud).
    async fn results(
        &self,
        private: &Client,
        id: &str,
        mode: ColourPredecryption,
    ) -> Result<(Vec<u8>, Option<Vec<u8>>)> {
        let (status, image) = private
            .call(Method::GET, &format!("/v1/images/{id}"), Vec::new())
            .await?;
        if status != StatusCode::OK {
            return Err(Error::BadResponse(
                "the private cloud has no image for a finished job".into(),
            ));
        }
        let pixels = if mode == ColourPredecryption::PerPixel {
            let (status, p) = self
                .public
                .call(Method::GET, &format!("/v1/jobs/{id}/pixels"), Vec::new())
                .await?;
            if status != StatusCode::OK {
                return Err(Error::BadResponse(
                    "the public cloud has no pixels for a finished job".into(),
                ));
            }
            Some(p)
        } else {
            None
        };
        Ok((image, pixels))
    }
}

/// Reads a ready file (a server's base URL), waiting up to `timeout` for
/// it to appear.
pub fn wait_ready(file: &Path, timeout: Duration) -> Result<String> {
    let t = std::time::Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(file) {
            let s = s.trim();
            if s.starts_with("https://") {
                return Ok(s.to_string());
            }
        }
        if t.elapsed() > timeout {
            return Err(Error::Config(format!(
                "{} did not appear within {} s",
                file.display(),
                timeout.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
