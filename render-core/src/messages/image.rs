//! Private cloud → image user: the encrypted image.

use serde::Serialize;

use super::{
    ColourPredecryption, Field, Header, Message, MessageKind, MessageLayout, PredecryptedPixels,
    Problem,
    header::{check_params, element_bytes},
    problem::bad,
    wire,
};
use crate::{Error, Result};

const KIND: MessageKind = MessageKind::EncryptedImage;

/// Private cloud → image user: composited colour ciphertexts and plaintext
/// transmittance per permuted pixel. Validated: every field has the length
/// the header implies, transmittances are at most `2^f` and weight sums at
/// most `2^f · max_samples`.
///
/// With [`ColourPredecryption::PerPixel`] the private cloud sends the
/// pixels to the public cloud instead ([`super::PixelPredecryptionRequest`])
/// and this message without them; the user attaches the public cloud's
/// [`PredecryptedPixels`] ([`EncryptedImage::attach_pixels`]) before
/// decrypting.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EncryptedImage {
    header: Header,
    colour_params: Vec<u8>,
    sample_e1: Vec<u8>,
    #[serde(serialize_with = "wire::bytes::serialize")]
    pixels: Vec<u8>,
    weight_sums: Vec<u64>,
    transmittance: Vec<u64>,
}

impl EncryptedImage {
    /// The shared header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Encoded params `n ‖ g` of the colour instance.
    pub fn colour_params(&self) -> &[u8] {
        &self.colour_params
    }

    /// Shared layout: the colour `e1^{2^{3q}}` (a pixel's `e1`-part is its
    /// power by the pixel's weight sum); per-voxel: empty.
    pub fn sample_e1(&self) -> &[u8] {
        &self.sample_e1
    }

    /// Per permuted pixel, [`Header::pixel_bytes`] each: `e2` (shared) or
    /// `e1 ‖ e2` (per-voxel); empty while [`EncryptedImage::pixels_detached`].
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// Shared layout: per permuted pixel `K = Σ weights`; per-voxel: empty.
    pub fn weight_sums(&self) -> &[u64] {
        &self.weight_sums
    }

    /// Per permuted pixel, the remaining transmittance `T ≤ 2^f`.
    pub fn transmittance(&self) -> &[u64] {
        &self.transmittance
    }

    /// Bytes per pixel ciphertext.
    pub fn pixel_bytes(&self) -> usize {
        self.header.pixel_bytes()
    }

    /// Whether the pixels are missing (a per-pixel pre-decryption image
    /// before [`EncryptedImage::attach_pixels`]).
    pub fn pixels_detached(&self) -> bool {
        self.header.colour_predecryption() == ColourPredecryption::PerPixel
            && self.pixels.is_empty()
    }

    /// Attaches the public cloud's pre-decrypted pixels to a per-pixel
    /// pre-decryption image, after checking that they carry the same
    /// header: the same user, request, keys size and image.
    pub fn attach_pixels(&mut self, p: PredecryptedPixels) -> Result<()> {
        if !self.pixels_detached() {
            return Err(Error::Mismatch(
                "this image already has its pixels (not a per-pixel pre-decryption image)",
            ));
        }
        if p.header().user() != self.header.user()
            || p.header().request_id() != self.header.request_id()
            || p.header().request_digest() != self.header.request_digest()
        {
            return Err(Error::Mismatch(
                "the pre-decrypted pixels answer another request or user",
            ));
        }
        if p.header() != &self.header {
            return Err(Error::Mismatch(
                "the pre-decrypted pixels are for another image size, modulus or fixed point",
            ));
        }
        // Same header, so the same number of `e1 ‖ e2` pixels.
        self.pixels = p.into_pixels();
        Ok(())
    }
}

impl TryFrom<wire::EncryptedImage> for EncryptedImage {
    type Error = Error;

    fn try_from(w: wire::EncryptedImage) -> Result<Self> {
        let header = Header::validate(KIND, w.header)?;
        let bits = header.modulus_bits();
        let eb = element_bytes(KIND, bits)?;
        check_params(KIND, bits, &w.colour_params)?;
        let n = header.pixels();
        let (want_e1, want_k) = match header.layout() {
            MessageLayout::SharedE1 => (eb, n),
            MessageLayout::PerVoxelE1 => (0, 0),
        };
        if w.sample_e1.len() != want_e1 {
            return bad(KIND, Problem::Length(Field::SampleE1));
        }
        if w.weight_sums.len() != want_k {
            return bad(KIND, Problem::Length(Field::WeightSums));
        }
        let detached =
            header.colour_predecryption() == ColourPredecryption::PerPixel && w.pixels.is_empty();
        if !detached && w.pixels.len() as u64 != n as u64 * header.pixel_bytes() as u64 {
            return bad(KIND, Problem::Length(Field::Pixels));
        }
        if w.transmittance.len() != n {
            return bad(KIND, Problem::Length(Field::Transmittance));
        }
        let fixed = header.fixed();
        let full = 1u64 << fixed.transmittance_bits;
        if w.transmittance.iter().any(|t| *t > full) {
            return bad(KIND, Problem::OutOfRange(Field::Transmittance));
        }
        let k_max = full.saturating_mul(u64::from(fixed.max_samples));
        if w.weight_sums.iter().any(|k| *k > k_max) {
            return bad(KIND, Problem::OutOfRange(Field::WeightSums));
        }
        Ok(Self {
            header,
            colour_params: w.colour_params,
            sample_e1: w.sample_e1,
            pixels: w.pixels,
            weight_sums: w.weight_sums,
            transmittance: w.transmittance,
        })
    }
}

impl From<EncryptedImage> for wire::EncryptedImage {
    fn from(i: EncryptedImage) -> Self {
        wire::EncryptedImage {
            header: i.header.into(),
            colour_params: i.colour_params,
            sample_e1: i.sample_e1,
            pixels: i.pixels,
            weight_sums: i.weight_sums,
            transmittance: i.transmittance,
        }
    }
}

impl Message for EncryptedImage {
    const MAGIC: [u8; 4] = *b"3DEI";
    const KIND: MessageKind = KIND;
    type Wire = wire::EncryptedImage;
}
