//! `3dcrypt bench`: wall-clock cost per item of every party's step, with all
//! cores, next to the paper's numbers extrapolated to a 256³ volume and a
//! 256² image (the 3DCrypt paper's figures, SECRYPT 2016).

use std::time::Instant;

use anyhow::Result;
use crypt3d_core::{FixedPoint, KeyStore, ParamsBundle, PrimeKind, Profile, UserKeyBundle};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Projection, Shading, TransferFunction, View, classify,
    messages::{ColourPredecryption, Message},
    parties::{
        AccessPolicy, ImageUser, PrivateCloud, PublicCloud, Writer, encrypt_volume, store_volume,
        validate_direct_volume,
    },
    shepp_logan,
};
use serde_json::json;

use crypt3d_protocol::{os_rng, with_size};

use crate::{
    args::{BenchArgs, IngestArg, OpacityDecryptionArg},
    progress::Progress,
};

/// The 3DCrypt paper's per-item costs (µs) and item counts for 256³ / 256².
const PAPER: [(&str, f64, f64, &str); 5] = [
    (
        "encrypt colour + opacity (outsourcer)",
        540.0,
        16_777_216.0,
        "voxel",
    ),
    ("re-encrypt (public cloud)", 294.0, 16_777_216.0, "voxel"),
    (
        "render + pre-decrypt (public cloud)",
        290.0,
        3_400_000.0,
        "sample",
    ),
    (
        "decrypt opacity + composite (private cloud)",
        265.0,
        3_400_000.0,
        "sample",
    ),
    ("decrypt (image user)", 408.0, 65_536.0, "pixel"),
];

/// Samples per pixel of the paper's workload (3.4 M samples, 256² pixels):
/// the per-voxel bench renders at this ratio, so that per-pixel and
/// per-image work (colour pre-decryption and re-randomisation per pixel,
/// fixed-base tables per image) is amortised over as many samples as in
/// the paper's totals.
const PAPER_SAMPLES_PER_PIXEL: f64 = 3_400_000.0 / 65_536.0;

/// The ray step giving about `per_pixel` samples per pixel of `view` on
/// the volume `v` (samples scale as 1/step), from a count at step 1.
fn step_for_samples_per_pixel(
    v: &crypt3d_render::Classified,
    view: &View,
    per_pixel: f64,
) -> Result<f64> {
    use crypt3d_render::sampling::{Grid, ray_samples};
    let grid = Grid::new(v.dims, v.spacing)?;
    let unit = View { step: 1.0, ..*view };
    let mut n = 0usize;
    for py in 0..view.height {
        for px in 0..view.width {
            n += ray_samples(&unit, &grid, px, py, 0, u32::MAX).len();
        }
    }
    let at_one = n as f64 / view.pixels().max(1) as f64;
    Ok(if at_one <= 0.0 {
        1.0
    } else {
        (at_one / per_pixel).clamp(1.0 / 64.0, 1.0)
    })
}

fn fmt_total(us: f64) -> String {
    let s = us / 1e6;
    if s >= 3600.0 {
        format!("{:.2} h", s / 3600.0)
    } else if s >= 60.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{s:.1} s")
    }
}

/// What the benchmark measured.
struct Measured {
    layout: Layout,
    profile: Profile,
    ingest: IngestArg,
    opacity: OpacityDecryptionArg,
    per_pixel: bool,
    side: usize,
    image: u32,
    step: f64,
    samples: u64,
    /// µs per item: encrypt, re-encrypt, public, private (per sample), user (per pixel).
    ours: [f64; 5],
    predecrypt_us: f64,
    bytes_per_voxel: u64,
    partial_bytes: f64,
    image_bytes: f64,
    pixel_bytes: f64,
}

/// The parties of one in-memory benchmark deployment: alice outsources
/// and renders; the private cloud holds the opacity key (and, unless
/// `--opacity-decryption key`, the opacity trapdoor).
struct Deployment<const H: usize, const L: usize, const W: usize> {
    params: ParamsBundle<H, L>,
    master_pk: crypt3d_core::MasterPublicKeyBundle<L>,
    alice: UserKeyBundle<W>,
    store: KeyStore<W>,
    private: PrivateCloud<W>,
    policy: AccessPolicy,
    seal: crypt3d_render::SealSecretKey,
}

