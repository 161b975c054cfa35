//! `3dcrypt demo`: the whole multi-party flow in one directory.

use std::{path::Path, time::Instant};

use anyhow::{Context, Result, bail};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    RenderOptions, View, difference,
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
    args::{Background, DemoArgs},
    image_io,
    progress::Progress,
};

pub(crate) struct Steps {
    pub(crate) rows: Vec<(&'static str, f64, Option<u64>)>,
}

impl Steps {
    pub(crate) fn time<T>(
        &mut self,
        name: &'static str,
        f: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        let t = Instant::now();
        let out = f().with_context(|| format!("demo step {name:?} failed"))?;
        self.rows.push((name, t.elapsed().as_secs_f64(), None));
        Ok(out)
    }

    pub(crate) fn bytes(&mut self, n: u64) {
        if let Some(last) = self.rows.last_mut() {
            last.2 = Some(n);
        }
    }
}

pub(crate) fn size_of(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

/// The demo deployment: every party's directory under `--out`, and the
/// timings of each step.
struct Demo<'a> {
    a: &'a DemoArgs,
    progress: &'a Progress,
    kma: Kma,
    public: PublicCloudDir,
    private: PrivateCloudDir,
    alice: UserDir,
    bob: UserDir,
    rng: crypt3d_protocol::Rng,
    steps: Steps,
}

/// What bob's render produced.
pub(crate) struct Rendered {
    pub(crate) view: View,
    pub(crate) mode: ColourPredecryption,
    pub(crate) image: Vec<u8>,
    pub(crate) pending: crypt3d_protocol::PendingFile,
    pub(crate) decrypted: crypt3d_render::Image,
    pub(crate) samples: u64,
}

/// The files of the party views and references, for the summary.
pub(crate) struct Files {
    pub(crate) user: std::path::PathBuf,
    pub(crate) public_view: std::path::PathBuf,
    pub(crate) private_view: std::path::PathBuf,
    pub(crate) private_unpermuted: std::path::PathBuf,
    pub(crate) reference: std::path::PathBuf,
    pub(crate) difference: std::path::PathBuf,
}

impl<'a> Demo<'a> {
    /// KMA init and the enrolment of alice (outsourcer) and bob (image user).
    fn enrol<const H: usize, const L: usize, const W: usize>(
        a: &'a DemoArgs,
        progress: &'a Progress,
    ) -> Result<Self> {
        let d = &a.out;
        let kma_dir = d.join("kma");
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
        let mut steps = Steps { rows: Vec::new() };
        let kma = steps.time("kma init", || {
            Ok(Kma::init::<H, L>(
                &kma_dir,
                crypt3d_core::PrimeKind::Safe,
                a.profile.into(),
                &mut rng,
            )?)
        })?;
        steps.bytes(size_of(&kma_dir.join("params.3dk")));
        let public = PublicCloudDir::new(&d.join("public"));
        let private = PrivateCloudDir::new(&d.join("private"));
        steps.time("kma add users", || {
            kma.add_user::<H, L, W>("alice", &alice, &public, Some(&private), &mut rng)?;
            Ok(kma.add_user::<H, L, W>("bob", &bob, &public, Some(&private), &mut rng)?)
        })?;
        Ok(Self {
            a,
            progress,
            kma,
            public,
            private,
            alice,
            bob,
            rng,
            steps,
        })
    }

