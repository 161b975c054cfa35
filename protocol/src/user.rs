//! Image User (and Volume Outsourcer) directory: `params.3dk`,
//! `keys.3dk` (the user's id, colour user-side key and encryption keys)
//! and `public-cloud.3dk` (the public cloud's seal key, from the KMA);
//! for a trusted outsourcer, `writer.3dk` (its id and the master public
//! keys). The user holds no opacity share: that lives at the private cloud
//! only.

use std::path::{Path, PathBuf};

use crypt3d_core::{
    EncryptionKeyBundle, EnrolmentId, MasterPublicKeyBundle, Params, ParamsBundle, UserKey,
};
use crypt3d_render::{
    Image, PermutationSeed, SealPublicKey, View,
    messages::{ColourPredecryption, EncryptedImage, Message, PredecryptedPixels},
    parties::{ImageUser, PendingRequest},
};
use serde::{Deserialize, Serialize};

use crate::{
    Error, Result, Rng,
    container::{self, Kind},
    fsio,
    names::check_name,
};

/// What the KMA hands a trusted outsourcer: its id and the master public
/// keys `g^x` of both instances, under which it writes server-encrypted
/// volumes directly (KEYS.md kind 10).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WriterKeys<const L: usize> {
    pub(crate) writer: String,
    pub(crate) keys: MasterPublicKeyBundle<L>,
}

/// Largest encrypted image or pixel message accepted (16 GiB).
pub const MAX_MESSAGE: u64 = 16 << 30;

/// What a user receives at enrolment: its id, its colour user-side key
/// `x_{i1}^C` (to decrypt images) and its encryption keys `g^{x_{i1}}` of
/// both instances (to outsource volumes), and the id of this enrolment,
/// which its requests carry. No opacity share.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct UserKeys<const L: usize, const W: usize> {
    user: String,
    colour: UserKey<W>,
    encryption: EncryptionKeyBundle<L>,
    enrolment: EnrolmentId,
}

impl<const L: usize, const W: usize> UserKeys<L, W> {
    /// A user's keys, checked against the params they belong to.
    pub fn new<const H: usize>(
        user: &str,
        colour: UserKey<W>,
        encryption: EncryptionKeyBundle<L>,
        enrolment: EnrolmentId,
        params: &ParamsBundle<H, L>,
    ) -> Result<Self> {
        check_name(user, "user id")?;
        params.colour.check_fingerprint(&colour.fingerprint())?;
        encryption.validate(params)?;
        Ok(Self {
            user: user.into(),
            colour,
            encryption,
            enrolment,
        })
    }

    /// The user these keys belong to.
    pub fn user(&self) -> &str {
        &self.user
    }

    /// The colour user-side key.
    pub fn colour(&self) -> &UserKey<W> {
        &self.colour
    }

    /// The encryption keys of both instances.
    pub fn encryption(&self) -> &EncryptionKeyBundle<L> {
        &self.encryption
    }

    /// The enrolment these keys were made for.
    pub fn enrolment(&self) -> EnrolmentId {
        self.enrolment
    }
}

/// A user's directory.
#[derive(Debug, Clone)]
pub struct UserDir {
    dir: PathBuf,
}

impl UserDir {
    /// The user directory at `dir` (not touched until used).
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The key file.
    pub fn keys_path(&self) -> PathBuf {
        self.dir.join("keys.3dk")
    }

    /// The browser viewer's key file (written at enrolment over the
    /// network: the colour key with the user's TLS certificate and key).
    pub fn viewer_key_path(&self) -> PathBuf {
        self.dir.join("viewer.3dk")
    }

    /// The params file.
    pub fn params_path(&self) -> PathBuf {
        self.dir.join("params.3dk")
    }

    /// Whether the directory holds a key file.
    pub fn has_keys(&self) -> bool {
        std::fs::symlink_metadata(self.keys_path()).is_ok()
    }

    /// Modulus size of the user's keys.
    pub fn bits(&self) -> Result<u32> {
        container::peek_bits(&self.keys_path(), Kind::UserKeys)
    }

