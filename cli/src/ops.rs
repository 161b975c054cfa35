//! Every party's operations on their directories, generic over the key
//! size. The verbs and the demo both call these.

use std::{
    collections::BTreeMap,
    path::{Path, PathBuf},
};

use anyhow::{Context, Result, anyhow, bail};
use crypt3d_core::{
    FixedPoint, KeyStore, MasterPublicKey, MasterSecretBundle, ParamsBundle, PrimeKind, UserKey,
    UserKeyBundle,
};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Classified, Image, PermutationSeed, View,
    messages::{
        ColourPredecryption, EncryptedImage, Message, PartialRender, PartialRenderReader,
        PixelPredecryptionRequest, PredecryptedPixels, RenderRequest,
    },
    parties::{
        AccessPolicy, ImageUser, PendingRequest, PrivateCloud, PublicCloud, encrypt_volume,
        store_volume,
    },
};
use serde::{Deserialize, Serialize};

use crate::{
    files::{self, Kind, Mapped},
    progress::Progress,
};

/// The cli's random generator: ChaCha20 seeded from the operating system.
pub type Rng = rand_chacha::ChaCha20Rng;

/// Largest encrypted image accepted (16 GiB).
pub const MAX_MESSAGE: usize = 16 << 30;

/// Largest partial-render head accepted (a head holds one length per ray:
/// at most 3 bytes each for the largest image, 8192² rays).
pub const MAX_HEAD: u64 = 256 << 20;

/// Slot width of the packed colour plaintext.
pub const SLOT_BITS: u32 = 64;

/// Files of a KMA directory.
pub fn kma_params(dir: &Path) -> PathBuf {
    dir.join("params.3dk")
}
fn kma_master(dir: &Path) -> PathBuf {
    dir.join("master.3dk")
}
/// A user's key file in their directory.
pub fn user_keys_path(dir: &Path) -> PathBuf {
    dir.join("keys.3dk")
}
fn user_params(dir: &Path) -> PathBuf {
    dir.join("params.3dk")
}
fn keystore_path(public: &Path) -> PathBuf {
    public.join("keystore.3dk")
}
/// Where the public cloud stores volume `name`.
pub fn volume_path(public: &Path, name: &str) -> Result<PathBuf> {
    check_name(name, "volume name")?;
    Ok(public.join("volumes").join(format!("{name}.3dcv")))
}
fn policy_path(public: &Path, name: &str) -> Result<PathBuf> {
    check_name(name, "volume name")?;
    Ok(public.join("policies").join(format!("{name}.3dk")))
}
fn opacity_keys_path(private: &Path) -> PathBuf {
    private.join("opacity-keys.3dk")
}
fn colour_public_path(private: &Path) -> PathBuf {
    private.join("colour-public.3dk")
}
/// The public cloud's record of a per-pixel render, by request id.
fn render_record_path(public: &Path, request_id: &[u8; 16]) -> PathBuf {
    let hex: String = request_id.iter().map(|b| format!("{b:02x}")).collect();
    public.join("renders").join(format!("{hex}.3dk"))
}

/// What the public cloud keeps of a per-pixel render until its pixels are
/// pre-decrypted: which volume, and the request (encoded).
#[derive(Serialize, Deserialize)]
struct RenderRecord {
    volume: String,
    request: Vec<u8>,
}

/// Ids and names become file names: keep them plain.
pub fn check_name(s: &str, what: &str) -> Result<()> {
    let ok = !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        && !s.starts_with('.');
    if !ok {
        bail!("{what} {s:?} must be 1 to 64 characters of letters, digits, '-', '_' or '.'");
    }
    Ok(())
}

/// KMA `init`: params and master secrets of both instances.
pub fn kma_init<const H: usize, const L: usize, const W: usize>(
    dir: &Path,
    kind: PrimeKind,
    rng: &mut Rng,
) -> Result<()> {
    if kma_master(dir).exists() {
        bail!(
            "{} already holds a master secret; refusing to overwrite it",
            dir.display()
        );
    }
    let params = ParamsBundle::<H, L>::generate(rng, kind);
    let master = MasterSecretBundle::generate(&params, rng);
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    files::save(&kma_params(dir), Kind::Params, bits, &params)?;
    files::save(&kma_master(dir), Kind::MasterSecret, bits, &master)?;
    Ok(())
}

/// Modulus size of a KMA directory.
pub fn kma_bits(dir: &Path) -> Result<u32> {
    files::peek_bits(&kma_params(dir), Kind::Params)
}

