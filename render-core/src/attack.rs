//! The shared-e1 leak, demonstrated (SECURITY.md): what the public cloud
//! can recover from a stored volume, and what the private cloud can recover
//! from a partial render, with no key at all.

use crypt3d_core::{
    Element, Packing, Params,
    crypto_bigint::{NonZero, Uint},
};
use crypt3d_format::{Layout, VolumeView, VoxelCiphertexts, decode_record};

use crate::{Error, Result, par};

fn add_mod<const H: usize, const L: usize>(p: &Params<H, L>, a: &Uint<H>, b: &Uint<H>) -> Uint<H> {
    // n is odd and non-zero.
    let n = NonZero::new(*p.n()).unwrap_or(NonZero::<Uint<H>>::ONE);
    a.add_mod(b, &n)
}

/// Recovers V′ (RGBA u8 per voxel, x fastest: the layout of
/// [`crate::Classified::to_raw`]) from a **shared-e1** volume file alone,
/// given the plaintext of one voxel (`known_index`, usually a corner: air,
/// transparent black `[0, 0, 0, 0]`).
///
/// Every voxel's mask is the same, so `D_v = D_known + L(e2_v · e2_known⁻¹)`.
/// A per-voxel-e1 file is refused: each voxel has its own randomness and
/// the masks do not cancel.
pub fn recover_shared<const H: usize, const L: usize>(
    view: &VolumeView<'_>,
    known_index: u64,
    known_rgba: [u8; 4],
) -> Result<Vec<u8>> {
    let h = view.header();
    if h.layout != Layout::SharedE1 {
        return Err(Error::Mismatch(
            "per-voxel-e1 layout: every voxel has its own randomness, so ciphertext quotients reveal nothing",
        ));
    }
    let params = h.params_bundle::<H, L>()?;
    let packing = Packing::new(u32::from(h.slot_bits))?;
    let known = decode_record(h.layout, &params, view.record(known_index)?, known_index)?;
    let (kc, ko) = shared_parts(&known)?;
    let kc_packed: Uint<H> = packing.pack([0, 1, 2].map(|i| u64::from(known_rgba[i])))?;
    let ko_plain = Uint::<H>::from_u64(u64::from(known_rgba[3]));
    let n = view.geometry().voxels as usize;
    let voxels = par::map_indexed(n, |i| -> Result<[u8; 4]> {
        let idx = i as u64;
        let v = decode_record(h.layout, &params, view.record(idx)?, idx)?;
        let (c, o) = shared_parts(&v)?;
        let dc = add_mod(
            &params.colour,
            &kc_packed,
            &params.colour.difference_under_shared_mask(&c, &kc)?,
        );
        let da = add_mod(
            &params.opacity,
            &ko_plain,
            &params.opacity.difference_under_shared_mask(&o, &ko)?,
        );
        let rgb = packing.unpack(&dc)?;
        let a = da.as_words()[0];
        let byte = |x: u64| {
            u8::try_from(x)
                .map_err(|_| Error::Mismatch("recovered value above 255: wrong known voxel?"))
        };
        Ok([byte(rgb[0])?, byte(rgb[1])?, byte(rgb[2])?, byte(a)?])
    });
    let mut out = Vec::with_capacity(n * 4);
    for v in voxels {
        out.extend_from_slice(&v?);
    }
    Ok(out)
}

fn shared_parts<const L: usize>(v: &VoxelCiphertexts<L>) -> Result<(Element<L>, Element<L>)> {
    match v {
        VoxelCiphertexts::Shared { colour, opacity } => Ok((*colour, *opacity)),
        VoxelCiphertexts::PerVoxel { .. } => Err(Error::Mismatch("per-voxel record")),
    }
}

/// The private cloud's view in the shared layout: it decrypts every
/// sample's opacity, and every pre-decrypted colour sample of a request
/// carries the same mask. A sample of opacity 0 has colour 0 (colours are
/// opacity-weighted), so from one such sample anywhere in the render the
/// private cloud recovers **every colour sample exactly**:
/// `C_s = L(e2_s · e2_zero⁻¹)`. Returns, per permuted ray, the packed colour
/// plaintext of each sample; `Err` if no sample has opacity 0 (then only
/// differences leak) or the render is per-voxel.
pub fn private_cloud_colour_samples<const H: usize, const L: usize>(
    pr: &crate::messages::PartialRender,
    opacities: &[Vec<u64>],
) -> Result<Vec<Vec<Uint<H>>>> {
    if pr.head().header().layout() != crate::messages::MessageLayout::SharedE1 {
        return Err(Error::Mismatch(
            "per-voxel-e1 render: samples have independent masks",
        ));
    }
    let pc = Params::<H, L>::from_bytes(&pr.head().params()[0])?;
    let eb = pr.head().element_bytes();
    let per = pr.head().elements_per_sample() * eb;
    let mut rays = Vec::with_capacity(pr.head().ray_lengths().len());
    let mut off = 0usize;
    let mut zero: Option<Element<L>> = None;
    for (r, len) in pr.head().ray_lengths().iter().enumerate() {
        let mut ray = Vec::with_capacity(*len as usize);
        for s in 0..*len as usize {
            let e = pc.element_from_bytes(&pr.samples()[off + s * per..off + s * per + eb])?;
            if zero.is_none() && opacities.get(r).and_then(|o| o.get(s)) == Some(&0) {
                zero = Some(e);
            }
            ray.push(e);
        }
        off += *len as usize * per;
        rays.push(ray);
    }
    let zero = zero.ok_or(Error::Mismatch(
        "no sample of opacity 0: only colour differences leak",
    ))?;
    rays.into_iter()
        .map(|ray| {
            ray.iter()
                .map(|e| Ok(pc.difference_under_shared_mask(e, &zero)?))
                .collect()
        })
        .collect()
}

