//! Montgomery multiplication modulo `n²` on raw fixed-width integers.
//!
//! crypto-bigint's `FixedMontyForm` carries its modulus parameters by value,
//! so every product copies them (four `Uint<L>` and more) and tables of
//! Montgomery forms are five times the size of their values. The products
//! of rendering (thousands per ray, on tables of bases) work on plain
//! `Uint<L>` Montgomery representatives instead, with this finely
//! integrated product-scanning (FIPS) multiplication: a three-word
//! accumulator per output column, one pass, no intermediate double-width
//! product. It is constant-time (the same instructions for every input:
//! fixed loops, a masked final subtraction) and checked against
//! crypto-bigint's by property tests (`tests/properties.rs`).

use crypto_bigint::{Limb, Uint, WideWord, Word, modular::FixedMontyParams};

/// The modulus, `-m⁻¹ mod 2^w` and the constants of Montgomery form for
/// raw products (borrowed from crypto-bigint's parameters).
#[derive(Clone, Copy)]
pub(crate) struct RawMonty<'p, const L: usize> {
    m: &'p [Word; L],
    inv: Word,
    one: &'p Uint<L>,
    r2: &'p Uint<L>,
}

/// A column accumulator: `lo + hi·2^{2w}`, three words in all.
#[derive(Clone, Copy)]
struct Acc {
    lo: WideWord,
    hi: Word,
}

impl Acc {
    const ZERO: Self = Self { lo: 0, hi: 0 };

    #[inline(always)]
    fn mac(&mut self, x: Word, y: Word) {
        let p = WideWord::from(x) * WideWord::from(y);
        let (s, c) = self.lo.overflowing_add(p);
        self.lo = s;
        self.hi += Word::from(c);
    }

    /// `self + other` (the sum of two column accumulators fits three
    /// words: a column holds at most `2L + 2` double-word terms).
    #[inline(always)]
    fn add(&mut self, other: &Self) {
        let (s, c) = self.lo.overflowing_add(other.lo);
        self.lo = s;
        self.hi += other.hi + Word::from(c);
    }

    /// Column `i` of `a²` from its cross products `Σ_{j<i−j} a_j·a_{i−j}`
    /// (in `self`): doubled, plus `a_{i/2}²` for even `i`.
    #[inline(always)]
    fn doubled_plus_diagonal(mut self, a: &[Word], i: usize) -> Self {
        self.hi = (self.hi << 1) | Word::from(self.lo >> (2 * Word::BITS - 1) != 0);
        self.lo <<= 1;
        if i.is_multiple_of(2) {
            self.mac(a[i / 2], a[i / 2]);
        }
        self
    }

    #[inline(always)]
    #[allow(clippy::cast_possible_truncation)]
    fn low(&self) -> Word {
        self.lo as Word
    }

    #[inline(always)]
    fn shift(&mut self) {
        self.lo = (self.lo >> Word::BITS) | (WideWord::from(self.hi) << Word::BITS);
        self.hi = 0;
    }
}

impl<'p, const L: usize> RawMonty<'p, L> {
    pub(crate) fn new(params: &'p FixedMontyParams<L>) -> Self {
        Self {
            m: params.modulus().as_ref().as_words(),
            inv: params.mod_neg_inv().0,
            one: params.one(),
            r2: params.r2(),
        }
    }

    /// `a·b·R⁻¹ mod m` for `a, b < m`; the result is `< m`.
    #[inline]
    pub(crate) fn mul(&self, a: &Uint<L>, b: &Uint<L>) -> Uint<L> {
        let (a, b, m) = (a.as_words(), b.as_words(), self.m);
        let mut u = [0 as Word; L];
        let mut out = [0 as Word; L];
        let mut acc = Acc::ZERO;
        for i in 0..L {
            for j in 0..i {
                acc.mac(a[j], b[i - j]);
                acc.mac(u[j], m[i - j]);
            }
            acc.mac(a[i], b[0]);
            let ui = acc.low().wrapping_mul(self.inv);
            u[i] = ui;
            acc.mac(ui, m[0]);
            acc.shift();
        }
        for i in L..2 * L {
            for j in (i - L + 1)..L {
                acc.mac(a[j], b[i - j]);
                acc.mac(u[j], m[i - j]);
            }
            out[i - L] = acc.low();
            acc.shift();
        }
        self.reduce_once(out, acc.low())
    }

