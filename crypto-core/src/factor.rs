//! Precomputed multipliers that depend on a secret exponent.

use core::fmt;

use crypto_bigint::{Choice, Uint, ctutils::CtSelect, modular::FixedMontyForm};
use zeroize::{Zeroize, ZeroizeOnDrop};

use crate::{Element, Error, Params, Result};

/// A multiplier `h = e1^{y}` for a public `e1` and a secret exponent `y`
/// (a re-encryption, pre-decryption or decryption factor).
///
/// In the shared-e1 layout every ciphertext of a volume has the same `e1`
/// (or a known public power of it), so these factors are computed once per
/// volume and user and then cost one Montgomery multiplication per use.
/// A factor is as sensitive as the key it came from: it zeroizes on drop
/// and prints redacted `Debug`.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct Factor<const L: usize> {
    h: FixedMontyForm<L>,
}

impl<const L: usize> fmt::Debug for Factor<L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Factor(<redacted>)")
    }
}

impl<const L: usize> Factor<L> {
    pub(crate) fn new(h: FixedMontyForm<L>) -> Self {
        Self { h }
    }

    /// `h · e`: one Montgomery multiplication (the canonical value of `e` is
    /// fed in as if it were a Montgomery representative, so no conversion
    /// is needed on either side).
    pub fn apply(&self, e: &Element<L>) -> Element<L> {
        let em = FixedMontyForm::from_montgomery(e.0, self.h.params());
        Element(*(em * self.h).as_montgomery())
    }

    /// `h^k` for a public `k < 2^bits`; constant-time in `k` for a given
    /// `bits` (the bound itself may leak through timing).
    pub fn pow_bounded(&self, k: u64, bits: u32) -> Result<Self> {
        check_bound(k, bits)?;
        Ok(Self {
            h: self.h.pow_bounded_exp(&Uint::<1>::from_u64(k), bits),
        })
    }

    /// `h · other`.
    pub fn mul(&self, other: &Self) -> Self {
        Self {
            h: self.h * other.h,
        }
    }
}

/// Checks that a public exponent fits its stated bit bound (`bits ≤ 64`).
pub(crate) fn check_bound(k: u64, bits: u32) -> Result<()> {
    if bits > 64 || (bits < 64 && k >> bits != 0) {
        Err(Error::ExponentTooLarge)
    } else {
        Ok(())
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// `base^{±magnitude}`, constant-time in `magnitude` (full width of the
    /// type) and in the sign: both the power and its inverse are computed.
    pub(crate) fn pow_signed<const W: usize>(
        &self,
        base: &Element<L>,
        magnitude: &Uint<W>,
        negative: Choice,
    ) -> Result<FixedMontyForm<L>> {
        let p = self.to_monty(base).pow(magnitude);
        let inv = Option::<FixedMontyForm<L>>::from(p.invert()).ok_or(Error::ElementNotUnit)?;
        Ok(p.ct_select(&inv, negative))
    }
}
