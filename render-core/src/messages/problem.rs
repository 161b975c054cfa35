//! What is wrong with a message: typed, so that callers match on the cause
//! instead of reading error text.

use core::fmt;

/// Which message an error is about.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    /// [`super::RenderRequest`] (`3DRQ`).
    RenderRequest,
    /// [`super::PartialRender`] (`3DPR`).
    PartialRender,
    /// [`super::EncryptedImage`] (`3DEI`).
    EncryptedImage,
    /// [`super::PixelPredecryptionRequest`] (`3DPP`).
    PixelPredecryptionRequest,
    /// [`super::PredecryptedPixels`] (`3DPX`).
    PredecryptedPixels,
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            MessageKind::RenderRequest => "render request",
            MessageKind::PartialRender => "partial render",
            MessageKind::EncryptedImage => "encrypted image",
            MessageKind::PixelPredecryptionRequest => "pixel pre-decryption request",
            MessageKind::PredecryptedPixels => "pre-decrypted pixels",
        })
    }
}

/// A field of a message, as errors name it.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// `params` or `colour_params`: encoded public params.
    Params,
    /// `sample_e1`: the shared layout's common `e1`-part.
    SampleE1,
    /// `ray_lengths`.
    RayLengths,
    /// The samples of a partial render.
    Samples,
    /// One sample's ciphertext.
    Sample,
    /// One sample's decrypted opacity.
    Opacity,
    /// `pixels`.
    Pixels,
    /// One pixel's ciphertext.
    Pixel,
    /// `weight_sums`.
    WeightSums,
    /// `transmittance`.
    Transmittance,
    /// A colour master public key.
    ColourPublicKey,
    /// A render request's sealed permutation seed.
    SealedSeed,
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Field::Params => "params",
            Field::SampleE1 => "sample e1",
            Field::RayLengths => "ray lengths",
            Field::Samples => "sample data",
            Field::Sample => "sample",
            Field::Opacity => "opacity sample",
            Field::Pixels => "pixel data",
            Field::Pixel => "pixel",
            Field::WeightSums => "weight sums",
            Field::Transmittance => "transmittance",
            Field::ColourPublicKey => "colour public key",
            Field::SealedSeed => "sealed permutation seed",
        })
    }
}