    /// `a²·R⁻¹ mod m`: [`RawMonty::mul`] with each cross product
    /// `a_j·a_k` (`j ≠ k`) computed once and doubled, so a column costs
    /// half the multiplications of `a` (and all those of the reduction):
    /// `1.5·L²` word products instead of `2·L²`. Constant-time likewise.
    #[inline]
    pub(crate) fn square(&self, a: &Uint<L>) -> Uint<L> {
        let (a, m) = (a.as_words(), self.m);
        let mut u = [0 as Word; L];
        let mut out = [0 as Word; L];
        let mut acc = Acc::ZERO;
        // Each column: the cross products of `a` and the reduction's
        // products in one loop (two independent accumulators), then the
        // rest of the reduction's.
        for i in 0..L {
            let half = i.div_ceil(2);
            let mut cross = Acc::ZERO;
            for j in 0..half {
                cross.mac(a[j], a[i - j]);
                acc.mac(u[j], m[i - j]);
            }
            for j in half..i {
                acc.mac(u[j], m[i - j]);
            }
            acc.add(&cross.doubled_plus_diagonal(a, i));
            let ui = acc.low().wrapping_mul(self.inv);
            u[i] = ui;
            acc.mac(ui, m[0]);
            acc.shift();
        }
        for i in L..2 * L {
            let (lo, half) = (i - L + 1, i.div_ceil(2));
            let mut cross = Acc::ZERO;
            for j in lo..half {
                cross.mac(a[j], a[i - j]);
                acc.mac(u[j], m[i - j]);
            }
            // (half ≥ lo in these columns.)
            for j in half..L {
                acc.mac(u[j], m[i - j]);
            }
            acc.add(&cross.doubled_plus_diagonal(a, i));
            out[i - L] = acc.low();
            acc.shift();
        }
        self.reduce_once(out, acc.low())
    }

    /// `(a·d + c)·2^{-wk} mod m` for `a, c < m` and a short `d` of
    /// `k = d.len() ≤ L` words: `k` rounds of operand-scanning Montgomery
    /// reduction, `2·k·L` word products instead of a full product's
    /// `2·L²`. The result is `< m`. Constant-time in `a`, `d` and `c` for a
    /// given `k` (which is public: callers derive it from a public bound).
    #[inline]
    pub(crate) fn mul_short_add(&self, a: &Uint<L>, d: &[Word], c: &Uint<L>) -> Uint<L> {
        let (a, m) = (a.as_words(), self.m);
        // t = c, then per round t = (t + d_i·a + u_i·m) / 2^w, in L words
        // and a top word: t < 2m throughout (t < 2m and d_i, u_i < 2^w give
        // (2m + 2·(2^w − 1)·m) / 2^w < 2m).
        let mut t = *c.as_words();
        let mut top: Word = 0;
        for &di in d.iter().take(L) {
            // Two carry chains: t + d_i·a, and u_i·m added to its words.
            let (p0, mut c1) = split(mac3(t[0], di, a[0], 0));
            let ui = p0.wrapping_mul(self.inv);
            let (_, mut c2) = split(mac3(p0, ui, m[0], 0));
            for j in 1..L {
                let (pj, k1) = split(mac3(t[j], di, a[j], c1));
                let (qj, k2) = split(mac3(pj, ui, m[j], c2));
                t[j - 1] = qj;
                (c1, c2) = (k1, k2);
            }
            let (s, k) = split(WideWord::from(top) + WideWord::from(c1) + WideWord::from(c2));
            t[L - 1] = s;
            top = k;
        }
        self.reduce_once(t, top)
    }

