//! Image user → public cloud: the render request.

use crypt3d_core::Fingerprint;
use serde::Serialize;

use super::{ColourPredecryption, Message, MessageKind, header::check_user, wire};
use crate::{PermutationSeed, Result, View};

/// Image user → public cloud: render this volume from this view for me.
/// Validated: a 1–256-byte user id and a usable [`View`]. The seed is
/// zeroized on drop and redacted from `Debug` (by its wire form).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct RenderRequest(wire::RenderRequest);

impl RenderRequest {
    /// A validated request. `request_id` and `seed` MUST be fresh random
    /// values ([`crate::parties::ImageUser::request`] draws them).
    pub fn new(
        user: &str,
        request_id: [u8; 16],
        view: View,
        seed: &PermutationSeed,
        fingerprints: [Fingerprint; 2],
        colour_predecryption: ColourPredecryption,
    ) -> Result<Self> {
        Self::try_from(wire::RenderRequest {
            user: user.into(),
            request_id,
            view,
            seed: seed.0,
            fingerprints,
            colour_predecryption,
        })
    }

    /// The requesting user.
    pub fn user(&self) -> &str {
        &self.0.user
    }

    /// The request's id.
    pub fn request_id(&self) -> [u8; 16] {
        self.0.request_id
    }

    /// The view asked for.
    pub fn view(&self) -> &View {
        &self.0.view
    }

    /// The ray permutation seed: secret from the private cloud.
    pub fn seed(&self) -> PermutationSeed {
        PermutationSeed(self.0.seed)
    }

    /// Fingerprints of the colour and opacity params of the user's keys.
    pub fn fingerprints(&self) -> [Fingerprint; 2] {
        self.0.fingerprints
    }

    /// Where the colour is to be pre-decrypted.
    pub fn colour_predecryption(&self) -> ColourPredecryption {
        self.0.colour_predecryption
    }

    /// SHA-256 of the request's encoding (domain-separated): what the
    /// public cloud rendered, as the answers' [`super::Header`] carries it.
    /// The seed has 256 bits of entropy, so the digest reveals nothing of
    /// it to the private cloud.
    pub fn digest(&self) -> Result<[u8; 32]> {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(b"3dcrypt-render-request-v1\0");
        h.update(self.encode()?);
        Ok(h.finalize().into())
    }
}

impl TryFrom<wire::RenderRequest> for RenderRequest {
    type Error = crate::Error;

    fn try_from(w: wire::RenderRequest) -> Result<Self> {
        check_user(MessageKind::RenderRequest, &w.user)?;
        w.view.validate()?;
        Ok(Self(w))
    }
}

impl From<RenderRequest> for wire::RenderRequest {
    fn from(r: RenderRequest) -> Self {
        r.0
    }
}

impl Message for RenderRequest {
    const MAGIC: [u8; 4] = *b"3DRQ";
    const KIND: MessageKind = MessageKind::RenderRequest;
    type Wire = wire::RenderRequest;
}
