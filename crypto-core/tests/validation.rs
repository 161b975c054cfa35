//! Validation of untrusted encodings: elements, ciphertexts, params, keys.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::fixture1024;
use crypt3d_core::{
    Ciphertext, Element, Error, FreshEncryptor, MasterSecret, Params, Profile, RawCiphertext,
    ServerKey, UserKey, crypto_bigint::Uint, n1024,
};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

#[test]
fn elements_out_of_range_or_not_units_are_rejected() {
    let p = &fixture1024().params;
    let n: Uint<32> = p.n().resize();
    let n2 = *p.n_squared();
    assert_eq!(p.element(Uint::ZERO), Err(Error::ElementOutOfRange));
    assert_eq!(p.element(n2), Err(Error::ElementOutOfRange));
    assert_eq!(
        p.element(n2.wrapping_add(&Uint::ONE)),
        Err(Error::ElementOutOfRange)
    );
    assert_eq!(p.element(Uint::MAX), Err(Error::ElementOutOfRange));
    // Multiples of n are not units.
    assert_eq!(p.element(n), Err(Error::ElementNotUnit));
    assert_eq!(
        p.element(n.wrapping_mul(&Uint::<1>::from_u64(12345))),
        Err(Error::ElementNotUnit)
    );
    assert_eq!(p.element(n2.wrapping_sub(&n)), Err(Error::ElementNotUnit));
    // Boundary values that are units.
    assert!(p.element(Uint::ONE).is_ok());
    assert!(p.element(n2.wrapping_sub(&Uint::ONE)).is_ok());
    assert!(p.element(n.wrapping_add(&Uint::ONE)).is_ok());
}

#[test]
fn wrong_size_encodings_are_rejected() {
    let p = &fixture1024().params;
    let good = Element::<32>::ONE.to_bytes();
    assert_eq!(good.len(), 256);
    assert!(p.element_from_bytes(&good).is_ok());
    for len in [0, 1, 255, 257, 512] {
        let v = vec![1u8; len];
        assert_eq!(
            p.element_from_bytes(&v),
            Err(Error::InvalidLength {
                expected: 256,
                found: len
            })
        );
    }
    let ct = Ciphertext::<32>::new(Element::ONE, Element::ONE).to_bytes();
    assert!(p.ciphertext_from_bytes(&ct).is_ok());
    assert_eq!(
        p.ciphertext_from_bytes(&ct[..511]),
        Err(Error::InvalidLength {
            expected: 512,
            found: 511
        })
    );
    // A valid length with an invalid half.
    let mut bad = ct.clone();
    bad[256..].fill(0);
    assert_eq!(p.ciphertext_from_bytes(&bad), Err(Error::ElementOutOfRange));
    let mut buf = [0u8; 100];
    assert!(Element::<32>::ONE.write_bytes(&mut buf).is_err());
}

#[test]
fn params_are_validated() {
    let p = &fixture1024().params;
    let n = *p.n();
    let g = p.g();
    assert!(n1024::Params::from_parts(n, g).is_ok());
    assert!(matches!(
        n1024::Params::from_parts(n.wrapping_add(&Uint::ONE), g),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n.shr_vartime(1) | Uint::ONE, g),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, Uint::ONE),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, *p.n_squared()),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, n.resize()),
        Err(Error::InvalidParams(_))
    ));
    // Byte round trip and length check.
    let bytes = p.to_bytes();
    assert_eq!(bytes.len(), n1024::Params::ENCODED_BYTES);
    assert_eq!(n1024::Params::from_bytes(&bytes).unwrap(), *p);
    assert!(matches!(
        n1024::Params::from_bytes(&bytes[1..]),
        Err(Error::InvalidLength { .. })
    ));
    // Fingerprints differ between parameter sets.
    let q = &common::fixture2048().params;
    assert_ne!(p.fingerprint().0, q.fingerprint().0);
    assert_eq!(p.fingerprint().to_string().len(), 64);
}

