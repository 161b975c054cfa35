//! Public Cloud Server directory: the Key Store (`keystore.3dk`), the
//! Volume Store (`volumes/NAME.3dcv`), the Policy Store
//! (`policies/NAME.3dk`) and the records of per-pixel renders awaiting
//! their pixels (`renders/ID.3dk`). Every change runs under the
//! directory's lock.

use std::{
    collections::BTreeSet,
    io::{Read, Seek, SeekFrom},
    path::{Path, PathBuf},
};

use crypt3d_core::KeyStore;
use crypt3d_format::{ChunkReader, Limits, Stage, VolumeStream, VolumeView};
use crypt3d_render::{
    RenderLimits, SealSecretKey,
    messages::{
        ColourPredecryption, MAX_REQUEST_BYTES, Message, PartialRenderHead,
        PixelPredecryptionRequest, RenderRequest,
    },
    parties::{AccessPolicy, PublicCloud, RenderPlan, store_direct_volume_from, store_volume_from},
};
use serde::{Deserialize, Serialize};

pub mod rules;

pub use rules::{Admission, Catalogue, Uploader};

use crate::{
    Error, Result,
    container::{self, Kind},
    fsio::{self, AtomicFile, DirLock, Staged},
    mapped::Mapped,
    names::check_name,
    user::MAX_MESSAGE,
};

/// What the public cloud keeps of a per-pixel render until its pixels are
/// pre-decrypted: which volume, and the request (encoded).
#[derive(Serialize, Deserialize)]
struct RenderRecord {
    volume: String,
    request: Vec<u8>,
}

/// What `store` did.
#[derive(Debug)]
pub struct Stored {
    /// Where the volume is stored.
    pub path: PathBuf,
    /// Who may render it now.
    pub policy: AccessPolicy,
    /// Whether an earlier volume of that name (same owner) was replaced.
    pub replaced: bool,
}

/// A public cloud's directory.
#[derive(Debug, Clone)]
pub struct PublicCloudDir {
    dir: PathBuf,
}

impl PublicCloudDir {
    /// The public cloud at `dir` (created owner-only when first written).
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Takes the directory's lock (creating the directory if needed).
    pub fn lock(&self) -> Result<DirLock> {
        DirLock::party(&self.dir)
    }

    fn keystore_path(&self) -> PathBuf {
        self.dir.join("keystore.3dk")
    }

    fn writers_path(&self) -> PathBuf {
        self.dir.join("writers.3dk")
    }

    /// The seal key file (`seal.3dk`): the secret that opens the
    /// permutation seeds users seal to this cloud.
    pub fn seal_path(dir: &Path) -> PathBuf {
        dir.join("seal.3dk")
    }

    /// This cloud's seal key (from the KMA): [`Error::Missing`] for a
    /// directory set up by an older release.
    pub fn load_seal(&self) -> Result<SealSecretKey> {
        load_seal(&self.dir)
    }

    /// Stores the KMA's seal key here, unless this cloud holds it already
    /// (another key is refused: this directory is another KMA's cloud).
    /// Callers hold the lock.
    pub(crate) fn ensure_seal(&self, key: &SealSecretKey, bits: u32) -> Result<()> {
        save_seal_into(&self.dir, key, bits)
    }

    /// The trusted writers: owners whose volumes this cloud accepts already
    /// server-encrypted (callers hold the lock to change them).
    pub fn load_writers(&self, bits: u32) -> Result<BTreeSet<String>> {
        Ok(
            container::load_optional(&self.writers_path(), Kind::Writers, bits)?
                .unwrap_or_default(),
        )
    }

    /// Replaces the trusted writers (callers hold the lock).
    pub(crate) fn save_writers(&self, writers: &BTreeSet<String>, bits: u32) -> Result<()> {
        container::save(&self.writers_path(), Kind::Writers, bits, writers)
    }

    /// Where volume `name` is stored.
    pub fn volume_path(&self, name: &str) -> Result<PathBuf> {
        check_name(name, "volume name")?;
        Ok(self.dir.join("volumes").join(format!("{name}.3dcv")))
    }

    fn policy_path(&self, name: &str) -> Result<PathBuf> {
        check_name(name, "volume name")?;
        Ok(self.dir.join("policies").join(format!("{name}.3dk")))
    }

