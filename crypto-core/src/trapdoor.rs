//! The factorisation of `n`: decryption from `e2` alone, by the Chinese
//! remainder theorem (Paillier's fast decryption, on the BCP scheme).
//!
//! Every ciphertext of an instance has `e2 = y·(1 + D·n)` with `y` in the
//! group `⟨g⟩` (`y = h^r` for any key `h = g^x` of the instance, and
//! products and powers of such ciphertexts keep the form). Modulo `p²`,
//! `g = −a^{2n}` has order dividing `2p′ = p − 1` (`a^{2n}` lies in the
//! subgroup of order `p′`), so `y^{p−1} ≡ 1` and
//! `e2^{p−1} ≡ (1 + D·n)^{p−1} ≡ 1 + (p − 1)·D·q·p (mod p²)`: with
//! `L_p(u) = (u − 1)/p`, `D ≡ −L_p(e2^{p−1} mod p²)·q⁻¹ (mod p)`, likewise
//! modulo `q`, and `D mod n` follows by CRT. No key and no `e1` are needed,
//! and the two exponentiations have exponents of `|n|/2` bits modulo
//! moduli of `|n|` bits: about a quarter of the work of
//! `e1^{x}` modulo `n²` with a `|n|`-bit `x`.
//!
//! Whoever holds a [`Trapdoor`] decrypts every ciphertext of its instance,
//! under every key of it, as the instance's master secret does; SECURITY.md
//! says to whom the KMA gives one (the private cloud, for the opacity
//! instance only, whose master secret it already holds).

use core::fmt;

use crypto_bigint::{
    Choice, Odd, Uint,
    ctutils::{CtEq, CtLt},
    modular::{FixedMontyForm, FixedMontyParams},
};
use zeroize::{Zeroize, ZeroizeOnDrop};

#[cfg(feature = "alloc")]
use alloc::vec::Vec;

use crate::{Candidate, Error, Fingerprint, Params, Result, monty::RawMonty};

/// The factorisation `n = p·q` of one instance's modulus, with what its
/// CRT decryption precomputes. Zeroizes on drop, prints redacted `Debug`,
/// implements no `PartialEq`; every use is constant-time in `p`, `q` and
/// the plaintext.
#[derive(Clone, Zeroize, ZeroizeOnDrop)]
pub struct Trapdoor<const H: usize> {
    p: Half<H>,
    q: Half<H>,
    /// `p⁻¹ mod q`, Montgomery form modulo `q`.
    p_inv_mod_q: FixedMontyForm<H>,
    /// Public bound on the bits of `p − 1` and `q − 1` (half of `n`'s,
    /// for the balanced primes [`Params::generate`] draws).
    exponent_bits: u32,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
}

/// One prime's part of the decryption.
#[derive(Clone, Zeroize)]
struct Half<const H: usize> {
    prime: Uint<H>,
    /// `prime − 1`, the exponent.
    exponent: Uint<H>,
    /// Montgomery parameters modulo `prime²`.
    square: FixedMontyParams<H>,
    /// `R³ mod prime²` (`R = 2^{64H}`): brings the high half of `e2` into
    /// Montgomery form with one product.
    r3: Uint<H>,
    /// Montgomery parameters modulo `prime`.
    modp: FixedMontyParams<H>,
    /// `prime⁻¹ mod R`: `L_p` as an exact division by multiplication.
    inv: Uint<H>,
    /// `−other⁻¹ mod prime`, Montgomery form modulo `prime`.
    neg_other_inv: FixedMontyForm<H>,
}

impl<const H: usize> fmt::Debug for Trapdoor<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Trapdoor")
            .field("params", &self.fingerprint)
            .field("factors", &"<redacted>")
            .finish()
    }
}

