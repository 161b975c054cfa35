//! Public Cloud Server: stores (re-encrypts) volumes, checks access, casts
//! rays and interpolates on ciphertexts, pre-decrypts, permutes rays.

use std::{
    collections::BTreeSet,
    io::{Cursor, Seek, Write},
    path::Path,
};

use crypt3d_core::{
    Element, Error as CryptoError, Factor, KeyStore, ParamsBundle, ServerKeyBundle,
    SharedReencryptor,
};
use crypt3d_format::{
    ChunkReader, Layout, Location, Stage, VolumeView, VoxelCiphertexts, decode_records, transform,
};
use serde::{Deserialize, Serialize};

use super::{put, sample_e1_exponent};
use crate::{
    Error, Result,
    messages::{
        ColourPredecryption, Field, Message, MessageKind, MessageLayout, PartialRender,
        PartialRenderHead, PartialRenderWriter, PixelPredecryptionRequest, PredecryptedPixels,
        RenderRequest, wire,
    },
    par,
    permutation::permutation,
    sampling::{Grid, corner_weights, ray_samples},
};

/// Rays the public cloud renders per parallel batch: a quarter of a row of
/// a 256² image. A batch of neighbouring rays reads one thin slab of the
/// volume, which is what a caller releasing mapped pages between batches
/// keeps resident (measured, 256³ volume, oblique view: 1,826 MiB peak with
/// 1,024-ray batches, 1,470 MiB with 256: the kernel maps pages around each
/// fault, so a batch's resident set is far larger than the records it reads).
pub const RENDER_BATCH: usize = 64;

/// What one render request asks of the public cloud and the parties
/// after it ([`PublicCloud::plan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderPlan {
    /// Rays (pixels).
    pub rays: u64,
    /// Samples of all rays together: the public cloud's unit of work.
    pub samples: u64,
    /// Bytes of the partial render (to the private cloud), about.
    pub partial_bytes: u64,
    /// Bytes of the encrypted image (to the user), about.
    pub image_bytes: u64,
}

/// Who may render a volume (the Policy Store's entry for it).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AccessPolicy {
    allowed: BTreeSet<String>,
}

impl AccessPolicy {
    /// An empty policy: nobody may render.
    pub fn new() -> Self {
        Self::default()
    }

    /// Allows `user` to render.
    pub fn allow(&mut self, user: &str) {
        self.allowed.insert(user.into());
    }

    /// Withdraws `user`'s permission.
    pub fn deny(&mut self, user: &str) {
        self.allowed.remove(user);
    }

    /// Whether `user` may render.
    pub fn allows(&self, user: &str) -> bool {
        self.allowed.contains(user)
    }

    /// The users allowed, in order.
    pub fn users(&self) -> impl Iterator<Item = &str> {
        self.allowed.iter().map(String::as_str)
    }
}

/// The user's server-side keys, if they are annihilating shares of
/// `params` (the only ones this cloud uses: with any other, pre-decrypting
/// or re-encrypting a crafted `e1·(1 + n)` reveals the share modulo `n`).
fn user_keys<'k, const H: usize, const L: usize, const W: usize>(
    keys: &'k KeyStore<W>,
    user: &str,
    params: &ParamsBundle<H, L>,
) -> Result<&'k ServerKeyBundle<W>> {
    let sk = keys.get(user).map_err(|e| match e {
        CryptoError::RevokedUser => Error::Revoked { user: user.into() },
        _ => Error::UnknownUser { user: user.into() },
    })?;
    // Keys of other params are refused by the caller's fingerprint check.
    let same = sk.colour.fingerprint() == params.colour.fingerprint()
        && sk.opacity.fingerprint() == params.opacity.fingerprint();
    if same && !sk.annihilates(params) {
        return Err(Error::LegacyServerShare { user: user.into() });
    }
    Ok(sk)
}

/// `ServerReEnc` of a whole user-encrypted volume into a server-encrypted
/// file (the store step), streamed chunk by chunk with the owner's
/// server-side keys. In the shared layout each instance's re-encryption
/// factor is computed once and every record costs two multiplications.
/// `progress(done, total)` counts voxels. See [`store_volume_from`] for a
/// volume read from a stream.
pub fn store_volume<const H: usize, const L: usize, const W: usize>(
    input: &VolumeView<'_>,
    keys: &KeyStore<W>,
    path: &Path,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    store_volume_from::<H, L, W>(input.chunk_reader(), keys, path, progress)
}

