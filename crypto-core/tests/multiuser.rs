//! Multi-user flows through the key store, revocation, wrong keys.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::fixture1024;
use crypt3d_core::{
    Error, Instance, MasterSecretBundle, ParamsBundle, Profile, ServerKey, UserKey,
    crypto_bigint::Uint, n1024,
};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

/// Two instances from the two fixture files would need 2048-bit opacity;
/// reuse the 1024-bit params for both instances with independent secrets.
fn bundle() -> n1024::ParamsBundle {
    let p = fixture1024().params.clone();
    ParamsBundle {
        colour: p.clone(),
        opacity: p,
    }
}

#[test]
fn a_encrypts_b_decrypts_then_b_is_revoked() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let params = bundle();
    let master = MasterSecretBundle {
        colour: fixture1024().master.clone(),
        opacity: fixture1024().master.clone(),
    };
    let (ua, sa): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let (ub, sb): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let mut store = n1024::KeyStore::new();
    store.insert("alice", sa).unwrap();
    store.insert("bob", sb.clone()).unwrap();
    assert_eq!(store.insert("bob", sb), Err(Error::DuplicateUser));
    assert_eq!(store.users().collect::<Vec<_>>(), ["alice", "bob"]);

    for inst in Instance::ALL {
        let p = params.get(inst);
        let d = Uint::<16>::from_u64(0xC0FFEE);
        let ct = p.encrypt(&d, ua.get(inst), &mut rng).unwrap();
        let stored = store.reencrypt("alice", inst, &params, &ct).unwrap();
        let pre = store.predecrypt("bob", inst, &params, &stored).unwrap();
        assert_eq!(p.decrypt(&pre, ub.get(inst)).unwrap(), d);
        // Alice's pre-decryption does not open for Bob's key.
        let pre_a = store.predecrypt("alice", inst, &params, &stored).unwrap();
        assert_ne!(p.decrypt(&pre_a, ub.get(inst)), Ok(d));
        assert_eq!(p.decrypt(&pre_a, ua.get(inst)).unwrap(), d);
    }

    store.revoke("bob").unwrap();
    let ct = params
        .colour
        .encrypt(&Uint::ONE, &ua.colour, &mut rng)
        .unwrap();
    let stored = store
        .reencrypt("alice", Instance::Colour, &params, &ct)
        .unwrap();
    let err = store
        .predecrypt("bob", Instance::Colour, &params, &stored)
        .unwrap_err();
    assert_eq!(err, Error::RevokedUser);
    assert_eq!(err.to_string(), "user has been revoked");
    assert_eq!(store.revoke("bob"), Err(Error::RevokedUser));
    assert_eq!(store.revoke("carol"), Err(Error::UnknownUser));
    assert_eq!(
        store
            .predecrypt("carol", Instance::Colour, &params, &stored)
            .unwrap_err(),
        Error::UnknownUser
    );
    assert!(store.is_revoked("bob") && !store.is_active("bob"));
    // Alice is unaffected; the stored ciphertext was not re-encrypted.
    let pre = store
        .predecrypt("alice", Instance::Colour, &params, &stored)
        .unwrap();
    assert_eq!(params.colour.decrypt(&pre, &ua.colour).unwrap(), Uint::ONE);

    // An enrolment taken back leaves the id as it was: new, or revoked.
    let (_, sc): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    store.insert("carol", sc.clone()).unwrap();
    store.withdraw("carol", false);
    assert!(!store.is_active("carol") && !store.is_revoked("carol"));
    store.insert("bob", sc).unwrap();
    store.withdraw("bob", true);
    assert!(!store.is_active("bob") && store.is_revoked("bob"));
    // Enrolment ids differ per enrolment and per user.
    let (_, s1): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    let (_, s2): (n1024::UserKeyBundle, _) = master.split(&params, &mut rng).unwrap();
    assert_ne!(s1.enrolment_id("dave"), s2.enrolment_id("dave"));
    assert_ne!(s1.enrolment_id("dave"), s1.enrolment_id("erin"));
    assert_eq!(s1.enrolment_id("dave"), s1.clone().enrolment_id("dave"));

    // The key store round-trips through postcard, revocations included.
    let bytes = postcard::to_allocvec(&store).unwrap();
    let back: n1024::KeyStore = postcard::from_bytes(&bytes).unwrap();
    assert!(back.is_revoked("bob") && back.is_active("alice"));
    let pre = back
        .predecrypt("alice", Instance::Colour, &params, &stored)
        .unwrap();
    assert_eq!(params.colour.decrypt(&pre, &ua.colour).unwrap(), Uint::ONE);
}

#[test]
fn wrong_keys_are_refused() {
    let f = fixture1024();
    let p = &f.params;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let ct = p.encrypt(&Uint::from_u64(5), &f.user_a, &mut rng).unwrap();
    // A key for the same params but another user: one opaque error.
    assert_eq!(p.decrypt(&ct, &f.user_b), Err(Error::Decryption));
    // Keys visibly from other params: caught by the fingerprint, before any work.
    let other = common::fixture2048();
    let foreign: UserKey<34> =
        UserKey::from_uint(&other.params, Uint::from_u64(12345), Profile::Full).unwrap();
    assert_eq!(p.decrypt(&ct, &foreign), Err(Error::ParamsMismatch));
    assert_eq!(
        p.encrypt(&Uint::ONE, &foreign, &mut rng),
        Err(Error::ParamsMismatch)
    );
    let foreign_s: ServerKey<34> =
        ServerKey::from_parts(&other.params, Uint::ONE, true, Profile::Full).unwrap();
    assert_eq!(p.reencrypt(&ct, &foreign_s), Err(Error::ParamsMismatch));
    assert_eq!(p.predecrypt(&ct, &foreign_s), Err(Error::ParamsMismatch));
    // Plaintexts must be < n.
    let n = *p.n();
    assert_eq!(
        p.encrypt(&n, &f.user_a, &mut rng),
        Err(Error::PlaintextOutOfRange)
    );
}

#[test]
fn secrets_are_redacted() {
    let f = fixture1024();
    for s in [
        format!("{:?}", f.master),
        format!("{:?}", f.user_a),
        format!("{:?}", f.server_a),
        format!(
            "{:?}",
            f.params
                .decryption_factor(&f.params.element(Uint::from_u64(2)).unwrap(), &f.user_a)
                .unwrap()
        ),
    ] {
        assert!(s.contains("redacted"), "{s}");
        // No long hex run (a key value) in the output.
        let longest_hex = s
            .split(|c: char| !c.is_ascii_hexdigit())
            .map(str::len)
            .max()
            .unwrap_or(0);
        assert!(longest_hex <= 64, "{s}");
    }
}