fn deploy<const H: usize, const L: usize, const W: usize>(
    profile: Profile,
    opacity: OpacityDecryptionArg,
    rng: &mut crypt3d_protocol::Rng,
) -> Result<Deployment<H, L, W>> {
    let (params, master, trapdoors) =
        ParamsBundle::<H, L>::generate_with_trapdoors(rng, PrimeKind::Plain, profile)?;
    // As the KMA does: annihilating server shares.
    let (alice, sa): (UserKeyBundle<W>, _) = master.split_annihilating(&params, &trapdoors, rng)?;
    let mut store = KeyStore::new();
    store.insert("alice", sa)?;
    let mut private = PrivateCloud::new();
    private.insert("alice", master.opacity.decryption_key());
    if opacity == OpacityDecryptionArg::Trapdoor {
        private.insert_opacity_trapdoor(trapdoors.opacity);
    }
    private.insert_colour_public_key(&master.colour.public_key(&params.colour)?);
    let mut policy = AccessPolicy::new();
    policy.allow("alice");
    Ok(Deployment {
        master_pk: master.public_keys(&params)?,
        params,
        alice,
        store,
        private,
        policy,
        seal: crypt3d_render::SealSecretKey::generate(rng),
    })
}

/// Encrypts the phantom and ingests it at the public cloud (two-stage:
/// re-encryption; direct: encryption under the master public keys, then
/// validation): µs per voxel of each, bytes per voxel, and the stored
/// file's bytes.
fn time_storage<const H: usize, const L: usize, const W: usize>(
    d: &Deployment<H, L, W>,
    v: &crypt3d_render::Classified,
    (layout, ingest): (Layout, IngestArg),
    rng: &mut crypt3d_protocol::Rng,
    progress: &Progress,
) -> Result<(f64, f64, u64, Vec<u8>)> {
    let voxels = v.voxels.len() as f64;
    let dir = tempfile_dir()?;
    let (up, spath) = (dir.join("user.3dcv"), dir.join("server.3dcv"));
    let sp = progress.spinner("encrypting");
    let t = Instant::now();
    let owner_keys;
    let writer = match ingest {
        IngestArg::TwoStage => {
            owner_keys = d.alice.encryption_keys(&d.params)?;
            Writer::Owner(&owner_keys)
        }
        IngestArg::Direct => Writer::Master(&d.master_pk),
    };
    encrypt_volume(
        v,
        &d.params,
        writer,
        "alice",
        &[],
        layout,
        &FixedPoint::DEFAULT,
        crypt3d_render::messages::SLOT_BITS,
        &up,
        rng,
        |_, _| {},
    )?;
    let encrypt_us = t.elapsed().as_secs_f64() * 1e6 / voxels;
    sp.finish_and_clear();
    let ub = std::fs::read(&up)?;
    let uv = VolumeView::parse(&ub, &Limits::DEFAULT)?;
    let bytes_per_voxel = uv.geometry().record_bytes;
    let sp = progress.spinner("ingesting");
    let t = Instant::now();
    match ingest {
        IngestArg::TwoStage => store_volume::<H, L, W>(&uv, &d.store, &spath, |_, _| {})?,
        IngestArg::Direct => validate_direct_volume::<H, L, W>(&uv, &d.store, |_, _| {})?,
    }
    let ingest_us = t.elapsed().as_secs_f64() * 1e6 / voxels;
    // (Reading the stored file back for the render is not the ingest's.)
    let stored = match ingest {
        IngestArg::TwoStage => std::fs::read(&spath)?,
        IngestArg::Direct => ub.clone(),
    };
    sp.finish_and_clear();
    let _ = std::fs::remove_dir_all(&dir);
    Ok((encrypt_us, ingest_us, bytes_per_voxel, stored))
}

/// Renders one view through every party: seconds at the public cloud,
/// private cloud and user, µs per pixel of the per-pixel pre-decryption,
/// samples and message sizes.
struct RenderTimes {
    public_s: f64,
    private_s: f64,
    user_s: f64,
    predecrypt_us: f64,
    samples: u64,
    partial_bytes: f64,
    image_bytes: f64,
    pixel_bytes: f64,
}

