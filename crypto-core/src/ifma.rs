//! Eight constant-time modular exponentiations at once, by one secret
//! exponent, with AVX-512 IFMA (52-bit multiply-accumulate): the image
//! user's per-pixel powers `e1^{x}` share the exponent, as do the private
//! cloud's per-sample CRT decryptions (`e2^{p−1} mod p²`, `e2^{q−1} mod
//! q²`), so eight pixels or samples run in lock-step, one per 64-bit lane.
//! The modulus may be secret (`p²`): every step is constant-time in it too,
//! and its limbs are zeroized on drop.
//!
//! The only `unsafe` code of the crate lives here: calls of functions
//! compiled for `avx512f` and `avx512ifma`, made only after runtime
//! detection of both ([`Ifma::new`] returns `None` otherwise), and
//! unaligned vector loads and stores of exactly eight `u64`s from and to
//! arrays of eight `u64`s. Results are property-tested equal to the safe
//! power (`tests` below, `tests/trapdoor.rs` through
//! `Params::decrypt_with_trapdoor_many`, and `tests/properties.rs` through
//! `Params::decrypt_candidates_many`).
//!
//! Arithmetic: numbers in `N = ⌈(64·L + 2)/52⌉` limbs of 52 bits (so
//! `4m < R = 2^{52N}`), Montgomery products in the "almost Montgomery"
//! form (inputs and outputs below `2m`, no final subtraction, carries
//! normalised once per product), fixed 4-bit windows over the public
//! bound's bits, and each window's table entry read by a masked scan of
//! all sixteen. Every step is the same instruction sequence for every
//! exponent and every base: constant-time.
#![allow(unsafe_code)]

use core::arch::x86_64::{
    __m512i, _mm512_add_epi64, _mm512_and_si512, _mm512_cmpeq_epi64_mask, _mm512_loadu_si512,
    _mm512_madd52hi_epu64, _mm512_madd52lo_epu64, _mm512_mask_blend_epi64, _mm512_set1_epi64,
    _mm512_setzero_si512, _mm512_srli_epi64, _mm512_storeu_si512,
};

use alloc::{vec, vec::Vec};
use crypto_bigint::{
    Uint, Word,
    ctutils::{CtLt, CtSelect},
    modular::{FixedMontyForm, FixedMontyParams},
};
use zeroize::Zeroize;

/// Lanes per vector: powers computed at once.
pub(crate) const LANES: usize = 8;
const LIMB_BITS: u32 = 52;
const MASK: u64 = (1 << LIMB_BITS) - 1;
/// Limbs of the largest modulus handled (`n²` of a 2048-bit `n`).
const MAX_LIMBS: usize = 80;

/// A modulus prepared for eight-lane products.
pub(crate) struct Ifma<const L: usize> {
    limbs: usize,
    /// The modulus' limbs, each broadcast to all lanes.
    m: Vec<[u64; LANES]>,
    /// `−m⁻¹ mod 2^52`.
    k0: u64,
    /// `R² mod m` and `R mod m` (the representative of 1), as limbs.
    r2: Vec<u64>,
    one: Vec<u64>,
    /// `R²·R_c⁻¹ mod m` (`R_c = 2^{64L}`, crypto-bigint's `R`): a product
    /// by it turns the crate's Montgomery representative into this code's.
    from_crate: Vec<u64>,
    modulus: Uint<L>,
}

/// A fixed base's rows for eight-lane walks ([`Ifma::fixed_pow`]): entry
/// `j` of row `k` is `b^{j·16^k}` in this code's Montgomery form, as
/// scalar limbs, each lane reading the entry of its own digit. The rows
/// may derive from a secret: zeroized on drop.
pub(crate) struct FixedLanes {
    limbs: usize,
    rows: usize,
    /// Entry `(k, j)` at `[(16·k + j)·limbs ..][..limbs]`.
    entries: Vec<u64>,
}

impl Drop for FixedLanes {
    fn drop(&mut self) {
        self.entries.zeroize();
    }
}

impl<const L: usize> Drop for Ifma<L> {
    /// The modulus may be secret (`p²` of a [`crate::Trapdoor`]).
    fn drop(&mut self) {
        self.m.iter_mut().for_each(Zeroize::zeroize);
        self.k0.zeroize();
        self.r2.zeroize();
        self.one.zeroize();
        self.modulus.zeroize();
    }
}

