//! Fixed-width little-endian byte encodings of integers.

use crypto_bigint::Uint;

use crate::{Error, Result};

/// Number of bytes in the little-endian encoding of a `Uint<LIMBS>`.
pub const fn byte_len<const LIMBS: usize>() -> usize {
    Uint::<LIMBS>::BYTES
}

/// Writes `x` little-endian into `out`, which must be exactly `Uint::<LIMBS>::BYTES` long.
pub(crate) fn write_le<const LIMBS: usize>(x: &Uint<LIMBS>, out: &mut [u8]) -> Result<()> {
    let bytes = x.to_le_bytes();
    let bytes = bytes.as_slice();
    if out.len() != bytes.len() {
        return Err(Error::InvalidLength {
            expected: bytes.len(),
            found: out.len(),
        });
    }
    out.copy_from_slice(bytes);
    Ok(())
}

/// Reads a little-endian `Uint<LIMBS>` from exactly `Uint::<LIMBS>::BYTES` bytes.
pub(crate) fn read_le<const LIMBS: usize>(bytes: &[u8]) -> Result<Uint<LIMBS>> {
    if bytes.len() != Uint::<LIMBS>::BYTES {
        return Err(Error::InvalidLength {
            expected: Uint::<LIMBS>::BYTES,
            found: bytes.len(),
        });
    }
    Ok(Uint::from_le_slice(bytes))
}

/// serde helpers: integers as fixed-length byte strings (hex when human-readable).
#[cfg(feature = "serde")]
pub(crate) mod serde_uint {
    use crypto_bigint::Uint;
    use serde::{Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer, const LIMBS: usize>(
        x: &Uint<LIMBS>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        serdect::slice::serialize_hex_lower_or_bin(&x.to_le_bytes().as_slice(), s)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>, const LIMBS: usize>(
        d: D,
    ) -> Result<Uint<LIMBS>, D::Error> {
        let mut buf = Uint::<LIMBS>::ZERO.to_le_bytes();
        let got = serdect::slice::deserialize_hex_or_bin(buf.as_mut_slice(), d)?;
        let got_len = got.len();
        if got_len != Uint::<LIMBS>::BYTES {
            return Err(serde::de::Error::invalid_length(
                got_len,
                &"a fixed-width little-endian integer",
            ));
        }
        let x = Uint::from_le_slice(buf.as_slice());
        // The buffer may hold secret key bytes.
        zeroize::Zeroize::zeroize(buf.as_mut_slice());
        Ok(x)
    }
}
