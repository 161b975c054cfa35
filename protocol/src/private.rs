//! Private Cloud Server directory: the image users it serves and the
//! opacity instances' decryption keys (`opacity-keys.3dk`), their
//! trapdoors where the KMA kept them (`opacity-trapdoors.3dk`), and the
//! colour master public keys (`colour-public.3dk`). Changes run under the
//! directory's lock.

use std::{
    collections::BTreeSet,
    path::{Path, PathBuf},
};

use serde::{Deserialize, Serialize};

use crypt3d_core::{MasterPublicKey, Trapdoor, UserKey};
use crypt3d_render::{
    messages::{
        ColourPredecryption, Message, MessageError, MessageKind, PartialRenderHead,
        PartialRenderReader, Problem,
    },
    parties::{CompositingSeed, ImagePiece, PrivateCloud},
};

use crate::{
    Error, Result, Rng,
    container::{self, Kind},
    fsio::{self, DirLock},
    kma::PrivateShare,
};

/// Largest partial-render head accepted (a head holds one length per ray:
/// at most 3 bytes each for the largest image, 8192² rays).
pub const MAX_HEAD: u64 = 256 << 20;

/// The private cloud's `opacity-keys.3dk` (KEYS.md kind 5): the users it
/// serves and the opacity decryption keys it holds (one per opacity
/// instance: the KMA's opacity master secret).
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(bound = "")]
pub struct OpacityKeys<const W: usize> {
    users: BTreeSet<String>,
    keys: Vec<UserKey<W>>,
}

impl<const W: usize> OpacityKeys<W> {
    /// The users served.
    pub fn users(&self) -> impl Iterator<Item = &str> {
        self.users.iter().map(String::as_str)
    }

    /// The opacity decryption keys, one per opacity instance.
    pub fn keys(&self) -> &[UserKey<W>] {
        &self.keys
    }
}

/// A private cloud's directory.
#[derive(Debug, Clone)]
pub struct PrivateCloudDir {
    dir: PathBuf,
}

/// What `finish` produced.
#[derive(Debug)]
pub struct Finished {
    /// The encrypted image, for the user.
    pub image: Vec<u8>,
    /// Per-pixel colour pre-decryption: the pixels, for the public cloud.
    pub pixels: Option<Vec<u8>>,
}

impl PrivateCloudDir {
    /// The private cloud at `dir` (created owner-only when first written).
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

    fn keys_path(&self) -> PathBuf {
        self.dir.join("opacity-keys.3dk")
    }

    fn colour_public_path(&self) -> PathBuf {
        self.dir.join("colour-public.3dk")
    }

    fn trapdoors_path(&self) -> PathBuf {
        self.dir.join("opacity-trapdoors.3dk")
    }

    fn load_trapdoors<const H: usize>(&self, bits: u32) -> Result<Vec<Trapdoor<H>>> {
        Ok(
            container::load_optional(&self.trapdoors_path(), Kind::Trapdoors, bits)?
                .unwrap_or_default(),
        )
    }

    fn load_keys<const W: usize>(&self, bits: u32) -> Result<OpacityKeys<W>> {
        Ok(
            container::load_optional(&self.keys_path(), Kind::OpacityKeys, bits)?
                .unwrap_or_default(),
        )
    }

    fn load_colour_public<const L: usize>(&self, bits: u32) -> Result<Vec<MasterPublicKey<L>>> {
        Ok(
            container::load_optional(&self.colour_public_path(), Kind::ColourPublicKey, bits)?
                .unwrap_or_default(),
        )
    }