/// KMA `add-user`: split the master secrets for `user`; the user-side keys
/// go to `user_dir`, the server-side keys into the public cloud's key
/// store, and (for an image user) the opacity user-side key to the private
/// cloud.
pub fn kma_add_user<const H: usize, const L: usize, const W: usize>(
    kma: &Path,
    user: &str,
    user_dir: &Path,
    public: &Path,
    private: Option<&Path>,
    rng: &mut Rng,
) -> Result<()> {
    check_name(user, "user id")?;
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let params: ParamsBundle<H, L> = files::load(&kma_params(kma), Kind::Params, bits)?;
    let master: MasterSecretBundle<L> = files::load(&kma_master(kma), Kind::MasterSecret, bits)?;
    let mut store = load_keystore::<W>(public, bits)?;
    if store.is_active(user) {
        bail!("user {user:?} already has keys at the public cloud");
    }
    let (uk, sk): (UserKeyBundle<W>, _) = master.split(&params, rng)?;
    files::save(&user_keys_path(user_dir), Kind::UserKeys, bits, &uk)?;
    files::save(&user_params(user_dir), Kind::Params, bits, &params)?;
    store.insert(user, sk)?;
    files::save(&keystore_path(public), Kind::KeyStore, bits, &store)?;
    if let Some(private) = private {
        let mut keys = load_opacity_keys::<W>(private, bits)?;
        keys.insert(user.to_string(), uk.opacity.clone());
        files::save(&opacity_keys_path(private), Kind::OpacityKeys, bits, &keys)?;
        // The colour master public key, for per-pixel colour pre-decryption.
        let pk = master.colour.public_key(&params.colour)?;
        let mut pks = load_colour_public_keys::<L>(private, bits)?;
        if !pks.contains(&pk) {
            pks.push(pk);
            files::save(
                &colour_public_path(private),
                Kind::ColourPublicKey,
                bits,
                &pks,
            )?;
        }
    }
    Ok(())
}

fn load_colour_public_keys<const L: usize>(
    private: &Path,
    bits: u32,
) -> Result<Vec<MasterPublicKey<L>>> {
    let p = colour_public_path(private);
    if p.exists() {
        files::load(&p, Kind::ColourPublicKey, bits)
    } else {
        Ok(Vec::new())
    }
}

fn load_keystore<const W: usize>(public: &Path, bits: u32) -> Result<KeyStore<W>> {
    let p = keystore_path(public);
    if p.exists() {
        files::load(&p, Kind::KeyStore, bits)
    } else {
        Ok(KeyStore::new())
    }
}

fn load_opacity_keys<const W: usize>(
    private: &Path,
    bits: u32,
) -> Result<BTreeMap<String, UserKey<W>>> {
    let p = opacity_keys_path(private);
    if p.exists() {
        files::load(&p, Kind::OpacityKeys, bits)
    } else {
        Ok(BTreeMap::new())
    }
}

/// KMA `revoke`: delete the user's server-side keys (and the private
/// cloud's copy of their opacity key). Nothing is re-encrypted.
pub fn kma_revoke<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    private: Option<&Path>,
    user: &str,
) -> Result<()> {
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let mut store = load_keystore::<W>(public, bits)?;
    store
        .revoke(user)
        .map_err(|e| anyhow!("cannot revoke {user:?}: {e}"))?;
    files::save(&keystore_path(public), Kind::KeyStore, bits, &store)?;
    if let Some(private) = private {
        let mut keys = load_opacity_keys::<W>(private, bits)?;
        keys.remove(user);
        files::save(&opacity_keys_path(private), Kind::OpacityKeys, bits, &keys)?;
    }
    Ok(())
}

/// Modulus size of a user directory.
pub fn user_bits(user_dir: &Path) -> Result<u32> {
    files::peek_bits(&user_keys_path(user_dir), Kind::UserKeys)
}

/// Volume Outsourcer `pack`: encrypt V′ under the user's keys.
#[allow(clippy::too_many_arguments)]
pub fn pack<const H: usize, const L: usize, const W: usize>(
    v: &Classified,
    user_dir: &Path,
    user: &str,
    layout: Layout,
    metadata: Vec<(String, String)>,
    out: &Path,
    rng: &mut Rng,
    progress: &Progress,
) -> Result<()> {
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let params: ParamsBundle<H, L> = files::load(&user_params(user_dir), Kind::Params, bits)?;
    let keys: UserKeyBundle<W> = files::load(&user_keys_path(user_dir), Kind::UserKeys, bits)?;
    let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
    encrypt_volume(
        v,
        &params,
        &keys,
        user,
        &metadata,
        layout,
        &FixedPoint::DEFAULT,
        SLOT_BITS,
        out,
        rng,
        |d, _| bar.set_position(d),
    )?;
    bar.finish_and_clear();
    Ok(())
}

