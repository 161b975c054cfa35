//! The servers as a hospital would run them: child processes killed with
//! SIGKILL mid-upload and mid-render and restarted, twenty concurrent
//! operations, slow and oversized requests. With `CRYPT3D_TEST_PG` set to
//! a PostgreSQL URL, every test runs against PostgreSQL as well.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::{
    io::{Read, Write},
    net::TcpStream,
    path::{Path, PathBuf},
    process::{Child, Command, Output, Stdio},
    sync::Arc,
    time::{Duration, Instant},
};

mod common;

use common::{bin, ok, run, wait_for};

/// The databases every test runs against: SQLite, and PostgreSQL when
/// `CRYPT3D_TEST_PG` names a server (each test gets a database of its own).
fn databases(test: &str) -> Vec<Option<String>> {
    crypt3d_services::testing::databases(&format!("crypt3d_{test}"))
}

struct Cloud {
    child: Child,
    url: String,
}

struct Deployment {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    db: Option<String>,
    public: Option<Cloud>,
    private: Option<Cloud>,
    extra: Vec<String>,
}

impl Drop for Deployment {
    fn drop(&mut self) {
        for c in [self.public.take(), self.private.take()]
            .into_iter()
            .flatten()
        {
            let mut c = c;
            let _ = c.child.kill();
            let _ = c.child.wait();
        }
    }
}

impl Deployment {
    fn new(db: Option<String>, extra: &[&str]) -> Self {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().to_path_buf();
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
        ok(&[
            "kma",
            "server",
            "public",
            "--dir",
            &p("kma"),
            "--out",
            &p("public"),
        ]);
        ok(&[
            "kma",
            "server",
            "private",
            "--dir",
            &p("kma"),
            "--out",
            &p("private"),
        ]);
        let mut d = Self {
            _tmp: tmp,
            root,
            db,
            public: None,
            private: None,
            extra: extra.iter().map(|s| s.to_string()).collect(),
        };
        d.start_public("127.0.0.1:0");
        d.start_private();
        for u in ["alice", "bob"] {
            d.add_user(u);
        }
        d
    }

    fn p(&self, s: &str) -> String {
        self.root.join(s).display().to_string()
    }

