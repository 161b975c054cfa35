//! Public parameters `(n, g)` of one scheme instance (the 3DCrypt paper, `Init`).

use core::fmt;

use crypto_bigint::{
    Limb, NonZero, Odd, Uint,
    ctutils::{CtEq, CtLt},
    modular::{FixedMontyForm, FixedMontyParams},
};
use sha2::{Digest, Sha256};

use crate::{Error, Result, encoding};

/// Which primes [`Params::generate`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PrimeKind {
    /// Safe primes `p = 2p' + 1`: what BCP's security analysis assumes.
    /// This is the default for new keys (see the crate README for the cost).
    Safe,
    /// Plain random Blum primes (`≡ 3 mod 4`) of the same bit length: much
    /// faster to find. With `p` and `q` of equal length `gcd(n, φ(n)) = 1`
    /// holds automatically, so the scheme is correct; being Blum primes,
    /// `J(−1 | n) = 1`, so no ciphertext's Jacobi symbol reveals a parity
    /// (with `J(−1 | n) = −1`, `g = −a^{2n}` would have symbol −1 and `e1 =
    /// g^r` would show the parity of `r`). For tests and experiments; the
    /// conservative choice is still [`PrimeKind::Safe`].
    Plain,
}

/// SHA-256 over a domain-separated encoding of `(bits, n, g)`.
///
/// Keys and files carry the fingerprint of the parameters they belong to, so
/// that a key used with the wrong parameters is caught before any work.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Fingerprint(pub [u8; 32]);

impl Fingerprint {
    /// The fingerprint's bytes.
    pub const fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }
}

impl fmt::Display for Fingerprint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in &self.0 {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for Fingerprint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Fingerprint({self})")
    }
}

/// The secret factors of `n`, and from them a multiple of the order of
/// `g`: `φ(n)/2`, which `λ(n)` divides (so
/// does the order of `g = −a^{2n}`, as `g^{λ(n)} = (−1)^{λ(n)} = 1`); for
/// safe primes it is `λ(n) = 2p′q′` itself. An `x` uniform in `[1, φ(n)/2]`
/// makes `g^x` exactly uniform in the group `g` generates. It reveals the
/// factorisation of `n`: only [`Params::generate_with_order`] makes one, for
/// the KMA to draw master secrets with; it zeroizes on drop.
#[derive(Clone, zeroize::Zeroize, zeroize::ZeroizeOnDrop)]
pub struct GroupOrder<const H: usize> {
    /// The prime factors of `n`.
    p: Uint<H>,
    q: Uint<H>,
    #[zeroize(skip)]
    fingerprint: Fingerprint,
}

impl<const H: usize> fmt::Debug for GroupOrder<H> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GroupOrder")
            .field("params", &self.fingerprint)
            .field("multiple", &"<redacted>")
            .finish()
    }
}

impl<const H: usize> GroupOrder<H> {
    /// Fingerprint of the parameters this belongs to.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    pub(crate) fn multiple(&self) -> Uint<H> {
        phi_half(&self.p, &self.q)
    }

    /// The factorisation of `n` as a [`crate::Trapdoor`] of `params` (the
    /// params this order was drawn with): what decrypts every ciphertext
    /// of the instance from `e2` alone.
    pub fn trapdoor<const L: usize>(&self, params: &Params<H, L>) -> Result<crate::Trapdoor<H>> {
        crate::Trapdoor::new(params, &self.p, &self.q)
    }
}

/// Public parameters of one instance: `n = p·q` and `g = −a^{2n} mod n²`.
///
/// `H` is the limb count of `n`, `L = 2·H` that of `n²` (checked at compile
/// time). Use the aliases in [`crate::n1024`], [`crate::n2048`], [`crate::n3072`].
/// Montgomery parameters modulo `n²` and `n` are computed once, here, and
/// reused by every operation.
#[derive(Clone)]
pub struct Params<const H: usize, const L: usize> {
    n: Odd<Uint<H>>,
    n_sq: NonZero<Uint<L>>,
    n_inv_mod_r: Uint<H>,
    monty_sq: FixedMontyParams<L>,
    monty_n: FixedMontyParams<H>,
    g: FixedMontyForm<L>,
    fingerprint: Fingerprint,
}

impl<const H: usize, const L: usize> fmt::Debug for Params<H, L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Params")
            .field("modulus_bits", &Self::MODULUS_BITS)
            .field("fingerprint", &self.fingerprint)
            .finish_non_exhaustive()
    }
}

impl<const H: usize, const L: usize> PartialEq for Params<H, L> {
    fn eq(&self, other: &Self) -> bool {
        // Public values: comparing fingerprints is enough and not secret.
        self.fingerprint == other.fingerprint
    }
}
impl<const H: usize, const L: usize> Eq for Params<H, L> {}

