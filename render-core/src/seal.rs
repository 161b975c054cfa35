//! The permutation seed sealed to the public cloud (HPKE, RFC 9180).
//!
//! A render request carries its ray permutation seed, which the private
//! cloud must never learn (with it, it un-permutes every ray). The request
//! may travel through the private cloud (the browser viewer's only server
//! is the private cloud), so the seed is not in it in the clear: the user
//! seals it to the public cloud's seal key, which the KMA made and wrote
//! into every user's key file, and only the public cloud opens it.
//!
//! Suite: DHKEM(X25519, HKDF-SHA256), HKDF-SHA256, ChaCha20-Poly1305, base
//! mode, single shot. `info` names the purpose; the associated data binds
//! the sealed seed to its request's user and id, so it opens for that
//! request only.

use hpke::{
    Deserializable, Kem as _, OpModeR, OpModeS, Serializable, aead::ChaCha20Poly1305,
    kdf::HkdfSha256, kem::X25519HkdfSha256,
};
use rand_chacha::{ChaCha20Rng, rand_core::SeedableRng};
use serde::{Deserialize, Serialize};
use zeroize::{Zeroize, ZeroizeOnDrop, Zeroizing};

use crate::PermutationSeed;

/// Bytes of a sealed seed: the 32-byte encapsulated X25519 key, the
/// 32-byte encrypted seed and its 16-byte tag.
pub const SEALED_SEED_BYTES: usize = 32 + 32 + 16;

const INFO: &[u8] = b"3dcrypt render request permutation seed v1";

/// Why a seed could not be sealed or opened: one opaque reason (a wrong
/// key, a sealed seed of another request and a forged one look the same).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SealError;

impl core::fmt::Display for SealError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(
            "the sealed permutation seed does not open with this public cloud's seal key \
             (sealed to another public cloud, for another request, or altered)",
        )
    }
}

impl std::error::Error for SealError {}

/// The public cloud's seal key (X25519): what users seal their
/// permutation seeds to. Public; it must come from the KMA (a user given
/// a key whose secret the private cloud holds would seal its seeds to the
/// private cloud).
#[derive(Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SealPublicKey([u8; 32]);

impl core::fmt::Debug for SealPublicKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "SealPublicKey(")?;
        for b in &self.0[..8] {
            write!(f, "{b:02x}")?;
        }
        write!(f, "…)")
    }
}

impl SealPublicKey {
    /// The key from its 32 bytes (refused if they are not a usable X25519
    /// public key).
    pub fn from_bytes(bytes: [u8; 32]) -> Result<Self, SealError> {
        <X25519HkdfSha256 as hpke::Kem>::PublicKey::from_bytes(&bytes).map_err(|_| SealError)?;
        Ok(Self(bytes))
    }

    /// Its 32 bytes.
    pub fn to_bytes(&self) -> [u8; 32] {
        self.0
    }
}

/// The public cloud's seal secret key: opens the seeds users sealed to
/// [`SealSecretKey::public_key`]. Zeroized on drop, redacted `Debug`.
#[derive(Clone, Serialize, Deserialize, Zeroize, ZeroizeOnDrop)]
pub struct SealSecretKey([u8; 32]);

impl core::fmt::Debug for SealSecretKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("SealSecretKey(<redacted>)")
    }
}

impl SealSecretKey {
    /// A fresh key pair's secret, from 32 bytes of `rng` (HPKE's
    /// `DeriveKeyPair` of them).
    pub fn generate<R: rand_core::CryptoRng + ?Sized>(rng: &mut R) -> Self {
        let mut ikm = Zeroizing::new([0u8; 32]);
        rng.fill_bytes(&mut ikm[..]);
        let (sk, _) = X25519HkdfSha256::derive_keypair(&ikm[..]);
        let mut out = [0u8; 32];
        out.copy_from_slice(&sk.to_bytes());
        Self(out)
    }

    /// The matching public key.
    pub fn public_key(&self) -> Result<SealPublicKey, SealError> {
        let sk = self.secret()?;
        let pk = X25519HkdfSha256::sk_to_pk(&sk);
        let mut out = [0u8; 32];
        out.copy_from_slice(&pk.to_bytes());
        Ok(SealPublicKey(out))
    }

    fn secret(&self) -> Result<<X25519HkdfSha256 as hpke::Kem>::PrivateKey, SealError> {
        <X25519HkdfSha256 as hpke::Kem>::PrivateKey::from_bytes(&self.0).map_err(|_| SealError)
    }
}

