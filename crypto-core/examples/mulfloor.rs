//! The hardware floor under a Montgomery product modulo `n²`: measures the
//! throughput of 64×64→128-bit multiplications (eight independent
//! multiply-accumulate chains, so latency does not count) and prints the
//! least time a schoolbook product of `L` limbs (`2·L²` multiplications)
//! can take on this machine. `cargo run --release -p crypt3d-core --example mulfloor`
#![allow(clippy::unwrap_used)]

use std::{hint::black_box, time::Instant};

#[inline(never)]
fn chains(n: u64, a: &[u64; 8]) -> u64 {
    let mut acc = [0u128; 8];
    for i in 0..n {
        for k in 0..8 {
            acc[k] = acc[k].wrapping_add(u128::from(a[k]) * u128::from(a[k] ^ i));
        }
    }
    acc.iter()
        .fold(0, |s, x| s ^ (*x as u64) ^ ((*x >> 64) as u64))
}

fn main() {
    let a = black_box([1u64, 2, 3, 4, 5, 6, 7, 8].map(|x| x.wrapping_mul(0x9e37_79b9_7f4a_7c15)));
    let n = 25_000_000u64;
    let mut best = f64::MAX;
    for _ in 0..5 {
        let t = Instant::now();
        black_box(chains(n, &a));
        best = best.min(t.elapsed().as_secs_f64() / (8 * n) as f64);
    }
    println!(
        "64x64->128 multiply-accumulate: {:.3} ns each (best of 5)",
        best * 1e9
    );
    for (bits, limbs) in [(1024u32, 32u64), (2048, 64), (3072, 96)] {
        println!(
            "{bits}-bit n (n² of {limbs} limbs): schoolbook Montgomery product >= {:.2} us ({} multiplications)",
            best * (2 * limbs * limbs) as f64 * 1e6,
            2 * limbs * limbs
        );
    }
}
