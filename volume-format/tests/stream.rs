//! Reading a volume as a stream: the records and refusals of the
//! whole-file reader, at every cut and for bytes after the end, with the
//! header's limits enforced before the payload is read.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::write_volume;
use crypt3d_format::{ChunkReader, Error, Limits, VolumeStream, VolumeView};

fn file(dims: [u32; 3], chunk: u32, shared: bool) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.3dcv");
    write_volume(&path, dims, chunk, shared);
    std::fs::read(&path).unwrap()
}

fn all_chunks(s: &mut impl ChunkReader) -> Result<Vec<u8>, Error> {
    let mut out = Vec::new();
    while let Some(c) = s.next_chunk()? {
        out.extend_from_slice(c);
    }
    Ok(out)
}

#[test]
fn same_records_as_the_view() {
    for shared in [true, false] {
        let b = file([3, 2, 2], 5, shared);
        let view = VolumeView::parse(&b, &Limits::DEFAULT).unwrap();
        let from_view = all_chunks(&mut view.chunk_reader()).unwrap();
        let mut s = VolumeStream::open(&b[..], &Limits::DEFAULT).unwrap();
        assert_eq!(s.header(), view.header());
        assert_eq!(s.geometry(), view.geometry());
        assert_eq!(all_chunks(&mut s).unwrap(), from_view);
        assert_eq!(s.bytes_read(), b.len() as u64);
        // Ended: it stays ended.
        assert!(s.next_chunk().unwrap().is_none());
    }
}

#[test]
fn every_cut_is_refused() {
    let b = file([2, 2, 1], 3, true);
    for cut in 0..b.len() {
        let r = VolumeStream::open(&b[..cut], &Limits::DEFAULT).and_then(|mut s| s.verify());
        let e = r.expect_err("a strict prefix must be refused");
        assert!(
            matches!(
                e,
                Error::Truncated { .. } | Error::LengthMismatch { .. } | Error::Io(_)
            ),
            "cut at {cut}: {e}"
        );
    }
}

#[test]
fn trailing_bytes_and_corruption_are_refused() {
    let mut b = file([2, 1, 1], 1, false);
    b.push(0);
    let mut s = VolumeStream::open(&b[..], &Limits::DEFAULT).unwrap();
    let e = s.verify().unwrap_err();
    assert!(matches!(e, Error::LengthMismatch { .. }), "{e}");
    // A refusal is final.
    assert!(s.next_chunk().is_err());
    b.pop();
    let n = b.len();
    b[n - 10] ^= 0x40;
    let e = VolumeStream::open(&b[..], &Limits::DEFAULT)
        .unwrap()
        .verify()
        .unwrap_err();
    assert!(matches!(e, Error::ChunkChecksum { chunk: 1, .. }), "{e}");
}

#[test]
fn limits_hold_before_the_payload() {
    let b = file([4, 4, 4], 8, true);
    let tight = Limits {
        max_voxels: 63,
        ..Limits::DEFAULT
    };
    // Only the header is given: the limit is checked on it alone.
    let view = VolumeView::parse(&b, &Limits::DEFAULT).unwrap();
    let head = &b[..view.geometry().payload_offset as usize];
    assert!(matches!(
        VolumeStream::open(head, &tight).unwrap_err(),
        Error::TooManyVoxels { voxels: 64, .. }
    ));
    let small_file = Limits {
        max_file_bytes: b.len() as u64 - 1,
        ..Limits::DEFAULT
    };
    assert!(matches!(
        VolumeStream::open(head, &small_file).unwrap_err(),
        Error::FileTooLarge { .. }
    ));
}
