//! `3dcrypt demo --services`: the demo's flow through both servers,
//! started on loopback as child processes (`serve public`, `serve
//! private`), every hand-over over HTTPS with client certificates.

use std::{
    path::{Path, PathBuf},
    process::{Child, Command, Stdio},
    time::Duration,
};

use anyhow::{Context, Result, bail};
use crypt3d_format::Layout;
use crypt3d_protocol::{Kma, UserDir, fsio::write_atomic, os_rng, outsourcer};
use crypt3d_render::messages::ColourPredecryption;
use crypt3d_services::{
    Error as NetError,
    client::{self, UserClient, block_on, wait_ready},
    pki::Role,
};
use serde_json::json;

use crate::{
    args::DemoArgs,
    demo::{Rendered, Steps, print_report, references_and_views, size_of},
    progress::Progress,
};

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
    eprintln!("warning: the {name} cloud did not stop on SIGTERM; killing it");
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
        let mut s = Self {
            child,
            url: String::new(),
            name,
            _on_signal: crypt3d_protocol::fsio::OnSignal::new(move || stop(pid, name)),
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
        stop(self.child.id(), self.name);
    }
}

/// Runs the demo through the servers.
pub fn demo_services<const H: usize, const L: usize, const W: usize>(
    a: &DemoArgs,
    progress: &Progress,
) -> Result<()> {
    let d = &a.out;
    let (kma_dir, public_dir, private_dir) = (d.join("kma"), d.join("public"), d.join("private"));
    let (alice_dir, bob_dir) = (
        UserDir::new(&d.join("users/alice")),
        UserDir::new(&d.join("users/bob")),
    );
    if alice_dir.has_keys() || kma_dir.join("master.3dk").exists() {
        bail!(
            "{} holds an earlier demo; remove it or choose another --out",
            d.display()
        );
    }
    let layout: Layout = a.layout.into();
    // The page is looked for before any work.
    let assets = match (&a.viewer, &a.viewer_assets) {
        (false, _) => None,
        (true, Some(p)) => Some(p.clone()),
        (true, None) => Some(match crate::net::viewer_assets() {
            Ok(a) => a,
            // In a source tree, the demo builds the page's WebAssembly
            // itself (a minute or two the first time) rather than stop.
            Err(e) if Path::new("scripts/build-viewer.sh").is_file() => {
                eprintln!("{e}\nbuilding it now: bash scripts/build-viewer.sh");
                let ok = Command::new("bash")
                    .arg("scripts/build-viewer.sh")
                    .stdout(Stdio::null())
                    .status()
                    .context("running scripts/build-viewer.sh")?
                    .success();
                if !ok {
                    bail!("scripts/build-viewer.sh failed (see above)");
                }
                crate::net::viewer_assets()?
            }
            Err(e) => return Err(e),
        }),
    };
    let mut rng = os_rng()?;
    let mut steps = Steps { rows: Vec::new() };
    let kma = steps.time("kma init", || {
        Ok(Kma::init::<H, L>(
            &kma_dir,
            crypt3d_core::PrimeKind::Safe,
            a.profile.into(),
            &mut rng,
        )?)
    })?;
    steps.time("kma server identities", || {
        let hosts = ["127.0.0.1".to_string(), "localhost".to_string()];
        client::issue_server(&kma_dir, Role::PublicCloud, &public_dir, &hosts, false)?;
        client::issue_server(&kma_dir, Role::PrivateCloud, &private_dir, &hosts, false)?;
        Ok(())
    })?;
    let db_args: Vec<&str> = a.db.as_deref().map(|u| vec!["--db", u]).unwrap_or_default();
    let public = steps.time("start public cloud", || {
        Server::start("public", &public_dir, &db_args, &d.join("public.log"))
    })?;
    let viewer_ready = d.join("viewer.url");
    let private = steps.time("start private cloud", || {
        let mut extra = vec!["--public".to_string(), public.url.clone()];
        if let Some(assets) = &assets {
            extra.extend([
                "--viewer-listen".into(),
                "127.0.0.1:0".into(),
                "--viewer-ready-file".into(),
                viewer_ready.display().to_string(),
                "--viewer-assets".into(),
                assets.display().to_string(),
            ]);
        }
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        Server::start("private", &private_dir, &extra, &d.join("private.log"))
    })?;
    steps.time("kma add users (https)", || {
        for (name, dir) in [("alice", &alice_dir), ("bob", &bob_dir)] {
            block_on(client::add_user::<H, L, W>(
                &kma,
                name,
                dir,
                &public.url,
                Some(&private.url),
                &mut rng,
            ))??;
        }
        Ok(())
    })?;
    let input = a.input_args();
    let (v, meta) = steps.time("read + classify", || {
        crate::verbs::load_classified(&input, progress)
    })?;
    let raw = d.join("classified.raw");
    write_atomic(&raw, &v.to_raw())?;
    steps.bytes(size_of(&raw));
    if layout == Layout::SharedE1 {
        eprintln!(
            "warning: the shared-e1 layout lets anyone holding the file learn every plaintext \
             difference; use --layout per-voxel for confidential data"
        );
    }
    let packed = alice_dir.dir().join("volume.3dcv");
    steps.time("pack (alice)", || {
        let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
        outsourcer::pack::<H, L, W>(
            &v,
            &alice_dir,
            ("alice", outsourcer::Ingest::TwoStage),
            layout,
            &meta,
            &packed,
            &mut rng,
            |d, _| bar.set_position(d),
        )?;
        bar.finish_and_clear();
        Ok(())
    })?;
    steps.bytes(size_of(&packed));
    let alice = UserClient::new(alice_dir.dir(), &public.url, None)?;
    let bob = UserClient::new(bob_dir.dir(), &public.url, Some(&private.url))?;
    steps.time("upload + store (https)", || {
        let sp = progress.spinner("uploading; the public cloud re-encrypts");
        block_on(alice.upload("demo", &packed, &["bob".to_string()], false))??;
        sp.finish_and_clear();
        Ok(())
    })?;
    let stored = stored_file(&public_dir.join("volumes"))?;
    steps.bytes(size_of(&stored));
    let extent = v.extent();
    if a.viewer {
        let viewer_url = wait_ready(&viewer_ready, Duration::from_secs(30))?;
        let spec = crypt3d_render::ViewSpec {
            named: a.camera.named.into(),
            azimuth: a.camera.azimuth,
            elevation: a.camera.elevation,
            width: a.image,
            height: a.image,
            ..crypt3d_render::ViewSpec::default()
        };
        let deployment = ViewerDeployment {
            url: viewer_url,
            spec,
            kma: &kma_dir,
            public: &public.url,
            private: &private.url,
            bob: &bob_dir,
        };
        return serve_viewer(
            a,
            &deployment,
            &bob,
            layout,
            extent,
            &v.orientation,
            progress,
        );
    }
    let view = a.camera.view(extent, &v.orientation, a.image, a.image);
    let dims = v.dims.map(|d| u32::try_from(d).unwrap_or(u32::MAX));
    let (line, samples) = crate::cost::remote_render(&view, dims, v.spacing, v.orientation)?;
    eprintln!("{line}");
    if samples > a.max_samples {
        anyhow::bail!(
            "render refused: {samples} samples exceed --max-samples {} (use a smaller image or a \
             larger step, or raise --max-samples)",
            a.max_samples
        );
    }
    let mode = match layout {
        Layout::SharedE1 => ColourPredecryption::PerSample,
        Layout::PerVoxelE1 => ColourPredecryption::PerPixel,
    };
    let bar = progress.bar(0, "rendering");
    let r = steps.time("render, finish, decrypt (https, bob)", || {
        Ok(block_on(bob.render_detailed(
            "demo",
            view,
            mode,
            a.background.colour(),
            |_, done, total| {
                bar.set_length(total);
                bar.set_position(done);
            },
        ))??)
    })?;
    bar.finish_and_clear();
    steps.bytes(r.encrypted.len() as u64);
    let rendered = Rendered {
        view,
        mode,
        image: r.encrypted,
        pending: r.pending,
        decrypted: r.image,
        samples: r.samples,
    };
    let (exact, psnr_db, files) = references_and_views(a, &mut steps, &v, &rendered, &stored)?;
    steps.time("revoke (bob, https)", || {
        block_on(client::revoke(
            &kma_dir,
            "bob",
            &public.url,
            Some(&private.url),
        ))??;
        Ok(())
    })?;
    let refusal = block_on(bob.render("demo", view, mode, [0; 3], |_, _, _| {}))?;
    let refused = matches!(&refusal, Err(NetError::Refused { status: 403, .. }));
    let revocation_message = refusal.err().map(|e| e.to_string());
    let (public_url, private_url) = (public.url.clone(), private.url.clone());
    drop(private);
    drop(public);

    let rel = |p: &Path| p.display().to_string();
    let rows = &steps.rows;
    let timings: serde_json::Map<String, serde_json::Value> = rows
        .iter()
        .map(|(n, t, _)| ((*n).to_string(), json!(t)))
        .collect();
    let bytes: serde_json::Map<String, serde_json::Value> = rows
        .iter()
        .filter_map(|(n, _, b)| b.map(|b| ((*n).to_string(), json!(b))))
        .collect();
    let summary = json!({
        "exact": exact,
        "psnr_db": if psnr_db.is_finite() { json!(psnr_db) } else { json!("inf") },
        "revoked_user_refused": refused,
        "revocation_message": revocation_message,
        "layout": layout.name(),
        "modulus_bits": crypt3d_core::Params::<H, L>::MODULUS_BITS,
        "volume_dims": v.dims,
        "image": [a.image, a.image],
        "samples": rendered.samples,
        "timings_s": timings,
        "bytes": bytes,
        "transport": "https",
        "urls": { "public": public_url, "private": private_url },
        "files": {
            "user": rel(&files.user),
            "public_view": rel(&files.public_view),
            "private_view": rel(&files.private_view),
            "private_view_unpermuted": rel(&files.private_unpermuted),
            "reference": rel(&files.reference),
            "difference": rel(&files.difference),
            "stored_volume": rel(&stored),
            "classified_raw": rel(&raw),
            "public_dir": rel(&public_dir),
            "private_dir": rel(&private_dir),
            "kma_dir": rel(&kma_dir),
            "public_log": rel(&d.join("public.log")),
            "private_log": rel(&d.join("private.log")),
        },
    });
    let summary_path = d.join("summary.json");
    write_atomic(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    print_report(rows, exact, psnr_db, refused, &summary_path);
    if !exact || !refused {
        bail!("the demo's checks failed (see {})", summary_path.display());
    }
    Ok(())
}

/// The one volume file in the public cloud's store.
fn stored_file(dir: &Path) -> Result<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "3dcv"))
        .collect();
    match (files.pop(), files.is_empty()) {
        (Some(f), true) => Ok(f),
        _ => bail!("{} does not hold exactly one stored volume", dir.display()),
    }
}

