//! End-to-end shared-e1 write (encryption included) of growing volumes at
//! 1024-bit n, with peak memory after each: memory must stay flat.
//!
//! `cargo run --release -p crypt3d-format --example scaling -- [max-side]`
//! (default 128: writes 32³, 64³ and 128³ into a temporary directory).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use crypt3d_core::{FixedPoint, Packing, PrimeKind, SharedEncryptor, crypto_bigint::Uint, n1024};
use crypt3d_format::{Header, Limits, Stage, VolumeView, VolumeWriter, VoxelCiphertexts};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

/// Peak resident set size of this process so far (Linux), in MiB.
fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn main() {
    let max: u32 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(128);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (params, master) = n1024::ParamsBundle::generate_with_masters(
        &mut rng,
        PrimeKind::Plain,
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    let (user, _): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let packing = Packing::new(64).unwrap();
    let dir = std::env::temp_dir().join(format!("crypt3d-scaling-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Phase 1: all writes, peak memory after each (VmHWM only grows, so
    // reads come after every write).
    println!("side  voxels     file MiB  encrypt+write s  MB/s   peak RSS MiB");
    let mut written = Vec::new();
    let mut side = 32;
    while side <= max {
        let sc = SharedEncryptor::new(&params.colour, &user.colour, &mut rng).unwrap();
        let so = SharedEncryptor::new(&params.opacity, &user.opacity, &mut rng).unwrap();
        let header = Header::for_volume(
            [side; 3],
            [1.0; 3],
            Stage::UserEncrypted,
            "bench",
            &params,
            Some([*sc.e1(), *so.e1()]),
            &FixedPoint::DEFAULT,
            &packing,
            crypt3d_core::Profile::Full,
        )
        .unwrap();
        let path = dir.join(format!("v{side}.3dcv"));
        let n = u64::from(side).pow(3);
        let t = Instant::now();
        let mut w = VolumeWriter::create(&path, &header).unwrap();
        let mut rec = vec![0u8; header.record_bytes()];
        for i in 0..n {
            let pc: n1024::Plaintext = packing.pack([i % 256, (i / 256) % 256, 7]).unwrap();
            VoxelCiphertexts::Shared {
                colour: sc.encrypt_e2(&pc).unwrap(),
                opacity: so.encrypt_e2(&Uint::from_u64(i % 256)).unwrap(),
            }
            .write_record(&mut rec)
            .unwrap();
            w.write_record(&rec).unwrap();
        }
        w.finish().unwrap();
        let wt = t.elapsed().as_secs_f64();
        let size = std::fs::metadata(&path).unwrap().len() as f64;
        println!(
            "{side:4}  {n:9}  {:9.1}  {wt:15.2}  {:5.0}  {:.1}",
            size / 1048576.0,
            size / wt / 1e6,
            peak_rss_mib().unwrap_or(f64::NAN),
        );
        written.push((side, path, size));
        side *= 2;
    }
    // Phase 2: parse + verify each file from a buffer (the cli maps files
    // instead; this example reads them to stay free of unsafe code).
    println!("side  read+parse+verify s  MB/s");
    for (side, path, size) in written {
        let t = Instant::now();
        let data = std::fs::read(&path).unwrap();
        let v = VolumeView::parse(&data, &Limits::DEFAULT).unwrap();
        v.verify().unwrap();
        let rt = t.elapsed().as_secs_f64();
        println!("{side:4}  {rt:19.2}  {:5.0}", size / rt / 1e6);
        drop(data);
        std::fs::remove_file(&path).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
}
