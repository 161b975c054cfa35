//! The `3DCKEY` container of every key and state file, specified in
//! `KEYS.md` beside this crate's `Cargo.toml`:
//! `"3DCKEY" ‖ version u16 LE ‖ kind u8 ‖ modulus_bits u16 LE ‖ postcard body`.

use std::path::Path;

use serde::{Serialize, de::DeserializeOwned};

use crate::{Error, Result, fsio};

/// What a container holds, and how its file is protected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Kind {
    /// Public params of both instances.
    Params,
    /// The KMA's master secrets.
    MasterSecret,
    /// A user's keys: its id, colour user-side key and encryption keys.
    UserKeys,
    /// The public cloud's key store.
    KeyStore,
    /// The private cloud's opacity keys.
    OpacityKeys,
    /// A volume's access policy.
    Policy,
    /// An image user's pending request (holds the permutation seed).
    Pending,
    /// The colour instance's master public keys, at the private cloud.
    ColourPublicKey,
    /// The public cloud's record of a per-pixel render awaiting its
    /// pixels' pre-decryption (holds the request, permutation seed included).
    RenderRecord,
    /// A trusted outsourcer's keys: its id and the master public keys `g^x`
    /// (a write capability: owner-only).
    WriterKeys,
    /// The public cloud's list of trusted writers (owners whose volumes it
    /// accepts already server-encrypted).
    Writers,
    /// Factorisations of opacity instances' moduli (the private cloud's,
    /// for CRT decryption of opacity).
    Trapdoors,
    /// The KMA's factorisations of both instances' moduli.
    KmaTrapdoors,
    /// The public cloud's seal key (public), which users seal their
    /// requests' permutation seeds to: in each user's directory.
    PublicCloudKey,
    /// The public cloud's seal secret key: at the KMA, which made it, and
    /// at the public cloud.
    SealSecret,
}

/// Protection of a kind's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Protection {
    /// Refused when group or others can read or write it.
    Secret,
    /// Refused when group or others can write it (others could plant keys
    /// or grant access).
    Integrity,
}

impl Kind {
    const ALL: [Kind; 15] = [
        Kind::Params,
        Kind::MasterSecret,
        Kind::UserKeys,
        Kind::KeyStore,
        Kind::OpacityKeys,
        Kind::Policy,
        Kind::Pending,
        Kind::ColourPublicKey,
        Kind::RenderRecord,
        Kind::WriterKeys,
        Kind::Writers,
        Kind::Trapdoors,
        Kind::KmaTrapdoors,
        Kind::PublicCloudKey,
        Kind::SealSecret,
    ];

    /// The kind's byte in the container.
    pub fn code(self) -> u8 {
        match self {
            Kind::Params => 1,
            Kind::MasterSecret => 2,
            Kind::UserKeys => 3,
            Kind::KeyStore => 4,
            Kind::OpacityKeys => 5,
            Kind::Policy => 6,
            Kind::Pending => 7,
            Kind::ColourPublicKey => 8,
            Kind::RenderRecord => 9,
            Kind::WriterKeys => 10,
            Kind::Writers => 11,
            Kind::Trapdoors => 12,
            Kind::KmaTrapdoors => 13,
            Kind::PublicCloudKey => 15,
            Kind::SealSecret => 16,
        }
    }

    /// The container version files of this kind have: [`VERSION`], but
    /// user keys (4: they name their enrolment).
    pub fn version(self) -> u16 {
        match self {
            Kind::UserKeys => 4,
            _ => VERSION,
        }
    }

