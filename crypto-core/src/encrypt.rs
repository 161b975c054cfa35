//! `ClientEnc` (the 3DCrypt paper): fresh randomness, and shared randomness for a
//! whole volume (SECURITY.md, the shared-e1 leak).

use core::fmt;

use crypto_bigint::{NonZero, RandomMod, Uint, Word};
use rand_core::CryptoRng;
use zeroize::Zeroize;

use crate::{Ciphertext, Element, EncryptionKey, Error, Params, Profile, Result, UserKey};

impl<const H: usize, const L: usize> Params<H, L> {
    /// The largest `r` of `profile`: `n/4` ([`Profile::Full`]) or
    /// `2^{randomness_bits} − 1`.
    fn r_bound(&self, profile: Profile) -> Uint<H> {
        match profile {
            Profile::Full => self.n().shr_vartime(2),
            _ => Uint::<H>::MAX
                .shr_vartime(Uint::<H>::BITS - profile.randomness_bits(Self::MODULUS_BITS)),
        }
    }

    /// Draws `r` uniformly from `[1, n/4]` ([`Profile::Full`]) or from
    /// `[1, 2^{randomness_bits})`.
    pub(crate) fn random_r<R: CryptoRng + ?Sized>(&self, rng: &mut R, profile: Profile) -> Uint<H> {
        // n has its top bit set and every profile has bits, so the bound is
        // non-zero.
        let bound = Option::<NonZero<Uint<H>>>::from(self.r_bound(profile).to_nz())
            .unwrap_or(NonZero::<Uint<H>>::ONE);
        // Rejection sampling: the number of rejections leaks, never the value.
        Uint::<H>::random_mod_vartime(rng, &bound).wrapping_add(&Uint::ONE)
    }

    /// Checks that `r` is one `random_r` could draw for `profile`.
    pub(crate) fn check_r(&self, r: &Uint<H>, profile: Profile) -> Result<()> {
        let bound = self.r_bound(profile);
        if bool::from(r.is_nonzero() & !crypto_bigint::ctutils::CtGt::ct_gt(r, &bound)) {
            Ok(())
        } else {
            Err(Error::InvalidParams(
                "randomness r is not in its profile's range ([1, n/4] or [1, 2^bits))",
            ))
        }
    }

    /// `ClientEnc(D, x_{i1})` with fresh randomness:
    /// `e1 = g^r`, `e2 = e1^{x_{i1}}·(1 + D·n)`, `r ← [1, n/4]`.
    pub fn encrypt<const W: usize, R: CryptoRng + ?Sized>(
        &self,
        d: &Uint<H>,
        key: &UserKey<W>,
        rng: &mut R,
    ) -> Result<Ciphertext<L>> {
        let mut r = self.random_r(rng, key.profile());
        let out = self.encrypt_with_randomness(d, key, &r);
        r.zeroize();
        out
    }

    /// `ClientEnc` with a caller-chosen `r ∈ [1, n/4]` (known-answer tests).
    ///
    /// Reusing `r` for two plaintexts reveals their difference (SECURITY.md, the shared-e1 leak);
    /// use [`Params::encrypt`] or, knowingly, [`SharedEncryptor`].
    pub fn encrypt_with_randomness<const W: usize>(
        &self,
        d: &Uint<H>,
        key: &UserKey<W>,
        r: &Uint<H>,
    ) -> Result<Ciphertext<L>> {
        self.check_fingerprint(&key.fingerprint())?;
        self.check_plaintext(d)?;
        let profile = key.profile();
        self.check_r(r, profile)?;
        let bits = key.exponent_bits::<H, L>()?;
        let mt = self.raw_monty();
        let e1 = mt.pow_ct_bits(
            self.g_monty().as_montgomery(),
            r,
            profile.randomness_bits(Self::MODULUS_BITS),
        );
        let mut mask = mt.pow_ct_bits(&e1, key.exponent(), bits);
        // (1 + D·n)'s canonical value times the mask's representative is
        // the canonical value of the product.
        let e2 = mt.mul(&self.one_plus_dn(d), &mask);
        mask.zeroize();
        Ok(Ciphertext::new(Element(mt.leave(&e1)), Element(e2)))
    }
}