    fn record_path(&self, request_id: &[u8; 16]) -> PathBuf {
        let hex: String = request_id.iter().map(|b| format!("{b:02x}")).collect();
        self.dir.join("renders").join(format!("{hex}.3dk"))
    }

    /// The Key Store (empty if none was written yet).
    pub fn load_keystore<const W: usize>(&self, bits: u32) -> Result<KeyStore<W>> {
        Ok(
            container::load_optional(&self.keystore_path(), Kind::KeyStore, bits)?
                .unwrap_or_default(),
        )
    }

    /// Replaces the Key Store (callers hold the lock).
    pub(crate) fn save_keystore<const W: usize>(
        &self,
        store: &KeyStore<W>,
        bits: u32,
    ) -> Result<()> {
        container::save(&self.keystore_path(), Kind::KeyStore, bits, store)
    }

    /// The modulus size of a stored volume.
    pub fn volume_bits(&self, name: &str) -> Result<u32> {
        let (m, path) = self.map_volume(name)?;
        Ok(parse_volume(&m, &path)?.header().modulus_bits)
    }

    /// `store` (Store Keeper): re-encrypts a user-encrypted volume into the
    /// Volume Store under `name` and records who may render it (its owner
    /// always, and `allow`). An existing `name` is refused unless
    /// `replace` and the new file has the same owner; a replacement keeps
    /// the volume's access list (adding `allow`). A volume written already
    /// server-encrypted (direct ingest) is accepted only from a trusted
    /// writer (`kma add-writer`) and is validated instead of re-encrypted
    /// (every chunk checksum and ciphertext element, its params and
    /// profile against the Key Store's). The re-encryption runs
    /// without the lock, into a staging file; the check, the rename and
    /// the policy are done under it, so a reader never sees a half-written
    /// volume and two stores of one name cannot interleave. The size is
    /// the volume's.
    pub fn store(
        &self,
        name: &str,
        input: &Path,
        allow: &[String],
        replace: bool,
        progress: impl FnMut(u64, u64),
    ) -> Result<Stored> {
        // The header is read once: it gives the size, then the volume
        // streams from where it stopped.
        let incoming = IncomingVolume::open_file(input)?;
        crate::with_size!(
            incoming.info().modulus_bits,
            Self::store_at,
            (self, name, incoming, allow, replace, progress)
        )
    }

    fn store_at<const H: usize, const L: usize, const W: usize>(
        &self,
        name: &str,
        incoming: IncomingVolume<std::io::BufReader<std::fs::File>>,
        allow: &[String],
        replace: bool,
        progress: impl FnMut(u64, u64),
    ) -> Result<Stored> {
        check_name(name, "volume name")?;
        for u in allow {
            check_name(u, "user id")?;
        }
        let out = self.volume_path(name)?;
        let info = incoming.info().clone();
        let bits = info.modulus_bits;
        let keys = {
            let _lock = self.lock()?;
            let _ = rules::admit_volume(
                &mut self.catalogue(bits),
                name,
                &info,
                Uploader::Operator,
                replace,
            )?;
            self.load_keystore::<W>(bits)?
        };
        fsio::ensure_private_dir(&self.dir.join("volumes"))?;
        fsio::ensure_private_dir(&self.dir.join("policies"))?;
        let staged = Staged::new(&out)?;
        // The writer check was made above, under the lock, and is made
        // again below.
        incoming.ingest::<H, L, W>(&keys, |_| true, &staged.staging, progress)?;
        let _lock = self.lock()?;
        let mut catalogue = self.catalogue(bits);
        let admitted =
            rules::admit_volume(&mut catalogue, name, &info, Uploader::Operator, replace)?;
        let policy = rules::grant_stored(&mut catalogue, name, &admitted, allow)?;
        staged.commit(&out)?;
        Ok(Stored {
            path: out,
            policy,
            replaced: admitted.replaces.is_some(),
        })
    }

    /// `policy`: changes who may render volume `name`; returns the
    /// resulting access list ([`rules::change_grants`]: the owner cannot be
    /// denied, only enrolled users are granted, a change of nothing is
    /// refused).
    pub fn set_policy(
        &self,
        name: &str,
        allow: &[String],
        deny: &[String],
    ) -> Result<AccessPolicy> {
        check_name(name, "volume name")?;
        let _lock = self.lock()?;
        let path = self.volume_path(name)?;
        if std::fs::symlink_metadata(&path).is_err() {
            return Err(Error::NoSuchVolume { name: name.into() });
        }
        let bits = volume_file_bits(&path)?;
        rules::change_grants(
            &mut self.catalogue(bits),
            name,
            Uploader::Operator,
            allow,
            deny,
        )
    }

