//! Signed requests: how the page proves to each cloud that a request is
//! the enrolled user's, without a TLS client certificate in the browser.
//!
//! Each request carries three headers: [`CERT_HEADER`] (the user's
//! certificate, DER in hex; the cloud accepts it only if its SHA-256 is
//! the fingerprint the KMA enrolled for that user), [`TIME_HEADER`]
//! (Unix seconds; refused outside [`MAX_SKEW_S`] of the cloud's clock) and
//! [`SIGNATURE_HEADER`] (ECDSA P-384 with SHA-384, ASN.1 DER in hex, by
//! the certificate's key) over [`signing_input`].

use p384::ecdsa::{DerSignature, SigningKey, signature::Signer};
use sha2::{Digest, Sha256};

/// The header carrying the user's certificate (hex of its DER).
pub const CERT_HEADER: &str = "x-3dcrypt-cert";
/// The header carrying the request's time (Unix seconds, decimal).
pub const TIME_HEADER: &str = "x-3dcrypt-time";
/// The header carrying the signature (hex of its DER).
pub const SIGNATURE_HEADER: &str = "x-3dcrypt-signature";
/// How far a request's time may be from the cloud's clock.
pub const MAX_SKEW_S: u64 = 300;
/// The first line of every signed message.
pub const DOMAIN: &str = "3dcrypt-viewer-request-v1";

/// The message a request's signature covers, one field a line:
/// [`DOMAIN`], the audience (`public` or `private`: the cloud the request
/// is for, so that one cloud cannot replay it to the other), the method,
/// the path with its query, the time, and the hex SHA-256 of the body.
pub fn signing_input(audience: &str, method: &str, path: &str, time: u64, body: &[u8]) -> Vec<u8> {
    let digest = hex(&Sha256::digest(body));
    format!("{DOMAIN}\n{audience}\n{method}\n{path}\n{time}\n{digest}").into_bytes()
}

/// Signs a request with the user's key: hex of the DER signature.
pub fn sign(
    key: &SigningKey,
    audience: &str,
    method: &str,
    path: &str,
    time: u64,
    body: &[u8],
) -> String {
    let sig: DerSignature = key.sign(&signing_input(audience, method, path, time, body));
    hex(sig.as_bytes())
}

/// Lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(char::from(DIGITS[usize::from(b >> 4)]));
        s.push(char::from(DIGITS[usize::from(b & 15)]));
    }
    s
}

/// The bytes of lower- or upper-case hex, `None` if it is not hex.
pub fn unhex(s: &str) -> Option<Vec<u8>> {
    let s = s.as_bytes();
    if !s.len().is_multiple_of(2) {
        return None;
    }
    let digit = |c: u8| match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    };
    s.chunks(2)
        .map(|p| Some(digit(p[0])? << 4 | digit(p[1])?))
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips_and_refuses_non_hex() {
        let b = [0u8, 1, 0xab, 0xff];
        assert_eq!(hex(&b), "0001abff");
        assert_eq!(unhex("0001ABff").unwrap(), b);
        assert!(unhex("abc").is_none());
        assert!(unhex("zz").is_none());
    }

    #[test]
    fn every_field_changes_the_message() {
        let base = signing_input("public", "GET", "/v1/volumes", 5, b"x");
        for other in [
            signing_input("private", "GET", "/v1/volumes", 5, b"x"),
            signing_input("public", "POST", "/v1/volumes", 5, b"x"),
            signing_input("public", "GET", "/v1/volumes?a", 5, b"x"),
            signing_input("public", "GET", "/v1/volumes", 6, b"x"),
            signing_input("public", "GET", "/v1/volumes", 5, b"y"),
        ] {
            assert_ne!(base, other);
        }
    }
}