impl<const H: usize, const L: usize> Params<H, L> {
    const SIZE_CHECK: () = assert!(L == 2 * H && H >= 2, "Params<H, L> needs L == 2 * H");

    /// Bit length of `n` (exact: the top bit of `n` is always set).
    pub const MODULUS_BITS: u32 = Uint::<H>::BITS;
    /// Bytes of one element of `Z_{n²}` in its fixed-width encoding.
    pub const ELEMENT_BYTES: usize = Uint::<L>::BYTES;
    /// Bytes of one plaintext (an element of `Z_n`) in its fixed-width encoding.
    pub const PLAINTEXT_BYTES: usize = Uint::<H>::BYTES;

    /// Builds parameters from `n` and `g`, checking everything that can be
    /// checked without the factorisation of `n`: `n` odd with its top bit set,
    /// `1 < g < n²` and `g` a unit modulo `n`.
    pub fn from_parts(n: Uint<H>, g: Uint<L>) -> Result<Self> {
        #[allow(clippy::let_unit_value)]
        let () = Self::SIZE_CHECK;
        let n =
            Option::<Odd<Uint<H>>>::from(n.to_odd()).ok_or(Error::InvalidParams("n is even"))?;
        // Public value: variable-time checks are fine here.
        if n.as_ref().bit_width_vartime() != Self::MODULUS_BITS {
            return Err(Error::InvalidParams(
                "n does not have exactly the size's bit length",
            ));
        }
        let n_wide_u: Uint<L> = n.as_ref().resize();
        let n_sq_u = n_wide_u.wrapping_mul(&n_wide_u);
        let n_sq_odd = Option::<Odd<Uint<L>>>::from(n_sq_u.to_odd())
            .ok_or(Error::InvalidParams("n squared is even"))?;
        if g <= Uint::ONE || g >= n_sq_u {
            return Err(Error::InvalidParams("g is not in (1, n^2)"));
        }
        let n_nz = n.as_nz_ref();
        let g_mod_n: Uint<H> = g.rem(n_nz);
        if g_mod_n.gcd_vartime(n.as_ref()) != Uint::ONE {
            return Err(Error::InvalidParams("g is not a unit modulo n"));
        }
        let n_inv_mod_r = Option::<Uint<H>>::from(n.as_ref().invert_mod2k_vartime(Uint::<H>::BITS))
            .ok_or(Error::InvalidParams("n is not invertible modulo 2^k"))?;
        let monty_sq = FixedMontyParams::new_vartime(n_sq_odd);
        let monty_n = FixedMontyParams::new_vartime(n);
        let g_m = FixedMontyForm::new(&g, &monty_sq);
        let fingerprint = compute_fingerprint(n.as_ref(), &g);
        let n_sq = Option::<NonZero<Uint<L>>>::from(n_sq_u.to_nz())
            .ok_or(Error::InvalidParams("n squared is zero"))?;
        Ok(Self {
            n,
            n_sq,
            n_inv_mod_r,
            monty_sq,
            monty_n,
            g: g_m,
            fingerprint,
        })
    }

