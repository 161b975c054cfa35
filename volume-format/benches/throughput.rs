//! Write and read throughput of shared-e1 volume files at 1024-bit n.
//!
//! `cargo bench -p crypt3d-format --bench throughput`
//!
//! Records are encrypted once up front, so these numbers are the format's
//! own cost (checksums, buffering, I/O). The end-to-end 128³ write with
//! encryption, and peak memory across sizes, are measured by
//! `cargo run --release -p crypt3d-format --example scaling`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use crypt3d_core::{FixedPoint, Packing, PrimeKind, SharedEncryptor, crypto_bigint::Uint, n1024};
use crypt3d_format::{Header, Limits, Stage, VolumeView, VolumeWriter, VoxelCiphertexts};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (params, master) = n1024::ParamsBundle::generate_with_masters(
        &mut rng,
        PrimeKind::Plain,
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    let (user, _server): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let sc = SharedEncryptor::new(&params.colour, &user.colour, &mut rng).unwrap();
    let so = SharedEncryptor::new(&params.opacity, &user.opacity, &mut rng).unwrap();
    let side = 64u32;
    let n = u64::from(side).pow(3);
    let header = Header::for_volume(
        [side; 3],
        [1.0; 3],
        Stage::UserEncrypted,
        "bench",
        &params,
        Some([*sc.e1(), *so.e1()]),
        &FixedPoint::DEFAULT,
        &Packing::new(64).unwrap(),
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    // 256 distinct records, reused: the format does not care about content.
    let records: Vec<Vec<u8>> = (0..256u64)
        .map(|i| {
            let mut r = vec![0u8; header.record_bytes()];
            VoxelCiphertexts::Shared {
                colour: sc.encrypt_e2(&Uint::from_u64(i)).unwrap(),
                opacity: so.encrypt_e2(&Uint::from_u64(i)).unwrap(),
            }
            .write_record(&mut r)
            .unwrap();
            r
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.3dcv");
    let bytes = header.record_bytes() as u64 * n;

    let mut g = c.benchmark_group("format 64^3 shared-e1 n1024");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .throughput(Throughput::Bytes(bytes));
    g.bench_function("write (fsync + rename)", |b| {
        b.iter(|| {
            let mut w = VolumeWriter::create(&path, &header).unwrap();
            for i in 0..n {
                w.write_record(&records[(i % 256) as usize]).unwrap();
            }
            w.finish().unwrap();
        })
    });
    let data = std::fs::read(&path).unwrap();
    g.bench_function("parse + verify checksums", |b| {
        b.iter(|| {
            let v = VolumeView::parse(&data, &Limits::DEFAULT).unwrap();
            v.verify().unwrap();
        })
    });
    let pb = header.params_bundle::<16, 32>().unwrap();
    g.throughput(Throughput::Elements(1));
    g.bench_function("random voxel access + validation", |b| {
        let v = VolumeView::parse(&data, &Limits::DEFAULT).unwrap();
        let mut i = 0u64;
        b.iter(|| {
            i = (i + 7919) % n;
            v.voxel(&pb, i).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
