//! The network verbs: `serve`, `kma server`, the KMA's enrolment and
//! revocation over HTTPS, `upload`, `volumes`, `policy` on a URL and
//! `view`. They parse, call `crypt3d-services` and print.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use crypt3d_protocol::{Kma, UserDir, os_rng};
use crypt3d_render::{
    View,
    messages::{ColourPredecryption, MessageLayout},
};
use crypt3d_services::{
    client::{self, Stage, UserClient, block_on},
    common::ServerLimits,
    pki::Role,
    private::{self, PrivateConfig},
    public::{self, PublicConfig},
    viewer::ViewerConfig,
};

use crate::{
    args::{NetViewArgs, ScaleArgs, ServeArgs, ServeCmd, ServerRole, WorkerCmd},
    image_io,
    progress::Progress,
};

/// Whether a `--public`/`--private` value names a server, not a directory.
pub fn is_url(p: &Path) -> bool {
    p.to_str().is_some_and(|s| s.starts_with("https://"))
}

fn url(p: &Path) -> Result<&str> {
    p.to_str().context("the URL is not UTF-8")
}

fn limits(a: &ServeArgs) -> Result<ServerLimits> {
    let secs = |s: f64, what: &str| {
        std::time::Duration::try_from_secs_f64(s)
            .ok()
            .filter(|d| !d.is_zero())
            .with_context(|| format!("{what} must be a positive number of seconds"))
    };
    Ok(ServerLimits {
        max_upload: a.max_upload_mib.saturating_mul(1 << 20),
        concurrent_jobs: a.concurrent_jobs,
        jobs_per_user: a.jobs_per_user,
        max_queued: a.max_queued,
        max_connections: a.max_connections as usize,
        timeouts: crypt3d_services::http::Timeouts {
            handshake: secs(a.handshake_timeout_s, "--handshake-timeout-s")?,
            idle: secs(a.idle_timeout_s, "--idle-timeout-s")?,
        },
        retain: secs(a.retain_s, "--retain-s")?,
        lease: secs(a.lease_s, "--lease-s")?,
        ..ServerLimits::default()
    })
}

fn seconds(s: f64, what: &str) -> Result<std::time::Duration> {
    std::time::Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("{what} must be a positive number of seconds"))
}

/// The scale-out a server or worker was given: `None` without `--queue`.
/// The store defaults to `dir` (a server's own directory).
fn scale(a: &ScaleArgs, cloud: &str, dir: &Path) -> Result<Option<crypt3d_workers::ScaleConfig>> {
    if a.queue.is_empty() {
        if a.store.is_some() {
            bail!("--store needs --queue: without workers the server keeps its volumes itself");
        }
        return Ok(None);
    }
    let name = a
        .queue_name
        .clone()
        .unwrap_or_else(|| format!("crypt3d_{cloud}"));
    let mut queue = crypt3d_queue::QueueConfig::new(a.queue.clone(), &name);
    queue.ack_wait = seconds(a.ack_wait_s, "--ack-wait-s")?;
    queue.max_deliver = a.max_deliver;
    let store = match &a.store {
        Some(s) => s.clone(),
        None => dir
            .to_str()
            .context("the directory's path is not UTF-8")?
            .to_string(),
    };
    Ok(Some(crypt3d_workers::ScaleConfig {
        queue,
        store,
        rays_per_task: a.rays_per_task,
        lease: seconds(a.task_lease_s, "--task-lease-s")?,
    }))
}

