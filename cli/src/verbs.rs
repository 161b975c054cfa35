//! Runs each subcommand: calls the libraries, prints the outcome. One
//! function per verb; `run` dispatches.

use std::{path::Path, process::ExitCode};

use anyhow::{Context, Result, bail};
use crypt3d_core::PrimeKind;
use crypt3d_format::Layout;
use crypt3d_protocol::{
    Kma, Mapped, PendingFile, PrivateCloudDir, PublicCloudDir, UserDir, fsio, key_size, os_rng,
    outsourcer, user::MAX_MESSAGE, users::Enrol,
};

use crate::{
    args::{Background, Cli, Cmd, KmaCmd, PackArgs, RequestArgs},
    image_io,
    input::load_classified,
    inspect,
    progress::Progress,
};

fn read(path: &Path, what: &'static str, limit: u64) -> Result<Vec<u8>> {
    Ok(fsio::read_limited(path, what, limit)?)
}

/// `preview`: the float reference of the classified input, framed on it.
fn preview(a: &crate::args::PreviewArgs, force: bool, progress: &Progress) -> Result<()> {
    output(&a.out, force, &[])?;
    let (v, _) = load_classified(&a.input, progress)?;
    let extent = v.extent();
    let view = a.view.view_framing(extent, &v.orientation)?;
    view.validate()?;
    let t = std::time::Instant::now();
    let sp = progress.spinner("rendering (float reference)");
    let img = crypt3d_render::render_float(&v, &view, &crypt3d_render::RenderOptions::default())?;
    sp.finish_and_clear();
    image_io::write_png(&a.out, &img, a.background)?;
    println!(
        "{}x{} preview of a {}x{}x{} volume written to {} in {:.2} s",
        view.width,
        view.height,
        v.dims[0],
        v.dims[1],
        v.dims[2],
        a.out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The checks on a user-named output, before any work.
fn output(path: &Path, force: bool, inputs: &[(&Path, &'static str)]) -> Result<()> {
    Ok(fsio::check_output(path, force, inputs)?)
}

fn pack_checked(a: &PackArgs, progress: &Progress) -> Result<()> {
    let user = UserDir::new(&a.keys);
    let ingest = if a.direct {
        outsourcer::Ingest::Direct
    } else {
        outsourcer::Ingest::TwoStage
    };
    // The keys are checked (and belong to --user) before the volume is read.
    let bits = user.check_keys(&a.user, a.direct)?;
    let (v, meta) = load_classified(&a.input, progress)?;
    let layout: Layout = a.layout.into();
    crate::input::warn_if_shared(layout);
    eprintln!(
        "{}",
        crate::cost::pack(
            &v,
            layout,
            outsourcer::packed_bytes(&v, layout, bits, &a.user, &meta)?
        )
    );
    let mut rng = os_rng()?;
    let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
    let mut pace = crate::cost::Pace::new("pack", "voxels", Some(&bar));
    outsourcer::pack(
        &v,
        &user,
        (&a.user, ingest),
        layout,
        &meta,
        &a.out,
        &mut rng,
        |d, t| {
            bar.set_position(d);
            pace.update(d, t);
        },
    )?;
    bar.finish_and_clear();
    Ok(())
}

/// The request's view, framed from `--volume`'s header or `--extent`.
fn request_view(a: &RequestArgs) -> Result<crypt3d_render::View> {
    if let Some(path) = &a.volume {
        let (extent, orientation) = crypt3d_protocol::user::framing_of(path)?;
        return a.view.view_framing(extent, &orientation);
    }
    if a.view.extent.is_empty() {
        bail!(
            "give --volume FILE (a copy of the volume file: only its header is read) or \
             --extent X,Y,Z to frame the view"
        );
    }
    a.view
        .view_framing([0.0; 3], &crypt3d_render::Orientation::IDENTITY)
}

fn policy_line(p: &crypt3d_render::parties::AccessPolicy) -> String {
    let users: Vec<&str> = p.users().collect();
    if users.is_empty() {
        "nobody".into()
    } else {
        users.join(", ")
    }
}

/// `kma …`. Long by design: one arm per subcommand, each a call into the
/// libraries and its printed outcome.
fn kma(cmd: KmaCmd, force: bool, progress: &Progress) -> Result<()> {
    match cmd {
        KmaCmd::Init {
            dir,
            modulus_bits,
            plain_primes,
            profile,
        } => {
            let sp = progress.spinner("generating primes");
            let kind = if plain_primes {
                PrimeKind::Plain
            } else {
                PrimeKind::Safe
            };
            Kma::init(
                &dir,
                key_size(modulus_bits)?,
                kind,
                profile.into(),
                &mut os_rng()?,
            )?;
            sp.finish_and_clear();
            println!(
                "KMA initialised in {} ({modulus_bits}-bit n)",
                dir.display()
            );
        }
        KmaCmd::AddUser {
            dir,
            user,
            user_dir,
            public,
            private,
            reenrol,
        } => {
            let kma = Kma::open(&dir)?;
            let how = if reenrol { Enrol::Again } else { Enrol::New };
            if crate::net::is_url(&public) {
                crate::net::add_user(&kma, &user, how, &user_dir, &public, private.as_deref())?;
            } else {
                kma.add_user(
                    &user,
                    how,
                    &UserDir::new(&user_dir),
                    &PublicCloudDir::new(&public),
                    private.as_deref().map(PrivateCloudDir::new).as_ref(),
                    &mut os_rng()?,
                )?;
            }
            if reenrol {
                println!(
                    "user {user:?} enrolled again (new keys, no grants: the old holder's \
                     requests are refused): keys in {}",
                    user_dir.display()
                );
            } else {
                println!("user {user:?} added: keys in {}", user_dir.display());
            }
            if private.is_none() {
                eprintln!(
                    "note: no --private: {user:?} can outsource volumes but cannot render (the \
                     private cloud does not serve them)"
                );
            }
        }
        KmaCmd::Revoke {
            dir,
            user,
            public,
            private,
            public_only,
        } => {
            if private.is_none() && !public_only {
                return Err(crypt3d_protocol::Error::RevokeNeedsPrivate.into());
            }
            let kma = Kma::open(&dir)?;
            if crate::net::is_url(&public) {
                crate::net::revoke(&kma, &user, &public, private.as_deref())?;
            } else {
                kma.revoke(
                    &user,
                    &PublicCloudDir::new(&public),
                    private.as_deref().map(PrivateCloudDir::new).as_ref(),
                )?;
            }
            if public_only {
                eprintln!(
                    "warning: the private cloud still holds {user:?}'s opacity key; revoke \
                     there too with --private"
                );
            }
            println!("user {user:?} revoked");
        }
        KmaCmd::Server {
            role,
            dir,
            out,
            hosts,
        } => crate::net::kma_server(role, &dir, &out, &hosts, force)?,
        KmaCmd::AddWriter {
            dir,
            writer,
            writer_dir,
            public,
        } => {
            let kma = Kma::open(&dir)?;
            if crate::net::is_url(&public) {
                crate::net::add_writer(&kma, &writer, &writer_dir, &public)?;
            } else {
                kma.add_writer(
                    &writer,
                    &UserDir::new(&writer_dir),
                    &PublicCloudDir::new(&public),
                )?;
            }
            println!(
                "writer {writer:?} added: its keys are in {}; the public cloud stores its volumes \
                 (3dcrypt pack --direct) without re-encrypting them",
                writer_dir.display()
            );
            eprintln!(
                "note: the writer now holds the master public keys, a write capability: removing \
                 it from the list (kma revoke-writer) stops its own id, but only a new KMA takes \
                 the capability back"
            );
        }
        KmaCmd::RevokeWriter {
            dir,
            writer,
            public,
        } => {
            let kma = Kma::open(&dir)?;
            if crate::net::is_url(&public) {
                crate::net::revoke_writer(&kma, &writer, &public)?;
            } else {
                kma.revoke_writer(&writer, &PublicCloudDir::new(&public))?;
            }
            println!("writer {writer:?} removed from the public cloud's trusted writers");
        }
    }
    Ok(())
}

fn pack(a: &PackArgs, force: bool, progress: &Progress) -> Result<()> {
    let user = UserDir::new(&a.keys);
    let mut inputs = vec![
        (user.keys_path(), "user's key file"),
        (user.writer_path(), "writer's key file"),
        (user.params_path(), "params file"),
    ];
    if let Some(input) = &a.input.input {
        inputs.push((input.clone(), "input volume"));
    }
    let inputs: Vec<(&Path, &'static str)> =
        inputs.iter().map(|(p, w)| (p.as_path(), *w)).collect();
    output(&a.out, force, &inputs)?;
    pack_checked(a, progress)?;
    println!("packed {}", a.out.display());
    Ok(())
}

fn store(
    public: &Path,
    volume: &str,
    allow: &[String],
    replace: bool,
    file: &Path,
    progress: &Progress,
) -> Result<()> {
    let size = std::fs::metadata(file).map_or(0, |m| m.len());
    let bar = progress.bar(0, "re-encrypting");
    let mut pace = crate::cost::Pace::new("store", "voxels", Some(&bar));
    let mut announced = false;
    let stored = PublicCloudDir::new(public).store(volume, file, allow, replace, |d, t| {
        // Said once the checks have passed and the re-encryption begins.
        if !announced {
            announced = true;
            bar.suspend(|| {
                eprintln!(
                    "store: re-encrypting {} voxels of {} ({}) into the Volume Store; the \
                     stored copy is as large",
                    crate::cost::count(t),
                    file.display(),
                    crypt3d_protocol::human_bytes(size)
                );
            });
        }
        bar.set_length(t);
        bar.set_position(d);
        pace.update(d, t);
    })?;
    bar.finish_and_clear();
    println!(
        "{} {}; may be rendered by: {}",
        if stored.replaced {
            "replaced"
        } else {
            "stored"
        },
        stored.path.display(),
        policy_line(&stored.policy)
    );
    Ok(())
}

fn request(a: &RequestArgs, force: bool) -> Result<()> {
    a.view.check_pixels()?;
    let user = UserDir::new(&a.keys);
    let keys = [
        (user.keys_path(), "user's key file"),
        (user.params_path(), "params file"),
    ];
    let mut inputs: Vec<(&Path, &'static str)> =
        keys.iter().map(|(p, w)| (p.as_path(), *w)).collect();
    if let Some(v) = &a.volume {
        inputs.push((v, "volume file"));
    }
    output(&a.out, force, &inputs)?;
    inputs.push((&a.out, "request output"));
    output(&a.pending, force, &inputs)?;
    if fsio::same_path(&a.out, &a.pending) {
        bail!("--out and --pending name the same file; give two paths");
    }
    request_view(a)?.validate()?;
    let (req, pending) = user.request(
        &a.user,
        request_view(a)?,
        a.colour_predecryption.into(),
        &mut os_rng()?,
    )?;
    fsio::write_atomic(&a.out, &req)?;
    pending.save(&a.pending, user.bits()?)?;
    println!("request written to {}", a.out.display());
    Ok(())
}

fn render(
    (public, volume, request, out): (&Path, &str, &Path, &Path),
    max_samples: u64,
    force: bool,
    progress: &Progress,
) -> Result<()> {
    let cloud = PublicCloudDir::new(public);
    let stored = cloud.volume_path(volume)?;
    output(
        out,
        force,
        &[(request, "request"), (&stored, "stored volume")],
    )?;
    let request = read(
        request,
        "request",
        crypt3d_render::messages::MAX_REQUEST_BYTES as u64,
    )?;
    let bar = progress.bar(0, "rendering rays");
    let limits = crypt3d_render::RenderLimits {
        max_samples,
        ..crypt3d_render::RenderLimits::DEFAULT
    };
    cloud
        .render_planned(
            volume,
            &request,
            out,
            limits,
            |e| {
                eprintln!("{}", crate::cost::render(e));
                Ok(())
            },
            |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            },
        )
        .map_err(|e| crate::cost::raise_hint(e.into(), "--max-samples"))?;
    bar.finish_and_clear();
    println!("partial render written to {}", out.display());
    Ok(())
}

fn finish(
    private: &Path,
    input: &Path,
    out: &Path,
    pixels_out: Option<&Path>,
    force: bool,
    progress: &Progress,
) -> Result<()> {
    output(out, force, &[(input, "partial render")])?;
    if let Some(p) = pixels_out {
        output(
            p,
            force,
            &[(input, "partial render"), (out, "image output")],
        )?;
        if fsio::same_path(p, out) {
            bail!("--out and --pixels-out name the same file; give two paths");
        }
    }
    let bar = progress.bar(0, "compositing rays");
    let done = PrivateCloudDir::new(private).finish(
        input,
        pixels_out.is_some(),
        &mut os_rng()?,
        |d, t| {
            bar.set_length(t);
            bar.set_position(d);
        },
    )?;
    bar.finish_and_clear();
    fsio::write_atomic(out, &done.image)?;
    println!("encrypted image written to {}", out.display());
    match (done.pixels, pixels_out) {
        (Some(p), Some(path)) => {
            fsio::write_atomic(path, &p)?;
            println!(
                "pixels for the public cloud's pre-decryption written to {}",
                path.display()
            );
        }
        (None, Some(_)) => {
            println!("(the colour was pre-decrypted per sample: no pixels to write)")
        }
        _ => {}
    }
    Ok(())
}

fn predecrypt(
    public: &Path,
    input: &Path,
    out: &Path,
    force: bool,
    progress: &Progress,
) -> Result<()> {
    output(out, force, &[(input, "pixels")])?;
    let pixels = read(input, "pixels", MAX_MESSAGE)?;
    let sp = progress.spinner("pre-decrypting pixels");
    PublicCloudDir::new(public).predecrypt(&pixels, out)?;
    sp.finish_and_clear();
    println!("pre-decrypted pixels written to {}", out.display());
    Ok(())
}

fn decrypt(
    keys: &Path,
    pending: &Path,
    input: &Path,
    pixels: Option<&Path>,
    (out, background): (&Path, Background),
    force: bool,
) -> Result<()> {
    let user = UserDir::new(keys);
    let key_files = [user.keys_path(), user.params_path()];
    let mut inputs: Vec<(&Path, &'static str)> = vec![
        (pending, "pending request"),
        (input, "encrypted image"),
        (&key_files[0], "user's key file"),
        (&key_files[1], "params file"),
    ];
    if let Some(p) = pixels {
        inputs.push((p, "pre-decrypted pixels"));
    }
    output(out, force, &inputs)?;
    let pending = PendingFile::load(pending, user.bits()?)?;
    let pixels = pixels
        .map(|p| read(p, "pre-decrypted pixels", MAX_MESSAGE))
        .transpose()?;
    let img = user.decrypt(
        &pending,
        &read(input, "encrypted image", MAX_MESSAGE)?,
        pixels.as_deref(),
        background.colour(),
    )?;
    image_io::write_png(out, &img, background)?;
    println!("image written to {}", out.display());
    Ok(())
}

fn attack(
    file: &Path,
    out: &Path,
    known_voxel: Vec<u64>,
    known_rgba: Vec<u8>,
    force: bool,
    progress: &Progress,
) -> Result<()> {
    let (Ok(kv), Ok(rgba)) = (
        <[u64; 3]>::try_from(known_voxel),
        <[u8; 4]>::try_from(known_rgba),
    ) else {
        bail!(
            "--known-voxel needs three values (X Y Z or X,Y,Z) and --known-rgba four (R G B A or R,G,B,A)"
        );
    };
    output(out, force, &[(file, "volume file")])?;
    let m = Mapped::open(file)?;
    let view = crypt3d_format::VolumeView::parse(m.bytes(), &crypt3d_format::Limits::DEFAULT)
        .with_context(|| format!("reading {}", file.display()))?;
    let idx = view.geometry().index(kv[0], kv[1], kv[2])?;
    let sp = progress.spinner("recovering V' from ciphertext quotients");
    let raw = match view.header().modulus_bits {
        1024 => crypt3d_render::attack::recover_shared::<16, 32>(&view, idx, rgba),
        2048 => crypt3d_render::attack::recover_shared::<32, 64>(&view, idx, rgba),
        3072 => crypt3d_render::attack::recover_shared::<48, 96>(&view, idx, rgba),
        bits => return Err(crypt3d_protocol::Error::UnsupportedModulus { bits }.into()),
    }
    .map_err(|e| anyhow::anyhow!("attack failed on {}: {e}", file.display()))?;
    sp.finish_and_clear();
    fsio::write_atomic(out, &raw)?;
    println!(
        "recovered {} voxels of V' into {}",
        raw.len() / 4,
        out.display()
    );
    Ok(())
}

/// Runs a parsed command line. Long by design: the dispatch, one arm per
/// command.
pub fn run(cli: Cli) -> Result<ExitCode> {
    let progress = Progress::new(cli.quiet);
    let force = cli.force;
    match cli.cmd {
        Cmd::Kma { cmd } => kma(cmd, force, &progress)?,
        Cmd::Pack(a) => pack(&a, force, &progress)?,
        Cmd::Store {
            public,
            volume,
            allow,
            replace,
            file,
        } => store(&public, &volume, &allow, replace, &file, &progress)?,
        Cmd::Policy {
            public,
            keys,
            volume,
            allow,
            deny,
        } => {
            if crate::net::is_url(&public) {
                let Some(keys) = keys else {
                    bail!("--public is a URL: --keys names the owner's key directory");
                };
                let url = public.to_str().unwrap_or_default();
                crate::net::policy(&keys, url, &volume, &allow, &deny)?;
            } else {
                let p = PublicCloudDir::new(&public).set_policy(&volume, &allow, &deny)?;
                println!("volume {volume:?} may be rendered by: {}", policy_line(&p));
            }
        }
        Cmd::Serve { cmd } => crate::net::serve(cmd)?,
        Cmd::Worker { cmd } => crate::net::worker(cmd)?,
        Cmd::Upload {
            keys,
            public,
            name,
            allow,
            replace,
            file,
        } => crate::net::upload(&keys, &public, &name, &allow, replace, &file, &progress)?,
        Cmd::Volumes { keys, public, json } => crate::net::volumes(&keys, &public, json)?,
        Cmd::View(a) => crate::net::view(&a, force, &progress)?,
        Cmd::Load(a) => crate::load::run(&a, &progress)?,
        Cmd::Request(a) => request(&a, force)?,
        Cmd::Render {
            public,
            volume,
            request,
            out,
            max_samples,
        } => render(
            (&public, &volume, &request, &out),
            max_samples,
            force,
            &progress,
        )?,
        Cmd::Finish {
            private,
            input,
            out,
            pixels_out,
        } => finish(
            &private,
            &input,
            &out,
            pixels_out.as_deref(),
            force,
            &progress,
        )?,
        Cmd::Predecrypt { public, input, out } => {
            predecrypt(&public, &input, &out, force, &progress)?
        }
        Cmd::Decrypt {
            keys,
            pending,
            input,
            pixels,
            out,
            background,
        } => decrypt(
            &keys,
            &pending,
            &input,
            pixels.as_deref(),
            (&out, background),
            force,
        )?,
        Cmd::Verify { file } => {
            inspect::verify(&file, &progress)?;
            println!("{}: valid", file.display());
        }
        Cmd::Inspect { file } => print!("{}", inspect::inspect(&file)?),
        Cmd::Demo(a) => crate::demo::run(&a, &progress)?,
        Cmd::Preview(a) => preview(&a, force, &progress)?,
        Cmd::Bench(a) => crate::bench::run(&a, &progress)?,
        Cmd::Attack {
            file,
            out,
            known_voxel,
            known_rgba,
        } => attack(&file, &out, known_voxel, known_rgba, force, &progress)?,
    }
    Ok(ExitCode::SUCCESS)
}