    /// What to do with a file of this kind of another version.
    pub(crate) fn version_hint(self) -> &'static str {
        match self {
            Kind::UserKeys => {
                "user key files name their enrolment since version 4: have the KMA revoke \
                 the user and enrol the id again with --reenrol"
            }
            _ => "re-create it with this build",
        }
    }

    /// The kind in words.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Params => "public params",
            Kind::MasterSecret => "master secret",
            Kind::UserKeys => "user keys",
            Kind::KeyStore => "key store",
            Kind::OpacityKeys => "opacity keys",
            Kind::Policy => "access policy",
            Kind::Pending => "pending request",
            Kind::ColourPublicKey => "colour public key",
            Kind::RenderRecord => "render record",
            Kind::WriterKeys => "writer keys",
            Kind::Writers => "trusted writers",
            Kind::Trapdoors => "opacity trapdoors",
            Kind::KmaTrapdoors => "KMA trapdoors",
            Kind::PublicCloudKey => "public cloud seal key",
            Kind::SealSecret => "seal secret key",
        }
    }

    fn protection(self) -> Protection {
        match self {
            Kind::Params
            | Kind::Policy
            | Kind::ColourPublicKey
            | Kind::Writers
            | Kind::PublicCloudKey => Protection::Integrity,
            _ => Protection::Secret,
        }
    }

    /// Whether files of this kind hold secrets.
    pub fn secret(self) -> bool {
        self.protection() == Protection::Secret
    }
}

/// The container magic.
pub const MAGIC: &[u8; 6] = b"3DCKEY";
/// The container version this build writes and reads for every kind but
/// [`Kind::UserKeys`] ([`Kind::version`]) (2: user key files name their
/// user and hold the colour key and encryption keys only; 3: every key
/// carries its exponent-length profile).
pub const VERSION: u16 = 3;
/// Bytes before the body.
pub const PREFIX: usize = 11;
/// Bytes of the checksum after the body.
pub const CHECKSUM: usize = 32;

/// The container's checksum: SHA-256 of its bytes before the checksum.
pub fn checksum(bytes_before: &[u8]) -> [u8; 32] {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes_before).into()
}
/// Largest container accepted (key stores of many users stay far below).
pub const MAX_CONTAINER: u64 = 256 << 20;

/// Encodes a container.
pub fn encode<T: Serialize>(kind: Kind, modulus_bits: u32, value: &T) -> Result<Vec<u8>> {
    let bits = u16::try_from(modulus_bits)
        .map_err(|_| Error::UnsupportedModulus { bits: modulus_bits })?;
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&kind.version().to_le_bytes());
    out.push(kind.code());
    out.extend_from_slice(&bits.to_le_bytes());
    postcard::to_io(value, &mut out).map_err(|_| Error::Corrupted {
        path: "(encoding)".into(),
        what: kind.name(),
    })?;
    let sum = checksum(&out);
    out.extend_from_slice(&sum);
    Ok(out)
}

/// Writes a container atomically, owner-only.
pub fn save<T: Serialize>(path: &Path, kind: Kind, modulus_bits: u32, value: &T) -> Result<()> {
    let mut out = encode(kind, modulus_bits, value)?;
    let r = fsio::write_atomic(path, &out);
    zeroize::Zeroize::zeroize(&mut out);
    r
}

/// Reads the modulus size of a container.
pub fn peek_bits(path: &Path, kind: Kind) -> Result<u32> {
    let mut bytes = read_container(path, kind)?;
    let bits = u32::from(u16::from_le_bytes([bytes[9], bytes[10]]));
    zeroize::Zeroize::zeroize(&mut bytes);
    Ok(bits)
}

fn read_container(path: &Path, kind: Kind) -> Result<Vec<u8>> {
    let mut bytes = fsio::read_limited(path, kind.name(), MAX_CONTAINER)?;
    // What the file is comes first: a file that is not of this kind gets
    // that answer, not a permission hint.
    let checked = check_prefix(path, kind, &bytes).and_then(|()| match kind.protection() {
        Protection::Secret => fsio::check_owner_only(path),
        Protection::Integrity => fsio::check_not_writable_by_others(path),
    });
    if let Err(e) = checked {
        zeroize::Zeroize::zeroize(&mut bytes);
        return Err(e);
    }
    Ok(bytes)
}

