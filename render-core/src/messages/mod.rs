//! The messages between the parties, versioned and validated; specified
//! for other implementations in `MESSAGES.md` (beside this crate's
//! `Cargo.toml`).
//!
//! Each message is `magic (4) ‖ version (u16 LE) ‖ postcard body`. The
//! answers to a render request (partial render, image, pixel messages)
//! start their body with one shared [`Header`]. Decoding reads the body
//! into its [`wire`] form and converts it with `TryFrom`, refusing a wrong
//! magic, an unknown version, an input above the caller's size limit and
//! every field that breaks a rule, with a typed [`MessageError`]. The
//! validated types have private fields: a value of one is always
//! consistent. Ciphertext bytes are validated as group elements by the
//! party that uses them, against the parameters the message names.
//!
//! ```
//! use crypt3d_render::{
//!     Error,
//!     messages::{Message, Problem, RenderRequest, MAX_REQUEST_BYTES, wire},
//! };
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! # use rand_core::SeedableRng;
//! # use crypt3d_render::{Camera, Projection, View};
//! # let camera = Camera::orbit([16.0; 3], 30.0, 20.0, 2.0, Projection::Orthographic { height: 30.0 });
//! # let view = View { camera, width: 8, height: 8, step: 0.5 };
//! # let seed = crypt3d_render::PermutationSeed([7; 32]);
//! # let fps = [crypt3d_core::Fingerprint([1; 32]), crypt3d_core::Fingerprint([2; 32])];
//! # let enrolment = crypt3d_core::EnrolmentId([4; 16]);
//! # let mut rng = rand_chacha::ChaCha20Rng::from_seed([3; 32]);
//! # let seal = crypt3d_render::SealSecretKey::generate(&mut rng);
//! let seal_pk = seal.public_key()?; // the public cloud's, from the KMA
//! let req = RenderRequest::new(
//!     "alice", [9; 16], view, &seed, &seal_pk, fps, enrolment, Default::default(), &mut rng,
//! )?;
//! assert_eq!(req.open_seed(&seal)?, seed); // only the public cloud can
//! let bytes = req.encode()?;
//! assert_eq!(RenderRequest::decode(&bytes, MAX_REQUEST_BYTES)?, req);
//!
//! // A request that breaks a rule does not decode, and says why.
//! let mut w = wire::RenderRequest::from(req);
//! w.user.clear();
//! let e = RenderRequest::decode(&RenderRequest::encode_wire(&w)?, MAX_REQUEST_BYTES);
//! assert!(matches!(e, Err(Error::Message(m)) if *m.problem() == Problem::UserId));
//! # Ok(())
//! # }
//! ```

mod header;
mod image;
mod partial;
mod pixels;
mod problem;
mod request;
pub mod wire;

pub use header::Header;
pub use image::EncryptedImage;
pub use partial::{PartialRender, PartialRenderHead, PartialRenderReader, PartialRenderWriter};
pub use pixels::{PixelPredecryptionRequest, PredecryptedPixels};
pub(crate) use problem::bad;
pub use problem::{Field, MessageError, MessageKind, Problem};
pub use request::RenderRequest;

use std::io::Write;

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::{Error, Result};

/// Version of every message format below (2: colour pre-decryption mode
/// and the per-pixel pre-decryption messages; 3: partial renders and images
/// carry the digest of the request they answer; 4: every answer starts
/// with one shared [`Header`]; 5: a partial render's opacity samples stay
/// under the master key, for the private cloud's opacity key; 6: a render
/// request carries its permutation seed sealed to the public cloud; 7: a
/// render request names the enrolment of the keys it was made with).
pub const MESSAGE_VERSION: u16 = 7;

/// Most bytes a render request may have.
pub const MAX_REQUEST_BYTES: usize = 64 << 10;

/// Slot width of the packed colour plaintext the outsourcer packs with
/// (recorded in the volume header; answers carry it on to the user in their
/// [`Header`]).
pub const SLOT_BITS: u32 = 64;

/// Randomness layout of the rendered volume, as messages carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MessageLayout {
    /// One `e1` per instance; samples and pixels carry only `e2`.
    SharedE1,
    /// Every sample and pixel carries its own `e1`.
    PerVoxelE1,
}

impl From<crypt3d_format::Layout> for MessageLayout {
    fn from(l: crypt3d_format::Layout) -> Self {
        match l {
            crypt3d_format::Layout::SharedE1 => MessageLayout::SharedE1,
            crypt3d_format::Layout::PerVoxelE1 => MessageLayout::PerVoxelE1,
        }
    }
}

/// Where the public cloud pre-decrypts the colour of a render.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ColourPredecryption {
    /// The paper's placement: every colour sample, before the private cloud composites.
    #[default]
    PerSample,
    /// Per-voxel layout only: the private cloud composites colour samples
    /// still under the master key and re-randomises each pixel; the public
    /// cloud then pre-decrypts one ciphertext per pixel
    /// ([`PixelPredecryptionRequest`] → [`PredecryptedPixels`]) instead of
    /// one per sample. SECURITY.md says what each party sees.
    PerPixel,
}

impl ColourPredecryption {
    /// The mode a render of a volume of `layout` uses unless asked
    /// otherwise: per pixel in the per-voxel layout (one ciphertext per
    /// pixel instead of one per sample at the public cloud, for one more
    /// hop); per sample in the shared one, which cannot pre-decrypt per
    /// pixel.
    pub fn default_for(layout: impl Into<MessageLayout>) -> Self {
        match layout.into() {
            MessageLayout::PerVoxelE1 => Self::PerPixel,
            MessageLayout::SharedE1 => Self::PerSample,
        }
    }
}