impl<const L: usize> core::fmt::Debug for Ifma<L> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Ifma").field("limbs", &self.limbs).finish()
    }
}

/// Whether this CPU runs the eight-lane code.
pub(crate) fn available() -> bool {
    std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512ifma")
}

/// Whether [`Ifma::new`] takes a modulus held in `words` 64-bit words on
/// this CPU.
pub(crate) fn takes(words: usize) -> bool {
    Word::BITS == 64 && available() && (64 * words + 2).div_ceil(LIMB_BITS as usize) <= MAX_LIMBS
}

/// `x` in 52-bit limbs (`limbs` of them; bits past `x`'s width are zero).
fn to_limbs<const L: usize>(x: &Uint<L>, limbs: usize) -> Vec<u64> {
    let w = x.as_words();
    let word = |i: usize| -> u64 { w.get(i).copied().unwrap_or(0) };
    (0..limbs)
        .map(|j| {
            let bit = j * LIMB_BITS as usize;
            let (i, s) = (bit / 64, (bit % 64) as u32);
            let lo = word(i) >> s;
            let hi = if s > 64 - LIMB_BITS {
                word(i + 1) << (64 - s)
            } else {
                0
            };
            (lo | hi) & MASK
        })
        .collect()
}

/// The integer of normalised 52-bit limbs, truncated to `L` words.
fn from_limbs<const L: usize>(limbs: &[u64]) -> Uint<L> {
    let mut w = [0 as Word; L];
    for (j, l) in limbs.iter().enumerate() {
        let bit = j * LIMB_BITS as usize;
        let (i, s) = (bit / 64, (bit % 64) as u32);
        if let Some(x) = w.get_mut(i) {
            #[allow(clippy::cast_possible_truncation, clippy::useless_conversion)]
            {
                *x |= (l << s) as Word;
            }
        }
        if s > 64 - LIMB_BITS
            && let Some(x) = w.get_mut(i + 1)
        {
            #[allow(clippy::cast_possible_truncation, clippy::useless_conversion)]
            {
                *x |= (l >> (64 - s)) as Word;
            }
        }
    }
    Uint::from_words(w)
}

impl<const L: usize> Ifma<L> {
    /// The eight-lane code for the odd modulus of `params`, or `None` when
    /// this CPU lacks AVX-512 IFMA, words are not 64 bits or the modulus is
    /// too large.
    pub(crate) fn new(params: &FixedMontyParams<L>) -> Option<Self> {
        if Word::BITS != 64 || !available() {
            return None;
        }
        let limbs = (64 * L + 2).div_ceil(LIMB_BITS as usize);
        if limbs > MAX_LIMBS {
            return None;
        }
        let modulus = *params.modulus().as_ref();
        // R mod m from 2^{64L} mod m (crypto-bigint's R) by doublings.
        let nz = params.modulus().as_nz_ref();
        let mut r = *params.one();
        for _ in 64 * L..limbs * LIMB_BITS as usize {
            r = r.add_mod(&r, nz);
        }
        let r2 = FixedMontyForm::new(&r, params).square().retrieve();
        let from_crate = FixedMontyForm::from_montgomery(r2, params).retrieve();
        let inv = params.mod_neg_inv().0;
        Some(Self {
            limbs,
            m: to_limbs(&modulus, limbs)
                .into_iter()
                .map(|l| [l; LANES])
                .collect(),
            k0: inv & MASK,
            r2: to_limbs(&r2, limbs),
            one: to_limbs(&r, limbs),
            from_crate: to_limbs(&from_crate, limbs),
            modulus,
        })
    }

    /// `bases[i]^e mod m` for each lane, for a secret `e < 2^bits` (higher
    /// bits ignored) with a public bound `bits`, and bases below `m`.
    /// Constant-time in `e` and the bases.
    pub(crate) fn pow<const W: usize>(
        &self,
        bases: &[Uint<L>; LANES],
        e: &Uint<W>,
        bits: u32,
    ) -> [Uint<L>; LANES] {
        let bits = bits.min(Uint::<W>::BITS);
        let b = interleave(bases, self.limbs);
        let mut out = vec![[0u64; LANES]; self.limbs];
        // SAFETY: `new` returned `Some` only after runtime detection of
        // avx512f and avx512ifma, the features `pow_lanes` is compiled for.
        unsafe { self.pow_lanes(&b, e.as_words(), bits, &mut out) };
        // The powers are secrets (decryption factors).
        let res = self.canonical(&out);
        out.iter_mut().for_each(Zeroize::zeroize);
        res
    }

