//! Set-up shared by render-core's tests and benches: the phantom, and
//! alice's user-encrypted and the public cloud's stored file of a volume.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::{FixedPoint, KeyStore, ParamsBundle, UserKeyBundle};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Classified, Shading, TransferFunction, classify,
    parties::{encrypt_volume, store_volume},
    shepp_logan,
};
use rand_core::CryptoRng;

/// The classified, shaded Shepp–Logan phantom of side `n`.
pub fn phantom(n: usize) -> Classified {
    classify(
        &shepp_logan(n),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap()
}

/// The user-encrypted file of `v` in `layout`, outsourced by "alice" with
/// `keys` (default fixed point, 64-bit colour slots).
pub fn encrypt_file<const H: usize, const L: usize, const W: usize, R: CryptoRng>(
    v: &Classified,
    params: &ParamsBundle<H, L>,
    keys: &UserKeyBundle<W>,
    layout: Layout,
    rng: &mut R,
) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("user.3dcv");
    encrypt_volume(
        v,
        params,
        keys,
        "alice",
        &[],
        layout,
        &FixedPoint::DEFAULT,
        64,
        &path,
        rng,
        |_, _| {},
    )
    .unwrap();
    std::fs::read(&path).unwrap()
}

/// The public cloud's stored (re-encrypted) file of a user-encrypted one.
pub fn store_file<const H: usize, const L: usize, const W: usize>(
    user_file: &[u8],
    store: &KeyStore<W>,
) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("server.3dcv");
    let uv = VolumeView::parse(user_file, &Limits::DEFAULT).unwrap();
    store_volume::<H, L, W>(&uv, store, &path, |_, _| {}).unwrap();
    std::fs::read(&path).unwrap()
}
