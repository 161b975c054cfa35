//! Property tests of the scheme's homomorphisms and stages, on the fixture
//! keys (1024-bit n for most cases, 2048-bit n for a few).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Fixture, fixture1024, fixture2048};
use crypt3d_core::{
    FixedPoint, MAX_WINDOW_BITS, MAX_WINDOW_ENTRIES, Packing, SharedEncryptor, SharedReencryptor,
    crypto_bigint::{NonZero, RandomMod, Uint},
    window_width_for,
};
use proptest::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A uniformly random plaintext in `[0, n)`.
fn plaintext<const H: usize, const L: usize, const W: usize>(
    f: &Fixture<H, L, W>,
    r: &mut ChaCha8Rng,
) -> Uint<H> {
    Uint::random_mod_vartime(r, &NonZero::new(*f.params.n()).unwrap())
}

fn add_mod_n<const H: usize, const L: usize, const W: usize>(
    f: &Fixture<H, L, W>,
    a: &Uint<H>,
    b: &Uint<H>,
) -> Uint<H> {
    a.add_mod(b, &NonZero::new(*f.params.n()).unwrap())
}

fn mul_mod_n<const H: usize, const L: usize, const W: usize>(
    f: &Fixture<H, L, W>,
    a: &Uint<H>,
    c: u64,
) -> Uint<H> {
    let n = NonZero::new(*f.params.n()).unwrap();
    a.mul_mod_vartime(&Uint::<H>::from_u64(c).rem_vartime(&n), &n)
}

