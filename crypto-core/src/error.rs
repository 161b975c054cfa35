//! The crate's error type.

use core::fmt;

/// Result alias used throughout the crate.
pub type Result<T> = core::result::Result<T, Error>;

/// Everything that can go wrong in `crypt3d-core`.
///
/// Decryption failures are deliberately a single opaque variant
/// ([`Error::Decryption`]): whatever the cause (wrong key, corrupted or
/// forged ciphertext), the caller learns only that decryption failed.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error {
    /// Public parameters are malformed; the string says which check failed.
    InvalidParams(&'static str),
    /// A byte encoding has the wrong length.
    InvalidLength {
        /// Bytes the encoding must have.
        expected: usize,
        /// Bytes that were given.
        found: usize,
    },
    /// A group element is not in `[1, n²)`.
    ElementOutOfRange,
    /// A group element is not a unit modulo `n²` (it shares a factor with `n`).
    ElementNotUnit,
    /// A plaintext is not in `[0, n)`.
    PlaintextOutOfRange,
    /// Decryption failed (wrong key, or a ciphertext not produced by the scheme).
    Decryption,
    /// A decrypted plaintext is above the bound the caller stated
    /// ([`crate::Params::decrypt_bounded_with_trapdoor`]).
    PlaintextAboveBound,
    /// A key or ciphertext belongs to other public parameters than the ones given.
    ParamsMismatch,
    /// A secret key encoding is invalid (zero, or out of its range).
    InvalidKey,
    /// The user has no server-side key in the key store (never added).
    UnknownUser,
    /// The user's server-side key was deleted from the key store (revoked).
    RevokedUser,
    /// The user already has a server-side key in the key store.
    DuplicateUser,
    /// Packing or fixed-point parameters are unusable; the string says why.
    InvalidPacking(&'static str),
    /// A packed slot value is too large for its slot.
    SlotOverflow,
    /// A bounded exponent does not fit the stated bit bound.
    ExponentTooLarge,
    /// An empty list was given where at least one item is needed.
    Empty,
    /// A ciphertext's `e1`-part is ±1 modulo n: not a ciphertext of the
    /// scheme, and one that would turn a secret exponent into a plaintext
    /// shift (see [`crate::Params::check_e1`]).
    DegenerateE1,
    /// The exponents of a prepared product do not sum to the total its
    /// [`crate::ProductFactor`] was prepared for.
    ExponentSum,
    /// Keys or ciphertexts of different exponent-length profiles were
    /// combined.
    ProfileMismatch {
        /// The profile expected.
        expected: crate::Profile,
        /// The profile found.
        found: crate::Profile,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidParams(why) => write!(f, "invalid public parameters: {why}"),
            Error::InvalidLength { expected, found } => {
                write!(
                    f,
                    "wrong encoding length: expected {expected} bytes, found {found}"
                )
            }
            Error::ElementOutOfRange => f.write_str("ciphertext element is not in [1, n^2)"),
            Error::ElementNotUnit => f.write_str("ciphertext element is not a unit modulo n^2"),
            Error::PlaintextOutOfRange => f.write_str("plaintext is not in [0, n)"),
            Error::Decryption => f.write_str("decryption failed"),
            Error::PlaintextAboveBound => f.write_str("plaintext is above its stated bound"),
            Error::ParamsMismatch => {
                f.write_str("key or ciphertext belongs to different public parameters")
            }
            Error::InvalidKey => f.write_str("invalid secret key encoding"),
            Error::UnknownUser => f.write_str("user has no server-side key in the key store"),
            Error::RevokedUser => f.write_str("user has been revoked"),
            Error::DuplicateUser => f.write_str("user already has a server-side key"),
            Error::InvalidPacking(why) => write!(f, "invalid packing parameters: {why}"),
            Error::SlotOverflow => f.write_str("value does not fit its packing slot"),
            Error::ExponentTooLarge => f.write_str("exponent exceeds its bit bound"),
            Error::DegenerateE1 => {
                f.write_str("ciphertext e1 is 1 or -1 modulo n: a forged ciphertext, refused")
            }
            Error::Empty => f.write_str("empty input where at least one item is needed"),
            Error::ExponentSum => {
                f.write_str("the exponents do not sum to the prepared product's total")
            }
            Error::ProfileMismatch { expected, found } => write!(
                f,
                "exponent profile mismatch: {found} where {expected} is expected (keys and \
                 volumes of different profiles do not mix)"
            ),
        }
    }
}

impl core::error::Error for Error {}
