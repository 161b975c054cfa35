//! The crate's error type.

use std::fmt;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// What can go wrong while preparing, rendering or exchanging messages.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// A scalar volume's data does not match its dimensions, or a dimension is unusable.
    InvalidVolume(String),
    /// A transfer function is malformed.
    InvalidTransferFunction(String),
    /// A view (camera, image size, step) is unusable.
    InvalidView(&'static str),
    /// The user may not render this volume (not in the access policy).
    Unauthorized {
        /// The user.
        user: String,
    },
    /// The request was made with keys of an earlier enrolment of its user
    /// id (revoked since, and the id enrolled again).
    EarlierEnrolment {
        /// The user.
        user: String,
    },
    /// The user was revoked: their server-side keys are gone.
    Revoked {
        /// The user.
        user: String,
    },
    /// The user's server-side keys are not annihilating shares (an older
    /// KMA's split, or keys of other params): the public cloud refuses to
    /// use them, since a crafted ciphertext would reveal them (SECURITY.md).
    LegacyServerShare {
        /// The user.
        user: String,
    },
    /// The user has no server-side keys at the public cloud.
    UnknownUser {
        /// The user.
        user: String,
    },
    /// The private cloud does not serve this user (never enrolled there, or
    /// revoked), so it decrypts no opacity for it.
    NoOpacityKey {
        /// The user.
        user: String,
    },
    /// Per-pixel colour pre-decryption, but the private cloud holds no
    /// master public key of the render's colour instance.
    NoColourPublicKey,
    /// A per-pixel colour pre-decryption image whose pixels have not been
    /// attached yet.
    PixelsDetached,
    /// A message could not be decoded or failed validation: which message
    /// and what is wrong.
    Message(crate::messages::MessageError),
    /// A partial render was written or read out of order (a ray twice, too
    /// few or too many rays): a mistake of the caller, not of the input.
    Stream(&'static str),
    /// A message or file belongs to other keys or another request.
    Mismatch(&'static str),
    /// The volume file is not in the stage this step needs.
    WrongStage {
        /// The stage needed.
        expected: &'static str,
        /// The stage found.
        found: &'static str,
    },
    /// A request or partial render asks for more work than the receiving
    /// party's [`crate::RenderLimits`] allow.
    TooMuchWork {
        /// What there is too much of.
        what: Work,
        /// How much was asked for.
        asked: u64,
        /// The party's limit.
        limit: u64,
    },
    /// A request was made, or asked to be rendered, without the public
    /// cloud's seal key.
    NoSealKey,
    /// A render request's sealed permutation seed does not open with the
    /// public cloud's seal key.
    Seal(crate::SealError),
    /// A cryptographic operation failed.
    Crypto(crypt3d_core::Error),
    /// The volume file failed.
    Format(crypt3d_format::Error),
    /// Reading or writing a streamed message failed.
    Io(std::io::Error),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidVolume(s) => write!(f, "invalid volume: {s}"),
            Error::InvalidTransferFunction(s) => write!(f, "invalid transfer function: {s}"),
            Error::InvalidView(s) => write!(f, "invalid view: {s}"),
            Error::Unauthorized { user } => {
                write!(f, "user {user:?} is not authorised to render this volume")
            }
            Error::EarlierEnrolment { user } => write!(
                f,
                "the request was made with keys of an earlier enrolment of user {user:?}, \
                 revoked since: make a new request with the user's current key file"
            ),
            Error::Revoked { user } => write!(
                f,
                "user {user:?} has been revoked: the public cloud no longer holds their keys"
            ),
            Error::LegacyServerShare { user } => write!(
                f,
                "the server-side keys of user {user:?} come from an older key split that a \
                 crafted ciphertext would reveal; enrol the user again with a current KMA"
            ),
            Error::UnknownUser { user } => {
                write!(f, "user {user:?} has no keys at the public cloud")
            }
            Error::NoOpacityKey { user } => {
                write!(
                    f,
                    "the private cloud holds no opacity key for user {user:?}"
                )
            }
            Error::NoColourPublicKey => f.write_str(
                "per-pixel colour pre-decryption needs the colour master public key at the \
                 private cloud (the KMA gives it), and this cloud holds none for the render's params",
            ),
            Error::PixelsDetached => f.write_str(
                "this image's colour is pre-decrypted per pixel: attach the public cloud's \
                 pre-decrypted pixels before decrypting",
            ),
            Error::Message(e) => write!(f, "invalid {e}"),
            Error::Stream(s) => write!(f, "partial render stream: {s}"),
            Error::Mismatch(s) => write!(f, "mismatch: {s}"),
            Error::WrongStage { expected, found } => {
                write!(f, "the volume is {found}, this step needs it {expected}")
            }
            Error::TooMuchWork {
                what: Work::Pixels,
                asked,
                limit,
            } => write!(
                f,
                "render refused: {asked} pixels exceed this party's limit of {limit}"
            ),
            Error::TooMuchWork {
                what: Work::Samples,
                asked,
                limit,
            } => write!(
                f,
                "render refused: {asked} samples exceed this party's limit of {limit} \
                 (use a smaller image or a larger step)"
            ),
            Error::TooMuchWork {
                what: Work::ImageBytes,
                asked,
                ..
            } => write!(
                f,
                "render refused: not enough memory for an image of {asked} bytes"
            ),
            Error::NoSealKey => f.write_str(
                "no public cloud seal key: a request's permutation seed is sealed to the public \
                 cloud's seal key, which the KMA delivers (to each user at enrolment, to the \
                 public cloud with its identity)",
            ),
            Error::Seal(e) => write!(f, "{e}"),
            Error::Crypto(e) => write!(f, "{e}"),
            Error::Format(e) => write!(f, "{e}"),
            Error::Io(e) => write!(f, "message I/O: {e}"),
        }
    }
}

/// What a party refuses too much of ([`Error::TooMuchWork`]).
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Work {
    /// Pixels of one render.
    Pixels,
    /// Samples of one render.
    Samples,
    /// Bytes of one image (more than this machine can allocate).
    ImageBytes,
}

/// The wrapped crate errors are part of `Display` already (and reachable by
/// matching the variant), so `source` reports none: chains print each
/// message once.
impl std::error::Error for Error {}

impl From<crypt3d_core::Error> for Error {
    fn from(e: crypt3d_core::Error) -> Self {
        Error::Crypto(e)
    }
}

impl From<crate::SealError> for Error {
    fn from(e: crate::SealError) -> Self {
        Error::Seal(e)
    }
}

impl From<crypt3d_format::Error> for Error {
    fn from(e: crypt3d_format::Error) -> Self {
        Error::Format(e)
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Io(e)
    }
}
