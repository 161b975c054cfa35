//! `3dcrypt bench`: wall-clock cost per item of every party's step, with all
//! cores, next to the paper's numbers extrapolated to a 256³ volume and a
//! 256² image (SPEC §5).

use std::time::Instant;

use anyhow::Result;
use clap::Args;
use crypt3d_core::{
    FixedPoint, KeyStore, MasterSecretBundle, ParamsBundle, PrimeKind, UserKeyBundle,
};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Projection, Shading, TransferFunction, View, classify,
    messages::{ColourPredecryption, Message},
    parties::{AccessPolicy, ImageUser, PrivateCloud, PublicCloud, encrypt_volume, store_volume},
    shepp_logan,
};
use serde_json::json;

use crypt3d_protocol::{os_rng, with_size};

use crate::{
    progress::Progress,
    verbs::{LayoutArg, PredecryptionArg, parse_bits},
};

/// `bench` arguments (this interface is fixed: scripts depend on it).
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Bits of n.
    #[arg(long, default_value_t = 1024, value_parser = parse_bits)]
    pub modulus_bits: u32,
    /// Randomness layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Shared)]
    pub layout: LayoutArg,
    /// Where the colour is pre-decrypted (default: per pixel in the
    /// per-voxel layout, where it saves most of the public cloud's work;
    /// per sample in the shared one, the only choice there).
    #[arg(long, value_enum)]
    pub colour_predecryption: Option<PredecryptionArg>,
    /// Print one JSON object as the last line of stdout.
    #[arg(long)]
    pub json: bool,
}

/// The paper's per-item costs (µs) and item counts for 256³ / 256² (SPEC §5).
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