    /// This directory as the rules' [`Catalogue`], for modulus size `bits`
    /// (callers hold the lock).
    pub fn catalogue(&self, bits: u32) -> DirCatalogue<'_> {
        DirCatalogue { dir: self, bits }
    }

    /// The stored volume `name`, mapped.
    fn map_volume(&self, name: &str) -> Result<(Mapped, PathBuf)> {
        let path = self.volume_path(name)?;
        if std::fs::symlink_metadata(&path).is_err() {
            return Err(Error::NoSuchVolume { name: name.into() });
        }
        Ok((Mapped::open(&path)?, path))
    }

    /// `render` (Access Request Processor + Volume Renderer): the user's
    /// request → a partial render for the private cloud, streamed ray
    /// batch by ray batch into `out` (written atomically, owner-only); the
    /// mapped volume's pages are released after each batch, so memory
    /// stays bounded by a batch. `progress(done, total)` counts rays.
    /// Returns the bytes written.
    pub fn render(
        &self,
        name: &str,
        request: &[u8],
        out: &Path,
        progress: impl FnMut(u64, u64),
    ) -> Result<u64> {
        self.render_planned(
            name,
            request,
            out,
            RenderLimits::DEFAULT,
            |_| Ok(()),
            progress,
        )
    }

    /// [`PublicCloudDir::render`] within `limits`, telling `before` what the
    /// render will take before it starts: the request is checked and its
    /// samples counted (a request over `limits` is refused here), this
    /// machine is timed on its first rays ([`PublicCloud::calibrate`]), and
    /// the free space for the partial render is checked. `before` may
    /// refuse (its error is returned and nothing is written).
    /// The size is the stored volume's.
    pub fn render_planned(
        &self,
        name: &str,
        request: &[u8],
        out: &Path,
        limits: RenderLimits,
        before: impl FnOnce(&RenderEstimate) -> Result<()>,
        progress: impl FnMut(u64, u64),
    ) -> Result<u64> {
        crate::with_size!(
            self.volume_bits(name)?,
            Self::render_planned_at,
            (self, name, request, out, limits, before, progress)
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn render_planned_at<const H: usize, const L: usize, const W: usize>(
        &self,
        name: &str,
        request: &[u8],
        out: &Path,
        limits: RenderLimits,
        before: impl FnOnce(&RenderEstimate) -> Result<()>,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<u64> {
        let req = RenderRequest::decode(request, MAX_REQUEST_BYTES)?;
        // The volume, its Key Store and policy are read under the lock (then
        // released: a render does not block revocation); the header is
        // parsed once.
        let lock = self.lock()?;
        let (m, path) = self.map_volume(name)?;
        let view = parse_volume(&m, &path)?;
        let bits = view.header().modulus_bits;
        let keys = self.load_keystore::<W>(bits)?;
        let policy = rules::authorise_render(&mut self.catalogue(bits), name, req.user())?;
        drop(lock);
        // Counted before the volume is verified: an over-limit request is
        // refused before any of the work.
        samples_within(&view, &req, limits)?;
        let seal = self.load_seal()?;
        let cloud = verified_cloud::<H, L, W>(&m, &view, &path, &keys, &policy)?
            .with_limits(limits)
            .with_seal_key(&seal);
        let (plan, calibration) = cloud.calibrate(&req, CALIBRATION_SAMPLES)?;
        let dir = out.parent().unwrap_or(Path::new("."));
        fsio::check_space(dir, "the partial render", plan.partial_bytes)?;
        before(&RenderEstimate { plan, calibration })?;
        let file = AtomicFile::create(out)?;
        let mut file = cloud.render_to(&req, file, |done, total| {
            m.release();
            progress(done, total);
        })?;
        let bytes = file
            .seek(SeekFrom::End(0))
            .map_err(|e| Error::io("writing", out, e))?;
        file.commit()?;
        if req.colour_predecryption() == ColourPredecryption::PerPixel {
            // Kept until the pixels come back for pre-decryption (once).
            let record = RenderRecord {
                volume: name.into(),
                request: request.to_vec(),
            };
            let _lock = self.lock()?;
            fsio::ensure_private_dir(&self.dir.join("renders"))?;
            container::save(
                &self.record_path(&req.request_id()),
                Kind::RenderRecord,
                bits,
                &record,
            )?;
        }
        Ok(bytes)
    }

    /// `predecrypt` (per-pixel colour pre-decryption): the private cloud's
    /// pixels of a per-pixel render this cloud made → the pixels
    /// pre-decrypted for its user, written to `out`. One pre-decryption per
    /// render: under the lock, the render's record is read, the user's
    /// access and keys checked again, `out` written, then the record
    /// deleted. The size is the pixels' header's. Returns the bytes
    /// written.
    pub fn predecrypt(&self, pixel_request: &[u8], out: &Path) -> Result<u64> {
        let (_, header) = crypt3d_render::messages::peek_header(pixel_request)?;
        crate::with_size!(
            header.modulus_bits(),
            Self::predecrypt_at,
            (self, pixel_request, out)
        )
    }

    fn predecrypt_at<const H: usize, const L: usize, const W: usize>(
        &self,
        pixel_request: &[u8],
        out: &Path,
    ) -> Result<u64> {
        let max = usize::try_from(MAX_MESSAGE).unwrap_or(usize::MAX);
        let req = PixelPredecryptionRequest::decode(pixel_request, max)?;
        let _lock = self.lock()?;
        let record_path = self.record_path(&req.header().request_id());
        let record: RenderRecord = container::load_optional(
            &record_path,
            Kind::RenderRecord,
            req.header().modulus_bits(),
        )?
        .ok_or(Error::NoPendingRender)?;
        let rendered = RenderRequest::decode(&record.request, MAX_REQUEST_BYTES)?;
        let path = self.volume_path(&record.volume)?;
        let bits = volume_file_bits(&path)?;
        let keys = self.load_keystore::<W>(bits)?;
        // Access again, now: a user denied since the render gets no pixels.
        let policy =
            rules::authorise_render(&mut self.catalogue(bits), &record.volume, rendered.user())?;
        let bytes = predecrypt_stored::<H, L, W>(&path, &keys, &policy, &rendered, &req)?;
        fsio::write_atomic(out, &bytes)?;
        std::fs::remove_file(&record_path).map_err(|e| Error::io("removing", &record_path, e))?;
        Ok(bytes.len() as u64)
    }
}

/// A public cloud's directory as the rules' [`Catalogue`]: volume owners
/// from the stored files' headers, grants in `policies/`, writers in
/// `writers.3dk`, users in the Key Store. Made by
/// [`PublicCloudDir::catalogue`], under the directory's lock.
#[derive(Debug)]
pub struct DirCatalogue<'d> {
    dir: &'d PublicCloudDir,
    bits: u32,
}

impl Catalogue for DirCatalogue<'_> {
    type Error = Error;

    fn volume_owner(&mut self, name: &str) -> Result<Option<String>> {
        let path = self.dir.volume_path(name)?;
        if std::fs::symlink_metadata(&path).is_err() {
            return Ok(None);
        }
        volume_owner(&path).map(Some)
    }

    fn grants(&mut self, name: &str) -> Result<AccessPolicy> {
        let p = self.dir.policy_path(name)?;
        if std::fs::symlink_metadata(&p).is_err() {
            return Ok(AccessPolicy::new());
        }
        // A policy keeps the size it was written at.
        let bits = container::peek_bits(&p, Kind::Policy)?;
        container::load(&p, Kind::Policy, bits)
    }

    fn set_grants(&mut self, name: &str, grants: &AccessPolicy) -> Result<()> {
        fsio::ensure_private_dir(&self.dir.dir.join("policies"))?;
        container::save(
            &self.dir.policy_path(name)?,
            Kind::Policy,
            self.bits,
            grants,
        )
    }

    fn is_writer(&mut self, id: &str) -> Result<bool> {
        Ok(self.dir.load_writers(self.bits)?.contains(id))
    }

    fn is_or_was_user(&mut self, id: &str) -> Result<bool> {
        let (active, revoked) = self.key_store_status(id)?;
        Ok(active || revoked)
    }

    fn is_user(&mut self, id: &str) -> Result<bool> {
        Ok(self.key_store_status(id)?.0)
    }
}

