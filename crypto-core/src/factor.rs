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
        let mt = crate::monty::RawMonty::new(self.h.params());
        Element(self.apply_raw(&mt, &e.0))
    }

    /// The factor in Montgomery form.
    #[cfg(feature = "alloc")]
    pub(crate) fn monty(&self) -> FixedMontyForm<L> {
        self.h
    }

    /// The factor's value (canonical, below `n²`).
    pub(crate) fn value(&self) -> Uint<L> {
        self.h.retrieve()
    }

    /// `h · x` for a raw value `x < n²` (the same product as
    /// [`Factor::apply`]).
    pub(crate) fn apply_raw(&self, mt: &crate::monty::RawMonty<'_, L>, x: &Uint<L>) -> Uint<L> {
        mt.mul(x, self.h.as_montgomery())
    }

    /// [`Factor::apply`] on a candidate (the product is a unit exactly when
    /// the candidate is).
    pub fn apply_candidate(&self, c: &crate::Candidate<L>) -> crate::Candidate<L> {
        let mt = crate::monty::RawMonty::new(self.h.params());
        crate::multiexp::candidate(self.apply_raw(&mt, c.as_uint()))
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

    /// A table of `h^{2^i}` for `i < bits` (`bits ≤ 64`), so that many
    /// powers of the same factor by public exponents cost one product per
    /// set bit: what the image user needs once per pixel.
    pub fn power_table(&self, bits: u32) -> PowerTable<L> {
        let bits = bits.min(64) as usize;
        let mut powers = [self.h; 64];
        for i in 1..bits {
            powers[i] = powers[i - 1].square();
        }
        PowerTable { powers, bits }
    }
}

/// A [`Factor`] prepared for products `h · Π c_i^{k_i}` whose public
/// exponents always sum to the same total `S` (the public cloud's
/// interpolation weights sum to `2^{3q}`): the bases' canonical values are
/// fed into the product as if they were Montgomery representatives, and the
/// resulting constant `R^{S−1}` is folded into the factor once, so a product
/// costs no conversions into or out of Montgomery form (9 of about 100
/// Montgomery products for 8 bases of 24-bit weights).
///
/// Secret-derived: zeroizes on drop, redacted `Debug`.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct ProductFactor<const L: usize> {
    /// The Montgomery form whose representative is `h·R^S`.
    z: FixedMontyForm<L>,
    #[zeroize(skip)]
    sum: u64,
}

impl<const L: usize> fmt::Debug for ProductFactor<L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ProductFactor(sum {}, <redacted>)", self.sum)
    }
}

impl<const L: usize> Factor<L> {
    /// Prepares this factor for products whose exponents sum to `sum`
    /// (`sum ≥ 1`; a public value: the one exponentiation it costs is
    /// variable-time in `sum` only).
    pub fn for_products(&self, sum: u64) -> Result<ProductFactor<L>> {
        if sum == 0 {
            return Err(Error::Empty);
        }
        let params = self.h.params();
        // The form whose value is R (its representative is R² mod m).
        let r = FixedMontyForm::from_montgomery(*params.r2(), params);
        let corr = r.pow_vartime(&Uint::<1>::from_u64(sum - 1));
        Ok(ProductFactor {
            z: self.h * corr,
            sum,
        })
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// A [`ProductFactor`] of the factor 1: `Π c_i^{k_i}` for public
    /// exponents summing to `sum` (`sum ≥ 1`), the conversions into and out
    /// of Montgomery form folded into one product (one instead of one per
    /// base and one more), the same value as
    /// [`Params::multi_pow_candidates_vartime`]. Interpolation weights sum
    /// to a constant, so one such factor serves every sample of a render.
    pub fn product_factor(&self, sum: u64) -> Result<ProductFactor<L>> {
        Factor::new(FixedMontyForm::one(self.monty_sq())).for_products(sum)
    }
}

impl<const L: usize> ProductFactor<L> {
    /// The total the exponents must sum to.
    pub fn sum(&self) -> u64 {
        self.sum
    }