/// Public cloud `store`: re-encrypt a user-encrypted volume into the Volume
/// Store and record who may render it.
pub fn store<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    name: &str,
    input: &Path,
    allow: &[String],
    progress: &Progress,
) -> Result<PathBuf> {
    let m = Mapped::open(input)?;
    let view = VolumeView::parse(m.bytes(), &Limits::DEFAULT)
        .with_context(|| format!("reading {}", input.display()))?;
    let bits = view.header().modulus_bits;
    let keys = load_keystore::<W>(public, bits)?;
    let out = volume_path(public, name)?;
    if let Some(d) = out.parent() {
        std::fs::create_dir_all(d)?;
    }
    let bar = progress.bar(view.geometry().chunks, "re-encrypting");
    store_volume::<H, L, W>(&view, &keys, &out, |d, _| {
        bar.set_position(d);
        // The input is read front to back: drop its pages every 64 chunks
        // so that resident memory does not grow to the file's size.
        if d % 64 == 0 {
            m.release();
        }
    })
    .map_err(|e| anyhow!("storing {}: {e}", input.display()))?;
    bar.finish_and_clear();
    let mut policy = AccessPolicy::new();
    policy.allow(&view.header().owner);
    for u in allow {
        check_name(u, "user id")?;
        policy.allow(u);
    }
    files::save(&policy_path(public, name)?, Kind::Policy, bits, &policy)?;
    Ok(out)
}

/// Public cloud: change who may render a stored volume.
pub fn set_policy(public: &Path, name: &str, allow: &[String], deny: &[String]) -> Result<()> {
    let p = policy_path(public, name)?;
    let bits = files::peek_bits(&p, Kind::Policy)?;
    let mut policy: AccessPolicy = files::load(&p, Kind::Policy, bits)?;
    for u in allow {
        check_name(u, "user id")?;
        policy.allow(u);
    }
    for u in deny {
        policy.deny(u);
    }
    files::save(&p, Kind::Policy, bits, &policy)
}

/// What an image user keeps between `request` and `decrypt`.
#[derive(Serialize, Deserialize)]
pub struct PendingFile {
    user: String,
    request_id: [u8; 16],
    seed: [u8; 32],
    view: View,
}

impl Drop for PendingFile {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.seed);
    }
}

/// Image user `request`: a render request (to the public cloud) and the
/// pending state (kept by the user, secret from the private cloud).
pub fn request<const H: usize, const L: usize, const W: usize>(
    user_dir: &Path,
    user: &str,
    view: View,
    colour_predecryption: ColourPredecryption,
    rng: &mut Rng,
) -> Result<(Vec<u8>, PendingFile)> {
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let keys: UserKeyBundle<W> = files::load(&user_keys_path(user_dir), Kind::UserKeys, bits)?;
    let me = ImageUser::new(user, &keys);
    let (req, pending) = me.request_with(view, colour_predecryption, rng)?;
    let file = PendingFile {
        user: user.into(),
        request_id: pending.request_id,
        seed: pending.seed.0,
        view: pending.view,
    };
    Ok((req.encode()?, file))
}

/// Saves a pending request (owner-only).
pub fn save_pending(path: &Path, p: &PendingFile, bits: u32) -> Result<()> {
    files::save(path, Kind::Pending, bits, p)
}

/// Loads a pending request.
pub fn load_pending(path: &Path, bits: u32) -> Result<PendingFile> {
    files::load(path, Kind::Pending, bits)
}