impl<const H: usize> Half<H> {
    /// The part of `prime`, `other` being the cofactor; `None` unless both
    /// are odd, above 1 and distinct, and `prime² < 2^{64H}`.
    fn new(prime: &Uint<H>, other: &Uint<H>) -> Option<Self> {
        let odd: Odd<Uint<H>> = Option::from(prime.to_odd())?;
        let (sq, hi) = prime.widening_mul(prime);
        if !bool::from(hi.is_zero()) || *prime <= Uint::ONE || prime == other {
            return None;
        }
        let sq_odd: Odd<Uint<H>> = Option::from(sq.to_odd())?;
        let square = FixedMontyParams::new(sq_odd);
        let modp = FixedMontyParams::new(odd);
        let mt = RawMonty::new(&square);
        let r3 = mt.mul(square.r2(), square.r2());
        let inv: Uint<H> = Option::from(prime.invert_mod2k(Uint::<H>::BITS))?;
        let other_inv: FixedMontyForm<H> =
            Option::from(FixedMontyForm::new(other, &modp).invert())?;
        Some(Self {
            prime: *prime,
            exponent: prime.wrapping_sub(&Uint::ONE),
            square,
            r3,
            modp,
            inv,
            neg_other_inv: other_inv.neg(),
        })
    }

    /// The Montgomery form of `e2 = lo + hi·R` modulo `prime²`:
    /// `lo·R + hi·R²`, each one product (`x·y·R⁻¹` is exact for `x < R`,
    /// `y < prime²`).
    fn enter(&self, mt: &RawMonty<'_, H>, lo: &Uint<H>, hi: &Uint<H>) -> Uint<H> {
        let m = self.square.modulus().as_nz_ref();
        mt.mul(lo, self.square.r2())
            .add_mod(&mt.mul(hi, &self.r3), m)
    }

    /// `D mod prime` from `e2 = lo + hi·R`, and whether `e2` decrypted
    /// (`e2^{prime−1} ≡ 1 (mod prime)`).
    fn decrypt(&self, lo: &Uint<H>, hi: &Uint<H>, bits: u32) -> (Uint<H>, Choice) {
        let mt = RawMonty::new(&self.square);
        let mut base = self.enter(&mt, lo, hi);
        let mut u = self.power(&mt, &base, bits);
        base.zeroize();
        let out = self.finish(&u);
        u.zeroize();
        out
    }

    /// `base^{prime−1} mod prime²` (canonical) for a Montgomery
    /// representative `base`: OpenSSL's constant-time power with the
    /// modulus flagged secret where the crate has it (feature `openssl`),
    /// else this crate's.
    fn power(&self, mt: &RawMonty<'_, H>, base: &Uint<H>, bits: u32) -> Uint<H> {
        #[cfg(feature = "openssl")]
        {
            let mut canonical = mt.leave(base);
            let u = crate::openssl_pow::pow_ct_secret_modulus(
                &canonical,
                &self.exponent,
                bits,
                self.square.modulus().as_ref(),
            );
            canonical.zeroize();
            if let Some(u) = u {
                return u;
            }
        }
        mt.leave(&mt.pow_ct_bits(base, &self.exponent, bits))
    }

    /// [`Half::decrypt`] of many `(lo, hi)`: the powers eight at a time on
    /// the AVX-512 IFMA code where this CPU has it, else one by one. The
    /// same results, in order.
    #[cfg(feature = "alloc")]
    fn decrypt_many(&self, parts: &[(Uint<H>, Uint<H>)], bits: u32) -> Vec<(Uint<H>, Choice)> {
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        if let Some(ifma) = crate::ifma::Ifma::new(&self.square) {
            use crate::ifma::LANES;
            let mt = RawMonty::new(&self.square);
            let mut out = Vec::with_capacity(parts.len());
            for group in parts.chunks(LANES) {
                // The lanes take canonical residues (below prime²).
                let mut lanes = [Uint::<H>::ONE; LANES];
                for (lane, (lo, hi)) in lanes.iter_mut().zip(group) {
                    *lane = mt.leave(&self.enter(&mt, lo, hi));
                }
                let mut us = ifma.pow(&lanes, &self.exponent, bits);
                out.extend(us.iter().take(group.len()).map(|u| self.finish(u)));
                lanes.iter_mut().for_each(Zeroize::zeroize);
                us.iter_mut().for_each(Zeroize::zeroize);
            }
            return out;
        }
        parts
            .iter()
            .map(|(lo, hi)| self.decrypt(lo, hi, bits))
            .collect()
    }

