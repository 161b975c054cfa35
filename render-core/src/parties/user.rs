//! Image User: asks for a view, decrypts the final colours, un-permutes.

use crypt3d_core::{Element, EnrolmentId, Fingerprint, Packing, Params, UserKey};
use rand_core::CryptoRng;

use super::element;
use crate::{
    Error, Image, Result, SealPublicKey, View, finish_pixel,
    messages::{
        ColourPredecryption, EncryptedImage, Field, MessageKind, MessageLayout, RenderRequest,
    },
    permutation::{PermutationSeed, permutation},
};

/// The message the user decrypts (for error reports).
const KIND: MessageKind = MessageKind::EncryptedImage;

/// An image user: id and colour user-side key. It holds no opacity key:
/// the only one in use is the opacity master secret at the private cloud
/// (with it, a user could decrypt every opacity sample of its partial
/// renders, V′ along every ray); the request names the opacity params by
/// fingerprint only.
#[derive(Debug)]
pub struct ImageUser<'k, const W: usize> {
    id: String,
    colour: &'k UserKey<W>,
    opacity_params: Fingerprint,
    enrolment: EnrolmentId,
    seal: Option<SealPublicKey>,
}

/// What the user keeps between sending a request and decrypting its image.
#[derive(Debug)]
pub struct PendingRequest {
    /// The request id.
    pub request_id: [u8; 16],
    /// The permutation seed (secret from the private cloud).
    pub seed: PermutationSeed,
    /// The view asked for.
    pub view: View,
    /// [`RenderRequest::digest`] of the request sent.
    pub request_digest: [u8; 32],
}

impl<'k, const W: usize> ImageUser<'k, W> {
    /// A user with its colour key, the fingerprint of the opacity params
    /// its enrolment belongs to and the enrolment's id (both from the
    /// user's key file; the KMA's [`crypt3d_core::ServerKeyBundle::enrolment_id`]).
    /// Making requests also needs the public cloud's seal key
    /// ([`ImageUser::with_seal_key`]).
    pub fn new(
        id: &str,
        colour: &'k UserKey<W>,
        opacity_params: Fingerprint,
        enrolment: EnrolmentId,
    ) -> Self {
        Self {
            id: id.into(),
            colour,
            opacity_params,
            enrolment,
            seal: None,
        }
    }

    /// The same user with the public cloud's seal key (from the KMA, in the
    /// user's directory), which its requests' permutation seeds are sealed
    /// to, so that nobody else (the private cloud above all) reads them.
    pub fn with_seal_key(mut self, key: SealPublicKey) -> Self {
        self.seal = Some(key);
        self
    }

    /// A render request with a fresh permutation seed and request id, the
    /// colour pre-decrypted per sample (the 3DCrypt paper's pipeline).
    pub fn request<R: CryptoRng + ?Sized>(
        &self,
        view: View,
        rng: &mut R,
    ) -> Result<(RenderRequest, PendingRequest)> {
        self.request_with(view, ColourPredecryption::PerSample, rng)
    }

    /// [`ImageUser::request`] choosing where the colour is pre-decrypted
    /// ([`ColourPredecryption::PerPixel`] needs a per-voxel-layout volume).
    pub fn request_with<R: CryptoRng + ?Sized>(
        &self,
        view: View,
        colour_predecryption: ColourPredecryption,
        rng: &mut R,
    ) -> Result<(RenderRequest, PendingRequest)> {
        view.validate()?;
        let seal = self.seal.ok_or(Error::NoSealKey)?;
        let seed = PermutationSeed::random(rng);
        let mut request_id = [0u8; 16];
        rng.fill_bytes(&mut request_id);
        let fingerprints: [Fingerprint; 2] = [self.colour.fingerprint(), self.opacity_params];
        let req = RenderRequest::new(
            &self.id,
            request_id,
            view,
            &seed,
            &seal,
            fingerprints,
            self.enrolment,
            colour_predecryption,
            rng,
        )?;
        let request_digest = req.digest()?;
        Ok((
            req,
            PendingRequest {
                request_id,
                seed,
                view,
                request_digest,
            },
        ))
    }

    /// Decrypts the final colours, unpacks the slots, composites over the
    /// background with the remaining transmittance, and undoes the
    /// permutation: [`ImageUser::check_answer`],
    /// [`ImageUser::decrypt_pixels`] of every pixel, then
    /// [`PendingRequest::assemble`].
    pub fn decrypt<const H: usize, const L: usize>(
        &self,
        img: &EncryptedImage,
        pending: &PendingRequest,
        background: [u8; 3],
    ) -> Result<Image> {
        self.check_answer::<H, L>(img, pending)?;
        let n = img.transmittance().len();
        let pixels = self.decrypt_pixels::<H, L>(img, 0..n, background)?;
        pending.assemble(pixels)
    }