fn bench_sized<const H: usize, const L: usize, const W: usize>(
    a: &BenchArgs,
    progress: &Progress,
) -> Result<()> {
    let layout: Layout = a.layout.into();
    let mode: ColourPredecryption = a
        .colour_predecryption
        .unwrap_or(match layout {
            Layout::SharedE1 => PredecryptionArg::PerSample,
            Layout::PerVoxelE1 => PredecryptionArg::PerPixel,
        })
        .into();
    let per_pixel = mode == ColourPredecryption::PerPixel;
    if per_pixel && layout == Layout::SharedE1 {
        anyhow::bail!("per-pixel colour pre-decryption needs --layout per-voxel");
    }
    // Sizes that keep each step to seconds on 2 cores.
    let (side, image) = match (layout, H) {
        (Layout::SharedE1, 16) => (32usize, 24u32),
        (Layout::SharedE1, _) => (32, 12),
        (Layout::PerVoxelE1, 16) => (6, 3),
        (Layout::PerVoxelE1, _) => (4, 2),
    };
    let mut rng = os_rng()?;
    let sp = progress.spinner("preparing keys and volume");
    let params = ParamsBundle::<H, L>::generate(&mut rng, PrimeKind::Plain);
    let master = MasterSecretBundle::generate(&params, &mut rng);
    let (alice, sa): (UserKeyBundle<W>, _) = master.split(&params, &mut rng)?;
    let mut store = KeyStore::new();
    store.insert("alice", sa)?;
    let mut private = PrivateCloud::new();
    private.insert("alice", alice.opacity.clone());
    private.insert_colour_public_key(&master.colour.public_key(&params.colour)?);
    let mut policy = AccessPolicy::new();
    policy.allow("alice");
    let v = classify(
        &shepp_logan(side),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )?;
    let voxels = v.voxels.len() as f64;
    let dir = tempfile_dir()?;
    let (up, spath) = (dir.join("user.3dcv"), dir.join("server.3dcv"));
    sp.finish_and_clear();

    let sp = progress.spinner("encrypting");
    let t = Instant::now();
    encrypt_volume(
        &v,
        &params,
        &alice.encryption_keys(&params)?,
        "alice",
        &[],
        layout,
        &FixedPoint::DEFAULT,
        crypt3d_render::messages::SLOT_BITS,
        &up,
        &mut rng,
        |_, _| {},
    )?;
    let encrypt_us = t.elapsed().as_secs_f64() * 1e6 / voxels;
    sp.finish_and_clear();
    let ub = std::fs::read(&up)?;
    let uv = VolumeView::parse(&ub, &Limits::DEFAULT)?;
    let bytes_per_voxel = uv.geometry().record_bytes;
    let sp = progress.spinner("re-encrypting");
    let t = Instant::now();
    store_volume::<H, L, W>(&uv, &store, &spath, |_, _| {})?;
    let reencrypt_us = t.elapsed().as_secs_f64() * 1e6 / voxels;
    sp.finish_and_clear();
    let sb = std::fs::read(&spath)?;
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT)?;
    let public = PublicCloud::<H, L, W>::new(&sv, &store, &policy)?;
    let view = View {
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
    let me = ImageUser::new("alice", &alice.colour, alice.opacity.fingerprint());
    let (req, pending) = me.request_with(view, mode, &mut rng)?;
    let sp = progress.spinner("public cloud: rendering");
    let t = Instant::now();
    let pr = public.render(&req)?;
    let public_s = t.elapsed().as_secs_f64();
    sp.finish_and_clear();
    let samples: u64 = pr.head.ray_lengths.iter().map(|l| u64::from(*l)).sum();
    let pr_bytes = pr.encode()?.len() as f64;
    let sp = progress.spinner("private cloud: compositing");
    let t = Instant::now();
    let done = private.finish::<H, L, _>(&pr, &mut rng)?;
    let private_s = t.elapsed().as_secs_f64();
    sp.finish_and_clear();
    let mut img = done.image;
    let pixels = f64::from(image * image);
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
    let img_bytes = img.encode()?.len() as f64;
    let t = Instant::now();
    me.decrypt::<H, L>(&img, &pending, [0; 3], crypt3d_render::messages::SLOT_BITS)?;
    let user_s = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);

    let per_sample = |s: f64| s * 1e6 / samples.max(1) as f64;
    let ours = [
        encrypt_us,
        reencrypt_us,
        per_sample(public_s),
        per_sample(private_s),
        user_s * 1e6 / pixels,
    ];
    let threads = crypt3d_render::threads();
    println!(
        "3dcrypt bench: {}-bit n, {} layout, colour pre-decrypted per {}, {threads} threads; \
         {side}³ phantom, {image}² image, {samples} samples",
        H * 64,
        layout.name(),
        if per_pixel { "pixel" } else { "sample" }
    );
    println!(
        "{:<46} {:>12} {:>12} {:>14} {:>14}",
        "step", "ours µs/item", "paper µs", "ours 256³/256²", "paper total"
    );
    for ((name, paper_us, count, unit), us) in PAPER.iter().zip(ours) {
        println!(
            "{:<46} {:>12.1} {:>12.0} {:>14} {:>14}   per {unit}",
            name,
            us,
            paper_us,
            fmt_total(us * count),
            fmt_total(paper_us * count)
        );
    }
    if per_pixel {
        println!(
            "{:<46} {:>12.1} {:>12} {:>14} {:>14}   per pixel",
            "pre-decrypt pixels (public cloud, per pixel)",
            predecrypt_us,
            "-",
            fmt_total(predecrypt_us * 65_536.0),
            "-"
        );
    }
    println!(
        "bytes: {bytes_per_voxel} per voxel stored, {:.0} per sample to the private cloud, {:.0} per pixel to the user",
        pr_bytes / samples.max(1) as f64,
        img_bytes / pixels
    );
    if per_pixel {
        println!(
            "       {:.0} per pixel from the private to the public cloud and on to the user",
            pixel_bytes / pixels / 2.0
        );
    }
    if a.json {
        let j = json!({
            "modulus_bits": H * 64,
            "layout": layout.name(),
            "encrypt_us_per_voxel": ours[0],
            "reencrypt_us_per_voxel": ours[1],
            "public_us_per_sample": ours[2],
            "private_us_per_sample": ours[3],
            "user_us_per_pixel": ours[4],
            "colour_predecryption": if per_pixel { "per-pixel" } else { "per-sample" },
            "public_predecrypt_us_per_pixel": predecrypt_us,
            "samples": samples,
            "threads": threads,
            "bytes_per_voxel": bytes_per_voxel,
            "bytes_to_private_per_sample": pr_bytes / samples.max(1) as f64,
            "bytes_to_user_per_pixel": img_bytes / pixels,
            "volume_side": side,
            "image_side": image,
        });
        println!("{j}");
    }
    Ok(())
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