    /// `(lo + hi·2^{wL})·2^{-wL} mod m` for a double-width value below
    /// `m·2^{wL}` (Montgomery reduction, `L²` word products): for example
    /// an element modulo `n²` reduced modulo `n`, up to the unit `2^{-wL}`.
    /// The result is `< m`; constant-time.
    #[inline]
    pub(crate) fn reduce_wide(&self, lo: &Uint<L>, hi: &Uint<L>) -> Uint<L> {
        let (hi, m) = (hi.as_words(), self.m);
        // Per round: t = (t + u·m) / 2^w, then the next word of `hi` enters
        // at the top. The window stays below 2^{wL} + m.
        let mut t = *lo.as_words();
        let mut top: Word = 0;
        for &h in hi {
            let ui = t[0].wrapping_mul(self.inv);
            let (_, mut c) = split(mac3(t[0], ui, m[0], 0));
            for j in 1..L {
                let (w, k) = split(mac3(t[j], ui, m[j], c));
                t[j - 1] = w;
                c = k;
            }
            let (s, k) = split(WideWord::from(top) + WideWord::from(c) + WideWord::from(h));
            t[L - 1] = s;
            top = k;
        }
        self.reduce_once(t, top)
    }

    /// `out + carry·2^{wL}` (below `2m`) reduced below `m`: `m` subtracted
    /// once when the sum carried out of `L` words or is at least `m`, by
    /// mask.
    #[inline(always)]
    fn reduce_once(&self, mut out: [Word; L], carry: Word) -> Uint<L> {
        let m = self.m;
        let mut diff = [0 as Word; L];
        let mut borrow: Word = 0;
        for j in 0..L {
            let (d, b1) = out[j].overflowing_sub(m[j]);
            let (d, b2) = d.overflowing_sub(borrow);
            diff[j] = d;
            borrow = Word::from(b1 | b2);
        }
        let take = carry | (borrow ^ 1);
        let mask = (0 as Word).wrapping_sub(take & 1);
        for j in 0..L {
            out[j] = (diff[j] & mask) | (out[j] & !mask);
        }
        Uint::from_words(out)
    }

    /// The Montgomery representative `x·R mod m` of `x < m`.
    #[inline]
    pub(crate) fn enter(&self, x: &Uint<L>) -> Uint<L> {
        self.mul(x, self.r2)
    }

    /// The value `x·R⁻¹ mod m` of a Montgomery representative `x`.
    #[inline]
    pub(crate) fn leave(&self, x: &Uint<L>) -> Uint<L> {
        let mut one = Uint::<L>::ZERO;
        one.as_mut_limbs()[0] = Limb::ONE;
        self.mul(x, &one)
    }

    /// The representative of `1`.
    pub(crate) fn one(&self) -> Uint<L> {
        *self.one
    }

    /// `base^e` for a secret exponent (representatives in and out),
    /// constant-time in `e`: fixed 4-bit windows over the full width of
    /// `Uint<E>`, each window's table entry read by a scan of all 16 entries
    /// with a mask. The same work as crypto-bigint's `pow`, on the faster
    /// product of this module.
    #[cfg(test)]
    pub(crate) fn pow_ct<const E: usize>(&self, base: &Uint<L>, e: &Uint<E>) -> Uint<L> {
        self.pow_ct_bits(base, e, Uint::<E>::BITS)
    }

    /// `base^e` for a secret `e < 2^{bits}` with a public bound `bits`:
    /// fixed 4-bit windows over the lowest `⌈bits/4⌉·4` bits only, so the
    /// work depends on `bits` and never on `e`. Higher bits of `e` are
    /// ignored: callers check `e < 2^{bits}` first.
    pub(crate) fn pow_ct_bits<const E: usize>(
        &self,
        base: &Uint<L>,
        e: &Uint<E>,
        bits: u32,
    ) -> Uint<L> {
        use zeroize::Zeroize;
        let mut table = [self.one(); 16];
        for j in 1..16 {
            table[j] = self.mul(&table[j - 1], base);
        }
        let digits = bits.min(Uint::<E>::BITS).div_ceil(4);
        let per_word = Word::BITS / 4;
        let words = e.as_words();
        let mut acc = self.one();
        for k in (0..digits).rev() {
            if k + 1 != digits {
                for _ in 0..4 {
                    acc = self.square(&acc);
                }
            }
            let word = words[(k / per_word) as usize];
            let mut entry = ct_lookup(&table, (word >> ((k % per_word) * 4)) & 0xf);
            acc = self.mul(&acc, &entry);
            entry.zeroize();
        }
        table.zeroize();
        acc
    }
}