/// What storing a volume of header `h` needs, checked before any work:
/// a user-encrypted, renderable volume under its owner's keys and profile;
/// its params, the owner's server keys and (shared layout) the colour and
/// opacity re-encryption factors of its e1.
#[allow(clippy::type_complexity)]
fn check_upload<'k, const H: usize, const L: usize, const W: usize>(
    h: &crypt3d_format::Header,
    keys: &'k KeyStore<W>,
) -> Result<(
    ParamsBundle<H, L>,
    &'k ServerKeyBundle<W>,
    Option<(Factor<L>, Factor<L>)>,
)> {
    if h.stage != Stage::UserEncrypted {
        return Err(Error::WrongStage {
            expected: Stage::UserEncrypted.name(),
            found: h.stage.name(),
        });
    }
    // Renderable geometry (dimensions, orientation) checked before any work.
    Grid::of_header(h)?;
    let params: ParamsBundle<H, L> = h.params_bundle()?;
    let sk = user_keys(keys, &h.owner, &params)?;
    h.check_keys(&params, [sk.colour.fingerprint(), sk.opacity.fingerprint()])?;
    h.check_profile(sk.profile()?)?;
    let factors: Option<(Factor<L>, Factor<L>)> = match h.layout {
        Layout::SharedE1 => {
            let [e1c, e1o] = h.shared_e1(&params)?;
            let (c, o) = par::join(
                || params.colour.reencryption_factor(&e1c, &sk.colour),
                || params.opacity.reencryption_factor(&e1o, &sk.opacity),
            );
            Some((c?, o?))
        }
        Layout::PerVoxelE1 => None,
    };
    Ok((params, sk, factors))
}

/// [`store_volume`] of a volume read chunk by chunk (a parsed file or a
/// [`crypt3d_format::VolumeStream`]): each chunk is re-encrypted as it
/// arrives, so a volume can be stored while it is still being received.
pub fn store_volume_from<const H: usize, const L: usize, const W: usize>(
    input: impl ChunkReader,
    keys: &KeyStore<W>,
    path: &Path,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    let h = input.header().clone();
    let (params, sk, factors) = check_upload::<H, L, W>(&h, keys)?;
    let mut out_header = h.clone();
    out_header.stage = Stage::ServerEncrypted;
    let layout = h.layout;
    let rb = input.geometry().record_bytes as usize;
    // Shared records: one re-encryptor per instance, warmed on the first
    // record (its mask's constants), cloned into each parallel block. A
    // bad first record is reported by the block that holds it.
    let mut shared: Option<(SharedReencryptor<'_, H, L>, SharedReencryptor<'_, H, L>)> = None;
    // Blocks of records are decoded (one batched unit check each) and
    // re-encrypted in parallel, straight into the output chunk: large
    // blocks where a record costs two products, small ones where it costs
    // two exponentiations (eight records: their colours' powers, then
    // their opacities', fill the eight lanes of the batched powers).
    let block = match layout {
        Layout::SharedE1 => 256,
        Layout::PerVoxelE1 => 8,
    };
    transform(
        input,
        path,
        &out_header,
        |first, data, out| -> Result<()> {
            if let (Some((fc, fo)), None) = (&factors, &shared) {
                let mut c = SharedReencryptor::new(&params.colour, fc);
                let mut o = SharedReencryptor::new(&params.opacity, fo);
                let eb = Element::<L>::BYTES;
                let rec = &data[..rb.min(data.len())];
                let _ = c.reencrypt_bytes(&rec[..eb.min(rec.len())]);
                let _ = o.reencrypt_bytes(&rec[eb.min(rec.len())..]);
                shared = Some((c, o));
            }
            par::fill_pieces(out, block * rb, |b, out| -> Result<()> {
                let at = b * block * rb;
                let data = &data[at..at + out.len()];
                let first = first + (b * block) as u64;
                if let Some(warm) = &shared {
                    return reencrypt_shared_records(warm.clone(), data, out, first);
                }
                let records = decode_records(layout, &params, data, first)?;
                reencrypt_per_voxel_records(&params, sk, &records, out, rb)
            })
        },
        progress,
    )?;
    Ok(())
}

/// Re-encrypts per-voxel records into `out` (`rb` bytes each): the
/// colours' powers by the colour server share in one batch, the
/// opacities' in another ([`crypt3d_core::Params::reencrypt_many`]).
fn reencrypt_per_voxel_records<const H: usize, const L: usize, const W: usize>(
    params: &ParamsBundle<H, L>,
    sk: &ServerKeyBundle<W>,
    records: &[VoxelCiphertexts<L>],
    out: &mut [u8],
    rb: usize,
) -> Result<()> {
    let (colours, opacities): (Vec<_>, Vec<_>) = records
        .iter()
        .map(|rec| match rec {
            VoxelCiphertexts::PerVoxel { colour, opacity } => Ok((*colour, *opacity)),
            VoxelCiphertexts::Shared { .. } => {
                Err(Error::Mismatch("shared record without shared e1"))
            }
        })
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .unzip();
    let colours = params.colour.reencrypt_many(&colours, &sk.colour);
    let opacities = params.opacity.reencrypt_many(&opacities, &sk.opacity);
    for ((colour, opacity), out) in colours
        .into_iter()
        .zip(opacities)
        .zip(out.chunks_exact_mut(rb))
    {
        VoxelCiphertexts::PerVoxel {
            colour: colour?,
            opacity: opacity?,
        }
        .write_record(out)?;
    }
    Ok(())
}

/// Re-encrypts consecutive shared-layout records (colour `e2`, opacity
/// `e2`) from `data` into `out`, validating every element; an error names
/// the voxel, as [`decode_records`] would.
fn reencrypt_shared_records<const H: usize, const L: usize>(
    (mut colour, mut opacity): (SharedReencryptor<'_, H, L>, SharedReencryptor<'_, H, L>),
    data: &[u8],
    out: &mut [u8],
    first: u64,
) -> Result<()> {
    let eb = Element::<L>::BYTES;
    for (j, (rec, o)) in data
        .chunks_exact(2 * eb)
        .zip(out.chunks_exact_mut(2 * eb))
        .enumerate()
    {
        let at = |source| crypt3d_format::Error::Crypto {
            at: Location::Voxel(first + j as u64),
            source,
        };
        let c = colour.reencrypt_bytes(&rec[..eb]).map_err(at)?;
        let a = opacity.reencrypt_bytes(&rec[eb..]).map_err(at)?;
        VoxelCiphertexts::Shared {
            colour: c,
            opacity: a,
        }
        .write_record(o)?;
    }
    Ok(())
}

