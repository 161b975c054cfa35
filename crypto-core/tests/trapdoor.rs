//! CRT decryption with the factorisation of `n` ([`Trapdoor`]) against
//! decryption with keys, on every kind of ciphertext the pipeline makes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::{
    Candidate, Ciphertext, Error, PrimeKind, Profile, Trapdoor,
    crypto_bigint::{NonZero, RandomMod, Uint},
    n1024,
};
use proptest::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

struct Fixture {
    p: n1024::Params,
    trapdoor: Trapdoor<16>,
    master: n1024::MasterSecret,
    users: Vec<(n1024::UserKey, n1024::ServerKey)>,
}

fn fixture(seed: u64, kind: PrimeKind, profile: Profile) -> Fixture {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (p, order) = n1024::Params::generate_with_order(&mut rng, kind);
    let trapdoor = order.trapdoor(&p).unwrap();
    let master = n1024::MasterSecret::generate(&p, &order, profile, &mut rng).unwrap();
    let users = (0..2)
        .map(|_| master.split(&p, &mut rng).unwrap())
        .collect();
    Fixture {
        p,
        trapdoor,
        master,
        users,
    }
}

fn decrypts(f: &Fixture, ct: &Ciphertext<32>) -> Uint<16> {
    f.p.decrypt_with_trapdoor(&Candidate::from(ct.e2), &f.trapdoor)
        .unwrap()
}

/// Fresh, re-encrypted, combined, scaled and pre-decrypted ciphertexts, for
/// safe and plain primes and every profile: the trapdoor gives what the
/// keys give.
#[test]
fn trapdoor_decrypts_what_the_keys_decrypt() {
    for (seed, kind, profile) in [
        (21, PrimeKind::Safe, Profile::Full),
        (22, PrimeKind::Plain, Profile::Full),
        (23, PrimeKind::Plain, Profile::Half),
        (24, PrimeKind::Plain, Profile::Short),
    ] {
        let f = fixture(seed, kind, profile);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
        let (ua, sa) = &f.users[0];
        let (ub, sb) = &f.users[1];
        let n = NonZero::new(*f.p.n()).unwrap();
        for _ in 0..4 {
            let d = Uint::<16>::random_mod_vartime(&mut rng, &n);
            let e = Uint::<16>::random_mod_vartime(&mut rng, &n);
            // Under the user's own key (stage 0).
            let ct = f.p.encrypt(&d, ua, &mut rng).unwrap();
            assert_eq!(decrypts(&f, &ct), d);
            // Under the master key (re-encrypted), as the KMA reads it.
            let re = f.p.reencrypt(&ct, sa).unwrap();
            assert_eq!(
                decrypts(&f, &re),
                f.p.decrypt_master(&re, &f.master).unwrap()
            );
            assert_eq!(decrypts(&f, &re), d);
            // Sums and public multiples, as interpolation and compositing make.
            let other =
                f.p.reencrypt(&f.p.encrypt(&e, ua, &mut rng).unwrap(), sa)
                    .unwrap();
            let k = 0xAB_CDEF_u64;
            let sum =
                f.p.add(&f.p.scalar_mul_bounded(&re, k, 24).unwrap(), &other);
            let want = d.mul_mod(&Uint::from_u64(k), &n).add_mod(&e, &n);
            assert_eq!(decrypts(&f, &sum), want);
            // Pre-decrypted for another user: still a ciphertext of d.
            let pre = f.p.predecrypt(&re, sb).unwrap();
            assert_eq!(f.p.decrypt(&pre, ub).unwrap(), d);
            assert_eq!(decrypts(&f, &pre), d);
        }
    }
}

