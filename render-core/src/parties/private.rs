//! Private Cloud Server: decrypts sample opacities with the user's opacity
//! key and composites the encrypted colours along each (permuted) ray.

use std::collections::BTreeMap;

use crypt3d_core::{Candidate, Ciphertext, Params, UserKey, crypto_bigint::Uint};

use super::element;
use crate::{
    Compositor, Error, Result,
    messages::{EncryptedImage, MessageLayout, PartialRender},
    par,
};

/// The opacity user-side keys the KMA gave the private cloud, by user.
#[derive(Debug, Clone, Default)]
pub struct PrivateCloud<const W: usize> {
    keys: BTreeMap<String, UserKey<W>>,
}

/// Converts a decrypted opacity sample to `u64`, refusing values above `M`.
fn opacity_value<const H: usize>(a: &Uint<H>, max: u64) -> Result<u64> {
    let words = a.as_words();
    if words.iter().skip(1).any(|w| *w != 0) || words[0] > max {
        return Err(Error::Message(
            "partial render: opacity sample out of range".into(),
        ));
    }
    Ok(words[0])
}

impl<const W: usize> PrivateCloud<W> {
    /// A private cloud holding no keys.
    pub fn new() -> Self {
        Self {
            keys: BTreeMap::new(),
        }
    }

    /// Stores `user`'s opacity user-side key (replacing any previous one).
    pub fn insert(&mut self, user: &str, opacity_key: UserKey<W>) {
        self.keys.insert(user.into(), opacity_key);
    }

    /// Deletes `user`'s opacity key (revocation at the private cloud).
    pub fn remove(&mut self, user: &str) -> bool {
        self.keys.remove(user).is_some()
    }

    /// Whether the cloud holds a key for `user`.
    pub fn has(&self, user: &str) -> bool {
        self.keys.contains_key(user)
    }