/// What is wrong with a message.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Problem {
    /// The input is larger than the reader's limit.
    TooLarge {
        /// Bytes offered.
        bytes: u64,
        /// The reader's limit.
        limit: u64,
    },
    /// The input ends before the message does.
    Truncated,
    /// The head claims more sample bytes than the input holds.
    ShorterThanClaimed {
        /// Bytes the head implies.
        claimed: u64,
        /// Bytes the input has.
        available: u64,
    },
    /// The magic is not this kind of message's (or, for
    /// [`super::peek_header`], not that of any answer to a request).
    WrongMagic,
    /// A version this build does not read.
    UnsupportedVersion(u16),
    /// The body does not decode.
    Malformed,
    /// Bytes follow the body.
    TrailingBytes(u64),
    /// A user id that is empty or longer than 256 bytes.
    UserId,
    /// A modulus size other than 1024, 2048 or 3072 bits.
    ModulusBits(u32),
    /// Fixed-point parameters outside what the pipeline uses.
    FixedPoint,
    /// A colour slot width whose packing cannot hold the pipeline's sums
    /// below `n`.
    SlotBits(u32),
    /// An image side of 0 or above [`crate::MAX_IMAGE_SIDE`].
    ImageSize {
        /// Claimed width.
        width: u32,
        /// Claimed height.
        height: u32,
    },
    /// Per-pixel colour pre-decryption claimed for a shared-layout render.
    PerPixelNeedsPerVoxel,
    /// A pixel message for a render that is not per-voxel with per-pixel
    /// colour pre-decryption.
    NotPerPixel,
    /// A field's length disagrees with what the header implies.
    Length(Field),
    /// A ray longer than the fixed point's `max_samples`.
    RayTooLong {
        /// Samples claimed.
        length: u32,
        /// The bound.
        max: u32,
    },
    /// A value above its bound (a transmittance above `2^f`, a weight sum
    /// above `2^f · max_samples`, an opacity above `255 · 2^{3q}`).
    OutOfRange(Field),
    /// Bytes that are not a valid group element or params.
    Element {
        /// Which field.
        field: Field,
        /// Its index (sample or pixel), where there are many.
        index: Option<u64>,
        /// Why.
        error: crypt3d_core::Error,
    },
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::TooLarge { bytes, limit } => {
                write!(f, "{bytes} bytes exceed the limit of {limit}")
            }
            Problem::Truncated => f.write_str("truncated"),
            Problem::ShorterThanClaimed { claimed, available } => write!(
                f,
                "the head claims {claimed} sample bytes, the input has {available}"
            ),
            Problem::WrongMagic => f.write_str("wrong magic: not this kind of message"),
            Problem::UnsupportedVersion(v) => write!(
                f,
                "unsupported version {v} (this build speaks {})",
                super::MESSAGE_VERSION
            ),
            Problem::Malformed => f.write_str("malformed body"),
            Problem::TrailingBytes(n) => write!(f, "{n} trailing bytes"),
            Problem::UserId => f.write_str("user id must be 1 to 256 bytes"),
            Problem::ModulusBits(b) => {
                write!(f, "modulus_bits {b}: must be 1024, 2048 or 3072")
            }
            Problem::FixedPoint => f.write_str("fixed-point parameters out of range"),
            Problem::SlotBits(b) => write!(
                f,
                "colour slots of {b} bits cannot hold the pipeline's sums below n"
            ),
            Problem::ImageSize { width, height } => write!(
                f,
                "image size {width}x{height} out of range (1 to {} per side)",
                crate::MAX_IMAGE_SIDE
            ),
            Problem::PerPixelNeedsPerVoxel => {
                f.write_str("per-pixel colour pre-decryption needs the per-voxel layout")
            }
            Problem::NotPerPixel => f.write_str(
                "pixel messages exist only for per-voxel renders with per-pixel colour \
                 pre-decryption",
            ),
            Problem::Length(field) => write!(f, "{field} disagree with the header"),
            Problem::RayTooLong { length, max } => {
                write!(f, "a ray of {length} samples exceeds max_samples {max}")
            }
            Problem::OutOfRange(field) => write!(f, "{field} above its bound"),
            Problem::Element {
                field,
                index: Some(i),
                error,
            } => write!(f, "{field} {i}: {error}"),
            Problem::Element {
                field,
                index: None,
                error,
            } => write!(f, "{field}: {error}"),
        }
    }
}

/// A message that could not be decoded or failed validation: which
/// message (where known) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageError {
    kind: Option<MessageKind>,
    problem: Problem,
}

impl MessageError {
    /// An error about a message of `kind`.
    pub fn new(kind: MessageKind, problem: Problem) -> Self {
        Self {
            kind: Some(kind),
            problem,
        }
    }

    /// An error about bytes not yet known to be any one kind of message.
    pub fn unknown(problem: Problem) -> Self {
        Self {
            kind: None,
            problem,
        }
    }

    /// Which message, where known.
    pub fn kind(&self) -> Option<MessageKind> {
        self.kind
    }

    /// What is wrong.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }
}

impl fmt::Display for MessageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            Some(k) => write!(f, "{k}: {}", self.problem),
            None => write!(f, "{}", self.problem),
        }
    }
}

impl std::error::Error for MessageError {}

/// `Err` of a [`MessageError`] as the crate's error.
pub(crate) fn bad<T>(kind: MessageKind, problem: Problem) -> crate::Result<T> {
    Err(crate::Error::Message(MessageError::new(kind, problem)))
}