fn time_render<const H: usize, const L: usize, const W: usize>(
    d: &Deployment<H, L, W>,
    stored: &[u8],
    view: View,
    mode: ColourPredecryption,
    rng: &mut crypt3d_protocol::Rng,
    progress: &Progress,
) -> Result<RenderTimes> {
    let sv = VolumeView::parse(stored, &Limits::DEFAULT)?;
    let public = PublicCloud::<H, L, W>::new(&sv, &d.store, &d.policy)?.with_seal_key(&d.seal);
    let enrolment = d.store.get("alice")?.enrolment_id("alice");
    let me = ImageUser::new(
        "alice",
        &d.alice.colour,
        d.alice.opacity.fingerprint(),
        enrolment,
    )
    .with_seal_key(d.seal.public_key().map_err(crypt3d_render::Error::from)?);
    let (req, pending) = me.request_with(view, mode, rng)?;
    let sp = progress.spinner("public cloud: rendering");
    let t = Instant::now();
    let pr = public.render(&req)?;
    let public_s = t.elapsed().as_secs_f64();
    sp.finish_and_clear();
    let samples: u64 = pr.head().ray_lengths().iter().map(|l| u64::from(*l)).sum();
    let partial_bytes = pr.encode()?.len() as f64;
    let sp = progress.spinner("private cloud: compositing");
    let t = Instant::now();
    let done = d.private.finish::<H, L, _>(&pr, rng)?;
    let private_s = t.elapsed().as_secs_f64();
    sp.finish_and_clear();
    let mut img = done.image;
    let pixels = view.pixels() as f64;
    // Per pixel: the public cloud pre-decrypts the composited pixels.
    let (predecrypt_us, pixel_bytes) = match &done.predecryption {
        Some(pp) => {
            let sp = progress.spinner("public cloud: pre-decrypting pixels");
            let t = Instant::now();
            let px = public.predecrypt_pixels(pp, &req)?;
            let s = t.elapsed().as_secs_f64();
            sp.finish_and_clear();
            let bytes = (pp.encode()?.len() + px.encode()?.len()) as f64;
            img.attach_pixels(px)?;
            (s * 1e6 / pixels, bytes)
        }
        None => (0.0, 0.0),
    };
    let image_bytes = img.encode()?.len() as f64;
    let t = Instant::now();
    me.decrypt::<H, L>(&img, &pending, [0; 3])?;
    let user_s = t.elapsed().as_secs_f64();
    Ok(RenderTimes {
        public_s,
        private_s,
        user_s,
        predecrypt_us,
        samples,
        partial_bytes,
        image_bytes,
        pixel_bytes,
    })
}

