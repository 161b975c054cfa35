//! Fixed-window power tables: `h^k · e` for public `k` in at most
//! `⌈bits/w⌉` Montgomery products for a window of `w` bits (a
//! [`crate::PowerTable`] takes one per set bit of `k`, about `bits/2`).
//! The window is chosen for the number of powers the table will serve
//! ([`Factor::window_table_for`]): wide for an image's thousands of
//! pixels, narrow for a few.

use alloc::vec::Vec;
use core::fmt;

use crypto_bigint::modular::FixedMontyParams;
use zeroize::Zeroize;

use crypto_bigint::Uint;

use crate::{Candidate, Element, Factor, Params, Result, factor::check_bound, monty::RawMonty};

/// Bits of `k` each table entry covers in [`Factor::window_table`].
pub const WINDOW_BITS: u32 = 8;

/// The widest window [`Factor::window_table_for`] picks.
pub const MAX_WINDOW_BITS: u32 = 14;

/// The most entries [`Factor::window_table_for`] builds (a table's
/// memory: this many elements of `2·|n|` bits, 8 MiB at 2048-bit n).
pub const MAX_WINDOW_ENTRIES: usize = 1 << 14;

/// `h^{v·2^{w·c}}` for every window `c` below `⌈bits/w⌉` and `v` in
/// `1..2^w` ([`Factor::window_table`], [`Factor::window_table_for`]):
/// `2^w − 1` elements a window, built with `2^w − 1` products a window.
/// Secret-derived: zeroizes on drop, redacted `Debug`.
#[derive(Clone)]
pub struct WindowTable<const L: usize> {
    /// Montgomery representatives modulo `n²`, window by window.
    powers: Vec<Uint<L>>,
    params: FixedMontyParams<L>,
    bits: u32,
    width: u32,
}

impl<const L: usize> fmt::Debug for WindowTable<L> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "WindowTable({} bits, <redacted>)", self.bits)
    }
}

impl<const L: usize> Drop for WindowTable<L> {
    fn drop(&mut self) {
        self.powers.zeroize();
    }
}

impl<const L: usize> zeroize::ZeroizeOnDrop for WindowTable<L> {}

/// The window width, within [`MAX_WINDOW_BITS`] and [`MAX_WINDOW_ENTRIES`],
/// that makes a table for `bits`-bit exponents and `uses` powers cheapest
/// in products: `⌈bits/w⌉·(2^w − 1)` to build, `⌈bits/w⌉` a power. Of two
/// widths with as many windows, the narrower (its table is smaller).
pub fn window_width_for(bits: u32, uses: usize) -> u32 {
    let bits = bits.clamp(1, 64);
    // Beyond 2^40 uses the widest window within the cap wins anyway (and
    // the costs below stay far from overflowing).
    let uses = u64::try_from(uses).unwrap_or(u64::MAX).min(1 << 40);
    let mut best = (u64::MAX, 1);
    for w in 1..=MAX_WINDOW_BITS.min(bits) {
        let windows = u64::from(bits.div_ceil(w));
        let entries = windows * ((1u64 << w) - 1);
        if entries > MAX_WINDOW_ENTRIES as u64 {
            break;
        }
        let cost = entries + uses * windows;
        if cost < best.0 {
            best = (cost, w);
        }
    }
    best.1
}

impl<const L: usize> Factor<L> {
    /// A [`WindowTable`] of 8-bit windows for public exponents below
    /// `2^bits` (`bits ≤ 64`): worth its `255·⌈bits/8⌉` products once more
    /// than a few hundred powers of the same factor are needed. Where the
    /// number of powers is known, [`Factor::window_table_for`] sizes the
    /// window to it.
    pub fn window_table(&self, bits: u32) -> WindowTable<L> {
        self.window_table_with(bits, WINDOW_BITS)
    }

    /// A [`WindowTable`] for `uses` powers by public exponents below
    /// `2^bits` (`bits ≤ 64`), its window as [`window_width_for`] picks:
    /// for a 256² image's pixels and 24-bit weight sums, two windows of 12
    /// bits (two products a pixel, against three with 8-bit windows).
    pub fn window_table_for(&self, bits: u32, uses: usize) -> WindowTable<L> {
        self.window_table_with(bits, window_width_for(bits, uses))
    }

    fn window_table_with(&self, bits: u32, width: u32) -> WindowTable<L> {
        let bits = bits.clamp(1, 64);
        let width = width.clamp(1, MAX_WINDOW_BITS);
        let per = (1usize << width) - 1;
        let windows = bits.div_ceil(width) as usize;
        let h = self.monty();
        let params = *h.params();
        let mt = RawMonty::new(&params);
        let mut powers = Vec::with_capacity(windows * per);
        // base = h^{2^{w·c}} for window c.
        let mut base = *h.as_montgomery();
        for _ in 0..windows {
            let mut acc = base;
            powers.push(acc);
            for _ in 1..per {
                acc = mt.mul(&acc, &base);
                powers.push(acc);
            }
            base = mt.mul(&acc, &base);
        }
        base.zeroize();
        WindowTable {
            powers,
            params,
            bits,
            width,
        }
    }
}

impl<const L: usize> WindowTable<L> {
    /// Bits of the exponent each window covers.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// `h^k · e` for a public `k < 2^bits`: the same element as
    /// [`crate::PowerTable::apply_pow_vartime`].
    ///
    /// **Variable-time in `k`** (one product and one table index per
    /// non-zero window of `k`): `k` must be a value the caller may reveal,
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
        let mt = RawMonty::new(&self.params);
        let per = (1usize << self.width) - 1;
        let mask = per as u64;
        // The canonical value of e as a Montgomery representative: the
        // products keep it, and the result reads back exactly h^k·e.
        let mut acc = *e;
        let mut k = k;
        let mut window = 0;
        while k != 0 {
            let v = (k & mask) as usize;
            if v != 0 {
                acc = mt.mul(&acc, &self.powers[window * per + v - 1]);
            }
            k >>= self.width;
            window += 1;
        }
        Ok(acc)
    }
}
