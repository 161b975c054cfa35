//! Validation of the messages of per-pixel colour pre-decryption and of the
//! pre-decryption mode, one handcrafted case per check, from the committed
//! seed messages (a real per-voxel, per-pixel render).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crypt3d_render::{
    Error,
    messages::{
        ColourPredecryption, EncryptedImage, MESSAGE_VERSION, Message, MessageLayout,
        PartialRender, PixelPredecryptionRequest, PredecryptedPixels,
    },
};

fn seed(name: &str) -> Vec<u8> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    std::fs::read(root.join(name)).unwrap()
}

/// Re-encodes `m` and expects decoding to refuse it with a message naming `what`.
fn refused<M: Message>(m: &M, what: &str) {
    let e = M::decode(&m.encode().unwrap(), 1 << 20)
        .map(|_| ())
        .unwrap_err();
    assert!(matches!(e, Error::Message(_)), "{e}");
    assert!(e.to_string().contains(what), "{e} (wanted {what:?})");
}

#[test]
fn pixel_predecryption_requests_are_validated() {
    let good = PixelPredecryptionRequest::decode(&seed("seed-pixel-request"), 1 << 20).unwrap();
    let mut m = good.clone();
    m.pixels.pop();
    refused(&m, "pixel data disagrees");
    let mut m = good.clone();
    m.width += 1;
    refused(&m, "pixel data disagrees");
    let mut m = good.clone();
    m.colour_params.pop();
    refused(&m, "params of the wrong size");
    let mut m = good.clone();
    m.user.clear();
    refused(&m, "user id");
    let mut m = good.clone();
    m.height = 0;
    refused(&m, "image size");
    let mut m = good.clone();
    m.modulus_bits = 1000;
    refused(&m, "modulus_bits");
    // Preamble: another message's magic, an older version.
    let mut bytes = good.encode().unwrap();
    assert!(PredecryptedPixels::decode(&bytes, 1 << 20).is_err());
    bytes[4..6].copy_from_slice(&(MESSAGE_VERSION - 1).to_le_bytes());
    let e = PixelPredecryptionRequest::decode(&bytes, 1 << 20).unwrap_err();
    assert!(e.to_string().contains("unsupported version"), "{e}");
}

#[test]
fn predecrypted_pixels_are_validated() {
    let good = PredecryptedPixels::decode(&seed("seed-pixels"), 1 << 20).unwrap();
    let mut m = good.clone();
    m.pixels.push(0);
    refused(&m, "pixel data disagrees");
    let mut m = good.clone();
    m.user = "x".repeat(257);
    refused(&m, "user id");
    let mut m = good.clone();
    m.modulus_bits = 0;
    refused(&m, "modulus_bits");
}

#[test]
fn the_predecryption_mode_is_checked() {
    // Per-pixel pre-decryption exists only in the per-voxel layout.
    let mut pr = PartialRender::decode(&seed("seed-partial"), 1 << 20).unwrap();
    assert_eq!(pr.head.colour_predecryption, ColourPredecryption::PerPixel);
    pr.head.layout = MessageLayout::SharedE1;
    pr.head.sample_e1 = [vec![1; 256], vec![1; 256]];
    pr.samples.truncate(pr.samples.len() / 2);
    refused(&pr, "needs the per-voxel layout");
    // A detached image is valid only with per-pixel pre-decryption.
    let img = EncryptedImage::decode(&seed("seed-image"), 1 << 20).unwrap();
    assert!(img.pixels_detached());
    let mut m = img.clone();
    m.colour_predecryption = ColourPredecryption::PerSample;
    refused(&m, "pixel data disagrees");
    let mut m = img.clone();
    m.layout = MessageLayout::SharedE1;
    m.sample_e1 = vec![1; 256];
    m.weight_sums = vec![0; m.transmittance.len()];
    refused(&m, "needs the per-voxel layout");
}
