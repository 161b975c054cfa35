//! `3dcrypt demo`: the whole multi-party flow in one directory.

use std::{
    path::{Path, PathBuf},
    time::Instant,
};

use anyhow::{Context, Result, bail};
use clap::Args;
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Projection, RenderOptions, View, difference,
    messages::{ColourPredecryption, EncryptedImage, Message},
    psnr, render_float, render_integer,
    views::{private_view, private_view_unpermuted, public_view},
};
use serde_json::json;

use crypt3d_protocol::{
    Kma, Mapped, PrivateCloudDir, PublicCloudDir, UserDir, fsio::write_atomic, os_rng, outsourcer,
    private::partial_render_samples, user::MAX_MESSAGE, with_size,
};

use crate::{
    image_io,
    progress::Progress,
    verbs::{InputArgs, LayoutArg, parse_bits},
};

/// `demo` arguments (this interface is fixed: scripts depend on it).
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Working directory for every party's files.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A real volume instead of the phantom (.nii, .nii.gz, .nrrd, .nhdr, raw + .json sidecar).
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Phantom size (voxels per side).
    #[arg(long, default_value_t = 32)]
    pub size: usize,
    /// Image size (pixels per side).
    #[arg(long, default_value_t = 32)]
    pub image: u32,
    /// Randomness layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Shared)]
    pub layout: LayoutArg,
    /// Bits of n.
    #[arg(long, default_value_t = 1024, value_parser = parse_bits)]
    pub modulus_bits: u32,
}

struct Steps {
    rows: Vec<(&'static str, f64, Option<u64>)>,
}

impl Steps {
    fn time<T>(&mut self, name: &'static str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let t = Instant::now();
        let out = f().with_context(|| format!("demo step {name:?} failed"))?;
        self.rows.push((name, t.elapsed().as_secs_f64(), None));
        Ok(out)
    }

    fn bytes(&mut self, n: u64) {
        if let Some(last) = self.rows.last_mut() {
            last.2 = Some(n);
        }
    }
}

fn size_of(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

fn demo_sized<const H: usize, const L: usize, const W: usize>(
    a: &DemoArgs,
    progress: &Progress,
) -> Result<()> {
    let d = &a.out;
    let kma_dir = d.join("kma");
    let public = PublicCloudDir::new(&d.join("public"));
    let private = PrivateCloudDir::new(&d.join("private"));
    let (alice, bob) = (
        UserDir::new(&d.join("users/alice")),
        UserDir::new(&d.join("users/bob")),
    );
    if alice.has_keys() || kma_dir.join("master.3dk").exists() {
        bail!(
            "{} holds an earlier demo; remove it or choose another --out",
            d.display()
        );
    }
    let mut rng = os_rng()?;
    let mut s = Steps { rows: Vec::new() };
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let layout: Layout = a.layout.into();

    let kma = s.time("kma init", || {
        Ok(Kma::init::<H, L>(
            &kma_dir,
            crypt3d_core::PrimeKind::Safe,
            &mut rng,
        )?)
    })?;
    s.bytes(size_of(&kma_dir.join("params.3dk")));
    s.time("kma add users", || {
        kma.add_user::<H, L, W>("alice", &alice, &public, Some(&private), &mut rng)?;
        Ok(kma.add_user::<H, L, W>("bob", &bob, &public, Some(&private), &mut rng)?)
    })?;
    let input = InputArgs {
        input: a.input.clone(),
        phantom: a.input.is_none().then_some(a.size),
        tf: None,
        no_shading: false,
    };
    let (v, meta) = s.time("read + classify", || {
        crate::verbs::load_classified(&input, progress)
    })?;
    let raw = d.join("classified.raw");
    write_atomic(&raw, &v.to_raw())?;
    s.bytes(size_of(&raw));
    if layout == Layout::SharedE1 {
        eprintln!(
            "warning: the shared-e1 layout lets anyone holding the file learn every plaintext difference; \
             use --layout per-voxel for confidential data"
        );
    }
    let packed = alice.dir().join("volume.3dcv");
    s.time("pack (alice)", || {
        let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
        outsourcer::pack::<H, L, W>(
            &v,
            &alice,
            "alice",
            layout,
            &meta,
            &packed,
            &mut rng,
            |d, _| bar.set_position(d),
        )?;
        bar.finish_and_clear();
        Ok(())
    })?;
    s.bytes(size_of(&packed));
    let stored = s.time("store (public cloud)", || {
        let bar = progress.bar(0, "re-encrypting");
        let out =
            public.store::<H, L, W>("demo", &packed, &["bob".to_string()], false, |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            })?;
        bar.finish_and_clear();
        Ok(out.path)
    })?;
    s.bytes(size_of(&stored));

    let extent = [0, 1, 2].map(|i| (v.dims[i] as f64 - 1.0) * f64::from(v.spacing[i]));
    let view = View {
        camera: Camera::orbit(
            extent,
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: a.image,
        height: a.image,
        step: 1.0,
    };
    // The per-voxel layout pre-decrypts colour per pixel (one more hop, a
    // fraction of the public cloud's work); the shared one per sample.
    let mode = match Layout::from(a.layout) {
        Layout::SharedE1 => ColourPredecryption::PerSample,
        Layout::PerVoxelE1 => ColourPredecryption::PerPixel,
    };
    let (req, pending) = s.time("request (bob)", || {
        Ok(bob.request::<H, L, W>("bob", view, mode, &mut rng)?)
    })?;
    let req_path = bob.dir().join("request.bin");
    write_atomic(&req_path, &req)?;
    pending.save(&bob.dir().join("pending.3dk"), bits)?;
    s.bytes(req.len() as u64);
    let partial_path = private.dir().join("partial.bin");
    let bar = progress.bar(0, "public cloud: rays");
    let partial_bytes = s.time("render (public cloud)", || {
        Ok(
            public.render::<H, L, W>("demo", &req, &partial_path, |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            })?,
        )
    })?;
    bar.finish_and_clear();
    s.bytes(partial_bytes);
    let bar = progress.bar(0, "private cloud: rays");
    let done = s.time("finish (private cloud)", || {
        Ok(
            private.finish::<H, L, W>(&partial_path, true, &mut rng, |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            })?,
        )
    })?;
    bar.finish_and_clear();
    let image = done.image;
    let image_path = bob.dir().join("image.bin");
    write_atomic(&image_path, &image)?;
    s.bytes(image.len() as u64);
    let pixels = match done.pixels {
        Some(p) => {
            write_atomic(&public.dir().join("pixels.bin"), &p)?;
            let pre_path = bob.dir().join("pixels.bin");
            let n = s.time("predecrypt (public cloud)", || {
                Ok(public.predecrypt::<H, L, W>(&p, &pre_path)?)
            })?;
            s.bytes(n);
            Some(std::fs::read(&pre_path)?)
        }
        None => None,
    };
    let user_img = s.time("decrypt (bob)", || {
        Ok(bob.decrypt::<H, L, W>(&pending, &image, pixels.as_deref(), [0, 0, 0])?)
    })?;
    let user_png = d.join("user.png");
    image_io::write_png(&user_png, &user_img)?;
    s.bytes(size_of(&user_png));