/// `worker public|private`.
pub fn worker(cmd: WorkerCmd) -> Result<()> {
    use crypt3d_workers::worker::{self, Role, WorkerConfig};
    let (common, role, cloud, dir) = match cmd {
        WorkerCmd::Public {
            dir,
            cache,
            cache_mib,
            common,
        } => {
            let seal = crypt3d_protocol::public::load_seal(&dir)?;
            let role = Role::Public {
                seal,
                cache_dir: cache.unwrap_or_else(|| dir.join("worker-cache")),
                cache_bytes: cache_mib.saturating_mul(1 << 20),
            };
            (common, role, "public", Some(dir))
        }
        WorkerCmd::Private { common } => (common, Role::Private, "private", None),
    };
    init_logs(common.log_json);
    if let Some(t) = common.threads {
        crypt3d_render::set_threads(t).map_err(anyhow::Error::msg)?;
    }
    let Some(sc) = scale(
        &common.scale,
        cloud,
        dir.as_deref().unwrap_or(Path::new(".")),
    )?
    else {
        bail!("a worker needs its cloud's queue: --queue nats://HOST:PORT[,…]");
    };
    if common.scale.store.is_none() && cloud == "private" {
        bail!("a private worker needs its cloud's object store: --store");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = rt.block_on(async {
        let mut stop = crypt3d_services::common::shutdown_signal()?;
        let config = WorkerConfig {
            role,
            queue: sc.queue,
            store: crypt3d_workers::Store::open(&sc.store)?,
            max_piece: 64 << 30,
            max_tasks: common.max_tasks,
        };
        Ok::<_, anyhow::Error>(
            worker::run(config, async move {
                let _ = stop.wait_for(|s| *s).await;
            })
            .await?,
        )
    })?;
    eprintln!(
        "worker stopped: {} tasks done, {} duplicates, {} handed back, {} given up",
        report.done, report.duplicates, report.retried, report.given_up
    );
    Ok(())
}

fn init_logs(json: bool) {
    use tracing_subscriber::{EnvFilter, fmt};
    let filter = EnvFilter::try_from_env("RUST_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    use std::io::IsTerminal;
    let b = fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr);
    if json {
        b.json().init();
    } else {
        b.init();
    }
}

/// Where `serve` is told to serve its metrics.
fn metrics(a: &ServeArgs) -> Option<crypt3d_services::common::MetricsListen> {
    a.metrics_listen
        .clone()
        .map(|listen| crypt3d_services::common::MetricsListen {
            listen,
            ready_file: a.metrics_ready_file.clone(),
        })
}

/// `serve public|private`.
pub fn serve(cmd: ServeCmd) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    match cmd {
        ServeCmd::Public { common } => {
            init_logs(common.log_json);
            rt.block_on(public::run(PublicConfig {
                dir: common.dir.clone(),
                listen: common.listen.clone(),
                db: common.db.clone(),
                ready_file: common.ready_file.clone(),
                limits: limits(&common)?,
                scale: scale(&common.scale, "public", &common.dir)?,
                metrics: metrics(&common),
            }))?;
        }
        ServeCmd::Private {
            common,
            public,
            viewer,
        } => {
            init_logs(common.log_json);
            let viewer = match viewer.viewer_listen {
                None => None,
                Some(listen) => Some(ViewerConfig {
                    listen,
                    assets: match viewer.viewer_assets {
                        Some(a) => a,
                        None => viewer_assets()?,
                    },
                    ready_file: viewer.viewer_ready_file,
                }),
            };
            rt.block_on(private::run(PrivateConfig {
                dir: common.dir.clone(),
                listen: common.listen.clone(),
                public,
                db: common.db.clone(),
                ready_file: common.ready_file.clone(),
                limits: limits(&common)?,
                viewer,
                tap: None,
                scale: scale(&common.scale, "private", &common.dir)?,
                metrics: metrics(&common),
            }))?;
        }
    }
    crypt3d_protocol::fsio::remove_temporaries();
    Ok(())
}

/// The built viewer page: `viewer/web` under the working directory or
/// beside this program's build folder (`target/release/3dcrypt` of a
/// source tree).
pub fn viewer_assets() -> Result<PathBuf> {
    let mut tried = vec![PathBuf::from("viewer/web")];
    if let Ok(exe) = std::env::current_exe() {
        tried.extend(
            exe.ancestors()
                .skip(1)
                .take(4)
                .map(|d| d.join("viewer/web")),
        );
    }
    tried
        .iter()
        .find(|d| d.join("pkg/crypt3d_viewer_bg.wasm").is_file())
        .cloned()
        .ok_or_else(|| {
            anyhow::anyhow!(
                "the browser viewer is not built (no viewer/web/pkg here or beside this program): \
                 run scripts/build-viewer.sh, or name it with --viewer-assets"
            )
        })
}