/// A message type: its magic, its wire form, and validation through
/// `TryFrom` of the wire form.
pub trait Message: Serialize + Sized + TryFrom<Self::Wire, Error = Error> {
    /// The four bytes that start an encoding of this message.
    const MAGIC: [u8; 4];
    /// Which message, as errors name it.
    const KIND: MessageKind;
    /// The unvalidated form decoding reads ([`wire`]).
    type Wire: Serialize + DeserializeOwned + From<Self>;

    /// The message with its wire form changed by `change`, validated again
    /// (to derive a message from another, or to test a party with one that
    /// is valid but altered).
    fn altered(self, change: impl FnOnce(&mut Self::Wire)) -> Result<Self> {
        let mut w = Self::Wire::from(self);
        change(&mut w);
        Self::try_from(w)
    }

    /// `magic ‖ version ‖ postcard body`.
    fn encode(&self) -> Result<Vec<u8>> {
        let mut out = Vec::with_capacity(64);
        write_preamble::<Self, _>(&mut out)?;
        encode_into(Self::KIND, self, &mut out)?;
        Ok(out)
    }

    /// Encodes a wire value, valid or not, as this kind of message (to test
    /// a reader, or to relay what another implementation built).
    fn encode_wire(wire: &Self::Wire) -> Result<Vec<u8>> {
        let mut out = Vec::with_capacity(64);
        write_preamble::<Self, _>(&mut out)?;
        encode_into(Self::KIND, wire, &mut out)?;
        Ok(out)
    }

    /// Decodes and validates, refusing inputs above `max_bytes`.
    fn decode(bytes: &[u8], max_bytes: usize) -> Result<Self> {
        if bytes.len() > max_bytes {
            return bad(
                Self::KIND,
                Problem::TooLarge {
                    bytes: bytes.len() as u64,
                    limit: max_bytes as u64,
                },
            );
        }
        let Some(pre) = bytes.first_chunk::<6>() else {
            return bad(Self::KIND, Problem::Truncated);
        };
        check_preamble::<Self>(pre)?;
        let (wire, rest): (Self::Wire, &[u8]) =
            postcard::take_from_bytes(&bytes[6..]).map_err(|e| decode_error(Self::KIND, &e))?;
        if !rest.is_empty() {
            return bad(Self::KIND, Problem::TrailingBytes(rest.len() as u64));
        }
        Self::try_from(wire)
    }
}

/// The error of a body that postcard could not decode.
fn decode_error(kind: MessageKind, e: &postcard::Error) -> Error {
    let problem = match e {
        postcard::Error::DeserializeUnexpectedEnd => Problem::Truncated,
        _ => Problem::Malformed,
    };
    Error::Message(MessageError::new(kind, problem))
}

/// Appends the postcard encoding of `value`.
fn encode_into<T: Serialize + ?Sized>(
    kind: MessageKind,
    value: &T,
    out: &mut Vec<u8>,
) -> Result<()> {
    // Writing into a vector fails only if a value cannot be encoded at all.
    postcard::to_io(value, out)
        .map_err(|_| Error::Message(MessageError::new(kind, Problem::Malformed)))?;
    Ok(())
}

/// Checks `magic ‖ version` of message type `M`.
fn check_preamble<M: Message>(pre: &[u8; 6]) -> Result<()> {
    if pre[..4] != M::MAGIC {
        return bad(M::KIND, Problem::WrongMagic);
    }
    let version = u16::from_le_bytes([pre[4], pre[5]]);
    if version != MESSAGE_VERSION {
        return bad(M::KIND, Problem::UnsupportedVersion(version));
    }
    Ok(())
}

/// Writes `magic ‖ version` of message type `M`.
fn write_preamble<M: Message, W: Write>(out: &mut W) -> Result<()> {
    out.write_all(&M::MAGIC)?;
    out.write_all(&MESSAGE_VERSION.to_le_bytes())?;
    Ok(())
}

/// The validated [`Header`] of a partial render, encrypted image or pixel
/// message, from its first bytes (a few hundred suffice), without decoding
/// the rest: a caller picks the key size (the header's modulus) before
/// decoding and validating the whole message. Also returns which message
/// the bytes start.
pub fn peek_header(bytes: &[u8]) -> Result<(MessageKind, Header)> {
    let kinds = [
        (PartialRender::MAGIC, MessageKind::PartialRender),
        (EncryptedImage::MAGIC, MessageKind::EncryptedImage),
        (
            PixelPredecryptionRequest::MAGIC,
            MessageKind::PixelPredecryptionRequest,
        ),
        (PredecryptedPixels::MAGIC, MessageKind::PredecryptedPixels),
    ];
    let unknown = |p| Err(Error::Message(MessageError::unknown(p)));
    let Some(pre) = bytes.first_chunk::<6>() else {
        return unknown(Problem::Truncated);
    };
    let Some(&(_, kind)) = kinds.iter().find(|(m, _)| pre[..4] == *m) else {
        return unknown(Problem::WrongMagic);
    };
    let version = u16::from_le_bytes([pre[4], pre[5]]);
    if version != MESSAGE_VERSION {
        return bad(kind, Problem::UnsupportedVersion(version));
    }
    let (w, _): (wire::Header, _) =
        postcard::take_from_bytes(&bytes[6..]).map_err(|e| decode_error(kind, &e))?;
    Ok((kind, Header::validate(kind, w)?))
}