/// `x + y·z + c` (never overflows two words).
#[inline(always)]
fn mac3(x: Word, y: Word, z: Word, c: Word) -> WideWord {
    WideWord::from(x) + WideWord::from(y) * WideWord::from(z) + WideWord::from(c)
}

/// The low and high words of `x`.
#[inline(always)]
#[allow(clippy::cast_possible_truncation)]
fn split(x: WideWord) -> (Word, Word) {
    (x as Word, (x >> Word::BITS) as Word)
}

/// `table[digit]` for a secret `digit < 16`, reading every entry and
/// keeping the wanted one by mask (no secret-dependent index or branch):
/// each entry's words ANDed with an all-ones or all-zeros mask from a
/// constant-time comparison, ORed together (a loop the compiler
/// vectorises).
pub(crate) fn ct_lookup<const L: usize>(table: &[Uint<L>; 16], digit: Word) -> Uint<L> {
    use crypto_bigint::Choice;
    let mut out = [0 as Word; L];
    for (j, t) in table.iter().enumerate() {
        // `Word` is u32 on 32-bit targets.
        #[allow(clippy::useless_conversion)]
        let hit = Choice::from_u64_eq(u64::from(digit), j as u64);
        let mask = Word::from(hit.to_u8()).wrapping_neg();
        for (o, w) in out.iter_mut().zip(t.as_words()) {
            *o |= w & mask;
        }
    }
    Uint::from_words(out)
}

#[cfg(test)]
mod tests {
    use crypto_bigint::{Odd, U1024, U2048, modular::FixedMontyForm};
    use proptest::prelude::*;

    use super::*;

    fn uint<const L: usize>(words: &[u64]) -> Uint<L> {
        let mut w = [0 as Word; L];
        for (i, x) in words.iter().enumerate() {
            // On 32-bit targets each u64 fills two words.
            #[allow(clippy::cast_possible_truncation)]
            if Word::BITS == 64 {
                w[i] = *x as Word;
            } else if 2 * i + 1 < L {
                w[2 * i] = *x as Word;
                w[2 * i + 1] = (*x >> 32) as Word;
            }
        }
        Uint::from_words(w)
    }