    /// Builds parameters from the fixed-width little-endian encodings of `n`
    /// and `g` (see [`Params::to_bytes`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let expected = Uint::<H>::BYTES + Uint::<L>::BYTES;
        if bytes.len() != expected {
            return Err(Error::InvalidLength {
                expected,
                found: bytes.len(),
            });
        }
        let (n, g) = bytes.split_at(Uint::<H>::BYTES);
        Self::from_parts(encoding::read_le(n)?, encoding::read_le(g)?)
    }

    /// Length of [`Params::to_bytes`]'s output.
    pub const ENCODED_BYTES: usize = Uint::<H>::BYTES + Uint::<L>::BYTES;

    /// Writes `n ‖ g`, each fixed-width little-endian, into `out`
    /// (exactly [`Params::ENCODED_BYTES`] long).
    pub fn write_bytes(&self, out: &mut [u8]) -> Result<()> {
        if out.len() != Self::ENCODED_BYTES {
            return Err(Error::InvalidLength {
                expected: Self::ENCODED_BYTES,
                found: out.len(),
            });
        }
        let (a, b) = out.split_at_mut(Uint::<H>::BYTES);
        encoding::write_le(self.n.as_ref(), a)?;
        encoding::write_le(&self.g.retrieve(), b)
    }

    /// `n ‖ g`, each fixed-width little-endian.
    #[cfg(feature = "alloc")]
    pub fn to_bytes(&self) -> alloc::vec::Vec<u8> {
        let mut v = alloc::vec![0u8; Self::ENCODED_BYTES];
        // Length is right by construction.
        let _ = self.write_bytes(&mut v);
        v
    }

    /// `Init(k)`: draws two primes of `MODULUS_BITS / 2` bits, `n = p·q` with
    /// its top bit set, a random unit `a` and `g = −a^{2n} mod n²`. `p` and `q`
    /// are wiped before returning; nobody needs them. (The KMA uses
    /// [`Params::generate_with_order`], to draw master secrets of exactly
    /// uniform `g^x`.)
    #[cfg(feature = "alloc")]
    pub fn generate<R: rand_core::CryptoRng + ?Sized>(rng: &mut R, kind: PrimeKind) -> Self {
        Self::generate_with_order(rng, kind).0
    }

    /// [`Params::generate`], also returning the secret multiple `φ(n)/2` of
    /// the order of `g` (for [`crate::MasterSecret::generate`]) and the
    /// factors of `n` ([`GroupOrder::trapdoor`]), which zeroize with it.
    #[cfg(feature = "alloc")]
    pub fn generate_with_order<R: rand_core::CryptoRng + ?Sized>(
        rng: &mut R,
        kind: PrimeKind,
    ) -> (Self, GroupOrder<H>) {
        #[allow(clippy::let_unit_value)]
        let () = Self::SIZE_CHECK;
        use crypto_bigint::{BoxedUint, RandomMod};
        use zeroize::Zeroize;

        let half_bits = Self::MODULUS_BITS / 2;
        let flavor = match kind {
            PrimeKind::Safe => crypto_primes::Flavor::Safe,
            PrimeKind::Plain => crypto_primes::Flavor::Any,
        };
        // A prime of `half_bits` bits, ≡ 3 (mod 4) (a Blum prime: safe
        // primes always are; plain ones are drawn until they are), copied
        // out of the prime generator's heap integer, which is wiped.
        let prime = |rng: &mut R| -> Uint<H> {
            loop {
                let mut b = crypto_primes::random_prime::<BoxedUint, _>(rng, flavor, half_bits);
                let mut out = Uint::<H>::ZERO;
                for (dst, src) in out.as_mut_limbs().iter_mut().zip(b.as_limbs()) {
                    *dst = *src;
                }
                b.zeroize();
                if out.as_limbs()[0].0 & 3 == 3 {
                    return out;
                }
                out.zeroize();
            }
        };
        loop {
            // n = p·q with exactly MODULUS_BITS bits; with p ≡ q ≡ 3 (mod 4),
            // J(−1 | n) = 1, so g = −a^{2n} and every ciphertext have Jacobi
            // symbol 1 and leak no parity of r or of r·x through it.
            let (n, p, q) = loop {
                let mut p = zeroize::Zeroizing::new(prime(rng));
                let mut q = zeroize::Zeroizing::new(prime(rng));
                let distinct = p != q;
                let n = p.wrapping_mul(&q);
                if distinct && n.bit_width_vartime() == Self::MODULUS_BITS {
                    break (n, p, q);
                }
                p.zeroize();
                q.zeroize();
            };
            let n_wide: Uint<L> = n.resize();
            let n_sq = n_wide.wrapping_mul(&n_wide);
            let Some(n_sq_odd) = Option::<Odd<Uint<L>>>::from(n_sq.to_odd()) else {
                continue;
            };
            let Some(n_sq_nz) = Option::<NonZero<Uint<L>>>::from(n_sq.to_nz()) else {
                continue;
            };
            let Some(n_nz) = Option::<NonZero<Uint<H>>>::from(n.to_nz()) else {
                continue;
            };
            let monty = FixedMontyParams::new_vartime(n_sq_odd);
            loop {
                let mut a = Uint::<L>::random_mod_vartime(rng, &n_sq_nz);
                let mut a_mod_n: Uint<H> = a.rem(&n_nz);
                let unit = a_mod_n.gcd(&n) == Uint::ONE;
                a_mod_n.zeroize();
                if !unit {
                    a.zeroize();
                    continue;
                }
                let mut am = FixedMontyForm::new(&a, &monty);
                a.zeroize();
                let mut a2n = am.pow(&n).square();
                am.zeroize();
                let g = a2n.neg().retrieve();
                a2n.zeroize();
                if let Ok(params) = Self::from_parts(n, g) {
                    let order = GroupOrder {
                        p: *p,
                        q: *q,
                        fingerprint: params.fingerprint,
                    };
                    return (params, order);
                }
            }
        }
    }

    /// `n`.
    pub fn n(&self) -> &Uint<H> {
        self.n.as_ref()
    }

    /// `n²`.
    pub fn n_squared(&self) -> &Uint<L> {
        self.n_sq.as_ref()
    }

    /// `g`, in canonical form.
    pub fn g(&self) -> Uint<L> {
        self.g.retrieve()
    }

    /// The fingerprint of these parameters.
    pub fn fingerprint(&self) -> Fingerprint {
        self.fingerprint
    }

    /// Checks that `fp` is this instance's fingerprint.
    pub fn check_fingerprint(&self, fp: &Fingerprint) -> Result<()> {
        if *fp == self.fingerprint {
            Ok(())
        } else {
            Err(Error::ParamsMismatch)
        }
    }

    pub(crate) fn monty_sq(&self) -> &FixedMontyParams<L> {
        &self.monty_sq
    }

    pub(crate) fn monty_n(&self) -> &FixedMontyParams<H> {
        &self.monty_n
    }

    pub(crate) fn g_monty(&self) -> &FixedMontyForm<L> {
        &self.g
    }

    /// `n⁻¹ mod 2^{wH}` (exact division by `n`).
    pub(crate) fn n_inv_mod_r(&self) -> &Uint<H> {
        &self.n_inv_mod_r
    }

    pub(crate) fn n_odd(&self) -> &Odd<Uint<H>> {
        &self.n
    }

    /// `n·t` for `t < n`, as an element-sized integer (`< n²`, no reduction).
    pub(crate) fn times_n(&self, t: &Uint<H>) -> Uint<L> {
        let (lo, hi) = self.n.as_ref().widening_mul(t);
        concat(&lo, &hi)
    }

    /// `1 + D·n` for `D < n`: the plaintext part of a ciphertext.
    pub(crate) fn one_plus_dn(&self, d: &Uint<H>) -> Uint<L> {
        // D·n ≤ (n−1)·n < n² − 1, so adding one never overflows.
        self.times_n(d).wrapping_add(&Uint::ONE)
    }

    /// Checks `D < n`.
    pub(crate) fn check_plaintext(&self, d: &Uint<H>) -> Result<()> {
        if bool::from(d.ct_lt(self.n.as_ref())) {
            Ok(())
        } else {
            Err(Error::PlaintextOutOfRange)
        }
    }

    /// `L(u) = (u − 1) / n`, failing (opaquely) unless `u ≡ 1 (mod n)`.
    ///
    /// Exact division by multiplication with `n⁻¹ mod 2^{64H}`, then a check
    /// that `t·n = u − 1`; constant-time in `u`.
    pub(crate) fn l_function(&self, u: &Uint<L>) -> Result<Uint<H>> {
        let (u1, borrow) = u.borrowing_sub(&Uint::ONE, Limb::ZERO);
        let low: Uint<H> = u1.resize();
        let t = low.wrapping_mul(&self.n_inv_mod_r);
        let back = self.times_n(&t);
        let ok = back.ct_eq(&u1) & borrow.is_zero();
        if bool::from(ok) {
            Ok(t)
        } else {
            Err(Error::Decryption)
        }
    }
}