#[test]
fn keys_are_validated_against_their_profiles_bounds() {
    let p = &fixture1024().params;
    for profile in Profile::ALL {
        assert_eq!(
            UserKey::<34>::from_uint(p, Uint::ZERO, profile).unwrap_err(),
            Error::InvalidKey
        );
        assert_eq!(
            MasterSecret::from_uint(p, Uint::ZERO, profile).unwrap_err(),
            Error::InvalidKey
        );
        // x below 2^secret_bits, shares below 2^share_bits: the largest
        // values are taken, one more is refused.
        let top = |bits: u32| -> Uint<34> { Uint::MAX.shr_vartime(Uint::<34>::BITS - bits) };
        let xb = profile.secret_bits(1024);
        let x: Uint<32> = Uint::MAX.shr_vartime(Uint::<32>::BITS - xb);
        assert!(MasterSecret::from_uint(p, x, profile).is_ok());
        assert_eq!(
            MasterSecret::from_uint(p, x.wrapping_add(&Uint::ONE), profile).unwrap_err(),
            Error::InvalidKey
        );
        let sb = profile.share_bits(1024);
        assert_eq!(sb, xb + 128);
        assert!(UserKey::<34>::from_uint(p, top(sb), profile).is_ok());
        assert!(ServerKey::<34>::from_parts(p, top(sb), true, profile).is_ok());
        // User shares of the annihilating split lie below the group order
        // (`|n| − 1` bits), server shares below `2^{2·|n|}` (`2n·y`).
        assert!(UserKey::<34>::from_uint(p, top(1023), profile).is_ok());
        assert!(ServerKey::<34>::from_parts(p, top(2048), false, profile).is_ok());
        assert_eq!(
            UserKey::<34>::from_uint(p, top(sb.max(1023) + 1), profile).unwrap_err(),
            Error::InvalidKey
        );
        assert_eq!(
            ServerKey::<34>::from_parts(p, top(2049), false, profile).unwrap_err(),
            Error::InvalidKey
        );
        let master = MasterSecret::from_uint(p, x, profile).unwrap();
        assert_eq!(
            master.split_with::<16, 34>(p, &top(sb + 1)).unwrap_err(),
            Error::InvalidKey
        );
    }
    // The exponent lengths at 1024 bits, as SECURITY.md states them.
    let lengths = Profile::ALL.map(|pr| {
        (
            pr.secret_bits(1024),
            pr.share_bits(1024),
            pr.randomness_bits(1024),
        )
    });
    assert_eq!(
        lengths,
        [(1024, 1152, 1022), (512, 640, 512), (160, 288, 160)]
    );
    assert_eq!(Profile::Short.secret_bits(2048), 224);
    assert_eq!(Profile::Short.secret_bits(3072), 256);
}

/// A share decoded from bytes is unchecked until used: one above its
/// profile's bound is refused by every operation, not silently cut.
#[test]
fn an_oversized_decoded_share_is_refused_when_used() {
    let f = fixture1024();
    let p = &f.params;
    let short = MasterSecret::from_uint(p, Uint::from_u64(12345), Profile::Short).unwrap();
    let (u, s) = short
        .split::<16, 34, _>(p, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    // Re-label the full-profile fixture's shares as short ones: as bytes.
    let relabel = |bytes: Vec<u8>| -> Vec<u8> {
        let want = postcard::to_allocvec(&Profile::Short).unwrap();
        let have = postcard::to_allocvec(&Profile::Full).unwrap();
        let mut b = bytes;
        // The profile follows the 32-byte fingerprint.
        assert_eq!(b[32..32 + have.len()], have[..]);
        b[32..32 + want.len()].copy_from_slice(&want);
        b
    };
    let big_user: UserKey<34> =
        postcard::from_bytes(&relabel(postcard::to_allocvec(&f.user_a).unwrap())).unwrap();
    // A server share of `2^{2·|n|} + 1`, above every bound: its encoding
    // ends with the 272-byte little-endian magnitude, then the sign.
    let one = ServerKey::<34>::from_parts(p, Uint::ONE, false, Profile::Short).unwrap();
    let mut bytes = postcard::to_allocvec(&one).unwrap();
    let start = bytes.len() - 1 - Uint::<34>::BYTES;
    assert_eq!(bytes[start], 1);
    bytes[start + 2048 / 8] = 1;
    let big_server: ServerKey<34> = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(big_user.profile(), Profile::Short);
    let ct = p
        .encrypt(&Uint::from_u64(5), &u, &mut ChaCha8Rng::seed_from_u64(2))
        .unwrap();
    assert_eq!(p.decrypt(&ct, &big_user), Err(Error::InvalidKey));
    assert_eq!(
        p.reencrypt(&ct, &big_server).unwrap_err(),
        Error::InvalidKey
    );
    assert_eq!(
        p.predecrypt(&ct, &big_server).unwrap_err(),
        Error::InvalidKey
    );
    assert_eq!(big_user.encryption_key(p).unwrap_err(), Error::InvalidKey);
    assert!(FreshEncryptor::new(p, &big_user).is_err());
    // The genuine short shares work.
    let re = p.reencrypt(&ct, &s).unwrap();
    assert_eq!(p.decrypt_master(&re, &short).unwrap(), Uint::from_u64(5));
}

#[test]
fn serde_round_trips_and_revalidates() {
    let f = fixture1024();
    let p = &f.params;
    let bytes = postcard::to_allocvec(p).unwrap();
    let back: n1024::Params = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, *p);
    // Corrupting n (make it even) is caught on deserialisation.
    let mut bad = bytes.clone();
    bad[1] ^= 1; // first byte of n after the length prefix: its low bit
    assert!(postcard::from_bytes::<n1024::Params>(&bad).is_err());
    // Truncation is caught.
    assert!(postcard::from_bytes::<n1024::Params>(&bytes[..bytes.len() - 1]).is_err());

    let ct = Ciphertext::new(p.element(Uint::from_u64(3)).unwrap(), Element::ONE);
    let raw: RawCiphertext<32> =
        postcard::from_bytes(&postcard::to_allocvec(&ct).unwrap()).unwrap();
    assert_eq!(p.check_ciphertext(&raw).unwrap(), ct);
    let zero = RawCiphertext::<32> {
        e1: Uint::ZERO,
        e2: Uint::ONE,
    };
    assert_eq!(p.check_ciphertext(&zero), Err(Error::ElementOutOfRange));

    let kb = postcard::to_allocvec(&f.user_a).unwrap();
    let k: n1024::UserKey = postcard::from_bytes(&kb).unwrap();
    assert!(crypt3d_core::ctutils_eq(&k, &f.user_a));
    let sb = postcard::to_allocvec(&f.server_a).unwrap();
    let s: n1024::ServerKey = postcard::from_bytes(&sb).unwrap();
    assert!(crypt3d_core::ctutils_eq(&s, &f.server_a));
    let mb = postcard::to_allocvec(&f.master).unwrap();
    let m: n1024::MasterSecret = postcard::from_bytes(&mb).unwrap();
    assert_eq!(m.fingerprint(), p.fingerprint());
    let _ = Params::<16, 32>::MODULUS_BITS;
}

