//! Criterion benchmarks of the scheme's primitives at 1024- and 2048-bit n.
//!
//! `cargo bench -p crypt3d-core --bench primitives`
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Duration;

use common::{Fixture, fixture1024, fixture2048};
use criterion::{BenchmarkId, Criterion, black_box, criterion_group, criterion_main};
use crypt3d_core::{
    Candidate, FreshEncryptor, SharedEncryptor, SharedReencryptor,
    crypto_bigint::{NonZero, RandomMod, Uint},
};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

fn bench_size<const H: usize, const L: usize, const W: usize>(
    c: &mut Criterion,
    f: &Fixture<H, L, W>,
) {
    // Kept whole: one list of measurements at one key size, a few lines each, over keys made
    // once.
    let bits = H * 64;
    let p = &f.params;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n = NonZero::new(*p.n()).unwrap();
    let d = Uint::<H>::random_mod_vartime(&mut rng, &n);
    let ct = p.encrypt(&d, &f.user_a, &mut rng).unwrap();
    let stored = p.reencrypt(&ct, &f.server_a).unwrap();
    let pre = p.predecrypt(&stored, &f.server_b).unwrap();
    let a = ct.e1;
    let b = ct.e2;

    let mut g = c.benchmark_group(format!("n{bits}"));
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g.bench_function("mulmod", |bn| {
        bn.iter(|| p.mul_elements(black_box(&a), black_box(&b)))
    });
    g.bench_function(
        BenchmarkId::new("pow", format!("full {}-bit exponent", L * 64)),
        |bn| {
            let e: Uint<L> = *b.as_uint();
            bn.iter(|| p.pow_element(black_box(&a), black_box(&e)))
        },
    );
    g.bench_function(BenchmarkId::new("pow", "1024-bit exponent"), |bn| {
        let e: Uint<16> = b.as_uint().resize();
        bn.iter(|| p.pow_element(black_box(&a), black_box(&e)))
    });
    g.bench_function(BenchmarkId::new("pow", "24-bit bounded"), |bn| {
        bn.iter(|| {
            p.pow_element_bounded(black_box(&a), black_box(0xABCDEF), 24)
                .unwrap()
        })
    });
    g.bench_function("encrypt fresh", |bn| {
        bn.iter(|| p.encrypt(black_box(&d), &f.user_a, &mut rng).unwrap())
    });
    let fresh = FreshEncryptor::new(p, &f.user_a).unwrap();
    g.bench_function("encrypt fresh, fixed-base tables", |bn| {
        bn.iter(|| fresh.encrypt(black_box(&d), &mut rng).unwrap())
    });
    let shared = SharedEncryptor::new(p, &f.user_a, &mut rng).unwrap();
    g.bench_function("encrypt shared (per value)", |bn| {
        bn.iter(|| shared.encrypt_e2(black_box(&d)).unwrap())
    });
    // The pipeline's plaintexts: packed colour below 2^136, opacity 2^8.
    let colour = Uint::<H>::from_u64(0x00AB_CDEF).shl_vartime(100);
    g.bench_function("encrypt shared (packed colour, 136-bit bound)", |bn| {
        bn.iter(|| shared.encrypt_e2_bounded(black_box(&colour), 136).unwrap())
    });
    g.bench_function("encrypt shared (opacity, 8-bit bound)", |bn| {
        bn.iter(|| {
            shared
                .encrypt_e2_bounded(black_box(&Uint::from_u8(200)), 8)
                .unwrap()
        })
    });
    g.bench_function("validate 64 elements (batched unit check)", |bn| {
        let xs = [*ct.e2.as_uint(); 64];
        bn.iter(|| p.validate_batch(black_box(&xs)).unwrap())
    });
    g.bench_function("reencrypt", |bn| {
        bn.iter(|| p.reencrypt(black_box(&ct), &f.server_a).unwrap())
    });
    let factor = p.reencryption_factor(&ct.e1, &f.server_a).unwrap();
    g.bench_function("reencrypt shared (per value)", |bn| {
        bn.iter(|| factor.apply(black_box(&ct.e2)))
    });
    // A volume's worth of one mask: the re-encryptor's fast path, with its
    // validation.
    let mut re = SharedReencryptor::new(p, &factor);
    let e2 = *ct.e2.as_uint();
    g.bench_function("reencrypt + validate shared (SharedReencryptor)", |bn| {
        bn.iter(|| re.reencrypt_e2(black_box(&e2)).unwrap())
    });
    // The same single Montgomery product, through this crate's FIPS
    // product on raw limbs instead of crypto-bigint's FixedMontyForm.
    let cand: Candidate<L> = ct.e2.into();
    g.bench_function("Montgomery product, FIPS (apply_candidate)", |bn| {
        bn.iter(|| factor.apply_candidate(black_box(&cand)))
    });
    // 63 squarings and the two conversions: a squaring's cost (÷ 63) for
    // the floors of BENCHMARKS.md.
    let squarings = [(cand, 1u64 << 63)];
    g.bench_function(
        "63 Montgomery squarings, FIPS (multi_pow_candidates_vartime by 2^63)",
        |bn| bn.iter(|| p.multi_pow_candidates_vartime(black_box(&squarings))),
    );
    g.bench_function("predecrypt", |bn| {
        bn.iter(|| p.predecrypt(black_box(&stored), &f.server_b).unwrap())
    });
    g.bench_function("decrypt", |bn| {
        bn.iter(|| p.decrypt(black_box(&pre), &f.user_b).unwrap())
    });
    // An annihilating split (what the KMA gives: a user share of |n| − 1
    // bits instead of |n| + 128, a server share of 2·|n| bits).
    let (short_user, short_server): (crypt3d_core::UserKey<W>, crypt3d_core::ServerKey<W>) = f
        .master
        .split_annihilating(p, &f.trapdoor, &mut rng)
        .unwrap();
    let pre_short = p.predecrypt(&stored, &short_server).unwrap();
    let (c1, c2): (Candidate<L>, Candidate<L>) = (pre_short.e1.into(), pre_short.e2.into());
    g.bench_function(
        "decrypt candidates, annihilating split's user share",
        |bn| {
            bn.iter(|| {
                p.decrypt_candidates(black_box(&c1), black_box(&c2), &short_user)
                    .unwrap()
            })
        },
    );
    // Eight pixels' worth, one call: eight lanes of AVX-512 IFMA where the
    // CPU has them (divide by 8 for the per-pixel cost).
    let eight = [(c1, c2); 8];
    g.bench_function(
        "decrypt candidates ×8 at once (decrypt_candidates_many)",
        |bn| bn.iter(|| p.decrypt_candidates_many(black_box(&eight), &short_user)),
    );
    g.bench_function("predecrypt, annihilating server share", |bn| {
        bn.iter(|| p.predecrypt(black_box(&stored), &short_server).unwrap())
    });
    let stored_e2: Candidate<L> = stored.e2.into();
    g.bench_function("decrypt with trapdoor (e2 only, CRT)", |bn| {
        bn.iter(|| {
            p.decrypt_with_trapdoor(black_box(&stored_e2), &f.trapdoor)
                .unwrap()
        })
    });
    // Eight samples' worth, one call (the private cloud's batched opacity
    // decryption; divide by 8 for the per-sample cost).
    let eight_e2 = [stored_e2; 8];
    g.bench_function(
        "decrypt with trapdoor ×8 at once (decrypt_with_trapdoor_many)",
        |bn| bn.iter(|| p.decrypt_with_trapdoor_many(black_box(&eight_e2), &f.trapdoor)),
    );
    // The private cloud's opacity decryption: one prime's half.
    let max = 255u64 << 24;
    g.bench_function("decrypt bounded with trapdoor (e2 only, one prime)", |bn| {
        bn.iter(|| {
            p.decrypt_bounded_with_trapdoor(black_box(&stored_e2), &f.trapdoor, u64::MAX)
                .ok()
        })
    });
    g.bench_function(
        "decrypt bounded with trapdoor ×8 at once (decrypt_bounded_with_trapdoor_many)",
        |bn| {
            bn.iter(|| p.decrypt_bounded_with_trapdoor_many(black_box(&eight_e2), &f.trapdoor, max))
        },
    );
    let dec = p.decryption_factor(&pre.e1, &f.user_b).unwrap();
    g.bench_function("decrypt with factor", |bn| {
        bn.iter(|| p.decrypt_with_factor(black_box(&pre.e2), &dec).unwrap())
    });
    let terms: [(_, u64); 8] = core::array::from_fn(|i| {
        (
            p.encrypt(&Uint::from_u64(i as u64), &f.user_a, &mut rng)
                .unwrap()
                .e2,
            (i as u64 + 1) * 0x1F_FFFF,
        )
    });
    g.bench_function("8-base product, 24-bit exponents", |bn| {
        bn.iter(|| p.multi_pow_bounded(black_box(&terms), 24).unwrap())
    });
    // The public cloud's per-sample product: trilinear weights (summing to
    // 2^24) on 8 candidates, by Straus joint tables, with the conversions
    // folded into a prepared factor.
    let tw = [
        3_000_000u64,
        2_000_000,
        1_000_000,
        777_216,
        5_000_000,
        4_000_000,
        500_000,
        500_000,
    ];
    let cterms: [(Candidate<L>, u64); 8] = core::array::from_fn(|i| (terms[i].0.into(), tw[i]));
    g.bench_function(
        "8-base product, 24-bit, vartime (multi_pow_vartime)",
        |bn| {
            let t: Vec<_> = terms.iter().zip(tw).map(|((e, _), w)| (*e, w)).collect();
            bn.iter(|| p.multi_pow_vartime(black_box(&t)))
        },
    );
    let prepared = factor.for_products(1 << 24).unwrap();
    g.bench_function(
        "8-base product, 24-bit, prepared (public cloud per sample)",
        |bn| bn.iter(|| prepared.apply_product_vartime(black_box(&cterms)).unwrap()),
    );
    // The private cloud's per-ray product: 60 colour samples, 17-bit
    // compositing weights.
    let ray: Vec<(Candidate<L>, u64)> = (0..60u64)
        .map(|i| (terms[(i % 8) as usize].0.into(), 65_536 - i * 997))
        .collect();
    g.bench_function(
        "60-base product, 17-bit, vartime (private cloud per ray)",
        |bn| bn.iter(|| p.multi_pow_candidates_vartime(black_box(&ray))),
    );
    g.finish();
}

fn benches(c: &mut Criterion) {
    bench_size(c, fixture1024());
    bench_size(c, fixture2048());
}

criterion_group!(primitives, benches);
criterion_main!(primitives);