    #[target_feature(enable = "avx512f,avx512ifma")]
    fn pow_lanes(&self, b: &[[u64; LANES]], e: &[Word], bits: u32, out: &mut [[u64; LANES]]) {
        let n = self.limbs;
        let m = loads(&self.m);
        let k0 = _mm512_set1_epi64(self.k0 as i64);
        let r2 = broadcast(&self.r2);
        // Table: base^j in Montgomery form, j < 16.
        let mut table = vec![broadcast(&self.one)];
        let mut base_m = vec![_mm512_setzero_si512(); n];
        amm(&loads(b), &r2, &m, k0, &mut base_m);
        table.push(base_m.clone());
        for j in 2..16 {
            let mut t = vec![_mm512_setzero_si512(); n];
            amm(&table[j - 1], &base_m, &m, k0, &mut t);
            table.push(t);
        }
        let windows = bits.div_ceil(4) as usize;
        let digit = |k: usize| -> u64 {
            let bit = 4 * k;
            e.get(bit / 64).map_or(0, |w| (*w >> (bit % 64)) & 15)
        };
        let mut acc = table[0].clone();
        let mut tmp = vec![_mm512_setzero_si512(); n];
        let mut entry = vec![_mm512_setzero_si512(); n];
        for k in (0..windows).rev() {
            if k + 1 < windows {
                for _ in 0..4 {
                    amm(&acc, &acc, &m, k0, &mut tmp);
                    core::mem::swap(&mut acc, &mut tmp);
                }
            }
            lookup(&table, digit(k), &mut entry);
            amm(&acc, &entry, &m, k0, &mut tmp);
            core::mem::swap(&mut acc, &mut tmp);
        }
        // Leave Montgomery form: a product by the integer 1.
        let mut unit = vec![_mm512_setzero_si512(); n];
        unit[0] = _mm512_set1_epi64(1);
        amm(&acc, &unit, &m, k0, &mut tmp);
        for (o, t) in out.iter_mut().zip(&tmp) {
            store(t, o);
        }
        let zero = _mm512_setzero_si512();
        for x in acc.iter_mut().chain(tmp.iter_mut()).chain(entry.iter_mut()) {
            *x = zero;
        }
    }
}

impl<const L: usize> Ifma<L> {
    /// The rows of a fixed base for [`Ifma::fixed_pow`], from the crate's
    /// Montgomery representatives (below `m`) of `b^{j·16^k}`, sixteen a
    /// row: each entry turned into this code's form by one product, eight
    /// at a time.
    pub(crate) fn fixed_lanes(&self, rows: &[[Uint<L>; 16]]) -> FixedLanes {
        let n = self.limbs;
        let flat: Vec<&Uint<L>> = rows.iter().flatten().collect();
        let mut entries = vec![0u64; flat.len() * n];
        let mut out = vec![[0u64; LANES]; n];
        for (c, chunk) in flat.chunks(LANES).enumerate() {
            let mut a = interleave(chunk.iter().copied(), n);
            // SAFETY: `new` returned `Some` only after runtime detection
            // of avx512f and avx512ifma, the features `convert` needs.
            unsafe { self.convert(&a, &mut out) };
            a.iter_mut().for_each(Zeroize::zeroize);
            let at = c * LANES * n;
            for (k, entry) in entries[at..at + chunk.len() * n]
                .chunks_exact_mut(n)
                .enumerate()
            {
                for (e, limb) in entry.iter_mut().zip(&out) {
                    *e = limb[k];
                }
            }
        }
        out.iter_mut().for_each(Zeroize::zeroize);
        FixedLanes {
            limbs: n,
            rows: rows.len(),
            entries,
        }
    }

