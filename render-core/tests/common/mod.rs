//! Set-up shared by render-core's tests and benches: keys and clouds for a
//! few users, the phantom, and alice's user-encrypted and the public
//! cloud's stored file of a volume.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use crypt3d_core::{
    FixedPoint, KeyStore, MasterSecretBundle, ParamsBundle, PrimeKind, UserKeyBundle,
};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::{
    Classified, Shading, TransferFunction, classify,
    parties::{AccessPolicy, ImageUser, PrivateCloud, encrypt_volume, store_volume},
    shepp_logan,
};
use rand_core::CryptoRng;

/// Fresh params (plain primes) and master secrets, and for each user its
/// keys, its server-side keys at the public cloud, its opacity key at the
/// private cloud (which also holds the colour master public key) and a
/// place in the access policy.
pub struct World<const H: usize, const L: usize, const W: usize> {
    pub params: ParamsBundle<H, L>,
    pub master: MasterSecretBundle<L>,
    /// The opacity instance's factors (not given to `private` unless a
    /// test does).
    pub opacity_trapdoor: crypt3d_core::Trapdoor<H>,
    /// The colour instance's factors.
    pub colour_trapdoor: crypt3d_core::Trapdoor<H>,
    pub users: Vec<(String, UserKeyBundle<W>)>,
    pub store: KeyStore<W>,
    pub private: PrivateCloud<W>,
    pub policy: AccessPolicy,
}

impl<const H: usize, const L: usize, const W: usize> World<H, L, W> {
    /// Everything drawn from `rng` in order: params, master, each split.
    pub fn new<R: CryptoRng>(rng: &mut R, names: &[&str]) -> Self {
        Self::with_profile(rng, names, crypt3d_core::Profile::Full)
    }

    /// [`World::new`] with keys of another exponent-length profile.
    pub fn with_profile<R: CryptoRng>(
        rng: &mut R,
        names: &[&str],
        profile: crypt3d_core::Profile,
    ) -> Self {
        let (params, master, trapdoors) =
            ParamsBundle::<H, L>::generate_with_trapdoors(rng, PrimeKind::Plain, profile).unwrap();
        let crypt3d_core::TrapdoorBundle {
            colour: colour_trapdoor,
            opacity: opacity_trapdoor,
        } = trapdoors;
        let mut store = KeyStore::new();
        let mut private = PrivateCloud::new();
        private.insert_colour_public_key(&master.colour.public_key(&params.colour).unwrap());
        let mut policy = AccessPolicy::new();
        let mut users = Vec::new();
        for name in names {
            let trapdoors = crypt3d_core::TrapdoorBundle {
                colour: colour_trapdoor.clone(),
                opacity: opacity_trapdoor.clone(),
            };
            let (keys, server): (UserKeyBundle<W>, _) =
                master.split_annihilating(&params, &trapdoors, rng).unwrap();
            store.insert(name, server).unwrap();
            private.insert(name, master.opacity.decryption_key());
            policy.allow(name);
            users.push((name.to_string(), keys));
        }
        Self {
            params,
            master,
            opacity_trapdoor,
            colour_trapdoor,
            users,
            store,
            private,
            policy,
        }
    }

    /// The keys of user `name`.
    pub fn user(&self, name: &str) -> &UserKeyBundle<W> {
        &self.users.iter().find(|(n, _)| n == name).unwrap().1
    }

    /// User `name` as an image user: its colour key and the fingerprint
    /// of the opacity params (it holds no opacity key).
    pub fn image_user(&self, name: &str) -> ImageUser<'_, W> {
        let keys = self.user(name);
        ImageUser::new(
            name,
            &keys.colour,
            keys.opacity.fingerprint(),
            self.enrolment(name),
        )
        .with_seal_key(seal_public())
    }

    /// The enrolment id of user `name` (of its server shares in the store;
    /// zeros for a user the store no longer holds).
    pub fn enrolment(&self, name: &str) -> crypt3d_core::EnrolmentId {
        self.store
            .get(name)
            .map_or(crypt3d_core::EnrolmentId([0; 16]), |k| k.enrolment_id(name))
    }
}

/// The public cloud's seal key of every test (fixed, so runs repeat).
pub fn seal() -> &'static crypt3d_render::SealSecretKey {
    static KEY: std::sync::LazyLock<crypt3d_render::SealSecretKey> =
        std::sync::LazyLock::new(|| {
            use rand_chacha::rand_core::SeedableRng;
            crypt3d_render::SealSecretKey::generate(&mut rand_chacha::ChaCha20Rng::seed_from_u64(
                0x5ea1,
            ))
        });
    &KEY
}

/// Its public half, as users hold it.
pub fn seal_public() -> crypt3d_render::SealPublicKey {
    seal().public_key().unwrap()
}

/// The classified, shaded Shepp–Logan phantom of side `n`.
pub fn phantom(n: usize) -> Classified {
    classify(
        &shepp_logan(n),
        &TransferFunction::phantom(),
        Some(&Shading::default()),
    )
    .unwrap()
}

/// The user-encrypted file of `v` in `layout`, outsourced by "alice" with
/// `keys` (default fixed point, 64-bit colour slots).
pub fn encrypt_file<const H: usize, const L: usize, const W: usize, R: CryptoRng>(
    v: &Classified,
    params: &ParamsBundle<H, L>,
    keys: &UserKeyBundle<W>,
    layout: Layout,
    rng: &mut R,
) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("user.3dcv");
    encrypt_volume(
        v,
        params,
        &keys.encryption_keys(params).unwrap(),
        "alice",
        &[],
        layout,
        &FixedPoint::DEFAULT,
        64,
        &path,
        rng,
        |_, _| {},
    )
    .unwrap();
    std::fs::read(&path).unwrap()
}

/// The public cloud's stored (re-encrypted) file of a user-encrypted one.
pub fn store_file<const H: usize, const L: usize, const W: usize>(
    user_file: &[u8],
    store: &KeyStore<W>,
) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("server.3dcv");
    let uv = VolumeView::parse(user_file, &Limits::DEFAULT).unwrap();
    store_volume::<H, L, W>(&uv, store, &path, |_, _| {}).unwrap();
    std::fs::read(&path).unwrap()
}