/// Checks magic, version and kind of a container's bytes.
pub fn check_prefix(path: &Path, kind: Kind, bytes: &[u8]) -> Result<()> {
    let wrong = |found: String| Error::WrongFile {
        path: path.to_path_buf(),
        wanted: kind.name(),
        found,
    };
    if bytes.len() < PREFIX + CHECKSUM || &bytes[..6] != MAGIC {
        return Err(wrong("not a 3dcrypt key file".into()));
    }
    if bytes[8] != kind.code() {
        let found = Kind::ALL.iter().find(|k| k.code() == bytes[8]).map_or_else(
            || format!("a key file of unknown kind {}", bytes[8]),
            |k| format!("a {} file", k.name()),
        );
        return Err(wrong(found));
    }
    let version = u16::from_le_bytes([bytes[6], bytes[7]]);
    if version != kind.version() {
        return Err(Error::Version {
            path: path.to_path_buf(),
            version,
            kind,
        });
    }
    Ok(())
}

/// Decodes a container's bytes, checking prefix and modulus size.
pub fn decode<T: DeserializeOwned>(
    path: &Path,
    kind: Kind,
    modulus_bits: u32,
    bytes: &[u8],
) -> Result<T> {
    check_prefix(path, kind, bytes)?;
    let bits = u32::from(u16::from_le_bytes([bytes[9], bytes[10]]));
    if bits != modulus_bits {
        return Err(Error::ModulusMismatch {
            path: path.to_path_buf(),
            found: bits,
            expected: modulus_bits,
        });
    }
    let corrupted = || Error::Corrupted {
        path: path.to_path_buf(),
        what: kind.name(),
    };
    // A flipped bit anywhere (a share, a seed, a user id) is refused here,
    // never decoded into a silently different key or request.
    let (body, sum) = bytes.split_at(bytes.len() - CHECKSUM);
    if checksum(body) != sum {
        return Err(corrupted());
    }
    let (value, rest) = postcard::take_from_bytes(&body[PREFIX..]).map_err(|_| corrupted())?;
    if !rest.is_empty() {
        return Err(corrupted());
    }
    Ok(value)
}

/// Reads a container, checking permissions, kind, version and modulus size.
pub fn load<T: DeserializeOwned>(path: &Path, kind: Kind, modulus_bits: u32) -> Result<T> {
    let mut bytes = read_container(path, kind)?;
    let value = decode(path, kind, modulus_bits, &bytes);
    zeroize::Zeroize::zeroize(&mut bytes);
    value
}

