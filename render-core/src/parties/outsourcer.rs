//! Volume Outsourcer: encrypt V′ (first stage).

use std::path::Path;

use crypt3d_core::{
    Element, EncryptionKeyBundle, FixedPoint, FreshEncryptor, MasterPublicKeyBundle, Packing,
    ParamsBundle, SharedEncryptor, crypto_bigint::Uint,
};
use crypt3d_format::{BackgroundWriter, Header, Layout, Stage, VolumeWriter, VoxelCiphertexts};
use rand_core::{CryptoRng, Rng, SeedableRng};
use zeroize::Zeroize;

use crate::{Classified, Error, Result};

/// The exponent of a sample's `e1`-part in the shared layout: trilinear
/// weights sum to exactly `2^{3q}`, so every sample's `e1`-part is
/// `e1^{2^{3q}}`.
pub fn sample_e1_exponent(fp: &FixedPoint) -> (u64, u32) {
    let bits = 3 * fp.weight_bits;
    (1u64 << bits, bits + 1)
}

/// Whose keys a volume is encrypted under, and so its stage.
#[derive(Debug, Clone, Copy)]
pub enum Writer<'k, const L: usize> {
    /// The owner's encryption keys `g^{x_{i1}}`: a user-encrypted volume,
    /// which the public cloud re-encrypts at `store` (the paper's path).
    Owner(&'k EncryptionKeyBundle<L>),
    /// The master public keys `g^x` of a trusted outsourcer (the "direct"
    /// ingest path): a volume written already server-encrypted — for the
    /// same randomness exactly what the owner's path followed by the
    /// public cloud's re-encryption gives — which the public cloud only
    /// validates. Holding `g^x` is a write capability that only rotating
    /// `x` revokes (SECURITY.md); keep [`Writer::Owner`] for writers who
    /// may be revoked.
    Master(&'k MasterPublicKeyBundle<L>),
}

impl<'k, const L: usize> From<&'k EncryptionKeyBundle<L>> for Writer<'k, L> {
    fn from(keys: &'k EncryptionKeyBundle<L>) -> Self {
        Writer::Owner(keys)
    }
}

impl<'k, const L: usize> From<&'k MasterPublicKeyBundle<L>> for Writer<'k, L> {
    fn from(keys: &'k MasterPublicKeyBundle<L>) -> Self {
        Writer::Master(keys)
    }
}

