//! dudect-style timing comparison of the secret exponentiations: for each
//! operation, measurements with a *fixed* secret and with *random* secrets
//! are interleaved in random order, and Welch's t statistic of the two
//! timing populations is reported. |t| above about 4.5 is evidence of a
//! secret-dependent timing difference; below it, none was found at this
//! sample size. A benchmark, not a test: the machine is shared and noisy.
//!
//! `cargo bench -p crypt3d-core --bench timing [-- SAMPLES]`
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::{hint::black_box, time::Instant};

use common::fixture1024;
use crypt3d_core::{
    FreshEncryptor, MasterSecret, ServerKey, UserKey,
    crypto_bigint::{NonZero, RandomMod, Uint},
};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

fn welch(a: &[f64], b: &[f64]) -> f64 {
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let var = |v: &[f64], m: f64| {
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() as f64 - 1.0)
    };
    let (ma, mb) = (mean(a), mean(b));
    let (va, vb) = (var(a, ma), var(b, mb));
    (ma - mb) / (va / a.len() as f64 + vb / b.len() as f64).sqrt()
}

/// Crops the slowest 5% of each class (interrupts, other processes), as dudect does.
fn crop(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    let keep = v.len() * 95 / 100;
    v.truncate(keep.max(2));
    v
}

fn measure(
    name: &str,
    samples: usize,
    rng: &mut ChaCha8Rng,
    mut op: impl FnMut(bool, &mut ChaCha8Rng),
) {
    let (mut fixed, mut random) = (Vec::new(), Vec::new());
    for _ in 0..samples {
        let class = rng.next_u32() & 1 == 0;
        let t = Instant::now();
        op(class, rng);
        let ns = t.elapsed().as_nanos() as f64;
        if class {
            fixed.push(ns)
        } else {
            random.push(ns)
        }
    }
    let med = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        s[s.len() / 2] / 1000.0
    };
    let (fixed, random) = (crop(fixed), crop(random));
    let t = welch(&fixed, &random);
    println!(
        "{name:<48} fixed {:>9.1} µs  random {:>9.1} µs  |t| = {:>5.2}  {}",
        med(&fixed),
        med(&random),
        t.abs(),
        if t.abs() > 4.5 {
            "DIFFERENCE DETECTED"
        } else {
            "no evidence of a difference"
        }
    );
}

