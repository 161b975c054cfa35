#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

pub mod container;
mod error;
pub mod fsio;
#[doc(hidden)]
pub mod fuzzing;
pub mod jobs;
pub mod kma;
mod mapped;
mod names;
pub mod outsourcer;
pub mod private;
pub mod public;
pub mod user;
pub mod users;

pub use error::{Error, Result, human_bytes};
pub use jobs::{FinishJob, JobState, RenderJob};
pub use kma::{Enrolment, Kma, PrivateShare};
pub use mapped::Mapped;
pub use names::check_name;
pub use private::PrivateCloudDir;
pub use public::PublicCloudDir;
pub use user::{PendingFile, UserDir, UserKeys, WriterKeys};

/// The protocol's random generator: ChaCha20 seeded from the operating system.
pub type Rng = rand_chacha::ChaCha20Rng;

/// A fresh [`Rng`] seeded from the operating system.
pub fn os_rng() -> Result<Rng> {
    use rand_core::SeedableRng;
    let mut seed = [0u8; 32];
    getrandom::fill(&mut seed).map_err(|e| Error::NoRandomness(e.to_string()))?;
    let rng = Rng::from_seed(seed);
    zeroize::Zeroize::zeroize(&mut seed);
    Ok(rng)
}

/// The key sizes this release supports: the size of `n`, chosen at run
/// time. The protocol's steps take it from what they read (a key file, a
/// volume's or a message's header) and refuse any other size with
/// [`Error::UnsupportedModulus`]; only [`Kma::init`] is told it.
pub use crypt3d_core::KeySize;

/// The supported size with a `bits`-bit `n`.
pub fn key_size(bits: u32) -> Result<KeySize> {
    KeySize::from_modulus_bits(bits).ok_or(Error::UnsupportedModulus { bits })
}

/// Runs `$call::<H, L, W>(args)` for the [`KeySize`] of a `$bits`-bit
/// `n`, or returns [`Error::UnsupportedModulus`] (converted with `into`):
/// the one match from a run-time size to the const-generic code behind
/// the protocol's steps.
#[macro_export]
macro_rules! with_size {
    ($bits:expr, $($call:ident)::+, ($($arg:expr),* $(,)?)) => {{
        let bits: u32 = $bits;
        match $crate::KeySize::from_modulus_bits(bits) {
            Some($crate::KeySize::N1024) => $($call)::+::<16, 32, 34>($($arg),*),
            Some($crate::KeySize::N2048) => $($call)::+::<32, 64, 66>($($arg),*),
            Some($crate::KeySize::N3072) => $($call)::+::<48, 96, 98>($($arg),*),
            // `KeySize` is non-exhaustive: a size this release predates.
            Some(_) | None => Err($crate::Error::UnsupportedModulus { bits }.into()),
        }
    }};
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limbs<const H: usize, const L: usize, const W: usize>() -> Result<(usize, usize, usize)> {
        Ok((H, L, W))
    }

    /// Every supported size reaches its limb counts through the one match;
    /// any other is refused, never taken for another size.
    #[test]
    fn sizes_are_run_time_values_and_others_are_refused() {
        for (bits, want) in [
            (1024, (16, 32, 34)),
            (2048, (32, 64, 66)),
            (3072, (48, 96, 98)),
        ] {
            let size = key_size(bits).unwrap();
            assert_eq!(size.modulus_bits(), bits);
            assert_eq!(with_size!(bits, limbs, ()).unwrap(), want);
        }
        for bits in [0, 512, 1023, 4096, u32::MAX] {
            assert!(
                matches!(key_size(bits), Err(Error::UnsupportedModulus { bits: b }) if b == bits)
            );
            let r: Result<(usize, usize, usize)> = with_size!(bits, limbs, ());
            assert!(matches!(r, Err(Error::UnsupportedModulus { .. })));
        }
    }
}