fn sum_and_scalar<const H: usize, const L: usize, const W: usize>(
    f: &Fixture<H, L, W>,
    seed: u64,
    c: u64,
    k: i64,
) {
    let p = &f.params;
    let mut r = rng(seed);
    let (d1, d2) = (plaintext(f, &mut r), plaintext(f, &mut r));
    let e1 = p.encrypt(&d1, &f.user_a, &mut r).unwrap();
    let e2 = p.encrypt(&d2, &f.user_a, &mut r).unwrap();
    // Server-side: re-encrypt, operate, pre-decrypt for B, decrypt by B.
    let s1 = p.reencrypt(&e1, &f.server_a).unwrap();
    let s2 = p.reencrypt(&e2, &f.server_a).unwrap();
    let to_b = |ct| {
        let pre = p.predecrypt(&ct, &f.server_b).unwrap();
        p.decrypt(&pre, &f.user_b).unwrap()
    };
    assert_eq!(to_b(p.add(&s1, &s2)), add_mod_n(f, &d1, &d2), "ServerSum");
    assert_eq!(
        to_b(p.scalar_mul_bounded(&s1, c, 64).unwrap()),
        mul_mod_n(f, &d1, c),
        "ScalMul"
    );
    assert_eq!(
        to_b(p.scalar_mul(&s1, &Uint::<H>::from_u64(c))),
        mul_mod_n(f, &d1, c),
        "full ScalMul"
    );
    // Negative exponent: E(D)^k with k < 0 is E(k·D mod n).
    let n = NonZero::new(*p.n()).unwrap();
    let kd = mul_mod_n(f, &d1, k.unsigned_abs());
    let expect = if k < 0 { kd.neg_mod(&n) } else { kd };
    assert_eq!(
        to_b(p.scalar_mul_signed(&s1, k).unwrap()),
        expect,
        "signed ScalMul"
    );
    // The user-encrypted ciphertexts add too (same user key).
    assert_eq!(
        p.decrypt(&p.add(&e1, &e2), &f.user_a).unwrap(),
        add_mod_n(f, &d1, &d2)
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, .. ProptestConfig::default() })]

    #[test]
    fn homomorphisms_1024(seed in any::<u64>(), c in any::<u64>(), k in any::<i64>()) {
        sum_and_scalar(fixture1024(), seed, c, k);
    }

    /// Re-encryption equals encrypting under the master secret with the
    /// same randomness, and pre-decryption then user decryption gives the
    /// plaintext, for either user as encrypter and either as reader.
    #[test]
    fn reencrypt_predecrypt_1024(seed in any::<u64>(), a_encrypts in any::<bool>(), a_reads in any::<bool>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let d = plaintext(f, &mut r);
        let (uenc, senc) = if a_encrypts { (&f.user_a, &f.server_a) } else { (&f.user_b, &f.server_b) };
        let (ured, sred) = if a_reads { (&f.user_a, &f.server_a) } else { (&f.user_b, &f.server_b) };
        let ct = p.encrypt(&d, uenc, &mut r).unwrap();
        let re = p.reencrypt(&ct, senc).unwrap();
        // Both encrypters' re-encryptions of the same (r, D) agree: e2 = g^{rx}(1+Dn).
        let other = if a_encrypts { (&f.user_b, &f.server_b) } else { (&f.user_a, &f.server_a) };
        let rr = Uint::<16>::random_mod_vartime(&mut r, &NonZero::new(p.n().shr_vartime(2)).unwrap()).wrapping_add(&Uint::ONE);
        let x = p.reencrypt(&p.encrypt_with_randomness(&d, uenc, &rr).unwrap(), senc).unwrap();
        let y = p.reencrypt(&p.encrypt_with_randomness(&d, other.0, &rr).unwrap(), other.1).unwrap();
        prop_assert_eq!(x, y);
        prop_assert_eq!(p.decrypt_master(&re, &f.master).unwrap(), d);
        let pre = p.predecrypt(&re, sred).unwrap();
        prop_assert_eq!(p.decrypt(&pre, ured).unwrap(), d);
    }

    /// Batched re-encryption (eight lanes at a time where the CPU has
    /// IFMA) gives the one-by-one results, in order, for any count (across
    /// the lane boundary) and either server share, a degenerate `e1`
    /// failing alone; the master secret decrypts the rest.
    #[test]
    fn reencrypt_many_matches_one_by_one(seed in any::<u64>(), count in 0usize..=11, bad in any::<prop::sample::Index>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let ds: Vec<_> = (0..count).map(|_| plaintext(f, &mut r)).collect();
        for (user, sk) in [(&f.user_a, &f.server_a), (&f.user_b, &f.server_b)] {
            let mut cts: Vec<_> = ds.iter().map(|d| p.encrypt(d, user, &mut r).unwrap()).collect();
            let bad = (count > 0).then(|| bad.index(count));
            if let Some(i) = bad {
                cts[i] = crypt3d_core::Ciphertext::new(crypt3d_core::Element::ONE, cts[i].e2);
            }
            let many = p.reencrypt_many(&cts, sk);
            let each: Vec<_> = cts.iter().map(|c| p.reencrypt(c, sk)).collect();
            prop_assert_eq!(&many, &each);
            for (i, (got, d)) in many.iter().zip(&ds).enumerate() {
                if Some(i) == bad {
                    prop_assert!(got.is_err());
                } else {
                    prop_assert_eq!(&p.decrypt_master(got.as_ref().unwrap(), &f.master).unwrap(), d);
                }
            }
        }
    }

    /// The shared re-encryptor gives `Factor::apply`'s result for any
    /// sequence of elements: runs of one mask (its fast path), fresh
    /// ciphertexts with other `e2 mod n` in between (its slow path), and
    /// after them the first mask again; and refuses what is not an element
    /// as `Params::element` does.
    #[test]
    fn shared_reencryptor_matches_factor_1024(seed in any::<u64>(), ds in any::<[u32; 4]>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let shared = SharedEncryptor::new(p, &f.user_a, &mut r).unwrap();
        let factor = p.reencryption_factor(shared.e1(), &f.server_a).unwrap();
        let mut re = SharedReencryptor::new(p, &factor);
        let mut inputs = Vec::new();
        for d in ds {
            inputs.push(*shared.encrypt_e2(&Uint::from_u32(d)).unwrap().as_uint());
        }
        inputs.push(*p.encrypt(&plaintext(f, &mut r), &f.user_a, &mut r).unwrap().e2.as_uint());
        inputs.push(*shared.encrypt_e2(&plaintext(f, &mut r)).unwrap().as_uint());
        inputs.push(Uint::ONE);
        inputs.push(p.n_squared().wrapping_sub(&Uint::ONE));
        for x in &inputs {
            let want = factor.apply(&p.element(*x).unwrap());
            prop_assert_eq!(re.reencrypt_e2(x).unwrap(), want);
        }
        let n: Uint<32> = p.n().resize();
        let k = Uint::<32>::from_u32(ds[0] | 1);
        for bad in [Uint::ZERO, *p.n_squared(), Uint::MAX, n, n.wrapping_mul(&k)] {
            let want = p.element(bad).unwrap_err();
            prop_assert_eq!(re.reencrypt_e2(&bad).unwrap_err(), want);
        }
        // Still right after refusals.
        let want = factor.apply(&p.element(inputs[0]).unwrap());
        prop_assert_eq!(re.reencrypt_e2(&inputs[0]).unwrap(), want);
    }

    /// Shared-e1 encryption gives the same ciphertexts as fresh encryption
    /// with that r, and the precomputed factors agree with the direct stages.
    #[test]
    fn shared_matches_fresh_1024(seed in any::<u64>(), small in any::<[u64; 3]>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let rr = Uint::<16>::random_mod_vartime(&mut r, &NonZero::new(p.n().shr_vartime(2)).unwrap()).wrapping_add(&Uint::ONE);
        let shared = SharedEncryptor::with_randomness(p, &f.user_a, &rr).unwrap();
        let packing = Packing::new(64).unwrap();
        let ds = [plaintext(f, &mut r), packing.pack(small).unwrap(), Uint::ZERO];
        let reenc = p.reencryption_factor(shared.e1(), &f.server_a).unwrap();
        let predec = p.predecryption_factor(shared.e1(), &f.server_b).unwrap();
        let dec = p.decryption_factor(shared.e1(), &f.user_b).unwrap();
        for d in ds {
            let fresh = p.encrypt_with_randomness(&d, &f.user_a, &rr).unwrap();
            let ct = shared.encrypt(&d).unwrap();
            prop_assert_eq!(ct, fresh);
            // Bounded encryption: the same e2 for every bound at or above
            // D's length (in, at and across words), refused below it.
            let len = d.bit_width();
            for bits in [len.max(1), len + 1, 63, 64, 65, 128, 192, 193, 1024, 4096] {
                let got = shared.encrypt_e2_bounded(&d, bits);
                if bits >= len {
                    prop_assert_eq!(got.unwrap(), ct.e2, "{} bits", bits);
                } else {
                    prop_assert!(got.is_err());
                }
            }
            if len > 1 {
                prop_assert!(shared.encrypt_e2_bounded(&d, len - 1).is_err());
            }
            let re = p.reencrypt(&ct, &f.server_a).unwrap();
            prop_assert_eq!(reenc.apply(&ct.e2), re.e2);
            let pre = p.predecrypt(&re, &f.server_b).unwrap();
            prop_assert_eq!(predec.apply(&re.e2), pre.e2);
            prop_assert_eq!(p.decrypt_with_factor(&pre.e2, &dec).unwrap(), d);
        }
        // Powers of a factor follow the e1-part of a weighted sum: a product
        // with exponents summing to k has e1-part e1^k, pre-decrypted by f^k.
        let cts = [shared.encrypt(&ds[1]).unwrap(), shared.encrypt(&ds[2]).unwrap()];
        let re: Vec<_> = cts.iter().map(|c| p.reencrypt(c, &f.server_a).unwrap()).collect();
        let (w0, w1) = (small[0] >> 40, small[1] >> 40);
        let e2 = p.multi_pow_bounded(&[(re[0].e2, w0), (re[1].e2, w1)], 24).unwrap();
        let k = w0 + w1;
        let pre = predec.pow_bounded(k, 25).unwrap().apply(&e2);
        let out = p.decrypt_with_factor(&pre, &dec.pow_bounded(k, 25).unwrap()).unwrap();
        prop_assert_eq!(out, mul_mod_n(f, &ds[1], w0));
    }

    #[test]
    fn pack_unpack(w in 8u32..=64, vals in any::<[u64; 3]>()) {
        let p = Packing::new(w).unwrap();
        let vals = vals.map(|v| v & p.slot_max());
        let packed: Uint<16> = p.pack(vals).unwrap();
        prop_assert_eq!(p.unpack(&packed).unwrap(), vals);
        // Packing is linear: a sum of packed values is the packed sum, while
        // no slot overflows.
        let half = vals.map(|v| v >> 1);
        let twice = p.pack::<16>(half).unwrap().wrapping_add(&p.pack(half).unwrap());
        prop_assert_eq!(p.unpack(&twice).unwrap(), half.map(|v| v * 2));
        if w < 64 {
            prop_assert!(p.pack::<16>([p.slot_max() + 1, 0, 0]).is_err());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3, .. ProptestConfig::default() })]

    #[test]
    fn homomorphisms_2048(seed in any::<u64>(), c in any::<u64>(), k in any::<i64>()) {
        sum_and_scalar(fixture2048(), seed, c, k);
    }
}