fn main() {
    // Kept whole: one list of measurements, a few lines each, over keys made once.
    let samples: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(400);
    let f = fixture1024();
    let p = &f.params;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let ct = p.encrypt(&Uint::from_u64(7), &f.user_a, &mut rng).unwrap();
    let full = crypt3d_core::Profile::Full;
    let share_bound = NonZero::new(
        Uint::<34>::ONE
            .shl_vartime(full.share_bits(1024))
            .wrapping_sub(&Uint::ONE),
    )
    .unwrap();
    // Fixed secrets: structured (Hamming weight 2: the top bit of the bound
    // and 1), to maximise any data dependence; random secrets: full range.
    // The fixed value has the bound's length, as every drawn key has but
    // with probability below 2^-63: the `openssl` backend's time depends on
    // the exponent's count of significant 64-bit words (SECURITY.md,
    // Constant time), which this bench does not try to show.
    let structured = Uint::<34>::ONE
        .shl_vartime(full.share_bits(1024) - 1)
        .wrapping_add(&Uint::ONE);
    let fixed_user = UserKey::from_uint(p, structured, full).unwrap();
    let fixed_server_neg = ServerKey::from_parts(p, structured, true, full).unwrap();
    let user_key = |fixed: bool, rng: &mut ChaCha8Rng| {
        if fixed {
            fixed_user.clone()
        } else {
            UserKey::from_uint(p, Uint::random_mod_vartime(rng, &share_bound), full).unwrap()
        }
    };
    let server_key = |fixed: bool, rng: &mut ChaCha8Rng| {
        if fixed {
            fixed_server_neg.clone()
        } else {
            let neg = rng.next_u32() & 1 == 1;
            ServerKey::from_parts(p, Uint::random_mod_vartime(rng, &share_bound), neg, full)
                .unwrap()
        }
    };
    println!("{samples} measurements per operation, 1024-bit n, fixed vs random secret");

    measure(
        "decryption factor e1^-x1 (user share)",
        samples,
        &mut rng,
        |fixed, rng| {
            black_box(p.decryption_factor(&ct.e1, &user_key(fixed, rng)).unwrap());
        },
    );
    // Eight decryptions at once (the AVX-512 IFMA lanes where the CPU has
    // them; one by one elsewhere).
    let eight = [(
        crypt3d_core::Candidate::from(ct.e1),
        crypt3d_core::Candidate::from(ct.e2),
    ); 8];
    measure(
        "8 decryptions at once (decrypt_candidates_many)",
        samples / 4,
        &mut rng,
        |fixed, rng| {
            black_box(p.decrypt_candidates_many(&eight, &user_key(fixed, rng)));
        },
    );
    measure(
        "re-encryption factor e1^x2 (signed server share)",
        samples,
        &mut rng,
        |fixed, rng| {
            black_box(
                p.reencryption_factor(&ct.e1, &server_key(fixed, rng))
                    .unwrap(),
            );
        },
    );
    // Eight re-encryptions at once (the per-voxel ingest; the IFMA lanes
    // where the CPU has them, one by one elsewhere), by a signed share.
    let eight_cts = [ct; 8];
    measure(
        "8 re-encryptions at once (reencrypt_many, signed server share)",
        samples / 4,
        &mut rng,
        |fixed, rng| {
            black_box(p.reencrypt_many(&eight_cts, &server_key(fixed, rng)));
        },
    );
    // Fixed: r = 1; random: uniform in [1, n/4].
    let quarter = NonZero::new(p.n().shr_vartime(2)).unwrap();
    let randomness = |fixed: bool, rng: &mut ChaCha8Rng| -> Uint<16> {
        if fixed {
            Uint::ONE
        } else {
            Uint::random_mod_vartime(rng, &quarter).wrapping_add(&Uint::ONE)
        }
    };
    measure(
        "ClientEnc with randomness r",
        samples,
        &mut rng,
        |fixed, rng| {
            let r = randomness(fixed, rng);
            black_box(
                p.encrypt_with_randomness(&Uint::from_u64(3), &f.user_a, &r)
                    .unwrap(),
            );
        },
    );
    let fresh = FreshEncryptor::new(p, &f.user_a).unwrap();
    measure(
        "ClientEnc by fixed-base tables (FreshEncryptor), r",
        samples,
        &mut rng,
        |fixed, rng| {
            let r = randomness(fixed, rng);
            black_box(
                fresh
                    .encrypt_with_randomness(&Uint::from_u64(3), &r)
                    .unwrap(),
            );
        },
    );
    // Eight at once (the IFMA lanes where the CPU has them): fixed r = 1
    // in every lane against eight random r.
    measure(
        "8 ClientEnc at once by fixed-base tables (encrypt_many_with_randomness), r",
        samples / 4,
        &mut rng,
        |fixed, rng| {
            let items: Vec<_> = (0..8)
                .map(|_| (Uint::from_u64(3), randomness(fixed, rng)))
                .collect();
            black_box(fresh.encrypt_many_with_randomness(&items).unwrap());
        },
    );
    let below_n = NonZero::new(Uint::<32>::from(p.n()).wrapping_sub(&Uint::ONE)).unwrap();
    measure(
        "master-secret decryption e1^-x",
        samples,
        &mut rng,
        |fixed, rng| {
            let x = if fixed {
                // Structured, of the bound's length (see above).
                Uint::<32>::ONE.shl_vartime(1023).wrapping_add(&Uint::ONE)
            } else {
                Uint::random_mod_vartime(rng, &below_n).wrapping_add(&Uint::ONE)
            };
            let m = MasterSecret::from_uint(p, x, full).unwrap();
            let _ = black_box(p.decrypt_master(&ct, &m));
        },
    );
    // The trapdoor is fixed (one per n); what varies is the plaintext the
    // CRT recovers: 0 in every lane, or random plaintexts (the private
    // cloud's opacities are secrets), drawn from batches made before
    // measuring (both classes pick one, so both do the same work around
    // the call).
    let e2 = |d: &Uint<16>, rng: &mut ChaCha8Rng| {
        crypt3d_core::Candidate::from(p.encrypt(d, &f.user_a, rng).unwrap().e2)
    };
    let zeros = [e2(&Uint::ZERO, &mut rng); 8];
    let below_n16 = NonZero::new(*p.n()).unwrap();
    let pool: Vec<[crypt3d_core::Candidate<32>; 8]> = (0..16)
        .map(|_| {
            core::array::from_fn(|_| e2(&Uint::random_mod_vartime(&mut rng, &below_n16), &mut rng))
        })
        .collect();
    measure(
        "8 CRT decryptions at once (decrypt_with_trapdoor_many), fixed vs random plaintexts",
        samples / 4,
        &mut rng,
        |fixed, rng| {
            let pick = &pool[rng.next_u32() as usize % pool.len()];
            let e2s = if fixed { &zeros } else { pick };
            black_box(p.decrypt_with_trapdoor_many(e2s, &f.trapdoor));
        },
    );
    // The private cloud's bounded form (one prime's half): 0 in every lane
    // against random opacities up to its bound 255·2^24, all accepted.
    let max = 255u64 << 24;
    let opacities: Vec<[crypt3d_core::Candidate<32>; 8]> = (0..16)
        .map(|_| {
            core::array::from_fn(|_| {
                let d = rng.next_u64() % (max + 1);
                e2(&Uint::from_u64(d), &mut rng)
            })
        })
        .collect();
    measure(
        "8 bounded CRT decryptions at once (decrypt_bounded_with_trapdoor_many), fixed vs random opacities",
        samples / 4,
        &mut rng,
        |fixed, rng| {
            let pick = &opacities[rng.next_u32() as usize % opacities.len()];
            let e2s = if fixed { &zeros } else { pick };
            black_box(p.decrypt_bounded_with_trapdoor_many(e2s, &f.trapdoor, max));
        },
    );
}
