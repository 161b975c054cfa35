//! Fresh parameter generation (the only test that draws primes: 1024-bit n,
//! a fraction of a second even with safe primes).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::{PrimeKind, crypto_bigint::Uint, n1024};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

#[test]
fn generated_params_are_valid_and_work() {
    for (seed, kind) in [(1, PrimeKind::Safe), (2, PrimeKind::Plain)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let p = n1024::Params::generate(&mut rng, kind);
        assert_eq!(p.n().bit_width_vartime(), 1024);
        // Re-validation from the public parts succeeds and agrees.
        let q = n1024::Params::from_parts(*p.n(), p.g()).unwrap();
        assert_eq!(p.fingerprint(), q.fingerprint());
        let master = n1024::MasterSecret::generate(&p, &mut rng);
        let (u, s): (n1024::UserKey, n1024::ServerKey) = master.split(&p, &mut rng).unwrap();
        let d = Uint::from_u64(424242);
        let ct = p.encrypt(&d, &u, &mut rng).unwrap();
        assert_eq!(p.decrypt(&ct, &u).unwrap(), d);
        let re = p.reencrypt(&ct, &s).unwrap();
        assert_eq!(p.decrypt_master(&re, &master).unwrap(), d);
        // Different seeds give different parameters.
        let other = n1024::Params::generate(&mut rng, kind);
        assert_ne!(other.fingerprint(), p.fingerprint());
    }
}

#[test]
fn n3072_works_end_to_end() {
    use crypt3d_core::n3072;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p = n3072::Params::generate(&mut rng, PrimeKind::Plain);
    assert_eq!(p.n().bit_width_vartime(), 3072);
    let master = n3072::MasterSecret::generate(&p, &mut rng);
    let (ua, sa): (n3072::UserKey, n3072::ServerKey) = master.split(&p, &mut rng).unwrap();
    let (ub, sb): (n3072::UserKey, n3072::ServerKey) = master.split(&p, &mut rng).unwrap();
    let d = Uint::from_u64(99);
    let ct = p.encrypt(&d, &ua, &mut rng).unwrap();
    let pre = p.predecrypt(&p.reencrypt(&ct, &sa).unwrap(), &sb).unwrap();
    assert_eq!(p.decrypt(&pre, &ub).unwrap(), d);
}