#[test]
fn candidates_are_range_checked_then_confirmed_in_batches() {
    use crypt3d_core::Candidate;
    let f = fixture1024();
    let p = &f.params;
    let n: Uint<32> = p.n().resize();
    let n2 = *p.n_squared();
    let bytes = |x: &Uint<32>| x.to_le_bytes().as_slice().to_vec();
    // Range: below n², anything else is refused at once.
    assert_eq!(
        p.candidate_from_bytes(&bytes(&n2)),
        Err(Error::ElementOutOfRange)
    );
    assert!(matches!(
        p.candidate_from_bytes(&[0u8; 3]),
        Err(Error::InvalidLength { .. })
    ));
    let non_unit = p.candidate_from_bytes(&bytes(&n)).unwrap();
    let zero = p.candidate_from_bytes(&[0u8; 256]).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(7);
    let good = candidates(5, &mut r);
    assert!(p.confirm_units_slice(&good).is_ok());
    let arr: [Candidate<32>; 5] = good.clone().try_into().unwrap();
    let elems = p.confirm_units(&arr).unwrap();
    assert_eq!(elems.map(Candidate::from), arr);
    // One bad value spoils the batch, with the single check's error.
    let mut bad = good.clone();
    bad[3] = non_unit;
    assert_eq!(p.confirm_units_slice(&bad), Err(Error::ElementNotUnit));
    bad[3] = zero;
    assert_eq!(p.confirm_units_slice(&bad), Err(Error::ElementOutOfRange));
    // Products of candidates equal products of elements, and a non-unit
    // base with a non-zero exponent makes the product a non-unit.
    let terms: Vec<(Candidate<32>, u64)> = good.iter().map(|c| (*c, 0xAB_CDEF)).collect();
    let as_elems: Vec<(Element<32>, u64)> = elems.iter().map(|e| (*e, 0xAB_CDEF)).collect();
    let prod = p.multi_pow_candidates_vartime(&terms);
    assert_eq!(prod, p.multi_pow_vartime(&as_elems).into());
    let mut with_bad = terms.clone();
    with_bad[0] = (non_unit, 1);
    let bad_prod = p.multi_pow_candidates_vartime(&with_bad);
    assert_eq!(
        p.confirm_units_slice(&[bad_prod]),
        Err(Error::ElementNotUnit)
    );
    // With exponent zero the bad base takes no part.
    with_bad[0] = (non_unit, 0);
    let skipped = p.multi_pow_candidates_vartime(&with_bad);
    assert!(p.confirm_units_slice(&[skipped]).is_ok());
}

