//! Replays the committed corpus of the `messages` fuzz target (seeds from a
//! real pipeline run and minimised regressions) through its entry point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;

use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Camera, Projection, View,
    messages::{
        ColourPredecryption, EncryptedImage, Message, PartialRender, PixelPredecryptionRequest,
        PredecryptedPixels, RenderRequest,
    },
    parties::{ImageUser, PublicCloud},
};
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

const SEEDS: [&str; 5] = [
    "seed-request",
    "seed-partial",
    "seed-image",
    "seed-pixel-request",
    "seed-pixels",
];

/// The seed messages of a tiny per-voxel render with per-pixel colour
/// pre-decryption (1024-bit n, 3³ phantom, 2×2 image), in [`SEEDS`] order.
fn seed_messages() -> Vec<Vec<u8>> {
    let mut rng = ChaCha20Rng::seed_from_u64(2026);
    let w = common::World::<16, 32, 34>::new(&mut rng, &["alice"]);
    let alice = w.user("alice");
    let v = common::phantom(3);
    let user_file = common::encrypt_file(&v, &w.params, alice, Layout::PerVoxelE1, &mut rng);
    let stored = common::store_file::<16, 32, 34>(&user_file, &w.store);
    let sv = VolumeView::parse(&stored, &Limits::DEFAULT).unwrap();
    let public = PublicCloud::<16, 32, 34>::new(&sv, &w.store, &w.policy)
        .unwrap()
        .with_seal_key(common::seal());
    let view = View {
        camera: Camera::orbit(
            [2.0; 3],
            30.0,
            20.0,
            1.5,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 2,
        height: 2,
        step: 0.5,
    };
    let me = ImageUser::new(
        "alice",
        &alice.colour,
        alice.opacity.fingerprint(),
        w.enrolment("alice"),
    )
    .with_seal_key(common::seal_public());
    let (req, _) = me
        .request_with(view, ColourPredecryption::PerPixel, &mut rng)
        .unwrap();
    let pr = public.render(&req).unwrap();
    let done = w.private.finish::<16, 32, _>(&pr, &mut rng).unwrap();
    let pp = done.predecryption.unwrap();
    let px = public.predecrypt_pixels(&pp, &req).unwrap();
    vec![
        req.encode().unwrap(),
        pr.encode().unwrap(),
        done.image.encode().unwrap(),
        pp.encode().unwrap(),
        px.encode().unwrap(),
    ]
}

/// Rewrites the seeds (after a message format change):
/// `cargo test -p crypt3d-render --test fuzz_corpus -- --ignored`.
#[test]
#[ignore = "writes the committed seeds"]
fn write_seeds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    for (name, bytes) in SEEDS.iter().zip(seed_messages()) {
        std::fs::write(root.join(name), bytes).unwrap();
    }
}

#[test]
fn messages_corpus() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    let mut count = 0;
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                crypt3d_render::fuzzing::messages(&std::fs::read(&p).unwrap());
                count += 1;
            }
        }
    }
    assert!(count >= 3, "only {count} corpus files");
}

/// The seeds are real messages of this build's format: each decodes as
/// its type, and the image takes the pixels.
#[test]
fn seeds_are_real_messages() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    let read = |n: &str| std::fs::read(root.join(n)).unwrap();
    RenderRequest::decode(&read(SEEDS[0]), 1 << 20).unwrap();
    PartialRender::decode(&read(SEEDS[1]), 1 << 20).unwrap();
    let mut img = EncryptedImage::decode(&read(SEEDS[2]), 1 << 20).unwrap();
    PixelPredecryptionRequest::decode(&read(SEEDS[3]), 1 << 20).unwrap();
    let px = PredecryptedPixels::decode(&read(SEEDS[4]), 1 << 20).unwrap();
    img.attach_pixels(px).unwrap();
}
