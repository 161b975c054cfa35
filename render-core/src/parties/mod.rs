//! The three parties of the encrypted pipeline (the 3DCrypt paper's pipeline), one type each,
//! each given only what that party may hold, plus the outsourcer's and the
//! public cloud's volume stages.

mod outsourcer;
mod private;
mod public;
mod user;

pub use outsourcer::{Writer, encrypt_volume, sample_e1_exponent};
pub use private::{Composited, CompositingSeed, ImagePiece, PrivateCloud, RAY_BATCH};
pub use public::{
    AccessPolicy, PublicCloud, RENDER_BATCH, RenderPlan, store_direct_volume_from, store_volume,
    store_volume_from, validate_direct_volume,
};
pub use user::{ImageUser, PendingRequest};

use crypt3d_core::{Element, Params};

use crate::{
    Error, Result,
    messages::{Field, MessageError, MessageKind, Problem},
};

/// Validates an element from the bytes of a `kind` message's `field`.
pub(crate) fn element<const H: usize, const L: usize>(
    p: &Params<H, L>,
    bytes: &[u8],
    kind: MessageKind,
    field: Field,
) -> Result<Element<L>> {
    p.element_from_bytes(bytes)
        .map_err(|error| element_error(kind, field, None, error))
}

/// The error of an invalid element of a `kind` message's `field`.
pub(crate) fn element_error(
    kind: MessageKind,
    field: Field,
    index: Option<u64>,
    error: crypt3d_core::Error,
) -> Error {
    Error::Message(MessageError::new(
        kind,
        Problem::Element {
            field,
            index,
            error,
        },
    ))
}

/// Writes an element into a byte slot of a message buffer.
pub(crate) fn put<const L: usize>(e: &Element<L>, out: &mut [u8]) -> Result<()> {
    e.write_bytes(out).map_err(Error::Crypto)
}
