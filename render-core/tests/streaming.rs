//! Streamed partial renders: the writer produces the whole-message bytes,
//! the reader accepts exactly them in any batch size, and every malformed
//! stream is refused with an error (never a panic).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crypt3d_core::FixedPoint;
use crypt3d_render::{
    Error,
    messages::{
        ColourPredecryption, Field, Message, MessageLayout, PartialRender, PartialRenderHead,
        PartialRenderReader, PartialRenderWriter, Problem, wire,
    },
};

/// A synthetic shared-layout render at 1024 bits (the streams check sizes,
/// not group elements): four rays of 3, 0, 1 and 2 samples.
fn wire_render() -> wire::PartialRender {
    let header = wire::Header {
        user: "bob".into(),
        request_id: [7; 16],
        request_digest: [9; 32],
        modulus_bits: 1024,
        layout: MessageLayout::SharedE1,
        colour_predecryption: ColourPredecryption::PerSample,
        fixed: FixedPoint::DEFAULT,
        slot_bits: 64,
        width: 2,
        height: 2,
    };
    let head = wire::PartialRenderHead {
        header,
        params: [vec![1; 384], vec![2; 384]],
        sample_e1: [vec![3; 256], vec![4; 256]],
        ray_lengths: vec![3, 0, 1, 2],
    };
    // Two elements of 256 bytes per sample.
    let samples = (0..6 * 512).map(|i| (i % 251) as u8).collect();
    wire::PartialRender { head, samples }
}

fn render() -> PartialRender {
    PartialRender::try_from(wire_render()).unwrap()
}

/// The problem a decoding error names.
fn problem<T: std::fmt::Debug>(r: crypt3d_render::Result<T>) -> Problem {
    match r {
        Err(Error::Message(m)) => m.problem().clone(),
        other => panic!("expected a message error, got {other:?}"),
    }
}

fn write(pr: &PartialRender) -> Vec<u8> {
    let mut w = PartialRenderWriter::new(pr.head(), Vec::new()).unwrap();
    let per = pr.head().sample_bytes();
    let mut off = 0;
    for l in pr.head().ray_lengths() {
        w.write_ray(&pr.samples()[off..off + *l as usize * per])
            .unwrap();
        off += *l as usize * per;
    }
    w.finish().unwrap()
}

fn read(bytes: &[u8], batch: usize, head_limit: u64) -> crypt3d_render::Result<PartialRender> {
    let mut r = PartialRenderReader::new(bytes, head_limit)?;
    let head = r.head().clone();
    let (mut samples, mut buf) = (Vec::new(), Vec::new());
    while r.rays_left() > 0 {
        let n = r.read_rays(batch, &mut buf)?;
        assert!(n >= 1 && n <= batch);
        samples.extend_from_slice(&buf);
    }
    r.finish()?;
    PartialRender::new(head, samples)
}

#[test]
fn writer_matches_encode_and_reader_round_trips() {
    let pr = render();
    let bytes = write(&pr);
    assert_eq!(bytes, pr.encode().unwrap());
    for batch in 1..=5 {
        assert_eq!(read(&bytes, batch, 1 << 20).unwrap(), pr);
    }
}

#[test]
fn rays_placed_out_of_order_give_the_same_bytes() {
    let pr = render();
    let per = pr.head().sample_bytes();
    let ray = |slot: usize| {
        let start: usize = pr.head().ray_lengths()[..slot]
            .iter()
            .map(|l| *l as usize * per)
            .sum();
        &pr.samples()[start..start + pr.head().ray_lengths()[slot] as usize * per]
    };
    // After a few bytes of other content, in order 0 then the rest shuffled.
    let mut cursor = std::io::Cursor::new(b"xyz".to_vec());
    cursor.set_position(3);
    let mut w = PartialRenderWriter::new(pr.head(), cursor).unwrap();
    w.write_ray(ray(0)).unwrap();
    for slot in [3, 1, 2] {
        w.write_ray_at(slot, ray(slot)).unwrap();
    }
    // In-order writing after placement, a repeated slot, a slot too many.
    assert!(w.write_ray(ray(1)).is_err());
    assert!(w.write_ray_at(2, ray(2)).is_err());
    assert!(w.write_ray_at(4, &[]).is_err());
    let bytes = w.finish().unwrap().into_inner();
    assert_eq!(&bytes[..3], b"xyz");
    assert_eq!(&bytes[3..], &pr.encode().unwrap()[..]);
    // Stopping before every slot is written is refused.
    let mut w = PartialRenderWriter::new(pr.head(), std::io::Cursor::new(Vec::new())).unwrap();
    w.write_ray_at(3, ray(3)).unwrap();
    assert!(w.finish().is_err());
}

