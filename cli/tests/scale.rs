//! The scale-out's faults, as a deployment meets them: both servers and
//! single-threaded workers as child processes, each cloud on a three-node
//! NATS JetStream cluster of its own started here (Debian's nats-server)
//! and an object store (a directory, and the S3 server of
//! `scripts/start-s3.sh` where `CRYPT3D_TEST_S3` names a bucket). Every
//! image is checked bit for bit against the same view rendered by the
//! servers alone. These tests run where `CRYPT3D_TEST_NATS` is set (the
//! cluster scripts/start-nats.sh started, which means nats-server is
//! installed), and skip otherwise, saying so.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::{
    collections::BTreeMap,
    net::TcpListener,
    path::{Path, PathBuf},
    process::{Child, Command, Output, Stdio},
    time::{Duration, Instant},
};

mod common;

use common::{bin, ok, wait_for};

/// Whether these tests run here, and, if so, this test's turn: they run
/// one at a time (each deployment is a dozen processes on two cores,
/// whose timings the tests bound).
fn enabled() -> Option<std::sync::MutexGuard<'static, ()>> {
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    if !std::env::var("CRYPT3D_TEST_NATS").is_ok_and(|v| !v.is_empty()) {
        eprintln!("skipping: CRYPT3D_TEST_NATS is not set (scripts/start-nats.sh)");
        return None;
    }
    Some(
        ONE_AT_A_TIME
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    )
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn kill(c: &mut Child) {
    let _ = c.kill();
    let _ = c.wait();
}

/// A three-node cluster on free loopback ports.
struct Nats {
    nodes: Vec<Option<Child>>,
    urls: Vec<String>,
}

impl Nats {
    fn start(dir: &Path) -> Self {
        let client: Vec<u16> = (0..3).map(|_| free_port()).collect();
        let cluster: Vec<u16> = (0..3).map(|_| free_port()).collect();
        let routes = cluster
            .iter()
            .map(|p| format!("nats://127.0.0.1:{p}"))
            .collect::<Vec<_>>()
            .join(",");
        let mut nodes = Vec::new();
        for i in 0..3 {
            let d = dir.join(format!("n{i}"));
            std::fs::create_dir_all(&d).unwrap();
            let log = std::fs::File::create(dir.join(format!("n{i}.log"))).unwrap();
            let child = Command::new("nats-server")
                .args(["-a", "127.0.0.1", "-p", &client[i].to_string(), "-n"])
                .arg(format!("n{i}"))
                .args(["-js", "-sd"])
                .arg(&d)
                .args(["--cluster_name", "t", "--cluster"])
                .arg(format!("nats://127.0.0.1:{}", cluster[i]))
                .args(["--routes", &routes])
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("nats-server (Debian package nats-server) is needed");
            nodes.push(Some(child));
        }
        wait_for("a JetStream meta leader", Duration::from_secs(30), || {
            (0..3).any(|i| {
                std::fs::read_to_string(dir.join(format!("n{i}.log"))).is_ok_and(|l| {
                    l.contains("JetStream cluster new metadata leader")
                        || l.contains("Self is new JetStream cluster metadata leader")
                })
            })
        });
        Self {
            nodes,
            urls: client
                .iter()
                .map(|p| format!("nats://127.0.0.1:{p}"))
                .collect(),
        }
    }

    fn csv(&self) -> String {
        self.urls.join(",")
    }

    fn kill(&mut self, i: usize) {
        if let Some(mut c) = self.nodes[i].take() {
            kill(&mut c);
        }
    }
}

impl Drop for Nats {
    fn drop(&mut self) {
        for i in 0..3 {
            self.kill(i);
        }
    }
}

/// Both clouds, their queues on one cluster (streams of their own) and
/// their stores, alice's phantom stored for bob; workers started on
/// demand.
struct Scaled {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    nats: Nats,
    public: Option<(Child, String)>,
    private: Option<(Child, String)>,
    workers: BTreeMap<String, Child>,
    scale: [Vec<String>; 2],
    public_extra: Vec<String>,
}