/// The public cloud's check of a volume a trusted outsourcer wrote directly
/// under the master public keys ([`super::Writer::Master`]): a
/// server-encrypted file whose params and profile are the Key Store's (the
/// KMA's), whose `e1`s (shared layout) are valid, and whose every chunk
/// checksum and every ciphertext element (in `[1, n²)`, a unit) hold. After
/// it, the file can be stored as it is: there is nothing to re-encrypt.
/// `progress(done, total)` counts voxels.
pub fn validate_direct_volume<const H: usize, const L: usize, const W: usize>(
    input: &VolumeView<'_>,
    keys: &KeyStore<W>,
    mut progress: impl FnMut(u64, u64),
) -> Result<()> {
    let h = input.header();
    let params = check_direct_header::<H, L, W>(h, keys)?;
    let total = input.geometry().voxels;
    let mut done = 0u64;
    let mut chunks = input.chunk_reader();
    while let Some(data) = chunks.next_chunk()? {
        let records = decode_records(h.layout, &params, data, done)?;
        done += records.len() as u64;
        progress(done, total);
    }
    Ok(())
}

/// [`validate_direct_volume`] of a volume read chunk by chunk, each chunk
/// written to a new file at `path` once it holds: the stored copy of a
/// directly written volume, made while it is received (the file is
/// written atomically: nothing is left at `path` if any check fails).
pub fn store_direct_volume_from<const H: usize, const L: usize, const W: usize>(
    input: impl ChunkReader,
    keys: &KeyStore<W>,
    path: &Path,
    progress: impl FnMut(u64, u64),
) -> Result<()> {
    let h = input.header().clone();
    let params = check_direct_header::<H, L, W>(&h, keys)?;
    transform(
        input,
        path,
        &h,
        |first, data, out| -> Result<()> {
            decode_records(h.layout, &params, data, first)?;
            out.copy_from_slice(data);
            Ok(())
        },
        progress,
    )
}

/// A directly written volume's header against the Key Store: its stage,
/// params, profile and (shared layout) `e1`s.
fn check_direct_header<const H: usize, const L: usize, const W: usize>(
    h: &crypt3d_format::Header,
    keys: &KeyStore<W>,
) -> Result<ParamsBundle<H, L>> {
    if h.stage != Stage::ServerEncrypted {
        return Err(Error::WrongStage {
            expected: Stage::ServerEncrypted.name(),
            found: h.stage.name(),
        });
    }
    Grid::of_header(h)?;
    let params: ParamsBundle<H, L> = h.params_bundle()?;
    // The KMA's params and profile, as the Key Store's keys name them.
    let reference = keys
        .users()
        .next()
        .map(|u| keys.get(u))
        .transpose()?
        .ok_or(Error::Mismatch(
            "the key store holds no keys to check a directly written volume against",
        ))?;
    h.check_keys(
        &params,
        [
            reference.colour.fingerprint(),
            reference.opacity.fingerprint(),
        ],
    )?;
    h.check_profile(reference.profile()?)?;
    if h.layout == Layout::SharedE1 {
        h.shared_e1(&params)?;
    }
    Ok(params)
}

/// The public cloud's view of one stored volume: the server-encrypted file,
/// the Key Store and the volume's access policy.
#[derive(Debug)]
pub struct PublicCloud<'a, const H: usize, const L: usize, const W: usize> {
    volume: &'a VolumeView<'a>,
    params: ParamsBundle<H, L>,
    shared_e1: Option<[Element<L>; 2]>,
    keys: &'a KeyStore<W>,
    policy: &'a AccessPolicy,
    seal: Option<&'a crate::SealSecretKey>,
    grid: Grid,
    limits: crate::RenderLimits,
}

impl<'a, const H: usize, const L: usize, const W: usize> PublicCloud<'a, H, L, W> {
    /// Binds a stored (server-encrypted) volume to the key and policy
    /// stores. Rendering also needs this cloud's seal key
    /// ([`PublicCloud::with_seal_key`]), which opens the requests' sealed
    /// permutation seeds.
    pub fn new(
        volume: &'a VolumeView<'a>,
        keys: &'a KeyStore<W>,
        policy: &'a AccessPolicy,
    ) -> Result<Self> {
        let h = volume.header();
        if h.stage != Stage::ServerEncrypted {
            return Err(Error::WrongStage {
                expected: Stage::ServerEncrypted.name(),
                found: h.stage.name(),
            });
        }
        let params = h.params_bundle()?;
        let shared_e1 = match h.layout {
            Layout::SharedE1 => Some(h.shared_e1(&params)?),
            Layout::PerVoxelE1 => None,
        };
        let grid = Grid::of_header(h)?;
        Ok(Self {
            volume,
            params,
            shared_e1,
            keys,
            policy,
            seal: None,
            grid,
            limits: crate::RenderLimits::DEFAULT,
        })
    }

