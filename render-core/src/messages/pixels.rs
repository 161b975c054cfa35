//! The two messages of per-pixel colour pre-decryption.

use serde::Serialize;

use super::{
    ColourPredecryption, Field, Header, Message, MessageKind, MessageLayout, Problem,
    header::check_params, problem::bad, wire,
};
use crate::{Error, Result};

/// Validates the header of a pixel message and its `width · height`
/// pixels of `e1 ‖ e2`.
fn check(kind: MessageKind, header: wire::Header, pixels: &[u8]) -> Result<Header> {
    let header = Header::validate(kind, header)?;
    if header.layout() != MessageLayout::PerVoxelE1
        || header.colour_predecryption() != ColourPredecryption::PerPixel
    {
        return bad(kind, Problem::NotPerPixel);
    }
    if pixels.len() as u64 != header.pixels() as u64 * header.pixel_bytes() as u64 {
        return bad(kind, Problem::Length(Field::Pixels));
    }
    Ok(header)
}

/// Private cloud → public cloud (per-pixel colour pre-decryption): the
/// composited colour of each permuted pixel, under the master key and
/// freshly re-randomised, without the transmittance. Validated: a per-voxel,
/// per-pixel header and `width · height` pixels of `e1 ‖ e2`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PixelPredecryptionRequest {
    header: Header,
    colour_params: Vec<u8>,
    #[serde(serialize_with = "wire::bytes::serialize")]
    pixels: Vec<u8>,
}

impl PixelPredecryptionRequest {
    /// The shared header (the image's).
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Encoded params `n ‖ g` of the colour instance.
    pub fn colour_params(&self) -> &[u8] {
        &self.colour_params
    }

    /// Per permuted pixel, `e1 ‖ e2`.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }
}

impl TryFrom<wire::PixelPredecryptionRequest> for PixelPredecryptionRequest {
    type Error = Error;

    fn try_from(w: wire::PixelPredecryptionRequest) -> Result<Self> {
        let kind = MessageKind::PixelPredecryptionRequest;
        let header = check(kind, w.header, &w.pixels)?;
        check_params(kind, header.modulus_bits(), &w.colour_params)?;
        Ok(Self {
            header,
            colour_params: w.colour_params,
            pixels: w.pixels,
        })
    }
}

impl From<PixelPredecryptionRequest> for wire::PixelPredecryptionRequest {
    fn from(p: PixelPredecryptionRequest) -> Self {
        wire::PixelPredecryptionRequest {
            header: p.header.into(),
            colour_params: p.colour_params,
            pixels: p.pixels,
        }
    }
}

impl Message for PixelPredecryptionRequest {
    const MAGIC: [u8; 4] = *b"3DPP";
    const KIND: MessageKind = MessageKind::PixelPredecryptionRequest;
    type Wire = wire::PixelPredecryptionRequest;
}

/// Public cloud → image user (per-pixel colour pre-decryption): the pixels
/// of a [`PixelPredecryptionRequest`], pre-decrypted for the user, under the
/// request's header. Validated as the request is.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PredecryptedPixels {
    header: Header,
    #[serde(serialize_with = "wire::bytes::serialize")]
    pixels: Vec<u8>,
}

impl PredecryptedPixels {
    /// Pre-decrypted `pixels` under `header` (refused unless `header` is a
    /// per-voxel, per-pixel one and the pixels are `width · height` of
    /// `e1 ‖ e2`).
    pub fn new(header: Header, pixels: Vec<u8>) -> Result<Self> {
        Self::try_from(wire::PredecryptedPixels {
            header: header.into(),
            pixels,
        })
    }

    /// The shared header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Per permuted pixel, `e1 ‖ e2`.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    pub(crate) fn into_pixels(self) -> Vec<u8> {
        self.pixels
    }
}

impl TryFrom<wire::PredecryptedPixels> for PredecryptedPixels {
    type Error = Error;

    fn try_from(w: wire::PredecryptedPixels) -> Result<Self> {
        let header = check(MessageKind::PredecryptedPixels, w.header, &w.pixels)?;
        Ok(Self {
            header,
            pixels: w.pixels,
        })
    }
}

impl From<PredecryptedPixels> for wire::PredecryptedPixels {
    fn from(p: PredecryptedPixels) -> Self {
        wire::PredecryptedPixels {
            header: p.header.into(),
            pixels: p.pixels,
        }
    }
}

impl Message for PredecryptedPixels {
    const MAGIC: [u8; 4] = *b"3DPX";
    const KIND: MessageKind = MessageKind::PredecryptedPixels;
    type Wire = wire::PredecryptedPixels;
}
