//! Entry points of the fuzz targets (`fuzz/`), shared with the tests that
//! replay committed regressions. Each returns normally on every input; a
//! panic is a bug. Not a stable API.

use crate::{
    ChunkReader, Header, Layout, Limits, Stage, VolumeEncoder, VolumeStream, VolumeView,
    parse_header,
};

/// Header parsing under small limits; a header that parses re-encodes and
/// parses back to itself.
pub fn header(data: &[u8]) {
    if let Ok((pre, h)) = parse_header(data, &Limits::SMALL)
        && pre.minor == crate::MINOR
    {
        let again = h.encode().expect("a parsed header re-encodes");
        let (_, h2) = parse_header(&again, &Limits::SMALL).expect("re-encoded header parses");
        assert_eq!(h, h2);
    }
}

/// Whole-file open, verify and typed access under small limits; reading
/// the same bytes as a stream accepts exactly what the whole-file reader
/// accepts, with the same records.
pub fn open_verify(data: &[u8]) {
    let streamed = streamed_records(data);
    let Ok(view) = VolumeView::parse(data, &Limits::SMALL) else {
        assert!(
            streamed.is_none(),
            "the stream accepts what the view refuses"
        );
        return;
    };
    if view.verify().is_err() {
        assert!(streamed.is_none(), "the stream accepts what verify refuses");
        return;
    }
    let records: Vec<u8> = view.records().flatten().flatten().copied().collect();
    assert_eq!(
        streamed.as_deref(),
        Some(&records[..]),
        "stream and view disagree"
    );
    let g = *view.geometry();
    let _ = view.record(g.voxels.saturating_sub(1));
    let _ = view.record(g.voxels);
    macro_rules! typed {
        ($h:literal, $l:literal) => {{
            let Ok(pb) = view.header().params_bundle::<$h, $l>() else {
                return;
            };
            if view.header().layout == Layout::SharedE1 {
                let _ = view.header().shared_e1(&pb);
            }
            // Validation costs a gcd per element: a few voxels suffice.
            for i in 0..g.voxels.min(8) {
                let _ = view.voxel(&pb, i);
            }
        }};
    }
    match view.header().modulus_bits {
        1024 => typed!(16, 32),
        2048 => typed!(32, 64),
        3072 => typed!(48, 96),
        // The header parser refuses any other size.
        _ => {}
    }
}

/// Every record of `data` read as a stream (in small pieces), or `None`
/// if the stream is refused.
fn streamed_records(data: &[u8]) -> Option<Vec<u8>> {
    struct Trickle<'a>(&'a [u8]);
    impl std::io::Read for Trickle<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.0.len()).min(7);
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }
    let mut s = VolumeStream::open(Trickle(data), &Limits::SMALL).ok()?;
    let mut out = Vec::new();
    loop {
        match s.next_chunk() {
            Ok(Some(c)) => out.extend_from_slice(c),
            Ok(None) => return Some(out),
            Err(_) => return None,
        }
    }
}

/// Structured round trip: a header and records derived from `data` are
/// encoded, parsed back, and must come back identical.
pub fn roundtrip(data: &[u8]) {
    let mut it = data.iter().copied();
    let mut next = || it.next().unwrap_or(0);
    let dims = [
        1 + u32::from(next() % 4),
        1 + u32::from(next() % 3),
        1 + u32::from(next() % 2),
    ];
    let layout = if next() & 1 == 0 {
        Layout::SharedE1
    } else {
        Layout::PerVoxelE1
    };
    let stage = if next() & 1 == 0 {
        Stage::UserEncrypted
    } else {
        Stage::ServerEncrypted
    };
    let modulus_bits = 1024;
    let eb = 256;
    let owner_len = usize::from(next() % 8);
    let owner: String = (0..owner_len)
        .map(|_| char::from(b'a' + next() % 26))
        .collect();
    let meta = usize::from(next() % 3);
    let metadata = (0..meta)
        .map(|i| (format!("k{i}"), "v".repeat(usize::from(next() % 5))))
        .collect();
    let fill = next();
    let header = Header {
        dims,
        spacing: [f32::from(1 + next() % 8) / 4.0, 1.0, 2.0],
        layout,
        stage,
        owner,
        modulus_bits,
        weight_bits: 1 + next() % 16,
        transmittance_bits: 1 + next() % 32,
        slot_bits: 8 + next() % 57,
        profile: crypt3d_core::Profile::from_code(next() % 3).unwrap_or_default(),
        max_samples: 1 + u32::from(next()),
        chunk_voxels: 1 + u32::from(next() % 7),
        params: [vec![fill; 384], vec![fill ^ 1; 384]],
        shared_e1: match layout {
            Layout::SharedE1 => Some([vec![fill; eb], vec![!fill; eb]]),
            Layout::PerVoxelE1 => None,
        },
        metadata,
    };
    let mut enc = VolumeEncoder::new(Vec::new(), &header).expect("valid header encodes");
    let n = enc.geometry().voxels;
    let rb = enc.geometry().record_bytes as usize;
    let mut records = Vec::new();
    for i in 0..n {
        let b = next().wrapping_add(i as u8);
        let rec = vec![b; rb];
        enc.write_record(&rec).expect("record of the right size");
        records.push(rec);
    }
    let bytes = enc.finish().expect("all records written");
    let view = VolumeView::parse(&bytes, &Limits::SMALL).expect("own output parses");
    view.verify().expect("own output verifies");
    assert_eq!(*view.header(), header);
    for (i, r) in records.iter().enumerate() {
        assert_eq!(view.record(i as u64).expect("in range"), &r[..]);
    }
    // Any strict prefix of the file is refused.
    let cut = usize::from(next()) * bytes.len() / 256;
    assert!(VolumeView::parse(&bytes[..cut], &Limits::SMALL).is_err());
}