    fn spawn(&self, args: &[String], ready: &Path, log: &str) -> Cloud {
        let _ = std::fs::remove_file(ready);
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.root.join(log))
            .unwrap();
        let child = bin()
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        wait_for("a server's ready file", Duration::from_secs(30), || {
            ready.exists()
        });
        let url = std::fs::read_to_string(ready).unwrap().trim().to_string();
        Cloud { child, url }
    }

    fn start_public(&mut self, listen: &str) {
        let mut args: Vec<String> = [
            "serve",
            "public",
            "--dir",
            &self.p("public"),
            "--listen",
            listen,
            "--ready-file",
            &self.p("public.url"),
            "--handshake-timeout-s",
            "2",
            "--idle-timeout-s",
            "2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if let Some(db) = &self.db {
            args.extend(["--db".to_string(), db.clone()]);
        }
        args.extend(self.extra.iter().cloned());
        self.public = Some(self.spawn(&args, &self.root.join("public.url"), "public.log"));
    }

    fn start_private(&mut self) {
        self.start_private_on("127.0.0.1:0");
    }

    fn start_private_on(&mut self, listen: &str) {
        let public = self.public_url();
        let args: Vec<String> = [
            "serve",
            "private",
            "--dir",
            &self.p("private"),
            "--public",
            &public,
            "--listen",
            listen,
            "--ready-file",
            &self.p("private.url"),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        self.private = Some(self.spawn(&args, &self.root.join("private.url"), "private.log"));
    }

    /// SIGKILL, as a crash or the OOM killer would.
    fn kill_public(&mut self) {
        let mut c = self.public.take().unwrap();
        c.child.kill().unwrap();
        c.child.wait().unwrap();
    }

    /// The public cloud again, on its old address.
    fn restart_public(&mut self, old: &str) {
        self.start_public(old.trim_start_matches("https://"));
        assert_eq!(self.public_url(), old);
    }

    fn public_url(&self) -> String {
        self.public.as_ref().unwrap().url.clone()
    }

    fn private_url(&self) -> String {
        self.private.as_ref().unwrap().url.clone()
    }

    fn add_user(&self, u: &str) -> Output {
        run(&[
            "kma",
            "add-user",
            "--dir",
            &self.p("kma"),
            "--user",
            u,
            "--user-dir",
            &self.p(u),
            "--public",
            &self.public_url(),
            "--private",
            &self.private_url(),
        ])
    }

    fn revoke(&self, u: &str) -> Output {
        run(&[
            "kma",
            "revoke",
            "--dir",
            &self.p("kma"),
            "--user",
            u,
            "--public",
            &self.public_url(),
            "--private",
            &self.private_url(),
        ])
    }

    fn pack(&self, phantom: u32, layout: &str, out: &str) {
        ok(&[
            "--quiet",
            "pack",
            "--keys",
            &self.p("alice"),
            "--user",
            "alice",
            "--phantom",
            &phantom.to_string(),
            "--layout",
            layout,
            "--out",
            &self.p(out),
        ]);
    }

    fn upload(&self, name: &str, file: &str) -> Output {
        run(&[
            "upload",
            "--keys",
            &self.p("alice"),
            "--public",
            &self.public_url(),
            "--name",
            name,
            "--allow",
            "bob",
            &self.p(file),
        ])
    }

    fn volumes(&self, user: &str) -> Output {
        run(&[
            "volumes",
            "--keys",
            &self.p(user),
            "--public",
            &self.public_url(),
            "--json",
        ])
    }

    fn listed(&self, user: &str) -> Vec<String> {
        let o = self.volumes(user);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v.as_array()
            .unwrap()
            .iter()
            .map(|e| e["name"].as_str().unwrap().to_string())
            .collect()
    }

    fn view_cmd(&self, user: &str, volume: &str, size: u32, out: &str) -> Command {
        let mut c = bin();
        c.args([
            "--quiet",
            "--force",
            "view",
            "--keys",
            &self.p(user),
            "--public",
            &self.public_url(),
            "--private",
            &self.private_url(),
            "--volume",
            volume,
            "--width",
            &size.to_string(),
            "--height",
            &size.to_string(),
            "--out",
            &self.p(out),
        ]);
        c
    }

    /// A TLS connection as `user`.
    fn tls(&self, user: &str) -> rustls::StreamOwned<rustls::ClientConnection, TcpStream> {
        let creds = crypt3d_services::pki::Credentials::load(&self.root.join(user)).unwrap();
        let conn = rustls::ClientConnection::new(
            creds.client_config().unwrap(),
            "127.0.0.1".try_into().unwrap(),
        )
        .unwrap();
        let tcp = TcpStream::connect(self.public_url().trim_start_matches("https://")).unwrap();
        tcp.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        rustls::StreamOwned::new(conn, tcp)
    }

    fn entries(&self, sub: &str) -> Vec<String> {
        std::fs::read_dir(self.root.join("public").join(sub))
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default()
    }
}