/// What the private cloud holds of one render in plaintext, in either
/// layout: per ray, the opacity `A_s` of each sample front to back (what
/// [`crate::parties::PrivateCloud::decrypt_opacities`] gives it), here
/// computed from V′ directly and listed in **pixel** order, so that a
/// reconstruction from them can be scored against the true positions.
pub fn opacity_profiles(
    v: &crate::Classified,
    view: &crate::View,
    fixed: &crypt3d_core::FixedPoint,
) -> Result<Vec<Vec<u64>>> {
    view.validate()?;
    let grid = crate::sampling::Grid::new(v.dims, v.spacing)?.with_orientation(v.orientation);
    let off = grid.corner_offsets();
    Ok(par::map_indexed(view.pixels(), |i| {
        let (px, py) = crate::render::pixel_xy(view, i);
        crate::sampling::ray_samples(view, &grid, px, py, fixed.weight_bits, fixed.max_samples)
            .iter()
            .map(|s| {
                let w = crate::sampling::corner_weights(s.t, fixed.weight_bits);
                w.iter()
                    .zip(off)
                    .map(|(wk, o)| wk * u64::from(v.voxels[s.base + o][3]))
                    .sum()
            })
            .collect()
    }))
}

/// How far a simple reconstruction of pixel positions gets from opacity
/// profiles alone ([`profile_chaining`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainingReport {
    /// Rays of the render.
    pub rays: usize,
    /// Rays with at least one sample of non-zero opacity (the rest are
    /// indistinguishable background).
    pub informative: usize,
    /// Informative rays whose most similar other ray is one of their eight
    /// neighbours in the image.
    pub nearest_is_neighbour: usize,
    /// What a guess would score: the chance that a random other informative
    /// ray is a neighbour (about 8 / informative).
    pub chance: f64,
}

impl ChainingReport {
    /// `nearest_is_neighbour / informative`.
    pub fn recovered(&self) -> f64 {
        if self.informative == 0 {
            0.0
        } else {
            self.nearest_is_neighbour as f64 / self.informative as f64
        }
    }
}

/// The private cloud's simplest position attack: for each ray, the other
/// ray with the most similar opacity profile (equal-length profiles
/// compared by L1 distance, a length difference counted as missing samples
/// of opacity 0). Neighbouring rays cross nearly the same voxels, so a
/// nearest neighbour that is a true image neighbour lets the cloud chain
/// rays into patches of the image without the permutation seed.
/// `profiles` are in pixel order (as [`opacity_profiles`] gives them);
/// the permutation does not change the result, only the labels.
/// Variable time: the profiles are the private cloud's own plaintext.
pub fn profile_chaining(profiles: &[Vec<u64>], width: usize) -> ChainingReport {
    let informative: Vec<usize> = (0..profiles.len())
        .filter(|i| profiles[*i].iter().any(|a| *a > 0))
        .collect();
    let dist = |a: &[u64], b: &[u64]| -> u128 {
        let n = a.len().max(b.len());
        (0..n)
            .map(|k| {
                let x = a.get(k).copied().unwrap_or(0);
                let y = b.get(k).copied().unwrap_or(0);
                u128::from(x.abs_diff(y))
            })
            .sum()
    };
    let hits = par::map_indexed(informative.len(), |ii| {
        let i = informative[ii];
        let mut best: Option<(u128, usize)> = None;
        for &j in &informative {
            if j == i {
                continue;
            }
            let d = dist(&profiles[i], &profiles[j]);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, j));
            }
        }
        best.is_some_and(|(_, j)| {
            let w = width.max(1);
            let (xi, yi, xj, yj) = (i % w, i / w, j % w, j / w);
            xi.abs_diff(xj) <= 1 && yi.abs_diff(yj) <= 1
        })
    });
    let nearest_is_neighbour = hits.iter().filter(|h| **h).count();
    let k = informative.len();
    ChainingReport {
        rays: profiles.len(),
        informative: k,
        nearest_is_neighbour,
        chance: if k > 1 {
            (8.0f64).min((k - 1) as f64) / (k - 1) as f64
        } else {
            0.0
        },
    }
}