/// `ClientEnc` with one `r` for a whole volume (the paper's shared-e1 layout).
///
/// The mask `M = g^{r·x_{i1}}` is computed once; by the identity
/// `M·(1 + D·n) = M + D·P (mod n²)` with `P = n·(M mod n)`, each further
/// plaintext of at most `k` words then costs `k` rounds of a Montgomery
/// reduction (`2·k·L` word products, against `2·L²` for one full product
/// modulo `n²`): a few hundred for the pipeline's packed colour (3 words)
/// and opacity (1 word). The constants `M·2^{wk}` and `P·2^{wk}` are
/// precomputed for every `k`. See [`SharedEncryptor::encrypt_e2_bounded`].
///
/// **Leak:** all ciphertexts share their mask, so
/// `e2_v · e2_w⁻¹ = 1 + (D_v − D_w)·n` reveals every plaintext difference to
/// anyone holding two of them, and everything once one plaintext is known.
/// Use fresh encryption ([`Params::encrypt`]) for data that must stay
/// confidential.
pub struct SharedEncryptor<'a, const H: usize, const L: usize> {
    params: &'a Params<H, L>,
    e1: Element<L>,
    /// `M·2^{w(k+1)} mod n²` at index `k`.
    scaled_mask: [Uint<L>; H],
    /// `P·2^{w(k+1)} mod n²` at index `k`, `P = n·(M mod n)`.
    scaled_step: [Uint<L>; H],
}

impl<const H: usize, const L: usize> fmt::Debug for SharedEncryptor<'_, H, L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SharedEncryptor")
            .field("e1", &self.e1)
            .field("mask", &"<redacted>")
            .finish()
    }
}

impl<const H: usize, const L: usize> Drop for SharedEncryptor<'_, H, L> {
    fn drop(&mut self) {
        self.scaled_mask.zeroize();
        self.scaled_step.zeroize();
    }
}

impl<'a, const H: usize, const L: usize> SharedEncryptor<'a, H, L> {
    /// Draws one `r` and precomputes `e1 = g^r` and the mask `e1^{x_{i1}}`.
    pub fn new<const W: usize, R: CryptoRng + ?Sized>(
        params: &'a Params<H, L>,
        key: &UserKey<W>,
        rng: &mut R,
    ) -> Result<Self> {
        let mut r = params.random_r(rng, key.profile());
        let out = Self::with_randomness(params, key, &r);
        r.zeroize();
        out
    }

    /// Like [`SharedEncryptor::new`] with a caller-chosen `r ∈ [1, n/4]`
    /// (known-answer tests).
    pub fn with_randomness<const W: usize>(
        params: &'a Params<H, L>,
        key: &UserKey<W>,
        r: &Uint<H>,
    ) -> Result<Self> {
        // Encrypting zero gives e2 = mask exactly.
        let mut ct = params.encrypt_with_randomness(&Uint::ZERO, key, r)?;
        let out = Self::from_mask(params, ct.e1, &ct.e2.0);
        ct.e2.0.zeroize();
        Ok(out)
    }

    /// The precomputed constants of a mask `M` (canonical, a unit).
    fn from_mask(params: &'a Params<H, L>, e1: Element<L>, mask: &Uint<L>) -> Self {
        let mt = params.raw_monty();
        let mut m0: Uint<H> = mask.rem(params.n_odd().as_nz_ref());
        let mut step = params.times_n(&m0);
        m0.zeroize();
        // The representative of 2^w: a product by it multiplies a canonical
        // value by 2^w.
        let two_w = mt.enter(&Uint::<L>::ONE.shl_vartime(Word::BITS));
        let mut out = Self {
            params,
            e1,
            scaled_mask: [Uint::ZERO; H],
            scaled_step: [Uint::ZERO; H],
        };
        let mut m = *mask;
        for k in 0..H {
            m = mt.mul(&m, &two_w);
            step = mt.mul(&step, &two_w);
            out.scaled_mask[k] = m;
            out.scaled_step[k] = step;
        }
        m.zeroize();
        step.zeroize();
        out
    }