    /// `finish[i]·b^{e_i} mod m` (canonical) for each lane, with `b` the
    /// fixed base of `table` and secret exponents `e_i` below
    /// `2^{4·rows}`: one product per row, each lane's entry read by a
    /// masked scan of its row (every entry of the row read, the lane's
    /// digit choosing the blend mask, never an address), then three more:
    /// `finish[i]` (below `m`) into Montgomery form, the product by it, and
    /// out of Montgomery form.
    /// Constant-time in the exponents and in `finish`.
    pub(crate) fn fixed_pow<const H: usize>(
        &self,
        table: &FixedLanes,
        exps: &[Uint<H>; LANES],
        finish: &[Uint<L>; LANES],
    ) -> [Uint<L>; LANES] {
        assert_eq!(table.limbs, self.limbs, "a table of another modulus");
        let mut f = interleave(finish, self.limbs);
        let mut digits = vec![[0u64; LANES]; table.rows];
        for (k, e) in exps.iter().enumerate() {
            let words = e.as_words();
            for (row, d) in digits.iter_mut().enumerate() {
                let bit = 4 * row;
                d[k] = words.get(bit / 64).map_or(0, |w| (*w >> (bit % 64)) & 15);
            }
        }
        let mut out = vec![[0u64; LANES]; self.limbs];
        // SAFETY: as in `pow`.
        unsafe { self.fixed_lanes_pow(table, &digits, &f, &mut out) };
        let res = self.canonical(&out);
        f.iter_mut()
            .chain(digits.iter_mut())
            .chain(out.iter_mut())
            .for_each(Zeroize::zeroize);
        res
    }

    /// Each lane's canonical value from limbs below `m + 1` (what leaving
    /// Montgomery form gives): a masked subtraction, whatever the input;
    /// the copies zeroized.
    fn canonical(&self, out: &[[u64; LANES]]) -> [Uint<L>; LANES] {
        let mut res = [Uint::<L>::ZERO; LANES];
        for (k, r) in res.iter_mut().enumerate() {
            let mut lane: Vec<u64> = out.iter().map(|l| l[k]).collect();
            let mut v = from_limbs::<L>(&lane);
            let mut d = v.wrapping_sub(&self.modulus);
            *r = d.ct_select(&v, v.ct_lt(&self.modulus));
            lane.zeroize();
            v.zeroize();
            d.zeroize();
        }
        res
    }

    #[target_feature(enable = "avx512f,avx512ifma")]
    fn convert(&self, a: &[[u64; LANES]], out: &mut [[u64; LANES]]) {
        let m = loads(&self.m);
        let k0 = _mm512_set1_epi64(self.k0 as i64);
        let c = broadcast(&self.from_crate);
        let mut a = loads(a);
        let mut t = vec![_mm512_setzero_si512(); self.limbs];
        amm(&a, &c, &m, k0, &mut t);
        for (o, x) in out.iter_mut().zip(&t) {
            store(x, o);
        }
        let zero = _mm512_setzero_si512();
        for x in a.iter_mut().chain(t.iter_mut()) {
            *x = zero;
        }
    }

    #[target_feature(enable = "avx512f,avx512ifma")]
    fn fixed_lanes_pow(
        &self,
        table: &FixedLanes,
        digits: &[[u64; LANES]],
        finish: &[[u64; LANES]],
        out: &mut [[u64; LANES]],
    ) {
        let n = self.limbs;
        let m = loads(&self.m);
        let k0 = _mm512_set1_epi64(self.k0 as i64);
        let mut acc = broadcast(&self.one);
        let mut tmp = vec![_mm512_setzero_si512(); n];
        let mut entry = vec![_mm512_setzero_si512(); n];
        for (row, d) in digits.iter().enumerate() {
            let want = load(d);
            for x in entry.iter_mut() {
                *x = _mm512_setzero_si512();
            }
            let at = 16 * row * n;
            for (t, e) in table.entries[at..at + 16 * n].chunks_exact(n).enumerate() {
                let hit = _mm512_cmpeq_epi64_mask(_mm512_set1_epi64(t as i64), want);
                for (o, l) in entry.iter_mut().zip(e) {
                    *o = _mm512_mask_blend_epi64(hit, *o, _mm512_set1_epi64(*l as i64));
                }
            }
            amm(&acc, &entry, &m, k0, &mut tmp);
            core::mem::swap(&mut acc, &mut tmp);
        }
        // The product by each lane's `finish` (taken into Montgomery form
        // by a product by R²), then out of Montgomery form by a product by
        // the integer 1: below m + 1, as `pow`'s.
        let r2 = broadcast(&self.r2);
        let mut f = loads(finish);
        amm(&f, &r2, &m, k0, &mut entry);
        amm(&acc, &entry, &m, k0, &mut tmp);
        let mut unit = vec![_mm512_setzero_si512(); n];
        unit[0] = _mm512_set1_epi64(1);
        amm(&tmp, &unit, &m, k0, &mut acc);
        for (o, t) in out.iter_mut().zip(&acc) {
            store(t, o);
        }
        let zero = _mm512_setzero_si512();
        for x in acc
            .iter_mut()
            .chain(tmp.iter_mut())
            .chain(entry.iter_mut())
            .chain(f.iter_mut())
        {
            *x = zero;
        }
    }
}