/// [`load`], or `None` when the file does not exist.
pub fn load_optional<T: DeserializeOwned>(
    path: &Path,
    kind: Kind,
    modulus_bits: u32,
) -> Result<Option<T>> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        _ => load(path, kind, modulus_bits).map(Some),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// KEYS.md §1: magic, version (named), kind (naming what the file is),
    /// modulus size, checksum before decoding, no trailing bytes, the
    /// 256 MiB cap before reading; and §2's `bool`.
    #[test]
    fn containers_are_read_as_keys_md_section_1_says() {
        let path = Path::new("k.3dk");
        let good = encode(Kind::Policy, 1024, &vec![String::from("bob")]).unwrap();
        let policy = |b: &[u8]| decode::<Vec<String>>(path, Kind::Policy, 1024, b);
        assert_eq!(policy(&good).unwrap(), ["bob"]);
        let edit = |at: usize, v: u8| {
            let mut b = good.clone();
            b[at] = v;
            b
        };
        let resealed = |mut b: Vec<u8>| {
            let n = b.len() - CHECKSUM;
            let sum = checksum(&b[..n]);
            b[n..].copy_from_slice(&sum);
            b
        };
        assert!(matches!(
            policy(&edit(0, b'4')),
            Err(Error::WrongFile { .. })
        ));
        match policy(&edit(6, 2)) {
            Err(e @ Error::Version { version: 2, .. }) => assert!(e.to_string().contains('2')),
            r => panic!("version 2 read: {r:?}"),
        }
        match policy(&edit(8, Kind::Params.code())) {
            Err(Error::WrongFile { found, .. }) => assert!(found.contains("params"), "{found}"),
            r => panic!("another kind read: {r:?}"),
        }
        match policy(&edit(8, 200)) {
            Err(Error::WrongFile { found, .. }) => assert!(found.contains("unknown kind 200")),
            r => panic!("an unknown kind read: {r:?}"),
        }
        assert!(matches!(
            decode::<Vec<String>>(path, Kind::Policy, 2048, &good),
            Err(Error::ModulusMismatch {
                found: 1024,
                expected: 2048,
                ..
            })
        ));
        // A flipped body bit: corrupted (the checksum, before decoding).
        let last = good.len() - CHECKSUM - 1;
        assert!(matches!(
            policy(&edit(last, good[last] ^ 1)),
            Err(Error::Corrupted { .. })
        ));
        // A byte after the body, checksum recomputed: still refused.
        let mut longer = good[..good.len() - CHECKSUM].to_vec();
        longer.push(0);
        longer.extend_from_slice(&[0; CHECKSUM]);
        assert!(matches!(
            policy(&resealed(longer)),
            Err(Error::Corrupted { .. })
        ));
        // bool: 0 or 1 only.
        let flag = encode(Kind::Policy, 1024, &true).unwrap();
        assert!(decode::<bool>(path, Kind::Policy, 1024, &flag).unwrap());
        let mut two = flag.clone();
        two[PREFIX] = 2;
        assert!(matches!(
            decode::<bool>(path, Kind::Policy, 1024, &resealed(two)),
            Err(Error::Corrupted { .. })
        ));
        // Over 256 MiB: refused before a byte is read (a sparse file).
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.3dk");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_CONTAINER + 1)
            .unwrap();
        assert!(matches!(
            load::<Vec<String>>(&big, Kind::Policy, 1024),
            Err(Error::TooLarge { .. })
        ));
    }

    /// KEYS.md §2's varint rules, as the decoder every key file and
    /// message goes through applies them.
    #[test]
    fn varints_are_read_as_keys_md_says() {
        let u16_of = |b: &[u8]| postcard::from_bytes::<u16>(b).ok();
        let u32_of = |b: &[u8]| postcard::from_bytes::<u32>(b).ok();
        let u64_of = |b: &[u8]| postcard::from_bytes::<u64>(b).ok();
        // The type's maximum in its widest encoding, and one above it.
        assert_eq!(u16_of(&[0xff, 0xff, 0x03]), Some(u16::MAX));
        assert_eq!(u16_of(&[0xff, 0xff, 0x04]), None);
        assert_eq!(u32_of(&[0xff, 0xff, 0xff, 0xff, 0x0f]), Some(u32::MAX));
        assert_eq!(u32_of(&[0xff, 0xff, 0xff, 0xff, 0x1f]), None);
        let mut max64 = [0xffu8; 10];
        max64[9] = 0x01;
        assert_eq!(u64_of(&max64), Some(u64::MAX));
        max64[9] = 0x02;
        assert_eq!(u64_of(&max64), None);
        // More bytes than the type allows, even for a small value.
        assert_eq!(u16_of(&[0x80, 0x80, 0x80, 0x00]), None);
        assert_eq!(u32_of(&[0x80, 0x80, 0x80, 0x80, 0x80, 0x00]), None);
        // A non-minimal encoding within the type's bytes is accepted.
        assert_eq!(u32_of(&[0x80, 0x00]), Some(0));
        assert_eq!(u32_of(&[0x80, 0x80, 0x80, 0x80, 0x00]), Some(0));
        // Lengths are varints too.
        assert_eq!(
            postcard::from_bytes::<Vec<u8>>(&[0x81, 0x00, 7]).ok(),
            Some(vec![7])
        );
    }
}