/// `kma server`.
pub fn kma_server(
    role: ServerRole,
    dir: &Path,
    out: &Path,
    hosts: &[String],
    force: bool,
) -> Result<()> {
    Kma::open(dir)?;
    let role = match role {
        ServerRole::Public => Role::PublicCloud,
        ServerRole::Private => Role::PrivateCloud,
    };
    let id = client::issue_server(dir, role, out, hosts, force)?;
    println!(
        "TLS identity of {} (reached at {}) written to {}",
        id.words(),
        hosts.join(", "),
        crypt3d_services::pki::Credentials::dir_of(out).display()
    );
    Ok(())
}

/// `kma add-user` with server URLs.
pub fn add_user(
    kma: &Kma,
    user: &str,
    how: crypt3d_protocol::users::Enrol,
    user_dir: &Path,
    public: &Path,
    private: Option<&Path>,
) -> Result<()> {
    let private = match private {
        Some(p) if !is_url(p) => bail!("--public is a URL, so --private must be one too"),
        Some(p) => Some(url(p)?),
        None => None,
    };
    block_on(client::add_user(
        kma,
        user,
        how,
        &UserDir::new(user_dir),
        url(public)?,
        private,
        &mut os_rng()?,
    ))??;
    Ok(())
}

/// `kma revoke` with server URLs.
pub fn revoke(kma: &Kma, user: &str, public: &Path, private: Option<&Path>) -> Result<()> {
    let private = match private {
        Some(p) if !is_url(p) => bail!("--public is a URL, so --private must be one too"),
        Some(p) => Some(url(p)?),
        None => None,
    };
    block_on(client::revoke(kma.dir(), user, url(public)?, private))??;
    Ok(())
}

/// `kma add-writer` with the public cloud's URL.
pub fn add_writer(kma: &Kma, writer: &str, writer_dir: &Path, public: &Path) -> Result<()> {
    block_on(client::add_writer(
        kma,
        writer,
        &UserDir::new(writer_dir),
        url(public)?,
    ))??;
    Ok(())
}

/// `kma revoke-writer` with the public cloud's URL.
pub fn revoke_writer(kma: &Kma, writer: &str, public: &Path) -> Result<()> {
    block_on(client::revoke_writer(kma.dir(), writer, url(public)?))??;
    Ok(())
}

/// `upload`.
pub fn upload(
    keys: &Path,
    public: &str,
    name: &str,
    allow: &[String],
    replace: bool,
    file: &Path,
    progress: &Progress,
) -> Result<()> {
    let c = UserClient::new(keys, public, None)?;
    let size = std::fs::metadata(file)
        .with_context(|| format!("reading {}", file.display()))?
        .len();
    eprintln!(
        "uploading {} ({size} bytes) as {name:?}; the public cloud re-encrypts it as it arrives",
        file.display()
    );
    let bar = progress.bar(size, "uploading");
    let b = bar.clone();
    let mut pace = crate::cost::Pace::new("upload", "bytes", Some(&bar));
    let v = block_on(
        c.upload_with_progress(name, file, allow, replace, move |d, t| {
            b.set_position(d);
            pace.update(d, t);
        }),
    )??;
    bar.finish_and_clear();
    println!(
        "stored {name:?}{} ({}); may be rendered by: {}",
        if v.replaced {
            ", replacing the earlier one"
        } else {
            ""
        },
        v.info
            .dims
            .iter()
            .map(u32::to_string)
            .collect::<Vec<_>>()
            .join("×"),
        v.allowed.join(", ")
    );
    Ok(())
}

/// `volumes`.
pub fn volumes(keys: &Path, public: &str, json: bool) -> Result<()> {
    let c = UserClient::new(keys, public, None)?;
    let list = block_on(c.volumes())??;
    if json {
        let v: Vec<_> = list
            .iter()
            .map(|v| serde_json::json!({"name": v.name, "owner": v.owner, "dims": v.dims, "spacing": v.spacing, "orientation": v.orientation().code(), "layout": v.layout, "modulus_bits": v.modulus_bits}))
            .collect();
        println!("{}", serde_json::Value::from(v));
        return Ok(());
    }
    if list.is_empty() {
        println!("no volume {} may render", c.user());
    }
    for v in list {
        println!(
            "{}\t{}×{}×{} voxels\tspacing {}×{}×{}\t{}\t{} layout\t{}-bit\towner {}",
            v.name,
            v.dims[0],
            v.dims[1],
            v.dims[2],
            v.spacing[0],
            v.spacing[1],
            v.spacing[2],
            v.orientation().code(),
            v.layout,
            v.modulus_bits,
            v.owner
        );
    }
    Ok(())
}

