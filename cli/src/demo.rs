//! `3dcrypt demo`: the whole multi-party flow in one directory.

use std::path::Path;

use anyhow::{Context, Result, bail};
use crypt3d_format::Layout;
use crypt3d_render::messages::ColourPredecryption;
use serde_json::json;

use crypt3d_protocol::{
    KeySize, Kma, PrivateCloudDir, PublicCloudDir, UserDir, fsio::write_atomic, key_size, os_rng,
    outsourcer, private::partial_render_samples, users::Enrol,
};

use crate::{
    args::DemoArgs,
    input::load_classified,
    progress::Progress,
    report::{Files, Rendered, Steps, print_report, references_and_views, size_of},
};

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

impl<'a> Demo<'a> {
    /// KMA init and the enrolment of alice (outsourcer) and bob (image user).
    fn enrol(a: &'a DemoArgs, size: KeySize, progress: &'a Progress) -> Result<Self> {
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
            Ok(Kma::init(
                &kma_dir,
                size,
                crypt3d_core::PrimeKind::Safe,
                a.profile.into(),
                &mut rng,
            )?)
        })?;
        steps.bytes(size_of(&kma_dir.join("params.3dk")));
        let public = PublicCloudDir::new(&d.join("public"));
        let private = PrivateCloudDir::new(&d.join("private"));
        steps.time("kma add users", || {
            kma.add_user(
                "alice",
                Enrol::New,
                &alice,
                &public,
                Some(&private),
                &mut rng,
            )?;
            Ok(kma.add_user("bob", Enrol::New, &bob, &public, Some(&private), &mut rng)?)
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
    fn outsource(
        &mut self,
        layout: Layout,
    ) -> Result<(crypt3d_render::Classified, std::path::PathBuf)> {
        let input = self.a.input_args();
        let progress = self.progress;
        let (v, meta) = self
            .steps
            .time("read + classify", || load_classified(&input, progress))?;
        let raw = self.a.out.join("classified.raw");
        write_atomic(&raw, &v.to_raw())?;
        self.steps.bytes(size_of(&raw));
        crate::input::warn_if_shared(layout);
        let packed = self.alice.dir().join("volume.3dcv");
        let bytes = outsourcer::packed_bytes(&v, layout, self.kma.bits(), "alice", &meta)?;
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
            let mut pace = crate::cost::Pace::new("pack", "voxels", Some(&bar));
            outsourcer::pack(
                &v,
                alice,
                ("alice", outsourcer::Ingest::TwoStage),
                layout,
                &meta,
                &packed,
                rng,
                |d, t| {
                    bar.set_position(d);
                    pace.update(d, t);
                },
            )?;
            bar.finish_and_clear();
            Ok(())
        })?;
        self.steps.bytes(size_of(&packed));
        let public = &self.public;
        let stored = self.steps.time("store (public cloud)", || {
            let bar = progress.bar(0, "re-encrypting");
            let mut pace = crate::cost::Pace::new("store", "voxels", Some(&bar));
            let out = public.store("demo", &packed, &["bob".to_string()], false, |d, t| {
                bar.set_length(t);
                bar.set_position(d);
                pace.update(d, t);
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
    fn render(&mut self, v: &crypt3d_render::Classified, layout: Layout) -> Result<Rendered> {
        let extent = v.extent();
        let view = self
            .a
            .camera
            .view(extent, &v.orientation, self.a.image, self.a.image);
        let mode = ColourPredecryption::default_for(layout);
        let bits = self.kma.bits();
        let max_samples = self.a.max_samples;
        let (bob, public, private, rng, progress) = (
            &self.bob,
            &self.public,
            &self.private,
            &mut self.rng,
            self.progress,
        );
        let s = &mut self.steps;
        let (req, pending) =
            s.time("request (bob)", || Ok(bob.request("bob", view, mode, rng)?))?;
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
                .render_planned(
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
            Ok(private.finish(&partial, true, rng, |d, t| {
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
                    Ok(public.predecrypt(&p, &pre_path)?)
                })?;
                s.bytes(n);
                Some(std::fs::read(&pre_path)?)
            }
            None => None,
        };
        let decrypted = s.time("decrypt (bob)", || {
            Ok(bob.decrypt(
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

impl Demo<'_> {
    /// Revokes bob; his next request must be refused by the public cloud.
    /// Returns whether it was, and the refusal's message.
    fn revoke_bob(&mut self, r: &Rendered) -> Result<(bool, Option<String>)> {
        let (kma, public, private) = (&self.kma, &self.public, &self.private);
        self.steps.time("revoke (bob)", || {
            Ok(kma.revoke("bob", public, Some(private))?)
        })?;
        let (req2, _) = self.bob.request("bob", r.view, r.mode, &mut self.rng)?;
        let refusal = public.render("demo", &req2, &private.dir().join("refused.bin"), |_, _| {});
        let refused = matches!(&refusal, Err(e) if e.is_revoked());
        Ok((refused, refusal.err().map(|e| e.to_string())))
    }
}

fn demo_files(a: &DemoArgs, size: KeySize, progress: &Progress) -> Result<()> {
    let layout: Layout = a.layout.into();
    let mut demo = Demo::enrol(a, size, progress)?;
    let (v, stored) = demo.outsource(layout)?;
    let rendered = demo.render(&v, layout)?;
    let (exact, psnr_db, files) = demo.references_and_views(&v, &rendered, &stored)?;
    let (revoked_user_refused, revocation_message) = demo.revoke_bob(&rendered)?;

    let d = &a.out;
    let rows = &demo.steps.rows;
    let (timings, bytes) = (demo.steps.timings_json(), demo.steps.bytes_json());
    let summary = json!({
        "exact": exact,
        "psnr_db": if psnr_db.is_finite() { json!(psnr_db) } else { json!("inf") },
        "revoked_user_refused": revoked_user_refused,
        "revocation_message": revocation_message,
        "layout": layout.name(),
        "modulus_bits": size.modulus_bits(),
        "volume_dims": v.dims,
        "image": [a.image, a.image],
        "samples": rendered.samples,
        "timings_s": timings,
        "bytes": bytes,
        "files": files.to_json(&stored, &d.join("classified.raw")),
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

/// Runs the demo.
pub fn run(a: &DemoArgs, progress: &Progress) -> Result<()> {
    if a.size < 2 || a.size > 512 {
        bail!("--size must be between 2 and 512");
    }
    if a.image == 0 || a.image > 4096 {
        bail!("--image must be between 1 and 4096");
    }
    let size = key_size(a.modulus_bits)?;
    // Everything the steps will need, checked before the first (the KMA's
    // keys, the packing) takes its time: the looks, and the view on the
    // volume's shape (a view's values are range-checked as parsed).
    crate::input::check_looks(&a.input_args())?;
    a.camera
        .view([1.0; 3], &Default::default(), a.image, a.image)
        .validate()?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    if a.services {
        return crate::demo_net::demo_services(a, size, progress);
    }
    demo_files(a, size, progress)
}