    /// crypto-bigint's product and ours agree on the modulus `m` (made odd,
    /// top bits as given) for `a, b` reduced below it.
    fn check<const L: usize>(m: &[u64], a: &[u64], b: &[u64]) {
        let m = uint::<L>(m) | Uint::ONE;
        let odd = Odd::new(m).unwrap();
        let params = FixedMontyParams::new_vartime(odd);
        let nz = odd.as_nz_ref();
        let (a, b) = (uint::<L>(a).rem_vartime(nz), uint::<L>(b).rem_vartime(nz));
        let (am, bm) = (
            FixedMontyForm::new(&a, &params),
            FixedMontyForm::new(&b, &params),
        );
        let mt = RawMonty::new(&params);
        let ours = mt.mul(am.as_montgomery(), bm.as_montgomery());
        assert_eq!(&ours, (am * bm).as_montgomery());
        assert_eq!(&mt.square(am.as_montgomery()), am.square().as_montgomery());
        assert_eq!(mt.enter(&a), *am.as_montgomery());
        assert_eq!(mt.leave(am.as_montgomery()), a);
        // Edge values: m − 1 times itself, zero, one.
        let top = m.wrapping_sub(&Uint::ONE);
        let tm = FixedMontyForm::from_montgomery(top, &params);
        assert_eq!(&mt.mul(&top, &top), (tm * tm).as_montgomery());
        assert_eq!(&mt.square(&top), tm.square().as_montgomery());
        assert_eq!(mt.square(&Uint::ZERO), Uint::ZERO);
        assert_eq!(mt.mul(&top, &Uint::ZERO), Uint::ZERO);
        assert_eq!(&mt.mul(&mt.one(), am.as_montgomery()), am.as_montgomery());
        // Constant-time powers by exponents of other widths, and 0.
        let e3 = Uint::<3>::from_words([b.as_words()[0], a.as_words()[0], 7 as Word]);
        assert_eq!(
            &mt.pow_ct(am.as_montgomery(), &e3),
            am.pow(&e3).as_montgomery()
        );
        assert_eq!(
            &mt.pow_ct(am.as_montgomery(), &b),
            am.pow(&b).as_montgomery()
        );
        assert_eq!(mt.pow_ct(am.as_montgomery(), &Uint::<2>::ZERO), mt.one());
        // Bounded powers: the exponent cut to `bits` bits, for bounds that
        // end inside, at and across windows and words.
        let width = Uint::<3>::BITS;
        for bits in [1, 2, 3, 4, 5, 63, 64, 65, 127, 128, 129, 190, width] {
            let e = e3.shl_vartime(width - bits).shr_vartime(width - bits);
            assert_eq!(
                &mt.pow_ct_bits(am.as_montgomery(), &e, bits),
                am.pow(&e).as_montgomery(),
                "{bits} bits"
            );
        }
        assert_eq!(mt.pow_ct_bits(am.as_montgomery(), &e3, 0), mt.one());
        // Wide reduction: (lo + hi·2^{wL})·2^{-wL}, checked as
        // result·2^{wL} ≡ lo + hi·2^{wL}, for any lo and hi < m.
        let r = FixedMontyForm::new(params.one(), &params);
        for (lo, hi) in [(b, a), (b, top), (Uint::MAX, top)] {
            let got = mt.reduce_wide(&lo, &hi);
            assert!(got < m, "wide reduction not reduced");
            let (lo_m, hi_m) = (
                FixedMontyForm::new(&lo.rem_vartime(nz), &params),
                FixedMontyForm::new(&hi, &params),
            );
            assert_eq!(FixedMontyForm::new(&got, &params) * r, lo_m + hi_m * r);
        }
        // Short products with an addend: result·2^{wk} ≡ a·d + c (mod m),
        // for d of 1, 2, 3 and L words (d may exceed m), c = b and c = m − 1.
        for c in [b, top] {
            let cm = FixedMontyForm::new(&c, &params);
            for k in [1, 2, 3, L] {
                let k = k.min(L);
                let d = &b.as_words()[..k];
                let mut dw = [0 as Word; L];
                dw[..k].copy_from_slice(d);
                let dm = FixedMontyForm::new(&Uint::from_words(dw).rem_vartime(nz), &params);
                let pow2 = if k == L {
                    *params.one()
                } else {
                    Uint::<L>::ONE
                        .shl_vartime(k as u32 * Word::BITS)
                        .rem_vartime(nz)
                };
                let got = mt.mul_short_add(&a, d, &c);
                assert!(got < m, "{k} words: not reduced");
                assert_eq!(
                    FixedMontyForm::new(&got, &params) * FixedMontyForm::new(&pow2, &params),
                    am * dm + cm,
                    "{k} words"
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, .. ProptestConfig::default() })]

        #[test]
        fn matches_crypto_bigint_2048(
            m in proptest::collection::vec(any::<u64>(), 32),
            a in proptest::collection::vec(any::<u64>(), 32),
            b in proptest::collection::vec(any::<u64>(), 32),
            top in 0u32..64,
        ) {
            // Vary the modulus' length: full width down to 63 bits short.
            let mut m = m;
            m[31] >>= top;
            m[31] |= 1u64 << (63 - top);
            check::<{ U2048::LIMBS }>(&m, &a, &b);
        }

        #[test]
        fn matches_crypto_bigint_1024(
            m in proptest::collection::vec(any::<u64>(), 16),
            a in proptest::collection::vec(any::<u64>(), 16),
            b in proptest::collection::vec(any::<u64>(), 16),
        ) {
            check::<{ U1024::LIMBS }>(&m, &a, &b);
        }
    }
}