    /// `h · Π c_i^{k_i}` for candidates `c_i` and public exponents summing
    /// to [`ProductFactor::sum`] (otherwise [`Error::ExponentSum`]); the
    /// same value as `apply_candidate` of `multi_pow_candidates_vartime`.
    ///
    /// **Variable-time in the exponents**, as
    /// [`Params::multi_pow_vartime`]; constant-time in the factor.
    pub fn apply_product_vartime(
        &self,
        terms: &[(crate::Candidate<L>, u64)],
    ) -> Result<crate::Candidate<L>> {
        let mut total = 0u64;
        for (_, k) in terms {
            total = total.checked_add(*k).ok_or(Error::ExponentSum)?;
        }
        if total != self.sum {
            return Err(Error::ExponentSum);
        }
        let mt = crate::monty::RawMonty::new(self.z.params());
        // y = Π c_i^{k_i} · R^{1−S} (as a representative); y·(h·R^S)·R⁻¹.
        let y = crate::multiexp::straus_joint(&mt, terms, true);
        Ok(crate::multiexp::candidate(
            mt.mul(&y, self.z.as_montgomery()),
        ))
    }
}

/// Precomputed squarings of a [`Factor`] (see [`Factor::power_table`]).
/// Secret-derived: zeroizes on drop, redacted `Debug`.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct PowerTable<const L: usize> {
    powers: [FixedMontyForm<L>; 64],
    #[zeroize(skip)]
    bits: usize,
}

impl<const L: usize> fmt::Debug for PowerTable<L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PowerTable({} bits, <redacted>)", self.bits)
    }
}

