//! Validation of untrusted encodings: elements, ciphertexts, params, keys.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::fixture1024;
use crypt3d_core::{
    Ciphertext, Element, Error, MasterSecret, Params, RawCiphertext, UserKey, crypto_bigint::Uint,
    n1024,
};

#[test]
fn elements_out_of_range_or_not_units_are_rejected() {
    let p = &fixture1024().params;
    let n: Uint<32> = p.n().resize();
    let n2 = *p.n_squared();
    assert_eq!(p.element(Uint::ZERO), Err(Error::ElementOutOfRange));
    assert_eq!(p.element(n2), Err(Error::ElementOutOfRange));
    assert_eq!(
        p.element(n2.wrapping_add(&Uint::ONE)),
        Err(Error::ElementOutOfRange)
    );
    assert_eq!(p.element(Uint::MAX), Err(Error::ElementOutOfRange));
    // Multiples of n are not units.
    assert_eq!(p.element(n), Err(Error::ElementNotUnit));
    assert_eq!(
        p.element(n.wrapping_mul(&Uint::<1>::from_u64(12345))),
        Err(Error::ElementNotUnit)
    );
    assert_eq!(p.element(n2.wrapping_sub(&n)), Err(Error::ElementNotUnit));
    // Boundary values that are units.
    assert!(p.element(Uint::ONE).is_ok());
    assert!(p.element(n2.wrapping_sub(&Uint::ONE)).is_ok());
    assert!(p.element(n.wrapping_add(&Uint::ONE)).is_ok());
}

#[test]
fn wrong_size_encodings_are_rejected() {
    let p = &fixture1024().params;
    let good = Element::<32>::ONE.to_bytes();
    assert_eq!(good.len(), 256);
    assert!(p.element_from_bytes(&good).is_ok());
    for len in [0, 1, 255, 257, 512] {
        let v = vec![1u8; len];
        assert_eq!(
            p.element_from_bytes(&v),
            Err(Error::InvalidLength {
                expected: 256,
                found: len
            })
        );
    }
    let ct = Ciphertext::<32>::new(Element::ONE, Element::ONE).to_bytes();
    assert!(p.ciphertext_from_bytes(&ct).is_ok());
    assert_eq!(
        p.ciphertext_from_bytes(&ct[..511]),
        Err(Error::InvalidLength {
            expected: 512,
            found: 511
        })
    );
    // A valid length with an invalid half.
    let mut bad = ct.clone();
    bad[256..].fill(0);
    assert_eq!(p.ciphertext_from_bytes(&bad), Err(Error::ElementOutOfRange));
    let mut buf = [0u8; 100];
    assert!(Element::<32>::ONE.write_bytes(&mut buf).is_err());
}

#[test]
fn params_are_validated() {
    let p = &fixture1024().params;
    let n = *p.n();
    let g = p.g();
    assert!(n1024::Params::from_parts(n, g).is_ok());
    assert!(matches!(
        n1024::Params::from_parts(n.wrapping_add(&Uint::ONE), g),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n.shr_vartime(1) | Uint::ONE, g),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, Uint::ONE),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, *p.n_squared()),
        Err(Error::InvalidParams(_))
    ));
    assert!(matches!(
        n1024::Params::from_parts(n, n.resize()),
        Err(Error::InvalidParams(_))
    ));
    // Byte round trip and length check.
    let bytes = p.to_bytes();
    assert_eq!(bytes.len(), n1024::Params::ENCODED_BYTES);
    assert_eq!(n1024::Params::from_bytes(&bytes).unwrap(), *p);
    assert!(matches!(
        n1024::Params::from_bytes(&bytes[1..]),
        Err(Error::InvalidLength { .. })
    ));
    // Fingerprints differ between parameter sets.
    let q = &common::fixture2048().params;
    assert_ne!(p.fingerprint().0, q.fingerprint().0);
    assert_eq!(p.fingerprint().to_string().len(), 64);
}

#[test]
fn keys_are_validated() {
    let p = &fixture1024().params;
    assert_eq!(
        UserKey::<34>::from_uint(p, Uint::ZERO).unwrap_err(),
        Error::InvalidKey
    );
    assert_eq!(
        MasterSecret::from_uint(p, Uint::ZERO).unwrap_err(),
        Error::InvalidKey
    );
    let half = p.n_squared().shr_vartime(1);
    assert!(MasterSecret::from_uint(p, half).is_ok());
    assert_eq!(
        MasterSecret::from_uint(p, half.wrapping_add(&Uint::ONE)).unwrap_err(),
        Error::InvalidKey
    );
}

#[test]
fn serde_round_trips_and_revalidates() {
    let f = fixture1024();
    let p = &f.params;
    let bytes = postcard::to_allocvec(p).unwrap();
    let back: n1024::Params = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, *p);
    // Corrupting n (make it even) is caught on deserialisation.
    let mut bad = bytes.clone();
    bad[1] ^= 1; // first byte of n after the length prefix: its low bit
    assert!(postcard::from_bytes::<n1024::Params>(&bad).is_err());
    // Truncation is caught.
    assert!(postcard::from_bytes::<n1024::Params>(&bytes[..bytes.len() - 1]).is_err());

    let ct = Ciphertext::new(p.element(Uint::from_u64(3)).unwrap(), Element::ONE);
    let raw: RawCiphertext<32> =
        postcard::from_bytes(&postcard::to_allocvec(&ct).unwrap()).unwrap();
    assert_eq!(p.check_ciphertext(&raw).unwrap(), ct);
    let zero = RawCiphertext::<32> {
        e1: Uint::ZERO,
        e2: Uint::ONE,
    };
    assert_eq!(p.check_ciphertext(&zero), Err(Error::ElementOutOfRange));

    let kb = postcard::to_allocvec(&f.user_a).unwrap();
    let k: n1024::UserKey = postcard::from_bytes(&kb).unwrap();
    assert!(crypt3d_core::ctutils_eq(&k, &f.user_a));
    let sb = postcard::to_allocvec(&f.server_a).unwrap();
    let s: n1024::ServerKey = postcard::from_bytes(&sb).unwrap();
    assert!(crypt3d_core::ctutils_eq(&s, &f.server_a));
    let mb = postcard::to_allocvec(&f.master).unwrap();
    let m: n1024::MasterSecret = postcard::from_bytes(&mb).unwrap();
    assert_eq!(m.fingerprint(), p.fingerprint());
    let _ = Params::<16, 32>::MODULUS_BITS;
}