/// Runs `f` on the public cloud's view of its stored volume `name` (the
/// mapped file, its key store and the volume's policy); returns `f`'s result
/// and the volume's modulus size.
fn with_public_cloud<const H: usize, const L: usize, const W: usize, T>(
    public: &Path,
    name: &str,
    f: impl FnOnce(&PublicCloud<'_, H, L, W>, &Mapped) -> Result<T>,
) -> Result<(T, u32)> {
    let m = Mapped::open(&volume_path(public, name)?)
        .with_context(|| format!("the public cloud has no volume {name:?}"))?;
    let view = VolumeView::parse(m.bytes(), &Limits::DEFAULT)?;
    let bits = view.header().modulus_bits;
    let keys = load_keystore::<W>(public, bits)?;
    let policy: AccessPolicy = files::load(&policy_path(public, name)?, Kind::Policy, bits)?;
    let cloud = PublicCloud::<H, L, W>::new(&view, &keys, &policy)?;
    Ok((f(&cloud, &m)?, bits))
}

/// Public cloud `render`: the user's view request → partial render,
/// streamed ray batch by ray batch into `out` (written atomically); the
/// mapped volume's pages are released after each batch, so memory stays
/// bounded by a batch. `progress(done, total)` counts rays. Returns the
/// bytes written.
pub fn render<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    name: &str,
    request: &[u8],
    out: &Path,
    mut progress: impl FnMut(u64, u64),
) -> Result<u64> {
    let req = RenderRequest::decode(request, crypt3d_render::messages::MAX_REQUEST_BYTES)?;
    let (bytes, bits) = with_public_cloud::<H, L, W, _>(public, name, |cloud, m| {
        m.expect_random_access();
        let file = files::AtomicFile::create(out, false)?;
        let mut file = cloud.render_to(&req, file, |done, total| {
            m.release();
            progress(done, total);
        })?;
        let bytes = std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0))?;
        file.commit()?;
        Ok(bytes)
    })?;
    if req.colour_predecryption == ColourPredecryption::PerPixel {
        // Kept until the pixels come back for pre-decryption (once).
        let record = RenderRecord {
            volume: name.into(),
            request: request.to_vec(),
        };
        let path = render_record_path(public, &req.request_id);
        files::save(&path, Kind::RenderRecord, bits, &record)?;
    }
    Ok(bytes)
}

/// Public cloud `predecrypt` (per-pixel colour pre-decryption): the private
/// cloud's pixels of a per-pixel render this cloud made → the pixels
/// pre-decrypted for its user, written to `out`. Each render's pixels are
/// pre-decrypted once: its record is deleted once `out` is safely written.
/// Returns the bytes written.
pub fn predecrypt<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    pixel_request: &[u8],
    out: &Path,
) -> Result<u64> {
    let req = PixelPredecryptionRequest::decode(pixel_request, MAX_MESSAGE)?;
    let record_path = render_record_path(public, &req.request_id);
    if !record_path.exists() {
        bail!(
            "the public cloud has no pending per-pixel render for this request \
             (never rendered here, or its pixels were pre-decrypted already)"
        );
    }
    let record: RenderRecord = files::load(&record_path, Kind::RenderRecord, req.modulus_bits)?;
    let rendered =
        RenderRequest::decode(&record.request, crypt3d_render::messages::MAX_REQUEST_BYTES)?;
    let (bytes, _) = with_public_cloud::<H, L, W, _>(public, &record.volume, |cloud, _| {
        Ok(cloud.predecrypt_pixels(&req, &rendered)?.encode()?)
    })?;
    files::write_atomic(out, &bytes, false)?;
    std::fs::remove_file(&record_path)
        .with_context(|| format!("removing {}", record_path.display()))?;
    Ok(bytes.len() as u64)
}

/// Samples in the partial render in a file (read from its head only).
pub fn partial_render_samples(path: &Path) -> Result<u64> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let reader = PartialRenderReader::new(std::io::BufReader::new(f), MAX_HEAD)?;
    Ok(reader
        .head()
        .ray_lengths
        .iter()
        .map(|l| u64::from(*l))
        .sum())
}

/// Modulus size of the message in a file (read from its first bytes).
pub fn file_message_bits(path: &Path) -> Result<u32> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut prefix = Vec::with_capacity(512);
    f.by_ref()
        .take(512)
        .read_to_end(&mut prefix)
        .with_context(|| format!("reading {}", path.display()))?;
    message_bits(&prefix)
}

