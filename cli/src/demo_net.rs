//! `3dcrypt demo --services`: the demo's flow through both servers,
//! started on loopback as child processes (`serve public`, `serve
//! private`), every hand-over over HTTPS with client certificates.

use std::{
    path::{Path, PathBuf},
    process::{Command, Stdio},
    time::Duration,
};

use anyhow::{Context, Result, bail};
use crypt3d_format::Layout;
use crypt3d_protocol::{UserDir, fsio::write_atomic, os_rng, outsourcer};
use crypt3d_render::messages::ColourPredecryption;
use crypt3d_services::{
    Error as NetError,
    client::{self, UserClient, block_on, wait_ready},
    deploy::Deployment,
};
use serde_json::json;

use crate::{
    args::DemoArgs,
    input::load_classified,
    progress::Progress,
    report::{Rendered, Steps, print_report, references_and_views, size_of},
    servers::Server,
};

/// Runs the demo through the servers: the deployment made, both clouds
/// started, alice's volume packed and uploaded, bob's view rendered,
/// checked and revoked, the summary written.
pub fn demo_services(
    a: &DemoArgs,
    size: crypt3d_protocol::KeySize,
    progress: &Progress,
) -> Result<()> {
    let d = &a.out;
    if UserDir::new(&d.join("users/alice")).has_keys() || d.join("kma/master.3dk").exists() {
        bail!(
            "{} holds an earlier demo; remove it or choose another --out",
            d.display()
        );
    }
    let layout: Layout = a.layout.into();
    // The page is looked for before any work.
    let assets = a.viewer.then(|| viewer_assets(a)).transpose()?;
    let mut rng = os_rng()?;
    let mut steps = Steps { rows: Vec::new() };
    let dep = steps.time("kma init, server identities", || {
        let hosts = ["127.0.0.1".to_string(), "localhost".to_string()];
        Ok(Deployment::create(
            d,
            size,
            (crypt3d_core::PrimeKind::Safe, a.profile.into()),
            &hosts,
            &mut rng,
        )?)
    })?;
    let mut scale = crate::demo_scale::prepare(a, d)?;
    let clouds = start_clouds(a, &dep, assets.as_deref(), scale.as_ref(), &mut steps)?;
    if let Some(s) = &mut scale {
        steps.time("start workers", || {
            s.start_workers(d, &dep.public_dir(), a.worker_threads)
        })?;
    }
    let (alice_dir, bob_dir) = steps.time("kma add users (https)", || {
        let (public, private) = (clouds.public.url.as_str(), clouds.private.url.as_str());
        Ok((
            block_on(dep.enrol("alice", (public, Some(private)), &mut rng))??,
            block_on(dep.enrol("bob", (public, Some(private)), &mut rng))??,
        ))
    })?;
    let (v, stored, raw) = outsource(a, &clouds, &alice_dir, &mut steps, &mut rng, progress)?;
    let bob = UserClient::new(bob_dir.dir(), &clouds.public.url, Some(&clouds.private.url))?;
    if let Some(viewer_ready) = &clouds.viewer_ready {
        let deployment = ViewerDeployment {
            url: wait_ready(viewer_ready, Duration::from_secs(30))?,
            spec: default_view_spec(a),
            kma: dep.kma().dir(),
            public: &clouds.public.url,
            private: &clouds.private.url,
            bob: &bob_dir,
        };
        return serve_viewer(
            a,
            &deployment,
            &bob,
            layout,
            v.extent(),
            &v.orientation,
            progress,
        );
    }
    let (rendered, clouds_s) = render(a, &v, layout, &bob, &mut steps, progress)?;
    let (exact, psnr_db, files) = references_and_views(a, &mut steps, &v, &rendered, &stored)?;
    let (refused, revocation_message) = revoke_bob(&dep, &clouds, &bob, &rendered, &mut steps)?;
    let urls = json!({ "public": clouds.public.url, "private": clouds.private.url });
    let workers = scale.as_ref().map_or(0, |s| s.n);
    // The servers first, while their queues still answer; the private
    // cloud before the public one, whose shutdown would otherwise wait
    // out the private cloud's long poll.
    let Clouds {
        public, private, ..
    } = clouds;
    drop(private);
    drop(public);
    drop(scale);

    let summary = json!({
        "exact": exact,
        "psnr_db": if psnr_db.is_finite() { json!(psnr_db) } else { json!("inf") },
        "revoked_user_refused": refused,
        "revocation_message": revocation_message,
        "layout": layout.name(),
        "modulus_bits": size.modulus_bits(),
        "volume_dims": v.dims,
        "image": [a.image, a.image],
        "samples": rendered.samples,
        "timings_s": steps.timings_json(),
        "bytes": steps.bytes_json(),
        "transport": "https",
        "workers": workers,
        "engine": if workers > 0 { "nats-jetstream" } else { "in-process" },
        "clouds_s": {
            "public_render": clouds_s.0,
            "private_finish": clouds_s.1,
        },
        "urls": urls,
        "files": files_json(d, &dep, &files, (&stored, &raw)),
    });
    let summary_path = d.join("summary.json");
    write_atomic(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    print_report(&steps.rows, exact, psnr_db, refused, &summary_path);
    if !exact || !refused {
        bail!("the demo's checks failed (see {})", summary_path.display());
    }
    Ok(())
}

/// Revokes bob at both clouds, then asks for his view again: whether he
/// was refused (403), and the refusal's message.
fn revoke_bob(
    dep: &Deployment,
    clouds: &Clouds,
    bob: &UserClient,
    rendered: &Rendered,
    steps: &mut Steps,
) -> Result<(bool, Option<String>)> {
    steps.time("revoke (bob, https)", || {
        block_on(client::revoke(
            dep.kma().dir(),
            "bob",
            &clouds.public.url,
            Some(&clouds.private.url),
        ))??;
        Ok(())
    })?;
    let refusal = block_on(bob.render("demo", rendered.view, rendered.mode, [0; 3], |_, _, _| {}))?;
    let refused = matches!(&refusal, Err(NetError::Refused { status: 403, .. }));
    let revocation_message = refusal.err().map(|e| e.to_string());
    Ok((refused, revocation_message))
}

/// The view the page opens on (the demo's camera and image size).
fn default_view_spec(a: &DemoArgs) -> crypt3d_render::ViewSpec {
    crypt3d_render::ViewSpec {
        named: a.camera.named.into(),
        azimuth: a.camera.azimuth,
        elevation: a.camera.elevation,
        width: a.image,
        height: a.image,
        ..crypt3d_render::ViewSpec::default()
    }
}

/// The summary's `files`: every file the demo wrote, and each party's
/// directory.
fn files_json(
    d: &Path,
    dep: &Deployment,
    files: &crate::report::Files,
    (stored, raw): (&Path, &Path),
) -> serde_json::Value {
    let rel = |p: &Path| serde_json::Value::from(p.display().to_string());
    let mut all = files.to_json(stored, raw);
    for (k, p) in [
        ("public_dir", dep.public_dir()),
        ("private_dir", dep.private_dir()),
        ("kma_dir", dep.kma().dir().to_path_buf()),
        ("public_log", d.join("public.log")),
        ("private_log", d.join("private.log")),
    ] {
        all.insert(k.into(), rel(&p));
    }
    all.into()
}

/// The browser viewer's page: `--viewer-assets`, the installed page, or
/// (in a source tree) the page built now.
fn viewer_assets(a: &DemoArgs) -> Result<PathBuf> {
    if let Some(p) = &a.viewer_assets {
        return Ok(p.clone());
    }
    match crate::net::viewer_assets() {
        Ok(a) => Ok(a),
        // In a source tree, the demo builds the page's WebAssembly itself
        // (a minute or two the first time) rather than stop.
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
            crate::net::viewer_assets()
        }
        Err(e) => Err(e),
    }
}

