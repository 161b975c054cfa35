//! Known-answer tests against vectors from an independent Python
//! implementation (`vectors/gen_vectors.py`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Fixture, fixture1024, fixture2048, sections};
use crypt3d_core::{
    Ciphertext, EncryptionKey, FreshEncryptor, MasterSecret, Profile, SharedEncryptor,
    crypto_bigint::Uint, ctutils_eq,
};

fn kat<const H: usize, const L: usize, const W: usize>(f: &Fixture<H, L, W>) {
    // Kept whole: one check per field of the known-answer file, in the file's order.
    let p = &f.params;
    let el = |v: Uint<L>| p.element(v).unwrap();

    // KeyGen: splitting x with the vector's x1 gives the vector's x2.
    for (user, server, name) in [(&f.user_a, &f.server_a, "a"), (&f.user_b, &f.server_b, "b")] {
        let x1: Uint<W> = f.sections[0].uint(&format!("x1_{name}"));
        let (u, s) = f.master.split_with(p, &x1).unwrap();
        assert!(ctutils_eq(&u, user), "user share {name}");
        assert!(ctutils_eq(&s, server), "server share {name}");
    }

    let enc = sections(&f.sections, "encrypt");
    assert_eq!(enc.len(), 4);
    let fresh = FreshEncryptor::new(p, &f.user_a).unwrap();
    let master_pk = f.master.public_key(p).unwrap();
    let direct =
        FreshEncryptor::from_encryption_key(p, &EncryptionKey::from_master(&master_pk)).unwrap();
    for s in enc {
        let d: Uint<H> = s.uint("d");
        let ct = p
            .encrypt_with_randomness(&d, &f.user_a, &s.uint("r"))
            .unwrap();
        assert_eq!(
            ct,
            Ciphertext::new(el(s.uint("e1")), el(s.uint("e2"))),
            "ClientEnc"
        );
        assert_eq!(
            fresh.encrypt_with_randomness(&d, &s.uint("r")).unwrap(),
            ct,
            "ClientEnc by fixed-base tables"
        );
        assert_eq!(
            p.decrypt(&ct, &f.user_a).unwrap(),
            d,
            "UserDec by the encrypting user"
        );

        let re = p.reencrypt(&ct, &f.server_a).unwrap();
        assert_eq!(re.e1, ct.e1);
        assert_eq!(re.e2, el(s.uint("reenc_e2")), "ServerReEnc");
        for (c, what) in [(&ct, "fresh"), (&re, "re-encrypted")] {
            assert_eq!(
                p.decrypt_with_trapdoor(&c.e2.into(), &f.trapdoor).unwrap(),
                d,
                "CRT decryption with the vector's p, q ({what})"
            );
        }
        // Direct ingest: encrypting under the master public key with the
        // same r gives exactly the re-encrypted ciphertext.
        assert_eq!(
            direct.encrypt_with_randomness(&d, &s.uint("r")).unwrap(),
            re,
            "encryption under g^x = re-encryption"
        );
        assert_eq!(
            p.decrypt_master(&re, &f.master).unwrap(),
            d,
            "master decryption"
        );

        let pre = p.predecrypt(&re, &f.server_b).unwrap();
        assert_eq!(pre.e2, el(s.uint("predec_b_e2")), "ServerPreDec");
        assert_eq!(p.decrypt(&pre, &f.user_b).unwrap(), d, "UserDec by user B");
    }

    let s = sections(&f.sections, "shared")[0];
    let shared = SharedEncryptor::with_randomness(p, &f.user_a, &s.uint("r")).unwrap();
    assert_eq!(*shared.e1(), el(s.uint("e1")));
    for j in 0..4 {
        let d: Uint<H> = s.uint(&format!("d{j}"));
        assert_eq!(
            shared.encrypt_e2(&d).unwrap(),
            el(s.uint(&format!("e2_{j}"))),
            "shared e2 {j}"
        );
    }

    let s = sections(&f.sections, "product")[0];
    let terms: [(Ciphertext<L>, u64); 8] = core::array::from_fn(|j| {
        (
            Ciphertext::new(
                el(s.uint(&format!("e1_{j}"))),
                el(s.uint(&format!("e2_{j}"))),
            ),
            s.num(&format!("c_{j}")),
        )
    });
    let prod = p.product_bounded(&terms, 24).unwrap();
    assert_eq!(prod.e1, el(s.uint("prod_e1")));
    assert_eq!(prod.e2, el(s.uint("prod_e2")));
    assert_eq!(p.decrypt_master(&prod, &f.master).unwrap(), s.uint("sum"));

    // The shorter profiles: split, encryption (directly and by tables, from
    // the share and from its encryption key), re-encryption, decryptions.
    for profile in [Profile::Half, Profile::Short] {
        let s = sections(&f.sections, profile.name())[0];
        let master = MasterSecret::from_uint(p, s.uint("x"), profile).unwrap();
        let (u, sk) = master.split_with::<H, W>(p, &s.uint("x1")).unwrap();
        assert_eq!(
            (sk.profile(), u.profile(), master.profile()),
            (profile, profile, profile)
        );
        let d: Uint<H> = s.uint("d");
        let r: Uint<H> = s.uint("r");
        let want = Ciphertext::new(el(s.uint("e1")), el(s.uint("e2")));
        let ct = p.encrypt_with_randomness(&d, &u, &r).unwrap();
        assert_eq!(ct, want, "{profile}: ClientEnc");
        let tables = FreshEncryptor::new(p, &u).unwrap();
        assert_eq!(tables.encrypt_with_randomness(&d, &r).unwrap(), want);
        let ek = u.encryption_key(p).unwrap();
        assert_eq!(ek.profile(), profile);
        let from_public = FreshEncryptor::from_encryption_key(p, &ek).unwrap();
        assert_eq!(from_public.encrypt_with_randomness(&d, &r).unwrap(), want);
        assert_eq!(p.decrypt(&ct, &u).unwrap(), d, "{profile}: UserDec");
        let re = p.reencrypt(&ct, &sk).unwrap();
        assert_eq!(re.e2, el(s.uint("reenc_e2")), "{profile}: ServerReEnc");
        assert_eq!(p.decrypt_master(&re, &master).unwrap(), d);
        // A value of the full profile's length is refused as this
        // profile's randomness, and a share of another profile is refused
        // as this one's.
        let long_r: Uint<H> = sections(&f.sections, "encrypt")[3].uint("r");
        assert!(p.encrypt_with_randomness(&d, &u, &long_r).is_err());
        assert!(
            master
                .split_with::<H, W>(p, &f.sections[0].uint("x1_a"))
                .is_err()
        );
    }
}

#[test]
fn known_answers_1024() {
    kat(fixture1024());
}

#[test]
fn known_answers_2048() {
    kat(fixture2048());
}