/// `xs` (at most eight) in lane-interleaved limbs: limb `j` of lane `k`
/// at `[j][k]`, lanes past the last zero.
fn interleave<'a, const L: usize>(
    xs: impl IntoIterator<Item = &'a Uint<L>>,
    limbs: usize,
) -> Vec<[u64; LANES]> {
    let mut out = vec![[0u64; LANES]; limbs];
    for (k, x) in xs.into_iter().enumerate() {
        for (j, l) in to_limbs(x, limbs).into_iter().enumerate() {
            out[j][k] = l;
        }
    }
    out
}

/// Each limb's eight lanes as a vector.
#[target_feature(enable = "avx512f")]
fn loads(x: &[[u64; LANES]]) -> Vec<__m512i> {
    x.iter().map(|l| load(l)).collect()
}

/// Each limb broadcast to all eight lanes.
#[target_feature(enable = "avx512f")]
fn broadcast(x: &[u64]) -> Vec<__m512i> {
    x.iter().map(|l| _mm512_set1_epi64(*l as i64)).collect()
}

#[target_feature(enable = "avx512f")]
fn load(x: &[u64; LANES]) -> __m512i {
    // SAFETY: reads exactly the 64 bytes of `x` (unaligned load).
    unsafe { _mm512_loadu_si512(x.as_ptr().cast()) }
}

#[target_feature(enable = "avx512f")]
fn store(v: &__m512i, x: &mut [u64; LANES]) {
    // SAFETY: writes exactly the 64 bytes of `x` (unaligned store).
    unsafe { _mm512_storeu_si512(x.as_mut_ptr().cast(), *v) }
}

/// `table[d]` into `out`, reading every entry (masked blends).
#[target_feature(enable = "avx512f")]
fn lookup(table: &[Vec<__m512i>], d: u64, out: &mut [__m512i]) {
    let want = _mm512_set1_epi64(d as i64);
    for x in out.iter_mut() {
        *x = _mm512_setzero_si512();
    }
    for (t, entry) in table.iter().enumerate() {
        let hit = _mm512_cmpeq_epi64_mask(_mm512_set1_epi64(t as i64), want);
        for (o, e) in out.iter_mut().zip(entry) {
            *o = _mm512_mask_blend_epi64(hit, *o, *e);
        }
    }
}

/// Almost-Montgomery product per lane: `out = a·b·R⁻¹ mod m` up to one `m`
/// (`a, b < 2m` give `out < 2m`, as `4m < R`), limbs normalised.
///
/// Operand scanning, one pass over the columns per limb of `b`: column
/// `i + j` takes `lo(a_j·b_i) + lo(m_j·y) + hi(a_{j−1}·b_i) + hi(m_{j−1}·y)`
/// in one load and one store, with `y` chosen from column `i` first.
#[target_feature(enable = "avx512f,avx512ifma")]
fn amm(a: &[__m512i], b: &[__m512i], m: &[__m512i], k0: __m512i, out: &mut [__m512i]) {
    let n = m.len();
    let (a, b) = (&a[..n], &b[..n]);
    let zero = _mm512_setzero_si512();
    let mask = _mm512_set1_epi64(MASK as i64);
    // acc[i..=i+n] is the running sum at step i; every column takes at
    // most 4 terms below 2^52 (and a carry below 2^10) per step, n ≤ 80
    // steps: below 2^61.
    let mut acc = [zero; 2 * MAX_LIMBS + 1];
    for (i, &bi) in b.iter().enumerate() {
        let w = &mut acc[i..=i + n];
        let c0 = _mm512_madd52lo_epu64(w[0], a[0], bi);
        let y = _mm512_madd52lo_epu64(zero, c0, k0);
        // Column i is now ≡ 0 (mod 2^52): its carry moves up.
        let c0 = _mm512_madd52lo_epu64(c0, m[0], y);
        w[1] = _mm512_add_epi64(w[1], _mm512_srli_epi64::<52>(c0));
        for ((wj, (aj, ap)), (mj, mp)) in w[1..n]
            .iter_mut()
            .zip(a[1..].iter().zip(a))
            .zip(m[1..].iter().zip(m))
        {
            let t = _mm512_madd52lo_epu64(*wj, *aj, bi);
            let t = _mm512_madd52lo_epu64(t, *mj, y);
            let t = _mm512_madd52hi_epu64(t, *ap, bi);
            *wj = _mm512_madd52hi_epu64(t, *mp, y);
        }
        let t = _mm512_madd52hi_epu64(w[n], a[n - 1], bi);
        w[n] = _mm512_madd52hi_epu64(t, m[n - 1], y);
    }
    for j in n..2 * n {
        acc[j + 1] = _mm512_add_epi64(acc[j + 1], _mm512_srli_epi64::<52>(acc[j]));
        out[j - n] = _mm512_and_si512(acc[j], mask);
    }
}

