//! `ClientEnc` (SPEC §2): fresh randomness, and shared randomness for a
//! whole volume (SPEC §2.1).

use core::fmt;

use crypto_bigint::{NonZero, RandomMod, Uint, modular::FixedMontyForm};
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
    /// Reusing `r` for two plaintexts reveals their difference (SPEC §2.1);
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
/// The mask `M = g^{r·x_{i1}}` is computed once; each further plaintext then
/// costs one multiplication modulo `n` and one `n × n` product, via the
/// identity `M·(1 + D·n) = M + n·((M mod n)·D mod n) (mod n²)`.
///
/// **Leak:** all ciphertexts share their mask, so
/// `e2_v · e2_w⁻¹ = 1 + (D_v − D_w)·n` reveals every plaintext difference to
/// anyone holding two of them, and everything once one plaintext is known.
/// Use fresh encryption ([`Params::encrypt`]) for data that must stay
/// confidential.
pub struct SharedEncryptor<'a, const H: usize, const L: usize> {
    params: &'a Params<H, L>,
    e1: Element<L>,
    mask: Uint<L>,
    /// `(M mod n)` in Montgomery form modulo `n`.
    mask_mod_n: FixedMontyForm<H>,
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
        self.mask.zeroize();
        self.mask_mod_n.zeroize();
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
        let ct = params.encrypt_with_randomness(&Uint::ZERO, key, r)?;
        let mask = ct.e2.0;
        let mut m0: Uint<H> = mask.rem(params.n_odd().as_nz_ref());
        let mask_mod_n = FixedMontyForm::new(&m0, params.monty_n());
        m0.zeroize();
        Ok(Self {
            params,
            e1: ct.e1,
            mask,
            mask_mod_n,
        })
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
        let e1 = mt.pow_ct_bits(params.g_monty().as_montgomery(), r, bits);
        let h = params.to_monty(key.element());
        let mut hr = mt.pow_ct_bits(h.as_montgomery(), r, bits);
        let mask = mt.leave(&hr);
        hr.zeroize();
        let mut m0: Uint<H> = mask.rem(params.n_odd().as_nz_ref());
        let mask_mod_n = FixedMontyForm::new(&m0, params.monty_n());
        m0.zeroize();
        Ok(Self {
            params,
            e1: Element(mt.leave(&e1)),
            mask,
            mask_mod_n,
        })
    }

    /// The shared `e1 = g^r`, stored once per volume.
    pub fn e1(&self) -> &Element<L> {
        &self.e1
    }

    /// `e2 = M·(1 + D·n)` for one plaintext `D < n`.
    pub fn encrypt_e2(&self, d: &Uint<H>) -> Result<Element<L>> {
        self.params.check_plaintext(d)?;
        // Montgomery product of (M mod n)·R with D gives (M mod n)·D mod n.
        let dm = FixedMontyForm::from_montgomery(*d, self.params.monty_n());
        let t = *(self.mask_mod_n * dm).as_montgomery();
        let nt = self.params.times_n(&t);
        Ok(Element(self.mask.add_mod(&nt, self.params.n_sq_nz())))
    }

    /// The full ciphertext `(e1, e2)` for one plaintext.
    pub fn encrypt(&self, d: &Uint<H>) -> Result<Ciphertext<L>> {
        Ok(Ciphertext::new(self.e1, self.encrypt_e2(d)?))
    }
}
