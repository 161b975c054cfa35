//! Image user → public cloud: the render request.

use crypt3d_core::{EnrolmentId, Fingerprint};
use serde::Serialize;

use super::{ColourPredecryption, Message, MessageKind, header::check_user, wire};
use crate::{PermutationSeed, Result, SealPublicKey, SealSecretKey, View};
use rand_core::CryptoRng;

/// Image user → public cloud: render this volume from this view for me.
/// Validated: a 1–256-byte user id, a usable [`View`] and a sealed seed of
/// [`crate::SEALED_SEED_BYTES`] bytes. The permutation seed is not in the
/// request in the clear: it is sealed to the public cloud's seal key
/// (HPKE), so a request may pass through the private cloud.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct RenderRequest(wire::RenderRequest);

impl RenderRequest {
    /// A validated request, its `seed` sealed to the public cloud's `key`.
    /// `request_id` and `seed` MUST be fresh random values
    /// ([`crate::parties::ImageUser::request`] draws them).
    #[allow(clippy::too_many_arguments)]
    pub fn new<R: CryptoRng + ?Sized>(
        user: &str,
        request_id: [u8; 16],
        view: View,
        seed: &PermutationSeed,
        key: &SealPublicKey,
        fingerprints: [Fingerprint; 2],
        enrolment: EnrolmentId,
        colour_predecryption: ColourPredecryption,
        rng: &mut R,
    ) -> Result<Self> {
        let sealed_seed = crate::seal::seal(key, seed, user, &request_id, rng)?;
        Self::try_from(wire::RenderRequest {
            user: user.into(),
            request_id,
            view,
            sealed_seed,
            fingerprints,
            enrolment,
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

    /// The ray permutation seed, opened with the public cloud's seal key:
    /// [`crate::Error::Seal`] if the seed was sealed to another key, for
    /// another request, or altered.
    pub fn open_seed(&self, key: &SealSecretKey) -> Result<PermutationSeed> {
        Ok(crate::seal::open(
            key,
            &self.0.sealed_seed,
            &self.0.user,
            &self.0.request_id,
        )?)
    }

    /// The sealed seed's bytes.
    pub fn sealed_seed(&self) -> &[u8] {
        &self.0.sealed_seed
    }

    /// Fingerprints of the colour and opacity params of the user's keys.
    pub fn fingerprints(&self) -> [Fingerprint; 2] {
        self.0.fingerprints
    }

    /// The enrolment of the keys the request was made with.
    pub fn enrolment(&self) -> EnrolmentId {
        self.0.enrolment
    }

    /// Where the colour is to be pre-decrypted.
    pub fn colour_predecryption(&self) -> ColourPredecryption {
        self.0.colour_predecryption
    }

    /// SHA-256 of the request's encoding (domain-separated): what the
    /// public cloud rendered, as the answers' [`super::Header`] carries it.
    /// The encoding holds the seed sealed only, so the digest reveals
    /// nothing of it.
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
        if w.sealed_seed.len() != crate::SEALED_SEED_BYTES {
            return super::problem::bad(
                MessageKind::RenderRequest,
                super::Problem::Length(super::Field::SealedSeed),
            );
        }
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