    let opts = RenderOptions::default();
    let (int, fl) = s.time("plaintext references", || {
        Ok((
            render_integer(&v, &view, &opts)?,
            render_float(&v, &view, &opts)?,
        ))
    })?;
    let exact = int == user_img;
    let psnr_db = psnr(&int, &fl).unwrap_or(0.0);
    let reference = d.join("reference.png");
    image_io::write_png(&reference, &fl)?;
    let diff = d.join("difference.png");
    if let Some(di) = difference(&int, &fl, 16) {
        image_io::write_png(&diff, &di)?;
    }

    // What each party holds.
    let m = Mapped::open(&stored)?;
    let sv = VolumeView::parse(m.bytes(), &Limits::DEFAULT)?;
    let public_png = d.join("public_view.png");
    if let Some(pv) = public_view(&sv, sv.header().dims[2] / 2) {
        image_io::write_png(&public_png, &pv)?;
    }
    let ei = EncryptedImage::decode(&image, MAX_MESSAGE as usize)?;
    let private_png = d.join("private_view.png");
    image_io::write_png(&private_png, &private_view(&ei))?;
    let private_unperm = d.join("private_view_unpermuted.png");
    image_io::write_png(
        &private_unperm,
        &private_view_unpermuted(&ei, &pending.seed()),
    )?;

    // Revoke bob; his next request must be refused by the public cloud.
    s.time("revoke (bob)", || {
        Ok(kma.revoke::<W>("bob", &public, Some(&private))?)
    })?;
    let (req2, _) = bob.request::<H, L, W>("bob", view, mode, &mut rng)?;
    let refusal =
        public.render::<H, L, W>("demo", &req2, &private.dir().join("refused.bin"), |_, _| {});
    let revoked_user_refused = matches!(&refusal, Err(e) if e.is_revoked());

    let rel = |p: &Path| p.display().to_string();
    let timings: serde_json::Map<String, serde_json::Value> = s
        .rows
        .iter()
        .map(|(n, t, _)| ((*n).to_string(), json!(t)))
        .collect();
    let bytes: serde_json::Map<String, serde_json::Value> = s
        .rows
        .iter()
        .filter_map(|(n, _, b)| b.map(|b| ((*n).to_string(), json!(b))))
        .collect();
    let summary = json!({
        "exact": exact,
        "psnr_db": if psnr_db.is_finite() { json!(psnr_db) } else { json!("inf") },
        "revoked_user_refused": revoked_user_refused,
        "revocation_message": refusal.err().map(|e| format!("{e:#}")),
        "layout": layout.name(),
        "modulus_bits": bits,
        "volume_dims": v.dims,
        "image": [a.image, a.image],
        "samples": partial_render_samples(&partial_path)?,
        "timings_s": timings,
        "bytes": bytes,
        "files": {
            "user": rel(&user_png),
            "public_view": rel(&public_png),
            "private_view": rel(&private_png),
            "private_view_unpermuted": rel(&private_unperm),
            "reference": rel(&reference),
            "difference": rel(&diff),
            "stored_volume": rel(&stored),
            "classified_raw": rel(&raw),
        },
    });
    write_atomic(
        &d.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;

    println!("{:<24} {:>10} {:>14}", "step", "time (s)", "bytes");
    for (n, t, b) in &s.rows {
        println!(
            "{n:<24} {t:>10.3} {:>14}",
            b.map(|b| b.to_string()).unwrap_or_default()
        );
    }
    println!();
    println!("decrypted image equals the integer reference: {exact}");
    println!("PSNR integer vs float reference: {psnr_db:.2} dB");
    println!("revoked user refused: {revoked_user_refused}");
    println!("summary: {}", d.join("summary.json").display());
    if !exact || !revoked_user_refused {
        bail!(
            "the demo's checks failed (see {})",
            d.join("summary.json").display()
        );
    }
    Ok(())
}

/// Runs the demo.
pub fn run(a: &DemoArgs, progress: &Progress) -> Result<()> {
    if a.size < 2 || a.size > 512 {
        bail!("--size must be between 2 and 512");
    }
    if a.image == 0 || a.image > 4096 {
        bail!("--image must be between 1 and 4096");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    with_size!(a.modulus_bits, demo_sized, (a, progress))
}