    /// The stored keys, for persistence.
    pub fn keys(&self) -> impl Iterator<Item = (&str, &UserKey<W>)> {
        self.keys.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// What the private cloud learns in plaintext: every sample's opacity
    /// `A_s ∈ [0, 255·2^{3q}]`, per permuted ray (SPEC §4).
    pub fn decrypt_opacities<const H: usize, const L: usize>(
        &self,
        pr: &PartialRender,
    ) -> Result<Vec<Vec<u64>>> {
        let key = self.keys.get(&pr.user).ok_or_else(|| Error::NoOpacityKey {
            user: pr.user.clone(),
        })?;
        let po = Params::<H, L>::from_bytes(&pr.params[1])?;
        if key.fingerprint() != po.fingerprint() {
            return Err(Error::Mismatch(
                "the opacity key does not belong to this render's volume",
            ));
        }
        let m = 255u64 << (3 * pr.fixed.weight_bits);
        let eb = pr.element_bytes();
        let per = pr.elements_per_sample() * eb;
        let dec = match pr.layout {
            MessageLayout::SharedE1 => Some(
                po.decryption_factor(&element(&po, &pr.sample_e1[1], "opacity sample e1")?, key)?,
            ),
            MessageLayout::PerVoxelE1 => None,
        };
        let mut out = Vec::with_capacity(pr.ray_lengths.len());
        let mut off = 0usize;
        for len in &pr.ray_lengths {
            let mut ray = Vec::with_capacity(*len as usize);
            for s in pr.samples[off..off + *len as usize * per].chunks_exact(per) {
                let a = match &dec {
                    Some(f) => {
                        po.decrypt_with_factor(&element(&po, &s[eb..2 * eb], "sample")?, f)?
                    }
                    None => po.decrypt(
                        &Ciphertext::new(
                            element(&po, &s[2 * eb..3 * eb], "sample")?,
                            element(&po, &s[3 * eb..], "sample")?,
                        ),
                        key,
                    )?,
                };
                ray.push(opacity_value(&a, m)?);
            }
            off += *len as usize * per;
            out.push(ray);
        }
        Ok(out)
    }

    /// Composition: decrypt each sample's opacity, composite front to back
    /// in exact integers, and combine the encrypted colours with the
    /// compositing weights `Π_s E(C_s)^{T_s}`.
    pub fn finish<const H: usize, const L: usize>(
        &self,
        pr: &PartialRender,
    ) -> Result<EncryptedImage> {
        let key = self.keys.get(&pr.user).ok_or_else(|| Error::NoOpacityKey {
            user: pr.user.clone(),
        })?;
        if pr.modulus_bits != Params::<H, L>::MODULUS_BITS {
            return Err(Error::Mismatch(
                "partial render modulus size differs from the keys'",
            ));
        }
        let pc = Params::<H, L>::from_bytes(&pr.params[0])?;
        let po = Params::<H, L>::from_bytes(&pr.params[1])?;
        if key.fingerprint() != po.fingerprint() {
            return Err(Error::Mismatch(
                "the opacity key does not belong to this render's volume",
            ));
        }
        let fixed = pr.fixed;
        let m = 255u64 << (3 * fixed.weight_bits);
        let eb = pr.element_bytes();
        let per = pr.elements_per_sample() * eb;
        let shared = match pr.layout {
            MessageLayout::SharedE1 => {
                let e1o = element(&po, &pr.sample_e1[1], "opacity sample e1")?;
                element(&pc, &pr.sample_e1[0], "colour sample e1")?;
                Some(po.decryption_factor(&e1o, key)?)
            }
            MessageLayout::PerVoxelE1 => None,
        };
        let mut starts = Vec::with_capacity(pr.ray_lengths.len());
        let mut acc = 0usize;
        for l in &pr.ray_lengths {
            starts.push(acc);
            acc += *l as usize * per;
        }
        let pixel_bytes = match pr.layout {
            MessageLayout::SharedE1 => eb,
            MessageLayout::PerVoxelE1 => 2 * eb,
        };
        let results = par::map_indexed(pr.ray_lengths.len(), |r| -> Result<(Vec<u8>, u64, u64)> {
            let n = pr.ray_lengths[r] as usize;
            let bytes = &pr.samples[starts[r]..starts[r] + n * per];
            let mut comp = Compositor::new(&fixed);
            let mut e2_terms: Vec<(Candidate<L>, u64)> = Vec::new();
            let mut e1_terms: Vec<(Candidate<L>, u64)> = Vec::new();
            let mut k = 0u64;
            let bad = |e: crypt3d_core::Error| Error::Message(format!("sample: {e}"));
            for s in bytes.chunks_exact(per) {
                if comp.is_opaque() {
                    break;
                }
                let el =
                    |i: usize, p: &Params<H, L>| element(p, &s[i * eb..(i + 1) * eb], "sample");
                let cand = |i: usize, p: &Params<H, L>| {
                    p.candidate_from_bytes(&s[i * eb..(i + 1) * eb])
                        .map_err(bad)
                };
                let (a, colour) = match &shared {
                    Some(dec) => {
                        // Shared layout: candidates only. A non-unit opacity
                        // cannot decrypt (the opaque decryption error), and
                        // the colour product is unit-checked once per ray.
                        let a = po.decrypt_candidate_with_factor(&cand(1, &po)?, dec)?;
                        (a, (None, cand(0, &pc)?))
                    }
                    None => {
                        let co = Ciphertext::new(el(2, &po)?, el(3, &po)?);
                        let a = po.decrypt(&co, key)?;
                        (a, (Some(el(0, &pc)?.into()), el(1, &pc)?.into()))
                    }
                };
                let w = comp.absorb(opacity_value(&a, m)?);
                if w > 0 {
                    e2_terms.push((colour.1, w));
                    if let Some(e1) = colour.0 {
                        e1_terms.push((e1, w));
                    }
                    k += w;
                }
            }
            // The weights T_s are the private cloud's own plaintext values,
            // so the variable-time product reveals nothing it does not know.
            // Every colour sample with a non-zero weight is a factor of the
            // product, so one unit check of the product covers them all.
            let prod = |t: &[(Candidate<L>, u64)]| -> Result<Candidate<L>> {
                let c = pc.multi_pow_candidates_vartime(t);
                pc.confirm_units_slice(&[c]).map_err(bad)?;
                Ok(c)
            };
            let mut px = vec![0u8; pixel_bytes];
            match pr.layout {
                MessageLayout::SharedE1 => prod(&e2_terms)?.write_bytes(&mut px)?,
                MessageLayout::PerVoxelE1 => {
                    prod(&e1_terms)?.write_bytes(&mut px[..eb])?;
                    prod(&e2_terms)?.write_bytes(&mut px[eb..])?;
                }
            }
            Ok((px, k, comp.transmittance()))
        });
        let n = results.len();
        let mut pixels = Vec::with_capacity(n * pixel_bytes);
        let mut weight_sums = Vec::new();
        let mut transmittance = Vec::with_capacity(n);
        for r in results {
            let (px, k, t) = r?;
            pixels.extend_from_slice(&px);
            if shared.is_some() {
                weight_sums.push(k);
            }
            transmittance.push(t);
        }
        Ok(EncryptedImage {
            user: pr.user.clone(),
            request_id: pr.request_id,
            modulus_bits: pr.modulus_bits,
            layout: pr.layout,
            fixed,
            colour_params: pr.params[0].clone(),
            sample_e1: pr.sample_e1[0].clone(),
            width: pr.width,
            height: pr.height,
            pixels,
            weight_sums,
            transmittance,
        })
    }
}
