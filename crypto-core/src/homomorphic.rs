//! `ServerSum`, `ServerScalMul` and products `Π E_i^{c_i}` (the 3DCrypt paper):
//! the operations rendering is built on.

use crypto_bigint::{
    Choice, MultiExponentiateBoundedExp, Uint, ctutils::CtSelect, modular::FixedMontyForm,
};

use crate::{Ciphertext, Element, Error, Params, Result, factor::check_bound};

impl<const H: usize, const L: usize> Params<H, L> {
    /// `a · b mod n²`.
    pub fn mul_elements(&self, a: &Element<L>, b: &Element<L>) -> Element<L> {
        let am = FixedMontyForm::from_montgomery(a.0, self.monty_sq());
        let bm = self.to_monty(b);
        Element(*(am * bm).as_montgomery())
    }

    /// `a⁻¹ mod n²` (elements are units, so it exists).
    pub fn invert_element(&self, a: &Element<L>) -> Result<Element<L>> {
        Option::<FixedMontyForm<L>>::from(self.to_monty(a).invert())
            .map(|m| Self::from_monty(&m))
            .ok_or(Error::ElementNotUnit)
    }

    /// `e^k` for `k < 2^bits` (`bits ≤ 64`); constant-time in `k` for a
    /// given bound.
    pub fn pow_element_bounded(&self, e: &Element<L>, k: u64, bits: u32) -> Result<Element<L>> {
        check_bound(k, bits)?;
        let m = self
            .to_monty(e)
            .pow_bounded_exp(&Uint::<1>::from_u64(k), bits);
        Ok(Self::from_monty(&m))
    }

    /// `e^k` for a signed 64-bit `k` (negative: the inverse's power);
    /// constant-time in `k`, sign included.
    pub fn pow_element_signed(&self, e: &Element<L>, k: i64) -> Result<Element<L>> {
        let p = self
            .to_monty(e)
            .pow_bounded_exp(&Uint::<1>::from_u64(k.unsigned_abs()), 64);
        let inv = Option::<FixedMontyForm<L>>::from(p.invert()).ok_or(Error::ElementNotUnit)?;
        #[allow(clippy::cast_sign_loss)]
        let neg = Choice::from_u64_lsb((k as u64) >> 63);
        Ok(Self::from_monty(&p.ct_select(&inv, neg)))
    }

    /// `e^c` for a full-width exponent `c`; constant-time in `c` (costs the
    /// full bit width of `Uint<E>`).
    pub fn pow_element<const E: usize>(&self, e: &Element<L>, c: &Uint<E>) -> Element<L> {
        Self::from_monty(&self.to_monty(e).pow(c))
    }

    /// `Π e_i^{k_i}` for exponents `k_i < 2^bits` (`bits ≤ 64`), by
    /// crypto-bigint's simultaneous multi-exponentiation: `bits` squarings
    /// shared by all bases.
    pub fn multi_pow_bounded<const N: usize>(
        &self,
        terms: &[(Element<L>, u64); N],
        bits: u32,
    ) -> Result<Element<L>> {
        if N == 0 {
            return Err(Error::Empty);
        }
        let mut arr = [(FixedMontyForm::one(self.monty_sq()), Uint::<1>::ZERO); N];
        for (dst, (e, k)) in arr.iter_mut().zip(terms) {
            check_bound(*k, bits)?;
            *dst = (self.to_monty(e), Uint::from_u64(*k));
        }
        let m = FixedMontyForm::<L>::multi_exponentiate_bounded_exp(&arr, bits);
        Ok(Self::from_monty(&m))
    }

    /// Slice version of [`Params::multi_pow_bounded`].
    #[cfg(feature = "alloc")]
    pub fn multi_pow_bounded_slice(
        &self,
        terms: &[(Element<L>, u64)],
        bits: u32,
    ) -> Result<Element<L>> {
        if terms.is_empty() {
            return Err(Error::Empty);
        }
        let mut v = alloc::vec::Vec::with_capacity(terms.len());
        for (e, k) in terms {
            check_bound(*k, bits)?;
            v.push((self.to_monty(e), Uint::<1>::from_u64(*k)));
        }
        let m = FixedMontyForm::<L>::multi_exponentiate_bounded_exp(v.as_slice(), bits);
        Ok(Self::from_monty(&m))
    }

    /// **The shared-e1 leak, as an operation.** For two `e2` that carry the
    /// same mask `M` (same `e1` and key: every voxel of a shared-e1 volume),
    /// `e2_v · e2_w⁻¹ = 1 + (D_v − D_w)·n`, so this returns `D_v − D_w mod n`
    /// without any key. For `e2` under different masks (fresh randomness)
    /// it fails with the opaque [`Error::Decryption`] (the quotient is not
    /// `≡ 1 mod n`, except with negligible probability).
    ///
    /// Exists to demonstrate and test the leak (SECURITY.md, the shared-e1 leak); it is no
    /// weakness of the scheme beyond what that layout already gives away.
    pub fn difference_under_shared_mask(
        &self,
        e2_v: &Element<L>,
        e2_w: &Element<L>,
    ) -> Result<Uint<H>> {
        let w_inv = self.invert_element(e2_w)?;
        self.l_function(self.mul_elements(e2_v, &w_inv).as_uint())
    }

    /// `ServerSum(E(D1), E(D2)) = E(D1 + D2)`: component-wise product.
    pub fn add(&self, a: &Ciphertext<L>, b: &Ciphertext<L>) -> Ciphertext<L> {
        Ciphertext::new(
            self.mul_elements(&a.e1, &b.e1),
            self.mul_elements(&a.e2, &b.e2),
        )
    }

    /// `ServerScalMul(c, E(D)) = E(c·D)` for a full-width public `c`.
    pub fn scalar_mul<const E: usize>(&self, ct: &Ciphertext<L>, c: &Uint<E>) -> Ciphertext<L> {
        Ciphertext::new(self.pow_element(&ct.e1, c), self.pow_element(&ct.e2, c))
    }

    /// `ServerScalMul` with a small exponent `c < 2^bits` (`bits ≤ 64`).
    pub fn scalar_mul_bounded(
        &self,
        ct: &Ciphertext<L>,
        c: u64,
        bits: u32,
    ) -> Result<Ciphertext<L>> {
        Ok(Ciphertext::new(
            self.pow_element_bounded(&ct.e1, c, bits)?,
            self.pow_element_bounded(&ct.e2, c, bits)?,
        ))
    }

    /// `ServerScalMul` with a signed 64-bit exponent: `E(c·D mod n)`.
    pub fn scalar_mul_signed(&self, ct: &Ciphertext<L>, c: i64) -> Result<Ciphertext<L>> {
        Ok(Ciphertext::new(
            self.pow_element_signed(&ct.e1, c)?,
            self.pow_element_signed(&ct.e2, c)?,
        ))
    }

    /// `Π E_i^{c_i} = E(Σ c_i·D_i)` for `c_i < 2^bits`, by multi-exponentiation
    /// of both components.
    pub fn product_bounded<const N: usize>(
        &self,
        terms: &[(Ciphertext<L>, u64); N],
        bits: u32,
    ) -> Result<Ciphertext<L>> {
        let e1s = terms.map(|(c, k)| (c.e1, k));
        let e2s = terms.map(|(c, k)| (c.e2, k));
        Ok(Ciphertext::new(
            self.multi_pow_bounded(&e1s, bits)?,
            self.multi_pow_bounded(&e2s, bits)?,
        ))
    }
}