    /// Alice reads, classifies and packs the volume; the public cloud
    /// stores it with bob allowed. Returns V′ and the stored file.
    fn outsource<const H: usize, const L: usize, const W: usize>(
        &mut self,
        layout: Layout,
    ) -> Result<(crypt3d_render::Classified, std::path::PathBuf)> {
        let input = self.a.input_args();
        let progress = self.progress;
        let (v, meta) = self.steps.time("read + classify", || {
            crate::verbs::load_classified(&input, progress)
        })?;
        let raw = self.a.out.join("classified.raw");
        write_atomic(&raw, &v.to_raw())?;
        self.steps.bytes(size_of(&raw));
        if layout == Layout::SharedE1 {
            eprintln!(
                "warning: the shared-e1 layout lets anyone holding the file learn every plaintext \
                 difference; use --layout per-voxel for confidential data"
            );
        }
        let packed = self.alice.dir().join("volume.3dcv");
        let bytes = outsourcer::packed_bytes(
            &v,
            layout,
            crypt3d_core::Params::<H, L>::MODULUS_BITS,
            "alice",
            &meta,
        )?;
        eprintln!("{}", crate::cost::pack(&v, layout, bytes));
        // The packed file and the stored copy.
        crypt3d_protocol::fsio::check_space(
            &self.a.out,
            "the packed and stored volumes",
            2 * bytes,
        )?;
        let (alice, rng) = (&self.alice, &mut self.rng);
        self.steps.time("pack (alice)", || {
            let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
            outsourcer::pack::<H, L, W>(
                &v,
                alice,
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
        self.steps.bytes(size_of(&packed));
        let public = &self.public;
        let stored = self.steps.time("store (public cloud)", || {
            let bar = progress.bar(0, "re-encrypting");
            let out =
                public.store::<H, L, W>("demo", &packed, &["bob".to_string()], false, |d, t| {
                    bar.set_length(t);
                    bar.set_position(d);
                })?;
            bar.finish_and_clear();
            Ok(out.path)
        })?;
        self.steps.bytes(size_of(&stored));
        Ok((v, stored))
    }

    /// Bob's request, the public cloud's render, the private cloud's
    /// finish, the per-pixel pre-decryption where the layout uses it, and
    /// bob's decryption.
    fn render<const H: usize, const L: usize, const W: usize>(
        &mut self,
        v: &crypt3d_render::Classified,
        layout: Layout,
    ) -> Result<Rendered> {
        let extent = v.extent();
        let view = self
            .a
            .camera
            .view(extent, &v.orientation, self.a.image, self.a.image);
        // The per-voxel layout pre-decrypts colour per pixel (one more hop, a
        // fraction of the public cloud's work); the shared one per sample.
        let mode = match layout {
            Layout::SharedE1 => ColourPredecryption::PerSample,
            Layout::PerVoxelE1 => ColourPredecryption::PerPixel,
        };
        let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
        let max_samples = self.a.max_samples;
        let (bob, public, private, rng, progress) = (
            &self.bob,
            &self.public,
            &self.private,
            &mut self.rng,
            self.progress,
        );
        let s = &mut self.steps;
        let (req, pending) = s.time("request (bob)", || {
            Ok(bob.request::<H, L, W>("bob", view, mode, rng)?)
        })?;
        write_atomic(&bob.dir().join("request.bin"), &req)?;
        pending.save(&bob.dir().join("pending.3dk"), bits)?;
        s.bytes(req.len() as u64);
        let partial = private.dir().join("partial.bin");
        let bar = progress.bar(0, "public cloud: rays");
        let partial_bytes = s.time("render (public cloud)", || {
            let limits = crypt3d_render::RenderLimits {
                max_samples,
                ..crypt3d_render::RenderLimits::DEFAULT
            };
            public
                .render_planned::<H, L, W>(
                    "demo",
                    &req,
                    &partial,
                    limits,
                    |e| {
                        bar.suspend(|| eprintln!("{}", crate::cost::render(e)));
                        Ok(())
                    },
                    |d, t| {
                        bar.set_length(t);
                        bar.set_position(d);
                    },
                )
                .map_err(|e| crate::cost::raise_hint(e.into(), "--max-samples"))
        })?;
        bar.finish_and_clear();
        s.bytes(partial_bytes);
        let bar = progress.bar(0, "private cloud: rays");
        let done = s.time("finish (private cloud)", || {
            Ok(private.finish::<H, L, W>(&partial, true, rng, |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            })?)
        })?;
        bar.finish_and_clear();
        let image = done.image;
        write_atomic(&bob.dir().join("image.bin"), &image)?;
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
        let decrypted = s.time("decrypt (bob)", || {
            Ok(bob.decrypt::<H, L, W>(
                &pending,
                &image,
                pixels.as_deref(),
                self.a.background.colour(),
            )?)
        })?;
        Ok(Rendered {
            view,
            mode,
            image,
            pending,
            decrypted,
            samples: partial_render_samples(&partial)?,
        })
    }

    fn references_and_views(
        &mut self,
        v: &crypt3d_render::Classified,
        r: &Rendered,
        stored: &Path,
    ) -> Result<(bool, f64, Files)> {
        references_and_views(self.a, &mut self.steps, v, r, stored)
    }
}

/// The plaintext references and what each party holds, as images.
/// Returns (exact, PSNR, files).
pub(crate) fn references_and_views(
    a: &DemoArgs,
    steps: &mut Steps,
    v: &crypt3d_render::Classified,
    r: &Rendered,
    stored: &Path,
) -> Result<(bool, f64, Files)> {
    {
        let d = &a.out;
        let user = d.join("user.png");
        let bg = a.background;
        image_io::write_png(&user, &r.decrypted, bg)?;
        steps.bytes(size_of(&user));
        let opts = RenderOptions {
            background: bg.colour(),
            ..RenderOptions::default()
        };
        let (int, fl) = steps.time("plaintext references", || {
            Ok((
                render_integer(v, &r.view, &opts)?,
                render_float(v, &r.view, &opts)?,
            ))
        })?;
        let exact = int == r.decrypted;
        let psnr_db = psnr(&int, &fl).unwrap_or(0.0);
        let files = Files {
            user,
            public_view: d.join("public_view.png"),
            private_view: d.join("private_view.png"),
            private_unpermuted: d.join("private_view_unpermuted.png"),
            reference: d.join("reference.png"),
            difference: d.join("difference.png"),
        };
        image_io::write_png(&files.reference, &fl, bg)?;
        // Diagnostic images are opaque.
        let opaque = Background::Opaque([0, 0, 0]);
        if let Some(di) = difference(&int, &fl, 16) {
            image_io::write_png(&files.difference, &di, opaque)?;
        }
        let m = Mapped::open(stored)?;
        let sv = VolumeView::parse(m.bytes(), &Limits::DEFAULT)?;
        if let Some(pv) = public_view(&sv, sv.header().dims[2] / 2) {
            image_io::write_png(&files.public_view, &pv, opaque)?;
        }
        let ei = EncryptedImage::decode(&r.image, MAX_MESSAGE as usize)?;
        image_io::write_png(&files.private_view, &private_view(&ei), opaque)?;
        image_io::write_png(
            &files.private_unpermuted,
            &private_view_unpermuted(&ei, &r.pending.seed()),
            opaque,
        )?;
        Ok((exact, psnr_db, files))
    }
}

impl Demo<'_> {
    /// Revokes bob; his next request must be refused by the public cloud.
    /// Returns whether it was, and the refusal's message.
    fn revoke_bob<const H: usize, const L: usize, const W: usize>(
        &mut self,
        r: &Rendered,
    ) -> Result<(bool, Option<String>)> {
        let (kma, public, private) = (&self.kma, &self.public, &self.private);
        self.steps.time("revoke (bob)", || {
            Ok(kma.revoke::<W>("bob", public, Some(private))?)
        })?;
        let (req2, _) = self
            .bob
            .request::<H, L, W>("bob", r.view, r.mode, &mut self.rng)?;
        let refusal =
            public.render::<H, L, W>("demo", &req2, &private.dir().join("refused.bin"), |_, _| {});
        let refused = matches!(&refusal, Err(e) if e.is_revoked());
        Ok((refused, refusal.err().map(|e| e.to_string())))
    }
}

fn demo_sized<const H: usize, const L: usize, const W: usize>(
    a: &DemoArgs,
    progress: &Progress,
) -> Result<()> {
    let layout: Layout = a.layout.into();
    let mut demo = Demo::enrol::<H, L, W>(a, progress)?;
    let (v, stored) = demo.outsource::<H, L, W>(layout)?;
    let rendered = demo.render::<H, L, W>(&v, layout)?;
    let (exact, psnr_db, files) = demo.references_and_views(&v, &rendered, &stored)?;
    let (revoked_user_refused, revocation_message) = demo.revoke_bob::<H, L, W>(&rendered)?;

    let d = &a.out;
    let rel = |p: &Path| p.display().to_string();
    let rows = &demo.steps.rows;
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
        "revoked_user_refused": revoked_user_refused,
        "revocation_message": revocation_message,
        "layout": layout.name(),
        "modulus_bits": crypt3d_core::Params::<H, L>::MODULUS_BITS,
        "volume_dims": v.dims,
        "image": [a.image, a.image],
        "samples": rendered.samples,
        "timings_s": timings,
        "bytes": bytes,
        "files": {
            "user": rel(&files.user),
            "public_view": rel(&files.public_view),
            "private_view": rel(&files.private_view),
            "private_view_unpermuted": rel(&files.private_unpermuted),
            "reference": rel(&files.reference),
            "difference": rel(&files.difference),
            "stored_volume": rel(&stored),
            "classified_raw": rel(&d.join("classified.raw")),
        },
    });
    write_atomic(
        &d.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    print_report(
        rows,
        exact,
        psnr_db,
        revoked_user_refused,
        &d.join("summary.json"),
    );
    if !exact || !revoked_user_refused {
        bail!(
            "the demo's checks failed (see {})",
            d.join("summary.json").display()
        );
    }
    Ok(())
}

pub(crate) fn print_report(
    rows: &[(&'static str, f64, Option<u64>)],
    exact: bool,
    psnr_db: f64,
    refused: bool,
    summary: &Path,
) {
    println!("{:<24} {:>10} {:>14}", "step", "time (s)", "bytes");
    for (n, t, b) in rows {
        println!(
            "{n:<24} {t:>10.3} {:>14}",
            b.map(|b| b.to_string()).unwrap_or_default()
        );
    }
    println!();
    println!("decrypted image equals the integer reference: {exact}");
    println!("PSNR integer vs float reference: {psnr_db:.2} dB");
    println!("revoked user refused: {refused}");
    println!("summary: {}", summary.display());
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
    if a.services {
        return with_size!(
            a.modulus_bits,
            crate::demo_net::demo_services,
            (a, progress)
        );
    }
    with_size!(a.modulus_bits, demo_sized, (a, progress))
}