    /// The pixels `range` of `img` in the image's (permuted) order,
    /// decrypted, unpacked and composited over `background`: what
    /// [`ImageUser::decrypt`] computes for them, so that workers may each
    /// decrypt a part (the browser's Web Workers) and
    /// [`PendingRequest::assemble`] put the parts in place. Checks what needs no request:
    /// the image is this user's, whole, at the keys' size and under this
    /// user's colour params; the range lies within the image. The caller
    /// checks the answer against its request ([`ImageUser::check_answer`])
    /// before showing anything.
    pub fn decrypt_pixels<const H: usize, const L: usize>(
        &self,
        img: &EncryptedImage,
        range: core::ops::Range<usize>,
        background: [u8; 3],
    ) -> Result<Vec<[u8; 4]>> {
        let pc = self.check_image::<H, L>(img)?;
        let head = img.header();
        let fixed = head.fixed();
        let packing =
            Packing::for_pipeline(&fixed, head.slot_bits(), Params::<H, L>::MODULUS_BITS)?;
        let n = img.transmittance().len();
        if range.start > range.end || range.end > n {
            return Err(Error::Mismatch("a pixel range outside the image"));
        }
        // Shared layout: every pixel's e1-part is sample_e1^K for its public
        // weight sum K, so one table of powers of the decryption factor
        // serves the range (one product per non-zero window of K per
        // pixel), its window sized to the range's pixels and largest K.
        let shared = match head.layout() {
            MessageLayout::SharedE1 => {
                // Each K is public and within 2^f · max_samples (checked
                // when the image was decoded).
                let sums = &img.weight_sums()[range.clone()];
                let top = sums.iter().copied().max().unwrap_or(0);
                let uses = sums.iter().filter(|&&k| k != 0).count();
                let e1 = element(&pc, img.sample_e1(), KIND, Field::SampleE1)?;
                let kbits = 64 - top.leading_zeros();
                Some(
                    pc.decryption_factor(&e1, self.colour)?
                        .window_table_for(kbits, uses),
                )
            }
            MessageLayout::PerVoxelE1 => None,
        };
        let pb = img.pixel_bytes();
        let pixel = |j: usize| &img.pixels()[j * pb..(j + 1) * pb];
        let finish = |j: usize, p: &crypt3d_core::crypto_bigint::Uint<H>| -> Result<[u8; 4]> {
            let slots = packing.unpack(p)?;
            Ok(finish_pixel(
                slots.map(u128::from),
                img.transmittance()[j],
                &fixed,
                background,
            ))
        };
        let start = range.start;
        let decrypted: Vec<Result<[u8; 4]>> = match &shared {
            Some(table) => crate::par::map_indexed(range.len(), |i| -> Result<[u8; 4]> {
                let j = start + i;
                // Range-checked only: a non-unit pixel fails decryption
                // itself (no gcd per pixel).
                let e2 = pc
                    .candidate_from_bytes(pixel(j))
                    .map_err(|e| super::element_error(KIND, Field::Pixel, None, e))?;
                finish(
                    j,
                    &table.decrypt_candidate_vartime(&pc, img.weight_sums()[j], &e2)?,
                )
            }),
            None => self.per_voxel_pixels(&pc, img, range, &finish),
        };
        decrypted.into_iter().collect()
    }

    /// The checks before any decryption: [`ImageUser::decrypt_pixels`]'
    /// (the image is this user's, whole, at the keys' modulus size and
    /// under this user's colour params), and that it answers `pending`
    /// (id and digest) at the request's size.
    pub fn check_answer<const H: usize, const L: usize>(
        &self,
        img: &EncryptedImage,
        pending: &PendingRequest,
    ) -> Result<()> {
        self.check_image::<H, L>(img)?;
        let head = img.header();
        if head.request_id() != pending.request_id {
            return Err(Error::Mismatch("the image answers another request"));
        }
        if head.request_digest() != pending.request_digest {
            return Err(Error::Mismatch(
                "the image answers an altered request (its seed or view differs from the one \
                 sent): refused rather than decrypted to a scrambled image",
            ));
        }
        if head.width() != pending.view.width || head.height() != pending.view.height {
            return Err(Error::Mismatch("the image size differs from the request"));
        }
        Ok(())
    }

