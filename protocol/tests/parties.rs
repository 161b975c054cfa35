//! The protocol library's rules, party by party: key distribution,
//! consistency under concurrent commands, the file store's guarantees.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::{
    path::{Path, PathBuf},
    sync::Arc,
};

use crypt3d_core::{PrimeKind, UserKey};
use crypt3d_format::Layout;
use crypt3d_protocol::{
    Error, KeySize, Kma, PrivateCloudDir, PublicCloudDir, UserDir,
    container::{self, Kind},
    fsio, outsourcer,
    users::Enrol,
};
use crypt3d_render::{
    Camera, Error as RenderError, Projection, TransferFunction, View, Work, classify,
    messages::{ColourPredecryption, Message, Problem},
    shepp_logan,
};
use rand_core::SeedableRng;

type Rng = crypt3d_protocol::Rng;
const BITS: u32 = 1024;

struct World {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    kma: Kma,
    public: PublicCloudDir,
    private: PrivateCloudDir,
}

impl World {
    fn user(&self, name: &str) -> UserDir {
        UserDir::new(&self.root.join("users").join(name))
    }

    fn add(&self, name: &str, seed: u64) {
        let mut rng = Rng::seed_from_u64(seed);
        self.kma
            .add_user(
                name,
                Enrol::New,
                &self.user(name),
                &self.public,
                Some(&self.private),
                &mut rng,
            )
            .unwrap();
    }
}

fn world() -> World {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let mut rng = Rng::seed_from_u64(7);
    let kma = Kma::init(
        &root.join("kma"),
        KeySize::N1024,
        PrimeKind::Plain,
        Default::default(),
        &mut rng,
    )
    .unwrap();
    let w = World {
        public: PublicCloudDir::new(&root.join("public")),
        private: PrivateCloudDir::new(&root.join("private")),
        kma,
        root,
        _tmp: tmp,
    };
    w.add("alice", 1);
    w.add("bob", 2);
    w
}

fn pack(w: &World, owner: &str, out: &Path) {
    let vol = shepp_logan(4);
    let v = classify(&vol, &TransferFunction::phantom(), None).unwrap();
    let mut rng = Rng::seed_from_u64(3);
    outsourcer::pack(
        &v,
        &w.user(owner),
        (owner, outsourcer::Ingest::TwoStage),
        Layout::SharedE1,
        &[],
        out,
        &mut rng,
        |_, _| {},
    )
    .unwrap();
}

/// Alice's phantom packed and stored as "head", bob allowed.
fn store_head(w: &World) -> crypt3d_protocol::public::Stored {
    let a = w.root.join("a.3dcv");
    pack(w, "alice", &a);
    w.public
        .store("head", &a, &["bob".into()], false, |_, _| {})
        .unwrap()
}

