//! Volume Outsourcer: encrypts V′ with the owner's encryption keys (no
//! secret share needed) into a user-encrypted volume file.

use std::path::Path;

use crypt3d_core::FixedPoint;
use crypt3d_format::Layout;
use crypt3d_render::{Classified, messages::SLOT_BITS, parties::encrypt_volume};

use crate::{Result, Rng, fsio::Staged, user::UserDir};

/// `pack`: encrypts `v` for owner `user` (whose key file must name it) and
/// writes the volume file `out` atomically. `progress(done, total)` counts
/// voxels.
#[allow(clippy::too_many_arguments)]
pub fn pack<const H: usize, const L: usize, const W: usize>(
    v: &Classified,
    user_dir: &UserDir,
    user: &str,
    layout: Layout,
    metadata: &[(String, String)],
    out: &Path,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    let (params, keys) = user_dir.load::<H, L, W>(user)?;
    let staged = Staged::new(out)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty())
        && std::fs::symlink_metadata(dir).is_err()
    {
        crate::fsio::ensure_private_dir(dir)?;
    }
    encrypt_volume(
        v,
        &params,
        keys.encryption(),
        user,
        metadata,
        layout,
        &FixedPoint::DEFAULT,
        SLOT_BITS,
        &staged.staging,
        rng,
        progress,
    )?;
    staged.commit(out)
}
