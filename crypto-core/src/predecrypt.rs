//! `ServerPreDec` (the 3DCrypt paper): the public cloud turns a ciphertext under `x`
//! into one under user `j`'s share `x_{j1}`.

use crate::{Ciphertext, Element, Factor, Params, Result, ServerKey};

impl<const H: usize, const L: usize> Params<H, L> {
    /// `ServerPreDec((e1, e2), x_{j2}) = (e1, e1^{−x_{j2}}·e2) = (g^r, g^{r·x_{j1}}·(1 + D·n))`.
    pub fn predecrypt<const W: usize>(
        &self,
        ct: &Ciphertext<L>,
        key: &ServerKey<W>,
    ) -> Result<Ciphertext<L>> {
        let f = self.predecryption_factor(&ct.e1, key)?;
        Ok(Ciphertext::new(ct.e1, f.apply(&ct.e2)))
    }

    /// [`Params::predecrypt`] of many ciphertexts under one key: the same
    /// results, in order, with the powers computed eight at a time on CPUs
    /// with AVX-512 IFMA (one by one elsewhere).
    #[cfg(feature = "alloc")]
    pub fn predecrypt_many<const W: usize>(
        &self,
        cts: &[Ciphertext<L>],
        key: &ServerKey<W>,
    ) -> alloc::vec::Vec<Result<Ciphertext<L>>> {
        self.apply_share_many(cts, key, true)
    }

    /// `(e1, e1^{±s}·e2)` for each ciphertext and the server share `s` of
    /// `key` (negated with `negate`): [`Params::predecrypt_many`] and
    /// [`Params::reencrypt_many`], the powers batched by
    /// [`Params::pow_signed_many`].
    #[cfg(feature = "alloc")]
    pub(crate) fn apply_share_many<const W: usize>(
        &self,
        cts: &[Ciphertext<L>],
        key: &ServerKey<W>,
        negate: bool,
    ) -> alloc::vec::Vec<Result<Ciphertext<L>>> {
        let bits = match self
            .check_fingerprint(&key.fingerprint())
            .and_then(|()| key.exponent_bits::<H, L>())
        {
            Ok(bits) => bits,
            Err(e) => return cts.iter().map(|_| Err(e)).collect(),
        };
        let negative = if negate {
            !key.is_negative()
        } else {
            key.is_negative()
        };
        let e1s: alloc::vec::Vec<_> = cts.iter().map(|c| c.e1.0).collect();
        self.pow_signed_many(&e1s, key.magnitude(), negative, bits)
            .into_iter()
            .zip(cts)
            .map(|(f, ct)| Ok(Ciphertext::new(ct.e1, Factor::new(f?).apply(&ct.e2))))
            .collect()
    }

    /// The pre-decryption factor `e1^{−x_{j2}}` for a given `e1`.
    ///
    /// In the shared-e1 layout an interpolated sample has `e1`-part
    /// `e1^{Σ weights}`, the same for every sample, so this is computed once
    /// per volume and user.
    pub fn predecryption_factor<const W: usize>(
        &self,
        e1: &Element<L>,
        key: &ServerKey<W>,
    ) -> Result<Factor<L>> {
        self.check_fingerprint(&key.fingerprint())?;
        Ok(Factor::new(self.pow_signed(
            e1,
            key.magnitude(),
            !key.is_negative(),
            key.exponent_bits::<H, L>()?,
        )?))
    }
}
