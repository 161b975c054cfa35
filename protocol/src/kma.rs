//! Key Management Authority: params, master secrets, enrolment and
//! revocation. Its directory holds `params.3dk`, `master.3dk`,
//! `trapdoors.3dk` (the factorisations of both moduli, without which it
//! enrols nobody: the annihilating split needs them), and `public-cloud-seal.3dk`, the public
//! cloud's seal key pair (made here; its public half goes to every user,
//! its secret to the public cloud).

use std::path::{Path, PathBuf};

use crypt3d_core::{
    EnrolmentId, MasterPublicKey, MasterSecretBundle, Params, ParamsBundle, PrimeKind, Profile,
    ServerKeyBundle, Trapdoor, TrapdoorBundle, UserKey, UserKeyBundle,
};

use crypt3d_render::{SealPublicKey, SealSecretKey};

use crate::{
    Error, Result, Rng,
    container::{self, Kind},
    fsio::{self, DirLock, StagedDir},
    names::check_name,
    private::PrivateCloudDir,
    public::{PublicCloudDir, rules},
    user::{UserDir, UserKeys, WriterKeys},
    users::{self, Enrol, KeyHolders},
};

/// What the private cloud receives for one image user: the opacity
/// instance's decryption key and (when the KMA kept it) its trapdoor, and
/// the colour instance's master public key (for per-pixel colour
/// pre-decryption).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct PrivateShare<const H: usize, const L: usize, const W: usize> {
    /// The opacity instance's decryption key: its master secret `x^A`
    /// ([`crypt3d_core::MasterSecret::decryption_key`]). Partial renders
    /// carry opacity under the master key, so the public cloud does no
    /// per-sample opacity work; the user's own opacity share `x_{i1}^A` is
    /// given to nobody (SECURITY.md).
    pub opacity: UserKey<W>,
    /// The factorisation of the opacity instance's `n`, for CRT decryption
    /// of opacity (about 4× faster; it opens nothing the opacity master
    /// secret does not: SECURITY.md). `None` from a KMA initialised before
    /// trapdoors were kept.
    pub opacity_trapdoor: Option<Trapdoor<H>>,
    /// `h = g^x` of the colour instance.
    pub colour_public: MasterPublicKey<L>,
}

/// One enrolment: per party, exactly what that party receives.
#[derive(Debug)]
pub struct Enrolment<const H: usize, const L: usize, const W: usize> {
    /// The public params (everyone's).
    pub params: ParamsBundle<H, L>,
    /// For the user: id, colour user-side key, encryption keys.
    pub user: UserKeys<L, W>,
    /// For the user too: the public cloud's seal key, which its requests'
    /// permutation seeds are sealed to.
    pub seal: SealPublicKey,
    /// For the public cloud's Key Store: the server-side keys.
    pub public_cloud: ServerKeyBundle<W>,
    /// For the private cloud.
    pub private_cloud: PrivateShare<H, L, W>,
}

/// The KMA's record of enrolments (`enrolments.log`).
pub const ENROLMENT_LOG: &str = "enrolments.log";

/// A KMA directory.
#[derive(Debug, Clone)]
pub struct Kma {
    dir: PathBuf,
    bits: u32,
}

impl Kma {
    fn params_path(dir: &Path) -> PathBuf {
        dir.join("params.3dk")
    }

    fn master_path(dir: &Path) -> PathBuf {
        dir.join("master.3dk")
    }

    fn trapdoor_path(dir: &Path) -> PathBuf {
        dir.join("trapdoors.3dk")
    }

    fn seal_path(dir: &Path) -> PathBuf {
        dir.join("public-cloud-seal.3dk")
    }

    /// The public cloud's seal secret key, made (and kept here) the first
    /// time it is needed by a KMA initialised before seal keys existed.
    /// Callers hold the KMA's lock.
    fn seal_key(&self, rng: &mut Rng) -> Result<SealSecretKey> {
        let path = Self::seal_path(&self.dir);
        if let Some(k) = container::load_optional(&path, Kind::SealSecret, self.bits)? {
            return Ok(k);
        }
        let k = SealSecretKey::generate(rng);
        container::save(&path, Kind::SealSecret, self.bits, &k)?;
        Ok(k)
    }