    /// The users this cloud serves, as the enrolment rules see them
    /// ([`crate::users`]), at one key size (callers hold the lock).
    pub fn key_holders(&self, bits: u32) -> PrivateKeyHolders<'_> {
        PrivateKeyHolders { dir: self, bits }
    }

    /// Whether the cloud serves `user`.
    pub fn has_user<const W: usize>(&self, user: &str, bits: u32) -> Result<bool> {
        Ok(self.load_keys::<W>(bits)?.users.contains(user))
    }

    /// Stores what the KMA hands the private cloud for `user` (callers hold
    /// the lock).
    pub(crate) fn enrol<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        share: PrivateShare<H, L, W>,
        bits: u32,
    ) -> Result<()> {
        // The trapdoor first: holding it without the user is harmless (it
        // opens what the opacity key, given to every private cloud, does).
        if let Some(t) = share.opacity_trapdoor {
            let mut all = self.load_trapdoors::<H>(bits)?;
            let fp = t.fingerprint();
            all.retain(|k| k.fingerprint() != fp);
            all.push(t);
            container::save(&self.trapdoors_path(), Kind::Trapdoors, bits, &all)?;
        }
        let mut keys = self.load_keys::<W>(bits)?;
        keys.users.insert(user.to_string());
        // One key per opacity instance (the same for every user).
        let fp = share.opacity.fingerprint();
        keys.keys.retain(|k| k.fingerprint() != fp);
        keys.keys.push(share.opacity);
        container::save(&self.keys_path(), Kind::OpacityKeys, bits, &keys)?;
        let mut pks = self.load_colour_public::<L>(bits)?;
        if !pks.contains(&share.colour_public) {
            pks.push(share.colour_public);
            container::save(
                &self.colour_public_path(),
                Kind::ColourPublicKey,
                bits,
                &pks,
            )?;
        }
        Ok(())
    }

    /// Stops serving `user` (revocation; callers hold the lock).
    pub(crate) fn remove<const W: usize>(&self, user: &str, bits: u32) -> Result<()> {
        let mut keys = self.load_keys::<W>(bits)?;
        if keys.users.remove(user) {
            container::save(&self.keys_path(), Kind::OpacityKeys, bits, &keys)?;
        }
        Ok(())
    }

    /// `finish` (Rendering Finisher): a partial render (read from `partial`
    /// ray batch by ray batch, never whole in memory) → the encrypted image
    /// (for the user) and, with per-pixel colour pre-decryption, the pixels
    /// (for the public cloud). `pixels_wanted` says whether the caller has
    /// somewhere to put the pixels: a per-pixel render without it is
    /// refused before any work. The size is the partial render's.
    /// `progress(done, total)` counts rays.
    pub fn finish(
        &self,
        partial: &Path,
        pixels_wanted: bool,
        rng: &mut Rng,
        progress: impl FnMut(u64, u64),
    ) -> Result<Finished> {
        let bits = partial_render_header(partial)?.modulus_bits();
        crate::with_size!(
            bits,
            Self::finish_at,
            (self, partial, bits, pixels_wanted, rng, progress)
        )
    }

    fn finish_at<const H: usize, const L: usize, const W: usize>(
        &self,
        partial: &Path,
        bits: u32,
        pixels_wanted: bool,
        rng: &mut Rng,
        progress: impl FnMut(u64, u64),
    ) -> Result<Finished> {
        let keys = {
            let _lock = self.lock()?;
            let OpacityKeys { users, keys } = self.load_keys::<W>(bits)?;
            FinishKeys {
                users,
                opacity: keys,
                colour_public: self.load_colour_public::<L>(bits)?,
                trapdoors: self.load_trapdoors::<H>(bits)?,
            }
        };
        finish_with::<H, L, W>(partial, keys, pixels_wanted, rng, progress)
    }
}

/// What the Rendering Finisher needs, wherever it is kept: the users it
/// serves, the opacity decryption keys, the colour master public keys
/// and (optionally) the opacity trapdoors.
#[derive(Debug)]
pub struct FinishKeys<const H: usize, const L: usize, const W: usize> {
    /// The users served (a partial render for anyone else is refused).
    pub users: BTreeSet<String>,
    /// The opacity instances' decryption keys.
    pub opacity: Vec<UserKey<W>>,
    /// The colour instances' master public keys.
    pub colour_public: Vec<MasterPublicKey<L>>,
    /// The opacity instances' factorisations (CRT decryption).
    pub trapdoors: Vec<Trapdoor<H>>,
}

impl<const H: usize, const L: usize, const W: usize> Default for FinishKeys<H, L, W> {
    fn default() -> Self {
        Self {
            users: BTreeSet::new(),
            opacity: Vec::new(),
            colour_public: Vec::new(),
            trapdoors: Vec::new(),
        }
    }
}

