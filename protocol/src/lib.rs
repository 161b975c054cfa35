#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod container;
mod error;
pub mod fsio;
#[doc(hidden)]
pub mod fuzzing;
pub mod kma;
mod mapped;
mod names;
pub mod outsourcer;
pub mod private;
pub mod public;
pub mod user;

pub use error::{Error, Result, human_bytes};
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

/// Runs `$call::<H, L, W>(args)` for the modulus size `$bits` (1024, 2048
/// or 3072), or returns [`Error::UnsupportedModulus`].
#[macro_export]
macro_rules! with_size {
    ($bits:expr, $($call:ident)::+, ($($arg:expr),* $(,)?)) => {
        match $bits {
            1024 => $($call)::+::<16, 32, 34>($($arg),*),
            2048 => $($call)::+::<32, 64, 66>($($arg),*),
            3072 => $($call)::+::<48, 96, 98>($($arg),*),
            bits => Err($crate::Error::UnsupportedModulus { bits }.into()),
        }
    };
}