/// The window a table is sized to: never more entries than the cap,
/// wider as more powers share it, and fewest products in all (build and
/// uses) among the widths within the cap.
#[test]
fn window_width_is_the_cheapest_within_the_cap() {
    let cost = |bits: u32, w: u32, uses: u64| {
        let windows = u64::from(bits.div_ceil(w));
        (
            windows * ((1 << w) - 1),
            windows * ((1 << w) - 1) + uses * windows,
        )
    };
    for bits in 1..=64u32 {
        let mut last = 1;
        for uses in [
            0usize,
            1,
            10,
            100,
            1_000,
            10_000,
            65_536,
            1 << 20,
            usize::MAX,
        ] {
            let w = window_width_for(bits, uses);
            assert!(
                (1..=MAX_WINDOW_BITS.min(bits)).contains(&w),
                "{bits} bits, {uses} uses: {w}"
            );
            assert!(w >= last, "{bits} bits: narrower for more uses");
            last = w;
            let u = u64::try_from(uses).unwrap_or(u64::MAX).min(1 << 40);
            let (entries, mine) = cost(bits, w, u);
            assert!(entries <= MAX_WINDOW_ENTRIES as u64);
            for other in 1..=MAX_WINDOW_BITS.min(bits) {
                let (e, c) = cost(bits, other, u);
                if e <= MAX_WINDOW_ENTRIES as u64 {
                    assert!(
                        mine <= c,
                        "{bits} bits, {uses} uses: {w} costs more than {other}"
                    );
                }
            }
        }
    }
    // A 256² image's weight sums (24 bits): two windows of 12 bits.
    assert_eq!(window_width_for(24, 65_536), 12);
    // One power: narrow windows.
    assert!(window_width_for(24, 1) <= 3);
}