    /// Writes what the KMA hands a user (owner-only directory and files).
    pub(crate) fn deliver<const H: usize, const L: usize, const W: usize>(
        &self,
        params: &ParamsBundle<H, L>,
        keys: &UserKeys<L, W>,
        seal: &SealPublicKey,
    ) -> Result<()> {
        self.deliver_as(params, &self.keys_path(), Kind::UserKeys, keys)?;
        container::save(
            &self.seal_path(),
            Kind::PublicCloudKey,
            Params::<H, L>::MODULUS_BITS,
            seal,
        )
    }

    /// The public cloud's seal key, as the KMA delivered it: what this
    /// user's requests' permutation seeds are sealed to.
    pub fn seal_path(&self) -> PathBuf {
        self.dir.join("public-cloud.3dk")
    }

    /// Loads the public cloud's seal key ([`UserDir::seal_path`]); a user
    /// directory of an older release has none and is enrolled again.
    pub fn load_seal(&self, bits: u32) -> Result<SealPublicKey> {
        let k: SealPublicKey = container::load(&self.seal_path(), Kind::PublicCloudKey, bits)?;
        // Re-checked: the file is untrusted bytes.
        SealPublicKey::from_bytes(k.to_bytes()).map_err(|e| crypt3d_render::Error::from(e).into())
    }

    /// Writes the params and a key file of `kind` at `path`.
    fn deliver_as<const H: usize, const L: usize, T: Serialize>(
        &self,
        params: &ParamsBundle<H, L>,
        path: &Path,
        kind: Kind,
        keys: &T,
    ) -> Result<()> {
        fsio::ensure_private_dir(&self.dir)?;
        let bits = Params::<H, L>::MODULUS_BITS;
        container::save(&self.params_path(), Kind::Params, bits, params)?;
        container::save(path, kind, bits, keys)
    }

    /// Loads the key file of `kind` at `path`, refusing one whose holder
    /// (as `holder` reads it) is not `given`, and the params.
    fn load_as<const H: usize, const L: usize, T: serde::de::DeserializeOwned>(
        &self,
        path: PathBuf,
        kind: Kind,
        given: &str,
        holder: impl Fn(&T) -> &str,
    ) -> Result<(ParamsBundle<H, L>, T)> {
        let bits = Params::<H, L>::MODULUS_BITS;
        let keys: T = container::load(&path, kind, bits)?;
        if holder(&keys) != given {
            return Err(Error::KeyFileUser {
                holder: holder(&keys).into(),
                path,
                given: given.into(),
            });
        }
        Ok((
            container::load(&self.params_path(), Kind::Params, bits)?,
            keys,
        ))
    }

    /// Modulus size of the writer's keys.
    pub fn writer_bits(&self) -> Result<u32> {
        container::peek_bits(&self.writer_path(), Kind::WriterKeys)
    }

    /// A trusted outsourcer's key file.
    pub fn writer_path(&self) -> PathBuf {
        self.dir.join("writer.3dk")
    }

    /// Whether the directory holds a writer key file.
    pub fn has_writer_keys(&self) -> bool {
        std::fs::symlink_metadata(self.writer_path()).is_ok()
    }