#[test]
fn candidate_decryption_rejects_non_units() {
    let f = fixture1024();
    let p = &f.params;
    let mut r = ChaCha8Rng::seed_from_u64(8);
    let d = Uint::from_u64(4242);
    let ct = p.encrypt(&d, &f.user_a, &mut r).unwrap();
    let stored = p.reencrypt(&ct, &f.server_a).unwrap();
    let pre = p.predecrypt(&stored, &f.server_b).unwrap();
    let factor = p.decryption_factor(&pre.e1, &f.user_b).unwrap();
    let c = pre.e2.into();
    assert_eq!(p.decrypt_candidate_with_factor(&c, &factor).unwrap(), d);
    assert_eq!(factor.apply_candidate(&c), factor.apply(&pre.e2).into());
    let n: Uint<32> = p.n().resize();
    let non_unit = p.candidate_from_bytes(n.to_le_bytes().as_slice()).unwrap();
    assert_eq!(
        p.decrypt_candidate_with_factor(&non_unit, &factor),
        Err(Error::Decryption)
    );
}

#[test]
fn prepared_products_match_plain_products() {
    use crypt3d_core::Candidate;
    let f = fixture1024();
    let p = &f.params;
    let mut r = ChaCha8Rng::seed_from_u64(9);
    let ct = p.encrypt(&Uint::from_u64(3), &f.user_a, &mut r).unwrap();
    let factor = p.reencryption_factor(&ct.e1, &f.server_a).unwrap();
    let bases = candidates(8, &mut r);
    // Trilinear-like weights summing to 2^24, a single full-weight base,
    // and weights with zeros.
    let sum = 1u64 << 24;
    let weight_sets: [[u64; 8]; 3] = [
        [
            3_000_000, 2_000_000, 1_000_000, 777_216, 5_000_000, 4_000_000, 500_000, 500_000,
        ],
        [sum, 0, 0, 0, 0, 0, 0, 0],
        [0, 0, 1, sum - 2, 0, 1, 0, 0],
    ];
    let prepared = factor.for_products(sum).unwrap();
    assert_eq!(prepared.sum(), sum);
    // The factor 1 prepared (the per-voxel public cloud's products).
    let unit = p.product_factor(sum).unwrap();
    for ws in weight_sets {
        assert_eq!(ws.iter().sum::<u64>(), sum);
        let terms: Vec<(Candidate<32>, u64)> = bases.iter().copied().zip(ws).collect();
        let product = p.multi_pow_candidates_vartime(&terms);
        let plain = factor.apply_candidate(&product);
        assert_eq!(prepared.apply_product_vartime(&terms).unwrap(), plain);
        assert_eq!(unit.apply_product_vartime(&terms).unwrap(), product);
    }
    assert_eq!(p.product_factor(0).unwrap_err(), Error::Empty);
    // Exponents that do not sum to the prepared total are refused.
    let mut terms: Vec<(Candidate<32>, u64)> = bases.iter().map(|b| (*b, sum / 8)).collect();
    terms[0].1 += 1;
    assert_eq!(
        prepared.apply_product_vartime(&terms),
        Err(Error::ExponentSum)
    );
    terms[0].1 = u64::MAX;
    assert_eq!(
        prepared.apply_product_vartime(&terms),
        Err(Error::ExponentSum)
    );
    assert_eq!(factor.for_products(0).unwrap_err(), Error::Empty);
    assert!(format!("{prepared:?}").contains("redacted"));
}

#[test]
fn fresh_encryptor_refuses_a_key_of_other_params() {
    let f = fixture1024();
    let mut r = ChaCha8Rng::seed_from_u64(10);
    let other = Params::<16, 32>::generate(&mut r, crypt3d_core::PrimeKind::Plain);
    assert_eq!(
        FreshEncryptor::new(&other, &f.user_a).unwrap_err(),
        Error::ParamsMismatch
    );
    let fresh = FreshEncryptor::new(&f.params, &f.user_a).unwrap();
    assert!(format!("{fresh:?}").contains("redacted"));
    assert_eq!(fresh.fingerprint(), f.params.fingerprint());
}

/// `count` valid candidates: the `e2` of encryptions of 0, 1, 2, … under
/// the fixture's first user key.
fn candidates(count: u64, r: &mut ChaCha8Rng) -> Vec<crypt3d_core::Candidate<32>> {
    let f = fixture1024();
    (0..count)
        .map(|i| {
            f.params
                .encrypt(&Uint::from_u64(i), &f.user_a, r)
                .unwrap()
                .e2
                .into()
        })
        .collect()
}