#[test]
fn pipeline_bound() {
    let fp = FixedPoint::DEFAULT;
    let bound = fp.max_slot_value().unwrap();
    assert!(
        bound < 1u128 << 49,
        "the packing bound: below 2^49 for q=8, f=16"
    );
    assert_eq!(bound, 255u128 * (1 << 24) * ((1 << 16) + (1 << 16)));
    assert!(Packing::for_pipeline(&fp, 64, 1024).is_ok());
    assert!(
        Packing::for_pipeline(&fp, 48, 1024).is_err(),
        "slot too narrow"
    );
    // A slot wide enough, but three of them would reach a tiny n.
    assert!(Packing::for_pipeline(&fp, 64, 192).is_err());
    let huge = FixedPoint {
        weight_bits: 16,
        transmittance_bits: 32,
        max_samples: u32::MAX,
    };
    assert!(Packing::for_pipeline(&huge, 64, 2048).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]

    /// The variable-time interleaved product agrees with the constant-time
    /// windowed one, for short and long term lists and zero exponents.
    #[test]
    fn multi_pow_vartime_matches_bounded(seed in any::<u64>(), len in 0usize..80, bits in 1u32..=24) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let terms: Vec<_> = (0..len)
            .map(|i| {
                let e = p.encrypt(&Uint::from_u64(i as u64), &f.user_a, &mut r).unwrap().e2;
                let k = if i % 5 == 0 { 0 } else { rand_core::Rng::next_u64(&mut r) & ((1u64 << bits) - 1) };
                (e, k)
            })
            .collect();
        let fast = p.multi_pow_vartime(&terms);
        let slow = if terms.is_empty() { crypt3d_core::Element::ONE } else { p.multi_pow_bounded_slice(&terms, bits).unwrap() };
        prop_assert_eq!(fast, slow);
    }

    /// Fixed-base encryption gives the square-and-multiply ciphertext for
    /// any plaintext and randomness, the extremes of r included, and
    /// refuses what it refuses.
    #[test]
    fn fresh_encryptor_matches_encrypt(seed in any::<u64>(), edge in 0u8..3) {
        let f = fixture1024();
        let p = &f.params;
        let fresh = crypt3d_core::FreshEncryptor::new(p, &f.user_a).unwrap();
        let mut r = rng(seed);
        let n = NonZero::new(*p.n()).unwrap();
        let d = RandomMod::random_mod_vartime(&mut r, &n);
        let quarter = p.n().shr_vartime(2);
        let rr = match edge {
            0 => Uint::ONE,
            1 => quarter,
            _ => RandomMod::random_mod_vartime(&mut r, &NonZero::new(quarter).unwrap()).wrapping_add(&Uint::ONE),
        };
        prop_assert_eq!(
            fresh.encrypt_with_randomness(&d, &rr).unwrap(),
            p.encrypt_with_randomness(&d, &f.user_a, &rr).unwrap()
        );
        prop_assert!(fresh.encrypt_with_randomness(&d, &Uint::ZERO).is_err());
        prop_assert!(fresh.encrypt_with_randomness(&d, &quarter.wrapping_add(&Uint::ONE)).is_err());
        prop_assert!(fresh.encrypt_with_randomness(p.n(), &rr).is_err());
    }

    /// Re-randomising a master-key ciphertext keeps its plaintext (through
    /// pre-decryption and decryption, and under the master secret), changes
    /// both halves, and equals the product with the encryption of 0 by
    /// `g^s, h^s` computed the slow way.
    #[test]
    fn rerandomize_keeps_plaintext(seed in any::<u64>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let pk = f.master.public_key(p).unwrap();
        // h = g^x is the e2 of the master-key encryption of 0 with r = 1.
        let one = p.encrypt_with_randomness(&Uint::ZERO, &f.user_a, &Uint::ONE).unwrap();
        prop_assert_eq!(pk.element(), &p.reencrypt(&one, &f.server_a).unwrap().e2);
        let rr = crypt3d_core::Rerandomizer::new(p, &pk).unwrap();
        let d = plaintext(f, &mut r);
        let c = p.reencrypt(&p.encrypt(&d, &f.user_a, &mut r).unwrap(), &f.server_a).unwrap();
        let c2 = rr.rerandomize(&c, &mut r).unwrap();
        prop_assert!(c2.e1 != c.e1 && c2.e2 != c.e2);
        prop_assert_eq!(p.decrypt_master(&c2, &f.master).unwrap(), d);
        let pre = p.predecrypt(&c2, &f.server_b).unwrap();
        prop_assert_eq!(p.decrypt(&pre, &f.user_b).unwrap(), d);
        // With a known s: (e1·g^s, e2·h^s).
        let s = Uint::from(seed | 1);
        let zero = p.encrypt_with_randomness(&Uint::ZERO, &f.user_a, &s).unwrap();
        let zero = p.reencrypt(&zero, &f.server_a).unwrap();
        prop_assert_eq!(rr.rerandomize_with(&c, &s).unwrap(), p.add(&c, &zero));
        prop_assert!(rr.rerandomize_with(&c, &Uint::ZERO).is_err());
    }

    /// Batch validation accepts what per-element validation accepts, and
    /// names the same error for the first bad element.
    #[test]
    fn batch_validation_matches_single(seed in any::<u64>(), bad in 0usize..10, kind in 0u8..3) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let mut xs: Vec<Uint<32>> = (0..8).map(|_| *p.encrypt(&Uint::ONE, &f.user_a, &mut r).unwrap().e2.as_uint()).collect();
        prop_assert!(p.validate_batch(&xs).is_ok());
        if bad < 8 {
            let n: Uint<32> = p.n().resize();
            xs[bad] = match kind {
                0 => n.wrapping_mul(&Uint::<1>::from_u64(3)),
                1 => Uint::ZERO,
                _ => *p.n_squared(),
            };
            let single = xs.iter().map(|x| p.element(*x)).find(|r| r.is_err()).unwrap().unwrap_err();
            prop_assert_eq!(p.validate_batch(&xs).unwrap_err(), single);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, .. ProptestConfig::default() })]

    /// A power table gives the same result as raising the factor directly.
    #[test]
    fn power_table_matches_pow_bounded(seed in any::<u64>(), k in any::<u64>(), bits in 1u32..=40) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let ct = p.encrypt(&Uint::from_u64(9), &f.user_a, &mut r).unwrap();
        let factor = p.decryption_factor(&ct.e1, &f.user_b).unwrap();
        let k = k & ((1u64 << bits) - 1);
        let table = factor.power_table(bits);
        let want = factor.pow_bounded(k, bits).unwrap().apply(&ct.e2);
        prop_assert_eq!(table.apply_pow_vartime(k, &ct.e2).unwrap(), want);
        prop_assert!(table.apply_pow_vartime(1u64 << bits, &ct.e2).is_err());
        prop_assert_eq!(format!("{table:?}"), format!("PowerTable({bits} bits, <redacted>)"));
    }

    /// The factor 1 prepared for products of trilinear weights (summing
    /// to 2^24) gives the plain product, at both sizes.
    #[test]
    fn prepared_unit_products_match_plain_products(seed in any::<u64>(), t in proptest::array::uniform3(0u64..=256)) {
        let w = |i: usize| [256 - t[i], t[i]];
        let weights: [u64; 8] = core::array::from_fn(|k| w(0)[k & 1] * w(1)[(k >> 1) & 1] * w(2)[(k >> 2) & 1]);
        fn check<const H: usize, const L: usize, const W: usize>(f: &Fixture<H, L, W>, seed: u64, weights: [u64; 8]) -> Result<(), TestCaseError> {
            let p = &f.params;
            let mut r = rng(seed);
            let terms: Vec<(crypt3d_core::Candidate<L>, u64)> = weights
                .iter()
                .map(|k| (p.encrypt(&Uint::from_u64(*k), &f.user_a, &mut r).unwrap().e2.into(), *k))
                .collect();
            let unit = p.product_factor(1 << 24).unwrap();
            prop_assert_eq!(unit.apply_product_vartime(&terms).unwrap(), p.multi_pow_candidates_vartime(&terms));
            Ok(())
        }
        check(fixture1024(), seed, weights)?;
        check(fixture2048(), seed, weights)?;
    }

    /// A window table gives the same element as the power table (and so
    /// as raising the factor directly), for any exponent and bound.
    #[test]
    fn window_table_matches_power_table(seed in any::<u64>(), k in any::<u64>(), bits in 1u32..=64, uses in 0usize..1 << 20) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let ct = p.encrypt(&Uint::from_u64(5), &f.user_a, &mut r).unwrap();
        let factor = p.decryption_factor(&ct.e1, &f.user_b).unwrap();
        let k = if bits == 64 { k } else { k & ((1u64 << bits) - 1) };
        let window = factor.window_table(bits);
        let binary = factor.power_table(bits);
        prop_assert_eq!(window.apply_pow_vartime(k, &ct.e2).unwrap(), binary.apply_pow_vartime(k, &ct.e2).unwrap());
        prop_assert_eq!(window.apply_pow_vartime(0, &ct.e2).unwrap(), ct.e2);
        // Sized to its uses: another window, the same powers.
        let sized = factor.window_table_for(bits, uses);
        prop_assert_eq!(sized.width(), window_width_for(bits, uses));
        prop_assert_eq!(sized.apply_pow_vartime(k, &ct.e2).unwrap(), binary.apply_pow_vartime(k, &ct.e2).unwrap());
        if bits < 64 {
            prop_assert!(sized.apply_pow_vartime(1u64 << bits, &ct.e2).is_err());
        }
        if bits < 64 {
            prop_assert!(window.apply_pow_vartime(1u64 << bits, &ct.e2).is_err());
        }
        prop_assert_eq!(format!("{window:?}"), format!("WindowTable({bits} bits, <redacted>)"));
        // Decrypting a candidate: the plaintext of h^k·e2 where that is an
        // unmasked element, a refusal for a non-unit.
        let e2 = p.candidate_from_bytes(&ct.e2.to_bytes()).unwrap();
        let want = p.unmasked_plaintext(&binary.apply_pow_vartime(k, &ct.e2).unwrap());
        prop_assert_eq!(window.decrypt_candidate_vartime(p, k, &e2).is_ok(), want.is_ok());
        if let Ok(w) = want {
            prop_assert_eq!(window.decrypt_candidate_vartime(p, k, &e2).unwrap(), w);
        }
        let zero = p.candidate_from_bytes(&vec![0u8; ct.e2.to_bytes().len()]).unwrap();
        prop_assert!(window.decrypt_candidate_vartime(p, k, &zero).is_err());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// Encrypting from the public encryption key `h = g^{x_{i1}}` (what an
    /// outsourcer holds) gives exactly the ciphertexts of encrypting with
    /// the secret share itself, in both layouts' encryptors.
    #[test]
    fn encryption_key_matches_user_key(seed in any::<u64>()) {
        let f = fixture1024();
        let p = &f.params;
        let mut r = rng(seed);
        let ek = f.user_a.encryption_key(p).unwrap();
        // h is the e2 of the user-encrypted 0 with r = 1.
        let one = p.encrypt_with_randomness(&Uint::ZERO, &f.user_a, &Uint::ONE).unwrap();
        prop_assert_eq!(ek.element(), &one.e2);
        ek.validate(p).unwrap();
        let rr = Uint::<16>::random_mod_vartime(&mut r, &NonZero::new(p.n().shr_vartime(2)).unwrap()).wrapping_add(&Uint::ONE);
        let d = plaintext(f, &mut r);
        let want = p.encrypt_with_randomness(&d, &f.user_a, &rr).unwrap();
        let fresh = crypt3d_core::FreshEncryptor::from_encryption_key(p, &ek).unwrap();
        prop_assert_eq!(fresh.encrypt_with_randomness(&d, &rr).unwrap(), want);
        let shared = SharedEncryptor::from_encryption_key_with_randomness(p, &ek, &rr).unwrap();
        prop_assert_eq!(shared.encrypt(&d).unwrap(), want);
        prop_assert!(SharedEncryptor::from_encryption_key_with_randomness(p, &ek, &Uint::ZERO).is_err());
    }
}

