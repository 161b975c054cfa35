//! Fresh parameter generation (the only test that draws primes: 1024-bit n,
//! a fraction of a second even with safe primes).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::{PrimeKind, Profile, crypto_bigint::Uint, n1024};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

#[test]
fn generated_params_are_valid_and_work() {
    for (seed, kind) in [(1, PrimeKind::Safe), (2, PrimeKind::Plain)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (p, order) = n1024::Params::generate_with_order(&mut rng, kind);
        assert_eq!(p.n().bit_width_vartime(), 1024);
        assert_eq!(order.fingerprint(), p.fingerprint());
        // Re-validation from the public parts succeeds and agrees.
        let q = n1024::Params::from_parts(*p.n(), p.g()).unwrap();
        assert_eq!(p.fingerprint(), q.fingerprint());
        // Every profile's keys work end to end.
        for profile in Profile::ALL {
            let master = n1024::MasterSecret::generate(&p, &order, profile, &mut rng).unwrap();
            assert_eq!(master.profile(), profile);
            let (u, s): (n1024::UserKey, n1024::ServerKey) = master.split(&p, &mut rng).unwrap();
            let d = Uint::from_u64(424242);
            let ct = p.encrypt(&d, &u, &mut rng).unwrap();
            assert_eq!(p.decrypt(&ct, &u).unwrap(), d);
            let re = p.reencrypt(&ct, &s).unwrap();
            assert_eq!(p.decrypt_master(&re, &master).unwrap(), d);
        }
        // The order of other params is refused.
        let (other_p, _) = n1024::Params::generate_with_order(&mut rng, kind);
        assert!(n1024::MasterSecret::generate(&other_p, &order, Profile::Full, &mut rng).is_err());
        // Different seeds give different parameters.
        let other = n1024::Params::generate(&mut rng, kind);
        assert_ne!(other.fingerprint(), p.fingerprint());
    }
}

#[test]
fn n3072_works_end_to_end() {
    use crypt3d_core::n3072;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (p, order) = n3072::Params::generate_with_order(&mut rng, PrimeKind::Plain);
    assert_eq!(p.n().bit_width_vartime(), 3072);
    let master = n3072::MasterSecret::generate(&p, &order, Profile::Full, &mut rng).unwrap();
    let (ua, sa): (n3072::UserKey, n3072::ServerKey) = master.split(&p, &mut rng).unwrap();
    let (ub, sb): (n3072::UserKey, n3072::ServerKey) = master.split(&p, &mut rng).unwrap();
    let d = Uint::from_u64(99);
    let ct = p.encrypt(&d, &ua, &mut rng).unwrap();
    let pre = p.predecrypt(&p.reencrypt(&ct, &sa).unwrap(), &sb).unwrap();
    assert_eq!(p.decrypt(&pre, &ub).unwrap(), d);
}

/// The Jacobi symbol `(a | n)` for odd `n` (variable time; test only).
fn jacobi(a: Uint<16>, n: Uint<16>) -> i32 {
    let (mut a, mut n) = (a.rem_vartime(&n.to_nz().unwrap()), n);
    let mut t = 1;
    while a != Uint::ZERO {
        while a.as_limbs()[0].0 & 1 == 0 {
            a = a.shr_vartime(1);
            let r = n.as_limbs()[0].0 & 7;
            if r == 3 || r == 5 {
                t = -t;
            }
        }
        std::mem::swap(&mut a, &mut n);
        if a.as_limbs()[0].0 & 3 == 3 && n.as_limbs()[0].0 & 3 == 3 {
            t = -t;
        }
        a = a.rem_vartime(&n.to_nz().unwrap());
    }
    if n == Uint::ONE { t } else { 0 }
}

/// Plain primes are Blum primes, like safe ones: `J(−1 | n) = 1`, so `g`
/// and every `e1 = g^r` have Jacobi symbol 1 and reveal no parity of `r`.
#[test]
fn generated_moduli_are_blum_integers_so_jacobi_symbols_leak_nothing() {
    // Twelve plain moduli: without the Blum condition each would have
    // J(−1 | n) = −1 with probability 1/2.
    let kinds = (3..15)
        .map(|s| (s, PrimeKind::Plain))
        .chain([(2, PrimeKind::Safe)]);
    for (seed, kind) in kinds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (p, order) = n1024::Params::generate_with_order(&mut rng, kind);
        let n = *p.n();
        assert_eq!(
            jacobi(n.wrapping_sub(&Uint::ONE), n),
            1,
            "J(-1|n) for seed {seed}"
        );
        let g_mod_n: Uint<16> = p
            .g()
            .rem_vartime(&n.resize::<32>().to_nz().unwrap())
            .resize();
        assert_eq!(jacobi(g_mod_n, n), 1);
        for r in [1u64, 2, 3, 1_000_001] {
            let ct = p
                .encrypt_with_randomness(
                    &Uint::ZERO,
                    &n1024::MasterSecret::generate(&p, &order, Profile::Full, &mut rng)
                        .unwrap()
                        .split::<16, 34, _>(&p, &mut rng)
                        .unwrap()
                        .0,
                    &Uint::from_u64(r),
                )
                .unwrap();
            let e1: Uint<16> = ct
                .e1
                .as_uint()
                .rem_vartime(&n.resize::<32>().to_nz().unwrap())
                .resize();
            assert_eq!(jacobi(e1, n), 1, "e1 = g^{r}");
        }
    }
}