/// Both clouds, running as child processes (stopped when dropped).
struct Clouds {
    public: Server,
    private: Server,
    /// Where the private cloud's viewer listener writes its URL, if it
    /// serves the page.
    viewer_ready: Option<PathBuf>,
}

/// Starts the public cloud, then the private cloud pointed at it (with
/// the viewer listener over `assets` when given).
fn start_clouds(
    a: &DemoArgs,
    dep: &Deployment,
    assets: Option<&Path>,
    scale: Option<&crate::demo_scale::ScaleOut>,
    steps: &mut Steps,
) -> Result<Clouds> {
    let d = &a.out;
    let mut db_args: Vec<&str> = a.db.as_deref().map(|u| vec!["--db", u]).unwrap_or_default();
    if let Some(s) = scale {
        db_args.extend(s.public_args().iter().map(String::as_str));
    }
    let public = steps.time("start public cloud", || {
        Server::start("public", &dep.public_dir(), &db_args, &d.join("public.log"))
    })?;
    let viewer_ready = assets.map(|_| d.join("viewer.url"));
    let private = steps.time("start private cloud", || {
        let mut extra = vec!["--public".to_string(), public.url.clone()];
        if let Some(s) = scale {
            extra.extend(s.private_args().iter().cloned());
        }
        if let (Some(assets), Some(ready)) = (assets, &viewer_ready) {
            extra.extend([
                "--viewer-listen".into(),
                "127.0.0.1:0".into(),
                "--viewer-ready-file".into(),
                ready.display().to_string(),
                "--viewer-assets".into(),
                assets.display().to_string(),
            ]);
        }
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        Server::start(
            "private",
            &dep.private_dir(),
            &extra,
            &d.join("private.log"),
        )
    })?;
    Ok(Clouds {
        public,
        private,
        viewer_ready,
    })
}