impl<const H: usize, const L: usize, const W: usize> FinishKeys<H, L, W> {
    /// The Rendering Finisher holding these keys.
    fn into_cloud(self) -> PrivateCloud<W> {
        let mut cloud = PrivateCloud::<W>::new();
        let FinishKeys {
            users,
            opacity,
            colour_public: pks,
            trapdoors,
        } = self;
        for k in opacity {
            cloud.insert_opacity_key(k);
        }
        for u in users {
            cloud.allow(&u);
        }
        for pk in &pks {
            cloud.insert_colour_public_key(pk);
        }
        for t in trapdoors {
            cloud.insert_opacity_trapdoor(t);
        }
        cloud
    }

    /// Adds a user this cloud serves with what the KMA gave it for them
    /// (the store of a server keeps one share per user): one key, public
    /// key and trapdoor per params, whoever else holds the same.
    pub fn serve(&mut self, user: String, share: PrivateShare<H, L, W>) {
        self.users.insert(user);
        let fp = share.opacity.fingerprint();
        if !self.opacity.iter().any(|k| k.fingerprint() == fp) {
            self.opacity.push(share.opacity);
        }
        if let Some(t) = share.opacity_trapdoor {
            let fp = t.fingerprint();
            if !self.trapdoors.iter().any(|k| k.fingerprint() == fp) {
                self.trapdoors.push(t);
            }
        }
        let fp = share.colour_public.fingerprint();
        if !self.colour_public.iter().any(|k| k.fingerprint() == fp) {
            self.colour_public.push(share.colour_public);
        }
    }
}

/// The users a private cloud's directory serves, as the enrolment rules'
/// [`crate::users::KeyHolders`] (it keeps no memory of revoked users: its
/// ids name no owners). Made by [`PrivateCloudDir::key_holders`].
#[derive(Debug)]
pub struct PrivateKeyHolders<'d> {
    dir: &'d PrivateCloudDir,
    bits: u32,
}

impl crate::users::KeyHolders for PrivateKeyHolders<'_> {
    type Error = Error;

    fn holder(&self) -> &'static str {
        "at the private cloud"
    }

    fn holds_keys(&mut self, id: &str) -> Result<bool> {
        crate::with_size!(self.bits, serves, (self.dir, self.bits, id))
    }

    fn drop_keys(&mut self, id: &str) -> Result<()> {
        crate::with_size!(self.bits, stop_serving, (self.dir, self.bits, id))
    }
}

fn serves<const H: usize, const L: usize, const W: usize>(
    dir: &PrivateCloudDir,
    bits: u32,
    id: &str,
) -> Result<bool> {
    dir.has_user::<W>(id, bits)
}

fn stop_serving<const H: usize, const L: usize, const W: usize>(
    dir: &PrivateCloudDir,
    bits: u32,
    id: &str,
) -> Result<()> {
    dir.remove::<W>(id, bits)
}

/// The header of the partial render in a file (read from its head only).
pub fn partial_render_header(path: &Path) -> Result<crypt3d_render::messages::Header> {
    let f = fsio::open_regular(path, "partial render")?;
    let reader = PartialRenderReader::new(std::io::BufReader::new(f), MAX_HEAD)?;
    Ok(reader.head().header().clone())
}

