#![no_std]
// `unsafe` is denied everywhere but in `ifma` (AVX-512 IFMA intrinsics:
// see that module's safety comments).
#![deny(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(docsrs, feature(doc_cfg))]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

#[cfg(feature = "alloc")]
extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod bundle;
mod ciphertext;
mod decrypt;
mod element;
pub mod encoding;
mod encrypt;
mod error;
mod factor;
#[cfg(feature = "alloc")]
mod fixed_base;
mod homomorphic;
#[cfg(all(target_arch = "x86_64", feature = "std"))]
mod ifma;
mod keys;
#[cfg(feature = "alloc")]
mod keystore;
mod monty;
mod multiexp;
#[cfg(feature = "openssl")]
mod openssl_pow;
mod packing;
mod params;
mod predecrypt;
mod profile;
mod reencrypt;
mod sizes;
mod trapdoor;
#[cfg(feature = "alloc")]
mod window;

/// How many powers by one secret exponent the batched calls
/// ([`Params::decrypt_with_trapdoor_many`], [`Params::decrypt_candidates_many`])
/// compute at once on this CPU, for a modulus held in `words` 64-bit words
/// (`2·H` for `n²`, `H` for the trapdoor's `p²`): eight on x86-64 with
/// AVX-512 IFMA (moduli up to 4096 bits), else one (one by one). A caller
/// that chooses how many to hand over fills multiples of it.
pub fn batch_lanes(words: usize) -> usize {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    if ifma::takes(words) {
        return ifma::LANES;
    }
    let _ = words;
    1
}

pub use bundle::{
    EncryptionKeyBundle, EnrolmentId, Instance, MasterPublicKeyBundle, MasterSecretBundle,
    ParamsBundle, ServerKeyBundle, TrapdoorBundle, UserKeyBundle,
};
pub use ciphertext::{Ciphertext, RawCiphertext};
pub use element::Element;
pub use encrypt::SharedEncryptor;
pub use error::{Error, Result};
pub use factor::{Factor, PowerTable, ProductFactor};
#[cfg(feature = "alloc")]
pub use fixed_base::{FreshEncryptor, Rerandomizer};
pub use keys::{EncryptionKey, MasterPublicKey, MasterSecret, ServerKey, UserKey};
#[cfg(feature = "alloc")]
pub use keystore::KeyStore;
pub use multiexp::Candidate;
pub use packing::{FixedPoint, Packing};
pub use params::{Fingerprint, GroupOrder, Params, PrimeKind};
pub use profile::{Profile, SHARE_SLACK_BITS};
pub use reencrypt::SharedReencryptor;
pub use sizes::{KeySize, n1024, n2048, n3072};
pub use trapdoor::Trapdoor;
#[cfg(feature = "alloc")]
pub use window::{MAX_WINDOW_BITS, MAX_WINDOW_ENTRIES, WINDOW_BITS, WindowTable, window_width_for};

/// Which code runs the secret-exponent powers modulo `n²`, and the
/// trapdoor's modulo the secret `p²` and `q²` (where no IFMA lanes run
/// them): `"openssl"` (feature `openssl`: OpenSSL's constant-time
/// exponentiation) or `"crypt3d-core"` (this crate's fixed-window power on
/// its own product).
pub const SECRET_POWER_BACKEND: &str = if cfg!(feature = "openssl") {
    "openssl"
} else {
    "crypt3d-core"
};

/// Re-export of the big-integer crate whose types appear in this API.
pub use crypto_bigint;
/// Re-export of the RNG traits this API takes.
pub use rand_core;

/// Constant-time equality of two values (keys have no `PartialEq`).
pub fn ctutils_eq<T: crypto_bigint::ctutils::CtEq>(a: &T, b: &T) -> bool {
    bool::from(a.ct_eq(b))
}