/// `policy` on a server.
pub fn policy(
    keys: &Path,
    public: &str,
    volume: &str,
    allow: &[String],
    deny: &[String],
) -> Result<()> {
    let c = UserClient::new(keys, public, None)?;
    let users = block_on(c.policy(volume, allow, deny))??;
    println!("volume {volume:?} may be rendered by: {}", users.join(", "));
    Ok(())
}

/// `view`.
pub fn view(a: &NetViewArgs, force: bool, progress: &Progress) -> Result<()> {
    crypt3d_protocol::fsio::check_output(&a.out, force, &[])?;
    a.view.check_pixels()?;
    let c = UserClient::new(&a.keys, &a.public, Some(&a.private))?;
    let t = std::time::Instant::now();
    let (job, pending) = match (&a.job, &a.volume) {
        (Some(job), _) => (job.clone(), c.load_pending(job)?),
        (None, Some(volume)) => {
            let (view, mode) = view_of(&c, a, volume)?;
            let submitted = block_on(c.submit(volume, view, mode))??;
            c.save_pending(&submitted)?;
            eprintln!(
                "job {} accepted; if this stops, `3dcrypt view --keys {} --public {} --private {} \
                 --job {} --out {}` picks it up again",
                submitted.job,
                a.keys.display(),
                a.public,
                a.private,
                submitted.job,
                a.out.display()
            );
            (submitted.job, submitted.pending)
        }
        (None, None) => bail!("give --volume NAME, or --job ID to pick a job up again"),
    };
    let bar = progress.bar(0, "queued");
    let mut pace = crate::cost::Pace::new("view", "rays", Some(&bar));
    let done = block_on(c.follow(
        &job,
        pending,
        a.background.colour(),
        |stage, done, total| {
            if matches!(stage, Stage::Rendering | Stage::Streaming) {
                pace.update(done, total);
            }
            bar.set_message(match stage {
                Stage::Queued => "queued",
                Stage::Rendering => "public cloud: rays",
                Stage::Streaming => "public cloud: rays, streamed to the private cloud",
                Stage::Finishing => "private cloud: rays",
                Stage::Decrypting => "decrypting",
                Stage::Reconnecting => "the public cloud is out of reach: trying again",
                _ => "working",
            });
            bar.set_length(total);
            bar.set_position(done);
        },
    ))??;
    bar.finish_and_clear();
    image_io::write_png(&a.out, &done.image, a.background)?;
    // The image is out: the request's secret state is no longer needed.
    let _ = std::fs::remove_file(c.pending_path(&job)?);
    let v = done.pending.view();
    println!(
        "{}×{} image of job {job} decrypted in {:.1} s: {}",
        v.width,
        v.height,
        t.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}

/// The view `a` asks of `volume` (framed on its catalogue entry) and its
/// colour mode, the cost printed first.
fn view_of(c: &UserClient, a: &NetViewArgs, volume: &str) -> Result<(View, ColourPredecryption)> {
    let list = block_on(c.volumes())??;
    let Some(entry) = list.iter().find(|v| v.name == volume) else {
        bail!(
            "{} may not render a volume {:?} (3dcrypt volumes lists those it may)",
            c.user(),
            volume
        );
    };
    let view = a.view.view_framing(entry.extent(), &entry.orientation())?;
    view.validate()?;
    let (line, _) =
        crate::cost::remote_render(&view, entry.dims, entry.spacing, entry.orientation())?;
    eprintln!("{line}");
    let mode = match a.colour_predecryption {
        Some(m) => m.into(),
        None => ColourPredecryption::default_for(if entry.layout == "per-voxel" {
            MessageLayout::PerVoxelE1
        } else {
            MessageLayout::SharedE1
        }),
    };
    Ok((view, mode))
}