#[test]
fn writer_refuses_wrong_rays() {
    let pr = render();
    let per = pr.head().sample_bytes();
    let mut w = PartialRenderWriter::new(pr.head(), Vec::new()).unwrap();
    // Ray 0 has 3 samples, not 2.
    assert!(w.write_ray(&pr.samples()[..2 * per]).is_err());
    w.write_ray(&pr.samples()[..3 * per]).unwrap();
    // Stopping before the last ray is refused.
    assert!(w.finish().is_err());
    let mut w = PartialRenderWriter::new(pr.head(), Vec::new()).unwrap();
    for n in [3, 0, 1, 2] {
        w.write_ray(&pr.samples()[..n * per]).unwrap();
    }
    // A fifth ray is one too many.
    assert!(w.write_ray(&[]).is_err());
    // A head that disagrees with itself cannot even be built (so no writer
    // can be given one).
    let mut bad = wire_render().head;
    bad.ray_lengths.pop();
    assert_eq!(
        problem(PartialRenderHead::try_from(bad)),
        Problem::Length(Field::RayLengths)
    );
}

#[test]
fn reader_refuses_every_truncation_and_trailing_bytes() {
    let pr = render();
    let bytes = write(&pr);
    for cut in 0..bytes.len() {
        assert!(
            read(&bytes[..cut], 2, 1 << 20).is_err(),
            "truncated at {cut} of {}",
            bytes.len()
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(read(&longer, 2, 1 << 20).is_err());
    assert!(PartialRender::decode(&longer, 1 << 20).is_err());
}

#[test]
fn reader_refuses_bad_preambles_heads_and_lengths() {
    let pr = render();
    let bytes = write(&pr);
    let mut wrong_magic = bytes.clone();
    wrong_magic[0] = b'X';
    assert_eq!(problem(read(&wrong_magic, 1, 1 << 20)), Problem::WrongMagic);
    let mut wrong_version = bytes.clone();
    wrong_version[4] = 9;
    assert_eq!(
        problem(read(&wrong_version, 1, 1 << 20)),
        Problem::UnsupportedVersion(9)
    );
    // The head is about 0.8 KB: a smaller limit refuses it.
    assert!(matches!(
        problem(read(&bytes, 1, 100)),
        Problem::TooLarge { limit: 100, .. }
    ));
    // A head that disagrees with itself (more rays than pixels).
    let mut bad = wire_render();
    bad.head.ray_lengths.push(0);
    let enc = PartialRender::encode_wire(&bad).unwrap();
    assert_eq!(
        problem(read(&enc, 1, 1 << 20)),
        Problem::Length(Field::RayLengths)
    );
    assert_eq!(
        problem(PartialRender::decode(&enc, 1 << 20)),
        Problem::Length(Field::RayLengths)
    );
    // A sample length that disagrees with the ray lengths.
    let mut short = wire_render();
    short.samples.truncate(5 * 512);
    let enc = PartialRender::encode_wire(&short).unwrap();
    assert_eq!(
        problem(read(&enc, 1, 1 << 20)),
        Problem::Length(Field::Samples)
    );
    assert_eq!(
        problem(PartialRender::decode(&enc, 1 << 20)),
        Problem::Length(Field::Samples)
    );
    // A ray above max_samples.
    let mut long = wire_render();
    long.head.header.fixed.max_samples = 2;
    let enc = PartialRender::encode_wire(&long).unwrap();
    assert_eq!(
        problem(PartialRender::decode(&enc, 1 << 20)),
        Problem::RayTooLong { length: 3, max: 2 }
    );
}

#[test]
fn the_validated_encoding_is_the_wire_encoding() {
    let pr = render();
    let w = wire::PartialRender::from(pr.clone());
    assert_eq!(w, wire_render());
    assert_eq!(
        PartialRender::encode_wire(&w).unwrap(),
        pr.encode().unwrap()
    );
}
