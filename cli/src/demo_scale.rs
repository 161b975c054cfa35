//! `demo --services --workers N`: both clouds' rendering on worker
//! processes (`worker public`, `worker private`), through each cloud's own
//! NATS JetStream server (started here when `--queue` is not given) and
//! object store (services/SCALE-OUT.md).

use std::{
    net::{TcpListener, TcpStream},
    path::Path,
    process::Command,
    time::{Duration, Instant},
};

use anyhow::{Context, Result, bail};

use crate::{
    args::DemoArgs,
    servers::{Process, this_program},
};

/// One cloud's part of the scale-out.
struct Cloud {
    /// `serve` and `worker` arguments naming its queue and store.
    args: Vec<String>,
}

/// The engine, the stores and (once started) the workers of both clouds.
pub(crate) struct ScaleOut {
    _nats: Vec<Process>,
    workers: Vec<Process>,
    public: Cloud,
    private: Cloud,
    /// Workers per cloud.
    pub(crate) n: usize,
}

impl ScaleOut {
    /// The public cloud server's scale-out arguments.
    pub(crate) fn public_args(&self) -> &[String] {
        &self.public.args
    }

    /// The private cloud server's.
    pub(crate) fn private_args(&self) -> &[String] {
        &self.private.args
    }

    /// Starts `n` workers per cloud, each with `threads` threads (default
    /// one per core); the public ones read the seal key from `public_dir`.
    pub(crate) fn start_workers(
        &mut self,
        out: &Path,
        public_dir: &Path,
        threads: Option<usize>,
    ) -> Result<()> {
        let logs = out.join("workers");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        for i in 0..self.n {
            for (cloud, args) in [
                ("public", &self.public.args),
                ("private", &self.private.args),
            ] {
                let mut cmd = this_program()?;
                cmd.args(["worker", cloud]).args(args);
                if cloud == "public" {
                    cmd.arg("--dir")
                        .arg(public_dir)
                        .arg("--cache")
                        .arg(out.join("workers").join(format!("cache-{i}")));
                }
                if let Some(t) = threads {
                    cmd.args(["--threads", &t.to_string()]);
                }
                let name = if cloud == "public" {
                    "public worker"
                } else {
                    "private worker"
                };
                self.workers.push(Process::start(
                    name,
                    cmd,
                    &logs.join(format!("{cloud}-{i}.log")),
                )?);
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        if self.workers.iter_mut().any(Process::exited) {
            bail!("a worker exited at start: see {}", logs.display());
        }
        Ok(())
    }
}

/// The scale-out `a` asks for (`None` without `--workers`): each cloud's
/// queue (a `nats-server` of its own started under `out/nats` unless
/// `--queue` names one) and store (a directory of its own, or a prefix of
/// its own under `--store`), with stream names of this run's own.
pub(crate) fn prepare(a: &DemoArgs, out: &Path) -> Result<Option<ScaleOut>> {
    let Some(n) = a.workers else { return Ok(None) };
    // Names of this run's own (a queue given may serve other runs).
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let tag = format!("{:x}{nanos:08x}", std::process::id());
    let mut nats = Vec::new();
    let queues = if a.queue.is_empty() {
        let mut q = Vec::new();
        for cloud in ["public", "private"] {
            let (p, url) = start_nats(&out.join("nats").join(cloud))?;
            nats.push(p);
            q.push(url);
        }
        q
    } else {
        vec![a.queue.join(","), a.queue.join(",")]
    };
    let rays = u64::from(a.image) * u64::from(a.image);
    let per_task = a
        .rays_per_task
        .unwrap_or_else(|| rays.div_ceil(4 * n as u64).max(64));
    let cloud = |name: &str, queue: &str, default_store: Option<String>| -> Cloud {
        let mut args = vec![
            "--queue".to_string(),
            queue.to_string(),
            "--queue-name".into(),
            format!("crypt3d_{name}_{tag}"),
            "--rays-per-task".into(),
            per_task.to_string(),
        ];
        let store = match &a.store {
            Some(s) => Some(format!("{}/{tag}/{name}", s.trim_end_matches('/'))),
            None => default_store,
        };
        if let Some(s) = store {
            args.extend(["--store".into(), s]);
        }
        Cloud { args }
    };
    let private_store = out.join("private-store").display().to_string();
    Ok(Some(ScaleOut {
        public: cloud("public", &queues[0], None),
        private: cloud("private", &queues[1], Some(private_store)),
        _nats: nats,
        workers: Vec::new(),
        n,
    }))
}

/// A single-node JetStream server on a free loopback port, its state in
/// `dir`; returns it and its URL.
fn start_nats(dir: &Path) -> Result<(Process, String)> {
    if Command::new("nats-server")
        .arg("--version")
        .output()
        .is_err()
    {
        bail!(
            "--workers needs NATS: give --queue nats://HOST:PORT, or install nats-server \
             (Debian: apt-get install nats-server)"
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("no free port for nats-server")?
        .port();
    let mut cmd = Command::new("nats-server");
    cmd.args(["-a", "127.0.0.1", "-p", &port.to_string(), "-js", "-sd"])
        .arg(dir);
    let mut p = Process::start("NATS server", cmd, &dir.with_extension("log"))?;
    let t = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        if p.exited() || t.elapsed() > Duration::from_secs(10) {
            bail!(
                "nats-server did not start: see {}",
                dir.with_extension("log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((p, format!("nats://127.0.0.1:{port}")))
}