/// Rendering Finisher, without a directory: [`PrivateCloudDir::finish`]
/// with the keys given.
pub fn finish_with<const H: usize, const L: usize, const W: usize>(
    partial: &Path,
    keys: FinishKeys<H, L, W>,
    pixels_wanted: bool,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<Finished> {
    let f = fsio::open_regular(partial, "partial render")?;
    let file_len = f
        .metadata()
        .map_err(|e| Error::io("reading", partial, e))?
        .len();
    let reader = open_partial(std::io::BufReader::with_capacity(1 << 20, f))?;
    // The samples the head claims must be in the file before anything
    // is allocated for them.
    check_partial_size(&reader, file_len)?;
    finish_from::<H, L, W, _>(reader, keys, pixels_wanted, rng, progress)
}

/// A partial render arriving as a stream: its head read and validated
/// (under this crate's head-size limit); `input` should be buffered.
pub fn open_partial<R: std::io::Read>(input: R) -> Result<PartialRenderReader<R>> {
    Ok(PartialRenderReader::new(input, MAX_HEAD)?)
}

/// Refuses a partial render whose head claims more sample bytes than
/// `available` (a file's length, or a stream's size limit), before
/// anything is allocated or read for them.
pub fn check_partial_size<R: std::io::Read>(
    reader: &PartialRenderReader<R>,
    available: u64,
) -> Result<()> {
    let head = reader.head();
    let claimed = head
        .ray_lengths()
        .iter()
        .map(|l| u64::from(*l))
        .sum::<u64>()
        .saturating_mul(head.sample_bytes() as u64);
    if claimed > available {
        return Err(Error::Render(crypt3d_render::Error::Message(
            MessageError::new(
                MessageKind::PartialRender,
                Problem::ShorterThanClaimed { claimed, available },
            ),
        )));
    }
    Ok(())
}

/// Rendering Finisher over a partial render arriving as a stream (its
/// head already read, as `reader` does on creation): each ray batch is
/// composited as it arrives. The caller bounds what the head may claim
/// (for a file: its length; for a network stream: a size limit).
pub fn finish_from<const H: usize, const L: usize, const W: usize, R: std::io::Read>(
    reader: PartialRenderReader<R>,
    keys: FinishKeys<H, L, W>,
    pixels_wanted: bool,
    rng: &mut Rng,
    progress: impl FnMut(u64, u64),
) -> Result<Finished> {
    let per_pixel = reader.head().header().colour_predecryption() == ColourPredecryption::PerPixel;
    if per_pixel && !pixels_wanted {
        return Err(Error::PixelsOutNeeded);
    }
    let cloud = keys.into_cloud();
    let done = cloud.finish_stream::<H, L, _, _>(reader, rng, progress)?;
    let pixels = done.predecryption.map(|p| p.encode()).transpose()?;
    Ok(Finished {
        image: done.image.encode()?,
        pixels,
    })
}

/// One scale-out task of the Rendering Finisher: the rays of slots
/// `first .. first + count` of the partial render whose head is `head`,
/// from their samples, composited into a piece of the image with the
/// render's one `seed` ([`PrivateCloud::composite_rays`]).
pub fn composite_piece<const H: usize, const L: usize, const W: usize>(
    keys: FinishKeys<H, L, W>,
    head: &PartialRenderHead,
    seed: &CompositingSeed,
    (first, count): (usize, usize),
    samples: &[u8],
    progress: impl FnMut(u64, u64),
) -> Result<ImagePiece> {
    let cloud = keys.into_cloud();
    Ok(cloud.composite_rays::<H, L>(head, seed, first, count, samples, progress)?)
}

/// The Rendering Finisher's result from the pieces of every ray of the
/// render whose head is `head`, in slot order ([`PrivateCloud::assemble`]):
/// what [`finish_from`] gives for the same render and seed.
pub fn assemble_pieces<const H: usize, const L: usize, const W: usize>(
    keys: FinishKeys<H, L, W>,
    head: &PartialRenderHead,
    pieces: impl IntoIterator<Item = ImagePiece>,
    pixels_wanted: bool,
) -> Result<Finished> {
    if head.header().colour_predecryption() == ColourPredecryption::PerPixel && !pixels_wanted {
        return Err(Error::PixelsOutNeeded);
    }
    let done = keys.into_cloud().assemble::<H, L>(head, pieces)?;
    let pixels = done.predecryption.map(|p| p.encode()).transpose()?;
    Ok(Finished {
        image: done.image.encode()?,
        pixels,
    })
}

/// Samples in the partial render in a file (read from its head only).
pub fn partial_render_samples(path: &Path) -> Result<u64> {
    let f = fsio::open_regular(path, "partial render")?;
    let reader = PartialRenderReader::new(std::io::BufReader::new(f), MAX_HEAD)?;
    Ok(reader
        .head()
        .ray_lengths()
        .iter()
        .map(|l| u64::from(*l))
        .sum())
}