/// Batched fixed-base encryption (eight walks at a time where the CPU has
/// IFMA) gives the one-by-one ciphertexts, in order, at both sizes, for
/// counts across the lane boundary, the extremes of `r` included; draws
/// one `r` from each item's generator, as `encrypt` does; and refuses a
/// bad plaintext or `r` anywhere in the batch.
#[test]
fn fresh_encryptions_many_match_one_by_one() {
    fn check<const H: usize, const L: usize, const W: usize>(f: &Fixture<H, L, W>) {
        let p = &f.params;
        let fresh = crypt3d_core::FreshEncryptor::new(p, &f.user_a).unwrap();
        let quarter = p.n().shr_vartime(2);
        let mut r = rng(9);
        for count in [0usize, 1, 7, 8, 9, 17] {
            let items: Vec<(Uint<H>, Uint<H>)> = (0..count)
                .map(|i| {
                    let rr = match i % 5 {
                        0 => Uint::ONE,
                        1 => quarter,
                        _ => Uint::random_mod_vartime(&mut r, &NonZero::new(quarter).unwrap())
                            .wrapping_add(&Uint::ONE),
                    };
                    (plaintext(f, &mut r), rr)
                })
                .collect();
            let each: Vec<_> = items
                .iter()
                .map(|(d, rr)| fresh.encrypt_with_randomness(d, rr).unwrap())
                .collect();
            assert_eq!(
                fresh.encrypt_many_with_randomness(&items).unwrap(),
                each,
                "{count}"
            );
            if let Some((d, rr)) = items.first() {
                assert_eq!(
                    each[0],
                    p.encrypt_with_randomness(d, &f.user_a, rr).unwrap()
                );
            }
            // From generators: the same as encrypt with a clone of each.
            let mut gens: Vec<(Uint<H>, ChaCha8Rng)> = (0..count)
                .map(|i| (items[i].0, rng(100 + i as u64)))
                .collect();
            let want: Vec<_> = gens
                .iter()
                .map(|(d, g)| fresh.encrypt(d, &mut g.clone()).unwrap())
                .collect();
            assert_eq!(fresh.encrypt_many(&mut gens).unwrap(), want, "{count}");
            if count > 0 {
                let mut bad = items.clone();
                bad[count - 1].0 = *p.n();
                assert_eq!(
                    fresh.encrypt_many_with_randomness(&bad).unwrap_err(),
                    crypt3d_core::Error::PlaintextOutOfRange
                );
                let mut bad = items.clone();
                bad[count / 2].1 = Uint::ZERO;
                assert!(fresh.encrypt_many_with_randomness(&bad).is_err());
                bad[count / 2].1 = quarter.wrapping_add(&Uint::ONE);
                assert!(fresh.encrypt_many_with_randomness(&bad).is_err());
            }
        }
    }
    check(fixture1024());
    check(fixture2048());
}

