//! Fixed-base exponentiation for fresh (per-voxel-e1) encryption: tables of
//! `g` and of the user's `h = g^{x_{i1}}`, so that `ClientEnc` costs two
//! table walks instead of two square-and-multiply exponentiations.

use alloc::vec::Vec;
use core::fmt;

use crypto_bigint::{Uint, modular::FixedMontyForm};
use rand_core::CryptoRng;
use zeroize::Zeroize;

use crate::{
    Ciphertext, Element, EncryptionKey, MasterPublicKey, Params, Profile, Result, UserKey,
    monty::{RawMonty, ct_lookup},
};

/// Exponent bits per table row.
const WINDOW: u32 = 4;
/// Entries per row.
const ENTRIES: usize = 1 << WINDOW;

/// `b^{j·16^k}` for every row `k` (one per 4 bits of an `H`-limb exponent)
/// and digit `j < 16`, as Montgomery representatives modulo `n²`.
///
/// `b^e` is then the product of one entry per row: `⌈bits/4⌉` Montgomery
/// products and no squarings. Each entry is read by a constant-time scan of
/// its row (every entry is touched, the wanted one kept by mask), so the
/// exponent's digits do not show in timing or memory access.
struct FixedBaseTable<const L: usize> {
    rows: Vec<[Uint<L>; ENTRIES]>,
}

impl<const L: usize> FixedBaseTable<L> {
    /// The table of `base` for exponents of `bits` bits.
    fn new(mt: &RawMonty<'_, L>, base: &FixedMontyForm<L>, bits: u32) -> Self {
        let n_rows = bits.div_ceil(WINDOW) as usize;
        let mut rows = Vec::with_capacity(n_rows);
        let mut b = *base.as_montgomery();
        for _ in 0..n_rows {
            let mut row = [mt.one(); ENTRIES];
            for j in 1..ENTRIES {
                row[j] = mt.mul(&row[j - 1], &b);
            }
            // The next row's base: b^16 = (b^8)^2.
            b = mt.square(&row[ENTRIES / 2]);
            rows.push(row);
        }
        // The bases are powers of a secret-derived h in FreshEncryptor.
        b.zeroize();
        Self { rows }
    }

    /// `base^e` (as a Montgomery representative), constant-time in `e`,
    /// for `e` below `2^{4·rows}`.
    fn pow<const H: usize>(&self, mt: &RawMonty<'_, L>, e: &Uint<H>) -> Uint<L> {
        let words = e.as_words();
        let per_word = crypto_bigint::Word::BITS / WINDOW;
        let mut acc = mt.one();
        for (k, row) in self.rows.iter().enumerate() {
            let word = words[k / per_word as usize];
            let digit =
                (word >> ((k as u32 % per_word) * WINDOW)) & (ENTRIES as crypto_bigint::Word - 1);
            let mut entry = ct_lookup(row, digit);
            acc = mt.mul(&acc, &entry);
            entry.zeroize();
        }
        acc
    }
}

impl<const L: usize> Drop for FixedBaseTable<L> {
    fn drop(&mut self) {
        for row in &mut self.rows {
            row.zeroize();
        }
    }
}

/// Tables of `g` and of a second base `h`, both walked with the same
/// exponent: `(g^r, h^r)`, the halves of an encryption of 0 under `h`'s
/// exponent.
struct BasePair<const L: usize> {
    g: FixedBaseTable<L>,
    h: FixedBaseTable<L>,
    /// The same rows for eight walks at once, where the CPU has AVX-512
    /// IFMA and they were asked for.
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    lanes: Option<Lanes<L>>,
}

/// [`BasePair`]'s rows in the eight-lane code's form.
#[cfg(all(target_arch = "x86_64", feature = "std"))]
struct Lanes<const L: usize> {
    ifma: crate::ifma::Ifma<L>,
    g: crate::ifma::FixedLanes,
    h: crate::ifma::FixedLanes,
}

impl<const L: usize> BasePair<L> {
    /// Tables for exponents of `profile`'s randomness bits, and with
    /// `lanes` their eight-lane form where the CPU runs it.
    fn new<const H: usize>(
        params: &Params<H, L>,
        h: &FixedMontyForm<L>,
        profile: Profile,
        lanes: bool,
    ) -> Self {
        let mt = params.raw_monty();
        let bits = profile.randomness_bits(Params::<H, L>::MODULUS_BITS);
        let g = FixedBaseTable::new(&mt, params.g_monty(), bits);
        let h = FixedBaseTable::new(&mt, h, bits);
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        let lanes = lanes
            .then(|| crate::ifma::Ifma::new(params.monty_sq()))
            .flatten()
            .map(|ifma| Lanes {
                g: ifma.fixed_lanes(&g.rows),
                h: ifma.fixed_lanes(&h.rows),
                ifma,
            });
        #[cfg(not(all(target_arch = "x86_64", feature = "std")))]
        let _ = lanes;
        Self {
            g,
            h,
            #[cfg(all(target_arch = "x86_64", feature = "std"))]
            lanes,
        }
    }

