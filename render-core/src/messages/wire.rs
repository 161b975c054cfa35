//! The messages as they are on the wire: plain structs with public fields,
//! field for field what `MESSAGES.md` specifies, and not validated.
//!
//! Decoding reads these and converts them with `TryFrom` into the validated
//! types of [`super`], which are the only ones the parties accept; encoding
//! a validated message gives the same bytes as encoding its wire form
//! (`From`). Build a wire value to construct a message, or to test a
//! reader with one that breaks a rule.

use crypt3d_core::{EnrolmentId, Fingerprint, FixedPoint};
use serde::{Deserialize, Serialize};

use super::{ColourPredecryption, MessageLayout};
use crate::View;

/// What every answer to a render request starts with: the request it
/// answers and everything both ends must agree on to read the rest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// The user the render is for.
    pub user: String,
    /// The request's id.
    pub request_id: [u8; 16],
    /// [`super::RenderRequest::digest`] of the request rendered.
    pub request_digest: [u8; 32],
    /// Bits of `n` (1024, 2048, 3072).
    pub modulus_bits: u32,
    /// Randomness layout of the volume.
    pub layout: MessageLayout,
    /// Where the colour is pre-decrypted.
    pub colour_predecryption: ColourPredecryption,
    /// Fixed-point parameters of the render.
    pub fixed: FixedPoint,
    /// Width of each colour slot of the packed plaintext (the volume
    /// header's `slot_bits`, 8–64).
    pub slot_bits: u32,
    /// Image width (rays and pixels are `width × height`).
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// Image user → public cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderRequest {
    /// The requesting user's id.
    pub user: String,
    /// Fresh random id of this request.
    pub request_id: [u8; 16],
    /// The view.
    pub view: View,
    /// The ray permutation seed sealed to the public cloud
    /// ([`crate::SEALED_SEED_BYTES`] bytes: HPKE's encapsulated key, then
    /// the encrypted seed with its tag).
    pub sealed_seed: Vec<u8>,
    /// Fingerprints of the colour and opacity params of the user's keys.
    pub fingerprints: [Fingerprint; 2],
    /// The enrolment of the user's keys (from the user's key file): the
    /// public cloud refuses a request of an earlier enrolment of the id.
    pub enrolment: EnrolmentId,
    /// Where the colour is to be pre-decrypted.
    pub colour_predecryption: ColourPredecryption,
}

/// The part of a partial render before its samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialRenderHead {
    /// The shared header.
    pub header: Header,
    /// Public params `n ‖ g` of the colour and opacity instances.
    pub params: [Vec<u8>; 2],
    /// Shared layout: `e1^{2^{3q}}` of each instance; per-voxel: empty.
    pub sample_e1: [Vec<u8>; 2],
    /// Samples in each permuted ray.
    pub ray_lengths: Vec<u32>,
}

/// Public cloud → private cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialRender {
    /// Everything but the samples.
    pub head: PartialRenderHead,
    /// All samples, ray after ray.
    #[serde(with = "bytes")]
    pub samples: Vec<u8>,
}

/// Private cloud → image user.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncryptedImage {
    /// The shared header.
    pub header: Header,
    /// Public params `n ‖ g` of the colour instance.
    pub colour_params: Vec<u8>,
    /// Shared layout: the colour `e1^{2^{3q}}`; per-voxel: empty.
    pub sample_e1: Vec<u8>,
    /// Per permuted pixel: `e2` (shared) or `e1 ‖ e2` (per-voxel); empty in
    /// a per-pixel pre-decryption image until its pixels are attached.
    #[serde(with = "bytes")]
    pub pixels: Vec<u8>,
    /// Shared layout: per permuted pixel `K = Σ weights`; per-voxel: empty.
    pub weight_sums: Vec<u64>,
    /// Per permuted pixel, the remaining transmittance `T`.
    pub transmittance: Vec<u64>,
}

/// Private cloud → public cloud (per-pixel colour pre-decryption).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PixelPredecryptionRequest {
    /// The shared header (the image's).
    pub header: Header,
    /// Public params `n ‖ g` of the colour instance.
    pub colour_params: Vec<u8>,
    /// Per permuted pixel, `e1 ‖ e2` under the master key.
    #[serde(with = "bytes")]
    pub pixels: Vec<u8>,
}

/// Public cloud → image user (per-pixel colour pre-decryption).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredecryptedPixels {
    /// The shared header (the request's).
    pub header: Header,
    /// Per permuted pixel, `e1 ‖ e2` pre-decrypted for the user.
    #[serde(with = "bytes")]
    pub pixels: Vec<u8>,
}

/// A `Vec<u8>` as one postcard byte string (length, then the bytes) rather
/// than a sequence of integers.
pub(crate) mod bytes {
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("bytes")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
        }
        d.deserialize_bytes(V)
    }
}