/// An encryption key that is 1, not an element, or of other params is
/// refused before any table is built.
#[test]
fn bad_encryption_keys_are_refused() {
    let f = fixture1024();
    let p = &f.params;
    let one =
        crypt3d_core::EncryptionKey::new(p, p.element(Uint::ONE).unwrap(), Default::default());
    assert!(crypt3d_core::FreshEncryptor::from_encryption_key(p, &one).is_err());
    let mut r = rng(1);
    assert!(SharedEncryptor::from_encryption_key(p, &one, &mut r).is_err());
    assert_eq!(one.validate(p), Err(crypt3d_core::Error::InvalidKey));
}

/// `decrypt_candidates_many` gives what `decrypt_candidates` gives for
/// each ciphertext, in order: batches that fill and do not fill the eight
/// lanes of the IFMA code, with bad ciphertexts (non-units, zero, a
/// degenerate `e1`) among good ones.
fn decrypt_many_matches_one_by_one<const H: usize, const L: usize, const W: usize>(
    f: &Fixture<H, L, W>,
    seed: u64,
    count: usize,
) {
    use crypt3d_core::{Candidate, Error};
    let p = &f.params;
    let mut r = rng(seed);
    let mut cts: Vec<(Candidate<L>, Candidate<L>)> = (0..count)
        .map(|_| {
            let ct = p.encrypt(&plaintext(f, &mut r), &f.user_b, &mut r).unwrap();
            (ct.e1.into(), ct.e2.into())
        })
        .collect();
    let n: Uint<L> = p.n().resize();
    let cand = |x: Uint<L>| p.candidate_from_bytes(&x.to_le_bytes()).unwrap();
    let (good_e1, good_e2) = cts[0];
    for (i, bad) in [
        (cand(n.wrapping_add(&n)), good_e2),
        (good_e1, cand(n)),
        (cand(Uint::ZERO), good_e2),
        (cand(Uint::ONE), good_e2),
    ]
    .into_iter()
    .enumerate()
    {
        let at = (3 * i + 1) % (cts.len() + 1);
        cts.insert(at, bad);
    }
    let many = p.decrypt_candidates_many(&cts, &f.user_b);
    assert_eq!(many.len(), cts.len());
    for ((e1, e2), got) in cts.iter().zip(&many) {
        assert_eq!(got, &p.decrypt_candidates(e1, e2, &f.user_b));
    }
    assert_eq!(many.iter().filter(|r| r.is_ok()).count(), count);
    assert!(many.iter().any(|r| matches!(r, Err(Error::Decryption))));
}