#[test]
fn kill_9_during_upload_and_render_then_restart() {
    // Kept whole: one scenario: the restarts act on the state the kills before left.
    for db in databases("kill9") {
        let mut d = Deployment::new(db, &[]);
        // Big enough that each stage is still under way when it is
        // killed (a re-encryption of seconds), small enough to keep the
        // test short.
        d.pack(20, "per-voxel", "v.3dcv");
        let url = d.public_url();

        // 1. Killed while the body streams in (and is re-encrypted as it
        // arrives): half the volume sent.
        let bytes = std::fs::read(d.root.join("v.3dcv")).unwrap();
        let mut s = d.tls("alice");
        write!(
            s,
            "PUT /v1/volumes/head?allow=bob HTTP/1.1\r\nhost: x\r\ncontent-length: {}\r\n\r\n",
            bytes.len()
        )
        .unwrap();
        s.write_all(&bytes[..bytes.len() / 2]).unwrap();
        s.flush().unwrap();
        wait_for(
            "the re-encryption of the arriving upload",
            Duration::from_secs(10),
            || !d.entries("volumes").is_empty(),
        );
        d.kill_public();
        d.restart_public(&url);
        assert!(
            d.listed("alice").is_empty(),
            "a half-uploaded volume is listed"
        );
        assert!(d.entries("uploads").is_empty() && d.entries("volumes").is_empty());

        // 2. Killed while it re-encrypts an upload sent whole.
        let up = bin()
            .args([
                "upload",
                "--keys",
                &d.p("alice"),
                "--public",
                &url,
                "--name",
                "head",
                "--allow",
                "bob",
                &d.p("v.3dcv"),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for("re-encryption to start", Duration::from_secs(30), || {
            !d.entries("volumes").is_empty()
        });
        d.kill_public();
        let out = up.wait_with_output().unwrap();
        assert!(
            !out.status.success(),
            "the upload claims success although the server died"
        );
        d.restart_public(&url);
        assert!(
            d.listed("alice").is_empty(),
            "a half-stored volume is listed"
        );
        assert!(
            d.entries("volumes").is_empty(),
            "a half-written volume file is left: {:?}",
            d.entries("volumes")
        );

        // The upload, run again, lands whole.
        let o = d.upload("head", "v.3dcv");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(d.listed("bob"), ["head"]);

        // 3. Killed mid-render and restarted: the client following the job
        // reaches the restarted server, which failed the job with a
        // reason; the view runs again afterwards.
        let view = d
            .view_cmd("bob", "head", 40, "bob.png")
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for("the render to start", Duration::from_secs(30), || {
            !d.entries("partials").is_empty()
        });
        d.kill_public();
        d.restart_public(&url);
        let out = view.wait_with_output().unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("the server stopped while it ran"), "{err}");
        let o = d.view_cmd("bob", "head", 16, "bob.png").output().unwrap();
        assert!(
            o.status.success(),
            "render after restart: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(d.root.join("bob.png").exists());
        // The Key Store is as it was: bob still enrolled, alice still owner.
        assert_eq!(d.listed("alice"), ["head"]);
    }
}

#[test]
fn twenty_concurrent_enrolments_revocations_uploads_and_renders() {
    for db in databases("concurrent") {
        let d = Arc::new(Deployment::new(db, &["--jobs-per-user", "8"]));
        for u in ["r0", "r1", "r2", "r3", "r4"] {
            assert!(d.add_user(u).status.success());
        }
        d.pack(8, "shared", "small.3dcv");
        assert!(d.upload("base", "small.3dcv").status.success());
        let mut threads = Vec::new();
        for i in 0..20 {
            let d = d.clone();
            threads.push(std::thread::spawn(move || match i % 4 {
                0 => d.add_user(&format!("u{}", i / 4)),
                1 => d.revoke(&format!("r{}", i / 4)),
                2 => d.upload(&format!("v{}", i / 4), "small.3dcv"),
                _ => d
                    .view_cmd("bob", "base", 8, &format!("bob{}.png", i / 4))
                    .output()
                    .unwrap(),
            }));
        }
        for (i, t) in threads.into_iter().enumerate() {
            let o = t.join().unwrap();
            assert!(
                o.status.success(),
                "operation {i}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        for i in 0..5 {
            assert!(
                d.volumes(&format!("u{i}")).status.success(),
                "u{i} was enrolled"
            );
            let o = d.volumes(&format!("r{i}"));
            assert!(
                !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("403"),
                "r{i} was revoked"
            );
        }
        let mut listed = d.listed("alice");
        listed.sort();
        assert_eq!(listed, ["base", "v0", "v1", "v2", "v3", "v4"]);
        let first = std::fs::read(d.root.join("bob0.png")).unwrap();
        for i in 1..5 {
            assert_eq!(
                std::fs::read(d.root.join(format!("bob{i}.png"))).unwrap(),
                first,
                "render {i} differs"
            );
        }
    }
}

#[test]
fn slow_malformed_and_oversized_requests_are_refused() {
    for db in databases("refusals") {
        let d = Deployment::new(db, &["--max-upload-mib", "1"]);
        // A client that connects and says nothing is dropped.
        let mut tcp = TcpStream::connect(d.public_url().trim_start_matches("https://")).unwrap();
        tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let t = Instant::now();
        let mut buf = [0u8; 16];
        let n = tcp.read(&mut buf).unwrap_or(0);
        assert_eq!(n, 0);
        assert!(
            t.elapsed() < Duration::from_secs(8),
            "the silent client was kept {:?}",
            t.elapsed()
        );

        // A body that stalls gets 408.
        let mut s = d.tls("alice");
        s.write_all(b"POST /v1/volumes/x/policy HTTP/1.1\r\nhost: x\r\ncontent-length: 100\r\n\r\n{\"allow\"").unwrap();
        s.flush().unwrap();
        let mut answer = String::new();
        let _ = s.read_to_string(&mut answer);
        assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");

        // Oversized: a policy change and an upload over the cap.
        let mut s = d.tls("alice");
        let big = vec![b' '; 100_000];
        write!(s, "POST /v1/volumes/x/policy HTTP/1.1\r\nhost: x\r\nconnection: close\r\ncontent-length: {}\r\n\r\n", big.len()).unwrap();
        let _ = s.write_all(&big);
        let mut answer = String::new();
        let _ = s.read_to_string(&mut answer);
        assert!(answer.starts_with("HTTP/1.1 413"), "{answer}");
        d.pack(12, "per-voxel", "big.3dcv");
        let o = d.upload("big", "big.3dcv");
        assert!(
            !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("413"),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );

        // Malformed: not a volume file.
        std::fs::write(d.root.join("junk.3dcv"), b"3DCV but not really").unwrap();
        let o = d.upload("junk", "junk.3dcv");
        assert!(
            !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("400"),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        // A volume cut short, or with bytes after its end, is refused as
        // it streams in, and nothing of it is kept.
        d.pack(6, "shared", "whole.3dcv");
        let whole = std::fs::read(d.root.join("whole.3dcv")).unwrap();
        let mut padded = whole.clone();
        padded.extend_from_slice(b"extra");
        for (name, bytes) in [
            ("cut", &whole[..whole.len() * 2 / 3]),
            ("padded", &padded[..]),
        ] {
            std::fs::write(d.root.join(format!("{name}.3dcv")), bytes).unwrap();
            let o = d.upload(name, &format!("{name}.3dcv"));
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(
                !o.status.success() && err.contains("400") && err.contains("truncated or padded"),
                "{name}: {err}"
            );
        }
        assert!(
            d.entries("volumes").is_empty(),
            "{:?}",
            d.entries("volumes")
        );
        assert!(d.listed("alice").is_empty());
        assert!(d.entries("volumes").is_empty() && d.entries("uploads").is_empty());
        // The server is still up.
        assert!(d.volumes("bob").status.success());
    }
}

#[test]
fn demo_through_the_services_both_layouts_and_restart_from_its_dirs() {
    for layout in ["shared", "per-voxel"] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("demo");
        let o = run(&[
            "--quiet",
            "demo",
            "--services",
            "--out",
            &out.display().to_string(),
            "--size",
            "12",
            "--image",
            "8",
            "--layout",
            layout,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["transport"], "https");
        assert_eq!(s["exact"], true);
        assert_eq!(s["revoked_user_refused"], true);
        // The servers start again from the directories the summary names.
        let public_dir = s["files"]["public_dir"].as_str().unwrap();
        let ready = tmp.path().join("again.url");
        let mut child = bin()
            .args([
                "serve",
                "public",
                "--dir",
                public_dir,
                "--ready-file",
                &ready.display().to_string(),
            ])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        wait_for(
            "the restarted public cloud",
            Duration::from_secs(30),
            || ready.exists(),
        );
        let url = std::fs::read_to_string(&ready).unwrap().trim().to_string();
        let o = run(&[
            "volumes",
            "--keys",
            &out.join("users/alice").display().to_string(),
            "--public",
            &url,
        ]);
        let _ = child.kill();
        let _ = child.wait();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(
            String::from_utf8_lossy(&o.stdout).starts_with("demo\t12×12×12"),
            "{}",
            String::from_utf8_lossy(&o.stdout)
        );
    }
}

#[test]
fn load_reports_every_render_bit_exact() {
    let o = run(&[
        "--quiet",
        "load",
        "--users",
        "1,3",
        "--renders",
        "2",
        "--size",
        "8",
        "--image",
        "6",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    for (l, users) in lines.iter().zip([1, 3]) {
        assert_eq!(l["users"], users);
        assert_eq!(l["renders"], users * 2);
        assert_eq!(l["exact"], users * 2);
        assert!(l["p99_ms"].as_f64().unwrap() >= l["p50_ms"].as_f64().unwrap());
        assert!(l["public_peak_mib"].as_f64().unwrap() > 0.0);
    }
}

/// A trusted writer over the network: `kma add-writer` with the public
/// cloud's URL gives it keys and a `writer:` identity; it uploads a
/// volume it packed server-encrypted, which bob renders; a user-encrypted
/// upload under its identity is refused, and so is everything once
/// `kma revoke-writer` removed it.
#[test]
fn a_trusted_writer_uploads_over_the_network_until_removed() {
    for db in databases("writer") {
        let d = Deployment::new(db, &[]);
        let url = d.public_url();
        let writer = |verb: &str| {
            let mut a = vec!["kma", verb, "--dir"];
            let (kma, lab) = (d.p("kma"), d.p("lab"));
            a.extend([kma.as_str(), "--writer", "lab"]);
            if verb == "add-writer" {
                a.extend(["--writer-dir", lab.as_str()]);
            }
            a.extend(["--public", url.as_str()]);
            ok(&a)
        };
        let out = writer("add-writer");
        assert!(out.contains("writer \"lab\" added"), "{out}");
        // Added once only.
        let again = run(&[
            "kma",
            "add-writer",
            "--dir",
            &d.p("kma"),
            "--writer",
            "lab",
            "--writer-dir",
            &d.p("lab2"),
            "--public",
            &url,
        ]);
        assert!(!again.status.success(), "a writer was added twice");
        ok(&[
            "--quiet",
            "pack",
            "--phantom",
            "6",
            "--layout",
            "shared",
            "--keys",
            &d.p("lab"),
            "--user",
            "lab",
            "--direct",
            "--out",
            &d.p("lab.3dcv"),
        ]);
        let upload = |name: &str, file: &str| {
            run(&[
                "upload",
                "--keys",
                &d.p("lab"),
                "--public",
                &url,
                "--name",
                name,
                "--allow",
                "bob",
                &d.p(file),
            ])
        };
        let o = upload("labvol", "lab.3dcv");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(d.listed("bob"), ["labvol"]);
        let o = d.view_cmd("bob", "labvol", 8, "lab.png").output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // A user-encrypted volume is not the writer's to upload.
        d.pack(6, "shared", "alice.3dcv");
        let o = upload("other", "alice.3dcv");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("403"), "{err}");
        writer("revoke-writer");
        let o = upload("labvol2", "lab.3dcv");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("not a trusted writer"),
            "{err}"
        );
        assert_eq!(d.listed("bob"), ["labvol"]);
    }
}

/// The private cloud killed while a partial render streams to it: started
/// again (on its address), it is given the job anew, and the user's
/// `view`, still waiting, gets its image.
#[test]
fn kill_9_of_the_private_cloud_mid_render_and_restart_finish_the_job() {
    for db in databases("kill9private") {
        let mut d = Deployment::new(db, &[]);
        d.pack(20, "per-voxel", "v.3dcv");
        let o = d.upload("head", "v.3dcv");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // A render of seconds: still under way when the private cloud is
        // killed half a second after it started.
        let view = d
            .view_cmd("bob", "head", 20, "bob.png")
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The render has started, and the private cloud (long-polling)
        // claims it at once.
        wait_for("the render to start", Duration::from_secs(30), || {
            !d.entries("partials").is_empty()
        });
        std::thread::sleep(Duration::from_millis(500));
        let old = d.private_url();
        let mut c = d.private.take().unwrap();
        c.child.kill().unwrap();
        c.child.wait().unwrap();
        d.start_private_on(old.trim_start_matches("https://"));
        assert_eq!(d.private_url(), old);
        let mut view = view;
        let t = Instant::now();
        while view.try_wait().unwrap().is_none() {
            if t.elapsed() > Duration::from_secs(180) {
                let _ = view.kill();
                panic!("the job was never finished after the private cloud's restart");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let out = view.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "the view did not survive the private cloud's restart: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(d.root.join("bob.png").exists());
    }
}

/// A second server on a running server's directory is refused at once,
/// naming the holder, and removes nothing of the running one's (its
/// in-flight files stay); so is a second server on its database. What a
/// killed server left in its directory is removed at its next start.
#[test]
fn a_second_server_on_a_directory_or_database_is_refused() {
    for db in databases("second") {
        let mut d = Deployment::new(db.clone(), &[]);
        let url = d.public_url();
        let pid = d.public.as_ref().unwrap().child.id();
        // Named as the running server's own temporaries are.
        let live = [
            d.root
                .join(format!("public/volumes/.head.3dcv.{pid}-7.staging")),
            d.root.join(format!(
                "public/volumes/..head.3dcv.{pid}-7.staging.{pid}.partial"
            )),
        ];
        for f in &live {
            std::fs::write(f, b"in flight").unwrap();
        }
        let serve = |cloud: &str, dir: &str| {
            let mut args = vec![
                "serve".to_string(),
                cloud.into(),
                "--dir".into(),
                d.p(dir),
                "--listen".into(),
                "127.0.0.1:0".into(),
            ];
            if cloud == "private" {
                args.extend(["--public".into(), url.clone()]);
            }
            if let Some(db) = &db {
                args.extend(["--db".into(), db.clone()]);
            }
            let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert!(!o.status.success(), "a second {cloud} server started");
            String::from_utf8_lossy(&o.stderr).into_owned()
        };
        let err = serve("public", "public");
        assert!(
            err.contains("in use by another public cloud server")
                && err.contains(&format!("process {pid}")),
            "{err}"
        );
        assert!(
            live.iter().all(|f| f.exists()),
            "the second server removed files"
        );
        let err = serve("private", "private");
        assert!(
            err.contains("in use by another private cloud server"),
            "{err}"
        );
        if db.is_some() {
            // Another directory, the same database.
            ok(&[
                "kma",
                "server",
                "public",
                "--dir",
                &d.p("kma"),
                "--out",
                &d.p("public2"),
            ]);
            let err = serve("public", "public2");
            assert!(err.contains("database") && err.contains("in use"), "{err}");
        }
        // The running server still answers.
        assert!(d.volumes("alice").status.success());

        // Killed, its temporaries are left; the next start removes them.
        d.kill_public();
        assert!(live.iter().all(|f| f.exists()));
        d.restart_public(&url);
        assert!(
            live.iter().all(|f| !f.exists()),
            "{:?}",
            d.entries("volumes")
        );
    }
}

/// Over the network too, a revocation at the public cloud alone is
/// finished later at the private cloud; then nothing is left to revoke.
#[test]
fn a_public_only_revocation_is_finished_over_the_network() {
    let d = Deployment::new(None, &[]);
    let o = run(&[
        "kma",
        "revoke",
        "--dir",
        &d.p("kma"),
        "--user",
        "bob",
        "--public",
        &d.public_url(),
        "--public-only",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = d.revoke("bob");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = d.revoke("bob");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("revoked already"),
        "{err}"
    );
}

/// `view` says its job as soon as the public cloud accepts it; cut off
/// then (killed, as a lost connection or a closed laptop would), `view
/// --job` picks the job up again and decrypts the same image, and the
/// request it kept goes once the image is out. A job not kept is refused
/// in words.
#[test]
fn a_view_cut_off_after_acceptance_is_picked_up_again_by_its_job() {
    use std::io::BufRead;
    let d = Deployment::new(None, &[]);
    d.pack(8, "per-voxel", "v.3dcv");
    let o = d.upload("head", "v.3dcv");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = d.view_cmd("bob", "head", 24, "want.png").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want = std::fs::read(d.root.join("want.png")).unwrap();
    let mut child = d
        .view_cmd("bob", "head", 24, "cut.png")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let job = lines
        .find_map(|l| {
            l.ok()?
                .strip_prefix("job ")?
                .split_whitespace()
                .next()
                .map(String::from)
        })
        .expect("view printed no job id");
    child.kill().unwrap();
    child.wait().unwrap();
    let kept = d.root.join(format!("bob/jobs/{job}.3dk"));
    assert!(kept.exists(), "the request of job {job} was not kept");
    let again = |job: &str| {
        run(&[
            "--quiet",
            "--force",
            "view",
            "--keys",
            &d.p("bob"),
            "--public",
            &d.public_url(),
            "--private",
            &d.private_url(),
            "--job",
            job,
            "--out",
            &d.p("again.png"),
        ])
    };
    let o = again(&job);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read(d.root.join("again.png")).unwrap() == want);
    assert!(!kept.exists(), "the kept request outlived its image");
    let o = again(&job);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no request of job"),
        "{err}"
    );
}

/// SIGTERM stops the public cloud promptly even while the private cloud
/// long-polls it for work (the poll waits up to 20 s): the poll is
/// answered at once and the server exits cleanly.
#[test]
fn sigterm_stops_the_public_cloud_without_waiting_on_long_polls() {
    let mut d = Deployment::new(None, &[]);
    // Let the private cloud's first long poll reach the public cloud.
    std::thread::sleep(Duration::from_secs(2));
    let mut public = d.public.take().unwrap();
    let pid = public.child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let mut status = None;
    // Well inside the poll's 20 s: a server waiting on the poll fails it.
    wait_for(
        "the public cloud to exit after SIGTERM",
        Duration::from_secs(10),
        || {
            status = public.child.try_wait().unwrap();
            status.is_some()
        },
    );
    assert!(status.unwrap().success(), "{status:?}");
}

/// An OpenMetrics text exposition, parsed strictly: each family's `TYPE`
/// before its samples, every sample `name{labels} value` with a number,
/// `# EOF` last. The samples, by name and label text.
fn parse_openmetrics(text: &str) -> Vec<(String, String, f64)> {
    let mut typed = std::collections::BTreeMap::new();
    let mut samples = Vec::new();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.last(), Some(&"# EOF"), "no # EOF at the end:\n{text}");
    for line in &lines[..lines.len() - 1] {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').unwrap();
            assert!(
                ["counter", "gauge", "histogram"].contains(&kind),
                "type {kind}"
            );
            typed.insert(name.to_string(), kind.to_string());
            continue;
        }
        if line.starts_with("# HELP ") || line.starts_with("# UNIT ") {
            continue;
        }
        let (series, value) = line.rsplit_once(' ').unwrap();
        let value: f64 = value
            .parse()
            .unwrap_or_else(|_| panic!("value in {line:?}"));
        let (name, labels) = match series.split_once('{') {
            Some((n, l)) => (n, l.strip_suffix('}').unwrap()),
            None => (series, ""),
        };
        let family = typed
            .keys()
            .filter(|f| name.starts_with(f.as_str()))
            .max_by_key(|f| f.len())
            .unwrap_or_else(|| panic!("{name} has no TYPE before it"));
        assert!(
            name == family
                || ["_total", "_bucket", "_sum", "_count", "_created"]
                    .iter()
                    .any(|s| name == format!("{family}{s}")),
            "{name} is not of family {family}"
        );
        samples.push((name.to_string(), labels.to_string(), value));
    }
    samples
}

/// One plain-HTTP GET, as `curl URL` makes it: the status line and body.
fn http_get(url: &str) -> (String, String) {
    let rest = url.strip_prefix("http://").unwrap();
    let (host, path) = rest.split_once('/').unwrap();
    let mut tcp = TcpStream::connect(host).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    write!(
        tcp,
        "GET /{path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut answer = String::new();
    tcp.read_to_string(&mut answer).unwrap();
    let (head, body) = answer.split_once("\r\n\r\n").unwrap();
    let status = head.lines().next().unwrap().to_string();
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: application/openmetrics-text")
            || !status.contains("200"),
        "{head}"
    );
    // The body is chunked or sized; a sized one is taken whole.
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        let mut out = String::new();
        let mut rest = body;
        loop {
            let (size, after) = rest.split_once("\r\n").unwrap();
            let n = usize::from_str_radix(size.trim(), 16).unwrap();
            if n == 0 {
                break;
            }
            out.push_str(&after[..n]);
            rest = &after[n + 2..];
        }
        out
    } else {
        body.to_string()
    };
    (status, body)
}

#[test]
fn a_config_file_sets_the_flags_and_metrics_count_what_was_served() {
    let conf = tempfile::tempdir().unwrap();
    let ready = conf.path().join("metrics.url");
    let file = conf.path().join("public.toml");
    std::fs::write(
        &file,
        format!(
            "# the public cloud's settings\nmetrics-listen = \"127.0.0.1:0\"\nmetrics_ready_file = {:?}\nmax-connections = 32\nhandshake-timeout-s = 3.5\n",
            ready.display().to_string()
        ),
    )
    .unwrap();
    let d = Deployment::new(None, &["--config", &file.display().to_string()]);
    d.pack(8, "per-voxel", "v.3dv");
    let o = d.upload("vol", "v.3dv");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = d.view_cmd("bob", "vol", 4, "bob.png").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let url = std::fs::read_to_string(&ready).unwrap().trim().to_string();
    assert!(
        url.starts_with("http://127.0.0.1:") && url.ends_with("/metrics"),
        "{url}"
    );
    // The job reaches "finished" once the private cloud has reported.
    let mut samples = Vec::new();
    wait_for(
        "the job finished in the metrics",
        Duration::from_secs(30),
        || {
            let (status, body) = http_get(&url);
            assert!(status.contains("200"), "{status}\n{body}");
            samples = parse_openmetrics(&body);
            samples.iter().any(|(n, l, v)| {
                n == "crypt3d_jobs" && l.contains("state=\"finished\"") && *v == 1.0
            })
        },
    );
    let value = |name: &str, label: &str| {
        samples
            .iter()
            .filter(|(n, l, _)| n == name && l.contains(label))
            .map(|(_, _, v)| *v)
            .sum::<f64>()
    };
    // Every state is reported, the one job in one of them.
    assert_eq!(value("crypt3d_jobs", "cloud=\"public\""), 1.0);
    assert_eq!(
        samples
            .iter()
            .filter(|(n, _, _)| n == "crypt3d_jobs")
            .count(),
        8,
        "{samples:?}"
    );
    assert_eq!(value("crypt3d_queue_depth", ""), 0.0);
    // An 8³ volume framed in a 4×4 view casts some samples on each ray.
    assert!(
        value("crypt3d_samples_rendered_total", "") > 16.0,
        "{samples:?}"
    );
    // The upload and the render request were timed under their routes'
    // templates, never under a volume's name.
    assert_eq!(
        value(
            "crypt3d_http_request_duration_seconds_count",
            "route=\"/v1/volumes/{name}/render\""
        ),
        1.0
    );
    assert!(
        value(
            "crypt3d_http_request_duration_seconds_count",
            "route=\"/v1/volumes/{name}\""
        ) >= 1.0
    );
    assert!(
        !samples
            .iter()
            .any(|(_, l, _)| l.contains("vol\"") || l.contains("bob"))
    );
    // Only GET /metrics is served there.
    let (status, _) = http_get(&url.replace("/metrics", "/v1/volumes"));
    assert!(status.contains("404"), "{status}");

    // A bad setting is refused before the server starts, naming the file.
    let serve_with = |settings: &str| {
        std::fs::write(&file, settings).unwrap();
        let o = run(&[
            "serve",
            "public",
            "--config",
            &file.display().to_string(),
            "--dir",
            &d.p("public"),
        ]);
        assert_eq!(o.status.code(), Some(2));
        o
    };
    let o = serve_with("max-conections = 3\n");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: ")
            && err.contains("public.toml")
            && err.contains("\"max-conections\" is not a setting"),
        "{err}"
    );
    // A value is checked by the flag's own parser.
    let o = serve_with("max-connections = 0\n");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--max-connections"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