fn bench_sized<const H: usize, const L: usize, const W: usize>(
    a: &BenchArgs,
    progress: &Progress,
) -> Result<()> {
    let layout: Layout = a.layout.into();
    let mode = a
        .colour_predecryption
        .map_or(ColourPredecryption::default_for(layout), Into::into);
    let per_pixel = mode == ColourPredecryption::PerPixel;
    if per_pixel && layout == Layout::SharedE1 {
        anyhow::bail!("per-pixel colour pre-decryption needs --layout per-voxel");
    }
    // Sizes that keep each step to seconds on 2 cores.
    let (side, image) = match (layout, H) {
        (Layout::SharedE1, 16) => (32usize, 24u32),
        (Layout::SharedE1, _) => (32, 12),
        (Layout::PerVoxelE1, 16) => (8, 8),
        (Layout::PerVoxelE1, _) => (6, 4),
    };
    let mut rng = os_rng()?;
    let sp = progress.spinner("preparing keys and volume");
    let profile: Profile = a.profile.into();
    let d = deploy::<H, L, W>(profile, a.opacity_decryption, &mut rng)?;
    let v = classify(
        &shepp_logan(side),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )?;
    sp.finish_and_clear();
    let (encrypt_us, reencrypt_us, bytes_per_voxel, stored) =
        time_storage(&d, &v, (layout, a.ingest), &mut rng, progress)?;
    let mut view = View {
        camera: Camera::orbit(
            [side as f64 - 1.0; 3],
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: image,
        height: image,
        step: 1.0,
    };
    // The shared layout's bench volume is large enough; the per-voxel one
    // (a few voxels a side, to keep encryption to seconds) is sampled
    // finely to reach the paper's samples per pixel.
    if layout == Layout::PerVoxelE1 {
        view.step = step_for_samples_per_pixel(&v, &view, PAPER_SAMPLES_PER_PIXEL)?;
    }
    let r = time_render(&d, &stored, view, mode, &mut rng, progress)?;
    let per_sample = |s: f64| s * 1e6 / r.samples.max(1) as f64;
    let m = Measured {
        layout,
        profile,
        ingest: a.ingest,
        opacity: a.opacity_decryption,
        per_pixel,
        side,
        image,
        step: view.step,
        samples: r.samples,
        ours: [
            encrypt_us,
            reencrypt_us,
            per_sample(r.public_s),
            per_sample(r.private_s),
            r.user_s * 1e6 / f64::from(image * image),
        ],
        predecrypt_us: r.predecrypt_us,
        bytes_per_voxel,
        partial_bytes: r.partial_bytes,
        image_bytes: r.image_bytes,
        pixel_bytes: r.pixel_bytes,
    };
    report(&m, H * 64, a.json);
    Ok(())
}

/// Prints the table (and, with `json`, one JSON line).
fn report(m: &Measured, modulus_bits: usize, json: bool) {
    let threads = crypt3d_render::threads();
    let pixels = f64::from(m.image * m.image);
    let samples = m.samples.max(1) as f64;
    println!(
        "3dcrypt bench: {modulus_bits}-bit n, {} profile, {} layout, colour pre-decrypted per {}, \
         opacity decrypted by {}, {threads} threads; {}³ phantom, {}² image, step {:.3}, {} samples",
        m.profile,
        m.layout.name(),
        if m.per_pixel { "pixel" } else { "sample" },
        m.opacity.name(),
        m.side,
        m.image,
        m.step,
        m.samples
    );
    print_steps(m);
    print_bytes(m, samples, pixels);
    let bits = modulus_bits as u32;
    // The bench's keys are split as the KMA splits them (annihilating:
    // the user share below the group order, the server share 2n·y).
    let (xb, ub, sb, rb) = (
        m.profile.secret_bits(bits),
        m.profile.annihilating_user_share_bits(bits),
        m.profile.annihilating_server_share_bits(bits),
        m.profile.randomness_bits(bits),
    );
    println!(
        "exponents: x < 2^{xb}, user share < 2^{ub}, server share < 2^{sb}, r < 2^{rb}; secret powers by {}",
        crypt3d_core::SECRET_POWER_BACKEND
    );
    if json {
        let bits = (xb, ub, sb, rb);
        println!(
            "{}",
            json_report(m, modulus_bits, bits, (samples, pixels, threads))
        );
    }
}

/// Each step's time per item against the paper's, with totals at 256³
/// and 256².
fn print_steps(m: &Measured) {
    println!(
        "{:<46} {:>12} {:>12} {:>14} {:>14}",
        "step", "ours µs/item", "paper µs", "ours 256³/256²", "paper total"
    );
    for (i, ((name, paper_us, count, unit), us)) in PAPER.iter().zip(m.ours).enumerate() {
        let name = match (i, m.ingest) {
            (0, IngestArg::Direct) => "encrypt under g^x (trusted outsourcer)",
            (1, IngestArg::Direct) => "validate, no re-encryption (public cloud)",
            _ => name,
        };
        println!(
            "{:<46} {:>12.1} {:>12.0} {:>14} {:>14}   per {unit}",
            name,
            us,
            paper_us,
            fmt_total(us * count),
            fmt_total(paper_us * count)
        );
    }
    if m.per_pixel {
        println!(
            "{:<46} {:>12.1} {:>12} {:>14} {:>14}   per pixel",
            "pre-decrypt pixels (public cloud, per pixel)",
            m.predecrypt_us,
            "-",
            fmt_total(m.predecrypt_us * 65_536.0),
            "-"
        );
    }
}

/// What each message weighs, per item.
fn print_bytes(m: &Measured, samples: f64, pixels: f64) {
    println!(
        "bytes: {} per voxel stored, {:.0} per sample to the private cloud, {:.0} per pixel to the user",
        m.bytes_per_voxel,
        m.partial_bytes / samples,
        m.image_bytes / pixels
    );
    if m.per_pixel {
        println!(
            "       {:.0} per pixel from the private to the public cloud and on to the user",
            m.pixel_bytes / pixels / 2.0
        );
    }
}

/// The report as one JSON object.
fn json_report(
    m: &Measured,
    modulus_bits: usize,
    (xb, ub, sb, rb): (u32, u32, u32, u32),
    (samples, pixels, threads): (f64, f64, usize),
) -> serde_json::Value {
    json!({
        "modulus_bits": modulus_bits,
        "profile": m.profile.name(),
        "ingest": m.ingest.name(),
        "opacity_decryption": m.opacity.name(),
        "secret_power_backend": crypt3d_core::SECRET_POWER_BACKEND,
        "exponent_bits": { "x": xb, "user_share": ub, "server_share": sb, "r": rb },
        "layout": m.layout.name(),
        "encrypt_us_per_voxel": m.ours[0],
        "reencrypt_us_per_voxel": if m.ingest == IngestArg::TwoStage { m.ours[1] } else { 0.0 },
        "ingest_us_per_voxel": m.ours[1],
        "public_us_per_sample": m.ours[2],
        "private_us_per_sample": m.ours[3],
        "user_us_per_pixel": m.ours[4],
        "colour_predecryption": if m.per_pixel { "per-pixel" } else { "per-sample" },
        "public_predecrypt_us_per_pixel": m.predecrypt_us,
        "samples": m.samples,
        "samples_per_pixel": samples / pixels,
        "step": m.step,
        "threads": threads,
        "bytes_per_voxel": m.bytes_per_voxel,
        "bytes_to_private_per_sample": m.partial_bytes / samples,
        "bytes_to_user_per_pixel": m.image_bytes / pixels,
        "volume_side": m.side,
        "image_side": m.image,
    })
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("3dcrypt-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Runs the benchmark.
pub fn run(a: &BenchArgs, progress: &Progress) -> Result<()> {
    with_size!(a.modulus_bits, bench_sized, (a, progress))
}
