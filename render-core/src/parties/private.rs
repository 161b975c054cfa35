//! Private Cloud Server: decrypts sample opacities with the opacity
//! instance's key (or its trapdoor) and composites the encrypted colours
//! along each (permuted) ray.

use std::{
    any::Any,
    collections::{BTreeMap, BTreeSet},
    io::Read,
    sync::Arc,
};

use crypt3d_core::{
    Candidate, Ciphertext, Fingerprint, MasterPublicKey, Params, Rerandomizer, Trapdoor, UserKey,
    crypto_bigint::Uint,
};
use rand_chacha::ChaCha20Rng;
use rand_core::{CryptoRng, SeedableRng};

use super::element;
use crate::{
    Compositor, Error, Result,
    messages::{
        ColourPredecryption, EncryptedImage, Field, MessageKind, MessageLayout, PartialRender,
        PartialRenderHead, PartialRenderReader, PixelPredecryptionRequest, Problem, bad, wire,
    },
    par,
};

/// The users the private cloud serves, the opacity instances' decryption
/// keys the KMA gave it (the opacity master secret, so that partial renders
/// carry opacity still under the master key and the public cloud does no
/// per-sample opacity work; SECURITY.md), and the colour instances' master
/// public keys (for per-pixel colour pre-decryption), both by params
/// fingerprint. With an opacity instance's [`Trapdoor`] (the factors of its
/// `n`, from a KMA that kept them) it decrypts opacity by CRT from `e2`
/// alone, about four times faster than with the key.
#[derive(Debug, Clone, Default)]
pub struct PrivateCloud<const W: usize> {
    users: BTreeSet<String>,
    opacity: BTreeMap<Fingerprint, UserKey<W>>,
    trapdoors: BTreeMap<Fingerprint, StoredTrapdoor>,
    colour_public: BTreeMap<Fingerprint, (Vec<u8>, crypt3d_core::Profile)>,
    limits: crate::RenderLimits,
}

/// A [`Trapdoor`] of any modulus size (the cloud's type is generic in the
/// key width only), shared by clones; it zeroizes when the last goes.
#[derive(Clone)]
struct StoredTrapdoor(Arc<dyn Any + Send + Sync>);

impl core::fmt::Debug for StoredTrapdoor {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Trapdoor(<redacted>)")
    }
}

/// The opacity instance's key for one render and, if the cloud holds it,
/// its trapdoor (checked against the render's params).
struct OpacityDecryption<'k, const H: usize, const W: usize> {
    /// The decryption key: the shared layout's factor, and the per-voxel
    /// layout's decryption without a trapdoor (from `(e1, e2)`).
    key: &'k UserKey<W>,
    /// The factors of `n`: the per-voxel layout's decryption from `e2`
    /// alone.
    trapdoor: Option<&'k Trapdoor<H>>,
    /// The largest opacity, `M = 255·2^{3q}`: with the trapdoor, what lets
    /// one prime's half of the CRT decryption do
    /// ([`Params::decrypt_bounded_with_trapdoor`]).
    max: u64,
}

/// A trapdoor's bounded decryption's refusals as the key's path words
/// them: a value above `M` is an out-of-range opacity.
fn bounded_error(e: crypt3d_core::Error) -> Error {
    match e {
        crypt3d_core::Error::PlaintextAboveBound => {
            Error::Message(crate::messages::MessageError::new(
                MessageKind::PartialRender,
                Problem::OutOfRange(Field::Opacity),
            ))
        }
        e => Error::from(e),
    }
}

impl<const H: usize, const W: usize> OpacityDecryption<'_, H, W> {
    /// The opacity of a per-voxel sample whose opacity ciphertext is
    /// `e1 ‖ e2` in `bytes`.
    fn decrypt<const L: usize>(&self, po: &Params<H, L>, bytes: &[u8]) -> Result<Uint<H>> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let (e1, e2) = bytes.split_at(eb);
        Ok(match self.trapdoor {
            None => po.decrypt(
                &Ciphertext::new(
                    element(po, e1, MessageKind::PartialRender, Field::Sample)?,
                    element(po, e2, MessageKind::PartialRender, Field::Sample)?,
                ),
                self.key,
            )?,
            Some(t) => {
                let cand = |b: &[u8]| {
                    po.candidate_from_bytes(b).map_err(|e| {
                        super::element_error(MessageKind::PartialRender, Field::Sample, None, e)
                    })
                };
                // e1 goes unused, but must still be an encoding below n².
                cand(e1)?;
                Uint::from_u64(
                    po.decrypt_bounded_with_trapdoor(&cand(e2)?, t, self.max)
                        .map_err(bounded_error)?,
                )
            }
        })
    }
}