/// alice's side: the input read and classified (kept as `classified.raw`),
/// packed, and uploaded for bob. Returns the volume, the stored file and
/// the raw file.
fn outsource(
    a: &DemoArgs,
    clouds: &Clouds,
    alice_dir: &UserDir,
    steps: &mut Steps,
    rng: &mut crypt3d_protocol::Rng,
    progress: &Progress,
) -> Result<(crypt3d_render::Classified, PathBuf, PathBuf)> {
    let layout: Layout = a.layout.into();
    let input = a.input_args();
    let (v, meta) = steps.time("read + classify", || load_classified(&input, progress))?;
    let raw = a.out.join("classified.raw");
    write_atomic(&raw, &v.to_raw())?;
    steps.bytes(size_of(&raw));
    crate::input::warn_if_shared(layout);
    let packed = alice_dir.dir().join("volume.3dcv");
    steps.time("pack (alice)", || {
        let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
        outsourcer::pack(
            &v,
            alice_dir,
            ("alice", outsourcer::Ingest::TwoStage),
            layout,
            &meta,
            &packed,
            rng,
            |d, _| bar.set_position(d),
        )?;
        bar.finish_and_clear();
        Ok(())
    })?;
    steps.bytes(size_of(&packed));
    let alice = UserClient::new(alice_dir.dir(), &clouds.public.url, None)?;
    steps.time("upload + store (https)", || {
        let sp = progress.spinner("uploading; the public cloud re-encrypts");
        block_on(alice.upload("demo", &packed, &["bob".to_string()], false))??;
        sp.finish_and_clear();
        Ok(())
    })?;
    let stored = stored_file(&a.out.join("public").join("volumes"))?;
    steps.bytes(size_of(&stored));
    Ok((v, stored, raw))
}

/// bob's view of the volume through both clouds, after the cost warning
/// (refused over `--max-samples` before any work), and the seconds of the
/// public cloud's render (from the request until its partial render is
/// complete) and of the private cloud's finish after it, as bob's client
/// saw the job's stages.
fn render(
    a: &DemoArgs,
    v: &crypt3d_render::Classified,
    layout: Layout,
    bob: &UserClient,
    steps: &mut Steps,
    progress: &Progress,
) -> Result<(Rendered, (f64, f64))> {
    let view = a.camera.view(v.extent(), &v.orientation, a.image, a.image);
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
    let mode = ColourPredecryption::default_for(layout);
    let bar = progress.bar(0, "rendering");
    let start = std::time::Instant::now();
    let (mut public_end, mut private_end) = (None, None);
    let r = steps.time("render, finish, decrypt (https, bob)", || {
        Ok(block_on(bob.render_detailed(
            "demo",
            view,
            mode,
            a.background.colour(),
            |stage, done, total| {
                use crypt3d_services::client::Stage;
                if matches!(stage, Stage::Finishing | Stage::Decrypting) {
                    public_end.get_or_insert_with(|| start.elapsed().as_secs_f64());
                }
                if stage == Stage::Decrypting {
                    private_end.get_or_insert_with(|| start.elapsed().as_secs_f64());
                }
                bar.set_length(total);
                bar.set_position(done);
            },
        ))??)
    })?;
    let public_s = public_end.unwrap_or_default();
    let clouds_s = (public_s, private_end.unwrap_or(public_s) - public_s);
    bar.finish_and_clear();
    steps.bytes(r.encrypted.len() as u64);
    Ok((
        Rendered {
            view,
            mode,
            image: r.encrypted,
            pending: r.pending,
            decrypted: r.image,
            samples: r.samples,
        },
        clouds_s,
    ))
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
    let mode = ColourPredecryption::default_for(layout);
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