#[test]
fn master_public_keys_are_validated() {
    use crypt3d_core::{MasterPublicKey, Rerandomizer};
    let f = fixture1024();
    let p = &f.params;
    let pk = f.master.public_key(p).unwrap();
    pk.validate(p).unwrap();
    // Serde round trip, then validation of what came back.
    let bytes = postcard::to_allocvec(&pk).unwrap();
    let back: MasterPublicKey<32> = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, pk);
    back.validate(p).unwrap();
    // h = 1, h out of range, h not a unit, and another instance's params.
    let one = MasterPublicKey::new(p, Element::ONE, Profile::Full);
    assert_eq!(one.validate(p), Err(Error::InvalidKey));
    assert_eq!(
        Rerandomizer::new(p, &one).map(|_| ()),
        Err(Error::InvalidKey)
    );
    let mut raw = bytes.clone();
    let at = raw.len() - 32 * 8;
    raw[at..].fill(0xff);
    let big: MasterPublicKey<32> = postcard::from_bytes(&raw).unwrap();
    assert_eq!(big.validate(p), Err(Error::ElementOutOfRange));
    // Other params (g² is another valid generator of the same group).
    let g2 = p
        .g()
        .mul_mod_vartime(&p.g(), p.n_squared().to_nz().as_ref().unwrap());
    let other = n1024::Params::from_parts(*p.n(), g2).unwrap();
    assert_eq!(pk.validate(&other), Err(Error::ParamsMismatch));
}

/// `(1, 1 + D·n)` decrypts to the chosen `D` under any key, and `e1 = 1 + n`
/// turns a decryption into `−x_{j1} mod n`: every stage that exponentiates
/// by a secret share refuses an `e1` congruent to ±1 modulo n, whatever
/// key it holds.
#[test]
fn e1_congruent_to_plus_or_minus_one_mod_n_is_refused() {
    let f = fixture1024();
    let p = &f.params;
    let n: Uint<32> = p.n().resize();
    let n2 = *p.n_squared();
    let one_plus_dn = p
        .element(
            n.wrapping_mul(&Uint::<1>::from_u64(42))
                .wrapping_add(&Uint::ONE),
        )
        .unwrap();
    let degenerate = [
        Uint::ONE,
        n.wrapping_add(&Uint::ONE),
        n2.wrapping_sub(&Uint::ONE),
        n.wrapping_sub(&Uint::ONE),
        n2.wrapping_sub(&n).wrapping_sub(&Uint::ONE),
    ];
    for e1 in degenerate {
        let e1 = p.element(e1).unwrap();
        assert_eq!(p.check_e1(&e1), Err(Error::DegenerateE1));
        let ct = Ciphertext::new(e1, one_plus_dn);
        assert_eq!(p.decrypt(&ct, &f.user_a).err(), Some(Error::Decryption));
        assert_eq!(
            p.reencrypt(&ct, &f.server_a).err(),
            Some(Error::DegenerateE1)
        );
        assert_eq!(
            p.predecrypt(&ct, &f.server_b).err(),
            Some(Error::DegenerateE1)
        );
        assert_eq!(
            p.decrypt_master(&ct, &f.master).err(),
            Some(Error::Decryption)
        );
    }
    // An honest e1 passes.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let ct = p.encrypt(&Uint::from_u64(7), &f.user_a, &mut rng).unwrap();
    assert_eq!(p.check_e1(&ct.e1), Ok(()));
}

/// Decryption of unchecked candidates gives what decryption of elements
/// gives, and fails opaquely on a non-unit part instead of needing a unit
/// check first.
#[test]
fn decrypting_candidates_needs_no_unit_check_first() {
    use crypt3d_core::{Candidate, Error, crypto_bigint::Uint};
    let f = fixture1024();
    let p = &f.params;
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let d = Uint::<16>::from_u64(0xC0FFEE);
    let ct = p.encrypt(&d, &f.user_a, &mut rng).unwrap();
    let (e1, e2) = (Candidate::from(ct.e1), Candidate::from(ct.e2));
    assert_eq!(p.decrypt_candidates(&e1, &e2, &f.user_a).unwrap(), d);
    assert_eq!(p.decrypt(&ct, &f.user_a).unwrap(), d);
    let n: Uint<32> = p.n().resize();
    let non_unit = p
        .candidate_from_bytes(&n.wrapping_add(&n).to_le_bytes())
        .unwrap();
    let zero = p
        .candidate_from_bytes(&Uint::<32>::ZERO.to_le_bytes())
        .unwrap();
    for (a, b) in [(non_unit, e2), (e1, non_unit), (zero, e2), (e1, zero)] {
        assert!(matches!(
            p.decrypt_candidates(&a, &b, &f.user_a),
            Err(Error::Decryption)
        ));
    }
}