    /// `D mod prime` from `u = e2^{prime−1} mod prime²`, and whether `e2`
    /// decrypted (`u ≡ 1 (mod prime)`).
    fn finish(&self, u: &Uint<H>) -> (Uint<H>, Choice) {
        // L_p(u) = (u − 1)/prime, exact when prime | u − 1.
        let (u1, borrow) = u.borrowing_sub(&Uint::ONE, crypto_bigint::Limb::ZERO);
        let t = u1.wrapping_mul(&self.inv);
        let ok = borrow.is_zero() & t.ct_lt(&self.prime) & t.wrapping_mul(&self.prime).ct_eq(&u1);
        let d = (FixedMontyForm::new(&t, &self.modp) * self.neg_other_inv).retrieve();
        (d, ok)
    }
}

impl<const H: usize> Trapdoor<H> {
    /// The trapdoor of `params` from its prime factors; refused
    /// ([`Error::InvalidKey`]) unless `p·q = n`, `p ≠ q`.
    pub fn new<const L: usize>(params: &Params<H, L>, p: &Uint<H>, q: &Uint<H>) -> Result<Self> {
        let t = Self::from_primes(p, q, params.fingerprint())?;
        t.check(params)?;
        Ok(t)
    }

    /// Precomputes for `p`, `q` claimed to factor the params named by
    /// `fingerprint` (checked against them by [`Trapdoor::check`]).
    fn from_primes(p: &Uint<H>, q: &Uint<H>, fingerprint: Fingerprint) -> Result<Self> {
        let (Some(hp), Some(hq)) = (Half::new(p, q), Half::new(q, p)) else {
            return Err(Error::InvalidKey);
        };
        // Bounded decryption reads `D mod p` as `D` for `D < 2^64`.
        if p.bit_width_vartime() <= 64 || q.bit_width_vartime() <= 64 {
            return Err(Error::InvalidKey);
        }
        let p_inv_mod_q: FixedMontyForm<H> =
            Option::from(FixedMontyForm::new(p, &hq.modp).invert()).ok_or(Error::InvalidKey)?;
        // The bit lengths of p and q are about public (half of n's).
        let exponent_bits = p.bit_width_vartime().max(q.bit_width_vartime());
        Ok(Self {
            p: hp,
            q: hq,
            p_inv_mod_q,
            exponent_bits,
            fingerprint,
        })
    }

    /// `φ(n)/2 = (p − 1)(q − 1)/2`, a multiple of the order of `g`.
    pub(crate) fn order_multiple(&self) -> Uint<H> {
        crate::params::phi_half(&self.p.prime, &self.q.prime)
    }

    /// Fingerprint of the parameters it factors.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// Checks that this factors `params`' `n` (and names them).
    pub fn check<const L: usize>(&self, params: &Params<H, L>) -> Result<()> {
        params.check_fingerprint(&self.fingerprint)?;
        let (n, hi) = self.p.prime.widening_mul(&self.q.prime);
        if bool::from(hi.is_zero() & n.ct_eq(params.n())) {
            Ok(())
        } else {
            Err(Error::InvalidKey)
        }
    }
}