#[test]
fn decrypt_candidates_many_matches_one_by_one_1024() {
    for (seed, count) in [(1, 1), (2, 8), (3, 13), (4, 16)] {
        decrypt_many_matches_one_by_one(fixture1024(), seed, count);
    }
}

#[test]
fn decrypt_candidates_many_matches_one_by_one_2048() {
    decrypt_many_matches_one_by_one(fixture2048(), 5, 9);
}

/// `predecrypt_many` gives what `predecrypt` gives for each ciphertext, in
/// order, for both fixture server keys, with a degenerate `e1` among them.
#[test]
fn predecrypt_many_matches_one_by_one() {
    use crypt3d_core::{Ciphertext, Element};
    let f = fixture1024();
    let p = &f.params;
    let mut r = rng(9);
    let mut cts: Vec<Ciphertext<32>> = (0..11)
        .map(|_| {
            let ct = p.encrypt(&plaintext(f, &mut r), &f.user_a, &mut r).unwrap();
            p.reencrypt(&ct, &f.server_a).unwrap()
        })
        .collect();
    cts.insert(5, Ciphertext::new(Element::ONE, cts[0].e2));
    for key in [&f.server_a, &f.server_b] {
        let many = p.predecrypt_many(&cts, key);
        assert_eq!(many.len(), cts.len());
        for (ct, got) in cts.iter().zip(&many) {
            assert_eq!(got, &p.predecrypt(ct, key));
        }
        assert!(many[5].is_err());
    }
    // Pre-decrypted for bob, bob's share decrypts them.
    let pre = p.predecrypt_many(&cts, &f.server_b);
    for (i, c) in pre.iter().enumerate().filter(|(i, _)| *i != 5) {
        assert!(p.decrypt(c.as_ref().unwrap(), &f.user_b).is_ok(), "{i}");
    }
}
