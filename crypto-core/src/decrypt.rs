//! `UserDec` (the 3DCrypt paper).

use crypto_bigint::{Choice, Uint};

use crate::{Candidate, Ciphertext, Element, Error, Factor, MasterSecret, Params, Result, UserKey};

impl<const H: usize, const L: usize> Params<H, L> {
    /// `UserDec((ê1, ê2), x_{j1})`: `D = L(ê2 · ê1^{−x_{j1}} mod n²)`.
    ///
    /// Every failure is [`Error::Decryption`] (or [`Error::ParamsMismatch`]
    /// when the key visibly belongs to other parameters).
    pub fn decrypt<const W: usize>(&self, ct: &Ciphertext<L>, key: &UserKey<W>) -> Result<Uint<H>> {
        let f = self.decryption_factor(&ct.e1, key)?;
        self.decrypt_with_factor(&ct.e2, &f)
    }

    /// The decryption factor `e1^{−x_{j1}}` for a given `e1`.
    pub fn decryption_factor<const W: usize>(
        &self,
        e1: &Element<L>,
        key: &UserKey<W>,
    ) -> Result<Factor<L>> {
        self.decryption_factor_raw(&e1.0, key)
    }

    /// [`Params::decryption_factor`] for any `e1 < n²`: a non-unit fails the
    /// signed power's inversion, reported as [`Error::Decryption`].
    fn decryption_factor_raw<const W: usize>(
        &self,
        e1: &Uint<L>,
        key: &UserKey<W>,
    ) -> Result<Factor<L>> {
        self.check_fingerprint(&key.fingerprint())?;
        let bits = key.exponent_bits::<H, L>()?;
        let f = self
            .pow_signed_raw(e1, key.exponent(), Choice::TRUE, bits)
            .map_err(|_| Error::Decryption)?;
        Ok(Factor::new(f))
    }

    /// [`Params::decrypt`] of a ciphertext whose parts are only known to be
    /// below `n²` ([`Candidate`]s): no unit checks (two gcds) first, as
    /// every decryption already fails on a non-unit — `e1` in the
    /// inversion the signed power does, `e2` in `L` (a non-unit product
    /// is never `≡ 1 mod n`). Every failure is [`Error::Decryption`].
    pub fn decrypt_candidates<const W: usize>(
        &self,
        e1: &Candidate<L>,
        e2: &Candidate<L>,
        key: &UserKey<W>,
    ) -> Result<Uint<H>> {
        self.decrypt_candidate_with_factor(e2, &self.decryption_factor_raw(e1.as_uint(), key)?)
    }

    /// [`Params::decrypt_candidates`] of many ciphertexts under one key:
    /// the same results, in order, with the per-ciphertext powers computed
    /// eight at a time on CPUs with AVX-512 IFMA (about twice the speed of
    /// one at a time there; elsewhere the same code as one by one).
    #[cfg(feature = "alloc")]
    pub fn decrypt_candidates_many<const W: usize>(
        &self,
        cts: &[(Candidate<L>, Candidate<L>)],
        key: &UserKey<W>,
    ) -> alloc::vec::Vec<Result<Uint<H>>> {
        let prepared = self
            .check_fingerprint(&key.fingerprint())
            .and_then(|()| key.exponent_bits::<H, L>());
        let bits = match prepared {
            Ok(bits) => bits,
            Err(e) => return cts.iter().map(|_| Err(e)).collect(),
        };
        let e1s: alloc::vec::Vec<Uint<L>> = cts.iter().map(|(e1, _)| *e1.as_uint()).collect();
        self.pow_signed_many(&e1s, key.exponent(), Choice::TRUE, bits)
            .into_iter()
            .zip(cts)
            .map(|(f, (_, e2))| {
                let f = Factor::new(f.map_err(|_| Error::Decryption)?);
                self.decrypt_candidate_with_factor(e2, &f)
            })
            .collect()
    }

    /// `L(e2 · factor)`: decryption with a precomputed factor.
    pub fn decrypt_with_factor(&self, e2: &Element<L>, factor: &Factor<L>) -> Result<Uint<H>> {
        self.l_function(factor.apply(e2).as_uint())
    }

    /// `L(u)` for an element whose mask has already been removed
    /// (`u = 1 + D·n`): the last step of every decryption, for callers that
    /// removed the mask themselves (e.g. with a [`crate::PowerTable`]).
    /// Fails with the opaque [`Error::Decryption`] unless `u ≡ 1 (mod n)`.
    pub fn unmasked_plaintext(&self, u: &Element<L>) -> Result<Uint<H>> {
        self.l_function(u.as_uint())
    }

    /// Decrypts a server-encrypted ciphertext (`e2 = e1^{x}·(1 + D·n)`) with
    /// the master secret: what only the KMA can do.
    pub fn decrypt_master(&self, ct: &Ciphertext<L>, master: &MasterSecret<L>) -> Result<Uint<H>> {
        self.check_fingerprint(&master.fingerprint())?;
        let bits = master.exponent_bits::<H>()?;
        let f = self
            .pow_signed(&ct.e1, master.exponent(), Choice::TRUE, bits)
            .map_err(|_| Error::Decryption)?;
        self.decrypt_with_factor(&ct.e2, &Factor::new(f))
    }
}