impl DirCatalogue<'_> {
    fn key_store_status(&self, id: &str) -> Result<(bool, bool)> {
        crate::with_size!(self.bits, key_store_status, (self.dir, self.bits, id))
    }
}

impl crate::users::KeyHolders for DirCatalogue<'_> {
    type Error = Error;

    fn holder(&self) -> &'static str {
        "at the public cloud"
    }

    fn holds_keys(&mut self, id: &str) -> Result<bool> {
        Ok(self.key_store_status(id)?.0)
    }

    fn was_revoked(&mut self, id: &str) -> Result<bool> {
        Ok(self.key_store_status(id)?.1)
    }

    fn remembers_revocations(&self) -> bool {
        true
    }

    fn drop_keys(&mut self, id: &str) -> Result<()> {
        crate::with_size!(self.bits, drop_keys, (self.dir, self.bits, id))
    }
}

/// Whether `id` is active in the Key Store (holds keys), and whether it
/// was revoked there.
fn key_store_status<const H: usize, const L: usize, const W: usize>(
    dir: &PublicCloudDir,
    bits: u32,
    id: &str,
) -> Result<(bool, bool)> {
    let store = dir.load_keystore::<W>(bits)?;
    Ok((store.is_active(id), store.is_revoked(id)))
}

/// The Key Store forgets the keys and remembers the id (`KeyStore::revoke`).
fn drop_keys<const H: usize, const L: usize, const W: usize>(
    dir: &PublicCloudDir,
    bits: u32,
    id: &str,
) -> Result<()> {
    let mut store = dir.load_keystore::<W>(bits)?;
    store.revoke(id)?;
    dir.save_keystore(&store, bits)?;
    // Nothing of the revoked user's stays for an id enrolled again: its
    // grants go from every volume's policy.
    let Ok(rd) = std::fs::read_dir(dir.dir.join("policies")) else {
        return Ok(());
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.extension().is_none_or(|x| x != "3dk") {
            continue;
        }
        let bits = container::peek_bits(&p, Kind::Policy)?;
        let mut policy: AccessPolicy = container::load(&p, Kind::Policy, bits)?;
        if policy.allows(id) {
            policy.deny(id);
            container::save(&p, Kind::Policy, bits, &policy)?;
        }
    }
    Ok(())
}