/// `φ(n)/2 = (p − 1)(q − 1)/2` for `n = p·q` (below `n`): a multiple of the
/// order of `g`.
pub(crate) fn phi_half<const H: usize>(p: &Uint<H>, q: &Uint<H>) -> Uint<H> {
    p.wrapping_sub(&Uint::ONE)
        .wrapping_mul(&q.wrapping_sub(&Uint::ONE))
        .shr_vartime(1)
}

/// `lo + hi·2^{64H}` as a `Uint<L>` with `L = 2H`.
pub(crate) fn concat<const H: usize, const L: usize>(lo: &Uint<H>, hi: &Uint<H>) -> Uint<L> {
    let mut out = Uint::<L>::ZERO;
    let limbs = out.as_mut_limbs();
    let (a, b) = limbs.split_at_mut(H);
    a.copy_from_slice(lo.as_limbs());
    for (dst, src) in b.iter_mut().zip(hi.as_limbs()) {
        *dst = *src;
    }
    out
}

fn compute_fingerprint<const H: usize, const L: usize>(n: &Uint<H>, g: &Uint<L>) -> Fingerprint {
    let mut h = Sha256::new();
    h.update(b"3dcrypt-params-v1\0");
    h.update(Uint::<H>::BITS.to_le_bytes());
    h.update(n.to_le_bytes().as_slice());
    h.update(g.to_le_bytes().as_slice());
    Fingerprint(h.finalize().into())
}

#[cfg(feature = "serde")]
mod serde_impl {
    use super::Params;
    use crypto_bigint::Uint;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(rename = "Params")]
    struct Repr<const H: usize, const L: usize> {
        #[serde(with = "crate::encoding::serde_uint")]
        n: Uint<H>,
        #[serde(with = "crate::encoding::serde_uint")]
        g: Uint<L>,
    }

    impl<const H: usize, const L: usize> Serialize for Params<H, L> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Repr::<H, L> {
                n: *self.n(),
                g: self.g(),
            }
            .serialize(s)
        }
    }

    impl<'de, const H: usize, const L: usize> Deserialize<'de> for Params<H, L> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let r = Repr::<H, L>::deserialize(d)?;
            Params::from_parts(r.n, r.g).map_err(serde::de::Error::custom)
        }
    }
}
