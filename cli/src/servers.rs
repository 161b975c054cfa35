//! The two servers as child processes of this program (`serve public`,
//! `serve private` on loopback), for the deployments the CLI runs in one
//! go (`demo --services`, `load`).

use std::{
    path::Path,
    process::{Child, Command, Stdio},
    time::Duration,
};

use anyhow::{Context, Result, bail};
use crypt3d_services::client::wait_ready;

/// A server child process, stopped with SIGTERM (then waited for) when
/// dropped.
pub(crate) struct Server {
    child: Child,
    pub(crate) url: String,
    name: &'static str,
    /// Stops the server if this process is ended by a signal (whose
    /// handler exits without running destructors).
    _on_signal: crypt3d_protocol::fsio::OnSignal,
}

/// SIGTERM to `pid`, then up to 5 s for it to exit, then SIGKILL.
fn stop(pid: u32, name: &str) {
    use nix::{
        sys::{
            signal,
            wait::{WaitPidFlag, WaitStatus, waitpid},
        },
        unistd::Pid,
    };
    let Ok(pid) = i32::try_from(pid).map(Pid::from_raw) else {
        return;
    };
    let _ = signal::kill(pid, signal::Signal::SIGTERM);
    for _ in 0..100 {
        match waitpid(pid, Some(WaitPidFlag::WNOHANG)) {
            Ok(WaitStatus::StillAlive) => std::thread::sleep(Duration::from_millis(50)),
            _ => return,
        }
    }
    eprintln!("warning: the {name} did not stop on SIGTERM; killing it");
    let _ = signal::kill(pid, signal::Signal::SIGKILL);
    let _ = waitpid(pid, None);
}

impl Server {
    /// The process id.
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    pub(crate) fn start(
        name: &'static str,
        dir: &Path,
        extra: &[&str],
        log: &Path,
    ) -> Result<Self> {
        let ready = dir.with_extension("url");
        let _ = std::fs::remove_file(&ready);
        let exe =
            std::env::current_exe().context("cannot find this program to start the servers")?;
        let log =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let mut cmd = Command::new(exe);
        cmd.args(["serve", name, "--dir"])
            .arg(dir)
            .args(["--listen", "127.0.0.1:0", "--ready-file"])
            .arg(&ready)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log);
        let child = cmd
            .spawn()
            .with_context(|| format!("starting the {name} cloud"))?;
        let pid = child.id();
        let label = label(name);
        let mut s = Self {
            child,
            url: String::new(),
            name,
            _on_signal: crypt3d_protocol::fsio::OnSignal::new(move || stop(pid, label)),
        };
        s.url = match wait_ready(&ready, Duration::from_secs(30)) {
            Ok(u) => u,
            Err(e) => {
                if let Ok(Some(status)) = s.child.try_wait() {
                    bail!("the {name} cloud exited ({status}) before it was ready: see its log");
                }
                return Err(e.into());
            }
        };
        Ok(s)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        stop(self.child.id(), label(self.name));
    }
}

/// What a cloud server is called in messages.
fn label(name: &str) -> &'static str {
    match name {
        "public" => "public cloud",
        _ => "private cloud",
    }
}

/// Another child process of a deployment the CLI runs (a worker, a
/// `nats-server`), stopped with SIGTERM (then waited for) when dropped.
pub(crate) struct Process {
    child: Child,
    name: &'static str,
    _on_signal: crypt3d_protocol::fsio::OnSignal,
}

impl Process {
    /// Starts `cmd` (its stderr to `log`, stdin and stdout closed).
    pub(crate) fn start(name: &'static str, mut cmd: Command, log: &Path) -> Result<Self> {
        let log =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting the {name}"))?;
        let pid = child.id();
        Ok(Self {
            child,
            name,
            _on_signal: crypt3d_protocol::fsio::OnSignal::new(move || stop(pid, name)),
        })
    }

    /// Whether it has exited.
    pub(crate) fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if !self.exited() {
            stop(self.child.id(), self.name);
        }
    }
}

/// This program, for starting its own children.
pub(crate) fn this_program() -> Result<Command> {
    Ok(Command::new(std::env::current_exe().context(
        "cannot find this program to start its children",
    )?))
}
