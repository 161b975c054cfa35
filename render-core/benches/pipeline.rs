//! Per-sample and per-pixel costs of each party's stage, plaintext vs
//! encrypted, both layouts, both key sizes, and per-pixel colour
//! pre-decryption.
//!
//! `cargo bench -p crypt3d-render --bench pipeline`
//!
//! Throughput is reported in samples (public and private stages, plaintext
//! render) or pixels (user stage): criterion's `thrpt` line gives items per
//! second, its `time` line the whole stage.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Projection, RenderOptions, View,
    messages::ColourPredecryption,
    parties::{ImageUser, PublicCloud},
    render_integer,
};
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

fn stages<const H: usize, const L: usize, const W: usize>(
    c: &mut Criterion,
    layout: Layout,
    mode: ColourPredecryption,
    side: u32,
) {
    // Kept whole: one list of measurements, one per stage of the pipeline, each over what the
    // stage before made.
    let n = 12;
    let v = common::phantom(n);
    let mut rng = ChaCha20Rng::seed_from_u64(1);
    let common::World {
        params,
        users,
        store,
        private,
        policy,
        ..
    } = common::World::<H, L, W>::new(&mut rng, &["alice"]);
    let alice = &users[0].1;
    let ub = common::encrypt_file(&v, &params, alice, layout, &mut rng);
    let sb = common::store_file::<H, L, W>(&ub, &store);
    let sv = VolumeView::parse(&sb, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<H, L, W>::new(&sv, &store, &policy)
        .unwrap()
        .with_seal_key(common::seal());
    let view = View {
        camera: Camera::orbit(
            [n as f64 - 1.0; 3],
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: side,
        height: side,
        step: 1.0,
    };
    let me = ImageUser::new(
        "alice",
        &alice.colour,
        alice.opacity.fingerprint(),
        store.get("alice").unwrap().enrolment_id("alice"),
    )
    .with_seal_key(common::seal_public());
    let (req, pending) = me.request_with(view, mode, &mut rng).unwrap();
    let pr = public.render(&req).unwrap();
    let samples: u64 = pr.head().ray_lengths().iter().map(|l| u64::from(*l)).sum();
    let done = private.finish::<H, L, _>(&pr, &mut rng).unwrap();
    let mut img = done.image;
    if let Some(pp) = &done.predecryption {
        img.attach_pixels(public.predecrypt_pixels(pp, &req).unwrap())
            .unwrap();
    }
    let pixels = u64::from(side * side);
    let name = format!(
        "n{} {}{} ({} rays, {:.1} samples/ray)",
        H * 64,
        layout.name(),
        match mode {
            ColourPredecryption::PerSample => "",
            ColourPredecryption::PerPixel => " per-pixel",
        },
        pixels,
        samples as f64 / pixels as f64
    );
    let mut g = c.benchmark_group(name);
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(samples));
    g.bench_function("plaintext integer render (per sample)", |b| {
        b.iter(|| render_integer(&v, &view, &RenderOptions::default()).unwrap())
    });
    g.bench_function("public: interpolate + pre-decrypt (per sample)", |b| {
        b.iter(|| public.render(&req).unwrap())
    });
    g.bench_function("private: decrypt opacity + composite (per sample)", |b| {
        b.iter(|| private.finish::<H, L, _>(&pr, &mut rng).unwrap())
    });
    g.throughput(Throughput::Elements(pixels));
    if let Some(pp) = &done.predecryption {
        g.bench_function("public: pre-decrypt pixels (per pixel)", |b| {
            b.iter(|| public.predecrypt_pixels(pp, &req).unwrap())
        });
    }
    g.bench_function("user: decrypt (per pixel)", |b| {
        b.iter(|| me.decrypt::<H, L>(&img, &pending, [0; 3]).unwrap())
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    use ColourPredecryption::{PerPixel, PerSample};
    stages::<16, 32, 34>(c, Layout::SharedE1, PerSample, 8);
    stages::<32, 64, 66>(c, Layout::SharedE1, PerSample, 4);
    stages::<16, 32, 34>(c, Layout::PerVoxelE1, PerSample, 2);
    stages::<16, 32, 34>(c, Layout::PerVoxelE1, PerPixel, 2);
    stages::<32, 64, 66>(c, Layout::PerVoxelE1, PerSample, 1);
}

criterion_group!(pipeline, benches);
criterion_main!(pipeline);
