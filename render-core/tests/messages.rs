//! Validation of every message, one handcrafted case per rule, from the
//! committed seed messages (a real per-voxel, per-pixel render): each
//! altered wire value is refused with the typed problem that names the
//! rule, and the validated encoding is the wire encoding.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use crypt3d_render::{
    Error,
    messages::{
        ColourPredecryption, EncryptedImage, Field, MESSAGE_VERSION, Message, MessageKind,
        MessageLayout, PartialRender, PixelPredecryptionRequest, PredecryptedPixels, Problem,
        RenderRequest, peek_header, wire,
    },
};

fn seed(name: &str) -> Vec<u8> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    std::fs::read(root.join(name)).unwrap()
}

fn decoded<M: Message>(name: &str) -> M {
    M::decode(&seed(name), 1 << 20).unwrap()
}

/// Alters the wire form of `good` and expects decoding to refuse it as a
/// `M` message with `want`.
fn refused<M: Message + Clone>(good: &M, change: impl FnOnce(&mut M::Wire), want: Problem) {
    let mut w = M::Wire::from(good.clone());
    change(&mut w);
    match M::decode(&M::encode_wire(&w).unwrap(), 1 << 20) {
        Err(Error::Message(m)) => {
            assert_eq!(m.kind(), Some(M::KIND));
            assert_eq!(*m.problem(), want, "{m}");
            // One line, naming the message.
            let text = Error::Message(m).to_string();
            assert!(!text.contains('\n') && text.contains(&M::KIND.to_string()));
        }
        Err(e) => panic!("expected {want:?}, got {e}"),
        Ok(_) => panic!("expected {want:?}, decoded"),
    }
}

#[test]
fn the_validated_encoding_is_the_wire_encoding() {
    fn same<M: Message + Clone + PartialEq + std::fmt::Debug>(name: &str) {
        let bytes = seed(name);
        let m: M = M::decode(&bytes, 1 << 20).unwrap();
        assert_eq!(m.encode().unwrap(), bytes);
        let w = M::Wire::from(m.clone());
        assert_eq!(M::encode_wire(&w).unwrap(), bytes);
        assert_eq!(M::try_from(w).unwrap(), m);
    }
    same::<RenderRequest>("seed-request");
    same::<PartialRender>("seed-partial");
    same::<EncryptedImage>("seed-image");
    same::<PixelPredecryptionRequest>("seed-pixel-request");
    same::<PredecryptedPixels>("seed-pixels");
}

#[test]
fn the_preamble_and_framing_are_checked() {
    let good = seed("seed-pixel-request");
    let problem = |r: crypt3d_render::Result<PixelPredecryptionRequest>| match r {
        Err(Error::Message(m)) => m.problem().clone(),
        other => panic!("{other:?}"),
    };
    // Another message's magic, another version, too large, truncated,
    // trailing bytes.
    assert!(PredecryptedPixels::decode(&good, 1 << 20).is_err());
    let mut b = good.clone();
    b[0] ^= 1;
    assert_eq!(
        problem(PixelPredecryptionRequest::decode(&b, 1 << 20)),
        Problem::WrongMagic
    );
    let mut b = good.clone();
    b[4..6].copy_from_slice(&(MESSAGE_VERSION - 1).to_le_bytes());
    assert_eq!(
        problem(PixelPredecryptionRequest::decode(&b, 1 << 20)),
        Problem::UnsupportedVersion(MESSAGE_VERSION - 1)
    );
    assert_eq!(
        problem(PixelPredecryptionRequest::decode(&good, 100)),
        Problem::TooLarge {
            bytes: good.len() as u64,
            limit: 100
        }
    );
    for cut in [0, 3, 6, 7, good.len() - 1] {
        assert_eq!(
            problem(PixelPredecryptionRequest::decode(&good[..cut], 1 << 20)),
            Problem::Truncated,
            "cut at {cut}"
        );
    }
    let mut b = good.clone();
    b.extend_from_slice(&[0, 0]);
    assert_eq!(
        problem(PixelPredecryptionRequest::decode(&b, 1 << 20)),
        Problem::TrailingBytes(2)
    );
}