impl<const H: usize, const W: usize> OpacityDecryption<'_, H, W> {
    /// [`OpacityDecryption::decrypt`] of many samples' opacity ciphertexts
    /// (each `e1 ‖ e2`): the same results, in order, with the powers of
    /// every well-formed one computed together (eight at a time on CPUs
    /// with AVX-512 IFMA: [`Params::decrypt_with_trapdoor_many`],
    /// [`Params::decrypt_candidates_many`]).
    fn decrypt_many<const L: usize>(
        &self,
        po: &Params<H, L>,
        samples: &[&[u8]],
    ) -> Vec<Result<Uint<H>>> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let sample_error =
            |e| super::element_error(MessageKind::PartialRender, Field::Sample, None, e);
        // Each sample's ciphertext as the one-by-one path reads it (the
        // same checks, the same errors), then the well-formed ones at once.
        let parsed: Vec<Result<(Candidate<L>, Candidate<L>)>> = samples
            .iter()
            .map(|bytes| {
                let (e1, e2) = bytes.split_at(eb);
                match self.trapdoor {
                    None => Ok((
                        element(po, e1, MessageKind::PartialRender, Field::Sample)?.into(),
                        element(po, e2, MessageKind::PartialRender, Field::Sample)?.into(),
                    )),
                    Some(_) => {
                        let e1 = po.candidate_from_bytes(e1).map_err(sample_error)?;
                        Ok((e1, po.candidate_from_bytes(e2).map_err(sample_error)?))
                    }
                }
            })
            .collect();
        let good: Vec<(Candidate<L>, Candidate<L>)> = parsed
            .iter()
            .filter_map(|c| c.as_ref().ok().copied())
            .collect();
        let plain: Vec<Result<Uint<H>>> = match self.trapdoor {
            None => po
                .decrypt_candidates_many(&good, self.key)
                .into_iter()
                .map(|r| r.map_err(Error::from))
                .collect(),
            Some(t) => {
                let e2s: Vec<Candidate<L>> = good.iter().map(|(_, e2)| *e2).collect();
                po.decrypt_bounded_with_trapdoor_many(&e2s, t, self.max)
                    .into_iter()
                    .map(|r| r.map(Uint::from_u64).map_err(bounded_error))
                    .collect()
            }
        };
        let mut plain = plain.into_iter();
        parsed
            .into_iter()
            .map(|c| {
                c?;
                plain
                    .next()
                    .unwrap_or(Err(Error::from(crypt3d_core::Error::Decryption)))
            })
            .collect()
    }
}

/// What compositing produces: the image for the user and, with per-pixel
/// colour pre-decryption, the pixels for the public cloud (the image then
/// goes without them).
#[derive(Debug, Clone, PartialEq)]
pub struct Composited {
    /// Private cloud → image user.
    pub image: EncryptedImage,
    /// Private cloud → public cloud, with [`ColourPredecryption::PerPixel`].
    pub predecryption: Option<PixelPredecryptionRequest>,
}

/// Converts a decrypted opacity sample to `u64`, refusing values above `M`.
fn opacity_value<const H: usize>(a: &Uint<H>, max: u64) -> Result<u64> {
    let words = a.as_words();
    if words.iter().skip(1).any(|w| *w != 0) || words[0] > max {
        return bad(
            MessageKind::PartialRender,
            Problem::OutOfRange(Field::Opacity),
        );
    }
    Ok(words[0])
}

impl<const W: usize> PrivateCloud<W> {
    /// A private cloud holding no keys.
    pub fn new() -> Self {
        Self {
            users: BTreeSet::new(),
            opacity: BTreeMap::new(),
            trapdoors: BTreeMap::new(),
            colour_public: BTreeMap::new(),
            limits: crate::RenderLimits::DEFAULT,
        }
    }