impl<const H: usize, const L: usize> Params<H, L> {
    /// Decrypts a ciphertext of this instance from its `e2` alone, with the
    /// factorisation of `n` (see [`Trapdoor`]): two constant-time
    /// exponentiations by `p − 1` and `q − 1` modulo `p²` and `q²`.
    ///
    /// `e2` is a public [`Candidate`]. Every unit of `Z*_{n²}` is
    /// `y·(1 + D·n)` for some `y` of order dividing `λ(n)`, so every unit
    /// decrypts (as in Paillier's scheme: to `D` for a ciphertext of the
    /// instance, to some value for anything else); a non-unit fails with the
    /// opaque [`Error::Decryption`]. [`Error::ParamsMismatch`] or
    /// [`Error::InvalidKey`] when the trapdoor is not this instance's.
    pub fn decrypt_with_trapdoor(
        &self,
        e2: &Candidate<L>,
        trapdoor: &Trapdoor<H>,
    ) -> Result<Uint<H>> {
        trapdoor.check(self)?;
        let (lo, hi) = halves(e2);
        let bits = trapdoor.exponent_bits;
        let p = trapdoor.p.decrypt(&lo, &hi, bits);
        let q = trapdoor.q.decrypt(&lo, &hi, bits);
        trapdoor.combine(p, q)
    }

    /// Decrypts, from `e2` alone, a ciphertext whose plaintext is known to
    /// be at most `max` (the private cloud's opacities): `D mod p` from one
    /// constant-time exponentiation by `p − 1` modulo `p²`, half the work of
    /// [`Params::decrypt_with_trapdoor`], which needs `D mod q` too.
    ///
    /// `D mod p = D` for every `D ≤ max < 2^64 < p`. A value above `max` is
    /// refused with [`Error::PlaintextAboveBound`], a non-unit modulo `p²`
    /// with the opaque [`Error::Decryption`]. For a ciphertext of some
    /// `D > max` this refuses unless `D mod p ≤ max`, i.e. unless
    /// `D ∈ [k·p, k·p + max]` for some `k ≥ 1`: whoever could make such a
    /// ciphertext (knowing `D`, as the maker of any ciphertext not taken
    /// from the instance's own stores does) would find `p` as
    /// `gcd(D − v, n)` for one of the `max + 1` values `v`, so no one
    /// without the factorisation does, except by a chance of `max/p`.
    /// [`Error::ParamsMismatch`] or [`Error::InvalidKey`] if the trapdoor
    /// is not this instance's. Constant-time in `p`, `q` and the
    /// plaintext up to the result: only whether it decrypted and whether
    /// it is within `max` show.
    pub fn decrypt_bounded_with_trapdoor(
        &self,
        e2: &Candidate<L>,
        trapdoor: &Trapdoor<H>,
        max: u64,
    ) -> Result<u64> {
        trapdoor.check(self)?;
        let (lo, hi) = halves(e2);
        bounded(trapdoor.p.decrypt(&lo, &hi, trapdoor.exponent_bits), max)
    }

    /// [`Params::decrypt_bounded_with_trapdoor`] of many `e2`s: the same
    /// results, in order, with the exponentiations modulo `p²` computed
    /// eight at a time on CPUs with AVX-512 IFMA (elsewhere one by one).
    #[cfg(feature = "alloc")]
    pub fn decrypt_bounded_with_trapdoor_many(
        &self,
        e2s: &[Candidate<L>],
        trapdoor: &Trapdoor<H>,
        max: u64,
    ) -> Vec<Result<u64>> {
        if let Err(e) = trapdoor.check(self) {
            return e2s.iter().map(|_| Err(e)).collect();
        }
        let parts: Vec<(Uint<H>, Uint<H>)> = e2s.iter().map(halves).collect();
        trapdoor
            .p
            .decrypt_many(&parts, trapdoor.exponent_bits)
            .into_iter()
            .map(|d| bounded(d, max))
            .collect()
    }