/// What a volume file's header says publicly: enough for a catalogue
/// (dimensions and spacing are not secret: SECURITY.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumeInfo {
    /// The owner the file names.
    pub owner: String,
    /// Bits of n.
    pub modulus_bits: u32,
    /// Voxels along x, y, z.
    pub dims: [u32; 3],
    /// Voxel spacing along x, y, z.
    pub spacing: [f32; 3],
    /// `shared` or `per-voxel`.
    pub layout: String,
    /// Whether it was written already server-encrypted (direct ingest).
    pub direct: bool,
    /// Directions of the index axes in patient space
    /// ([`crypt3d_render::Orientation::to_text`]); absent: the identity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<String>,
}

impl VolumeInfo {
    /// The volume's orientation (the identity when it records none or an
    /// unreadable one: a catalogue entry is informative, the stored file's
    /// own header is what the public cloud renders with).
    pub fn orientation(&self) -> crypt3d_render::Orientation {
        crypt3d_render::Orientation::from_text_or_identity(self.orientation.as_deref())
    }

    /// The volume's physical size along its index axes, `(d − 1)·spacing`.
    pub fn extent(&self) -> [f64; 3] {
        crypt3d_render::sampling::physical_extent(self.dims, self.spacing)
    }

    fn of(view: &VolumeView<'_>) -> Self {
        Self::of_header(view.header())
    }

    fn of_header(h: &crypt3d_format::Header) -> Self {
        Self {
            owner: h.owner.clone(),
            modulus_bits: h.modulus_bits,
            dims: h.dims,
            spacing: h.spacing,
            orientation: h
                .metadata(crypt3d_render::sampling::ORIENTATION_KEY)
                .map(str::to_string),
            layout: match h.layout {
                crypt3d_format::Layout::SharedE1 => "shared".into(),
                _ => "per-voxel".into(),
            },
            direct: h.stage == Stage::ServerEncrypted,
        }
    }
}