impl<const L: usize> PowerTable<L> {
    /// `h^k · e` for a public `k < 2^bits`.
    ///
    /// **Variable-time in `k`** (one product per set bit): `k` must be a
    /// value the caller may reveal, such as the image user's public weight
    /// sums. The factor itself is handled in constant time.
    pub fn apply_pow_vartime(&self, k: u64, e: &Element<L>) -> Result<Element<L>> {
        if self.bits < 64 && k >> self.bits != 0 {
            return Err(Error::ExponentTooLarge);
        }
        // Feeding e's canonical value as a Montgomery representative: the
        // products keep it, and `as_montgomery` reads back exactly h^k·e.
        let mut acc = FixedMontyForm::from_montgomery(e.0, self.powers[0].params());
        let mut k = k;
        let mut i = 0;
        while k != 0 {
            if k & 1 == 1 {
                acc *= self.powers[i];
            }
            k >>= 1;
            i += 1;
        }
        Ok(Element(*acc.as_montgomery()))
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
    /// Refuses an `e1`-part congruent to ±1 modulo n: `e1 = 1 + k·n` turns
    /// every secret exponent into a plaintext shift (`(1, 1 + D·n)` decrypts
    /// to a chosen `D` under any key; `(1 + n, 1)` decrypts to `−x_{j1} mod
    /// n`, a share's residue), and `g^r` is never such a value. Every
    /// exponentiation by a secret share goes through this check. Variable
    /// time: `e1` is public.
    pub fn check_e1(&self, e1: &Element<L>) -> Result<()> {
        let r: Uint<H> = e1.0.rem(self.n_odd().as_nz_ref());
        let n_minus_1 = self.n().wrapping_sub(&Uint::ONE);
        if r == Uint::ONE || r == n_minus_1 {
            return Err(Error::DegenerateE1);
        }
        Ok(())
    }

    /// `x⁻¹ mod n²` for a public unit `x`, in variable time: `y₀ = x⁻¹ mod
    /// n` by a half-size inversion, then one Hensel step `y = y₀·(2 − x·y₀)`
    /// (`x·y₀ = 1 + k·n` gives `x·y = 1 − k²n² ≡ 1 mod n²`): about a third
    /// of the cost of inverting modulo `n²` directly.
    fn invert_public(&self, mt: &crate::monty::RawMonty<'_, L>, x: &Uint<L>) -> Result<Uint<L>> {
        let r: Uint<H> = x.rem_vartime(self.n_odd().as_nz_ref());
        let y0 = Option::<Uint<H>>::from(r.invert_odd_mod_vartime(self.n_odd()))
            .ok_or(Error::ElementNotUnit)?;
        let y0m = mt.enter(&y0.resize());
        let m = self.monty_sq().modulus().as_nz_ref();
        let two = mt.one().add_mod(&mt.one(), m);
        let t = two.sub_mod(&mt.mul(&mt.enter(x), &y0m), m);
        Ok(mt.leave(&mt.mul(&y0m, &t)))
    }

    /// `base^e` for a public `base` (canonical) and a secret `e < 2^bits`,
    /// as a Montgomery representative: the secret-power backend
    /// ([`crate::SECRET_POWER_BACKEND`]), constant-time in `e`.
    pub(crate) fn pow_secret<const W: usize>(
        &self,
        base: &Uint<L>,
        e: &Uint<W>,
        bits: u32,
    ) -> Uint<L> {
        let mt = self.raw_monty();
        #[cfg(feature = "openssl")]
        if let Some(p) = crate::openssl_pow::pow_ct(base, e, bits, self.n_squared()) {
            return mt.enter(&p);
        }
        mt.pow_ct_bits(&mt.enter(base), e, bits)
    }

    /// [`Params::pow_signed_raw`] of many bases by one exponent: each base
    /// checked and (by mask) inverted as there, then the powers eight at a
    /// time on the AVX-512 IFMA code where this CPU has it (`ifma`), else
    /// one by one on the secret-power backend. The same results, in order.
    #[cfg(feature = "alloc")]
    pub(crate) fn pow_signed_many<const W: usize>(
        &self,
        bases: &[Uint<L>],
        magnitude: &Uint<W>,
        negative: Choice,
        bits: u32,
    ) -> alloc::vec::Vec<Result<FixedMontyForm<L>>> {
        let mt = self.raw_monty();
        let signed: alloc::vec::Vec<Result<Uint<L>>> = bases
            .iter()
            .map(|base| {
                self.check_e1(&Element(*base))?;
                Ok(base.ct_select(&self.invert_public(&mt, base)?, negative))
            })
            .collect();
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        if let Some(ifma) = crate::ifma::Ifma::new(self.monty_sq()) {
            use crate::ifma::LANES;
            let ok: alloc::vec::Vec<usize> =
                (0..signed.len()).filter(|i| signed[*i].is_ok()).collect();
            let mut powers = alloc::vec![Uint::<L>::ZERO; signed.len()];
            for group in ok.chunks(LANES) {
                let mut lanes = [Uint::<L>::ONE; LANES];
                for (lane, i) in lanes.iter_mut().zip(group) {
                    if let Ok(b) = &signed[*i] {
                        *lane = *b;
                    }
                }
                let mut out = ifma.pow(&lanes, magnitude, bits);
                for (p, i) in out.iter().zip(group) {
                    powers[*i] = *p;
                }
                out.iter_mut().for_each(Zeroize::zeroize);
            }
            return signed
                .into_iter()
                .zip(powers)
                .map(|(b, mut p)| {
                    let out = b.map(|_| FixedMontyForm::new(&p, self.monty_sq()));
                    p.zeroize();
                    out
                })
                .collect();
        }
        signed
            .into_iter()
            .map(|b| {
                Ok(FixedMontyForm::from_montgomery(
                    self.pow_secret(&b?, magnitude, bits),
                    self.monty_sq(),
                ))
            })
            .collect()
    }

    /// `base^{±magnitude}`, constant-time in `magnitude` (up to the public
    /// bound `bits`) and in the sign: `base` is public, so its inverse is
    /// computed in variable time, and the sign picks `base` or `base⁻¹` by
    /// mask before one constant-time exponentiation (no inversion of the
    /// secret power) by [`Params::pow_secret`].
    pub(crate) fn pow_signed<const W: usize>(
        &self,
        base: &Element<L>,
        magnitude: &Uint<W>,
        negative: Choice,
        bits: u32,
    ) -> Result<FixedMontyForm<L>> {
        self.pow_signed_raw(&base.0, magnitude, negative, bits)
    }

    /// [`Params::pow_signed`] on a value below `n²` that need not be known
    /// to be a unit: a non-unit fails the inversion
    /// ([`Error::ElementNotUnit`]), which every signed power performs.
    pub(crate) fn pow_signed_raw<const W: usize>(
        &self,
        base: &Uint<L>,
        magnitude: &Uint<W>,
        negative: Choice,
        bits: u32,
    ) -> Result<FixedMontyForm<L>> {
        self.check_e1(&Element(*base))?;
        let mt = self.raw_monty();
        let b = base.ct_select(&self.invert_public(&mt, base)?, negative);
        Ok(FixedMontyForm::from_montgomery(
            self.pow_secret(&b, magnitude, bits),
            self.monty_sq(),
        ))
    }
}