/// Encrypts V′ under `keys` — the owner's encryption keys `g^{x_{i1}}`
/// (the public halves of its user-side keys: an outsourcer needs no secret
/// share), or a trusted writer's master public keys ([`Writer`]) — and
/// writes a volume file, user-encrypted or server-encrypted accordingly:
/// colour packed in one plaintext (`C̃_R + C̃_G·2^w + C̃_B·2^{2w}`), opacity
/// in its own.
///
/// `metadata` (classification: transfer function, shading) goes into the
/// header. `layout` picks shared-e1 (one `r` per instance per volume: the paper's
/// layout, which leaks plaintext differences) or per-voxel-e1 (fresh `r`
/// per voxel: semantically secure, twice the size, about 10⁴ times the
/// encryption work). `progress(done, total)` is called every 4096 voxels.
/// Encryption runs in parallel over voxels (feature `parallel`).
#[allow(clippy::too_many_arguments)]
pub fn encrypt_volume<'k, const H: usize, const L: usize, R: CryptoRng>(
    v: &Classified,
    params: &ParamsBundle<H, L>,
    keys: impl Into<Writer<'k, L>>,
    owner: &str,
    metadata: &[(String, String)],
    layout: Layout,
    fixed: &FixedPoint,
    slot_bits: u32,
    path: &Path,
    rng: &mut R,
    mut progress: impl FnMut(u64, u64),
) -> Result<()> {
    let master_keys;
    let (keys, stage) = match keys.into() {
        Writer::Owner(k) => (k, Stage::UserEncrypted),
        Writer::Master(m) => {
            master_keys = EncryptionKeyBundle::from_master(m);
            (&master_keys, Stage::ServerEncrypted)
        }
    };
    let packing = Packing::for_pipeline(fixed, slot_bits, Uint::<H>::BITS)?;
    let dims = v.dims.map(|d| u32::try_from(d).unwrap_or(u32::MAX));
    if dims.iter().zip(v.dims).any(|(a, b)| *a as usize != b) {
        return Err(Error::InvalidVolume(
            "dimension does not fit 32 bits".into(),
        ));
    }
    let shared = match layout {
        Layout::SharedE1 => {
            // The two instances' masks (two secret powers each) in
            // parallel, each from its own stream seeded from `rng`.
            let (mut sc, mut so) = ([0u8; 32], [0u8; 32]);
            rng.fill_bytes(&mut sc);
            rng.fill_bytes(&mut so);
            let (mut rc, mut ro) = (
                rand_chacha::ChaCha20Rng::from_seed(sc),
                rand_chacha::ChaCha20Rng::from_seed(so),
            );
            sc.zeroize();
            so.zeroize();
            let (c, o) = crate::par::join(
                || SharedEncryptor::from_encryption_key(&params.colour, &keys.colour, &mut rc),
                || SharedEncryptor::from_encryption_key(&params.opacity, &keys.opacity, &mut ro),
            );
            Some((c?, o?))
        }
        Layout::PerVoxelE1 => None,
    };
    // Per-voxel layout: fixed-base tables of g and of each instance's
    // h = g^{x_{i1}}, built once (the same ciphertexts as Params::encrypt),
    // the two instances' at once.
    let fresh = match layout {
        Layout::SharedE1 => None,
        Layout::PerVoxelE1 => {
            let (c, o) = crate::par::join(
                || FreshEncryptor::from_encryption_key(&params.colour, &keys.colour),
                || FreshEncryptor::from_encryption_key(&params.opacity, &keys.opacity),
            );
            Some((c?, o?))
        }
    };
    let e1s: Option<[Element<L>; 2]> = shared.as_ref().map(|(c, o)| [*c.e1(), *o.e1()]);
    let mut header = Header::for_volume(
        dims,
        v.spacing,
        stage,
        owner,
        params,
        e1s,
        fixed,
        &packing,
        keys.profile()?,
    )?;
    header.metadata.extend_from_slice(metadata);
    // Chunks are written on a thread of their own while the next is
    // encrypted.
    let mut w = BackgroundWriter::new(VolumeWriter::create(path, &header)?);
    let rb = header.record_bytes();
    let total = v.voxels.len() as u64;
    // Public bounds of the plaintexts (channels are bytes): the packed
    // colour is below 2^{2·slot + 8}, opacity below 2^8. Shared-layout
    // encryption costs rounds of reduction in proportion to them.
    let colour_bits = 2 * packing.slot_bits() + u8::BITS;
    let opacity_bits = u8::BITS;
    // Chunks of voxels are encrypted in parallel and written in order; each
    // chunk of the per-voxel layout draws from its own ChaCha20 stream,
    // seeded from `rng`, so the output does not depend on the thread count.
    const CHUNK: usize = 4096;
    let mut done = 0u64;
    for chunk in v.voxels.chunks(CHUNK) {
        let mut seed = [0u8; 32];
        rng.fill_bytes(&mut seed);
        let mut stream = rand_chacha::ChaCha20Rng::from_seed(seed);
        let seeds: Vec<[u8; 32]> = match &shared {
            Some(_) => Vec::new(),
            None => (0..chunk.len())
                .map(|_| {
                    let mut s = [0u8; 32];
                    stream.fill_bytes(&mut s);
                    s
                })
                .collect(),
        };
        let mut buf = w.buffer();
        buf.resize(chunk.len() * rb, 0);
        // Blocks of voxels in parallel: eight at a time in the per-voxel
        // layout (their colours' table walks, then their opacities', fill
        // the eight lanes of the batched walks), one in the shared layout.
        let block = if shared.is_some() { 1 } else { 8 };
        let filled = crate::par::fill_pieces(&mut buf, block * rb, |b, recs| -> Result<()> {
            let first = b * block;
            let voxels = &chunk[first..first + recs.len() / rb];
            let plain = |vox: &[u8; 4]| -> Result<(Uint<H>, Uint<H>)> {
                let colour: Uint<H> =
                    packing.pack([u64::from(vox[0]), u64::from(vox[1]), u64::from(vox[2])])?;
                Ok((colour, Uint::<H>::from_u64(u64::from(vox[3]))))
            };
            match (&shared, &fresh) {
                (Some((c, o)), _) => {
                    for (vox, rec) in voxels.iter().zip(recs.chunks_exact_mut(rb)) {
                        let (colour, opacity) = plain(vox)?;
                        VoxelCiphertexts::Shared {
                            colour: c.encrypt_e2_bounded(&colour, colour_bits)?,
                            opacity: o.encrypt_e2_bounded(&opacity, opacity_bits)?,
                        }
                        .write_record(rec)?;
                    }
                }
                (None, Some((c, o))) => {
                    let (colours, opacities): (Vec<_>, Vec<_>) = voxels
                        .iter()
                        .map(plain)
                        .collect::<Result<Vec<_>>>()?
                        .into_iter()
                        .unzip();
                    // Each voxel's own stream: its colour's r, then its
                    // opacity's (the same ciphertexts as one by one).
                    let mut rngs: Vec<_> = seeds[first..first + voxels.len()]
                        .iter()
                        .map(|s| rand_chacha::ChaCha20Rng::from_seed(*s))
                        .collect();
                    let mut items: Vec<_> = colours.into_iter().zip(rngs.iter_mut()).collect();
                    let colours = c.encrypt_many(&mut items)?;
                    let mut items: Vec<_> = opacities.into_iter().zip(rngs.iter_mut()).collect();
                    let opacities = o.encrypt_many(&mut items)?;
                    for ((colour, opacity), rec) in colours
                        .into_iter()
                        .zip(opacities)
                        .zip(recs.chunks_exact_mut(rb))
                    {
                        VoxelCiphertexts::PerVoxel { colour, opacity }.write_record(rec)?;
                    }
                }
                (None, None) => return Err(Error::Mismatch("no encryptor for the layout")),
            }
            Ok(())
        });
        // The per-voxel seeds determine every r of the chunk.
        seed.zeroize();
        let mut seeds = seeds;
        seeds.iter_mut().for_each(Zeroize::zeroize);
        filled?;
        w.write_records(buf)?;
        done += chunk.len() as u64;
        progress(done, total);
    }
    w.finish()?;
    Ok(())
}