    /// [`Params::decrypt_with_trapdoor`] of many `e2`s: the same results,
    /// in order, with the exponentiations modulo `p²` and `q²` computed
    /// eight at a time on CPUs with AVX-512 IFMA (the private cloud's
    /// per-sample opacity decryption; elsewhere one by one).
    #[cfg(feature = "alloc")]
    pub fn decrypt_with_trapdoor_many(
        &self,
        e2s: &[Candidate<L>],
        trapdoor: &Trapdoor<H>,
    ) -> Vec<Result<Uint<H>>> {
        if let Err(e) = trapdoor.check(self) {
            return e2s.iter().map(|_| Err(e)).collect();
        }
        let parts: Vec<(Uint<H>, Uint<H>)> = e2s.iter().map(halves).collect();
        let bits = trapdoor.exponent_bits;
        let ps = trapdoor.p.decrypt_many(&parts, bits);
        let qs = trapdoor.q.decrypt_many(&parts, bits);
        ps.into_iter()
            .zip(qs)
            .map(|(p, q)| trapdoor.combine(p, q))
            .collect()
    }
}

/// `e2 = lo + hi·R` as `(lo, hi)` (the shift is by a public constant).
fn halves<const H: usize, const L: usize>(e2: &Candidate<L>) -> (Uint<H>, Uint<H>) {
    (
        e2.as_uint().resize(),
        e2.as_uint().shr_vartime(Uint::<H>::BITS).resize(),
    )
}

/// `D mod p` as a `u64` if it decrypted and is at most `max`; zeroized.
fn bounded<const H: usize>((mut d, ok): (Uint<H>, Choice), max: u64) -> Result<u64> {
    let words = d.as_words();
    let high = words[1..].iter().fold(0u64, |a, w| a | w);
    let v = words[0];
    d.zeroize();
    if !bool::from(ok) {
        Err(Error::Decryption)
    } else if high != 0 || v > max {
        Err(Error::PlaintextAboveBound)
    } else {
        Ok(v)
    }
}

impl<const H: usize> Trapdoor<H> {
    /// `D mod n` from `D mod p` and `D mod q` by CRT, if both halves
    /// decrypted; the halves are zeroized.
    fn combine(&self, p: (Uint<H>, Choice), q: (Uint<H>, Choice)) -> Result<Uint<H>> {
        let ((mut dp, okp), (mut dq, okq)) = (p, q);
        // D = dp + p·((dq − dp)·p⁻¹ mod q) < n.
        let modq = &self.q.modp;
        let mut h = ((FixedMontyForm::new(&dq, modq) - FixedMontyForm::new(&dp, modq))
            * self.p_inv_mod_q)
            .retrieve();
        let d = dp.wrapping_add(&self.p.prime.wrapping_mul(&h));
        dp.zeroize();
        dq.zeroize();
        h.zeroize();
        if bool::from(okp & okq) {
            Ok(d)
        } else {
            Err(Error::Decryption)
        }
    }
}

#[cfg(feature = "serde")]
mod serde_impl {
    use crypto_bigint::Uint;
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error as _};

    use super::Trapdoor;
    use crate::Fingerprint;

    /// KEYS.md's `Trapdoor`: `params`, then `p` and `q` as `Uint(N)`.
    #[derive(Serialize, Deserialize)]
    #[serde(bound = "")]
    struct Repr<const H: usize> {
        params: Fingerprint,
        #[serde(with = "crate::encoding::serde_uint")]
        p: Uint<H>,
        #[serde(with = "crate::encoding::serde_uint")]
        q: Uint<H>,
    }

    impl<const H: usize> Drop for Repr<H> {
        fn drop(&mut self) {
            zeroize::Zeroize::zeroize(&mut self.p);
            zeroize::Zeroize::zeroize(&mut self.q);
        }
    }

    impl<const H: usize> Serialize for Trapdoor<H> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr {
                params: self.fingerprint,
                p: self.p.prime,
                q: self.q.prime,
            }
            .serialize(s)
        }
    }

    impl<'de, const H: usize> Deserialize<'de> for Trapdoor<H> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = Repr::<H>::deserialize(d)?;
            Trapdoor::from_primes(&r.p, &r.q, r.params).map_err(D::Error::custom)
        }
    }
}