#[test]
fn every_rule_of_the_shared_header_is_checked() {
    // The same rules in every answer; here through the pixel request.
    let good: PixelPredecryptionRequest = decoded("seed-pixel-request");
    type Change = Box<dyn Fn(&mut wire::PixelPredecryptionRequest)>;
    let cases: Vec<(Change, Problem)> = vec![
        (Box::new(|m| m.header.user.clear()), Problem::UserId),
        (
            Box::new(|m| m.header.user = "x".repeat(257)),
            Problem::UserId,
        ),
        (
            Box::new(|m| m.header.modulus_bits = 1000),
            Problem::ModulusBits(1000),
        ),
        (
            Box::new(|m| m.header.fixed.weight_bits = 17),
            Problem::FixedPoint,
        ),
        (
            Box::new(|m| m.header.fixed.transmittance_bits = 0),
            Problem::FixedPoint,
        ),
        (
            Box::new(|m| m.header.fixed.max_samples = 65537),
            Problem::FixedPoint,
        ),
        (Box::new(|m| m.header.slot_bits = 7), Problem::SlotBits(7)),
        (
            Box::new(|m| m.header.height = 0),
            Problem::ImageSize {
                width: 2,
                height: 0,
            },
        ),
        (
            Box::new(|m| m.header.width = 8193),
            Problem::ImageSize {
                width: 8193,
                height: 2,
            },
        ),
        (
            Box::new(|m| m.header.layout = MessageLayout::SharedE1),
            Problem::PerPixelNeedsPerVoxel,
        ),
        (
            Box::new(|m| m.header.colour_predecryption = ColourPredecryption::PerSample),
            Problem::NotPerPixel,
        ),
    ];
    for (change, want) in cases {
        refused(&good, change, want);
    }
}

#[test]
fn pixel_predecryption_requests_are_validated() {
    let good: PixelPredecryptionRequest = decoded("seed-pixel-request");
    refused(
        &good,
        |m| {
            m.pixels.pop();
        },
        Problem::Length(Field::Pixels),
    );
    refused(
        &good,
        |m| m.header.width = 3,
        Problem::Length(Field::Pixels),
    );
    refused(
        &good,
        |m| {
            m.colour_params.pop();
        },
        Problem::Length(Field::Params),
    );
}

#[test]
fn predecrypted_pixels_are_validated() {
    let good: PredecryptedPixels = decoded("seed-pixels");
    refused(&good, |m| m.pixels.push(0), Problem::Length(Field::Pixels));
    refused(
        &good,
        |m| m.header.modulus_bits = 0,
        Problem::ModulusBits(0),
    );
}

#[test]
fn partial_renders_are_validated() {
    let good: PartialRender = decoded("seed-partial");
    assert_eq!(
        good.head().header().colour_predecryption(),
        ColourPredecryption::PerPixel
    );
    refused(
        &good,
        |m| {
            m.samples.pop();
        },
        Problem::Length(Field::Samples),
    );
    refused(
        &good,
        |m| m.head.ray_lengths.push(0),
        Problem::Length(Field::RayLengths),
    );
    refused(
        &good,
        |m| m.head.params[1].push(0),
        Problem::Length(Field::Params),
    );
    refused(
        &good,
        |m| m.head.sample_e1[0] = vec![1; 256],
        Problem::Length(Field::SampleE1),
    );
    let longest = *good.head().ray_lengths().iter().max().unwrap();
    assert!(longest > 1, "the seed has a ray of several samples");
    refused(
        &good,
        |m| m.head.header.fixed.max_samples = longest - 1,
        Problem::RayTooLong {
            length: longest,
            max: longest - 1,
        },
    );
    // Per-pixel pre-decryption exists only in the per-voxel layout.
    refused(
        &good,
        |m| {
            m.head.header.layout = MessageLayout::SharedE1;
            m.head.sample_e1 = [vec![1; 256], vec![1; 256]];
            m.samples.truncate(m.samples.len() / 2);
        },
        Problem::PerPixelNeedsPerVoxel,
    );
}