    /// Writes what the KMA hands a trusted outsourcer.
    pub(crate) fn deliver_writer<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
        keys: &WriterKeys<L>,
    ) -> Result<()> {
        self.deliver_as(params, &self.writer_path(), Kind::WriterKeys, keys)
    }

    /// Loads params and the master public keys of writer `writer`,
    /// checking that the file names it and that the keys are valid for
    /// the params.
    pub fn load_writer<const H: usize, const L: usize>(
        &self,
        writer: &str,
    ) -> Result<(ParamsBundle<H, L>, MasterPublicKeyBundle<L>)> {
        let (params, keys) = self.load_as::<H, L, WriterKeys<L>>(
            self.writer_path(),
            Kind::WriterKeys,
            writer,
            |k| &k.writer,
        )?;
        keys.keys.colour.validate(&params.colour)?;
        keys.keys.opacity.validate(&params.opacity)?;
        Ok((params, keys.keys))
    }

    /// Removes the key files (undoing a failed enrolment).
    /// Deletes the key files an enrolment just delivered (when the
    /// clouds could not be told, the user must not keep keys they do not
    /// know of).
    pub fn discard(&self) {
        self.remove();
    }

    pub(crate) fn remove(&self) {
        let _ = std::fs::remove_file(self.keys_path());
        let _ = std::fs::remove_file(self.params_path());
        let _ = std::fs::remove_file(self.viewer_key_path());
        let _ = std::fs::remove_file(self.seal_path());
    }

    /// Loads params and keys, checking that the keys belong to `user` and
    /// to the params.
    pub fn load<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
    ) -> Result<(ParamsBundle<H, L>, UserKeys<L, W>)> {
        let (params, keys) =
            self.load_as::<H, L, UserKeys<L, W>>(self.keys_path(), Kind::UserKeys, user, |k| {
                &k.user
            })?;
        // Re-check what the constructor checks: the file is untrusted bytes.
        let keys = UserKeys::new(
            &keys.user,
            keys.colour,
            keys.encryption,
            keys.enrolment,
            &params,
        )?;
        Ok((params, keys))
    }

    /// Checks that the user's key file (or, `writer`, the writer's) is
    /// whole, of a supported size, and `user`'s; returns its modulus size.
    pub fn check_keys(&self, user: &str, writer: bool) -> Result<u32> {
        fn user_keys<const H: usize, const L: usize, const W: usize>(
            d: &UserDir,
            user: &str,
        ) -> Result<()> {
            d.load::<H, L, W>(user).map(drop)
        }
        fn writer_keys<const H: usize, const L: usize, const W: usize>(
            d: &UserDir,
            user: &str,
        ) -> Result<()> {
            d.load_writer::<H, L>(user).map(drop)
        }
        if writer {
            let bits = self.writer_bits()?;
            crate::with_size!(bits, writer_keys, (self, user))?;
            Ok(bits)
        } else {
            let bits = self.bits()?;
            crate::with_size!(bits, user_keys, (self, user))?;
            Ok(bits)
        }
    }

    /// `request`: a render request (for the public cloud) and the pending
    /// state the user keeps until the image comes back; the size is the
    /// user's keys'.
    pub fn request(
        &self,
        user: &str,
        view: View,
        colour_predecryption: ColourPredecryption,
        rng: &mut Rng,
    ) -> Result<(Vec<u8>, PendingFile)> {
        crate::with_size!(
            self.bits()?,
            Self::request_at,
            (self, user, view, colour_predecryption, rng)
        )
    }

    fn request_at<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        view: View,
        colour_predecryption: ColourPredecryption,
        rng: &mut Rng,
    ) -> Result<(Vec<u8>, PendingFile)> {
        let (_, keys) = self.load::<H, L, W>(user)?;
        let seal = self.load_seal(Params::<H, L>::MODULUS_BITS)?;
        let me = ImageUser::new(
            user,
            &keys.colour,
            keys.encryption.opacity.fingerprint(),
            keys.enrolment,
        )
        .with_seal_key(seal);
        let (req, pending) = me.request_with(view, colour_predecryption, rng)?;
        let file = PendingFile {
            user: user.into(),
            request_id: pending.request_id,
            seed: pending.seed.0,
            view: pending.view,
            request_digest: pending.request_digest,
        };
        Ok((req.encode()?, file))
    }

    /// `decrypt`: the encrypted image (and, for a per-pixel render, the
    /// public cloud's pre-decrypted pixels) → the image; the size is the
    /// image header's.
    pub fn decrypt(
        &self,
        pending: &PendingFile,
        image: &[u8],
        pixels: Option<&[u8]>,
        background: [u8; 3],
    ) -> Result<Image> {
        let (_, header) = crypt3d_render::messages::peek_header(image)?;
        crate::with_size!(
            header.modulus_bits(),
            Self::decrypt_at,
            (self, pending, image, pixels, background)
        )
    }

    fn decrypt_at<const H: usize, const L: usize, const W: usize>(
        &self,
        pending: &PendingFile,
        image: &[u8],
        pixels: Option<&[u8]>,
        background: [u8; 3],
    ) -> Result<Image> {
        let max = usize::try_from(MAX_MESSAGE).unwrap_or(usize::MAX);
        let mut img = EncryptedImage::decode(image, max)?;
        match (pixels, img.pixels_detached()) {
            (Some(p), true) => img.attach_pixels(PredecryptedPixels::decode(p, max)?)?,
            (None, true) => return Err(Error::PixelsNeeded),
            (Some(_), false) => return Err(Error::PixelsNotExpected),
            (None, false) => {}
        }
        let (_, keys) = self.load::<H, L, W>(&pending.user)?;
        let me = ImageUser::new(
            &pending.user,
            &keys.colour,
            keys.encryption.opacity.fingerprint(),
            keys.enrolment,
        );
        let p = PendingRequest {
            request_id: pending.request_id,
            seed: PermutationSeed(pending.seed),
            view: pending.view,
            request_digest: pending.request_digest,
        };
        me.decrypt::<H, L>(&img, &p, background)
            .map_err(|e| match e {
                crypt3d_render::Error::Crypto(crypt3d_core::Error::Decryption) => Error::WrongKey {
                    keys: self.keys_path(),
                },
                other => other.into(),
            })
    }
}