#[cfg(test)]
mod tests {
    use crypto_bigint::{Odd, U1024, U2048, U4096};
    use proptest::prelude::*;

    use super::*;

    /// The odd modulus `m | 1`, its params and its eight-lane code; `None`
    /// only where the CPU lacks the instructions (then the crate runs the
    /// one-by-one path, which tests/properties.rs checks).
    fn lanes_for<const L: usize>(
        m: Uint<L>,
    ) -> Option<(Odd<Uint<L>>, FixedMontyParams<L>, Ifma<L>)> {
        let odd = Odd::new(m | Uint::ONE).unwrap();
        let params = FixedMontyParams::new_vartime(odd);
        let Some(ifma) = Ifma::new(&params) else {
            assert!(!available(), "IFMA detected but not used");
            std::eprintln!("skipping: this CPU has no AVX-512 IFMA");
            return None;
        };
        Some((odd, params, ifma))
    }

    /// `e` cut to its low `bits` bits.
    fn low_bits<const L: usize>(e: Uint<L>, bits: u32) -> Uint<L> {
        if bits == 0 {
            Uint::ZERO
        } else if bits < Uint::<L>::BITS {
            e.bitand(&Uint::MAX.shr_vartime(Uint::<L>::BITS - bits))
        } else {
            e
        }
    }