/// The public cloud's seal key in the directory `dir` (a public cloud's
/// directory or a server's): [`Error::Missing`] when it has none.
pub fn load_seal(dir: &Path) -> Result<SealSecretKey> {
    let path = PublicCloudDir::seal_path(dir);
    // The key does not depend on the modulus size: take the file's.
    let bits = container::peek_bits(&path, Kind::SealSecret)?;
    container::load(&path, Kind::SealSecret, bits)
}

/// Writes the KMA's seal key into the public cloud's directory `dir`
/// (owner-only), unless it holds the same key already; a different key is
/// refused ([`Error::WrongKey`]-like: the directory is another KMA's).
pub fn save_seal_into(dir: &Path, key: &SealSecretKey, bits: u32) -> Result<()> {
    let path = PublicCloudDir::seal_path(dir);
    let held: Option<SealSecretKey> = container::load_optional(&path, Kind::SealSecret, bits)?;
    match held {
        None => {
            fsio::ensure_private_dir(dir)?;
            container::save(&path, Kind::SealSecret, bits, key)
        }
        Some(h) if h.public_key().ok() == key.public_key().ok() => Ok(()),
        Some(_) => Err(Error::OtherSealKey { path }),
    }
}

/// The header of the volume file at `path`.
pub fn volume_info(path: &Path) -> Result<VolumeInfo> {
    let m = Mapped::open(path)?;
    Ok(VolumeInfo::of(&parse_volume(&m, path)?))
}

/// Store Keeper, without a directory: the volume file `input` (its owner
/// and stage as its header says) → the stored volume at `out` (written
/// atomically, owner-only), re-encrypted with `keys` or, already
/// server-encrypted, validated against them. `trusted_writer(owner)`
/// says whether a server-encrypted file of that owner may be accepted.
/// `progress(done, total)` counts voxels. The caller checks the owner
/// against whoever handed it the file.
pub fn ingest<const H: usize, const L: usize, const W: usize>(
    input: &Path,
    keys: &KeyStore<W>,
    trusted_writer: impl FnOnce(&str) -> bool,
    out: &Path,
    progress: impl FnMut(u64, u64),
) -> Result<VolumeInfo> {
    let incoming = IncomingVolume::open_file(input)?;
    let info = incoming.info().clone();
    incoming.ingest::<H, L, W>(keys, trusted_writer, out, progress)?;
    Ok(info)
}

/// A volume arriving front to back (an upload as it is received, or a
/// file read in order), its header read and checked: who owns it, its
/// size and stage are known before any record is read, and
/// [`IncomingVolume::ingest`] then re-encrypts (or validates) each chunk
/// as it arrives, holding one chunk in memory.
#[derive(Debug)]
pub struct IncomingVolume<R: Read> {
    stream: VolumeStream<R>,
    info: VolumeInfo,
    source: PathBuf,
}

impl IncomingVolume<std::io::BufReader<std::fs::File>> {
    /// The volume file at `path`.
    pub fn open_file(path: &Path) -> Result<Self> {
        let f = fsio::open_regular(path, "volume")?;
        Self::open(std::io::BufReader::with_capacity(1 << 20, f), path)
    }
}

impl<R: Read> IncomingVolume<R> {
    /// Reads the header from `input` (under the default limits); `source`
    /// names the input in errors.
    pub fn open(input: R, source: &Path) -> Result<Self> {
        let stream = VolumeStream::open(input, &Limits::DEFAULT).map_err(|e| Error::Volume {
            path: source.to_path_buf(),
            source: e,
        })?;
        let info = VolumeInfo::of_header(stream.header());
        Ok(Self {
            stream,
            info,
            source: source.to_path_buf(),
        })
    }

    /// What its header says.
    pub fn info(&self) -> &VolumeInfo {
        &self.info
    }

    /// Bytes the whole file has, as its header implies.
    pub fn file_bytes(&self) -> u64 {
        self.stream.geometry().file_bytes
    }

