//! The viewer key file, `viewer.3dk` (KEYS.md kind 14): the same `3DCKEY`
//! container as every key file, `"3DCKEY" ‖ version u16 LE (5) ‖ kind u8
//! (14) ‖ modulus_bits u16 LE ‖ postcard body ‖ SHA-256 of all before`,
//! whose body is [`ViewerKeyFile`].

use crypt3d_core::{EnrolmentId, Fingerprint, UserKey};
use crypt3d_render::SealPublicKey;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use zeroize::{Zeroize, Zeroizing};

use crate::{Error, Result};

/// The container magic.
pub const MAGIC: &[u8; 6] = b"3DCKEY";
/// The container version of a viewer key file (5: it names its
/// enrolment; 4: it carries the public cloud's seal key). A file of an
/// earlier version is made again by enrolling the user again.
pub const VERSION: u16 = 5;
/// The kind byte of a viewer key file.
pub const KIND: u8 = 14;
/// Bytes before the body.
const PREFIX: usize = 11;
/// Bytes of the checksum.
const CHECKSUM: usize = 32;
/// Largest viewer key file read (one is a few kilobytes).
pub const MAX_KEY_FILE: usize = 1 << 20;

/// What a viewer key file holds. `W` is the colour key's exponent limb
/// count (34, 66, 98 for 1024-, 2048-, 3072-bit n).
#[derive(Serialize, Deserialize)]
pub struct ViewerKeyFile<const W: usize> {
    /// The user's id.
    pub user: String,
    /// The colour user-side key `x_{i1}^C`.
    pub colour: UserKey<W>,
    /// Fingerprint of the opacity params the user was enrolled under.
    pub opacity_params: Fingerprint,
    /// The enrolment the keys were made for (as the user's `keys.3dk`):
    /// every request names it.
    pub enrolment: EnrolmentId,
    /// The public cloud's seal key (from the KMA): the page seals each
    /// request's permutation seed to it, so the private cloud, which
    /// relays the request, never reads the seed.
    pub seal: SealPublicKey,
    /// The user's TLS certificate (DER), which the KMA enrolled at both
    /// clouds.
    pub cert_der: Vec<u8>,
    /// Its P-384 private key (PKCS#8 DER).
    pub signing_key_pkcs8: Zeroizing<Vec<u8>>,
}

impl<const W: usize> core::fmt::Debug for ViewerKeyFile<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ViewerKeyFile")
            .field("user", &self.user)
            .finish_non_exhaustive()
    }
}

/// The bytes of a viewer key file (zeroized when dropped).
pub fn encode_key_file<const W: usize>(
    modulus_bits: u32,
    file: &ViewerKeyFile<W>,
) -> Result<Zeroizing<Vec<u8>>> {
    let bits = u16::try_from(modulus_bits).map_err(|_| Error::UnsupportedModulus(modulus_bits))?;
    let mut out = Zeroizing::new(Vec::new());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(KIND);
    out.extend_from_slice(&bits.to_le_bytes());
    let mut body = postcard::to_allocvec(file).map_err(|_| Error::Corrupted)?;
    out.extend_from_slice(&body);
    body.zeroize();
    let sum: [u8; 32] = Sha256::digest(&out[..]).into();
    out.extend_from_slice(&sum);
    Ok(out)
}

/// The modulus size a viewer key file's bytes name, once its prefix and
/// checksum are checked.
pub fn check(bytes: &[u8]) -> Result<u32> {
    if bytes.len() > MAX_KEY_FILE {
        return Err(Error::NotAKeyFile("far larger than a key file".into()));
    }
    if bytes.len() < PREFIX + CHECKSUM || &bytes[..6] != MAGIC {
        return Err(Error::NotAKeyFile("not a 3dcrypt key file".into()));
    }
    let version = u16::from_le_bytes([bytes[6], bytes[7]]);
    if version != VERSION {
        return Err(Error::Version(version));
    }
    if bytes[8] != KIND {
        let what = match bytes[8] {
            1 => "public params",
            3 => "user keys (keys.3dk: load viewer.3dk instead)",
            7 => "a pending request",
            _ => "another kind of key file",
        };
        return Err(Error::NotAKeyFile(what.into()));
    }
    let (before, sum) = bytes.split_at(bytes.len() - CHECKSUM);
    let expected: [u8; 32] = Sha256::digest(before).into();
    if expected != sum {
        return Err(Error::Corrupted);
    }
    Ok(u32::from(u16::from_le_bytes([bytes[9], bytes[10]])))
}

/// Decodes a checked viewer key file's body.
pub fn decode<const W: usize>(bytes: &[u8]) -> Result<ViewerKeyFile<W>> {
    check(bytes)?;
    let body = &bytes[PREFIX..bytes.len() - CHECKSUM];
    let (file, rest) =
        postcard::take_from_bytes::<ViewerKeyFile<W>>(body).map_err(|_| Error::Corrupted)?;
    if !rest.is_empty() {
        return Err(Error::Corrupted);
    }
    Ok(file)
}