    /// The image is this user's, whole (its pixels not detached), at the
    /// keys' modulus size and under this user's colour params (returned).
    fn check_image<const H: usize, const L: usize>(
        &self,
        img: &EncryptedImage,
    ) -> Result<Params<H, L>> {
        let head = img.header();
        if head.user() != self.id {
            return Err(Error::Mismatch("the image was rendered for another user"));
        }
        if img.pixels_detached() {
            return Err(Error::PixelsDetached);
        }
        if head.modulus_bits() != Params::<H, L>::MODULUS_BITS {
            return Err(Error::Mismatch(
                "the image's modulus size differs from the keys'",
            ));
        }
        let pc = Params::<H, L>::from_bytes(img.colour_params())?;
        if self.colour.fingerprint() != pc.fingerprint() {
            return Err(Error::Mismatch(
                "the colour key does not belong to this image",
            ));
        }
        Ok(pc)
    }

    /// The per-voxel layout's pixels `pixels`: each needs its own power of its e1
    /// by the key; groups of eight pixels share one call, which runs the
    /// eight powers at once where the CPU can. `finish(j, plain)` unpacks
    /// and composites pixel `j`.
    fn per_voxel_pixels<const H: usize, const L: usize>(
        &self,
        pc: &Params<H, L>,
        img: &EncryptedImage,
        pixels: core::ops::Range<usize>,
        finish: &(impl Fn(usize, &crypt3d_core::crypto_bigint::Uint<H>) -> Result<[u8; 4]> + Sync),
    ) -> Vec<Result<[u8; 4]>> {
        const GROUP: usize = 8;
        let (pb, eb) = (img.pixel_bytes(), Params::<H, L>::ELEMENT_BYTES);
        let pixel = |j: usize| &img.pixels()[j * pb..(j + 1) * pb];
        let one = crypt3d_core::Candidate::from(Element::ONE);
        let (start, end) = (pixels.start, pixels.end);
        let groups = crate::par::map_indexed((end - start).div_ceil(GROUP), |g| {
            let range = start + g * GROUP..end.min(start + (g + 1) * GROUP);
            // Range-checked only: decryption itself fails on a
            // non-unit. A ray without samples composites to the
            // empty product (1, 1), the encryption of 0 that the
            // homomorphism gives anyone (c^0): it involves no key.
            // Every other e1 ≡ ±1 (mod n) is refused by decryption.
            let parsed: Vec<Result<Option<_>>> = range
                .clone()
                .map(|j| {
                    let bytes = pixel(j);
                    let cand = |b: &[u8]| {
                        pc.candidate_from_bytes(b)
                            .map_err(|e| super::element_error(KIND, Field::Pixel, None, e))
                    };
                    let (e1, e2) = (cand(&bytes[..eb])?, cand(&bytes[eb..])?);
                    Ok((e1 != one || e2 != one).then_some((e1, e2)))
                })
                .collect();
            let todo: Vec<_> = parsed
                .iter()
                .filter_map(|p| p.as_ref().ok().copied().flatten())
                .collect();
            let mut plain = pc.decrypt_candidates_many(&todo, self.colour).into_iter();
            range
                .zip(parsed)
                .map(|(j, p)| -> Result<[u8; 4]> {
                    let d = match p? {
                        None => crypt3d_core::crypto_bigint::Uint::ZERO,
                        Some(_) => plain
                            .next()
                            .ok_or(Error::Mismatch("a pixel without its decryption"))??,
                    };
                    finish(j, &d)
                })
                .collect::<Vec<_>>()
        });
        groups.into_iter().flatten().collect()
    }
}

impl PendingRequest {
    /// The image this request asked for from its pixels in the image's
    /// (permuted) order, every one ([`ImageUser::decrypt_pixels`] of the
    /// whole image, or its parts concatenated in order): the permutation
    /// undone.
    pub fn assemble(&self, pixels: Vec<[u8; 4]>) -> Result<Image> {
        let pending = self;
        let (w, h) = (pending.view.width, pending.view.height);
        let n = w as usize * h as usize;
        if pixels.len() != n {
            return Err(Error::Mismatch(
                "the decrypted pixels are not those of the requested image",
            ));
        }
        let perm = permutation(n, &pending.seed);
        let mut out = Image::new(w, h);
        for (j, px) in pixels.into_iter().enumerate() {
            out.pixels[perm[j] as usize] = px;
        }
        Ok(out)
    }
}