/// Non-units fail with the opaque decryption error. (Every unit of
/// `Z*_{n²}` is `y·(1 + D·n)` for some `y` of order dividing `λ(n)`, so
/// every unit decrypts, as in Paillier's scheme.)
#[test]
fn non_ciphertexts_fail_opaquely() {
    let f = fixture(25, PrimeKind::Plain, Profile::Full);
    let p = &f.p;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n_sq = NonZero::new(*p.n_squared()).unwrap();
    let n_wide: Uint<32> = p.n().resize();
    let junk = [
        Uint::<32>::ZERO,
        Uint::ONE.wrapping_add(&n_wide),
        n_wide,
        p.n_squared().wrapping_sub(&Uint::ONE),
        Uint::<32>::random_mod_vartime(&mut rng, &n_sq),
        p.g(),
        n_wide.wrapping_add(&n_wide),
    ];
    for (i, x) in junk.iter().enumerate() {
        let c = p.candidate_from_bytes(&x.to_le_bytes()).unwrap();
        let got = p.decrypt_with_trapdoor(&c, &f.trapdoor);
        match i {
            // 1 + n = E(1) with y = 1; −1 = g^{ord(g)/2} and g itself
            // are E(0).
            1 => assert_eq!(got.unwrap(), Uint::ONE),
            3 | 5 => assert_eq!(got.unwrap(), Uint::ZERO),
            4 => assert!(got.is_ok()),
            _ => assert!(matches!(got, Err(Error::Decryption)), "{i}: {got:?}"),
        }
    }
}

/// `decrypt_with_trapdoor_many` gives what `decrypt_with_trapdoor` gives
/// for each `e2`, in order: batches that fill and do not fill the eight
/// lanes of the IFMA code, with non-units and a mismatched trapdoor.
#[test]
fn many_at_once_decrypt_as_one_by_one() {
    let f = fixture(29, PrimeKind::Plain, Profile::Full);
    let p = &f.p;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n_wide: Uint<32> = p.n().resize();
    let (u, s) = &f.users[0];
    for count in [1usize, 7, 8, 13, 16] {
        let mut e2s: Vec<Candidate<32>> = (0..count)
            .map(|i| {
                let ct = p
                    .encrypt(&Uint::from_u64(i as u64 * 977), u, &mut rng)
                    .unwrap();
                Candidate::from(p.reencrypt(&ct, s).unwrap().e2)
            })
            .collect();
        for (i, junk) in [Uint::<32>::ZERO, n_wide, n_wide.wrapping_add(&n_wide)]
            .into_iter()
            .enumerate()
        {
            let at = (5 * i + 2) % (e2s.len() + 1);
            e2s.insert(at, p.candidate_from_bytes(&junk.to_le_bytes()).unwrap());
        }
        let many = p.decrypt_with_trapdoor_many(&e2s, &f.trapdoor);
        assert_eq!(many.len(), e2s.len());
        for (e2, got) in e2s.iter().zip(&many) {
            assert_eq!(got, &p.decrypt_with_trapdoor(e2, &f.trapdoor));
        }
        assert_eq!(many.iter().filter(|r| r.is_ok()).count(), count);
        assert_eq!(
            many.iter()
                .filter(|r| matches!(r, Err(Error::Decryption)))
                .count(),
            3
        );
    }
    let other = fixture(30, PrimeKind::Plain, Profile::Full);
    let e2 = [Candidate::from(p.encrypt(&Uint::ONE, u, &mut rng).unwrap().e2); 3];
    assert!(
        p.decrypt_with_trapdoor_many(&e2, &other.trapdoor)
            .iter()
            .all(|r| matches!(r, Err(Error::ParamsMismatch)))
    );
}

/// 2048-bit params, their trapdoor, a user's split of the master secret,
/// and the generator that made them (seeded by `seed`), to go on with.
fn fixture_2048(
    seed: u64,
) -> (
    crypt3d_core::n2048::Params,
    Trapdoor<32>,
    crypt3d_core::n2048::UserKey,
    crypt3d_core::n2048::ServerKey,
    ChaCha8Rng,
) {
    use crypt3d_core::n2048;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (p, order) = n2048::Params::generate_with_order(&mut rng, PrimeKind::Plain);
    let trapdoor = order.trapdoor(&p).unwrap();
    let master = n2048::MasterSecret::generate(&p, &order, Profile::Full, &mut rng).unwrap();
    let (u, s) = master.split(&p, &mut rng).unwrap();
    (p, trapdoor, u, s, rng)
}