impl Drop for Scaled {
    fn drop(&mut self) {
        if let Some((mut c, _)) = self.private.take() {
            kill(&mut c);
        }
        if let Some((mut c, _)) = self.public.take() {
            kill(&mut c);
        }
        for c in self.workers.values_mut() {
            kill(c);
        }
    }
}

impl Scaled {
    /// The deployment with `store` (`None`: each cloud's directory store)
    /// and extra arguments for the public cloud.
    fn new(test: &str, store: Option<&str>, public_extra: &[&str]) -> Self {
        // A job whose tasks all stop fails after this; the node-kill test
        // gives the cluster's recovery (a new leader, redelivery) longer.
        let lease = if test == "kill9" { "60" } else { "15" };
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().to_path_buf();
        let nats = Nats::start(&root.join("nats"));
        let p = |s: &str| root.join(s).display().to_string();
        ok(&[
            "kma",
            "init",
            "--dir",
            &p("kma"),
            "--modulus-bits",
            "1024",
            "--plain-primes",
        ]);
        for c in ["public", "private"] {
            ok(&["kma", "server", c, "--dir", &p("kma"), "--out", &p(c)]);
        }
        let scale = |cloud: &str| -> Vec<String> {
            let store = match store {
                Some(s) => format!("{s}/{}-{test}/{cloud}", std::process::id()),
                None => p(&format!("{cloud}-store")),
            };
            [
                "--queue",
                &nats.csv(),
                "--queue-name",
                &format!("{test}_{cloud}"),
                "--store",
                &store,
                "--rays-per-task",
                "32",
                "--ack-wait-s",
                "2",
                "--max-deliver",
                "3",
                "--task-lease-s",
                lease,
            ]
            .iter()
            .map(|s| s.to_string())
            .collect()
        };
        let mut d = Self {
            scale: [scale("public"), scale("private")],
            _tmp: tmp,
            root,
            nats,
            public: None,
            private: None,
            workers: BTreeMap::new(),
            public_extra: public_extra.iter().map(|s| s.to_string()).collect(),
        };
        d.start_servers(true);
        for u in ["alice", "bob"] {
            ok(&[
                "kma",
                "add-user",
                "--dir",
                &d.p("kma"),
                "--user",
                u,
                "--user-dir",
                &d.p(u),
                "--public",
                &d.url(0),
                "--private",
                &d.url(1),
            ]);
        }
        ok(&[
            "--quiet",
            "pack",
            "--keys",
            &d.p("alice"),
            "--user",
            "alice",
            "--phantom",
            "12",
            "--layout",
            "per-voxel",
            "--out",
            &d.p("v.3dcv"),
        ]);
        ok(&[
            "upload",
            "--keys",
            &d.p("alice"),
            "--public",
            &d.url(0),
            "--name",
            "head",
            "--allow",
            "bob",
            &d.p("v.3dcv"),
        ]);
        d
    }

    fn p(&self, s: &str) -> String {
        self.root.join(s).display().to_string()
    }

    fn url(&self, cloud: usize) -> String {
        let c = if cloud == 0 {
            &self.public
        } else {
            &self.private
        };
        c.as_ref().unwrap().1.clone()
    }