    /// `(g^r, h^r)` as Montgomery representatives, constant-time in `r`.
    fn pow<const H: usize>(&self, mt: &RawMonty<'_, L>, r: &Uint<H>) -> [Uint<L>; 2] {
        [self.g.pow(mt, r), self.h.pow(mt, r)]
    }
}

/// `ClientEnc` with fresh randomness for many plaintexts under one user key
/// (the per-voxel-e1 layout's outsourcer): `e1 = g^r`, `e2 = h^r·(1 + D·n)`
/// with `h = g^{x_{i1}}` (so `h^r = e1^{x_{i1}}`, the same ciphertext as
/// [`Params::encrypt`]), both powers by fixed-base tables built once.
///
/// One table per base of `⌈bits(n)/4⌉ × 16` elements (1 MiB each at 1024-bit
/// n); an encryption then costs `2·⌈bits(n)/4⌉` Montgomery products instead
/// of about `1.3·bits(n) + 1.3·bits(x_{i1})`. The `h` table is derived from
/// the secret share: it zeroizes on drop and prints redacted `Debug`.
pub struct FreshEncryptor<'a, const H: usize, const L: usize> {
    params: &'a Params<H, L>,
    fingerprint: crate::Fingerprint,
    profile: Profile,
    tables: BasePair<L>,
}

impl<const H: usize, const L: usize> fmt::Debug for FreshEncryptor<'_, H, L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("FreshEncryptor(<redacted>)")
    }
}

impl<'a, const H: usize, const L: usize> FreshEncryptor<'a, H, L> {
    /// Builds the tables of `g` and `h = g^{x_{i1}}` for `key` (its
    /// encryption key).
    pub fn new<const W: usize>(params: &'a Params<H, L>, key: &UserKey<W>) -> Result<Self> {
        Self::from_encryption_key(params, &key.encryption_key(params)?)
    }

    /// Builds the tables of `g` and of the encryption key `h = g^{x_{i1}}`
    /// (the outsourcer's public key: no secret share needed), after
    /// checking that it belongs to `params` and is an element of them.
    /// Gives the same ciphertexts as [`FreshEncryptor::new`] with the key
    /// it was derived from.
    pub fn from_encryption_key(params: &'a Params<H, L>, key: &EncryptionKey<L>) -> Result<Self> {
        key.validate(params)?;
        Ok(Self {
            params,
            fingerprint: key.fingerprint(),
            profile: key.profile(),
            tables: BasePair::new(params, &params.to_monty(key.element()), key.profile(), true),
        })
    }

    /// Encrypts `d < n` with fresh `r` of the key's profile.
    pub fn encrypt<R: CryptoRng + ?Sized>(
        &self,
        d: &Uint<H>,
        rng: &mut R,
    ) -> Result<Ciphertext<L>> {
        let mut r = self.params.random_r(rng, self.profile);
        let out = self.encrypt_with_randomness(d, &r);
        r.zeroize();
        out
    }

    /// Encrypts with a caller-chosen `r` of the key's profile: the same
    /// ciphertext as [`Params::encrypt_with_randomness`] (known-answer tests).
    pub fn encrypt_with_randomness(&self, d: &Uint<H>, r: &Uint<H>) -> Result<Ciphertext<L>> {
        let p = self.params;
        p.check_plaintext(d)?;
        p.check_r(r, self.profile)?;
        let mt = p.raw_monty();
        let [e1, mut mask] = self.tables.pow(&mt, r);
        // (1 + D·n)'s canonical value times the mask's representative is
        // the canonical value of the product.
        let e2 = mt.mul(&p.one_plus_dn(d), &mask);
        mask.zeroize();
        Ok(Ciphertext::new(Element(mt.leave(&e1)), Element(e2)))
    }

    /// [`FreshEncryptor::encrypt`] of many plaintexts: each `(d, rng)`
    /// encrypted with an `r` drawn from its `rng` (one draw each, as
    /// `encrypt(&d, &mut rng)`), the same ciphertexts in order, the table
    /// walks eight at a time where the CPU has AVX-512 IFMA and one by one
    /// elsewhere. Nothing is encrypted unless every plaintext is valid.
    pub fn encrypt_many<R: CryptoRng>(
        &self,
        items: &mut [(Uint<H>, R)],
    ) -> Result<Vec<Ciphertext<L>>> {
        let mut pairs: Vec<(Uint<H>, Uint<H>)> = items
            .iter_mut()
            .map(|(d, rng)| (*d, self.params.random_r(rng, self.profile)))
            .collect();
        let out = self.encrypt_many_with_randomness(&pairs);
        pairs.iter_mut().for_each(|(d, r)| {
            d.zeroize();
            r.zeroize();
        });
        out
    }

