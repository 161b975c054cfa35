//! Small real volume files for the tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crypt3d_core::{FixedPoint, Packing, PrimeKind, SharedEncryptor, crypto_bigint::Uint, n1024};
use crypt3d_format::{Header, Stage, VolumeWriter, VoxelCiphertexts};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

pub struct Keys {
    pub params: n1024::ParamsBundle,
    pub master: n1024::MasterSecretBundle,
    pub user: n1024::UserKeyBundle,
    pub server: n1024::ServerKeyBundle,
}

pub fn keys() -> &'static Keys {
    static K: std::sync::OnceLock<Keys> = std::sync::OnceLock::new();
    K.get_or_init(|| {
        // Plain primes at 1024 bits take about 10 ms: cheaper than fixtures.
        let mut rng = ChaCha8Rng::seed_from_u64(2026);
        let (params, master) = n1024::ParamsBundle::generate_with_masters(
            &mut rng,
            PrimeKind::Plain,
            crypt3d_core::Profile::Full,
        )
        .unwrap();
        let (user, server) = master.split(&params, &mut rng).unwrap();
        Keys {
            params,
            master,
            user,
            server,
        }
    })
}

/// The plaintext of voxel `i`: a packed colour and an opacity.
pub fn voxel_value(i: u64) -> ([u64; 3], u64) {
    ([i % 256, (i * 7) % 256, (i * 13) % 256], (i * 3) % 256)
}

/// Writes a user-encrypted volume of `dims` with `chunk` voxels per chunk.
pub fn write_volume(path: &Path, dims: [u32; 3], chunk: u32, shared: bool) -> Header {
    let k = keys();
    let mut rng = ChaCha8Rng::seed_from_u64(u64::from(dims[0]) * 31 + u64::from(shared));
    let packing = Packing::new(64).unwrap();
    let (sc, so);
    let shared_e1 = if shared {
        sc = SharedEncryptor::new(&k.params.colour, &k.user.colour, &mut rng).unwrap();
        so = SharedEncryptor::new(&k.params.opacity, &k.user.opacity, &mut rng).unwrap();
        Some((sc, so))
    } else {
        None
    };
    let mut header = Header::for_volume(
        dims,
        [1.0, 1.0, 2.5],
        Stage::UserEncrypted,
        "alice",
        &k.params,
        shared_e1.as_ref().map(|(c, o)| [*c.e1(), *o.e1()]),
        &FixedPoint::DEFAULT,
        &packing,
        crypt3d_core::Profile::Full,
    )
    .unwrap();
    header.chunk_voxels = chunk;
    header
        .metadata
        .push(("transfer_function".into(), "ct-bone".into()));
    let mut w = VolumeWriter::create(path, &header).unwrap();
    let n = u64::from(dims[0]) * u64::from(dims[1]) * u64::from(dims[2]);
    let mut rec = vec![0u8; header.record_bytes()];
    for i in 0..n {
        let (rgb, a) = voxel_value(i);
        let pc: n1024::Plaintext = packing.pack(rgb).unwrap();
        let pa = Uint::from_u64(a);
        let v = match &shared_e1 {
            Some((c, o)) => VoxelCiphertexts::Shared {
                colour: c.encrypt_e2(&pc).unwrap(),
                opacity: o.encrypt_e2(&pa).unwrap(),
            },
            None => VoxelCiphertexts::PerVoxel {
                colour: k
                    .params
                    .colour
                    .encrypt(&pc, &k.user.colour, &mut rng)
                    .unwrap(),
                opacity: k
                    .params
                    .opacity
                    .encrypt(&pa, &k.user.opacity, &mut rng)
                    .unwrap(),
            },
        };
        v.write_record(&mut rec).unwrap();
        w.write_record(&rec).unwrap();
    }
    w.finish().unwrap();
    header
}