/// The same at 2048 bits (the IFMA code's moduli `p²`, `q²` of 2048 bits).
#[test]
fn many_at_once_decrypt_as_one_by_one_2048() {
    let (p, trapdoor, u, s, mut rng) = fixture_2048(31);
    let e2s: Vec<Candidate<64>> = (0..9u64)
        .map(|i| {
            let ct = p.encrypt(&Uint::from_u64(i << 40), &u, &mut rng).unwrap();
            Candidate::from(p.reencrypt(&ct, &s).unwrap().e2)
        })
        .collect();
    let many = p.decrypt_with_trapdoor_many(&e2s, &trapdoor);
    for (i, (e2, got)) in e2s.iter().zip(&many).enumerate() {
        assert_eq!(
            got.as_ref().unwrap(),
            &Uint::<32>::from_u64((i as u64) << 40)
        );
        assert_eq!(got, &p.decrypt_with_trapdoor(e2, &trapdoor));
    }
}

/// A trapdoor works for its own params only, and one that does not factor
/// `n` is refused when made, loaded or used.
#[test]
fn trapdoors_are_bound_to_their_params() {
    let a = fixture(26, PrimeKind::Plain, Profile::Full);
    let b = fixture(27, PrimeKind::Plain, Profile::Full);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let ct =
        a.p.encrypt(&Uint::from_u64(5), &a.users[0].0, &mut rng)
            .unwrap();
    let c = Candidate::from(ct.e2);
    assert!(matches!(
        a.p.decrypt_with_trapdoor(&c, &b.trapdoor),
        Err(Error::ParamsMismatch)
    ));
    // Debug redacts the factors.
    let dbg = format!("{:?}", a.trapdoor);
    assert!(dbg.contains("redacted"), "{dbg}");
    // Serde round trip, and tampered factors.
    let bytes = postcard::to_allocvec(&a.trapdoor).unwrap();
    let back: Trapdoor<16> = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(
        a.p.decrypt_with_trapdoor(&c, &back).unwrap(),
        Uint::from_u64(5)
    );
    // The body: fingerprint (32), then p and q, each a length byte and 128 bytes.
    assert_eq!(bytes.len(), 32 + 2 * (2 + 128));
    let p_at = 32 + 2;
    let q_at = p_at + 128 + 2;
    // p = q.
    let mut same = bytes.clone();
    same.copy_within(p_at..p_at + 128, q_at);
    assert!(postcard::from_bytes::<Trapdoor<16>>(&same).is_err());
    // An even p.
    let mut even = bytes.clone();
    even[p_at] &= !1;
    assert!(postcard::from_bytes::<Trapdoor<16>>(&even).is_err());
    // Another odd p: loads (it cannot know n), refused at use.
    let mut other = bytes.clone();
    other[p_at] ^= 2;
    if let Ok(t) = postcard::from_bytes::<Trapdoor<16>>(&other) {
        assert!(matches!(
            a.p.decrypt_with_trapdoor(&c, &t),
            Err(Error::InvalidKey)
        ));
        assert!(matches!(t.check(&a.p), Err(Error::InvalidKey)));
    }
    // Factors of another n under this fingerprint.
    let mut swapped = postcard::to_allocvec(&b.trapdoor).unwrap();
    swapped[..32].copy_from_slice(&bytes[..32]);
    let t: Trapdoor<16> = postcard::from_bytes(&swapped).unwrap();
    assert!(matches!(t.check(&a.p), Err(Error::InvalidKey)));
    assert!(Trapdoor::new(&a.p, &Uint::from_u64(3), &Uint::from_u64(5)).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Any plaintext, any weights: a weighted sum of re-encrypted
    /// ciphertexts (an interpolated sample) decrypts alike both ways.
    #[test]
    fn weighted_sums_decrypt_alike(
        ds in proptest::collection::vec(any::<u64>(), 1..6),
        ws in proptest::collection::vec(0u64..(1 << 24), 6),
    ) {
        use std::sync::OnceLock;
        static F: OnceLock<Fixture> = OnceLock::new();
        let f = F.get_or_init(|| fixture(28, PrimeKind::Plain, Profile::Full));
        let mut rng = ChaCha8Rng::seed_from_u64(ds[0]);
        let (u, s) = &f.users[0];
        let mut acc: Option<Ciphertext<32>> = None;
        for (d, w) in ds.iter().zip(&ws) {
            let ct = f.p.reencrypt(&f.p.encrypt(&Uint::from_u64(*d), u, &mut rng).unwrap(), s).unwrap();
            let term = f.p.scalar_mul_bounded(&ct, *w, 24).unwrap();
            acc = Some(match acc { Some(a) => f.p.add(&a, &term), None => term });
        }
        let acc = acc.unwrap();
        prop_assert_eq!(decrypts(f, &acc), f.p.decrypt_master(&acc, &f.master).unwrap());
    }
}

/// The batched calls' lanes: eight on IFMA CPUs or one, the same for
/// every modulus up to 4096 bits, one past them (the lanes' limit).
#[test]
fn batch_lanes_are_eight_or_one_and_one_past_4096_bits() {
    let lanes = crypt3d_core::batch_lanes(32);
    assert!(lanes == 8 || lanes == 1, "{lanes}");
    assert_eq!(crypt3d_core::batch_lanes(16), lanes);
    assert_eq!(crypt3d_core::batch_lanes(64), lanes);
    assert_eq!(crypt3d_core::batch_lanes(96), 1);
}

/// Bounded decryption (one prime's half) gives what the full CRT
/// decryption gives for every plaintext up to its bound, refuses one above
/// it and non-units as the full one does, one by one and many at once.
#[test]
fn bounded_decryption_is_the_full_one_up_to_its_bound() {
    let f = fixture(32, PrimeKind::Plain, Profile::Full);
    let p = &f.p;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (u, s) = &f.users[0];
    let n = NonZero::new(*p.n()).unwrap();
    // The private cloud's bound for 8 weight bits: 255·2^24.
    let max = 255u64 << 24;
    let stored = |d: Uint<16>, rng: &mut ChaCha8Rng| {
        Candidate::from(p.reencrypt(&p.encrypt(&d, u, rng).unwrap(), s).unwrap().e2)
    };
    let mut e2s = Vec::new();
    let mut want = Vec::new();
    for d in [0, 1, 977, max - 1, max] {
        e2s.push(stored(Uint::from_u64(d), &mut rng));
        want.push(Ok(d));
    }
    for d in [
        Uint::from_u64(max + 1),
        Uint::from_u64(u64::MAX),
        Uint::ONE.shl_vartime(64),
        Uint::<16>::random_mod_vartime(&mut rng, &n),
        n.wrapping_sub(&Uint::ONE),
    ] {
        e2s.push(stored(d, &mut rng));
        want.push(Err(Error::PlaintextAboveBound));
    }
    let n_wide: Uint<32> = p.n().resize();
    for junk in [Uint::<32>::ZERO, n_wide, n_wide.wrapping_add(&n_wide)] {
        e2s.push(p.candidate_from_bytes(&junk.to_le_bytes()).unwrap());
        want.push(Err(Error::Decryption));
    }
    for (e2, want) in e2s.iter().zip(&want) {
        let got = p.decrypt_bounded_with_trapdoor(e2, &f.trapdoor, max);
        assert_eq!(&got, want);
        if let Ok(d) = got {
            assert_eq!(
                p.decrypt_with_trapdoor(e2, &f.trapdoor).unwrap(),
                Uint::from_u64(d)
            );
        }
    }
    // Many at once, in batches that fill and do not fill the lanes.
    for count in [1, 8, 9, e2s.len()] {
        let many = p.decrypt_bounded_with_trapdoor_many(&e2s[..count], &f.trapdoor, max);
        assert_eq!(many, want[..count]);
    }
    // Another instance's trapdoor is refused, one by one and at once.
    let other = fixture(30, PrimeKind::Plain, Profile::Full);
    assert_eq!(
        p.decrypt_bounded_with_trapdoor(&e2s[0], &other.trapdoor, max),
        Err(Error::ParamsMismatch)
    );
    assert!(
        p.decrypt_bounded_with_trapdoor_many(&e2s[..3], &other.trapdoor, max)
            .iter()
            .all(|r| r == &Err(Error::ParamsMismatch))
    );
}

/// The same at 2048 bits, with the bound at its widest (`u64::MAX`).
#[test]
fn bounded_decryption_is_the_full_one_2048() {
    let (p, trapdoor, u, s, mut rng) = fixture_2048(33);
    let ds = [0u64, 5, 1 << 40, u64::MAX - 1, u64::MAX];
    let mut e2s: Vec<Candidate<64>> = ds
        .iter()
        .map(|d| {
            let ct = p.encrypt(&Uint::from_u64(*d), &u, &mut rng).unwrap();
            Candidate::from(p.reencrypt(&ct, &s).unwrap().e2)
        })
        .collect();
    let big = Uint::<32>::ONE.shl_vartime(64);
    e2s.push(Candidate::from(
        p.reencrypt(&p.encrypt(&big, &u, &mut rng).unwrap(), &s)
            .unwrap()
            .e2,
    ));
    let many = p.decrypt_bounded_with_trapdoor_many(&e2s, &trapdoor, u64::MAX);
    for (i, e2) in e2s.iter().enumerate() {
        let one = p.decrypt_bounded_with_trapdoor(e2, &trapdoor, u64::MAX);
        assert_eq!(one, many[i]);
        match ds.get(i) {
            Some(d) => assert_eq!(one, Ok(*d)),
            None => assert_eq!(one, Err(Error::PlaintextAboveBound)),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// An interpolated opacity (weighted sum of stored ones) up to any
    /// bound decrypts to what the full decryption gives, or is refused as
    /// above the bound exactly when that value is.
    #[test]
    fn bounded_decryption_agrees_on_weighted_sums(
        ds in proptest::collection::vec(0u64..256, 1..6),
        ws in proptest::collection::vec(0u64..(1 << 24), 6),
        max in any::<u64>(),
    ) {
        use std::sync::OnceLock;
        static F: OnceLock<Fixture> = OnceLock::new();
        let f = F.get_or_init(|| fixture(34, PrimeKind::Plain, Profile::Full));
        let mut rng = ChaCha8Rng::seed_from_u64(ds[0] ^ max);
        let (u, s) = &f.users[0];
        let mut acc: Option<Ciphertext<32>> = None;
        for (d, w) in ds.iter().zip(&ws) {
            let ct = f.p.reencrypt(&f.p.encrypt(&Uint::from_u64(*d), u, &mut rng).unwrap(), s).unwrap();
            let term = f.p.scalar_mul_bounded(&ct, *w, 24).unwrap();
            acc = Some(match acc { Some(a) => f.p.add(&a, &term), None => term });
        }
        let e2 = Candidate::from(acc.unwrap().e2);
        let full = f.p.decrypt_with_trapdoor(&e2, &f.trapdoor).unwrap();
        let got = f.p.decrypt_bounded_with_trapdoor(&e2, &f.trapdoor, max);
        let sum: u64 = ds.iter().zip(&ws).map(|(d, w)| d * w).sum();
        prop_assert_eq!(full, Uint::from_u64(sum));
        if sum <= max {
            prop_assert_eq!(got, Ok(sum));
        } else {
            prop_assert_eq!(got, Err(Error::PlaintextAboveBound));
        }
    }
}
