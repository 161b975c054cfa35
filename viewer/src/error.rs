//! The crate's one error type.

use core::fmt;

/// What went wrong, in a sentence the page can show.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// The file is not a viewer key file (another 3dcrypt key file, or not
    /// one at all).
    NotAKeyFile(String),
    /// The key file is of a container version this build does not read.
    Version(u16),
    /// The key file is damaged (checksum or encoding).
    Corrupted,
    /// The key file's modulus size is not one this build supports.
    UnsupportedModulus(u32),
    /// The signing key or certificate in the key file is unusable.
    BadSigningKey,
    /// The view or the volume's description is unusable.
    View(String),
    /// The image does not answer the pending request, or is malformed.
    Image(String),
    /// The image could not be decrypted with this key (another user's
    /// key file, or a tampered image).
    WrongKey,
    /// No request is pending (decrypt called twice, or before a request).
    NoPendingRequest,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NotAKeyFile(found) => {
                write!(f, "this is not a viewer key file (viewer.3dk): {found}")
            }
            Error::Version(v) => write!(
                f,
                "the viewer key file is of version {v}, which this viewer does not read (a file \
                 made before requests named their enrolment: revoke the user and enrol the id again with \
                 --reenrol)"
            ),
            Error::Corrupted => f.write_str("the viewer key file is damaged"),
            Error::UnsupportedModulus(b) => {
                write!(
                    f,
                    "the viewer key file is for {b}-bit keys, which this viewer does not support"
                )
            }
            Error::BadSigningKey => {
                f.write_str("the viewer key file's signing key or certificate is unusable")
            }
            Error::View(s) => write!(f, "cannot make this view: {s}"),
            Error::Image(s) => write!(f, "the image was refused: {s}"),
            Error::WrongKey => f.write_str(
                "the image does not decrypt with this key file (is it the right user's?)",
            ),
            Error::NoPendingRequest => f.write_str("no request is waiting for an image"),
        }
    }
}

impl core::error::Error for Error {}

/// The crate's result.
pub type Result<T> = core::result::Result<T, Error>;