    /// Stores it at `out` (written atomically, owner-only): re-encrypted
    /// with the owner's keys in `keys`, or, written already
    /// server-encrypted by a writer `trusted_writer` accepts, validated
    /// against them. Every chunk checksum and ciphertext is checked, and
    /// the input must end exactly where its header says. `progress(done,
    /// total)` counts voxels.
    pub fn ingest<const H: usize, const L: usize, const W: usize>(
        self,
        keys: &KeyStore<W>,
        trusted_writer: impl FnOnce(&str) -> bool,
        out: &Path,
        progress: impl FnMut(u64, u64),
    ) -> Result<()> {
        if self.info.direct && !trusted_writer(&self.info.owner) {
            return Err(Error::NotATrustedWriter {
                owner: self.info.owner,
            });
        }
        let dir = out.parent().unwrap_or(Path::new("."));
        fsio::check_space(dir, "the stored volume", self.file_bytes())?;
        let source = self.source;
        let volume_error = |e| match e {
            crypt3d_render::Error::Format(e) => Error::Volume {
                path: source.clone(),
                source: e,
            },
            other => other.into(),
        };
        if self.info.direct {
            store_direct_volume_from::<H, L, W>(self.stream, keys, out, progress)
                .map_err(volume_error)
        } else {
            store_volume_from::<H, L, W>(self.stream, keys, out, progress).map_err(volume_error)
        }
    }
}

/// Access Request Processor + Volume Renderer, without a directory: the
/// decoded request `req` on the stored volume at `volume` with the given
/// Key Store and policy → the partial render written to `out` front to
/// back in slot order, `out` flushed after every batch of rays,
/// so that whoever reads it receives each batch as it is rendered
/// ([`PublicCloud::render_stream`]). Returns `out`.
#[allow(clippy::too_many_arguments)]
pub fn render_stored_stream<const H: usize, const L: usize, const W: usize, Wr: std::io::Write>(
    volume: &Path,
    keys: &KeyStore<W>,
    policy: &AccessPolicy,
    seal: &SealSecretKey,
    req: &RenderRequest,
    out: Wr,
    mut progress: impl FnMut(u64, u64),
) -> Result<Wr> {
    let m = Mapped::open(volume)?;
    let view = parse_volume(&m, volume)?;
    let cloud = verified_cloud::<H, L, W>(&m, &view, volume, keys, policy)?.with_seal_key(seal);
    Ok(cloud.render_stream(req, out, |done, total| {
        m.release();
        progress(done, total);
    })?)
}

/// The partial render's head for `req` on the stored volume at `volume`
/// (verified first, as [`render_stored_stream`] verifies it), without
/// rendering a ray: what a scale-out's gatherer writes before the pieces
/// [`render_stored_slots`] makes.
pub fn stored_head<const H: usize, const L: usize, const W: usize>(
    volume: &Path,
    keys: &KeyStore<W>,
    policy: &AccessPolicy,
    seal: &SealSecretKey,
    req: &RenderRequest,
) -> Result<PartialRenderHead> {
    let m = Mapped::open(volume)?;
    let view = parse_volume(&m, volume)?;
    let cloud = verified_cloud::<H, L, W>(&m, &view, volume, keys, policy)?.with_seal_key(seal);
    Ok(cloud.head(req)?)
}

/// One scale-out task of the Volume Renderer: the rays of permuted slots
/// `first .. first + count` of `req` on the stored volume at `volume`,
/// their samples in slot order ([`PublicCloud::render_slots`]: the bytes
/// they have in [`render_stored_stream`]'s output). With `verify` every
/// chunk's checksum is checked first (a worker does so once per copy of a
/// volume it fetched, not once per task).
#[allow(clippy::too_many_arguments)]
pub fn render_stored_slots<const H: usize, const L: usize, const W: usize>(
    volume: &Path,
    keys: &KeyStore<W>,
    policy: &AccessPolicy,
    seal: &SealSecretKey,
    req: &RenderRequest,
    (first, count): (usize, usize),
    verify: bool,
    mut progress: impl FnMut(u64, u64),
) -> Result<Vec<u8>> {
    let m = Mapped::open(volume)?;
    let view = parse_volume(&m, volume)?;
    let cloud = if verify {
        verified_cloud::<H, L, W>(&m, &view, volume, keys, policy)?
    } else {
        let c = PublicCloud::<H, L, W>::new(&view, keys, policy)?;
        m.expect_random_access();
        c
    }
    .with_seal_key(seal);
    Ok(cloud.render_slots(req, first, count, |done, total| {
        m.release();
        progress(done, total);
    })?)
}

