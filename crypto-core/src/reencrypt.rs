//! `ServerReEnc` (the 3DCrypt paper): the public cloud's second encryption stage.

use core::fmt;

use crypto_bigint::Uint;
use zeroize::Zeroize;

use crate::{
    Ciphertext, Element, Error, Factor, Params, Result, ServerKey, element::split_halves,
    monty::RawMonty,
};

impl<const H: usize, const L: usize> Params<H, L> {
    /// `ServerReEnc((ê1, ê2), x_{i2})`: `e2 = ê1^{x_{i2}} · ê2 = g^{r·x}·(1 + D·n)`.
    pub fn reencrypt<const W: usize>(
        &self,
        ct: &Ciphertext<L>,
        key: &ServerKey<W>,
    ) -> Result<Ciphertext<L>> {
        let f = self.reencryption_factor(&ct.e1, key)?;
        Ok(Ciphertext::new(ct.e1, f.apply(&ct.e2)))
    }

    /// [`Params::reencrypt`] of many ciphertexts under one server key (the
    /// per-voxel layout's ingest): the same results, in order, with the
    /// powers computed eight at a time on CPUs with AVX-512 IFMA (one by one
    /// elsewhere), as [`Params::predecrypt_many`]'s. A ciphertext whose `e1`
    /// is not an element fails alone, with the error
    /// [`Params::reencrypt`] gives.
    #[cfg(feature = "alloc")]
    pub fn reencrypt_many<const W: usize>(
        &self,
        cts: &[Ciphertext<L>],
        key: &ServerKey<W>,
    ) -> alloc::vec::Vec<Result<Ciphertext<L>>> {
        self.apply_share_many(cts, key, false)
    }

    /// The re-encryption factor `e1^{x_{i2}}` for a shared `e1`: computed once
    /// per volume, then [`Factor::apply`] re-encrypts each `e2` with one
    /// multiplication.
    pub fn reencryption_factor<const W: usize>(
        &self,
        e1: &Element<L>,
        key: &ServerKey<W>,
    ) -> Result<Factor<L>> {
        self.check_fingerprint(&key.fingerprint())?;
        Ok(Factor::new(self.pow_signed(
            e1,
            key.magnitude(),
            key.is_negative(),
            key.exponent_bits::<H, L>()?,
        )?))
    }
}

/// `ServerReEnc` of many `e2` of the shared-e1 layout by one
/// re-encryption factor `K = e1^{x_{i2}}`, each input validated as an
/// element (as [`Params::element`]) on the way.
///
/// Splitting `e2 = lo + n·hi` (`lo = e2 mod n`) gives
/// `e2·K ≡ lo·K + n·(hi·(K mod n) mod n) (mod n²)`: the first term depends
/// on `lo` alone, the second is one product modulo `n`. Every `e2` of a
/// shared-layout volume has the same `lo` (its mask's, `M mod n`), so
/// `lo·K` and the unit check (`e2` is a unit exactly when `lo` is) are done
/// once per distinct `lo` — once per volume and instance — and each
/// further `e2` costs a Montgomery reduction, an exact division by `n`, a
/// product modulo `n` and an `n × n` product: about 1,280 word products at
/// 1024-bit `n` against 2,048 for the product modulo `n²` plus 768 for a
/// batched unit check. The result is always `e2·K mod n²`, whatever the
/// inputs (a new `lo` just costs the slow path once).
///
/// Nothing here reads a plaintext: a common `lo` is visible to anyone
/// holding two ciphertexts (it is part of the layout's leak, SECURITY.md),
/// and the arithmetic on it is that of one product. The factor's values
/// stay in constant-time arithmetic and are zeroized on drop.
pub struct SharedReencryptor<'a, const H: usize, const L: usize> {
    params: &'a Params<H, L>,
    factor: &'a Factor<L>,
    /// `(K mod n)·R mod n` (`R = 2^{wH}`), for products modulo `n`.
    k_lo: Uint<H>,
    /// For the last `lo` seen: `lo·R⁻¹ mod n` (what a reduction of an `e2`
    /// gives), `lo`, and `lo·K mod n²` split as `t_lo + n·t_hi`.
    cached: Option<Cached<H>>,
}

#[derive(Clone)]
struct Cached<const H: usize> {
    rho: Uint<H>,
    lo: Uint<H>,
    t_lo: Uint<H>,
    t_hi: Uint<H>,
}

