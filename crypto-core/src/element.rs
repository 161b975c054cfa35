//! Validated elements of `Z*_{n²}`: the halves of a ciphertext.

use crypto_bigint::{Uint, modular::FixedMontyForm};

use crate::{Error, Params, Result, encoding};

/// A unit of `Z_{n²}` in `[1, n²)`, validated against the [`Params`] that
/// built it.
///
/// An element carries no tag of its parameters (volumes hold millions of
/// them); use it only with the `Params` that validated it. Elements are
/// public values: equality is ordinary (variable-time) equality.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Element<const L: usize>(pub(crate) Uint<L>);

impl<const L: usize> core::fmt::Debug for Element<L> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Element({:x})", self.0)
    }
}

impl<const L: usize> Element<L> {
    /// Bytes of the fixed-width little-endian encoding.
    pub const BYTES: usize = Uint::<L>::BYTES;

    /// The identity element `1`.
    pub const ONE: Self = Self(Uint::ONE);

    /// The element's canonical value in `[1, n²)`.
    pub fn as_uint(&self) -> &Uint<L> {
        &self.0
    }

    /// Writes the fixed-width little-endian encoding into `out`
    /// (exactly [`Element::BYTES`] long).
    pub fn write_bytes(&self, out: &mut [u8]) -> Result<()> {
        encoding::write_le(&self.0, out)
    }

    /// The fixed-width little-endian encoding.
    #[cfg(feature = "alloc")]
    pub fn to_bytes(&self) -> alloc::vec::Vec<u8> {
        self.0.to_le_bytes().as_slice().to_vec()
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// Validates `x` as an element: `1 ≤ x < n²` and `gcd(x, n) = 1`.
    ///
    /// Variable-time: elements are public (ciphertexts).
    pub fn element(&self, x: Uint<L>) -> Result<Element<L>> {
        if x.is_zero_vartime() || x >= *self.n_squared() {
            return Err(Error::ElementOutOfRange);
        }
        let r: Uint<H> = x.rem_vartime(self.n_odd().as_nz_ref());
        if r.gcd_vartime(self.n()) != Uint::ONE {
            return Err(Error::ElementNotUnit);
        }
        Ok(Element(x))
    }

    /// Decodes and validates an element from exactly [`Element::BYTES`]
    /// little-endian bytes.
    pub fn element_from_bytes(&self, bytes: &[u8]) -> Result<Element<L>> {
        self.element(encoding::read_le(bytes)?)
    }

    /// Montgomery form of an element.
    pub(crate) fn to_monty(&self, e: &Element<L>) -> FixedMontyForm<L> {
        FixedMontyForm::new(&e.0, self.monty_sq())
    }

    /// Element from a Montgomery form (its canonical value).
    ///
    /// Only for results of group operations on elements, which stay units.
    pub(crate) fn from_monty(m: &FixedMontyForm<L>) -> Element<L> {
        Element(m.retrieve())
    }
}
