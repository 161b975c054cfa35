//! Times `Params::generate` with safe and plain primes.
//!
//! `cargo run --release -p crypt3d-core --example primegen -- [runs] [max-bits]`
#![allow(clippy::unwrap_used)]

use std::time::Instant;

use crypt3d_core::{PrimeKind, n1024, n2048};
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

fn main() {
    let mut args = std::env::args().skip(1);
    let runs: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(3);
    let max_bits: u32 = args.next().and_then(|a| a.parse().ok()).unwrap_or(2048);
    for kind in [PrimeKind::Plain, PrimeKind::Safe] {
        for bits in [1024u32, 2048] {
            if bits > max_bits {
                continue;
            }
            let mut times = Vec::new();
            for seed in 0..runs {
                let mut rng = ChaCha20Rng::seed_from_u64(seed);
                let t = Instant::now();
                match bits {
                    1024 => drop(n1024::Params::generate(&mut rng, kind)),
                    _ => drop(n2048::Params::generate(&mut rng, kind)),
                }
                times.push(t.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            println!(
                "{kind:?} {bits}-bit n: median {:.2} s, min {:.2} s, max {:.2} s over {runs} runs",
                times[times.len() / 2],
                times[0],
                times[times.len() - 1]
            );
        }
    }
}