#[test]
fn images_are_validated() {
    // A detached image is valid only with per-pixel pre-decryption.
    let img: EncryptedImage = decoded("seed-image");
    assert!(img.pixels_detached());
    refused(
        &img,
        |m| m.header.colour_predecryption = ColourPredecryption::PerSample,
        Problem::Length(Field::Pixels),
    );
    refused(
        &img,
        |m| {
            m.transmittance.pop();
        },
        Problem::Length(Field::Transmittance),
    );
    refused(
        &img,
        |m| m.transmittance[0] = (1 << m.header.fixed.transmittance_bits) + 1,
        Problem::OutOfRange(Field::Transmittance),
    );
    refused(
        &img,
        |m| m.weight_sums.push(0),
        Problem::Length(Field::WeightSums),
    );
    refused(
        &img,
        |m| m.sample_e1.push(1),
        Problem::Length(Field::SampleE1),
    );
    refused(
        &img,
        |m| {
            m.header.layout = MessageLayout::SharedE1;
            m.sample_e1 = vec![1; 256];
            m.weight_sums = vec![0; m.transmittance.len()];
        },
        Problem::PerPixelNeedsPerVoxel,
    );
    // A shared-layout image: weight sums above 2^f · max_samples.
    refused(
        &img,
        |m| {
            m.header.layout = MessageLayout::SharedE1;
            m.header.colour_predecryption = ColourPredecryption::PerSample;
            m.sample_e1 = vec![1; 256];
            m.pixels = vec![1; 256 * m.transmittance.len()];
            m.weight_sums = vec![0; m.transmittance.len()];
            m.weight_sums[1] = (1u64 << m.header.fixed.transmittance_bits)
                * u64::from(m.header.fixed.max_samples)
                + 1;
        },
        Problem::OutOfRange(Field::WeightSums),
    );
}

#[test]
fn requests_are_validated() {
    let good: RenderRequest = decoded("seed-request");
    refused(&good, |m| m.user.clear(), Problem::UserId);
    // A view a hostile request could abuse is refused as a view.
    let mut w = wire::RenderRequest::from(good.clone());
    w.view.step = f64::NAN;
    let e = RenderRequest::decode(&RenderRequest::encode_wire(&w).unwrap(), 1 << 20);
    assert!(matches!(e, Err(Error::InvalidView(_))), "{e:?}");
}

#[test]
fn the_header_is_read_from_the_first_bytes_of_any_answer() {
    let img = seed("seed-image");
    let (kind, header) = peek_header(&img[..400]).unwrap();
    assert_eq!(kind, MessageKind::EncryptedImage);
    assert_eq!(&header, decoded::<EncryptedImage>("seed-image").header());
    for (name, kind) in [
        ("seed-partial", MessageKind::PartialRender),
        ("seed-pixel-request", MessageKind::PixelPredecryptionRequest),
        ("seed-pixels", MessageKind::PredecryptedPixels),
    ] {
        let (k, h) = peek_header(&seed(name)).unwrap();
        assert_eq!((k, h.modulus_bits()), (kind, 1024));
    }
    // A request carries no header; neither does an unknown magic.
    for bytes in [seed("seed-request"), b"XXXX\x04\x00".to_vec()] {
        assert!(matches!(
            peek_header(&bytes),
            Err(Error::Message(m)) if m.kind().is_none() && *m.problem() == Problem::WrongMagic
        ));
    }
    // A header that breaks a rule is refused by the peek too.
    let mut w = wire::EncryptedImage::from(decoded::<EncryptedImage>("seed-image"));
    w.header.modulus_bits = 4096;
    let bytes = EncryptedImage::encode_wire(&w).unwrap();
    assert!(matches!(
        peek_header(&bytes),
        Err(Error::Message(m)) if *m.problem() == Problem::ModulusBits(4096)
    ));
}
