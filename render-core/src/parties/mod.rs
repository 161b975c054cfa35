//! The three parties of the encrypted pipeline (SPEC §3), one type each,
//! each given only what that party may hold, plus the outsourcer's and the
//! public cloud's volume stages.

mod outsourcer;
mod private;
mod public;
mod user;

pub use outsourcer::{encrypt_volume, sample_e1_exponent};
pub use private::{Composited, PrivateCloud, RAY_BATCH};
pub use public::{AccessPolicy, PublicCloud, RENDER_BATCH, store_volume};
pub use user::{ImageUser, PendingRequest};

use crypt3d_core::{Element, Params};

use crate::{Error, Result};

/// Validates an element from message bytes.
pub(crate) fn element<const H: usize, const L: usize>(
    p: &Params<H, L>,
    bytes: &[u8],
    what: &'static str,
) -> Result<Element<L>> {
    p.element_from_bytes(bytes)
        .map_err(|e| Error::Message(format!("{what}: {e}")))
}

/// Writes an element into a byte slot of a message buffer.
pub(crate) fn put<const L: usize>(e: &Element<L>, out: &mut [u8]) -> Result<()> {
    e.write_bytes(out).map_err(Error::Crypto)
}