    /// Like [`SharedEncryptor::new`] from the encryption key `h = g^{x_{i1}}`
    /// (no secret share needed): `e1 = g^r`, mask `h^r`, both constant-time
    /// in `r`. The key is validated against `params`.
    pub fn from_encryption_key<R: CryptoRng + ?Sized>(
        params: &'a Params<H, L>,
        key: &EncryptionKey<L>,
        rng: &mut R,
    ) -> Result<Self> {
        let mut r = params.random_r(rng, key.profile());
        let out = Self::from_encryption_key_with_randomness(params, key, &r);
        r.zeroize();
        out
    }

    /// [`SharedEncryptor::from_encryption_key`] with a caller-chosen
    /// `r ∈ [1, n/4]` (known-answer tests).
    pub fn from_encryption_key_with_randomness(
        params: &'a Params<H, L>,
        key: &EncryptionKey<L>,
        r: &Uint<H>,
    ) -> Result<Self> {
        key.validate(params)?;
        params.check_r(r, key.profile())?;
        let bits = key.profile().randomness_bits(Params::<H, L>::MODULUS_BITS);
        let mt = params.raw_monty();
        let e1 = params.pow_secret(&params.g_monty().retrieve(), r, bits);
        let mut hr = params.pow_secret(&key.element().0, r, bits);
        let mut mask = mt.leave(&hr);
        hr.zeroize();
        let out = Self::from_mask(params, Element(mt.leave(&e1)), &mask);
        mask.zeroize();
        Ok(out)
    }

    /// The shared `e1 = g^r`, stored once per volume.
    pub fn e1(&self) -> &Element<L> {
        &self.e1
    }

    /// `e2 = M·(1 + D·n)` for one plaintext `D < n`.
    pub fn encrypt_e2(&self, d: &Uint<H>) -> Result<Element<L>> {
        self.encrypt_e2_bounded(d, Uint::<H>::BITS)
    }

    /// [`SharedEncryptor::encrypt_e2`] for a plaintext below a public bound
    /// `2^bits` (`bits ≥ 1`; larger than `n`'s width means `D < n` only):
    /// `⌈bits / w⌉` rounds of reduction instead of `H`, so short plaintexts
    /// (packed colour, opacity) cost a fraction of a product. The same
    /// ciphertext as `encrypt_e2`; constant-time in `D` for a given `bits`
    /// (the bound itself may leak). Fails with
    /// [`Error::PlaintextOutOfRange`] when `D ≥ 2^bits` or `D ≥ n`.
    pub fn encrypt_e2_bounded(&self, d: &Uint<H>, bits: u32) -> Result<Element<L>> {
        self.params.check_plaintext(d)?;
        let bits = bits.clamp(1, Uint::<H>::BITS);
        if bits < Uint::<H>::BITS && !bool::from(d.shr_vartime(bits).is_zero()) {
            return Err(Error::PlaintextOutOfRange);
        }
        let k = bits.div_ceil(Word::BITS) as usize;
        // (P·2^{wk}·D + M·2^{wk})·2^{−wk} = M + D·P (mod n²).
        let e2 = self.params.raw_monty().mul_short_add(
            &self.scaled_step[k - 1],
            &d.as_words()[..k],
            &self.scaled_mask[k - 1],
        );
        Ok(Element(e2))
    }

    /// The full ciphertext `(e1, e2)` for one plaintext.
    pub fn encrypt(&self, d: &Uint<H>) -> Result<Ciphertext<L>> {
        Ok(Ciphertext::new(self.e1, self.encrypt_e2(d)?))
    }
}