fn view() -> View {
    View {
        camera: Camera::orbit(
            [3.0; 3],
            30.0,
            20.0,
            1.5,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 2,
        height: 2,
        step: 1.0,
    }
}

/// The secret share's bytes as the container encodes them: the encoding
/// ends with the 272-byte little-endian value and the sign byte; its first
/// 32 bytes are the share's low limbs (its high ones are zero: a share has
/// 1152 of the type's 2176 bits).
fn share_tail(k: &UserKey<34>) -> Vec<u8> {
    let enc = postcard::to_allocvec(k).unwrap();
    let value = enc.len() - 1 - 272;
    let low = enc[value..value + 32].to_vec();
    assert!(low.iter().any(|b| *b != 0));
    low
}

#[test]
fn image_users_hold_no_opacity_key_and_the_private_cloud_holds_no_colour_share() {
    let w = world();
    let keys = std::fs::read(w.user("bob").keys_path()).unwrap();
    let opacity: crypt3d_protocol::private::OpacityKeys<34> = container::load(
        &w.private.dir().join("opacity-keys.3dk"),
        Kind::OpacityKeys,
        BITS,
    )
    .unwrap();
    // The private cloud serves both users with one opacity key: the
    // instance's master secret, which is the KMA's.
    assert_eq!(opacity.users().collect::<Vec<_>>(), ["alice", "bob"]);
    assert_eq!(opacity.keys().len(), 1);
    let master: crypt3d_core::MasterSecretBundle<32> =
        container::load(&w.kma.dir().join("master.3dk"), Kind::MasterSecret, BITS).unwrap();
    let x_a = master.opacity.decryption_key::<34>();
    assert!(crypt3d_core::ctutils_eq(&opacity.keys()[0], &x_a));
    let opacity_key = share_tail(&opacity.keys()[0]);
    assert!(
        !keys
            .windows(opacity_key.len())
            .any(|x| x == opacity_key.as_slice()),
        "bob's key file holds the opacity key"
    );
    let (_, uk) = w.user("bob").load::<16, 32, 34>("bob").unwrap();
    let colour = share_tail(uk.colour());
    let private = std::fs::read(w.private.dir().join("opacity-keys.3dk")).unwrap();
    assert!(
        !private
            .windows(colour.len())
            .any(|x| x == colour.as_slice())
    );
    // And the user's colour share is in its key file (the test finds what it looks for).
    assert!(keys.windows(colour.len()).any(|x| x == colour.as_slice()));
}

/// The KMA keeps the opacity instance's trapdoor (and no colour one) and
/// hands it to the private cloud, which decrypts opacity with it; a
/// private cloud enrolled by a KMA without one (initialised before
/// trapdoors were kept) decrypts with the key, to the same image.
#[test]
fn the_private_cloud_gets_the_opacity_trapdoor_and_works_without_one() {
    // Kept whole: one comparison: the two KMAs' deployments render the same view, step for
    // step.
    let w = world();
    let params: crypt3d_core::ParamsBundle<16, 32> = w.kma.params().unwrap();
    let at_kma: crypt3d_core::TrapdoorBundle<16> =
        container::load(&w.kma.dir().join("trapdoors.3dk"), Kind::KmaTrapdoors, BITS).unwrap();
    at_kma.colour.check(&params.colour).unwrap();
    at_kma.opacity.check(&params.opacity).unwrap();
    let at_private: Vec<crypt3d_core::Trapdoor<16>> = container::load(
        &w.private.dir().join("opacity-trapdoors.3dk"),
        Kind::Trapdoors,
        BITS,
    )
    .unwrap();
    assert_eq!(at_private.len(), 1, "one trapdoor, the opacity instance's");
    at_private[0].check(&params.opacity).unwrap();
    assert!(at_private[0].check(&params.colour).is_err());
    // The private cloud's file holds no colour factor.
    let private_file = std::fs::read(w.private.dir().join("opacity-trapdoors.3dk")).unwrap();
    let colour_factor = postcard::to_allocvec(&at_kma.colour).unwrap();
    assert!(
        !private_file
            .windows(64)
            .any(|x| x == &colour_factor[34..98])
    );
    // A per-voxel volume (the shared layout decrypts opacity by one factor
    // per render, not per sample).
    let a = w.root.join("pv.3dcv");
    let v = classify(&shepp_logan(4), &TransferFunction::phantom(), None).unwrap();
    outsourcer::pack(
        &v,
        &w.user("alice"),
        ("alice", outsourcer::Ingest::TwoStage),
        Layout::PerVoxelE1,
        &[],
        &a,
        &mut Rng::seed_from_u64(3),
        |_, _| {},
    )
    .unwrap();
    w.public
        .store("pv", &a, &["bob".into()], false, |_, _| {})
        .unwrap();
    let render = |w: &World| -> Vec<u8> {
        let mut rng = Rng::seed_from_u64(5);
        let (req, pending) = w
            .user("bob")
            .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
            .unwrap();
        let partial = w.root.join("bob.partial");
        w.public.render("pv", &req, &partial, |_, _| {}).unwrap();
        let done = w
            .private
            .finish(&partial, false, &mut rng, |_, _| {})
            .unwrap();
        let img = w
            .user("bob")
            .decrypt(&pending, &done.image, None, [0; 3])
            .unwrap();
        img.pixels.iter().flatten().copied().collect()
    };
    let with = render(&w);
    assert!(with.iter().any(|b| *b > 0));
    // As if enrolled by an older KMA: no trapdoor file.
    std::fs::remove_file(w.private.dir().join("opacity-trapdoors.3dk")).unwrap();
    assert_eq!(render(&w), with);
    // A KMA without the factorisations cannot make annihilating server
    // shares, so it enrols nobody (SECURITY.md, "Annihilating server
    // shares"), and writes nothing for the refused user.
    std::fs::remove_file(w.kma.dir().join("trapdoors.3dk")).unwrap();
    let err = w
        .kma
        .add_user(
            "carol",
            Enrol::New,
            &w.user("carol"),
            &w.public,
            Some(&w.private),
            &mut Rng::seed_from_u64(9),
        )
        .unwrap_err();
    assert!(matches!(err, Error::NoTrapdoors), "{err}");
    assert!(!w.private.dir().join("opacity-trapdoors.3dk").exists());
    assert!(!w.root.join("users").join("carol").exists());
}

#[test]
fn key_files_record_their_user() {
    let w = world();
    let err = w.user("alice").load::<16, 32, 34>("bob").unwrap_err();
    assert!(
        matches!(&err, Error::KeyFileUser { holder, given, .. } if holder == "alice" && given == "bob"),
        "{err}"
    );
    let out = w.root.join("v.3dcv");
    let vol = shepp_logan(4);
    let v = classify(&vol, &TransferFunction::phantom(), None).unwrap();
    let mut rng = Rng::seed_from_u64(3);
    let err = outsourcer::pack(
        &v,
        &w.user("alice"),
        ("bob", outsourcer::Ingest::TwoStage),
        Layout::SharedE1,
        &[],
        &out,
        &mut rng,
        |_, _| {},
    )
    .unwrap_err();
    assert!(matches!(err, Error::KeyFileUser { .. }), "{err}");
    assert!(!out.exists());
    // Enrolling a user twice is refused before anything is written.
    let mut rng = Rng::seed_from_u64(9);
    let before = std::fs::read(w.user("bob").keys_path()).unwrap();
    let err = w
        .kma
        .add_user(
            "bob",
            Enrol::New,
            &w.user("bob2"),
            &w.public,
            Some(&w.private),
            &mut rng,
        )
        .unwrap_err();
    assert!(matches!(err, Error::AlreadyEnrolled { .. }), "{err}");
    assert!(!w.user("bob2").has_keys());
    assert_eq!(std::fs::read(w.user("bob").keys_path()).unwrap(), before);
}

#[test]
fn parallel_enrolments_and_a_racing_revocation_lose_nothing() {
    for round in 0..3 {
        let w = Arc::new(world());
        let mut handles = Vec::new();
        for i in 0..5 {
            let w = Arc::clone(&w);
            handles.push(std::thread::spawn(move || {
                w.add(&format!("u{round}{i}"), 100 + i)
            }));
        }
        let wr = Arc::clone(&w);
        handles.push(std::thread::spawn(move || {
            wr.kma.revoke("bob", &wr.public, Some(&wr.private)).unwrap();
        }));
        for h in handles {
            h.join().unwrap();
        }
        let store = w.public.load_keystore::<34>(BITS).unwrap();
        for i in 0..5 {
            let u = format!("u{round}{i}");
            assert!(store.is_active(&u), "{u}'s server keys were lost");
            assert!(
                w.private.has_user::<34>(&u, BITS).unwrap(),
                "{u}'s opacity key was lost"
            );
        }
        assert!(store.is_revoked("bob"), "bob's revocation was undone");
        assert!(!w.private.has_user::<34>("bob", BITS).unwrap());
        assert!(store.is_active("alice"));
    }
}

#[test]
fn store_refuses_an_existing_name_unless_its_owner_replaces_it() {
    let w = world();
    let (a, b) = (w.root.join("a.3dcv"), w.root.join("b.3dcv"));
    pack(&w, "alice", &a);
    pack(&w, "bob", &b);
    let stored = w
        .public
        .store("head", &a, &["bob".into()], false, |_, _| {})
        .unwrap();
    assert!(!stored.replaced);
    assert_eq!(stored.policy.users().collect::<Vec<_>>(), ["alice", "bob"]);
    let before = std::fs::read(&stored.path).unwrap();
    let err = w
        .public
        .store("head", &b, &[], false, |_, _| {})
        .unwrap_err();
    assert!(
        matches!(&err, Error::VolumeExists { owner, .. } if owner == "alice"),
        "{err}"
    );
    let err = w
        .public
        .store("head", &b, &[], true, |_, _| {})
        .unwrap_err();
    assert!(
        matches!(&err, Error::NotVolumeOwner { owner, user, .. } if owner == "alice" && user == "bob"),
        "{err}"
    );
    assert_eq!(std::fs::read(&stored.path).unwrap(), before);
    // The owner replaces it; its access list is kept.
    pack(&w, "alice", &a);
    let again = w.public.store("head", &a, &[], true, |_, _| {}).unwrap();
    assert!(again.replaced);
    assert_eq!(again.policy.users().collect::<Vec<_>>(), ["alice", "bob"]);
    // The owner cannot be denied (refused, naming it, nothing changed);
    // the resulting list is returned.
    let e = w
        .public
        .set_policy("head", &[], &["alice".into(), "bob".into()])
        .unwrap_err();
    assert!(e.to_string().contains("alice owns"), "{e}");
    let p = w.public.set_policy("head", &[], &["bob".into()]).unwrap();
    assert_eq!(p.users().collect::<Vec<_>>(), ["alice"]);
    // No staging file is left beside the stored volume.
    let leftovers: Vec<_> = std::fs::read_dir(w.public.dir().join("volumes"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[cfg(unix)]
#[test]
fn files_holding_seeds_samples_or_pixels_are_owner_only_and_public_files_must_not_be_writable() {
    use std::os::unix::fs::PermissionsExt;
    let w = world();
    let stored = store_head(&w);
    let mut rng = Rng::seed_from_u64(5);
    let (req, pending) = w
        .user("bob")
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let req_path = w.root.join("bob.req");
    fsio::write_atomic(&req_path, &req).unwrap();
    pending.save(&w.root.join("bob.pending"), BITS).unwrap();
    let partial = w.root.join("bob.partial");
    w.public.render("head", &req, &partial, |_, _| {}).unwrap();
    let done = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap();
    let image = w.root.join("bob.image");
    fsio::write_atomic(&image, &done.image).unwrap();
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    let packed = w.root.join("a.3dcv");
    for p in [
        &req_path,
        &w.root.join("bob.pending"),
        &partial,
        &image,
        &w.user("bob").keys_path(),
        &stored.path,
        &packed,
        &w.kma.dir().join("trapdoors.3dk"),
        &w.private.dir().join("opacity-trapdoors.3dk"),
    ] {
        assert_eq!(mode(p), 0o600, "{}", p.display());
    }
    for d in [
        w.public.dir(),
        w.private.dir(),
        w.user("bob").dir(),
        w.kma.dir(),
    ] {
        assert_eq!(mode(d), 0o700, "{}", d.display());
    }
    // A policy others can write is refused: they could grant themselves access.
    let policy = w.public.dir().join("policies/head.3dk");
    std::fs::set_permissions(&policy, std::fs::Permissions::from_mode(0o620)).unwrap();
    let err = w
        .public
        .render("head", &req, &w.root.join("x"), |_, _| {})
        .unwrap_err();
    assert!(matches!(err, Error::WritableByOthers { .. }), "{err}");
    std::fs::set_permissions(&policy, std::fs::Permissions::from_mode(0o600)).unwrap();
    // So is a colour master public key others can write.
    let pk = w.private.dir().join("colour-public.3dk");
    std::fs::set_permissions(&pk, std::fs::Permissions::from_mode(0o606)).unwrap();
    let err = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap_err();
    assert!(matches!(err, Error::WritableByOthers { .. }), "{err}");
}

#[test]
fn kma_init_never_overwrites_and_leaves_nothing_half_made() {
    let w = world();
    let master = std::fs::read(w.kma.dir().join("master.3dk")).unwrap();
    let mut rng = Rng::seed_from_u64(11);
    let err = Kma::init(
        w.kma.dir(),
        KeySize::N1024,
        PrimeKind::Plain,
        Default::default(),
        &mut rng,
    )
    .unwrap_err();
    assert!(matches!(err, Error::AlreadyInitialised { .. }), "{err}");
    assert_eq!(
        std::fs::read(w.kma.dir().join("master.3dk")).unwrap(),
        master
    );
    // A directory with one stray file is not taken over either.
    let d = w.root.join("other");
    std::fs::create_dir(&d).unwrap();
    std::fs::write(d.join("params.3dk"), b"half").unwrap();
    assert!(matches!(
        Kma::init(
            &d,
            KeySize::N1024,
            PrimeKind::Plain,
            Default::default(),
            &mut rng
        ),
        Err(Error::AlreadyInitialised { .. })
    ));
    // An empty directory is initialised, and no temporary directory stays.
    let e = w.root.join("empty");
    std::fs::create_dir(&e).unwrap();
    Kma::init(
        &e,
        KeySize::N1024,
        PrimeKind::Plain,
        Default::default(),
        &mut rng,
    )
    .unwrap();
    let names: Vec<_> = std::fs::read_dir(&w.root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(names.is_empty(), "{names:?}");
}

#[cfg(unix)]
#[test]
fn outputs_that_are_inputs_links_pipes_or_directories_are_refused() {
    let w = world();
    let keys = w.user("bob").keys_path();
    let before = std::fs::read(&keys).unwrap();
    let req = w.root.join("req");
    std::fs::write(&req, b"r").unwrap();
    // `request --out keys.3dk` used to destroy the key.
    let err = fsio::check_output(&keys, true, &[(&keys, "user's key file")]).unwrap_err();
    assert!(matches!(err, Error::OutputIsPartyState { .. }), "{err}");
    // The same file under another name (a hard link) is caught too.
    let alias = w.root.join("alias");
    std::fs::hard_link(&keys, &alias).unwrap();
    assert!(matches!(
        fsio::check_output(&alias, true, &[(&keys, "user's key file")]),
        Err(Error::OutputIsInput { .. })
    ));
    assert!(matches!(
        fsio::check_output(&req, false, &[]),
        Err(Error::OutputExists { .. })
    ));
    fsio::check_output(&req, true, &[]).unwrap();
    let link = w.root.join("link");
    std::os::unix::fs::symlink(&keys, &link).unwrap();
    for target in [link.clone(), w.root.clone(), PathBuf::from("/dev/null")] {
        let err = fsio::check_output(&target, true, &[]).unwrap_err();
        assert!(matches!(err, Error::NotRegular { .. }), "{err}");
        // The atomic writer refuses them as well: nothing is replaced.
        assert!(matches!(
            fsio::write_atomic(&target, b"x"),
            Err(Error::NotRegular { .. })
        ));
    }
    let fifo = w.root.join("fifo");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    assert!(matches!(
        fsio::write_atomic(&fifo, b"x"),
        Err(Error::NotRegular { .. })
    ));
    assert_eq!(std::fs::read(&keys).unwrap(), before);
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
}

#[test]
fn errors_name_the_real_cause_in_one_line() {
    let w = world();
    // A directory where a file is wanted: not "No such device (os error 19)".
    let err = fsio::read_limited(&w.root, "request", 1 << 16)
        .unwrap_err()
        .to_string();
    assert!(err.ends_with("is a directory, not a regular file"), "{err}");
    let err = fsio::read_limited(&w.root.join("nope"), "request", 1 << 16)
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("request ") && err.ends_with("not found"),
        "{err}"
    );
    assert!(!err.contains("os error") && !err.contains('\n'), "{err}");
    // A request file is not a key file: no chmod hint for it.
    let req = w.root.join("req");
    std::fs::write(&req, b"not a key").unwrap();
    let err = container::load::<u8>(&req, Kind::Pending, BITS)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a 3dcrypt pending request file"), "{err}");
}

#[test]
fn a_flipped_byte_of_the_sealed_seed_is_refused_not_a_scrambled_image() {
    let w = world();
    store_head(&w);
    let mut rng = Rng::seed_from_u64(5);
    let bob = w.user("bob");
    let (req, pending) = bob
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let partial = w.root.join("p");
    let render = |req: &[u8]| w.public.render("head", req, &partial, |_, _| {});
    // The honest request renders and decrypts.
    render(&req).unwrap();
    let done = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap();
    std::fs::remove_file(&partial).unwrap();
    bob.decrypt(&pending, &done.image, None, [0; 3]).unwrap();
    // The request does not carry the seed in the clear, only sealed to
    // the public cloud: flip a bit of the sealed bytes (the encapsulated
    // key, the ciphertext, the tag) and the public cloud refuses the
    // request instead of rendering with another permutation.
    assert!(
        !req.windows(32).any(|x| x == pending.seed().0.as_slice()),
        "the request carries the seed in the clear"
    );
    let decoded =
        <crypt3d_render::messages::RenderRequest as Message>::decode(&req, usize::MAX).unwrap();
    let sealed = decoded.sealed_seed();
    let at = req
        .windows(sealed.len())
        .position(|x| x == sealed)
        .expect("the request carries the sealed seed");
    for k in [0, 40, sealed.len() - 1] {
        let mut tampered = req.clone();
        tampered[at + k] ^= 1;
        let err = render(&tampered).unwrap_err().to_string();
        assert!(err.contains("sealed permutation seed"), "{err}");
        assert!(!partial.exists());
    }
}

#[test]
fn a_corrupted_stored_volume_is_reported_as_corrupted_and_runaway_requests_are_refused() {
    let w = world();
    let stored = store_head(&w);
    let mut rng = Rng::seed_from_u64(5);
    let bob = w.user("bob");
    // 8192² rays on a 4³ volume: refused before any ray is cast.
    let mut big = view();
    big.width = 8192;
    big.height = 8192;
    let (req, _) = bob
        .request("bob", big, ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let err = w
        .public
        .render("head", &req, &w.root.join("p"), |_, _| {})
        .unwrap_err();
    assert!(
        matches!(
            err,
            Error::Render(RenderError::TooMuchWork {
                what: Work::Pixels,
                asked: 67_108_864,
                ..
            })
        ),
        "{err}"
    );
    assert!(!w.root.join("p").exists());
    // Flip one byte of the last voxel's ciphertext.
    let (req, _) = bob
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let mut bytes = std::fs::read(&stored.path).unwrap();
    let at = bytes.len() - 100;
    bytes[at] ^= 0x40;
    std::fs::write(&stored.path, &bytes).unwrap();
    let err = w
        .public
        .render("head", &req, &w.root.join("p"), |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("corrupted"), "{err}");
}

#[test]
fn a_truncated_partial_render_is_refused_before_its_samples_are_allocated() {
    let w = world();
    store_head(&w);
    let mut rng = Rng::seed_from_u64(5);
    let (req, _) = w
        .user("bob")
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let partial = w.root.join("p");
    w.public.render("head", &req, &partial, |_, _| {}).unwrap();
    let bytes = std::fs::read(&partial).unwrap();
    std::fs::write(&partial, &bytes[..bytes.len() / 2]).unwrap();
    let err = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap_err();
    assert!(
        matches!(
            &err,
            Error::Render(RenderError::Message(m))
                if matches!(m.problem(), Problem::ShorterThanClaimed { .. })
        ),
        "{err}"
    );
}

/// Every key and state file carries a checksum: a flipped bit anywhere
/// (share, seed, user id, view) is refused as corrupted instead of being
/// decoded into a different key or a pending request that decrypts to a
/// scrambled image.
#[test]
fn a_flipped_bit_in_any_key_file_is_refused_as_corrupted() {
    let w = world();
    let mut rng = Rng::seed_from_u64(5);
    let (_, pending) = w
        .user("bob")
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let pending_path = w.root.join("bob.pending");
    pending.save(&pending_path, BITS).unwrap();
    let files = [
        (w.user("bob").keys_path(), Kind::UserKeys),
        (w.user("bob").params_path(), Kind::Params),
        (pending_path.clone(), Kind::Pending),
        (w.public.dir().join("keystore.3dk"), Kind::KeyStore),
        (w.private.dir().join("opacity-keys.3dk"), Kind::OpacityKeys),
        (w.kma.dir().join("master.3dk"), Kind::MasterSecret),
        (w.kma.dir().join("trapdoors.3dk"), Kind::KmaTrapdoors),
        (
            w.private.dir().join("opacity-trapdoors.3dk"),
            Kind::Trapdoors,
        ),
    ];
    for (path, kind) in files {
        let good = std::fs::read(&path).unwrap();
        for at in [11, good.len() / 2, good.len() - 40, good.len() - 1] {
            let mut bad = good.clone();
            bad[at] ^= 0x10;
            let err = match kind {
                Kind::UserKeys => {
                    container::decode::<crypt3d_protocol::UserKeys<32, 34>>(&path, kind, BITS, &bad)
                        .err()
                }
                Kind::Params => {
                    container::decode::<crypt3d_core::ParamsBundle<16, 32>>(&path, kind, BITS, &bad)
                        .err()
                }
                Kind::Pending => {
                    container::decode::<crypt3d_protocol::PendingFile>(&path, kind, BITS, &bad)
                        .err()
                }
                Kind::KeyStore => {
                    container::decode::<crypt3d_core::KeyStore<34>>(&path, kind, BITS, &bad).err()
                }
                Kind::OpacityKeys => container::decode::<
                    std::collections::BTreeMap<String, UserKey<34>>,
                >(&path, kind, BITS, &bad)
                .err(),
                Kind::Trapdoors => {
                    container::decode::<Vec<crypt3d_core::Trapdoor<16>>>(&path, kind, BITS, &bad)
                        .err()
                }
                Kind::KmaTrapdoors => {
                    container::decode::<crypt3d_core::TrapdoorBundle<16>>(&path, kind, BITS, &bad)
                        .err()
                }
                _ => container::decode::<crypt3d_core::MasterSecretBundle<32>>(
                    &path, kind, BITS, &bad,
                )
                .err(),
            };
            assert!(
                matches!(err, Some(Error::Corrupted { .. })),
                "{} byte {at}: {err:?}",
                path.display()
            );
        }
    }
    // Through the step that reads it: a flipped seed bit in the pending file.
    let mut bad = std::fs::read(&pending_path).unwrap();
    let seed_at = bad
        .windows(32)
        .position(|x| x == pending.seed().0.as_slice())
        .unwrap();
    bad[seed_at] ^= 1;
    std::fs::write(&pending_path, &bad).unwrap();
    let err = crypt3d_protocol::PendingFile::load(&pending_path, BITS).unwrap_err();
    assert!(err.to_string().contains("is corrupted"), "{err}");
}

/// Direct ingest: a trusted writer's volume is stored without re-encryption
/// and renders for an allowed user; the same file is refused once the
/// writer is removed, an unlisted writer's file is refused, a writer
/// cannot be enrolled twice, and a user key directory cannot pack directly.
#[test]
fn direct_ingest_needs_a_trusted_writer() {
    let w = world();
    let lab = w.user("lab");
    w.kma.add_writer("lab", &lab, &w.public).unwrap();
    assert!(matches!(
        w.kma.add_writer("lab", &lab, &w.public),
        Err(Error::WriterExists { .. })
    ));
    let v = classify(&shepp_logan(4), &TransferFunction::phantom(), None).unwrap();
    let file = w.root.join("direct.3dcv");
    let pack_as = |dir: &UserDir, who: &str, out: &Path| {
        outsourcer::pack(
            &v,
            dir,
            (who, outsourcer::Ingest::Direct),
            Layout::PerVoxelE1,
            &[],
            out,
            &mut Rng::seed_from_u64(9),
            |_, _| {},
        )
    };
    pack_as(&lab, "lab", &file).unwrap();
    // A user's directory holds no writer keys.
    assert!(pack_as(&w.user("alice"), "alice", &w.root.join("x.3dcv")).is_err());
    let stored = w
        .public
        .store("direct", &file, &["bob".into()], false, |_, _| {})
        .unwrap();
    // Stored as it was written: nothing re-encrypted.
    assert_eq!(
        std::fs::read(&stored.path).unwrap(),
        std::fs::read(&file).unwrap()
    );
    let mut rng = Rng::seed_from_u64(10);
    let (req, pending) = w
        .user("bob")
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let partial = w.root.join("direct-partial");
    w.public
        .render("direct", &req, &partial, |_, _| {})
        .unwrap();
    let done = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap();
    w.user("bob")
        .decrypt(&pending, &done.image, None, [0, 0, 0])
        .unwrap();
    // Removed from the list, the writer's files are refused.
    w.kma.revoke_writer("lab", &w.public).unwrap();
    assert!(matches!(
        w.public
            .store("again", &file, &[], false, |_, _| {}),
        Err(Error::NotATrustedWriter { owner }) if owner == "lab"
    ));
    assert!(!w.public.dir().join("volumes/again.3dcv").exists());
}

/// The review's writer-namespace case: `add-writer --writer bob` made the
/// writer owner of user bob's volumes (it could grant others and replace
/// them). Users and writers now share one namespace of owner ids: a writer
/// named like an enrolled or revoked user is refused, and so is a user
/// named like a writer; bob's volume stays his.
#[test]
fn writer_ids_cannot_take_a_users_volumes() {
    let w = world();
    pack(&w, "bob", &w.root.join("bob.3dcv"));
    w.public
        .store("bobs", &w.root.join("bob.3dcv"), &[], false, |_, _| {})
        .unwrap();
    let writer_dir = UserDir::new(&w.root.join("writer-bob"));
    let e = w.kma.add_writer("bob", &writer_dir, &w.public).unwrap_err();
    assert!(matches!(e, Error::IdTaken { .. }), "{e}");
    assert!(
        !writer_dir.has_writer_keys(),
        "no writer keys were delivered"
    );
    assert!(!w.public.load_writers(w.kma.bits()).unwrap().contains("bob"));
    // A revoked user's id is not free for a writer either.
    w.kma.revoke("alice", &w.public, Some(&w.private)).unwrap();
    let e = w
        .kma
        .add_writer(
            "alice",
            &UserDir::new(&w.root.join("writer-alice")),
            &w.public,
        )
        .unwrap_err();
    assert!(matches!(e, Error::IdTaken { .. }), "{e}");
    // And a writer's id is not free for a user.
    w.kma
        .add_writer("lab", &UserDir::new(&w.root.join("lab")), &w.public)
        .unwrap();
    let e = w
        .kma
        .add_user(
            "lab",
            Enrol::New,
            &UserDir::new(&w.root.join("lab-user")),
            &w.public,
            Some(&w.private),
            &mut Rng::seed_from_u64(5),
        )
        .unwrap_err();
    assert!(matches!(e, Error::IdTaken { .. }), "{e}");
}

/// The user share `x1` as an integer, read from its encoding (what the
/// user holds in its key file): the 272-byte little-endian value sits
/// just before the final sign byte.
fn share_value(k: &UserKey<34>) -> crypt3d_core::crypto_bigint::Uint<34> {
    use crypt3d_core::crypto_bigint::Uint;
    let bytes = postcard::to_allocvec(k).unwrap();
    let end = bytes.len() - 1;
    Uint::from_le_slice(&bytes[end - Uint::<34>::BYTES..end])
}

/// The review's M1 (a trusted writer plants colour ciphertexts with
/// `e1·(1 + n)`) and M2 (two users compare their decryptions of them),
/// through the real file path: direct ingest, store, render, finish,
/// decrypt. The public cloud cannot tell such a ciphertext from an honest
/// one, so it stores it (the documented precondition: writers are trusted
/// to write well-formed volumes); each user's client refuses the image;
/// and the raw decryptions the colluders compute are, for every pixel,
/// `δ = A·x1` for a weight `A` common to both users — a function of each
/// user's own share only. With the old splits it was `A·x^C` (M1: the
/// writer checks a candidate against the `h` it holds) or differed
/// between users by a multiple of `φ(n)/2` (M2).
#[test]
fn a_planted_colour_ciphertext_gives_colluders_only_their_own_shares() {
    // Kept whole: one attack, computed step by step as the colluders would; the steps share its
    // numbers.
    use crypt3d_core::crypto_bigint::{NonZero, Odd, Uint};
    let w = world();
    let lab = w.user("lab");
    w.kma.add_writer("lab", &lab, &w.public).unwrap();
    let (params, h) = lab.load_writer::<16, 32>("lab").unwrap();
    let pc = &params.colour;
    let n: Uint<16> = *pc.n();
    let n_nz = NonZero::new(n).unwrap();
    let n_odd = Odd::new(n).unwrap();
    let n_wide = NonZero::new(n.resize::<34>()).unwrap();
    let n2 = NonZero::new(*pc.n_squared()).unwrap();
    let one_plus_n: Uint<32> = n.resize::<32>().wrapping_add(&Uint::ONE);
    let v = classify(&shepp_logan(4), &TransferFunction::phantom(), None).unwrap();
    let honest = w.root.join("honest.3dcv");
    outsourcer::pack(
        &v,
        &lab,
        ("lab", outsourcer::Ingest::Direct),
        Layout::PerVoxelE1,
        &[],
        &honest,
        &mut Rng::seed_from_u64(21),
        |_, _| {},
    )
    .unwrap();
    // The writer multiplies every voxel's colour e1 by (1 + n): still a
    // unit, not ±1 modulo n, with valid checksums.
    let planted = w.root.join("planted.3dcv");
    let bytes = std::fs::read(&honest).unwrap();
    let view_h =
        crypt3d_format::VolumeView::parse(&bytes, &crypt3d_format::Limits::DEFAULT).unwrap();
    let eb = crypt3d_core::n1024::Params::ELEMENT_BYTES;
    crypt3d_format::transform::<crypt3d_format::Error>(
        view_h.chunk_reader(),
        &planted,
        view_h.header(),
        |_, inp, out| {
            out.copy_from_slice(inp);
            for rec in out.chunks_mut(4 * eb) {
                let e1 = Uint::<32>::from_le_slice(&rec[..eb]).mul_mod(&one_plus_n, &n2);
                rec[..eb].copy_from_slice(&e1.to_le_bytes());
            }
            Ok(())
        },
        |_, _| {},
    )
    .unwrap();
    for (name, file) in [("honest", &honest), ("planted", &planted)] {
        w.public
            .store(
                name,
                file,
                &["alice".into(), "bob".into()],
                false,
                |_, _| {},
            )
            .expect("the public cloud cannot tell a planted volume from an honest one");
    }
    // Each user renders both volumes with one request (one permutation)
    // and computes δ = D_honest − D_planted per pixel with its own share.
    let mut deltas = Vec::new();
    for (user, seed) in [("alice", 31), ("bob", 32)] {
        let dir = w.user(user);
        let mut rng = Rng::seed_from_u64(seed);
        let (req, pending) = dir
            .request(user, view(), ColourPredecryption::PerSample, &mut rng)
            .unwrap();
        let (_, keys) = dir.load::<16, 32, 34>(user).unwrap();
        let mut raw = Vec::new();
        for name in ["honest", "planted"] {
            let partial = w.root.join(format!("{user}-{name}.partial"));
            w.public.render(name, &req, &partial, |_, _| {}).unwrap();
            let done = w
                .private
                .finish(&partial, false, &mut rng, |_, _| {})
                .unwrap();
            let client = dir.decrypt(&pending, &done.image, None, [0; 3]);
            match name {
                "honest" => assert!(client.is_ok(), "{client:?}"),
                _ => {
                    let err = client.unwrap_err().to_string();
                    assert!(err.contains("slot"), "{user}: {err}");
                }
            }
            let img = <crypt3d_render::messages::EncryptedImage as Message>::decode(
                &done.image,
                usize::MAX,
            )
            .unwrap();
            let pb = img.pixel_bytes();
            let d: Vec<Uint<16>> = img
                .pixels()
                .chunks(pb)
                .map(|px| {
                    let ct = pc.ciphertext_from_bytes(px).unwrap();
                    pc.decrypt(&ct, keys.colour()).unwrap()
                })
                .collect();
            raw.push(d);
        }
        // In pixel order: ray j of the images is pixel perm[j].
        let perm = crypt3d_render::permutation(raw[0].len(), &pending.seed());
        let mut delta = vec![Uint::<16>::ZERO; raw[0].len()];
        for (j, (a, b)) in raw[0].iter().zip(&raw[1]).enumerate() {
            delta[perm[j] as usize] = a.sub_mod(b, &n_nz);
        }
        let x1 = share_value(keys.colour()).rem(&n_wide).resize::<16>();
        deltas.push((x1, delta));
    }
    let [(x1_a, d_a), (x1_b, d_b)] = <[_; 2]>::try_from(deltas).ok().unwrap();
    let mut planted_pixels = 0;
    let g = pc.element(pc.g()).unwrap();
    for (da, db) in d_a.iter().zip(&d_b) {
        // δ_alice·x1_bob = δ_bob·x1_alice: both are A·x1_alice·x1_bob.
        assert_eq!(da.mul_mod(&x1_b, &n_nz), db.mul_mod(&x1_a, &n_nz));
        if bool::from(da.is_zero()) {
            continue;
        }
        planted_pixels += 1;
        // The weight A, from alice's share; the candidates the old attacks
        // would take: M1 `x^C = δ_bob / A` (checked against h, which the
        // writer holds), M2 `M = (δ_bob − δ_alice) / A`, which would have
        // g^{2M} = 1.
        let a = da.mul_mod(&x1_a.invert_odd_mod(&n_odd).unwrap(), &n_nz);
        let a_inv = a.invert_odd_mod(&n_odd).unwrap();
        let x_cand = db.mul_mod(&a_inv, &n_nz);
        assert_eq!(x_cand, x1_b, "the writer and bob get bob's own share");
        assert_ne!(pc.pow_element(&g, &x_cand), *h.colour.element());
        let m_cand = db.sub_mod(da, &n_nz).mul_mod(&a_inv, &n_nz);
        let two_m = m_cand.resize::<17>().shl_vartime(1);
        assert_ne!(pc.pow_element(&g, &two_m), crypt3d_core::Element::ONE);
    }
    assert!(planted_pixels > 0, "the planted part reached no pixel");
}

/// A key file, a volume or a message of a size this release does not
/// support is refused by name at every step, never read as another size.
#[test]
fn an_unsupported_key_size_is_refused_at_every_step() {
    let w = world();
    let dir = w.root.join("odd");
    std::fs::create_dir(&dir).unwrap();
    let odd = UserDir::new(&dir);
    // Containers whose header says 4096 bits (their bodies are never read).
    container::save(&odd.keys_path(), Kind::UserKeys, 4096, &()).unwrap();
    container::save(&odd.params_path(), Kind::Params, 4096, &()).unwrap();
    let mut rng = Rng::seed_from_u64(9);
    let unsupported = |e: Error| {
        assert!(matches!(e, Error::UnsupportedModulus { bits: 4096 }), "{e}");
        true
    };
    let e = odd
        .request("odd", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap_err();
    assert!(unsupported(e));
    assert!(unsupported(odd.check_keys("odd", false).unwrap_err()));
    let kma_dir = w.root.join("kma4096");
    std::fs::create_dir(&kma_dir).unwrap();
    container::save(&kma_dir.join("params.3dk"), Kind::Params, 4096, &()).unwrap();
    let kma = Kma::open(&kma_dir).unwrap();
    let e = kma
        .add_user(
            "carol",
            Enrol::New,
            &w.user("carol"),
            &w.public,
            None,
            &mut rng,
        )
        .unwrap_err();
    assert!(unsupported(e));
    assert!(unsupported(kma.revoke("bob", &w.public, None).unwrap_err()));
}

/// The file flow's store follows the rules as the servers' and the
/// reference model do: the same scenario over a public cloud's directory
/// (`DirCatalogue`: owners from the stored files' headers, grants in
/// `policies/`, writers and users as the KMA leaves them).
#[test]
fn the_public_clouds_directory_passes_the_rules_conformance_scenario() {
    let w = world();
    let alices = w.root.join("alices.3dcv");
    pack(&w, "alice", &alices);
    let lab = w.root.join("lab");
    let catalogue = &mut w.public.catalogue(BITS);
    crypt3d_protocol::public::rules::conformance(
        catalogue,
        |_, name, info| {
            // Only alice's volumes are stored in the scenario.
            assert_eq!(info.owner, "alice");
            let to = w.public.volume_path(name).unwrap();
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(&alices, to).unwrap();
        },
        // alice and bob were enrolled by the KMA; the others are now.
        |_, id| {
            if !["alice", "bob"].contains(&id) {
                w.add(id, 9);
            }
        },
        |_, id| {
            w.kma
                .add_writer(id, &UserDir::new(&lab), &w.public)
                .unwrap();
        },
    );
}

/// The file flow's key holders follow the enrolment rules as the servers'
/// and the reference model do: the public cloud's Key Store (which
/// remembers revoked ids) and the private cloud's opacity keys, users
/// enrolled by the KMA.
#[test]
fn the_clouds_directories_pass_the_enrolment_conformance_scenario() {
    use crypt3d_protocol::users;
    let w = world();
    let mut was_user = |_: &mut crypt3d_protocol::public::DirCatalogue<'_>, id: &str| {
        let store = w.public.load_keystore::<34>(BITS);
        store.unwrap().is_revoked(id)
    };
    users::conformance(
        &mut w.public.catalogue(BITS),
        |_, id| w.add(id, 21),
        Some(&mut was_user),
    );
    let w = world();
    users::conformance(
        &mut w.private.key_holders(BITS),
        |_, id| w.add(id, 22),
        None,
    );
}

/// KEYS.md §3, pending request (7): an image is decrypted only with the
/// pending request it answers; another request's pending file refuses it.
#[test]
fn an_image_is_decrypted_only_with_the_request_it_answers() {
    let w = world();
    store_head(&w);
    let mut rng = Rng::seed_from_u64(8);
    let bob = w.user("bob");
    let (req, pending) = bob
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let (_, other) = bob
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let partial = w.root.join("p");
    w.public.render("head", &req, &partial, |_, _| {}).unwrap();
    let done = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap();
    let err = bob
        .decrypt(&other, &done.image, None, [0; 3])
        .unwrap_err()
        .to_string();
    assert!(err.contains("another request"), "{err}");
    bob.decrypt(&pending, &done.image, None, [0; 3]).unwrap();
}

/// MESSAGES.md §5.1: an opacity sample that does not decrypt (here the
/// last sample's opacity `e2`, one byte flipped) makes the private cloud
/// refuse the whole partial render: no image comes back.
#[test]
fn a_partial_render_with_a_bad_opacity_sample_is_refused_whole() {
    let w = world();
    store_head(&w);
    let mut rng = Rng::seed_from_u64(9);
    let bob = w.user("bob");
    let (req, _) = bob
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let partial = w.root.join("p");
    w.public.render("head", &req, &partial, |_, _| {}).unwrap();
    let mut bytes = std::fs::read(&partial).unwrap();
    let at = bytes.len() - 10;
    bytes[at] ^= 0x40;
    std::fs::write(&partial, &bytes).unwrap();
    let err = w
        .private
        .finish(&partial, false, &mut rng, |_, _| {})
        .unwrap_err()
        .to_string();
    // The one opaque decryption error: nothing about the sample's value.
    assert_eq!(err, "decryption failed");
}

/// No output lands on a party's state, `--force` or not: not an existing
/// file of a party's directory (key store, opacity keys, key files, the
/// KMA's master key), not anything in its folders, not a name it keeps
/// state under, and not through a link to its directory; a new file at
/// the top of a user's directory and files elsewhere are still fine.
#[cfg(unix)]
#[test]
fn outputs_never_land_on_a_partys_state() {
    let w = world();
    store_head(&w);
    let bob = w.user("bob");
    let refused = [
        w.root.join("public/keystore.3dk"),
        w.root.join("public/volumes/head.3dcv"),
        w.root.join("public/volumes/new.3dcv"),
        w.root.join("public/policies/other.3dk"),
        w.root.join("public/writers.3dk"),
        w.root.join("public/params.3dk"),
        w.root.join("public/.lock"),
        w.root.join("private/opacity-keys.3dk"),
        w.root.join("kma/master.3dk"),
        w.root.join("kma/nested/new"),
        bob.keys_path(),
        bob.params_path(),
        // Through `..` and through a link to the directory.
        w.root.join("users/bob/../bob/keys.3dk"),
        w.root.join("to-public/keystore.3dk"),
    ];
    std::os::unix::fs::symlink(w.root.join("public"), w.root.join("to-public")).unwrap();
    for path in &refused {
        let before = std::fs::read(path).ok();
        let err = fsio::check_output(path, true, &[]).unwrap_err();
        assert!(
            matches!(err, Error::OutputIsPartyState { .. }),
            "{}: {err}",
            path.display()
        );
        assert!(err.to_string().contains("write it outside"), "{err}");
        assert_eq!(std::fs::read(path).ok(), before);
    }
    // Whose directory it is, in words.
    let err = fsio::check_output(&w.root.join("public/keystore.3dk"), true, &[]).unwrap_err();
    assert!(err.to_string().contains("the public cloud's"), "{err}");
    let err = fsio::check_output(&w.root.join("kma/master.3dk"), true, &[]).unwrap_err();
    assert!(err.to_string().contains("the KMA's"), "{err}");
    // A new file at the top of a user's directory, and anywhere outside.
    fsio::check_output(&w.root.join("users/bob/view.req"), false, &[]).unwrap();
    fsio::check_output(&w.root.join("out.png"), true, &[]).unwrap();
    fsio::check_output(&w.root.join("new/deeper/out.png"), false, &[]).unwrap();
}

/// What a process killed mid-write leaves (its staging file and the format
/// writer's partial beside it, a half-made directory) goes at the next
/// locked change of the same party; a running process's, this one's
/// included, and files that only look alike stay.
#[cfg(target_os = "linux")]
#[test]
fn a_killed_writers_leftovers_go_at_the_partys_next_change() {
    let w = world();
    let vols = w.root.join("public/volumes");
    std::fs::create_dir_all(&vols).unwrap();
    // No process has an id this large (Linux caps them at 2^22).
    let dead = 4_000_000_000u32;
    let me = std::process::id();
    let gone = [
        vols.join(format!(".head.3dcv.{dead}-3.staging")),
        vols.join(format!("..head.3dcv.{dead}-3.staging.{dead}.partial")),
        w.root.join(format!("public/.keystore.3dk.{dead}-0.tmp")),
    ];
    let kept = [
        vols.join(format!(".head.3dcv.{me}-3.staging")),
        vols.join(format!(".head.3dcv.{dead}-x.staging")),
        vols.join(format!(".head.3dcv.{dead}-3.other")),
        vols.join("head.3dcv.partial"),
    ];
    for f in gone.iter().chain(&kept) {
        std::fs::write(f, b"x").unwrap();
    }
    let half_made = w.root.join(format!("public/.renders.{dead}-1.init"));
    std::fs::create_dir_all(half_made.join("inner")).unwrap();
    store_head(&w);
    for f in &gone {
        assert!(!f.exists(), "{} was left", f.display());
    }
    assert!(!half_made.exists());
    for f in &kept {
        assert!(f.exists(), "{} was removed", f.display());
    }
    assert_eq!(fsio::remove_leftovers(&w.root.join("public")), 0);
}

/// A revoked user's grants go with it: the id enrolled again (a new key,
/// a new holder) renders nothing the old holder could, and the old
/// holder's request is refused as well, until the owner grants the id anew.
#[test]
fn an_id_enrolled_again_after_revocation_inherits_no_grants() {
    let w = world();
    store_head(&w);
    let mut rng = Rng::seed_from_u64(11);
    let (old_req, _) = w
        .user("bob")
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    w.public
        .render("head", &old_req, &w.root.join("p0"), |_, _| {})
        .unwrap();
    w.kma.revoke("bob", &w.public, Some(&w.private)).unwrap();
    let again = UserDir::new(&w.root.join("users/bob-again"));
    // Enrolling a revoked id is an explicit decision.
    let e = w
        .kma
        .add_user(
            "bob",
            Enrol::New,
            &again,
            &w.public,
            Some(&w.private),
            &mut rng,
        )
        .unwrap_err();
    assert!(matches!(e, Error::RevokedId { .. }), "{e}");
    assert!(e.to_string().contains("--reenrol"), "{e}");
    assert!(!again.has_keys(), "a refused enrolment left keys");
    let e = w
        .kma
        .add_user(
            "carol",
            Enrol::Again,
            &w.user("carol"),
            &w.public,
            Some(&w.private),
            &mut rng,
        )
        .unwrap_err();
    assert!(matches!(e, Error::NotRevoked { .. }), "{e}");
    w.kma
        .add_user(
            "bob",
            Enrol::Again,
            &again,
            &w.public,
            Some(&w.private),
            &mut rng,
        )
        .unwrap();
    let log = std::fs::read_to_string(w.root.join("kma/enrolments.log")).unwrap();
    let lines: Vec<Vec<&str>> = log.lines().map(|l| l.split(' ').collect()).collect();
    let bobs: Vec<&Vec<&str>> = lines.iter().filter(|l| l[2] == "bob").collect();
    assert_eq!(bobs.len(), 2, "{log}");
    assert_eq!((bobs[0][1], bobs[1][1]), ("enrol", "reenrol"), "{log}");
    assert_ne!(bobs[0][3], bobs[1][3], "the same enrolment id twice: {log}");
    let (new_req, _) = again
        .request("bob", view(), ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    for req in [&old_req, &new_req] {
        let e = w
            .public
            .render("head", req, &w.root.join("p1"), |_, _| {})
            .unwrap_err();
        assert!(matches!(e, Error::MayNotRender { .. }), "{e}");
    }
    w.public.set_policy("head", &["bob".into()], &[]).unwrap();
    w.public
        .render("head", &new_req, &w.root.join("p2"), |_, _| {})
        .unwrap();
    // Granted again, the id's old holder's request is still dead.
    let e = w
        .public
        .render("head", &old_req, &w.root.join("p3"), |_, _| {})
        .unwrap_err();
    assert!(
        matches!(e, Error::Render(RenderError::EarlierEnrolment { .. })),
        "{e}"
    );
    assert!(!w.root.join("p3").exists());
}