impl<const H: usize, const L: usize> fmt::Debug for SharedReencryptor<'_, H, L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SharedReencryptor(<redacted>)")
    }
}

/// A copy carries the constants for the last `lo` seen (so that parallel
/// workers cloned from one warmed re-encryptor skip the slow path).
impl<const H: usize, const L: usize> Clone for SharedReencryptor<'_, H, L> {
    fn clone(&self) -> Self {
        Self {
            params: self.params,
            factor: self.factor,
            k_lo: self.k_lo,
            cached: self.cached.clone(),
        }
    }
}

impl<const H: usize, const L: usize> Drop for SharedReencryptor<'_, H, L> {
    fn drop(&mut self) {
        self.k_lo.zeroize();
        if let Some(c) = &mut self.cached {
            c.t_lo.zeroize();
            c.t_hi.zeroize();
        }
    }
}

impl<'a, const H: usize, const L: usize> SharedReencryptor<'a, H, L> {
    /// A re-encryptor by `factor` ([`Params::reencryption_factor`] of the
    /// volume's shared `e1`).
    pub fn new(params: &'a Params<H, L>, factor: &'a Factor<L>) -> Self {
        let mut k = factor.value();
        let mut k_mod_n: Uint<H> = k.rem(params.n_odd().as_nz_ref());
        let k_lo = RawMonty::new(params.monty_n()).enter(&k_mod_n);
        k.zeroize();
        k_mod_n.zeroize();
        Self {
            params,
            factor,
            k_lo,
            cached: None,
        }
    }

    /// `e2·K mod n²` for an `e2` given as an integer, which must be an
    /// element (`1 ≤ e2 < n²`, a unit): otherwise the error
    /// [`Params::element`] gives.
    pub fn reencrypt_e2(&mut self, e2: &Uint<L>) -> Result<Element<L>> {
        let p = self.params;
        if e2.is_zero_vartime() || e2 >= p.n_squared() {
            return Err(Error::ElementOutOfRange);
        }
        let mt = RawMonty::new(p.monty_n());
        let (x_lo, x_hi) = split_halves::<H, L>(e2);
        let rho = mt.reduce_wide(&x_lo, &x_hi);
        if self.cached.as_ref().is_none_or(|c| c.rho != rho) {
            self.cached = Some(self.cache_for(rho)?);
        }
        let Some(c) = &self.cached else {
            return Err(Error::ElementOutOfRange);
        };
        // hi = (e2 − lo)/n exactly: e2 − lo is a multiple of n below n², so
        // its low words times n⁻¹ mod 2^{wH} give it.
        let low: Uint<H> = e2.wrapping_sub(&c.lo.resize()).resize();
        let hi = low.wrapping_mul(p.n_inv_mod_r());
        let u = mt.mul(&hi, &self.k_lo);
        let s = c.t_hi.add_mod(&u, p.n_odd().as_nz_ref());
        // t_lo < n and n·s ≤ n·(n − 1): the sum is below n².
        Ok(Element(p.times_n(&s).wrapping_add(&c.t_lo.resize())))
    }

    /// [`SharedReencryptor::reencrypt_e2`] of an `e2` given as its
    /// [`Element::BYTES`] little-endian bytes.
    pub fn reencrypt_bytes(&mut self, bytes: &[u8]) -> Result<Element<L>> {
        self.reencrypt_e2(&crate::encoding::read_le(bytes)?)
    }

    /// The constants for the `lo` with `lo·R⁻¹ ≡ rho`, after checking that
    /// it is a unit.
    fn cache_for(&self, rho: Uint<H>) -> Result<Cached<H>> {
        let p = self.params;
        let lo = RawMonty::new(p.monty_n()).enter(&rho);
        if lo.gcd_vartime(p.n()) != Uint::ONE {
            return Err(Error::ElementNotUnit);
        }
        let mut t = self.factor.apply_raw(&p.raw_monty(), &lo.resize());
        let (mut t_hi, t_lo) = t.div_rem(p.n_odd().as_nz_ref());
        t.zeroize();
        let out = Cached {
            rho,
            lo,
            t_lo,
            t_hi: t_hi.resize(),
        };
        t_hi.zeroize();
        Ok(out)
    }
}