    fn spawn(&self, args: &[String], log: &str) -> Child {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.root.join(log))
            .unwrap();
        bin()
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap()
    }

    fn server(&self, cloud: &str, scaled: bool, listen: &str) -> (Child, String) {
        let ready = self.root.join(format!("{cloud}.url"));
        let _ = std::fs::remove_file(&ready);
        let mut args: Vec<String> = ["serve", cloud, "--dir", &self.p(cloud), "--listen", listen]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.extend(["--ready-file".into(), ready.display().to_string()]);
        if cloud == "private" {
            args.extend(["--public".into(), self.url(0)]);
        } else {
            args.extend(self.public_extra.iter().cloned());
        }
        if scaled {
            args.extend(self.scale[usize::from(cloud == "private")].iter().cloned());
        }
        let mut child = self.spawn(&args, &format!("{cloud}.log"));
        let t = Instant::now();
        while !ready.exists() {
            let log = || {
                std::fs::read_to_string(self.root.join(format!("{cloud}.log"))).unwrap_or_default()
            };
            if let Some(status) = child.try_wait().unwrap() {
                panic!(
                    "the {cloud} cloud's server exited ({status}) before it was ready:\n{}",
                    log()
                );
            }
            if t.elapsed() > Duration::from_secs(90) {
                kill(&mut child);
                panic!(
                    "the {cloud} cloud's server was not ready within 90 s:\n{}",
                    log()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let url = std::fs::read_to_string(&ready).unwrap().trim().to_string();
        (child, url)
    }

    /// Both servers, on their old addresses if they ran before.
    fn start_servers(&mut self, scaled: bool) {
        let listen = |c: &Option<(Child, String)>| {
            c.as_ref().map_or("127.0.0.1:0".to_string(), |(_, u)| {
                u.trim_start_matches("https://").to_string()
            })
        };
        let (pl, vl) = (listen(&self.public), listen(&self.private));
        self.stop_servers();
        self.public = Some(self.server("public", scaled, &pl));
        self.private = Some(self.server("private", scaled, &vl));
    }

    fn stop_servers(&mut self) {
        for (child, _) in [&mut self.private, &mut self.public].into_iter().flatten() {
            kill(child);
        }
    }

    /// SIGKILL to the public cloud, then the public cloud again (scaled).
    fn restart_public(&mut self) {
        let url = self.url(0);
        kill(&mut self.public.as_mut().unwrap().0);
        self.public = Some(self.server("public", true, url.trim_start_matches("https://")));
        assert_eq!(self.url(0), url);
    }

    /// Starts worker `name` of `cloud`, single-threaded.
    fn worker(&mut self, cloud: &str, name: &str) {
        let mut args: Vec<String> = ["worker", cloud, "--threads", "1"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.extend(self.scale[usize::from(cloud == "private")].iter().cloned());
        if cloud == "public" {
            args.extend(["--dir".into(), self.p("public")]);
            args.extend(["--cache".into(), self.p(&format!("cache-{name}"))]);
        }
        let c = self.spawn(&args, &format!("worker-{name}.log"));
        self.workers.insert(name.to_string(), c);
    }

    fn kill_worker(&mut self, name: &str) {
        let mut c = self.workers.remove(name).unwrap();
        kill(&mut c);
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.root.join(name)).unwrap_or_default()
    }

    fn view(&self, out: &str) -> Command {
        let mut c = bin();
        c.args([
            "--quiet",
            "--force",
            "view",
            "--keys",
            &self.p("bob"),
            "--public",
            &self.url(0),
            "--private",
            &self.url(1),
            "--volume",
            "head",
            "--width",
            "16",
            "--height",
            "16",
            "--out",
            &self.p(out),
        ]);
        c
    }

    fn finish(&self, child: Child, timeout: Duration) -> Output {
        let t = Instant::now();
        let mut child = child;
        while child.try_wait().unwrap().is_none() {
            if t.elapsed() > timeout {
                let _ = child.kill();
                panic!("the view did not end within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        child.wait_with_output().unwrap()
    }

    /// Bob's view to `out`, waited for: its output.
    fn view_done(&self, out: &str) -> Output {
        self.finish(
            self.view(out).stderr(Stdio::piped()).spawn().unwrap(),
            Duration::from_secs(120),
        )
    }

    /// Bob's view to `out`, which must succeed: the PNG's bytes.
    fn view_png(&self, out: &str) -> Vec<u8> {
        let o = self.view_done(out);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(self.root.join(out)).unwrap()
    }

    /// Bob's view to `out`, which must fail within `within`: its error.
    fn view_fails(&self, out: &str, within: Duration) -> String {
        let t = Instant::now();
        let o = self.view_done(out);
        assert!(!o.status.success(), "the view to {out} did not fail");
        assert!(t.elapsed() < within, "it failed after {:?}", t.elapsed());
        String::from_utf8_lossy(&o.stderr).into_owned()
    }

    /// The view rendered by the servers alone (no queue), for comparison:
    /// the servers are restarted without their scale-out and then with it.
    fn single_process_png(&mut self) -> Vec<u8> {
        self.start_servers(false);
        let png = self.view_png("single.png");
        self.start_servers(true);
        png
    }

    /// The last lines of every log of the deployment's processes (for a
    /// failure's message).
    fn tails(&self) -> String {
        let mut out = String::new();
        let mut names: Vec<_> = std::fs::read_dir(&self.root)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".log"))
            .collect();
        names.sort();
        for n in names {
            let log = self.log(&n);
            let lines: Vec<&str> = log.lines().collect();
            out += &format!(
                "--- {n}\n{}\n",
                lines[lines.len().saturating_sub(8)..].join("\n")
            );
        }
        out
    }

    /// How many times each `(job, task)` was recorded as done, over every
    /// worker's log.
    fn done_counts(&self) -> BTreeMap<(String, u32), usize> {
        let mut out = BTreeMap::new();
        for e in std::fs::read_dir(&self.root).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with("worker-") {
                continue;
            }
            for line in self.log(&name).lines().filter(|l| l.contains("task done")) {
                let field = |k: &str| {
                    line.split_whitespace()
                        .find_map(|w| w.strip_prefix(k))
                        .unwrap()
                        .to_string()
                };
                // (The cloud from the log's name, worker-CLOUD-NAME.log.)
                let cloud = name.split('-').nth(1).unwrap().to_string();
                let key = (
                    format!("{cloud} {}", field("job=")),
                    field("task=").parse().unwrap(),
                );
                *out.entry(key).or_insert(0) += 1;
            }
        }
        out
    }
}

fn stores() -> Vec<Option<String>> {
    let mut v = vec![None];
    match std::env::var("CRYPT3D_TEST_S3") {
        Ok(b) if !b.is_empty() => v.push(Some(b)),
        _ => eprintln!("not on S3: CRYPT3D_TEST_S3 names no bucket"),
    }
    v
}

/// A worker killed with SIGKILL mid-task, then one NATS node of three:
/// the task is delivered again, the job completes, each task's piece is
/// taken once, and the image is the single process's, bit for bit.
#[test]
fn a_worker_killed_mid_task_and_a_nats_node_killed_mid_render_lose_nothing() {
    let Some(_turn) = enabled() else { return };
    for store in stores() {
        let mut d = Scaled::new("kill9", store.as_deref(), &[]);
        let want = d.single_process_png();
        for w in ["public-a", "public-b", "private-a", "private-b"] {
            d.worker(w.split('-').next().unwrap(), w);
        }
        let view = d.view("bob.png").stderr(Stdio::piped()).spawn().unwrap();
        wait_for("a public task to start", Duration::from_secs(60), || {
            d.log("worker-public-a.log").contains("task started")
        });
        d.kill_worker("public-a");
        // One node of the cluster goes, mid-render; the streams keep
        // their other replicas.
        d.nats.kill(2);
        let o = d.finish(view, Duration::from_secs(180));
        assert!(
            o.status.success(),
            "{}\n{}",
            String::from_utf8_lossy(&o.stderr),
            d.tails()
        );
        assert!(
            std::fs::read(d.root.join("bob.png")).unwrap() == want,
            "the image differs"
        );
        let counts = d.done_counts();
        assert_eq!(
            counts.len(),
            8 + 8,
            "256 rays in tasks of 32 at each cloud: {counts:?}"
        );
        // Each task was done (recorded), and each cloud's gatherer took
        // one piece per task. (Two records of one task can both be
        // accepted by nats-server before 2.9.21 when they race during a
        // leader change, nats-io/nats-server#4320: the gatherer takes
        // the first, and both pieces have the same bytes.)
        assert!(counts.values().all(|n| *n >= 1), "{counts:?}");
        for cloud in ["public", "private"] {
            let log = d.log(&format!("{cloud}.log"));
            assert!(
                log.lines()
                    .any(|l| l.contains("pieces gathered, one per task") && l.contains(" tasks=8 ")),
                "{cloud}: {}",
                d.tails()
            );
        }
        assert!(
            d.log("worker-public-b.log").contains("delivery=2"),
            "the killed worker's task was delivered again"
        );
    }
}

/// A task that fails on every delivery (its worker's copy of the volume
/// is damaged in the store) ends the job with the reason after its
/// deliveries; a job whose workers are all gone fails within its lease
/// and frees its caps; the public cloud restarted mid-job fails the job
/// cleanly and its tasks are dropped; each time the next view works.
#[test]
fn failing_tasks_vanished_workers_and_a_restarted_server_end_jobs_cleanly() {
    let Some(_turn) = enabled() else { return };
    let mut d = Scaled::new("faults", None, &["--jobs-per-user", "1"]);
    let want = d.single_process_png();
    for w in ["public-a", "private-a"] {
        d.worker(w.split('-').next().unwrap(), w);
    }
    // A first view uploads the volume to the store.
    assert!(d.view_png("first.png") == want);

    // Damaged in the store (the server's own copy is intact).
    let stored = std::fs::read_dir(d.root.join("public-store/volumes"))
        .unwrap()
        .flatten()
        .next()
        .unwrap()
        .path();
    let mut bytes = std::fs::read(&stored).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x40;
    std::fs::write(&stored, &bytes).unwrap();
    let err = d.view_fails("bad.png", Duration::from_secs(60));
    assert!(
        err.contains("deliveries") && err.contains("checksum"),
        "{err}"
    );
    // Repaired, it renders again (the damaged copy was not kept).
    bytes[at] ^= 0x40;
    std::fs::write(&stored, &bytes).unwrap();
    assert!(d.view_png("again.png") == want);

    // Every public worker gone: the job fails within its lease (15 s) and
    // bob's one job slot is free again.
    d.kill_worker("public-a");
    let err = d.view_fails("gone.png", Duration::from_secs(45));
    assert!(err.contains("lease") && err.contains("workers"), "{err}");
    d.worker("public", "public-b");
    // (A job slot still held would refuse this view: --jobs-per-user 1.)
    assert!(d.view_png("back.png") == want);

    // The public cloud killed mid-job and restarted: the job fails with a
    // clear reason, its tasks are dropped, and the next view works.
    d.kill_worker("public-b");
    let accepted = |d: &Scaled| d.log("public.log").matches("render status=202").count();
    let before = accepted(&d);
    let view = d.view("cut.png").stderr(Stdio::piped()).spawn().unwrap();
    wait_for("the job to be accepted", Duration::from_secs(30), || {
        accepted(&d) > before
    });
    std::thread::sleep(Duration::from_millis(300));
    d.restart_public();
    let o = d.finish(view, Duration::from_secs(120));
    assert!(!o.status.success(), "a job cut by a restart did not fail");
    let log = d.log("public.log");
    assert!(
        log.contains("jobs interrupted by a stop were marked failed"),
        "{}\n{log}",
        String::from_utf8_lossy(&o.stderr)
    );
    d.worker("public", "public-c");
    assert!(d.view_png("after.png") == want);
    // Only the last job's 8 tasks were done: the interrupted job's were
    // dropped unrun.
    let c = d.log("worker-public-c.log");
    assert_eq!(c.matches("task done").count(), 8, "{c}");
}

/// The demo through both servers on workers, as its contract has it:
/// `exact` for every worker count, and the summary says how it ran.
#[test]
fn the_demo_on_workers_is_exact_and_says_so() {
    let Some(_turn) = enabled() else { return };
    for (workers, layout) in [("1", "shared"), ("3", "per-voxel")] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("demo");
        ok(&[
            "--quiet",
            "demo",
            "--services",
            "--workers",
            workers,
            "--worker-threads",
            "1",
            "--size",
            "12",
            "--image",
            "12",
            "--layout",
            layout,
            "--out",
            out.to_str().unwrap(),
        ]);
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["exact"], true, "{s}");
        assert_eq!(s["workers"], workers.parse::<u64>().unwrap());
        assert_eq!(s["engine"], "nats-jetstream");
        assert!(s["clouds_s"]["public_render"].as_f64().unwrap() > 0.0);
        // Each cloud's workers did the tasks: 144 rays, at least 64 a task.
        let done: usize = std::fs::read_dir(out.join("workers"))
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".log"))
            .map(|e| {
                std::fs::read_to_string(e.path())
                    .unwrap()
                    .matches("task done")
                    .count()
            })
            .sum();
        assert_eq!(
            done,
            2 * 3,
            "{layout}: 144 rays in 3 tasks of 64 at each cloud"
        );
    }
}
