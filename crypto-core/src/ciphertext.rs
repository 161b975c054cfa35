//! Ciphertexts `(e1, e2)`.

use crypto_bigint::Uint;

use crate::{Element, Params, Result};

/// A ciphertext `(e1, e2)` of one instance. At every stage of the scheme it
/// has the shape `e1 = g^r`, `e2 = e1^{y} · (1 + D·n)` for the plaintext `D`
/// and some exponent `y` (`x_{i1}` after `ClientEnc`, `x` after
/// `ServerReEnc`, `x_{j1}` after `ServerPreDec`).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub struct Ciphertext<const L: usize> {
    /// `g^r`.
    pub e1: Element<L>,
    /// `e1^{y} · (1 + D·n)`.
    pub e2: Element<L>,
}

impl<const L: usize> Ciphertext<L> {
    /// Bytes of the fixed-width encoding `e1 ‖ e2`.
    pub const BYTES: usize = 2 * Element::<L>::BYTES;

    /// A ciphertext from two validated elements.
    pub const fn new(e1: Element<L>, e2: Element<L>) -> Self {
        Self { e1, e2 }
    }

    /// Writes `e1 ‖ e2`, each fixed-width little-endian, into `out`
    /// (exactly [`Ciphertext::BYTES`] long).
    pub fn write_bytes(&self, out: &mut [u8]) -> Result<()> {
        if out.len() != Self::BYTES {
            return Err(crate::Error::InvalidLength {
                expected: Self::BYTES,
                found: out.len(),
            });
        }
        let (a, b) = out.split_at_mut(Element::<L>::BYTES);
        self.e1.write_bytes(a)?;
        self.e2.write_bytes(b)
    }

    /// `e1 ‖ e2`, each fixed-width little-endian.
    #[cfg(feature = "alloc")]
    pub fn to_bytes(&self) -> alloc::vec::Vec<u8> {
        let mut v = alloc::vec![0u8; Self::BYTES];
        let _ = self.write_bytes(&mut v);
        v
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// Decodes and validates a ciphertext from `e1 ‖ e2` (exactly
    /// [`Ciphertext::BYTES`] bytes); both halves must be valid elements.
    pub fn ciphertext_from_bytes(&self, bytes: &[u8]) -> Result<Ciphertext<L>> {
        if bytes.len() != Ciphertext::<L>::BYTES {
            return Err(crate::Error::InvalidLength {
                expected: Ciphertext::<L>::BYTES,
                found: bytes.len(),
            });
        }
        let (a, b) = bytes.split_at(Element::<L>::BYTES);
        Ok(Ciphertext::new(
            self.element_from_bytes(a)?,
            self.element_from_bytes(b)?,
        ))
    }
}

/// A ciphertext as it comes off the wire: two integers, not yet validated.
///
/// This is what deserialisation produces (serde has no access to [`Params`]);
/// [`Params::check_ciphertext`] turns it into a [`Ciphertext`].
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RawCiphertext<const L: usize> {
    /// Claimed `e1`.
    #[cfg_attr(feature = "serde", serde(with = "crate::encoding::serde_uint"))]
    pub e1: Uint<L>,
    /// Claimed `e2`.
    #[cfg_attr(feature = "serde", serde(with = "crate::encoding::serde_uint"))]
    pub e2: Uint<L>,
}

impl<const L: usize> From<&Ciphertext<L>> for RawCiphertext<L> {
    fn from(ct: &Ciphertext<L>) -> Self {
        Self {
            e1: ct.e1.0,
            e2: ct.e2.0,
        }
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// Validates both halves of a raw ciphertext.
    pub fn check_ciphertext(&self, raw: &RawCiphertext<L>) -> Result<Ciphertext<L>> {
        Ok(Ciphertext::new(
            self.element(raw.e1)?,
            self.element(raw.e2)?,
        ))
    }
}

/// Serialises as [`RawCiphertext`]; deserialise into `RawCiphertext` and
/// validate with [`Params::check_ciphertext`].
#[cfg(feature = "serde")]
impl<const L: usize> serde::Serialize for Ciphertext<L> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> core::result::Result<S::Ok, S::Error> {
        RawCiphertext::from(self).serialize(s)
    }
}
