//! Fixed-window power tables: `h^k · e` for public `k` in at most
//! `⌈bits/8⌉` Montgomery products (a [`crate::PowerTable`] takes one per
//! set bit of `k`, about `bits/2`).

use alloc::vec::Vec;
use core::fmt;

use crypto_bigint::modular::FixedMontyForm;
use zeroize::Zeroize;

use crypto_bigint::Uint;

use crate::{Candidate, Element, Factor, Params, Result, factor::check_bound};

/// Bits of `k` each table entry covers.
pub const WINDOW_BITS: u32 = 8;
const ENTRIES: usize = (1 << WINDOW_BITS) - 1;

/// `h^{v·2^{8c}}` for every window `c` below `⌈bits/8⌉` and `v` in
/// `1..=255` ([`Factor::window_table`]): 255 elements a window, built with
/// 256 products a window. Secret-derived: zeroizes on drop, redacted
/// `Debug`.
#[derive(Clone)]
pub struct WindowTable<const L: usize> {
    powers: Vec<FixedMontyForm<L>>,
    bits: u32,
}

impl<const L: usize> fmt::Debug for WindowTable<L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "WindowTable({} bits, <redacted>)", self.bits)
    }
}

impl<const L: usize> Drop for WindowTable<L> {
    fn drop(&mut self) {
        for p in &mut self.powers {
            p.zeroize();
        }
    }
}

impl<const L: usize> zeroize::ZeroizeOnDrop for WindowTable<L> {}

impl<const L: usize> Factor<L> {
    /// A [`WindowTable`] for public exponents below `2^bits` (`bits ≤ 64`):
    /// worth its `256·⌈bits/8⌉` products once more than a few hundred
    /// powers of the same factor are needed (an image's pixels).
    pub fn window_table(&self, bits: u32) -> WindowTable<L> {
        let bits = bits.clamp(1, 64);
        let windows = bits.div_ceil(WINDOW_BITS) as usize;
        let mut powers = Vec::with_capacity(windows * ENTRIES);
        // base = h^{2^{8c}} for window c.
        let mut base = self.monty();
        for _ in 0..windows {
            let mut acc = base;
            powers.push(acc);
            for _ in 1..ENTRIES {
                acc *= base;
                powers.push(acc);
            }
            base = acc * base;
        }
        base.zeroize();
        WindowTable { powers, bits }
    }
}

impl<const L: usize> WindowTable<L> {
    /// `h^k · e` for a public `k < 2^bits`: the same element as
    /// [`crate::PowerTable::apply_pow_vartime`].
    ///
    /// **Variable-time in `k`** (one product and one table index per
    /// non-zero byte of `k`): `k` must be a value the caller may reveal,
    /// such as the image user's public weight sums. The factor's powers
    /// are handled in constant time.
    pub fn apply_pow_vartime(&self, k: u64, e: &Element<L>) -> Result<Element<L>> {
        Ok(Element(self.apply_raw_vartime(k, &e.0)?))
    }

    /// The plaintext `L(h^k · e2)` of a ciphertext whose masked part `e2`
    /// is only known to be below `n²` (a [`Candidate`]: no gcd): a
    /// non-unit `e2` makes a non-unit product, which is never `≡ 1 (mod
    /// n)`, so it fails as [`crate::Error::Decryption`] like every other
    /// wrong input. Variable-time in the public `k` only, as
    /// [`WindowTable::apply_pow_vartime`].
    pub fn decrypt_candidate_vartime<const H: usize>(
        &self,
        params: &Params<H, L>,
        k: u64,
        e2: &Candidate<L>,
    ) -> Result<Uint<H>> {
        params.l_function(&self.apply_raw_vartime(k, e2.as_uint())?)
    }

    fn apply_raw_vartime(&self, k: u64, e: &Uint<L>) -> Result<Uint<L>> {
        check_bound(k, self.bits)?;
        let Some(first) = self.powers.first() else {
            return Ok(*e);
        };
        // The canonical value of e as a Montgomery representative: the
        // products keep it, and `as_montgomery` reads back exactly h^k·e.
        let mut acc = FixedMontyForm::from_montgomery(*e, first.params());
        let mut k = k;
        let mut window = 0;
        while k != 0 {
            let v = (k & ENTRIES as u64) as usize;
            if v != 0 {
                acc *= self.powers[window * ENTRIES + v - 1];
            }
            k >>= WINDOW_BITS;
            window += 1;
        }
        Ok(*acc.as_montgomery())
    }
}
