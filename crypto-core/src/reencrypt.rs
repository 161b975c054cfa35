//! `ServerReEnc` (SPEC §2): the public cloud's second encryption stage.

use crate::{Ciphertext, Element, Factor, Params, Result, ServerKey};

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