    /// The same cloud with other bounds on one partial render.
    pub fn with_limits(mut self, limits: crate::RenderLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Stores a colour instance's master public key `h = g^x`, received
    /// from the KMA (never from a partial render: an `h` whose exponent the
    /// public cloud knows would let it undo the re-randomisation).
    pub fn insert_colour_public_key<const L: usize>(&mut self, key: &MasterPublicKey<L>) {
        self.colour_public
            .insert(key.fingerprint(), (key.element().to_bytes(), key.profile()));
    }

    /// Serves `user`, with the opacity instance's decryption key
    /// ([`crypt3d_core::MasterSecret::decryption_key`], from the KMA;
    /// replacing any previous key of the same params).
    pub fn insert(&mut self, user: &str, opacity_key: UserKey<W>) {
        self.users.insert(user.into());
        self.insert_opacity_key(opacity_key);
    }

    /// Serves `user` (with whichever opacity key its renders' params name).
    pub fn allow(&mut self, user: &str) {
        self.users.insert(user.into());
    }

    /// Stores an opacity instance's decryption key (replacing any previous
    /// key of the same params).
    pub fn insert_opacity_key(&mut self, opacity_key: UserKey<W>) {
        self.opacity.insert(opacity_key.fingerprint(), opacity_key);
    }

    /// Stores an opacity instance's [`Trapdoor`] (from the KMA; replacing
    /// any previous one of the same params). Renders of that instance then
    /// decrypt opacity with it; the instance's key is still needed (as the
    /// sign that the KMA enrolled the cloud for it).
    pub fn insert_opacity_trapdoor<const H: usize>(&mut self, trapdoor: Trapdoor<H>) {
        self.trapdoors
            .insert(trapdoor.fingerprint(), StoredTrapdoor(Arc::new(trapdoor)));
    }

    /// Stops serving `user` (revocation at the private cloud).
    pub fn remove(&mut self, user: &str) -> bool {
        self.users.remove(user)
    }

    /// Whether the cloud serves `user`.
    pub fn has(&self, user: &str) -> bool {
        self.users.contains(user)
    }

    /// The users served, for persistence.
    pub fn users(&self) -> impl Iterator<Item = &str> {
        self.users.iter().map(String::as_str)
    }

    /// The opacity decryption keys, for persistence.
    pub fn opacity_keys(&self) -> impl Iterator<Item = &UserKey<W>> {
        self.opacity.values()
    }

    /// The opacity decryption key for a render of `user` under params `po`.
    fn opacity_key<const H: usize, const L: usize>(
        &self,
        user: &str,
        po: &Params<H, L>,
    ) -> Result<&UserKey<W>> {
        if !self.users.contains(user) {
            return Err(Error::NoOpacityKey { user: user.into() });
        }
        self.opacity.get(&po.fingerprint()).ok_or(Error::Mismatch(
            "the private cloud holds no opacity key of this render's volume",
        ))
    }

    /// How a render of `user` under `po` decrypts opacity: the instance's
    /// key, and its trapdoor if the cloud holds one (checked against `po`).
    fn opacity_decryption<const H: usize, const L: usize>(
        &self,
        user: &str,
        po: &Params<H, L>,
        fixed: &crypt3d_core::FixedPoint,
    ) -> Result<OpacityDecryption<'_, H, W>> {
        let key = self.opacity_key(user, po)?;
        let trapdoor = self
            .trapdoors
            .get(&po.fingerprint())
            .and_then(|t| t.0.downcast_ref::<Trapdoor<H>>());
        if let Some(t) = trapdoor {
            t.check(po)?;
        }
        Ok(OpacityDecryption {
            key,
            trapdoor,
            max: 255u64 << (3 * fixed.weight_bits),
        })
    }

