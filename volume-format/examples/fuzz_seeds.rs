//! Writes the fuzz seed corpora from real small files.
//!
//! `cargo run -p crypt3d-format --example fuzz_seeds -- fuzz/corpus`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crypt3d_core::{FixedPoint, Packing, PrimeKind, SharedEncryptor, crypto_bigint::Uint, n1024};
use crypt3d_format::{Header, Stage, VolumeEncoder, VoxelCiphertexts, parse_preamble};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus".into());
    let out = Path::new(&out);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (params, master) = n1024::ParamsBundle::generate_with_masters(
        &mut rng,
        PrimeKind::Plain,
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    let (user, _): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let packing = Packing::new(64).unwrap();
    for (name, shared, dims, chunk) in [
        ("shared-2x1x1", true, [2, 1, 1], 1),
        ("pervoxel-2x1x1", false, [2, 1, 1], 1),
        ("shared-3x2x1", true, [3, 2, 1], 4),
    ] {
        let sc = SharedEncryptor::new(&params.colour, &user.colour, &mut rng).unwrap();
        let so = SharedEncryptor::new(&params.opacity, &user.opacity, &mut rng).unwrap();
        let mut h = Header::for_volume(
            dims,
            [1.0, 1.0, 1.5],
            Stage::UserEncrypted,
            "seed",
            &params,
            shared.then(|| [*sc.e1(), *so.e1()]),
            &FixedPoint::DEFAULT,
            &packing,
            crypt3d_core::Profile::Full,
        )
        .unwrap();
        h.chunk_voxels = chunk;
        h.metadata
            .push(("transfer_function".into(), "mri-head".into()));
        let mut enc = VolumeEncoder::new(Vec::new(), &h).unwrap();
        let mut rec = vec![0u8; h.record_bytes()];
        for i in 0..enc.geometry().voxels {
            let d = Uint::from_u64(i);
            let v = if shared {
                VoxelCiphertexts::Shared {
                    colour: sc.encrypt_e2(&d).unwrap(),
                    opacity: so.encrypt_e2(&d).unwrap(),
                }
            } else {
                VoxelCiphertexts::PerVoxel {
                    colour: params.colour.encrypt(&d, &user.colour, &mut rng).unwrap(),
                    opacity: params.opacity.encrypt(&d, &user.opacity, &mut rng).unwrap(),
                }
            };
            v.write_record(&mut rec).unwrap();
            enc.write_record(&rec).unwrap();
        }
        let bytes = enc.finish().unwrap();
        let pre = parse_preamble(&bytes, &crypt3d_format::Limits::DEFAULT).unwrap();
        let head_end = pre.payload_offset() as usize;
        for (target, data) in [("open_verify", &bytes[..]), ("header", &bytes[..head_end])] {
            let dir = out.join(target);
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(format!("seed-{name}")), data).unwrap();
        }
    }
    let dir = out.join("roundtrip");
    std::fs::create_dir_all(&dir).unwrap();
    for (i, seed) in [
        &[0u8; 0][..],
        &[3, 2, 1, 1, 0, 5, 2, 7, 1, 2, 3, 4, 5, 6, 7, 8, 9],
        &[255; 40],
    ]
    .iter()
    .enumerate()
    {
        std::fs::write(dir.join(format!("seed-{i}")), seed).unwrap();
    }
    println!("seeds written under {}", out.display());
}