/// What a view of the volume file at `path` is framed on: its physical
/// extent along the index axes and its patient orientation, from its
/// public header only (a user holding a copy of the file, or its first
/// kilobytes, frames a request with it).
pub fn framing_of(path: &Path) -> Result<([f64; 3], crypt3d_render::Orientation)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io("reading", path, e))?;
    let stream = crypt3d_format::VolumeStream::open(
        std::io::BufReader::new(file),
        &crypt3d_format::Limits::DEFAULT,
    )
    .map_err(|source| Error::Volume {
        path: path.to_path_buf(),
        source,
    })?;
    let h = crypt3d_format::ChunkReader::header(&stream);
    let extent = crypt3d_render::sampling::physical_extent(h.dims, h.spacing);
    let orientation = match h.metadata(crypt3d_render::sampling::ORIENTATION_KEY) {
        Some(t) => crypt3d_render::Orientation::from_text(t).map_err(|_| Error::Corrupted {
            path: path.to_path_buf(),
            what: "volume header's orientation",
        })?,
        None => crypt3d_render::Orientation::IDENTITY,
    };
    Ok((extent, orientation))
}

/// What an image user keeps between `request` and `decrypt` (owner-only:
/// it holds the permutation seed).
#[derive(Serialize, Deserialize)]
pub struct PendingFile {
    user: String,
    request_id: [u8; 16],
    seed: [u8; 32],
    view: View,
    /// Digest of the request sent: the image must answer exactly it.
    request_digest: [u8; 32],
}

impl std::fmt::Debug for PendingFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PendingFile")
            .field("user", &self.user)
            .field("seed", &"<redacted>")
            .finish_non_exhaustive()
    }
}

impl Drop for PendingFile {
    fn drop(&mut self) {
        zeroize::Zeroize::zeroize(&mut self.seed);
    }
}

impl PendingFile {
    /// The user who made the request.
    pub fn user(&self) -> &str {
        &self.user
    }

    /// The view asked for.
    pub fn view(&self) -> &View {
        &self.view
    }

    /// The permutation seed (for a view of what the private cloud holds).
    pub fn seed(&self) -> PermutationSeed {
        PermutationSeed(self.seed)
    }

    /// Saves it (owner-only).
    pub fn save(&self, path: &Path, modulus_bits: u32) -> Result<()> {
        container::save(path, Kind::Pending, modulus_bits, self)
    }

    /// Loads one.
    pub fn load(path: &Path, modulus_bits: u32) -> Result<Self> {
        let p: Self = container::load(path, Kind::Pending, modulus_bits)?;
        check_name(&p.user, "user id")?;
        Ok(p)
    }
}