    /// What the private cloud learns in plaintext: every sample's opacity
    /// `A_s ∈ [0, 255·2^{3q}]`, per permuted ray (SECURITY.md).
    pub fn decrypt_opacities<const H: usize, const L: usize>(
        &self,
        pr: &PartialRender,
    ) -> Result<Vec<Vec<u64>>> {
        let po = Params::<H, L>::from_bytes(&pr.head().params()[1])?;
        let opacity =
            self.opacity_decryption(pr.head().header().user(), &po, &pr.head().header().fixed())?;
        let m = 255u64 << (3 * pr.head().header().fixed().weight_bits);
        let eb = pr.head().element_bytes();
        let per = pr.head().elements_per_sample() * eb;
        let dec = match pr.head().header().layout() {
            MessageLayout::SharedE1 => Some(po.decryption_factor(
                &element(
                    &po,
                    &pr.head().sample_e1()[1],
                    MessageKind::PartialRender,
                    Field::SampleE1,
                )?,
                opacity.key,
            )?),
            MessageLayout::PerVoxelE1 => None,
        };
        let mut out = Vec::with_capacity(pr.head().ray_lengths().len());
        let mut off = 0usize;
        for len in pr.head().ray_lengths() {
            let mut ray = Vec::with_capacity(*len as usize);
            for s in pr.samples()[off..off + *len as usize * per].chunks_exact(per) {
                let a = match &dec {
                    Some(f) => po.decrypt_with_factor(
                        &element(
                            &po,
                            &s[eb..2 * eb],
                            MessageKind::PartialRender,
                            Field::Sample,
                        )?,
                        f,
                    )?,
                    None => opacity.decrypt(&po, &s[2 * eb..])?,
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
    /// compositing weights `Π_s E(C_s)^{T_s}`. With per-pixel colour
    /// pre-decryption each pixel is then re-randomised (randomness from
    /// `rng`) and goes to the public cloud instead of into the image.
    pub fn finish<const H: usize, const L: usize, G: CryptoRng + ?Sized>(
        &self,
        pr: &PartialRender,
        rng: &mut G,
    ) -> Result<Composited> {
        let seed = CompositingSeed::generate(rng);
        let c = Compositing::<H, L, W>::new(self, pr.head(), &seed)?;
        let mut img = c.empty_image(pr.head())?;
        let rr = c.rerandomizer()?;
        let per = pr.head().sample_bytes();
        let mut off = 0usize;
        for lengths in pr.head().ray_lengths().chunks(RAY_BATCH) {
            let bytes: usize = lengths.iter().map(|l| *l as usize * per).sum();
            // (A validated render has every sample its ray lengths name.)
            let batch = &pr.samples()[off..off + bytes];
            let first = img.transmittance.len() as u64;
            c.batch(lengths, batch, first, &mut img, rr.as_ref())?;
            off += bytes;
        }
        c.split(img)
    }

    /// [`PrivateCloud::finish`] on a partial render read ray by ray from a
    /// stream: memory holds one batch of [`RAY_BATCH`] rays, not the
    /// render. `progress(done, total)` is called after each batch.
    pub fn finish_stream<const H: usize, const L: usize, R: Read, G: CryptoRng + ?Sized>(
        &self,
        mut reader: PartialRenderReader<R>,
        rng: &mut G,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Composited> {
        let head = reader.head().clone();
        let seed = CompositingSeed::generate(rng);
        let c = Compositing::<H, L, W>::new(self, &head, &seed)?;
        let mut img = c.empty_image(&head)?;
        let rr = c.rerandomizer()?;
        let total = head.ray_lengths().len();
        let mut buf = Vec::new();
        let mut done = 0usize;
        while done < total {
            let n = reader.read_rays(RAY_BATCH, &mut buf)?;
            c.batch(
                &head.ray_lengths()[done..done + n],
                &buf,
                done as u64,
                &mut img,
                rr.as_ref(),
            )?;
            done += n;
            progress(done as u64, total as u64);
        }
        reader.finish()?;
        c.split(img)
    }

    /// Composites the rays of slots `first .. first + count` only, from
    /// their samples (`samples`: those rays' bytes in the partial render,
    /// in slot order), into a piece of the image: what a scale-out worker
    /// does with its share of a render. Every piece of one render must be
    /// made with the same `seed` (the per-pixel re-randomisation's, drawn
    /// once per render): then [`PrivateCloud::assemble`] of the pieces, in
    /// order, is byte for byte what [`PrivateCloud::finish_stream`] makes
    /// when it draws that seed, however the render is split.
    pub fn composite_rays<const H: usize, const L: usize>(
        &self,
        head: &PartialRenderHead,
        seed: &CompositingSeed,
        first: usize,
        count: usize,
        samples: &[u8],
        mut progress: impl FnMut(u64, u64),
    ) -> Result<ImagePiece> {
        let lengths = head.ray_lengths();
        let end = first
            .checked_add(count)
            .filter(|e| *e <= lengths.len())
            .ok_or(Error::Stream("a range of slots past the render's last"))?;
        let c = Compositing::<H, L, W>::new(self, head, seed)?;
        let rr = c.rerandomizer()?;
        let mut piece = wire::EncryptedImage {
            header: head.header().clone().into(),
            colour_params: Vec::new(),
            sample_e1: Vec::new(),
            pixels: Vec::new(),
            weight_sums: Vec::new(),
            transmittance: Vec::new(),
        };
        let per = head.sample_bytes();
        let (mut at, mut off) = (first, 0usize);
        while at < end {
            let batch = &lengths[at..end.min(at + RAY_BATCH)];
            let bytes: usize = batch.iter().map(|l| *l as usize * per).sum();
            let slice = samples
                .get(off..off + bytes)
                .ok_or(Error::Stream("a piece shorter than its rays' samples"))?;
            c.batch(batch, slice, at as u64, &mut piece, rr.as_ref())?;
            at += batch.len();
            off += bytes;
            progress((at - first) as u64, count as u64);
        }
        if off != samples.len() {
            return Err(Error::Stream("a piece longer than its rays' samples"));
        }
        Ok(ImagePiece {
            first: first as u64,
            pixels: piece.pixels,
            weight_sums: piece.weight_sums,
            transmittance: piece.transmittance,
        })
    }

    /// The image (and, per pixel, the public cloud's request) from the
    /// pieces [`PrivateCloud::composite_rays`] made of every ray of the
    /// render whose head is `head`, given in slot order: each piece must
    /// start where the one before it ended, hold what its rays make, and
    /// the last must end at the last ray.
    pub fn assemble<const H: usize, const L: usize>(
        &self,
        head: &PartialRenderHead,
        pieces: impl IntoIterator<Item = ImagePiece>,
    ) -> Result<Composited> {
        // Assembly composites nothing: the seed goes unused.
        let c = Compositing::<H, L, W>::new(self, head, &CompositingSeed([0; 32]))?;
        let mut img = c.empty_image(head)?;
        let total = head.ray_lengths().len() as u64;
        let px = c.pixel_bytes();
        for p in pieces {
            let at = img.transmittance.len() as u64;
            let n = p.transmittance.len();
            let fits = p.first == at
                && at + n as u64 <= total
                && n > 0
                && Some(p.pixels.len()) == n.checked_mul(px)
                && p.weight_sums.len() == if c.shared.is_some() { n } else { 0 };
            if !fits {
                return Err(Error::Stream(
                    "an image piece out of order, or not the size of its rays",
                ));
            }
            img.pixels.extend_from_slice(&p.pixels);
            img.weight_sums.extend_from_slice(&p.weight_sums);
            img.transmittance.extend_from_slice(&p.transmittance);
        }
        if img.transmittance.len() as u64 != total {
            return Err(Error::Stream("image pieces missing after the last given"));
        }
        c.split(img)
    }
}

/// The per-render secret of compositing: the seed of the per-pixel
/// re-randomisation streams (unused with per-sample colour
/// pre-decryption). One render's pieces share it, so that any split of the
/// render composites to the same bytes. Zeroized on drop; `Debug` redacts.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub struct CompositingSeed([u8; 32]);

impl CompositingSeed {
    /// A fresh seed from `rng`.
    pub fn generate<G: CryptoRng + ?Sized>(rng: &mut G) -> Self {
        let mut s = [0u8; 32];
        rng.fill_bytes(&mut s);
        Self(s)
    }
}

impl Drop for CompositingSeed {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.0);
    }
}

impl core::fmt::Debug for CompositingSeed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("CompositingSeed(<redacted>)")
    }
}

/// Consecutive pixels of an encrypted image, in slot order, as
/// [`PrivateCloud::composite_rays`] makes them: their ciphertexts, weight
/// sums (shared layout) and remaining transmittances. Checked against the
/// render when [`PrivateCloud::assemble`]d.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ImagePiece {
    first: u64,
    pixels: Vec<u8>,
    weight_sums: Vec<u64>,
    transmittance: Vec<u64>,
}