/// Every chunk's checksum first (a corrupted volume is reported as
/// corrupted, not later as a key that does not open the image), then the
/// public cloud over the mapped volume, set for random access.
fn verified_cloud<'v, const H: usize, const L: usize, const W: usize>(
    m: &Mapped,
    view: &'v VolumeView<'v>,
    path: &Path,
    keys: &'v KeyStore<W>,
    policy: &'v AccessPolicy,
) -> Result<PublicCloud<'v, H, L, W>> {
    view.verify_with(|_, _| m.release())
        .map_err(|source| Error::Volume {
            path: path.to_path_buf(),
            source,
        })?;
    let cloud = PublicCloud::<H, L, W>::new(view, keys, policy)?;
    m.expect_random_access();
    Ok(cloud)
}

#[allow(clippy::too_many_arguments)]
/// Samples the public cloud renders to time this machine before a render
/// (about 0.3 s in the per-voxel layout on two cores, far less in the
/// shared one).
pub const CALIBRATION_SAMPLES: u64 = 1024;

/// What a render will take, known before it starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderEstimate {
    /// Rays, samples and message sizes.
    pub plan: RenderPlan,
    /// Samples rendered to time this machine, and the seconds they took.
    pub calibration: (u64, f64),
}

impl RenderEstimate {
    /// Estimated seconds for the whole render on this machine.
    pub fn seconds(&self) -> f64 {
        let (n, t) = self.calibration;
        if n == 0 {
            0.0
        } else {
            t / n as f64 * self.plan.samples as f64
        }
    }
}

/// Per-pixel colour pre-decryption, without a directory: the private
/// cloud's pixels `req` of the render `rendered` (the request this cloud
/// answered) on the stored volume at `volume` → the encoded pre-decrypted
/// pixels for the user. The user's access and keys are checked again.
pub fn predecrypt_stored<const H: usize, const L: usize, const W: usize>(
    volume: &Path,
    keys: &KeyStore<W>,
    policy: &AccessPolicy,
    rendered: &RenderRequest,
    req: &PixelPredecryptionRequest,
) -> Result<Vec<u8>> {
    let m = Mapped::open(volume)?;
    let view = parse_volume(&m, volume)?;
    let cloud = PublicCloud::<H, L, W>::new(&view, keys, policy)?;
    Ok(cloud.predecrypt_pixels(req, rendered)?.encode()?)
}

/// Parses the mapped volume file at `path` (header and chunk table; the
/// chunks are checked by `verify`).
fn parse_volume<'m>(m: &'m Mapped, path: &Path) -> Result<VolumeView<'m>> {
    VolumeView::parse(m.bytes(), &Limits::DEFAULT).map_err(|source| Error::Volume {
        path: path.to_path_buf(),
        source,
    })
}

/// The samples answering `req` on the volume file `path` takes, from the
/// volume's header and the request's view alone (nothing is rendered or
/// verified), refused if over `limits`: what a server checks before it
/// accepts a render, so that an over-limit request is refused at once.
pub fn request_samples(path: &Path, req: &RenderRequest, limits: RenderLimits) -> Result<u64> {
    let m = Mapped::open(path)?;
    samples_within(&parse_volume(&m, path)?, req, limits)
}

/// [`request_samples`] on a parsed volume.
fn samples_within(view: &VolumeView<'_>, req: &RenderRequest, limits: RenderLimits) -> Result<u64> {
    let h = view.header();
    let v = req.view();
    v.validate()?;
    limits.check_pixels(u64::from(v.width) * u64::from(v.height))?;
    let grid = crypt3d_render::sampling::Grid::of_header(h)?;
    let samples = crypt3d_render::sampling::count_samples(v, &grid, h.fixed_point().max_samples);
    limits.check_samples(samples)?;
    Ok(samples)
}

/// The modulus size of a volume file (from its header).
pub fn volume_file_bits(path: &Path) -> Result<u32> {
    let m = Mapped::open(path)?;
    let view = parse_volume(&m, path)?;
    Ok(view.header().modulus_bits)
}

fn volume_owner(path: &Path) -> Result<String> {
    let m = Mapped::open(path)?;
    let view = parse_volume(&m, path)?;
    Ok(view.header().owner.clone())
}