    /// [`FreshEncryptor::encrypt_with_randomness`] of many `(d, r)` pairs,
    /// all checked first (the first bad plaintext, else the first bad `r`,
    /// is the error), the walks batched as in
    /// [`FreshEncryptor::encrypt_many`].
    pub fn encrypt_many_with_randomness(
        &self,
        items: &[(Uint<H>, Uint<H>)],
    ) -> Result<Vec<Ciphertext<L>>> {
        let p = self.params;
        items.iter().try_for_each(|(d, _)| p.check_plaintext(d))?;
        items
            .iter()
            .try_for_each(|(_, r)| p.check_r(r, self.profile))?;
        #[cfg(all(target_arch = "x86_64", feature = "std"))]
        if let Some(l) = &self.tables.lanes {
            use crate::ifma::LANES;
            let mut out = Vec::with_capacity(items.len());
            for chunk in items.chunks(LANES) {
                // Spare lanes walk r = 1 and are dropped.
                let mut exps = [Uint::<H>::ONE; LANES];
                let mut plain = [Uint::<L>::ONE; LANES];
                for ((e, x), (d, r)) in exps.iter_mut().zip(plain.iter_mut()).zip(chunk) {
                    *e = *r;
                    *x = p.one_plus_dn(d);
                }
                // e1 = g^r and e2 = h^r·(1 + D·n), canonical.
                let e1 = l.ifma.fixed_pow(&l.g, &exps, &[Uint::ONE; LANES]);
                let mut e2 = l.ifma.fixed_pow(&l.h, &exps, &plain);
                out.extend(
                    e1.iter()
                        .zip(&e2)
                        .take(chunk.len())
                        .map(|(a, b)| Ciphertext::new(Element(*a), Element(*b))),
                );
                exps.zeroize();
                plain.zeroize();
                e2.zeroize();
            }
            return Ok(out);
        }
        items
            .iter()
            .map(|(d, r)| self.encrypt_with_randomness(d, r))
            .collect()
    }

    /// The fingerprint of the params the tables belong to.
    pub fn fingerprint(&self) -> crate::Fingerprint {
        self.fingerprint
    }

    /// The key's profile: the length of the randomness drawn.
    pub fn profile(&self) -> Profile {
        self.profile
    }
}

/// Re-randomisation of ciphertexts under the master key: `(e1, e2)` becomes
/// `(e1·g^s, e2·h^s)` with `h = g^x` and a fresh `s ← [1, n/4]`, a
/// ciphertext of the same plaintext whose randomness no longer depends on
/// `e1`'s. Both powers come from fixed-base tables built once (as in
/// [`FreshEncryptor`]); `s` is secret, so the table walks are
/// constant-time.
///
/// Used by the private cloud in per-pixel colour pre-decryption, so that
/// the public cloud cannot tell a composited pixel from the samples it
/// rendered (a transparent ray's pixel would otherwise be the public
/// product of its samples).
pub struct Rerandomizer<'a, const H: usize, const L: usize> {
    params: &'a Params<H, L>,
    profile: Profile,
    tables: BasePair<L>,
}

impl<const H: usize, const L: usize> fmt::Debug for Rerandomizer<'_, H, L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Rerandomizer")
            .field("params", &self.params.fingerprint())
            .finish_non_exhaustive()
    }
}

impl<'a, const H: usize, const L: usize> Rerandomizer<'a, H, L> {
    /// Builds the tables of `g` and of the master public key `h`, after
    /// checking that `key` belongs to `params` and is an element of them.
    pub fn new(params: &'a Params<H, L>, key: &MasterPublicKey<L>) -> Result<Self> {
        key.validate(params)?;
        Ok(Self {
            params,
            profile: key.profile(),
            tables: BasePair::new(
                params,
                &params.to_monty(key.element()),
                key.profile(),
                false,
            ),
        })
    }

    /// Re-randomises `c` (a ciphertext under the master key of these
    /// params, validated against them) with a fresh `s ← [1, n/4]`.
    pub fn rerandomize<R: CryptoRng + ?Sized>(
        &self,
        c: &Ciphertext<L>,
        rng: &mut R,
    ) -> Result<Ciphertext<L>> {
        let mut s = self.params.random_r(rng, self.profile);
        let out = self.rerandomize_with(c, &s);
        s.zeroize();
        out
    }

    /// [`Rerandomizer::rerandomize`] with a caller-chosen `s ∈ [1, n/4]`
    /// (known-answer tests).
    pub fn rerandomize_with(&self, c: &Ciphertext<L>, s: &Uint<H>) -> Result<Ciphertext<L>> {
        let p = self.params;
        p.check_r(s, self.profile)?;
        let mt = p.raw_monty();
        let [mut gs, mut hs] = self.tables.pow(&mt, s);
        // A canonical value times a representative is a canonical value.
        let e1 = mt.mul(c.e1.as_uint(), &gs);
        let e2 = mt.mul(c.e2.as_uint(), &hs);
        gs.zeroize();
        hs.zeroize();
        Ok(Ciphertext::new(Element(e1), Element(e2)))
    }
}