/// What `demo --services --viewer` hands on.
struct ViewerDeployment<'a> {
    url: String,
    spec: crypt3d_render::ViewSpec,
    kma: &'a Path,
    public: &'a str,
    private: &'a str,
    bob: &'a UserDir,
}

/// The viewer's part of the demo: bob's CLI decryption of the page's
/// default view as the expected image, `viewer.json`, then the deployment
/// kept up until SIGTERM (or Ctrl-C).
fn serve_viewer(
    a: &DemoArgs,
    dep: &ViewerDeployment<'_>,
    bob: &UserClient,
    layout: Layout,
    extent: [f64; 3],
    orientation: &crypt3d_render::Orientation,
    progress: &Progress,
) -> Result<()> {
    let d = &a.out;
    let view = dep.spec.view(extent, orientation);
    let mode = match layout {
        Layout::SharedE1 => ColourPredecryption::PerSample,
        Layout::PerVoxelE1 => ColourPredecryption::PerPixel,
    };
    let bar = progress.bar(0, "rendering the page's default view (bob, CLI)");
    let img = block_on(bob.render("demo", view, mode, [0, 0, 0], |_, done, total| {
        bar.set_length(total);
        bar.set_position(done);
    }))??;
    bar.finish_and_clear();
    let expected = d.join("expected.png");
    crate::image_io::write_png(&expected, &img, crate::args::Background::Opaque([0, 0, 0]))?;
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let exe = std::env::current_exe().context("cannot find this program")?;
    let revoke = format!(
        "{} kma revoke --dir {} --user bob --public {} --private {}",
        shell_word(&abs(&exe).display().to_string()),
        shell_word(&abs(dep.kma).display().to_string()),
        dep.public,
        dep.private
    );
    let s = &dep.spec;
    let url = format!(
        "{}/?size={}&view={}&azimuth={}&elevation={}",
        dep.url,
        s.width,
        s.named.name(),
        s.azimuth,
        s.elevation
    );
    let info = json!({
        "url": url,
        "key_file": abs(&dep.bob.viewer_key_path()).display().to_string(),
        "expected": abs(&expected).display().to_string(),
        "revoke": revoke,
        "user": "bob",
        "volume": "demo",
        "image": [s.width, s.height],
    });
    write_atomic(
        &d.join("viewer.json"),
        serde_json::to_string_pretty(&info)?.as_bytes(),
    )?;
    println!("viewer: {url}");
    println!(
        "  load {} (bob's key file) into the page, choose \"demo\", press Render",
        dep.bob.viewer_key_path().display()
    );
    println!(
        "  the CLI's decryption of that view: {}",
        expected.display()
    );
    println!("  revoke bob: {revoke}");
    println!(
        "  (the page's certificate is the deployment's own CA's: the browser warns until that CA is trusted)"
    );
    println!(
        "running until SIGTERM or Ctrl-C; {} describes it",
        d.join("viewer.json").display()
    );
    // Until a signal: its handler stops both servers (the hooks each
    // server registered) and exits with 128 + the signal.
    let _notice = crypt3d_protocol::fsio::OnSignal::new(|| eprintln!("stopping the servers"));
    loop {
        std::thread::park();
    }
}

/// A word for a POSIX shell (quoted when it needs to be).
fn shell_word(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+:=,@".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}