impl ImagePiece {
    /// The slot of the piece's first pixel.
    pub fn first(&self) -> u64 {
        self.first
    }

    /// Pixels in the piece.
    pub fn len(&self) -> usize {
        self.transmittance.len()
    }

    /// Whether the piece has no pixel (never so for a piece made by
    /// [`PrivateCloud::composite_rays`] of at least one ray).
    pub fn is_empty(&self) -> bool {
        self.transmittance.is_empty()
    }
}

/// Rays composited per parallel batch.
pub const RAY_BATCH: usize = 1024;

/// Rays whose per-voxel opacity decryptions share lanes (twice the eight
/// of AVX-512 IFMA): a parallel task.
const LANE_GROUP: usize = 16;

/// One ray's compositing so far: the colour terms `(E(C_s), T_s)` with a
/// non-zero weight (e1 parts, then e2 parts; no e1 parts in the shared
/// layout), `K = Σ T_s`, the transmittance, the next sample.
struct RayState<const L: usize> {
    comp: Compositor,
    e1_terms: Vec<(Candidate<L>, u64)>,
    e2_terms: Vec<(Candidate<L>, u64)>,
    k: u64,
    at: usize,
}

impl<const L: usize> RayState<L> {
    fn new(fixed: &crypt3d_core::FixedPoint) -> Self {
        Self {
            comp: Compositor::new(fixed),
            e1_terms: Vec::new(),
            e2_terms: Vec::new(),
            k: 0,
            at: 0,
        }
    }
}

/// Everything the private cloud derives from a partial render's head
/// before compositing its rays.
struct Compositing<'k, const H: usize, const L: usize, const W: usize> {
    opacity: OpacityDecryption<'k, H, W>,
    pc: Params<H, L>,
    po: Params<H, L>,
    /// Shared layout: the opacity decryption factor of the common e1-part.
    shared: Option<crypt3d_core::Factor<L>>,
    fixed: crypt3d_core::FixedPoint,
    layout: MessageLayout,
    /// Per-pixel colour pre-decryption: the colour master public key and
    /// the seed of the per-pixel re-randomisation streams.
    rerandomize: Option<(MasterPublicKey<L>, [u8; 32])>,
}

impl<const H: usize, const L: usize, const W: usize> Drop for Compositing<'_, H, L, W> {
    fn drop(&mut self) {
        if let Some((_, seed)) = &mut self.rerandomize {
            zeroize::Zeroize::zeroize(seed);
        }
    }
}