/// The associated data of a request's sealed seed: its user and id.
fn aad(user: &str, request_id: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(24 + user.len());
    a.extend_from_slice(b"3dcrypt-seed-aad-v1\0");
    a.extend_from_slice(request_id);
    a.extend_from_slice(&(user.len() as u64).to_le_bytes());
    a.extend_from_slice(user.as_bytes());
    a
}

/// Seals `seed` to `key` for the request of `user` with `request_id`.
pub(crate) fn seal<R: rand_core::CryptoRng + ?Sized>(
    key: &SealPublicKey,
    seed: &PermutationSeed,
    user: &str,
    request_id: &[u8; 16],
    rng: &mut R,
) -> Result<Vec<u8>, SealError> {
    let pk =
        <X25519HkdfSha256 as hpke::Kem>::PublicKey::from_bytes(&key.0).map_err(|_| SealError)?;
    let mut s = Zeroizing::new([0u8; 32]);
    rng.fill_bytes(&mut s[..]);
    let mut csprng = ChaCha20Rng::from_seed(*s);
    let (enc, ct) =
        hpke::single_shot_seal_with_rng::<ChaCha20Poly1305, HkdfSha256, X25519HkdfSha256>(
            &OpModeS::Base,
            &pk,
            INFO,
            &seed.0,
            &aad(user, request_id),
            &mut csprng,
        )
        .map_err(|_| SealError)?;
    let mut out = Vec::with_capacity(SEALED_SEED_BYTES);
    out.extend_from_slice(&enc.to_bytes());
    out.extend_from_slice(&ct);
    if out.len() != SEALED_SEED_BYTES {
        return Err(SealError);
    }
    Ok(out)
}

/// Opens a sealed seed of the request of `user` with `request_id`.
pub(crate) fn open(
    key: &SealSecretKey,
    sealed: &[u8],
    user: &str,
    request_id: &[u8; 16],
) -> Result<PermutationSeed, SealError> {
    if sealed.len() != SEALED_SEED_BYTES {
        return Err(SealError);
    }
    let sk = key.secret()?;
    let enc = <X25519HkdfSha256 as hpke::Kem>::EncappedKey::from_bytes(&sealed[..32])
        .map_err(|_| SealError)?;
    let mut pt = Zeroizing::new(
        hpke::single_shot_open::<ChaCha20Poly1305, HkdfSha256, X25519HkdfSha256>(
            &OpModeR::Base,
            &sk,
            &enc,
            INFO,
            &sealed[32..],
            &aad(user, request_id),
        )
        .map_err(|_| SealError)?,
    );
    let seed: [u8; 32] = pt.as_slice().try_into().map_err(|_| SealError)?;
    pt.zeroize();
    Ok(PermutationSeed(seed))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_sealed_seed_opens_for_its_request_and_key_only() {
        let mut rng = ChaCha20Rng::seed_from_u64(1);
        let sk = SealSecretKey::generate(&mut rng);
        let pk = sk.public_key().unwrap();
        let seed = PermutationSeed([7; 32]);
        let id = [3u8; 16];
        let sealed = seal(&pk, &seed, "alice", &id, &mut rng).unwrap();
        assert_eq!(sealed.len(), SEALED_SEED_BYTES);
        assert!(
            !sealed.windows(32).any(|w| w == seed.0),
            "the seed is not in the sealed bytes"
        );
        assert_eq!(open(&sk, &sealed, "alice", &id).unwrap().0, seed.0);
        // Another request, user or key, or one altered byte: refused.
        assert!(open(&sk, &sealed, "alice", &[4; 16]).is_err());
        assert!(open(&sk, &sealed, "bob", &id).is_err());
        let other = SealSecretKey::generate(&mut rng);
        assert!(open(&other, &sealed, "alice", &id).is_err());
        for i in [0, 40, SEALED_SEED_BYTES - 1] {
            let mut bad = sealed.clone();
            bad[i] ^= 1;
            assert!(open(&sk, &bad, "alice", &id).is_err());
        }
        assert!(open(&sk, &sealed[1..], "alice", &id).is_err());
        // Sealing twice gives unrelated bytes.
        assert_ne!(sealed, seal(&pk, &seed, "alice", &id, &mut rng).unwrap());
        assert_eq!(format!("{sk:?}"), "SealSecretKey(<redacted>)");
    }
}