    /// The public cloud's seal key pair's secret, for the public cloud's
    /// directory (`kma issue --role public` writes it beside the cloud's
    /// TLS identity; the file flow's enrolment writes it into the public
    /// cloud's directory).
    pub fn public_cloud_seal_key(&self, rng: &mut Rng) -> Result<SealSecretKey> {
        let _kma = DirLock::exclusive(&self.dir)?;
        self.seal_key(rng)
    }

    /// `Init` for both instances: generates params and master secrets of
    /// `profile` (recorded in the master secrets and in every key split
    /// from them) into a new directory `dir` (which must not exist, or be
    /// empty). The
    /// directory is built under a temporary name and renamed into place, so
    /// a failure or a signal leaves nothing half-made.
    pub fn init(
        dir: &Path,
        size: crate::KeySize,
        kind: PrimeKind,
        profile: Profile,
        rng: &mut Rng,
    ) -> Result<Self> {
        crate::with_size!(
            size.modulus_bits(),
            Self::init_at,
            (dir, kind, profile, rng)
        )
    }

    fn init_at<const H: usize, const L: usize, const W: usize>(
        dir: &Path,
        kind: PrimeKind,
        profile: Profile,
        rng: &mut Rng,
    ) -> Result<Self> {
        if std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some()) {
            return Err(Error::AlreadyInitialised {
                dir: dir.to_path_buf(),
            });
        }
        if let Some(parent) = dir.parent().filter(|d| !d.as_os_str().is_empty()) {
            fsio::ensure_private_dir(parent).or_else(|e| match e {
                // An existing shared parent (a home or /tmp) is fine:
                // the KMA directory itself is owner-only.
                Error::WritableByOthers { .. } => Ok(()),
                e => Err(e),
            })?;
        }
        let staged = StagedDir::new(dir)?;
        let (params, master, trapdoors) =
            ParamsBundle::<H, L>::generate_with_trapdoors(rng, kind, profile)?;
        let bits = Params::<H, L>::MODULUS_BITS;
        container::save(&Self::params_path(&staged.tmp), Kind::Params, bits, &params)?;
        container::save(
            &Self::master_path(&staged.tmp),
            Kind::MasterSecret,
            bits,
            &master,
        )?;
        container::save(
            &Self::trapdoor_path(&staged.tmp),
            Kind::KmaTrapdoors,
            bits,
            &trapdoors,
        )?;
        container::save(
            &Self::seal_path(&staged.tmp),
            Kind::SealSecret,
            bits,
            &SealSecretKey::generate(rng),
        )?;
        staged.commit(dir)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            bits,
        })
    }

    /// Opens an initialised KMA directory.
    pub fn open(dir: &Path) -> Result<Self> {
        let bits = container::peek_bits(&Self::params_path(dir), Kind::Params)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            bits,
        })
    }

    /// Bits of n.
    pub fn bits(&self) -> u32 {
        self.bits
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The public params.
    pub fn params<const H: usize, const L: usize>(&self) -> Result<ParamsBundle<H, L>> {
        container::load(
            &Self::params_path(&self.dir),
            Kind::Params,
            Params::<H, L>::MODULUS_BITS,
        )
    }

    /// The master secrets (checked against the size the params are loaded
    /// at, as [`Kma::params`] does).
    fn master<const H: usize, const L: usize>(&self) -> Result<MasterSecretBundle<L>> {
        container::load(
            &Self::master_path(&self.dir),
            Kind::MasterSecret,
            Params::<H, L>::MODULUS_BITS,
        )
    }

    /// Both instances' trapdoors, if this KMA kept them (checked against
    /// the params).
    fn trapdoors<const H: usize, const L: usize>(
        &self,
        params: &ParamsBundle<H, L>,
    ) -> Result<Option<TrapdoorBundle<H>>> {
        let t: Option<TrapdoorBundle<H>> = container::load_optional(
            &Self::trapdoor_path(&self.dir),
            Kind::KmaTrapdoors,
            Params::<H, L>::MODULUS_BITS,
        )?;
        if let Some(t) = &t {
            t.colour.check(&params.colour)?;
            t.opacity.check(&params.opacity)?;
        }
        Ok(t)
    }

    /// `KeyGen` for both instances: a fresh split for `user`, sorted by the
    /// party that receives each part. Writes nothing (but the public
    /// cloud's seal key, the first time a KMA of an older release needs
    /// it).
    pub fn enrol<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        rng: &mut Rng,
    ) -> Result<Enrolment<H, L, W>> {
        check_name(user, "user id")?;
        let params: ParamsBundle<H, L> = self.params()?;
        let master = self.master::<H, L>()?;
        // Annihilating server shares (multiples of 2n): no ciphertext a
        // party submits makes the public cloud an oracle on them
        // (SECURITY.md, "Annihilating server shares"). They need the
        // factorisations.
        let trapdoors = self.trapdoors(&params)?.ok_or(Error::NoTrapdoors)?;
        let (uk, sk): (UserKeyBundle<W>, ServerKeyBundle<W>) =
            master.split_annihilating(&params, &trapdoors, rng)?;
        let encryption = uk.encryption_keys(&params)?;
        let colour_public = master.colour.public_key(&params.colour)?;
        let UserKeyBundle { colour, .. } = uk;
        let opacity = master.opacity.decryption_key();
        let opacity_trapdoor = Some(trapdoors.opacity);
        let enrolment = sk.enrolment_id(user);
        let user = UserKeys::new(user, colour, encryption, enrolment, &params)?;
        let seal = self
            .seal_key(rng)?
            .public_key()
            .map_err(crypt3d_render::Error::from)?;
        Ok(Enrolment {
            params,
            user,
            seal,
            public_cloud: sk,
            private_cloud: PrivateShare {
                opacity,
                opacity_trapdoor,
                colour_public,
            },
        })
    }

    /// `add-user`: enrols `user` and delivers each part: the user's keys
    /// to `user_dir`, the server-side keys to the public cloud's Key
    /// Store and (for an image user) the opacity key and colour master
    /// public key to the private cloud. Runs under the locks of the KMA and
    /// both clouds (in that order), checks that the user is new everywhere
    /// before writing anything, and undoes its writes if a later one fails.
    ///
    /// A revoked id is enrolled again only with [`Enrol::Again`] (and that
    /// only for a revoked id): the new holder gets new keys and none of the
    /// old holder's grants, and requests made under the old keys are
    /// refused (their enrolment id is the old one). Each enrolment is
    /// logged in the KMA's `enrolments.log`.
    pub fn add_user(
        &self,
        user: &str,
        how: Enrol,
        user_dir: &UserDir,
        public: &PublicCloudDir,
        private: Option<&PrivateCloudDir>,
        rng: &mut Rng,
    ) -> Result<()> {
        crate::with_size!(
            self.bits,
            Self::add_user_at,
            (self, user, how, user_dir, public, private, rng)
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn add_user_at<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        how: Enrol,
        user_dir: &UserDir,
        public: &PublicCloudDir,
        private: Option<&PrivateCloudDir>,
        rng: &mut Rng,
    ) -> Result<()> {
        check_name(user, "user id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        let _pub = public.lock()?;
        let _priv = private.map(PrivateCloudDir::lock).transpose()?;
        if user_dir.has_keys() {
            return Err(Error::AlreadyEnrolled {
                user: user.into(),
                at: "the user directory holds a key file",
            });
        }
        rules::admit_user(&mut public.catalogue(self.bits), user)?;
        users::may_enrol(&mut public.catalogue(self.bits), user, how)?;
        if let Some(p) = private {
            users::may_enrol(&mut p.key_holders(self.bits), user, how)?;
        }
        let mut store = public.load_keystore::<W>(self.bits)?;
        let revoked_before = store.is_revoked(user);
        let e = self.enrol::<H, L, W>(user, rng)?;
        // The public cloud's seal key goes with its first user.
        public.ensure_seal(&self.seal_key(rng)?, self.bits)?;
        user_dir.deliver(&e.params, &e.user, &e.seal)?;
        store.insert(user, e.public_cloud)?;
        if let Err(err) = public.save_keystore(&store, self.bits) {
            user_dir.remove();
            return Err(err);
        }
        if let Some(p) = private
            && let Err(err) = p.enrol(user, e.private_cloud, self.bits)
        {
            store.withdraw(user, revoked_before);
            let _ = public.save_keystore(&store, self.bits);
            user_dir.remove();
            return Err(err);
        }
        self.log_enrolment(user, how, &e.user.enrolment())
    }

    /// Appends an enrolment to the KMA's `enrolments.log` (owner-only, one
    /// line each: seconds since the epoch, `enrol` or `reenrol`, the id,
    /// its enrolment id), the record of every decision to give an id keys.
    pub fn log_enrolment(&self, user: &str, how: Enrol, id: &EnrolmentId) -> Result<()> {
        let what = how.as_str();
        let at = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        fsio::append_line(
            &self.dir.join(ENROLMENT_LOG),
            &format!("{at} {what} {user} {id}"),
        )
    }

    /// `add-user` for clouds reached over a network: enrols `user`,
    /// delivers the user's keys to `user_dir` (which must hold none) and
    /// returns what each cloud receives, for the caller to send. If the
    /// sending fails, [`UserDir::discard`] takes the keys back.
    #[allow(clippy::type_complexity)]
    pub fn enrol_into<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        user_dir: &UserDir,
        rng: &mut Rng,
    ) -> Result<(ServerKeyBundle<W>, PrivateShare<H, L, W>)> {
        check_name(user, "user id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        if user_dir.has_keys() {
            return Err(Error::AlreadyEnrolled {
                user: user.into(),
                at: "the user directory holds a key file",
            });
        }
        let e = self.enrol::<H, L, W>(user, rng)?;
        user_dir.deliver(&e.params, &e.user, &e.seal)?;
        Ok((e.public_cloud, e.private_cloud))
    }

    /// `add-writer`: makes `writer` a trusted outsourcer. Its directory
    /// gets the params and the master public keys `g^x` (`writer.3dk`),
    /// under which it writes server-encrypted volumes directly; the public
    /// cloud lists it as a trusted writer, whose volumes it validates
    /// instead of re-encrypting. `g^x` is a write capability that only a
    /// rotation of `x` revokes (SECURITY.md). Under the KMA's and the
    /// public cloud's locks; nothing is written if the writer exists.
    pub fn add_writer(
        &self,
        writer: &str,
        writer_dir: &UserDir,
        public: &PublicCloudDir,
    ) -> Result<()> {
        crate::with_size!(
            self.bits,
            Self::add_writer_at,
            (self, writer, writer_dir, public)
        )
    }

    fn add_writer_at<const H: usize, const L: usize, const W: usize>(
        &self,
        writer: &str,
        writer_dir: &UserDir,
        public: &PublicCloudDir,
    ) -> Result<()> {
        check_name(writer, "writer id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        let _pub = public.lock()?;
        if writer_dir.has_writer_keys() {
            return Err(Error::WriterExists {
                writer: writer.into(),
            });
        }
        rules::admit_writer(&mut public.catalogue(self.bits), writer)?;
        let mut writers = public.load_writers(self.bits)?;
        self.deliver_writer::<H, L>(writer, writer_dir)?;
        writers.insert(writer.into());
        if let Err(e) = public.save_writers(&writers, self.bits) {
            let _ = std::fs::remove_file(writer_dir.writer_path());
            return Err(e);
        }
        Ok(())
    }

    /// `add-writer` for a public cloud reached over a network: delivers
    /// the writer's keys (params and `g^x`) to `writer_dir`, which must
    /// hold none; the caller then registers the writer with the public
    /// cloud, and on failure removes [`UserDir::writer_path`].
    pub fn add_writer_into(&self, writer: &str, writer_dir: &UserDir) -> Result<()> {
        crate::with_size!(
            self.bits,
            Self::add_writer_into_at,
            (self, writer, writer_dir)
        )
    }

    fn add_writer_into_at<const H: usize, const L: usize, const W: usize>(
        &self,
        writer: &str,
        writer_dir: &UserDir,
    ) -> Result<()> {
        check_name(writer, "writer id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        if writer_dir.has_writer_keys() {
            return Err(Error::WriterExists {
                writer: writer.into(),
            });
        }
        self.deliver_writer::<H, L>(writer, writer_dir)
    }

    fn deliver_writer<const H: usize, const L: usize>(
        &self,
        writer: &str,
        writer_dir: &UserDir,
    ) -> Result<()> {
        let params: ParamsBundle<H, L> = self.params()?;
        let master = self.master::<H, L>()?;
        let keys = WriterKeys {
            writer: writer.into(),
            keys: master.public_keys(&params)?,
        };
        writer_dir.deliver_writer(&params, &keys)
    }

    /// Removes `writer` from the public cloud's trusted writers: its
    /// volumes are no longer accepted already server-encrypted. It keeps
    /// `g^x`, and volumes are not signed, so a removed writer could still
    /// write under the id of a listed one: revoking a writer's capability
    /// needs a new `x` (a new KMA).
    pub fn revoke_writer(&self, writer: &str, public: &PublicCloudDir) -> Result<()> {
        check_name(writer, "writer id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        let _pub = public.lock()?;
        let mut writers = public.load_writers(self.bits)?;
        if !writers.remove(writer) {
            return Err(Error::NotATrustedWriter {
                owner: writer.into(),
            });
        }
        public.save_writers(&writers, self.bits)
    }

    /// `Revoke(i)`: deletes the user's server-side keys at the public cloud
    /// and (given `private`) its opacity key at the private cloud. Nothing
    /// is re-encrypted. Under the KMA's and both clouds' locks. A
    /// revocation done at the public cloud alone (`private` `None`) is
    /// finished by a later call naming the private cloud; a call with
    /// nothing left to revoke is refused.
    pub fn revoke(
        &self,
        user: &str,
        public: &PublicCloudDir,
        private: Option<&PrivateCloudDir>,
    ) -> Result<()> {
        crate::with_size!(self.bits, Self::revoke_at, (self, user, public, private))
    }

    fn revoke_at<const H: usize, const L: usize, const W: usize>(
        &self,
        user: &str,
        public: &PublicCloudDir,
        private: Option<&PrivateCloudDir>,
    ) -> Result<()> {
        check_name(user, "user id")?;
        let _kma = DirLock::exclusive(&self.dir)?;
        let _pub = public.lock()?;
        let _priv = private.map(PrivateCloudDir::lock).transpose()?;
        let mut at_public = public.catalogue(self.bits);
        // Revoked at the public cloud already (--public-only before): what
        // is left is the private cloud's opacity key.
        let finishing = !at_public.holds_keys(user)?
            && at_public.was_revoked(user)?
            && match private {
                Some(p) => p.key_holders(self.bits).holds_keys(user)?,
                None => false,
            };
        if !finishing {
            users::revoke(&mut at_public, user)?;
        }
        if let Some(p) = private {
            // Enrolled while no private cloud was named, a user holds no
            // keys there: nothing to revoke.
            let mut held = p.key_holders(self.bits);
            if held.holds_keys(user)? {
                users::revoke(&mut held, user)?;
            }
        }
        Ok(())
    }
}