impl<'k, const H: usize, const L: usize, const W: usize> Compositing<'k, H, L, W> {
    fn new(
        cloud: &'k PrivateCloud<W>,
        head: &PartialRenderHead,
        seed: &CompositingSeed,
    ) -> Result<Self> {
        cloud.limits.check_pixels(head.ray_lengths().len() as u64)?;
        cloud
            .limits
            .check_samples(head.ray_lengths().iter().map(|l| u64::from(*l)).sum())?;
        if !cloud.has(head.header().user()) {
            return Err(Error::NoOpacityKey {
                user: head.header().user().to_owned(),
            });
        }
        if head.header().modulus_bits() != Params::<H, L>::MODULUS_BITS {
            return Err(Error::Mismatch(
                "partial render modulus size differs from the keys'",
            ));
        }
        let pc = Params::<H, L>::from_bytes(&head.params()[0])?;
        let po = Params::<H, L>::from_bytes(&head.params()[1])?;
        let opacity =
            cloud.opacity_decryption(head.header().user(), &po, &head.header().fixed())?;
        let shared = match head.header().layout() {
            MessageLayout::SharedE1 => {
                let e1o = element(
                    &po,
                    &head.sample_e1()[1],
                    MessageKind::PartialRender,
                    Field::SampleE1,
                )?;
                element(
                    &pc,
                    &head.sample_e1()[0],
                    MessageKind::PartialRender,
                    Field::SampleE1,
                )?;
                Some(po.decryption_factor(&e1o, opacity.key)?)
            }
            MessageLayout::PerVoxelE1 => None,
        };
        let rerandomize = match head.header().colour_predecryption() {
            ColourPredecryption::PerSample => None,
            ColourPredecryption::PerPixel => {
                let h = cloud
                    .colour_public
                    .get(&pc.fingerprint())
                    .ok_or(Error::NoColourPublicKey)?;
                // Checked in full (params, h ≠ 1) by `rerandomizer`.
                let pk = MasterPublicKey::new(
                    &pc,
                    element(
                        &pc,
                        &h.0,
                        MessageKind::PartialRender,
                        Field::ColourPublicKey,
                    )?,
                    h.1,
                );
                Some((pk, seed.0))
            }
        };
        Ok(Self {
            opacity,
            pc,
            po,
            shared,
            fixed: head.header().fixed(),
            layout: head.header().layout(),
            rerandomize,
        })
    }

    /// The user's image and, per pixel, the public cloud's request: the
    /// image built, validated.
    fn split(&self, mut image: wire::EncryptedImage) -> Result<Composited> {
        // (The re-randomisation seed is dropped with `self`.)
        let predecryption = match &self.rerandomize {
            Some(_) => Some(PixelPredecryptionRequest::try_from(
                wire::PixelPredecryptionRequest {
                    header: image.header.clone(),
                    colour_params: image.colour_params.clone(),
                    pixels: core::mem::take(&mut image.pixels),
                },
            )?),
            None => None,
        };
        Ok(Composited {
            image: EncryptedImage::try_from(image)?,
            predecryption,
        })
    }

    fn pixel_bytes(&self) -> usize {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        match self.layout {
            MessageLayout::SharedE1 => eb,
            MessageLayout::PerVoxelE1 => 2 * eb,
        }
    }

    fn empty_image(&self, head: &PartialRenderHead) -> Result<wire::EncryptedImage> {
        let n = head.ray_lengths().len();
        // The image is allocated before any sample is read: fallibly, so
        // that a head claiming more pixels than memory holds is an error.
        let mut pixels = Vec::new();
        let mut transmittance = Vec::new();
        let reserved = n
            .checked_mul(self.pixel_bytes())
            .map(|b| {
                pixels.try_reserve_exact(b).is_ok() && transmittance.try_reserve_exact(n).is_ok()
            })
            .unwrap_or(false);
        if !reserved {
            return Err(Error::TooMuchWork {
                what: crate::Work::ImageBytes,
                asked: (n as u64).saturating_mul(self.pixel_bytes() as u64 + 8),
                limit: 0,
            });
        }
        Ok(wire::EncryptedImage {
            header: head.header().clone().into(),
            colour_params: head.params()[0].clone(),
            sample_e1: head.sample_e1()[0].clone(),
            pixels,
            weight_sums: Vec::new(),
            transmittance,
        })
    }