    fn check<const L: usize>(m: Uint<L>, bases: [Uint<L>; LANES], e: Uint<L>, bits: u32) {
        let Some((odd, params, ifma)) = lanes_for(m) else {
            return;
        };
        let nz = odd.as_nz_ref();
        let bases = bases.map(|b| b.rem_vartime(nz));
        let e = low_bits(e, bits);
        let got = ifma.pow(&bases, &e, bits);
        for (b, g) in bases.iter().zip(got) {
            assert_eq!(g, FixedMontyForm::new(b, &params).pow(&e).retrieve());
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

        #[test]
        fn matches_pow_2048(
            m in proptest::collection::vec(any::<u64>(), 32),
            b in proptest::collection::vec(any::<u64>(), 32 * 8),
            e in proptest::collection::vec(any::<u64>(), 32),
            bits in prop_oneof![Just(0u32), Just(1), Just(4), Just(63), Just(1023), Just(1024), Just(2048), 1u32..2048],
        ) {
            let mut mw: [u64; 32] = m.try_into().unwrap();
            mw[31] |= 1 << 63;
            let bases: [U2048; 8] = core::array::from_fn(|k| {
                U2048::from_words(b[32 * k..32 * (k + 1)].try_into().unwrap())
            });
            check(U2048::from_words(mw), bases, U2048::from_words(e.try_into().unwrap()), bits);
        }
    }

    /// [`Ifma::fixed_pow`] against crypto-bigint's power: `finish·b^e`
    /// for each lane's exponent below `2^{4·rows}` and finish below `m`.
    fn check_fixed<const L: usize, const H: usize>(
        m: Uint<L>,
        b: Uint<L>,
        rows: usize,
        exps: [Uint<H>; LANES],
        finish: [Uint<L>; LANES],
    ) {
        let Some((odd, params, ifma)) = lanes_for(m) else {
            return;
        };
        let nz = odd.as_nz_ref();
        let mut step = FixedMontyForm::new(&b.rem_vartime(nz), &params);
        let table: Vec<[Uint<L>; 16]> = (0..rows)
            .map(|_| {
                let mut row = [*FixedMontyForm::one(&params).as_montgomery(); 16];
                let mut x = FixedMontyForm::one(&params);
                for e in row.iter_mut().skip(1) {
                    x = x.mul(&step);
                    *e = *x.as_montgomery();
                }
                step = x.mul(&step);
                row
            })
            .collect();
        let lanes = ifma.fixed_lanes(&table);
        let exps = exps.map(|e| low_bits(e, 4 * rows as u32));
        let finish = finish.map(|f| f.rem_vartime(nz));
        let got = ifma.fixed_pow(&lanes, &exps, &finish);
        let base = FixedMontyForm::new(&b.rem_vartime(nz), &params);
        for ((e, f), g) in exps.iter().zip(&finish).zip(got) {
            let want = base.pow(e).mul(&FixedMontyForm::new(f, &params)).retrieve();
            assert_eq!(g, want);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]

        #[test]
        fn fixed_pow_matches_pow(
            m in proptest::collection::vec(any::<u64>(), 32),
            b in proptest::collection::vec(any::<u64>(), 32),
            e in proptest::collection::vec(any::<u64>(), 16 * 8),
            f in proptest::collection::vec(any::<u64>(), 32 * 8),
            rows in prop_oneof![Just(1usize), Just(16), Just(256), 1usize..=256],
        ) {
            let mut mw: [u64; 32] = m.try_into().unwrap();
            mw[31] |= 1 << 63;
            let exps: [U1024; 8] = core::array::from_fn(|k| {
                U1024::from_words(e[16 * k..16 * (k + 1)].try_into().unwrap())
            });
            let finish: [U2048; 8] = core::array::from_fn(|k| {
                U2048::from_words(f[32 * k..32 * (k + 1)].try_into().unwrap())
            });
            check_fixed(U2048::from_words(mw), U2048::from_words(b.try_into().unwrap()), rows, exps, finish);
        }
    }

    /// Fixed-base walks at 4096 bits with edge exponents and finishes
    /// (0, 1, m − 1, all ones).
    #[test]
    fn fixed_pow_edges_4096() {
        let m = U4096::MAX.wrapping_sub(&Uint::from_u64(188));
        let top = m.wrapping_sub(&Uint::ONE);
        let exps = [
            U2048::ZERO,
            U2048::ONE,
            U2048::MAX,
            U2048::MAX.shr_vartime(1),
            U2048::from_u64(16),
            U2048::from_u64(15),
            U2048::ONE.shl_vartime(2047),
            U2048::MAX,
        ];
        let finish = [
            Uint::ONE,
            Uint::ZERO,
            top,
            Uint::ONE,
            top,
            Uint::from_u64(2),
            Uint::ONE,
            top,
        ];
        check_fixed(m, top, 512, exps, finish);
        check_fixed(m, Uint::from_u64(3), 512, exps, finish);
    }

    /// Edge bases (0, 1, m − 1) and the 4096-bit size.
    #[test]
    fn edges_and_4096() {
        let m = U2048::MAX.wrapping_sub(&Uint::from_u64(188));
        let top = m.wrapping_sub(&Uint::ONE);
        let bases = [
            Uint::ZERO,
            Uint::ONE,
            top,
            top,
            Uint::from_u64(2),
            Uint::ONE,
            Uint::ZERO,
            top,
        ];
        check(m, bases, U2048::MAX, 2048);
        check(m, bases, Uint::from_u64(0xfedc_ba98), 37);
        let m4 = U4096::MAX.shr_vartime(3).wrapping_sub(&Uint::from_u64(4));
        let b4 = [
            Uint::from_u64(3),
            m4.shr_vartime(1),
            Uint::ONE,
            Uint::ZERO,
            m4,
            U4096::MAX,
            Uint::from_u64(7),
            Uint::from_u64(11),
        ];
        check(m4, b4, U4096::MAX.shr_vartime(7), 1100);
    }
}
