//! One handcrafted input per error variant; truncation at every offset and
//! every single bit flip of a small file give errors, never panics.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::{keys, write_volume};
use crypt3d_format::{
    Error, Header, Layout, Limits, PREAMBLE_BYTES, VolumeView, VolumeWriter, parse_header,
};

fn small_file(shared: bool) -> (Vec<u8>, Header) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.3dcv");
    let h = write_volume(&path, [2, 1, 1], 1, shared);
    (std::fs::read(&path).unwrap(), h)
}

fn header_len(b: &[u8]) -> usize {
    u32::from_le_bytes([b[12], b[13], b[14], b[15]]) as usize
}

/// Recomputes the header checksum after a handcrafted edit.
fn reseal(b: &mut [u8]) {
    let end = PREAMBLE_BYTES + header_len(b);
    let crc = crc32fast::hash(&b[..end]);
    b[end..end + 4].copy_from_slice(&crc.to_le_bytes());
}

fn parse(b: &[u8]) -> Error {
    VolumeView::parse(b, &Limits::SMALL).unwrap_err()
}

#[test]
fn truncated() {
    let (b, _) = small_file(true);
    assert!(matches!(
        parse(&b[..10]),
        Error::Truncated {
            what: "preamble",
            ..
        }
    ));
    assert!(matches!(
        parse(&b[..100]),
        Error::Truncated { what: "header", .. }
    ));
}

#[test]
fn bad_magic() {
    let (mut b, _) = small_file(true);
    b[0] = b'X';
    assert!(matches!(parse(&b), Error::BadMagic { .. }));
}

#[test]
fn unsupported_version() {
    let (mut b, _) = small_file(true);
    b[8] = 2;
    let e = parse(&b);
    assert!(matches!(
        e,
        Error::UnsupportedVersion {
            major: 2,
            minor: 1,
            supported: 1
        }
    ));
    assert!(e.to_string().contains("unsupported format version 2.1"));
}

#[test]
fn header_too_large() {
    let (mut b, _) = small_file(true);
    b[12..16].copy_from_slice(&(1u32 << 20).to_le_bytes());
    assert!(matches!(
        parse(&b),
        Error::HeaderTooLarge {
            found: 1048576,
            limit: 65536
        }
    ));
}

#[test]
fn header_checksum() {
    let (mut b, _) = small_file(true);
    b[PREAMBLE_BYTES] ^= 1;
    assert!(matches!(parse(&b), Error::HeaderChecksum { .. }));
}

#[test]
fn invalid_field() {
    let (mut b, _) = small_file(true);
    b[PREAMBLE_BYTES + 24] = 7; // layout byte
    reseal(&mut b);
    assert!(matches!(
        parse(&b),
        Error::InvalidField {
            field: "layout",
            ..
        }
    ));
    let (mut b, _) = small_file(true);
    b[PREAMBLE_BYTES..PREAMBLE_BYTES + 4].copy_from_slice(&0u32.to_le_bytes()); // nx = 0
    reseal(&mut b);
    assert!(matches!(
        parse(&b),
        Error::InvalidField { field: "dims", .. }
    ));
    let (mut b, _) = small_file(true);
    b[PREAMBLE_BYTES + 12..PREAMBLE_BYTES + 16].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut b);
    assert!(matches!(
        parse(&b),
        Error::InvalidField {
            field: "spacing",
            ..
        }
    ));
}