    /// The re-randomiser of per-pixel colour pre-decryption (tables built
    /// once per image).
    fn rerandomizer(&self) -> Result<Option<Rerandomizer<'_, H, L>>> {
        match &self.rerandomize {
            Some((pk, _)) => Ok(Some(Rerandomizer::new(&self.pc, pk)?)),
            None => Ok(None),
        }
    }

    /// Composites consecutive rays of the given lengths from their sample
    /// bytes, in parallel, and appends their pixels to `img`; `first` is
    /// the slot of the first (the stream of its re-randomisation, so that
    /// any batching gives the same bytes). Pixels are re-randomised
    /// by `rr` with per-pixel colour pre-decryption.
    fn batch(
        &self,
        lengths: &[u32],
        bytes: &[u8],
        first: u64,
        img: &mut wire::EncryptedImage,
        rr: Option<&Rerandomizer<'_, H, L>>,
    ) -> Result<()> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let per = match self.layout {
            MessageLayout::SharedE1 => 2 * eb,
            MessageLayout::PerVoxelE1 => 4 * eb,
        };
        let mut starts = Vec::with_capacity(lengths.len());
        let mut acc = 0usize;
        for l in lengths {
            starts.push(acc);
            acc += *l as usize * per;
        }
        if acc != bytes.len() {
            return Err(Error::Stream(
                "a batch's bytes disagree with its ray lengths",
            ));
        }
        let ray = |r: usize| &bytes[starts[r]..starts[r] + lengths[r] as usize * per];
        let finish = |r: usize, st: Result<RayState<L>>| -> Result<(Vec<u8>, u64, u64)> {
            let st = st?;
            let px = self.pixel(&st.e1_terms, &st.e2_terms, first + r as u64, rr)?;
            Ok((px, st.k, st.comp.transmittance()))
        };
        let results: Vec<Result<(Vec<u8>, u64, u64)>> = match self.shared {
            // The shared layout's opacity decryption is one product per
            // sample: ray by ray.
            Some(_) => par::map_indexed(lengths.len(), |r| {
                finish(r, self.composite_ray(ray(r), per))
            }),
            // The per-voxel layout's is a power per sample: the rays of a
            // group share the lanes of the batched powers. A batch of few
            // rays (a small image) is split in smaller groups, so that
            // every thread gets one.
            None => {
                let group = lengths.len().div_ceil(par::threads()).clamp(1, LANE_GROUP);
                par::map_indexed(lengths.len().div_ceil(group), |g| {
                    let rays: Vec<&[u8]> = (g * group..lengths.len().min((g + 1) * group))
                        .map(ray)
                        .collect();
                    self.composite_group(&rays, per)
                        .into_iter()
                        .enumerate()
                        .map(|(i, st)| finish(g * group + i, st))
                        .collect::<Vec<_>>()
                })
            }
            .into_iter()
            .flatten()
            .collect(),
        };
        for r in results {
            let (px, k, t) = r?;
            img.pixels.extend_from_slice(&px);
            if self.shared.is_some() {
                img.weight_sums.push(k);
            }
            img.transmittance.push(t);
        }
        Ok(())
    }

    /// One ray's samples composited front to back until opaque, one by
    /// one.
    fn composite_ray(&self, ray: &[u8], per: usize) -> Result<RayState<L>> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let po = &self.po;
        let mut st = RayState::new(&self.fixed);
        let bad = |e| super::element_error(MessageKind::PartialRender, Field::Sample, None, e);
        for s in ray.chunks_exact(per) {
            if st.comp.is_opaque() {
                break;
            }
            let a = match &self.shared {
                // Shared layout: a candidate only. A non-unit opacity
                // cannot decrypt (the opaque decryption error).
                Some(dec) => {
                    let c = po.candidate_from_bytes(&s[eb..2 * eb]).map_err(bad)?;
                    po.decrypt_candidate_with_factor(&c, dec)?
                }
                None => self.opacity.decrypt(po, &s[2 * eb..])?,
            };
            self.absorb(&mut st, s, a)?;
        }
        Ok(st)
    }

    /// The per-voxel layout's rays of one group composited front to back
    /// until opaque, as [`Compositing::composite_ray`] makes each (the same
    /// states, the same errors), their opacity decryptions batched: each
    /// round decrypts the next sample of every unfinished ray, and, to fill
    /// the lanes, the samples after it of the rays still going, round
    /// robin; a sample decrypted past the point where its ray turned
    /// opaque is dropped unused (its errors too, as the one-by-one path
    /// never reads it). Without lanes ([`crypt3d_core::batch_lanes`] 1)
    /// each round decrypts exactly the next sample of each ray.
    fn composite_group(&self, rays: &[&[u8]], per: usize) -> Vec<Result<RayState<L>>> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let mut states: Vec<Result<RayState<L>>> = rays
            .iter()
            .map(|_| Ok(RayState::new(&self.fixed)))
            .collect();
        let samples = |r: usize| rays[r].len() / per;
        // The rays still to absorb a sample.
        let going = |states: &[Result<RayState<L>>]| -> Vec<usize> {
            (0..rays.len())
                .filter(|r| {
                    matches!(&states[*r], Ok(st) if !st.comp.is_opaque() && st.at < samples(*r))
                })
                .collect()
        };
        // Lanes of this CPU's batched powers (modulo p² with the trapdoor,
        // n² with the key): with one, nothing is decrypted ahead.
        let lanes = crypt3d_core::batch_lanes(match self.opacity.trapdoor {
            Some(_) => H,
            None => L,
        });
        let mut active = going(&states);
        while !active.is_empty() {
            let target = active.len().next_multiple_of(lanes);
            let mut wanted: Vec<(usize, usize)> = Vec::with_capacity(target);
            let mut depth = 0usize;
            'fill: loop {
                let before = wanted.len();
                for r in &active {
                    let at = match &states[*r] {
                        Ok(st) => st.at + depth,
                        Err(_) => continue,
                    };
                    if at < samples(*r) {
                        wanted.push((*r, at));
                        if wanted.len() == target {
                            break 'fill;
                        }
                    }
                }
                if wanted.len() == before {
                    break;
                }
                depth += 1;
            }
            // Ray by ray, in sample order (the fill went depth by depth).
            wanted.sort_unstable();
            let bytes: Vec<&[u8]> = wanted
                .iter()
                .map(|(r, at)| &rays[*r][at * per + 2 * eb..(at + 1) * per])
                .collect();
            let plain = self.opacity.decrypt_many(&self.po, &bytes);
            for ((r, at), a) in wanted.into_iter().zip(plain) {
                let st = match &mut states[r] {
                    Ok(st) if st.at == at && !st.comp.is_opaque() => st,
                    // Opaque, failed or past an earlier failure: unused.
                    _ => continue,
                };
                let s = &rays[r][at * per..(at + 1) * per];
                if let Err(e) = a.and_then(|a| self.absorb(st, s, a)) {
                    states[r] = Err(e);
                }
            }
            active = going(&states);
        }
        states
    }

    /// Absorbs one sample (its bytes `s`, its decrypted opacity `a`) into a
    /// ray: the colour as candidates (the products are unit-checked once
    /// per ray), the weight from the opacity, the colour term if the
    /// weight is non-zero.
    fn absorb(&self, st: &mut RayState<L>, s: &[u8], a: Uint<H>) -> Result<()> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let pc = &self.pc;
        let m = 255u64 << (3 * self.fixed.weight_bits);
        let bad = |e| super::element_error(MessageKind::PartialRender, Field::Sample, None, e);
        let cand = |i: usize| {
            pc.candidate_from_bytes(&s[i * eb..(i + 1) * eb])
                .map_err(bad)
        };
        let colour = match &self.shared {
            Some(_) => (None, cand(0)?),
            None => (Some(cand(0)?), cand(1)?),
        };
        let w = st.comp.absorb(opacity_value(&a, m)?);
        st.at += 1;
        if w > 0 {
            st.e2_terms.push((colour.1, w));
            if let Some(e1) = colour.0 {
                st.e1_terms.push((e1, w));
            }
            st.k += w;
        }
        Ok(())
    }

    /// A ray's pixel, `Π E(C_s)^{T_s}`, as its bytes: the e2 product in the
    /// shared layout; both products in the per-voxel layout, re-randomised
    /// (by `rr`, from stream `index`) when its pixels go to the public cloud.
    fn pixel(
        &self,
        e1_terms: &[(Candidate<L>, u64)],
        e2_terms: &[(Candidate<L>, u64)],
        index: u64,
        rr: Option<&Rerandomizer<'_, H, L>>,
    ) -> Result<Vec<u8>> {
        let eb = Params::<H, L>::ELEMENT_BYTES;
        let pc = &self.pc;
        let bad = |e| super::element_error(MessageKind::PartialRender, Field::Sample, None, e);
        // The weights T_s are the private cloud's own plaintext values,
        // so the variable-time product reveals nothing it does not know.
        // Every colour sample with a non-zero weight is a factor of the
        // product, so one unit check of the product covers them all.
        let prod = |t: &[(Candidate<L>, u64)]| -> Result<Candidate<L>> {
            let c = pc.multi_pow_candidates_vartime(t);
            pc.confirm_units_slice(&[c]).map_err(bad)?;
            Ok(c)
        };
        let mut px = vec![0u8; self.pixel_bytes()];
        match self.layout {
            MessageLayout::SharedE1 => prod(e2_terms)?.write_bytes(&mut px)?,
            MessageLayout::PerVoxelE1 => match (rr, &self.rerandomize) {
                (Some(rr), Some((_, seed))) => {
                    // Per-pixel pre-decryption: the pixel goes to the
                    // public cloud, which must not recognise it as the
                    // product of its samples: re-randomise it, from a
                    // stream of its own (the same for any batching).
                    let [e1, e2] = pc
                        .confirm_units(&[prod(e1_terms)?, prod(e2_terms)?])
                        .map_err(bad)?;
                    let mut g = ChaCha20Rng::from_seed(*seed);
                    g.set_stream(index);
                    let c = rr.rerandomize(&Ciphertext::new(e1, e2), &mut g)?;
                    c.e1.write_bytes(&mut px[..eb])?;
                    c.e2.write_bytes(&mut px[eb..])?;
                }
                _ => {
                    prod(e1_terms)?.write_bytes(&mut px[..eb])?;
                    prod(e2_terms)?.write_bytes(&mut px[eb..])?;
                }
            },
        }
        Ok(px)
    }
}
