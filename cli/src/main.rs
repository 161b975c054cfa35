//! The `3dcrypt` command: every party of privacy-preserving volume rendering.
//!
//! Exit codes: 0 success, 1 failure (a one-line reason on stderr), 2 usage
//! errors and commands not implemented yet.

mod bench;
mod demo;
mod dicom;
mod files;
mod image_io;
mod input;
mod inspect;
mod ops;
mod progress;
mod verbs;

use std::process::ExitCode;

use clap::Parser;

/// Runs `$call::<H, L, W>(args)` for the key size `$bits`.
macro_rules! with_size {
    ($bits:expr, $($call:ident)::+, ($($arg:expr),* $(,)?)) => {
        match $bits {
            1024 => $($call)::+::<16, 32, 34>($($arg),*),
            2048 => $($call)::+::<32, 64, 66>($($arg),*),
            3072 => $($call)::+::<48, 96, 98>($($arg),*),
            b => Err(anyhow::anyhow!("unsupported modulus size: {b} bits (use 1024, 2048 or 3072)")),
        }
    };
}
pub(crate) use with_size;

/// A fresh ChaCha20 generator seeded from the operating system.
pub(crate) fn os_rng() -> anyhow::Result<ops::Rng> {
    use rand_core::SeedableRng;
    let mut seed = [0u8; 32];
    getrandom::fill(&mut seed)
        .map_err(|e| anyhow::anyhow!("the operating system gave no randomness: {e}"))?;
    let rng = ops::Rng::from_seed(seed);
    zeroize::Zeroize::zeroize(&mut seed);
    Ok(rng)
}

fn main() -> ExitCode {
    let cli = match verbs::Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match verbs::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