#[test]
fn trailing_header_bytes() {
    let (b, h) = small_file(true);
    // Rebuild a file whose header body has two extra bytes.
    let body_len = header_len(&b);
    let mut out = b[..PREAMBLE_BYTES + body_len].to_vec();
    out.extend_from_slice(&[0, 0]);
    out[12..16].copy_from_slice(&((body_len + 2) as u32).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    reseal(&mut out);
    out.extend_from_slice(&b[PREAMBLE_BYTES + body_len + 4..]);
    assert!(matches!(
        parse(&out),
        Error::TrailingHeaderBytes { count: 2 }
    ));
    // A later minor version may append fields: the same bytes are accepted.
    out[10] = 2;
    reseal(&mut out);
    let v = VolumeView::parse(&out, &Limits::SMALL).unwrap();
    assert_eq!(v.header().dims, h.dims);
}

#[test]
fn too_many_voxels_and_file_too_large() {
    let (mut b, _) = small_file(true);
    for (i, d) in [65536u32, 65536, 65536].iter().enumerate() {
        b[PREAMBLE_BYTES + 4 * i..PREAMBLE_BYTES + 4 * i + 4].copy_from_slice(&d.to_le_bytes());
    }
    reseal(&mut b);
    assert!(matches!(
        parse(&b),
        Error::TooManyVoxels {
            voxels: 281474976710656,
            ..
        }
    ));
    // Voxel count within the limit, file size beyond it.
    let (mut b, _) = small_file(true);
    b[PREAMBLE_BYTES..PREAMBLE_BYTES + 4].copy_from_slice(&65536u32.to_le_bytes());
    reseal(&mut b);
    let tight = Limits {
        max_file_bytes: 1 << 20,
        ..Limits::SMALL
    };
    assert!(matches!(
        VolumeView::parse(&b, &tight),
        Err(Error::FileTooLarge {
            size: 33_555_136..,
            limit: 1_048_576
        })
    ));
    // A whole buffer beyond the file limit is refused before parsing.
    let big = vec![0u8; (Limits::SMALL.max_file_bytes + 1) as usize];
    assert!(matches!(parse(&big), Error::FileTooLarge { .. }));
}

#[test]
fn length_mismatch() {
    let (mut b, _) = small_file(true);
    b.push(0);
    assert!(matches!(parse(&b), Error::LengthMismatch { .. }));
    b.truncate(b.len() - 2);
    assert!(matches!(parse(&b), Error::LengthMismatch { .. }));
}

#[test]
fn chunk_checksum() {
    let (mut b, _) = small_file(true);
    let n = b.len();
    b[n - 10] ^= 0x40;
    let v = VolumeView::parse(&b, &Limits::SMALL).unwrap();
    assert!(matches!(
        v.verify(),
        Err(Error::ChunkChecksum { chunk: 1, .. })
    ));
}

#[test]
fn record_size_voxel_count_and_crash_safety() {
    let dir = tempfile::tempdir().unwrap();
    let (_, h) = small_file(true);
    let path = dir.path().join("x.3dcv");
    std::fs::write(&path, b"previous contents").unwrap();
    let mut w = VolumeWriter::create(&path, &h).unwrap();
    assert!(matches!(
        w.write_record(&[0u8; 3]),
        Err(Error::RecordSize {
            expected: 512,
            found: 3
        })
    ));
    w.write_record(&vec![1u8; 512]).unwrap();
    let e = w.finish().unwrap_err();
    assert!(matches!(
        e,
        Error::VoxelCount {
            expected: 2,
            written: 1
        }
    ));
    // The failed writer left the old file intact and no temporary file.
    assert_eq!(std::fs::read(&path).unwrap(), b"previous contents");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // Too many records.
    let mut w = VolumeWriter::create(&path, &h).unwrap();
    for _ in 0..2 {
        w.write_record(&vec![1u8; 512]).unwrap();
    }
    assert!(matches!(
        w.write_record(&vec![1u8; 512]),
        Err(Error::VoxelCount { .. })
    ));
    drop(w);
    assert_eq!(std::fs::read(&path).unwrap(), b"previous contents");
}

#[test]
fn io() {
    let (_, h) = small_file(true);
    let e =
        VolumeWriter::create(std::path::Path::new("/nonexistent-dir/x/y.3dcv"), &h).unwrap_err();
    assert!(matches!(e, Error::Io(_)));
}

#[test]
fn out_of_bounds() {
    let (b, _) = small_file(true);
    let v = VolumeView::parse(&b, &Limits::SMALL).unwrap();
    assert!(matches!(
        v.record(2),
        Err(Error::OutOfBounds {
            index: 2,
            voxels: 2
        })
    ));
    assert!(matches!(v.chunk(2), Err(Error::OutOfBounds { .. })));
}

#[test]
fn modulus_mismatch_key_mismatch_wrong_kind() {
    let (b, _) = small_file(false);
    let v = VolumeView::parse(&b, &Limits::SMALL).unwrap();
    assert!(matches!(
        v.header().params_bundle::<32, 64>(),
        Err(Error::ModulusMismatch {
            file_bits: 1024,
            expected_bits: 2048
        })
    ));
    let pb = v.header().params_bundle::<16, 32>().unwrap();
    let k = keys();
    v.header()
        .check_keys(
            &pb,
            [k.user.colour.fingerprint(), k.user.opacity.fingerprint()],
        )
        .unwrap();
    let e = v
        .header()
        .check_keys(
            &pb,
            [k.user.opacity.fingerprint(), k.user.opacity.fingerprint()],
        )
        .unwrap_err();
    assert!(matches!(e, Error::KeyMismatch { instance: "colour" }));
    assert!(e.to_string().contains("wrong key for this volume"));
    assert_eq!(v.header().layout, Layout::PerVoxelE1);
    assert!(matches!(
        v.header().shared_e1(&pb),
        Err(Error::WrongKind { .. })
    ));
}

#[test]
fn crypto_invalid_ciphertext() {
    let (mut b, _) = small_file(true);
    // Zero out voxel 0's colour e2 and fix its chunk checksum: the record is
    // well-formed bytes but not a ciphertext.
    let v = VolumeView::parse(&b, &Limits::SMALL).unwrap();
    let off = v.geometry().payload_offset as usize;
    b[off..off + 256].fill(0);
    let crc = crc32fast::hash(&b[off..off + 512]);
    b[off + 512..off + 516].copy_from_slice(&crc.to_le_bytes());
    let v = VolumeView::parse(&b, &Limits::SMALL).unwrap();
    v.verify().unwrap();
    let pb = v.header().params_bundle::<16, 32>().unwrap();
    let e = v.voxel(&pb, 0).unwrap_err();
    assert!(matches!(
        e,
        Error::Crypto {
            source: crypt3d_core::Error::ElementOutOfRange,
            ..
        }
    ));
    assert_eq!(
        e.to_string(),
        "invalid ciphertext data at voxel 0: ciphertext element is not in [1, n^2)"
    );
}

/// Parse, verify and decode every voxel; any failure is an `Err`.
fn full_check(b: &[u8]) -> Result<(), Error> {
    let v = VolumeView::parse(b, &Limits::SMALL)?;
    v.verify()?;
    let pb = v.header().params_bundle::<16, 32>()?;
    if v.header().layout == Layout::SharedE1 {
        v.header().shared_e1(&pb)?;
    }
    for i in 0..v.geometry().voxels {
        v.voxel(&pb, i)?;
    }
    Ok(())
}

#[test]
fn every_truncation_and_every_bit_flip_is_an_error() {
    for shared in [true, false] {
        let (b, _) = small_file(shared);
        full_check(&b).unwrap();
        for len in 0..b.len() {
            assert!(
                full_check(&b[..len]).is_err(),
                "truncation to {len} accepted"
            );
            assert!(parse_header(&b[..len.min(200)], &Limits::SMALL).is_err() || len >= 200);
        }
        let mut m = b.clone();
        for byte in 0..b.len() {
            for bit in 0..8 {
                m[byte] ^= 1 << bit;
                assert!(
                    full_check(&m).is_err(),
                    "flip of bit {bit} of byte {byte} accepted"
                );
                m[byte] ^= 1 << bit;
            }
        }
    }
}

#[test]
fn incomplete() {
    let (mut b, _) = small_file(true);
    b[..8].copy_from_slice(&crypt3d_format::PENDING_MAGIC);
    let e = parse(&b);
    assert!(matches!(e, Error::Incomplete), "{e}");
    assert!(e.to_string().contains("never finished"));
}

/// Byte 31, reserved (zero) in 1.0, is the exponent profile from 1.1: a
/// 1.0 file reads as the full profile, a 1.0 file with a non-zero byte and
/// an unknown code in any version are refused.
#[test]
fn the_profile_byte_is_checked_by_version() {
    let (mut b, h) = small_file(true);
    assert_eq!(h.profile, crypt3d_core::Profile::Full);
    let at = PREAMBLE_BYTES + 31;
    for (minor, code, ok) in [
        (0u8, 0u8, Some(crypt3d_core::Profile::Full)),
        (0, 1, None),
        (1, 1, Some(crypt3d_core::Profile::Half)),
        (1, 2, Some(crypt3d_core::Profile::Short)),
        (1, 3, None),
        (2, 9, None),
    ] {
        b[10] = minor;
        b[at] = code;
        reseal(&mut b);
        match ok {
            Some(p) => {
                assert_eq!(
                    VolumeView::parse(&b, &Limits::SMALL)
                        .unwrap()
                        .header()
                        .profile,
                    p
                )
            }
            None => assert!(
                matches!(
                    parse(&b),
                    Error::InvalidField {
                        field: "profile",
                        ..
                    }
                ),
                "minor {minor}, code {code}"
            ),
        }
    }
}

/// A 10-voxel file in chunks of 3 (checksums after voxels 3, 6, 9 and 10)
/// written in `dir`: its header, bytes and records.
fn ten_records(dir: &std::path::Path) -> (Header, Vec<u8>, Vec<u8>) {
    let src = dir.join("src.3dcv");
    let h = write_volume(&src, [10, 1, 1], 3, true);
    let bytes = std::fs::read(&src).unwrap();
    let view = VolumeView::parse(&bytes, &Limits::SMALL).unwrap();
    let records = (0..10)
        .flat_map(|i| view.record(i).unwrap().to_vec())
        .collect();
    (h, bytes, records)
}

/// `write_records` over spans that start, end and straddle chunk
/// boundaries writes the same file as `write_record` per record, and
/// refuses partial records and records past the volume's end.
#[test]
fn write_records_matches_write_record() {
    let dir = tempfile::tempdir().unwrap();
    let (h, bytes, records) = ten_records(dir.path());
    let rb = h.record_bytes();
    for spans in [
        vec![10],
        vec![4, 1, 5],
        vec![3, 3, 3, 1],
        vec![2, 2, 2, 2, 2],
        vec![0, 7, 3],
    ] {
        let dst = dir.path().join("dst.3dcv");
        let mut w = VolumeWriter::create(&dst, &h).unwrap();
        let mut at = 0;
        for s in spans {
            w.write_records(&records[at * rb..(at + s) * rb]).unwrap();
            at += s;
        }
        w.finish().unwrap();
        assert_eq!(std::fs::read(&dst).unwrap(), bytes);
    }
    let dst = dir.path().join("bad.3dcv");
    let mut w = VolumeWriter::create(&dst, &h).unwrap();
    assert!(matches!(
        w.write_records(&records[..rb + 1]),
        Err(Error::RecordSize { expected, found: 1 }) if expected == rb
    ));
    w.write_records(&records[..9 * rb]).unwrap();
    assert!(matches!(
        w.write_records(&records[..2 * rb]),
        Err(Error::VoxelCount {
            expected: 10,
            written: 11
        })
    ));
}

/// The background writer writes the file `VolumeWriter` writes, reports a
/// write error (records past the end) at a later call or at `finish`, and
/// dropped unfinished leaves no temporary file and the old file intact.
#[test]
fn background_writer_matches_and_cleans_up() {
    use crypt3d_format::BackgroundWriter;
    let dir = tempfile::tempdir().unwrap();
    let (h, bytes, records) = ten_records(dir.path());
    let rb = h.record_bytes();
    let dst = dir.path().join("dst.3dcv");
    let mut w = BackgroundWriter::new(VolumeWriter::create(&dst, &h).unwrap());
    for span in records.chunks(4 * rb) {
        let mut buf = w.buffer();
        buf.extend_from_slice(span);
        w.write_records(buf).unwrap();
    }
    w.finish().unwrap();
    assert_eq!(std::fs::read(&dst).unwrap(), bytes);

    std::fs::write(&dst, b"previous").unwrap();
    let mut w = BackgroundWriter::new(VolumeWriter::create(&dst, &h).unwrap());
    w.write_records(records.clone()).unwrap();
    // One record too many: refused by the thread, reported by a later call.
    let later = w
        .write_records(records[..rb].to_vec())
        .and_then(|()| w.write_records(records[..rb].to_vec()))
        .and_then(|()| w.finish());
    assert!(matches!(later, Err(Error::VoxelCount { .. })), "{later:?}");
    assert_eq!(std::fs::read(&dst).unwrap(), b"previous");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);

    let mut w = BackgroundWriter::new(VolumeWriter::create(&dst, &h).unwrap());
    w.write_records(records[..5 * rb].to_vec()).unwrap();
    drop(w);
    assert_eq!(std::fs::read(&dst).unwrap(), b"previous");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

/// Every header field FORMAT.md §3 bounds, set just outside its range in
/// an otherwise valid file (checksum recomputed): refused, naming the
/// field. The writer refuses the same headers.
#[test]
fn every_header_field_range_is_enforced() {
    let at = |off: usize| PREAMBLE_BYTES + off;
    let cases: [(&str, usize, &[u8]); 15] = [
        ("stage", at(25), &[2]),
        ("modulus_bits", at(26), &1536u16.to_le_bytes()),
        ("weight_bits", at(28), &[0]),
        ("weight_bits", at(28), &[17]),
        ("transmittance_bits", at(29), &[0]),
        ("transmittance_bits", at(29), &[33]),
        ("slot_bits", at(30), &[7]),
        ("slot_bits", at(30), &[65]),
        ("profile", at(31), &[3]),
        ("max_samples", at(32), &0u32.to_le_bytes()),
        ("max_samples", at(32), &65_537u32.to_le_bytes()),
        ("chunk_voxels", at(36), &0u32.to_le_bytes()),
        ("chunk_voxels", at(36), &((1u32 << 24) + 1).to_le_bytes()),
        ("owner", at(40), &257u16.to_le_bytes()),
        ("layout", at(24), &[2]),
    ];
    for (field, off, bytes) in cases {
        let (mut b, _) = small_file(true);
        b[off..off + bytes.len()].copy_from_slice(bytes);
        reseal(&mut b);
        match parse(&b) {
            Error::InvalidField { field: f, .. } => assert_eq!(f, field, "{bytes:?} at {off}"),
            e => panic!("{field} {bytes:?}: {e}"),
        }
    }
    // The metadata count, after the owner, the params and the shared e1.
    let (mut b, h) = small_file(true);
    let off = at(42 + h.owner.len() + 2 * h.params_bytes() + 2 * h.element_bytes());
    b[off..off + 2].copy_from_slice(&1025u16.to_le_bytes());
    reseal(&mut b);
    assert!(matches!(
        parse(&b),
        Error::InvalidField {
            field: "metadata",
            ..
        }
    ));
    // The writer refuses what the reader would.
    let (_, h) = small_file(true);
    for bad in [
        Header {
            max_samples: 0,
            ..h.clone()
        },
        Header {
            slot_bits: 65,
            ..h.clone()
        },
        Header {
            owner: "o".repeat(257),
            ..h.clone()
        },
        Header {
            metadata: vec![(String::new(), String::new()); 1025],
            ..h.clone()
        },
    ] {
        assert!(matches!(bad.encode_body(), Err(Error::InvalidField { .. })));
    }
}

/// FORMAT.md §3's params rules, checked before the params are used: `n`
/// odd, `1 < g < n²`.
#[test]
fn params_are_checked_before_use() {
    let (b, h) = small_file(true);
    let params = at_params(&h);
    // n even (its lowest byte comes first).
    let mut even = b.clone();
    even[params] &= 0xfe;
    reseal(&mut even);
    // g = 1.
    let mut one = b.clone();
    let g = params + h.params_bytes() / 3;
    one[g..params + h.params_bytes()].fill(0);
    one[g] = 1;
    reseal(&mut one);
    for bad in [even, one] {
        let v = VolumeView::parse(&bad, &Limits::SMALL).unwrap();
        assert!(
            matches!(
                v.header().params_bundle::<16, 32>(),
                Err(Error::Crypto { .. })
            ),
            "bad params were accepted"
        );
    }
}

fn at_params(h: &Header) -> usize {
    PREAMBLE_BYTES + 42 + h.owner.len()
}