    /// The same cloud with its seal key, the secret that opens the
    /// permutation seeds users seal to it (the KMA made it; SECURITY.md).
    pub fn with_seal_key(mut self, key: &'a crate::SealSecretKey) -> Self {
        self.seal = Some(key);
        self
    }

    /// The same cloud with other bounds on one render.
    pub fn with_limits(mut self, limits: crate::RenderLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The volume's public params.
    pub fn params(&self) -> &ParamsBundle<H, L> {
        &self.params
    }

    /// The error for a ray whose products failed the unit check: validates
    /// its samples' records one batch at a time to name the bad voxel (a
    /// slow path taken only for corrupt files).
    fn locate_bad_record(&self, samples: &[crate::sampling::Sample]) -> Error {
        let eb = Element::<L>::BYTES;
        for s in samples {
            for o in self.grid.corner_offsets() {
                let v = (s.base + o) as u64;
                // A record is its colour elements, then as many opacity ones.
                let check = self.volume.record(v).map_err(Error::from).and_then(|r| {
                    let half = r.len() / 2;
                    for (i, e) in r.chunks_exact(eb).enumerate() {
                        if i * eb < half {
                            self.params.colour.element_from_bytes(e)?;
                        } else {
                            self.params.opacity.element_from_bytes(e)?;
                        }
                    }
                    Ok(())
                });
                if let Err(e) = check {
                    return match e {
                        Error::Crypto(source) => crypt3d_format::Error::Crypto {
                            at: Location::Voxel(v),
                            source,
                        }
                        .into(),
                        other => other,
                    };
                }
            }
        }
        Error::Mismatch("a ray's products are not units, but each of its records is")
    }

    /// Ray-dependent rendering for one request, in memory: see
    /// [`PublicCloud::render_to`], which streams the same bytes.
    pub fn render(&self, req: &RenderRequest) -> Result<PartialRender> {
        let bytes = self.render_to(req, Cursor::new(Vec::new()), |_, _| {})?;
        PartialRender::decode(bytes.get_ref(), usize::MAX)
    }

    /// Ray-dependent rendering for one request: access check, ray casting,
    /// interpolation on ciphertexts, pre-decryption for the requesting
    /// user, ray permutation. The partial render is written to `out` ray by
    /// ray ([`PartialRenderWriter`]), [`RENDER_BATCH`] neighbouring rays
    /// rendered in parallel at a time and each written at its permuted slot,
    /// so memory holds one batch, not the render, and a batch reads one
    /// slab of the volume; `progress(done, total)` is called after each
    /// batch.
    pub fn render_to<Wr: Write + Seek>(
        &self,
        req: &RenderRequest,
        out: Wr,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Wr> {
        let (job, head) = self.prepare(req)?;
        let mut writer = PartialRenderWriter::new(&head, out)?;
        // Batches go in pixel order, each ray to its permuted slot: a batch
        // of neighbouring rays reads a slab of the volume, not all of it.
        let mut slot_of = vec![0usize; job.perm.len()];
        for (slot, pixel) in job.perm.iter().enumerate() {
            slot_of[*pixel as usize] = slot;
        }
        let total = job.perm.len();
        let mut done = 0;
        while done < total {
            let n = RENDER_BATCH.min(total - done);
            let rays = par::map_indexed(n, |i| job.ray(slot_of[done + i]));
            for (i, r) in rays.into_iter().enumerate() {
                writer.write_ray_at(slot_of[done + i], &r?)?;
            }
            done += n;
            progress(done as u64, total as u64);
        }
        writer.finish()
    }

    /// Volume Renderer, streaming: the partial render written to `out` in
    /// slot order, front to back, [`RENDER_BATCH`] rays at a time, with
    /// `out` flushed after each batch, so that the private cloud can
    /// receive (and composite) each batch while the next is rendered. The
    /// bytes are [`PublicCloud::render_to`]'s. The order rays are produced
    /// and sent in is the permuted one: it tells a receiver nothing of
    /// where a ray's pixel is (a batch is 64 pixels drawn from the whole
    /// image, so it reads more of the volume than a batch of neighbours).
    pub fn render_stream<Wr: Write>(
        &self,
        req: &RenderRequest,
        out: Wr,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Wr> {
        let (job, head) = self.prepare(req)?;
        let mut writer = PartialRenderWriter::new(&head, out)?;
        writer.flush()?;
        let total = job.perm.len();
        let mut done = 0;
        while done < total {
            let n = RENDER_BATCH.min(total - done);
            let rays = par::map_indexed(n, |i| job.ray(done + i));
            for r in rays {
                writer.write_ray(&r?)?;
            }
            writer.flush()?;
            done += n;
            progress(done as u64, total as u64);
        }
        writer.finish()
    }

    /// The partial render's head for `req`, checked as
    /// [`PublicCloud::render`] checks the request, without rendering a
    /// ray: what a scale-out gatherer writes before the pieces
    /// [`PublicCloud::render_slots`] makes.
    pub fn head(&self, req: &RenderRequest) -> Result<PartialRenderHead> {
        Ok(self.prepare(req)?.1)
    }

    /// Rays of the permuted slots `first .. first + count` only, their
    /// samples in slot order, concatenated: the bytes those rays have in
    /// [`PublicCloud::render_stream`]'s output, so that the head followed
    /// by every range's piece, in order, is that output byte for byte.
    /// Rendered [`RENDER_BATCH`] rays at a time in parallel;
    /// `progress(done, count)` is called after each batch. A range past
    /// the last slot is refused.
    pub fn render_slots(
        &self,
        req: &RenderRequest,
        first: usize,
        count: usize,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Vec<u8>> {
        let (job, head) = self.prepare(req)?;
        let lengths = head.ray_lengths();
        let end = first
            .checked_add(count)
            .filter(|e| *e <= lengths.len())
            .ok_or(Error::Stream("a range of slots past the render's last"))?;
        let bytes: u64 = lengths[first..end]
            .iter()
            .map(|l| u64::from(*l) * head.sample_bytes() as u64)
            .sum();
        let mut out = Vec::new();
        out.try_reserve_exact(bytes as usize)
            .map_err(|_| Error::Stream("a range of slots larger than memory"))?;
        let mut done = 0;
        while done < count {
            let n = RENDER_BATCH.min(count - done);
            for r in par::map_indexed(n, |i| job.ray(first + done + i)) {
                out.extend_from_slice(&r?);
            }
            done += n;
            progress(done as u64, count as u64);
        }
        Ok(out)
    }

    /// What answering `req` will take, without rendering: the request is
    /// checked as [`PublicCloud::render`] checks it (access, keys, limits:
    /// a request over [`crate::RenderLimits::max_samples`] is refused here),
    /// then its rays' samples are counted.
    pub fn plan(&self, req: &RenderRequest) -> Result<RenderPlan> {
        Ok(self.plan_of(&self.prepare(req)?.1))
    }

    /// The plan of a prepared request, from its head.
    fn plan_of(&self, head: &PartialRenderHead) -> RenderPlan {
        let pixels = head.ray_lengths().len() as u64;
        let element = head.element_bytes() as u64;
        let pixel_ct = match self.volume.header().layout {
            Layout::SharedE1 => element,
            Layout::PerVoxelE1 => 2 * element,
        };
        RenderPlan {
            rays: pixels,
            samples: head.ray_lengths().iter().map(|l| u64::from(*l)).sum(),
            // Samples, plus each ray's length and the head's params and e1s.
            partial_bytes: head.samples_len() + 5 * pixels + 10 * element + 256,
            // A ciphertext, a weight sum and a transmittance per pixel.
            image_bytes: pixels * (pixel_ct + 20) + 6 * element + 256,
        }
    }

    /// Times this machine on the request's own work: renders (and drops)
    /// the first rays of `req` in permuted order, in parallel as
    /// [`PublicCloud::render_to`] does, until about `target_samples`
    /// samples are done. Returns the request's [`PublicCloud::plan`] (the
    /// request checked and its rays counted once for both) and `(samples,
    /// seconds)`; `seconds / samples × plan.samples` estimates the whole
    /// render.
    pub fn calibrate(
        &self,
        req: &RenderRequest,
        target_samples: u64,
    ) -> Result<(RenderPlan, (u64, f64))> {
        let (job, head) = self.prepare(req)?;
        let plan = self.plan_of(&head);
        let t = std::time::Instant::now();
        let (mut rays, mut samples) = (0usize, 0u64);
        for l in head.ray_lengths() {
            if samples >= target_samples.max(1) {
                break;
            }
            rays += 1;
            samples += u64::from(*l);
        }
        for r in par::map_indexed(rays, |i| job.ray(i)) {
            r?;
        }
        Ok((plan, (samples, t.elapsed().as_secs_f64())))
    }

    /// The checked request's ray job and the partial render's head (every
    /// ray's length, the samples within the limits).
    fn prepare(&self, req: &RenderRequest) -> Result<(RayJob<'_, 'a, H, L, W>, PartialRenderHead)> {
        let sk = self.authorise(req)?;
        let job = RayJob::new(self, req, sk)?;
        let ray_lengths = par::map_indexed(job.perm.len(), |slot| job.length(slot));
        self.limits
            .check_samples(ray_lengths.iter().map(|l| u64::from(*l)).sum())?;
        let head = job.head(req, ray_lengths)?;
        Ok((job, head))
    }

    /// Access Request Processor: the user is in the policy and holds server
    /// keys of this volume's params, the request names them too, the view
    /// is valid and within the limits, and per-pixel mode has a per-voxel
    /// volume. Returns the user's server keys.
    fn authorise(&self, req: &RenderRequest) -> Result<&'a ServerKeyBundle<W>> {
        let user = req.user();
        if !self.policy.allows(user) {
            return Err(Error::Unauthorized { user: user.into() });
        }
        let sk = user_keys(self.keys, user, &self.params)?;
        let h = self.volume.header();
        h.check_keys(&self.params, req.fingerprints())
            .map_err(|_| Error::Mismatch("the request's keys do not belong to this volume"))?;
        h.check_keys(
            &self.params,
            [sk.colour.fingerprint(), sk.opacity.fingerprint()],
        )?;
        h.check_profile(sk.profile()?)?;
        if req.enrolment() != sk.enrolment_id(user) {
            return Err(Error::EarlierEnrolment { user: user.into() });
        }
        self.limits.check_pixels(req.view().pixels() as u64)?;
        if req.colour_predecryption() == ColourPredecryption::PerPixel
            && h.layout == Layout::SharedE1
        {
            return Err(Error::Mismatch(
                "per-pixel colour pre-decryption needs a per-voxel-layout volume",
            ));
        }
        Ok(sk)
    }
    /// Per-pixel colour pre-decryption: pre-decrypts the private cloud's
    /// composited pixels for the user of `rendered`, the request this cloud
    /// rendered them for. The pixels must answer that request (user, id,
    /// image size, per-pixel mode, this volume's colour params) and the
    /// user must still be allowed and hold keys: a user revoked after the
    /// render gets nothing. A caller should accept one pre-decryption per
    /// rendered request (the CLI deletes its record of the render), so that
    /// this is not a pre-decryption service for arbitrary ciphertexts.
    pub fn predecrypt_pixels(
        &self,
        req: &PixelPredecryptionRequest,
        rendered: &RenderRequest,
    ) -> Result<PredecryptedPixels> {
        let head = req.header();
        let user = head.user();
        if rendered.user() != user
            || rendered.request_id() != head.request_id()
            || rendered.digest()? != head.request_digest()
        {
            return Err(Error::Mismatch(
                "the pixels answer another request than the one rendered",
            ));
        }
        if rendered.colour_predecryption() != ColourPredecryption::PerPixel {
            return Err(Error::Mismatch(
                "the rendered request pre-decrypts colour per sample, not per pixel",
            ));
        }
        if head.width() != rendered.view().width || head.height() != rendered.view().height {
            return Err(Error::Mismatch("the pixels are for another image size"));
        }
        if !self.policy.allows(user) {
            return Err(Error::Unauthorized { user: user.into() });
        }
        let sk = user_keys(self.keys, user, &self.params)?;
        let pc = &self.params.colour;
        if head.modulus_bits() != self.volume.header().modulus_bits
            || req.colour_params() != pc.to_bytes()
        {
            return Err(Error::Mismatch(
                "the pixels belong to another volume's keys",
            ));
        }
        pc.check_fingerprint(&sk.colour.fingerprint())?;
        let eb = Element::<L>::BYTES;
        let n = req.pixels().len() / (2 * eb);
        // Groups of eight pixels share one call, which runs their eight
        // powers at once where the CPU can; an unreadable pixel is named.
        const GROUP: usize = 8;
        let out = par::map_indexed(n.div_ceil(GROUP), |g| -> Result<Vec<u8>> {
            let range = g * GROUP..n.min((g + 1) * GROUP);
            let cts = range
                .clone()
                .map(|j| {
                    let b = &req.pixels()[j * 2 * eb..(j + 1) * 2 * eb];
                    let at = |e| {
                        super::element_error(
                            MessageKind::PixelPredecryptionRequest,
                            Field::Pixel,
                            Some(j as u64),
                            e,
                        )
                    };
                    Ok(crypt3d_core::Ciphertext::new(
                        pc.element_from_bytes(&b[..eb]).map_err(at)?,
                        pc.element_from_bytes(&b[eb..]).map_err(at)?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?;
            let mut px = vec![0u8; 2 * eb * cts.len()];
            for (c, out) in pc
                .predecrypt_many(&cts, &sk.colour)
                .into_iter()
                .zip(px.chunks_exact_mut(2 * eb))
            {
                let c = c?;
                put(&c.e1, &mut out[..eb])?;
                put(&c.e2, &mut out[eb..])?;
            }
            Ok(px)
        });
        let mut pixels = Vec::with_capacity(req.pixels().len());
        for px in out {
            pixels.extend_from_slice(&px?);
        }
        PredecryptedPixels::new(head.clone(), pixels)
    }
}

/// Shared layout: the prepared colour pre-decryption factor of a sample's
/// e1-part, `(e1^{2^{3q}})^{-x_{j2}}`, and that e1-part itself, per
/// instance (colour, opacity), computed once per request. (Opacity is not
/// pre-decrypted: the private cloud decrypts it with the opacity key.)
struct SharedFactors<const L: usize> {
    colour: crypt3d_core::ProductFactor<L>,
    e1: [Element<L>; 2],
}

/// Per-voxel layout: the colour and opacity params' prepared products of
/// exponents summing to 2^{3q} (the interpolation weights), the conversions
/// folded in.
struct PerVoxelProducts<const L: usize> {
    colour: crypt3d_core::ProductFactor<L>,
    opacity: crypt3d_core::ProductFactor<L>,
}

/// A request's prepared products, by layout.
enum Prepared<const L: usize> {
    Shared(SharedFactors<L>),
    PerVoxel(PerVoxelProducts<L>),
}

/// Everything one request's rays share: the view, the permutation, the
/// user's server keys and the prepared products.
struct RayJob<'c, 'a, const H: usize, const L: usize, const W: usize> {
    cloud: &'c PublicCloud<'a, H, L, W>,
    view: crate::View,
    fixed: crypt3d_core::FixedPoint,
    perm: Vec<u32>,
    sk: &'a ServerKeyBundle<W>,
    prepared: Prepared<L>,
    per_pixel: bool,
}

impl<'c, 'a, const H: usize, const L: usize, const W: usize> RayJob<'c, 'a, H, L, W> {
    fn new(
        cloud: &'c PublicCloud<'a, H, L, W>,
        req: &RenderRequest,
        sk: &'a ServerKeyBundle<W>,
    ) -> Result<Self> {
        let fixed = cloud.volume.header().fixed_point();
        // Interpolation weights sum to 2^{3q}: prepared products.
        let sum = 1u64 << (3 * fixed.weight_bits);
        let (pc, po) = (&cloud.params.colour, &cloud.params.opacity);
        let prepared = match cloud.shared_e1 {
            Some([e1c, e1o]) => {
                let (k, kbits) = sample_e1_exponent(&fixed);
                Prepared::Shared(SharedFactors {
                    colour: pc
                        .predecryption_factor(&e1c, &sk.colour)?
                        .pow_bounded(k, kbits)?
                        .for_products(sum)?,
                    e1: [
                        pc.pow_element_bounded(&e1c, k, kbits)?,
                        po.pow_element_bounded(&e1o, k, kbits)?,
                    ],
                })
            }
            None => Prepared::PerVoxel(PerVoxelProducts {
                colour: pc.product_factor(sum)?,
                opacity: po.product_factor(sum)?,
            }),
        };
        let mut seed = req.open_seed(cloud.seal.ok_or(Error::NoSealKey)?)?;
        let perm = permutation(req.view().pixels(), &seed);
        zeroize::Zeroize::zeroize(&mut seed.0);
        Ok(Self {
            cloud,
            view: *req.view(),
            fixed,
            perm,
            sk,
            prepared,
            per_pixel: req.colour_predecryption() == ColourPredecryption::PerPixel,
        })
    }

    /// Bytes of one sample in the partial render.
    fn sample_bytes(&self) -> usize {
        let elements = match self.prepared {
            Prepared::Shared(_) => 2,
            Prepared::PerVoxel(_) => 4,
        };
        elements * Element::<L>::BYTES
    }

    /// The samples of the ray at permuted `slot`.
    fn samples(&self, slot: usize) -> Vec<crate::sampling::Sample> {
        let (px, py) = crate::render::pixel_xy(&self.view, self.perm[slot] as usize);
        ray_samples(
            &self.view,
            &self.cloud.grid,
            px,
            py,
            self.fixed.weight_bits,
            self.fixed.max_samples,
        )
    }

    /// How many samples slot `slot`'s ray has, without sampling it.
    fn length(&self, slot: usize) -> u32 {
        let (px, py) = crate::render::pixel_xy(&self.view, self.perm[slot] as usize);
        crate::sampling::ray_length(&self.view, &self.cloud.grid, px, py, self.fixed.max_samples)
    }

    /// The partial render's head.
    fn head(&self, req: &RenderRequest, ray_lengths: Vec<u32>) -> Result<PartialRenderHead> {
        let h = self.cloud.volume.header();
        let (pc, po) = (&self.cloud.params.colour, &self.cloud.params.opacity);
        let header = wire::Header {
            user: req.user().to_owned(),
            request_id: req.request_id(),
            request_digest: req.digest()?,
            modulus_bits: h.modulus_bits,
            layout: MessageLayout::from(h.layout),
            colour_predecryption: req.colour_predecryption(),
            fixed: self.fixed,
            slot_bits: u32::from(h.slot_bits),
            width: self.view.width,
            height: self.view.height,
        };
        PartialRenderHead::try_from(wire::PartialRenderHead {
            header,
            params: [pc.to_bytes(), po.to_bytes()],
            sample_e1: match &self.prepared {
                Prepared::Shared(f) => [f.e1[0].to_bytes(), f.e1[1].to_bytes()],
                Prepared::PerVoxel(_) => [Vec::new(), Vec::new()],
            },
            ray_lengths,
        })
    }

    /// The eight corner records of a sample.
    fn records(&self, s: &crate::sampling::Sample) -> Result<[&'a [u8]; 8]> {
        let mut recs: [&[u8]; 8] = [&[]; 8];
        for (r, o) in recs.iter_mut().zip(self.cloud.grid.corner_offsets()) {
            *r = self.cloud.volume.record((s.base + o) as u64)?;
        }
        Ok(recs)
    }

    /// The samples of the ray at `slot`, interpolated on ciphertexts and
    /// pre-decrypted, as the partial render's bytes.
    fn ray(&self, slot: usize) -> Result<Vec<u8>> {
        let samples = self.samples(slot);
        let mut out = vec![0u8; samples.len() * self.sample_bytes()];
        match &self.prepared {
            Prepared::Shared(f) => self.shared_ray(f, &samples, &mut out)?,
            Prepared::PerVoxel(f) => self.per_voxel_ray(f, &samples, &mut out)?,
        }
        Ok(out)
    }

    /// The interpolation terms of sample `s`: for element `k` of the corner
    /// records (range-checked candidates of params `p`), each corner with
    /// its trilinear weight. Errors name the sample's base voxel.
    #[allow(clippy::type_complexity)]
    fn corner_terms(
        &self,
        s: &crate::sampling::Sample,
    ) -> Result<
        impl Fn(&crypt3d_core::Params<H, L>, usize) -> Result<[(crypt3d_core::Candidate<L>, u64); 8]>,
    > {
        let eb = Element::<L>::BYTES;
        let w = corner_weights(s.t, self.fixed.weight_bits);
        let recs = self.records(s)?;
        let base = s.base as u64;
        Ok(move |p: &crypt3d_core::Params<H, L>, k: usize| {
            let mut t = [(crypt3d_core::Candidate::from(Element::ONE), 0u64); 8];
            for ((dst, r), wk) in t.iter_mut().zip(recs).zip(w) {
                *dst = (
                    p.candidate_from_bytes(&r[k * eb..(k + 1) * eb])
                        .map_err(|source| crypt3d_format::Error::Crypto {
                            at: Location::Voxel(base),
                            source,
                        })?,
                    wk,
                );
            }
            Ok(t)
        })
    }

    /// Shared layout: each sample's `e2` products with the prepared
    /// pre-decryption factors. Records are only range-checked here; the
    /// unit check is done once per ray on the products (a product is a unit
    /// exactly when every base with a non-zero weight is).
    fn shared_ray(
        &self,
        f: &SharedFactors<L>,
        samples: &[crate::sampling::Sample],
        out: &mut [u8],
    ) -> Result<()> {
        let eb = Element::<L>::BYTES;
        let (pc, po) = (&self.cloud.params.colour, &self.cloud.params.opacity);
        let mut ray_c = Vec::with_capacity(samples.len());
        let mut ray_o = Vec::with_capacity(samples.len());
        for s in samples {
            let terms = self.corner_terms(s)?;
            // The interpolation weights are public to this party, so the
            // variable-time products are fine.
            ray_c.push(f.colour.apply_product_vartime(&terms(pc, 0)?)?);
            ray_o.push(po.multi_pow_candidates_vartime(&terms(po, 1)?));
        }
        if pc.confirm_units_slice(&ray_c).is_err() || po.confirm_units_slice(&ray_o).is_err() {
            return Err(self.cloud.locate_bad_record(samples));
        }
        for ((c, o), bytes) in ray_c.iter().zip(&ray_o).zip(out.chunks_exact_mut(2 * eb)) {
            c.write_bytes(&mut bytes[..eb])?;
            o.write_bytes(&mut bytes[eb..])?;
        }
        Ok(())
    }

    /// Per-voxel layout: each sample's colour and opacity ciphertexts, the
    /// weighted products of its eight corners, the colour pre-decrypted in
    /// per-sample mode (the opacity never: the private cloud decrypts it),
    /// into `out` (`e1_C ‖ e2_C ‖ e1_A ‖ e2_A` per sample). As in the shared
    /// layout, records are only range-checked per sample and the products
    /// are unit-checked once per ray and instance (a product is a unit
    /// exactly when every base with a non-zero weight is): one gcd per ray
    /// instead of four per sample.
    fn per_voxel_ray(
        &self,
        f: &PerVoxelProducts<L>,
        samples: &[crate::sampling::Sample],
        out: &mut [u8],
    ) -> Result<()> {
        use crypt3d_core::Candidate;
        let eb = Element::<L>::BYTES;
        let (pc, po) = (&self.cloud.params.colour, &self.cloud.params.opacity);
        let mut colour: Vec<Candidate<L>> = Vec::with_capacity(2 * samples.len());
        let mut opacity: Vec<Candidate<L>> = Vec::with_capacity(2 * samples.len());
        for s in samples {
            let terms = self.corner_terms(s)?;
            // Public interpolation weights: variable-time products are fine
            // (the prepared form of `multi_pow_candidates_vartime`).
            let prod = |pf: &crypt3d_core::ProductFactor<L>,
                        p: &crypt3d_core::Params<H, L>,
                        k: usize|
             -> Result<Candidate<L>> {
                Ok(pf.apply_product_vartime(&terms(p, k)?)?)
            };
            colour.extend([prod(&f.colour, pc, 0)?, prod(&f.colour, pc, 1)?]);
            opacity.extend([prod(&f.opacity, po, 2)?, prod(&f.opacity, po, 3)?]);
        }
        if pc.confirm_units_slice(&colour).is_err() || po.confirm_units_slice(&opacity).is_err() {
            return Err(self.cloud.locate_bad_record(samples));
        }
        for ((c, o), bytes) in colour
            .chunks_exact(2)
            .zip(opacity.chunks_exact(2))
            .zip(out.chunks_exact_mut(4 * eb))
        {
            if self.per_pixel {
                // The colour stays under the master key (pre-decrypted
                // once per pixel, after compositing).
                c[0].write_bytes(&mut bytes[..eb])?;
                c[1].write_bytes(&mut bytes[eb..2 * eb])?;
            } else {
                let [e1, e2] = pc.confirm_units(&[c[0], c[1]])?;
                let cc = pc.predecrypt(&crypt3d_core::Ciphertext::new(e1, e2), &self.sk.colour)?;
                put(&cc.e1, &mut bytes[..eb])?;
                put(&cc.e2, &mut bytes[eb..2 * eb])?;
            }
            o[0].write_bytes(&mut bytes[2 * eb..3 * eb])?;
            o[1].write_bytes(&mut bytes[3 * eb..])?;
        }
        Ok(())
    }
}
