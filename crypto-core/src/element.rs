//! Validated elements of `Z*_{n²}`: the halves of a ciphertext.

use crypto_bigint::{Uint, modular::FixedMontyForm};

use crate::{Error, Params, Result, encoding, monty::RawMonty};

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

    /// Validates many elements at once: each must be in `[1, n²)`, and the
    /// unit check is done once on their product modulo `n` (a product of
    /// residues is a unit modulo `n` exactly when every factor is). Per
    /// element one Montgomery reduction modulo `n` and one product modulo
    /// `n` — together under half the word products of one product modulo
    /// `n²` — and one gcd in all, instead of a gcd each; on failure the
    /// elements are checked one by one so that the error is the one
    /// [`Params::element`] would give for the first bad element.
    ///
    /// Variable-time: elements are public (ciphertexts).
    pub fn validate_batch(&self, xs: &[Uint<L>]) -> Result<()> {
        let mut acc = UnitCheck::new(self);
        for x in xs {
            if x.is_zero_vartime() || x >= self.n_squared() {
                return Err(Error::ElementOutOfRange);
            }
            acc.push(x);
        }
        acc.finish(xs.iter().copied())
    }

    /// Decodes and validates `N` elements from their byte encodings with
    /// one unit check (see [`Params::validate_batch`]).
    pub fn elements_from_bytes_batch<const N: usize>(
        &self,
        bytes: [&[u8]; N],
    ) -> Result<[Element<L>; N]> {
        let mut xs = [Uint::<L>::ZERO; N];
        for (x, b) in xs.iter_mut().zip(bytes) {
            *x = encoding::read_le(b)?;
        }
        self.validate_batch(&xs)?;
        Ok(xs.map(Element))
    }

    /// Decodes and validates many elements with one unit check (see
    /// [`Params::validate_batch`]).
    #[cfg(feature = "alloc")]
    pub fn elements_from_bytes_many(&self, bytes: &[&[u8]]) -> Result<alloc::vec::Vec<Element<L>>> {
        let xs = bytes
            .iter()
            .map(|b| encoding::read_le::<L>(b))
            .collect::<Result<alloc::vec::Vec<_>>>()?;
        self.validate_batch(&xs)?;
        Ok(xs.into_iter().map(Element).collect())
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

/// A batched unit check: the running product modulo `n` of the pushed
/// values, each reduced modulo `n` by one Montgomery reduction (so up to a
/// power of `2^{-w}`, a unit), and one gcd at the end.
pub(crate) struct UnitCheck<'p, const H: usize, const L: usize> {
    params: &'p Params<H, L>,
    mt: RawMonty<'p, H>,
    acc: Uint<H>,
}

impl<'p, const H: usize, const L: usize> UnitCheck<'p, H, L> {
    pub(crate) fn new(params: &'p Params<H, L>) -> Self {
        let mt = RawMonty::new(params.monty_n());
        Self {
            params,
            acc: mt.one(),
            mt,
        }
    }

    /// Multiplies in `x < n²`.
    pub(crate) fn push(&mut self, x: &Uint<L>) {
        let (lo, hi) = split_halves::<H, L>(x);
        self.acc = self.mt.mul(&self.acc, &self.mt.reduce_wide(&lo, &hi));
    }

    /// `Ok` when the product is prime to `n`; otherwise the error
    /// [`Params::element`] gives for the first bad value of `xs` (the
    /// values pushed).
    pub(crate) fn finish(self, xs: impl Iterator<Item = Uint<L>>) -> Result<()> {
        if self.acc.gcd_vartime(self.params.n()) == Uint::ONE {
            return Ok(());
        }
        for x in xs {
            self.params.element(x)?;
        }
        Err(Error::ElementNotUnit)
    }
}

/// The low and high `H` words of `x` (`L = 2·H`).
pub(crate) fn split_halves<const H: usize, const L: usize>(x: &Uint<L>) -> (Uint<H>, Uint<H>) {
    let w = x.as_words();
    let mut lo = [0 as crypto_bigint::Word; H];
    let mut hi = [0 as crypto_bigint::Word; H];
    lo.copy_from_slice(&w[..H]);
    hi.copy_from_slice(&w[H..2 * H]);
    (Uint::from_words(lo), Uint::from_words(hi))
}
