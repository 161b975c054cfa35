//! Secret-exponent powers modulo a public odd modulus by OpenSSL's
//! constant-time exponentiation (feature `openssl`).
//!
//! `BN_mod_exp` with `BN_FLG_CONSTTIME` on the exponent runs
//! `BN_mod_exp_mont_consttime`: fixed windows, a scattered table read by
//! masked gathers, and mulx/adx Montgomery products (the code OpenSSL uses
//! for RSA private keys), about 1.37× faster than [`crate::monty`]'s
//! product at a 2048-bit modulus. Its work depends on the exponent's
//! number of significant 64-bit words, so it shows whether a share has a
//! zero top word (probability about 2⁻⁶³ for every key this crate draws)
//! and nothing else. The modulus is `n²` (public) for [`pow_ct`]; the
//! [`crate::Trapdoor`]'s `p²` and `q²` (secret) go through
//! [`pow_ct_secret_modulus`], which flags the modulus and the base
//! constant-time as well, as OpenSSL's RSA-CRT code does for its secret
//! primes: the Montgomery context is then set up by the constant-time
//! division and inversion, and only the moduli's word counts (public:
//! `p` and `q` are half of `n`'s bits) shape the work.
//!
//! Secrets pass through OpenSSL's secure-heap numbers and context, which
//! are cleared when freed; the byte buffers on our side are zeroized.
//! Results equal [`crate::monty::RawMonty::pow_ct_bits`]'s
//! (`tests` below).

use crypto_bigint::Uint;
use openssl::bn::{BigNum, BigNumContext};
use zeroize::Zeroize;

/// `base^e mod m` for `base < m`, `m` odd, and a secret `e < 2^{bits}`
/// (callers check that bound, as for `pow_ct_bits`; higher bits are masked
/// off); `None` if OpenSSL fails (the caller then uses its own code).
pub(crate) fn pow_ct<const L: usize, const W: usize>(
    base: &Uint<L>,
    e: &Uint<W>,
    bits: u32,
    m: &Uint<L>,
) -> Option<Uint<L>> {
    power(base, e, bits, m, false)
}

/// [`pow_ct`] for a secret odd modulus `m` and a secret `base < m`: both
/// held in OpenSSL's secure heap and flagged constant-time.
pub(crate) fn pow_ct_secret_modulus<const L: usize, const W: usize>(
    base: &Uint<L>,
    e: &Uint<W>,
    bits: u32,
    m: &Uint<L>,
) -> Option<Uint<L>> {
    power(base, e, bits, m, true)
}

fn power<const L: usize, const W: usize>(
    base: &Uint<L>,
    e: &Uint<W>,
    bits: u32,
    m: &Uint<L>,
    secret_modulus: bool,
) -> Option<Uint<L>> {
    let bits = bits.min(Uint::<W>::BITS);
    let mut e = if bits == Uint::<W>::BITS {
        *e
    } else {
        e.bitand(&Uint::<W>::MAX.shr_vartime(Uint::<W>::BITS - bits))
    };
    let exponent = secret(&e);
    e.zeroize();
    let mut exponent = exponent?;
    (|| {
        let mut ctx = BigNumContext::new_secure().ok()?;
        let (mut b, mut modulus) = if secret_modulus {
            (secret(base)?, secret(m)?)
        } else {
            (
                BigNum::from_slice(base.to_be_bytes().as_ref()).ok()?,
                BigNum::from_slice(m.to_be_bytes().as_ref()).ok()?,
            )
        };
        let mut r = BigNum::new_secure().ok()?;
        let done = r.mod_exp(&b, &exponent, &modulus, &mut ctx);
        exponent.clear();
        if secret_modulus {
            b.clear();
            modulus.clear();
        }
        done.ok()?;
        let mut bytes = r
            .to_vec_padded(i32::try_from(Uint::<L>::BYTES).ok()?)
            .ok()?;
        r.clear();
        let v = Uint::<L>::from_be_slice(&bytes);
        bytes.zeroize();
        Some(v)
    })()
}

/// A secure-heap number of `x`, flagged constant-time; the byte copy on
/// our side zeroized.
fn secret<const L: usize>(x: &Uint<L>) -> Option<BigNum> {
    let mut n = BigNum::new_secure().ok()?;
    let mut bytes = x.to_be_bytes();
    let read = n.copy_from_slice(bytes.as_ref());
    bytes.as_mut().zeroize();
    read.ok()?;
    n.set_const_time();
    Some(n)
}

#[cfg(test)]
mod tests {
    use crypto_bigint::{NonZero, Odd, RandomMod, U1024, U2048, modular::FixedMontyParams};
    use proptest::prelude::*;

    use super::*;
    use crate::monty::RawMonty;

    fn check<const L: usize, const W: usize>(m: Uint<L>, base: Uint<L>, e: Uint<W>, bits: u32) {
        let m = m | Uint::ONE;
        let odd = Odd::new(m).unwrap();
        let params = FixedMontyParams::new_vartime(odd);
        let mt = RawMonty::new(&params);
        let base = base.rem_vartime(&NonZero::new(m).unwrap());
        // The contract of both: e < 2^bits.
        let e = if bits >= Uint::<W>::BITS {
            e
        } else {
            e.bitand(&Uint::<W>::MAX.shr_vartime(Uint::<W>::BITS - bits))
        };
        let ours = mt.leave(&mt.pow_ct_bits(&mt.enter(&base), &e, bits));
        assert_eq!(pow_ct(&base, &e, bits, &m), Some(ours), "{bits} bits");
        assert_eq!(
            pow_ct_secret_modulus(&base, &e, bits, &m),
            Some(ours),
            "{bits} bits, secret modulus"
        );
    }

    fn uint<const L: usize>(seed: u64) -> Uint<L> {
        let mut rng = <rand_chacha::ChaCha8Rng as rand_core::SeedableRng>::seed_from_u64(seed);
        Uint::<L>::random_mod_vartime(&mut rng, &NonZero::new(Uint::<L>::MAX).unwrap())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

        /// OpenSSL's constant-time power equals this crate's, for moduli
        /// of 2048 and 1024 bits, exponents cut at any bound (inside and
        /// across words), and the edge exponents 0 and all-ones.
        #[test]
        fn matches_our_constant_time_power(seed in any::<u64>(), bits in 0u32..=2176, edge in 0u8..4) {
            let e: Uint<34> = match edge {
                0 => Uint::ZERO,
                1 => Uint::MAX,
                _ => uint(seed ^ 2),
            };
            check::<{ U2048::LIMBS }, 34>(uint(seed), uint(seed ^ 1), e, bits);
            check::<{ U1024::LIMBS }, 34>(uint(seed ^ 3), uint(seed ^ 4), e, bits.min(1100));
        }
    }

    #[test]
    fn base_zero_and_one() {
        let m = uint::<{ U2048::LIMBS }>(9);
        check::<{ U2048::LIMBS }, 34>(m, Uint::ZERO, uint(5), 1152);
        check::<{ U2048::LIMBS }, 34>(m, Uint::ONE, uint(6), 1152);
    }
}
