//! The validated shared header of every answer to a render request.

use crypt3d_core::FixedPoint;
use serde::Serialize;

use super::{ColourPredecryption, MessageKind, MessageLayout, Problem, problem::bad, wire};
use crate::Result;

/// What every answer to a render request (partial render, image, both
/// pixel messages) starts with, validated: the user and request it
/// answers, and what both ends must agree on to read the rest — the
/// modulus, the randomness layout, where colour is pre-decrypted, the
/// fixed point and the colour packing, the image size.
///
/// Built from its [`wire::Header`] with `TryFrom`, which checks every
/// field (MESSAGES.md §1): a `Header` value is always valid.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Header {
    user: String,
    request_id: [u8; 16],
    request_digest: [u8; 32],
    modulus_bits: u32,
    layout: MessageLayout,
    colour_predecryption: ColourPredecryption,
    fixed: FixedPoint,
    slot_bits: u32,
    width: u32,
    height: u32,
}

/// Checks a user id: 1 to 256 bytes.
pub(crate) fn check_user(kind: MessageKind, user: &str) -> Result<()> {
    if user.is_empty() || user.len() > 256 {
        return bad(kind, Problem::UserId);
    }
    Ok(())
}

/// Bytes of one group element at `modulus_bits`.
pub(crate) fn element_bytes(kind: MessageKind, modulus_bits: u32) -> Result<usize> {
    match modulus_bits {
        1024 | 2048 | 3072 => Ok((modulus_bits / 4) as usize),
        b => bad(kind, Problem::ModulusBits(b)),
    }
}

/// Checks encoded params' length: `n ‖ g`, 3/8 of the modulus bits.
pub(crate) fn check_params(kind: MessageKind, modulus_bits: u32, params: &[u8]) -> Result<()> {
    if params.len() != element_bytes(kind, modulus_bits)? / 2 * 3 {
        return bad(kind, Problem::Length(super::Field::Params));
    }
    Ok(())
}

impl Header {
    /// Validates the fields of `w` as a header of a message of `kind`.
    pub(crate) fn validate(kind: MessageKind, w: wire::Header) -> Result<Self> {
        check_user(kind, &w.user)?;
        element_bytes(kind, w.modulus_bits)?;
        // Within what the pipeline uses (`FixedPoint::DEFAULT` bounds
        // `max_samples`), so that a sender cannot widen a receiver's bounds.
        let fp = &w.fixed;
        let fixed_ok = (1..=16).contains(&fp.weight_bits)
            && (1..=32).contains(&fp.transmittance_bits)
            && (1..=FixedPoint::DEFAULT.max_samples).contains(&fp.max_samples);
        if !fixed_ok {
            return bad(kind, Problem::FixedPoint);
        }
        if crypt3d_core::Packing::for_pipeline(fp, w.slot_bits, w.modulus_bits).is_err() {
            return bad(kind, Problem::SlotBits(w.slot_bits));
        }
        let side = 1..=crate::MAX_IMAGE_SIDE;
        if !side.contains(&w.width) || !side.contains(&w.height) {
            return bad(
                kind,
                Problem::ImageSize {
                    width: w.width,
                    height: w.height,
                },
            );
        }
        // Per-pixel colour pre-decryption exists only in the per-voxel
        // layout (in the shared one a sample's pre-decryption is one
        // product already).
        if w.layout == MessageLayout::SharedE1
            && w.colour_predecryption == ColourPredecryption::PerPixel
        {
            return bad(kind, Problem::PerPixelNeedsPerVoxel);
        }
        Ok(Self {
            user: w.user,
            request_id: w.request_id,
            request_digest: w.request_digest,
            modulus_bits: w.modulus_bits,
            layout: w.layout,
            colour_predecryption: w.colour_predecryption,
            fixed: w.fixed,
            slot_bits: w.slot_bits,
            width: w.width,
            height: w.height,
        })
    }

    /// The user the render is for.
    pub fn user(&self) -> &str {
        &self.user
    }

    /// The id of the request answered.
    pub fn request_id(&self) -> [u8; 16] {
        self.request_id
    }

    /// [`super::RenderRequest::digest`] of the request answered.
    pub fn request_digest(&self) -> [u8; 32] {
        self.request_digest
    }

    /// Bits of `n`: 1024, 2048 or 3072.
    pub fn modulus_bits(&self) -> u32 {
        self.modulus_bits
    }

    /// Bytes of one group element (`modulus_bits / 4`).
    pub fn element_bytes(&self) -> usize {
        (self.modulus_bits / 4) as usize
    }

    /// Randomness layout.
    pub fn layout(&self) -> MessageLayout {
        self.layout
    }

    /// Where the colour is pre-decrypted.
    pub fn colour_predecryption(&self) -> ColourPredecryption {
        self.colour_predecryption
    }

    /// Fixed-point parameters (within [`FixedPoint::DEFAULT`]'s bounds).
    pub fn fixed(&self) -> FixedPoint {
        self.fixed
    }

    /// Colour slot width of the packed plaintext (its packing holds the
    /// pipeline's sums below `n`).
    pub fn slot_bits(&self) -> u32 {
        self.slot_bits
    }

    /// Image width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Rays, and pixels, of the render: `width × height`.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Bytes of one pixel ciphertext: `e2` (shared) or `e1 ‖ e2`.
    pub fn pixel_bytes(&self) -> usize {
        match self.layout {
            MessageLayout::SharedE1 => self.element_bytes(),
            MessageLayout::PerVoxelE1 => 2 * self.element_bytes(),
        }
    }
}

impl TryFrom<wire::Header> for Header {
    type Error = crate::Error;

    /// Validates as the header of a partial render (the rules are the same
    /// for every message; only the error's [`MessageKind`] differs).
    fn try_from(w: wire::Header) -> Result<Self> {
        Header::validate(MessageKind::PartialRender, w)
    }
}

impl From<Header> for wire::Header {
    fn from(h: Header) -> Self {
        wire::Header {
            user: h.user,
            request_id: h.request_id,
            request_digest: h.request_digest,
            modulus_bits: h.modulus_bits,
            layout: h.layout,
            colour_predecryption: h.colour_predecryption,
            fixed: h.fixed,
            slot_bits: h.slot_bits,
            width: h.width,
            height: h.height,
        }
    }
}
