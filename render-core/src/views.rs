//! What each party holds, as images (the paper's Figure 5).

use crypt3d_format::VolumeView;

use crate::{Image, PermutationSeed, messages::EncryptedImage, permutation};

/// What the public cloud holds: one z-slice of the stored volume, each
/// voxel shown by the first byte of its colour ciphertext (grey). Looks
/// like noise, which is the point. `None` if `z` is outside the volume.
pub fn public_view(volume: &VolumeView<'_>, z: u32) -> Option<Image> {
    let [nx, ny, nz] = volume.header().dims;
    if z >= nz {
        return None;
    }
    let mut img = Image::new(nx, ny);
    for y in 0..ny {
        for x in 0..nx {
            let rec = volume
                .record_at(u64::from(x), u64::from(y), u64::from(z))
                .ok()?;
            // Little-endian: the last byte of the element is its most
            // significant, the first its least: either looks random.
            let g = rec[0];
            img.pixels[(y * nx + x) as usize] = [g, g, g, 255];
        }
    }
    Some(img)
}

/// Opacity of one pixel from its remaining transmittance, as grey.
fn alpha_grey(t: u64, f: u32) -> u8 {
    let full = 1u128 << f;
    let covered = full.saturating_sub(u128::from(t));
    ((covered * 255 + (full >> 1)) >> f).min(255) as u8
}

/// What the private cloud holds in plaintext: each ray's composited
/// opacity, in the permuted order it received the rays (no positions).
pub fn private_view(img: &EncryptedImage) -> Image {
    let mut out = Image::new(img.header().width(), img.header().height());
    for (p, t) in out.pixels.iter_mut().zip(img.transmittance()) {
        let g = alpha_grey(*t, img.header().fixed().transmittance_bits);
        *p = [g, g, g, 255];
    }
    out
}

/// The same opacities put back in pixel order with the user's seed: what
/// the private cloud would see if it knew the permutation (for comparison).
pub fn private_view_unpermuted(img: &EncryptedImage, seed: &PermutationSeed) -> Image {
    let permuted = private_view(img);
    let perm = permutation(permuted.pixels.len(), seed);
    let mut out = Image::new(img.header().width(), img.header().height());
    for (j, p) in permuted.pixels.iter().enumerate() {
        out.pixels[perm[j] as usize] = *p;
    }
    out
}