/// Modulus size a message was made with.
pub fn message_bits(bytes: &[u8]) -> Result<u32> {
    // Both messages start with `user, request_id, modulus_bits`: decode just
    // that prefix rather than the whole (possibly very large) message, which
    // the step that uses it decodes and validates in full anyway.
    #[derive(Deserialize)]
    struct Prefix {
        _user: String,
        _request_id: [u8; 16],
        modulus_bits: u32,
    }
    let known = bytes.len() > 6
        && [
            PartialRender::MAGIC,
            EncryptedImage::MAGIC,
            PixelPredecryptionRequest::MAGIC,
            PredecryptedPixels::MAGIC,
        ]
        .contains(&[bytes[0], bytes[1], bytes[2], bytes[3]])
        && u16::from_le_bytes([bytes[4], bytes[5]]) == crypt3d_render::messages::MESSAGE_VERSION;
    if !known {
        bail!(
            "not a partial render, encrypted image or pixel message of a version this build reads"
        );
    }
    let (p, _): (Prefix, _) = postcard::take_from_bytes(&bytes[6..])
        .map_err(|e| anyhow!("malformed message header: {e}"))?;
    Ok(p.modulus_bits)
}

/// Private cloud `finish`: partial render (read from `partial` ray batch
/// by ray batch, never whole in memory) → encrypted image (for the user)
/// and, with per-pixel colour pre-decryption, the pixels (for the public
/// cloud). `progress(done, total)` counts rays.
///
/// `pixels_wanted` says whether the caller has somewhere to put the pixels:
/// a per-pixel render without it is refused before any work.
pub fn finish<const H: usize, const L: usize, const W: usize>(
    private: &Path,
    partial: &Path,
    pixels_wanted: bool,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<(Vec<u8>, Option<Vec<u8>>)> {
    let f =
        std::fs::File::open(partial).with_context(|| format!("opening {}", partial.display()))?;
    let reader = PartialRenderReader::new(std::io::BufReader::with_capacity(1 << 20, f), MAX_HEAD)
        .with_context(|| format!("reading {}", partial.display()))?;
    let per_pixel = reader.head().colour_predecryption == ColourPredecryption::PerPixel;
    if per_pixel && !pixels_wanted {
        bail!(
            "{} pre-decrypts colour per pixel: give --pixels-out for the pixels the public \
             cloud pre-decrypts",
            partial.display()
        );
    }
    let bits = reader.head().modulus_bits;
    let keys = load_opacity_keys::<W>(private, bits)?;
    let mut cloud = PrivateCloud::<W>::new();
    for (u, k) in keys {
        cloud.insert(&u, k);
    }
    for pk in load_colour_public_keys::<L>(private, bits)? {
        cloud.insert_colour_public_key(&pk);
    }
    let done = cloud
        .finish_stream::<H, L, _, _>(reader, rng, progress)
        .with_context(|| format!("compositing {}", partial.display()))?;
    let pixels = done.predecryption.map(|p| p.encode()).transpose()?;
    Ok((done.image.encode()?, pixels))
}

/// Image user `decrypt`: encrypted image → RGBA image.
pub fn decrypt<const H: usize, const L: usize, const W: usize>(
    user_dir: &Path,
    pending: &PendingFile,
    image: &[u8],
    pixels: Option<&[u8]>,
    background: [u8; 3],
) -> Result<Image> {
    let mut img = EncryptedImage::decode(image, MAX_MESSAGE)?;
    match (pixels, img.pixels_detached()) {
        (Some(p), true) => img.attach_pixels(PredecryptedPixels::decode(p, MAX_MESSAGE)?)?,
        (None, true) => bail!(
            "this image's colour is pre-decrypted per pixel: pass the public cloud's \
             pre-decrypted pixels with --pixels"
        ),
        (Some(_), false) => bail!("this image has its pixels already; drop --pixels"),
        (None, false) => {}
    }
    let bits = crypt3d_core::Params::<H, L>::MODULUS_BITS;
    let keys: UserKeyBundle<W> = files::load(&user_keys_path(user_dir), Kind::UserKeys, bits)?;
    if pending.user != img.user {
        bail!(
            "this image was rendered for {:?}, not {:?}",
            img.user,
            pending.user
        );
    }
    let me = ImageUser::new(&pending.user, &keys);
    let p = PendingRequest {
        request_id: pending.request_id,
        seed: PermutationSeed(pending.seed),
        view: pending.view,
    };
    me.decrypt::<H, L>(&img, &p, background, SLOT_BITS).map_err(|e| match e {
        crypt3d_render::Error::Crypto(crypt3d_core::Error::Decryption) => anyhow!(
            "decryption failed: the keys in {} do not open this image (wrong key for this image?)",
            user_dir.display()
        ),
        other => other.into(),
    })
}

/// The seed of a pending request (for the private-cloud comparison view).
pub fn pending_seed(p: &PendingFile) -> PermutationSeed {
    PermutationSeed(p.seed)
}
