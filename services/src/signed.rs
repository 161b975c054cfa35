//! Requests signed in the browser viewer's page (`crypt3d_viewer::signing`):
//! the page holds the user's enrolled certificate and its key but cannot
//! present them in a TLS handshake, so each request carries the
//! certificate, a time and an ECDSA P-384 signature over
//! [`signing_input`]. A cloud accepts such a request as the user's when
//! the certificate is a user's, issued by the deployment's CA and valid
//! now (checked before anything else, so that a stranger's self-signed
//! certificate learns nothing, not even whether the name it claims is
//! enrolled), the signature verifies under the certificate's key, the
//! time is within [`MAX_SKEW_S`] of its clock, and the certificate is the
//! very one the KMA enrolled for that user
//! ([`crate::common::require_user`] compares its fingerprint); a revoked
//! user's certificate is enrolled nowhere.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crypt3d_viewer::signing::{
    CERT_HEADER, MAX_SKEW_S, SIGNATURE_HEADER, TIME_HEADER, signing_input, unhex,
};
use http::{HeaderMap, StatusCode};
use rustls::pki_types::{CertificateDer, TrustAnchor, UnixTime};

use crate::{
    http::{Refusal, refuse},
    pki::{Peer, Role, peer_of},
};

/// The headers a signed request carries, to pass on unchanged.
pub const HEADERS: [&str; 3] = [CERT_HEADER, TIME_HEADER, SIGNATURE_HEADER];

/// Largest certificate accepted in a header (the deployment's are near
/// 500 bytes).
const MAX_CERT: usize = 8 << 10;

/// The signature algorithms a user's certificate may be signed with (the
/// deployment's CA signs with ECDSA P-384).
static CERT_SIGNATURES: &[&dyn rustls::pki_types::SignatureVerificationAlgorithm] = &[
    webpki::aws_lc_rs::ECDSA_P384_SHA384,
    webpki::aws_lc_rs::ECDSA_P256_SHA256,
];

/// The user a signed request comes from, for `audience` (`public` or
/// `private`), or the refusal to send back (401 with the reason).
/// `anchors` are the deployment's CA certificates.
pub fn verify(
    headers: &HeaderMap,
    (audience, method, path): (&str, &str, &str),
    body: &[u8],
    anchors: &[TrustAnchor<'_>],
) -> Result<Peer, Refusal> {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    verify_at(headers, (audience, method, path), body, anchors, now)
}

/// [`verify`] at Unix time `now`.
pub fn verify_at(
    headers: &HeaderMap,
    (audience, method, path): (&str, &str, &str),
    body: &[u8],
    anchors: &[TrustAnchor<'_>],
    now: u64,
) -> Result<Peer, Refusal> {
    let no = |why: &str| {
        refuse(
            StatusCode::UNAUTHORIZED,
            format!("unsigned or badly signed request: {why}"),
        )
    };
    let field = |name: &str| {
        headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .ok_or_else(|| no(&format!("no {name} header")))
    };
    let cert_hex = field(CERT_HEADER)?;
    if cert_hex.len() > 2 * MAX_CERT {
        return Err(no("the certificate is too large"));
    }
    let cert = unhex(cert_hex).ok_or_else(|| no("the certificate is not hex"))?;
    let time: u64 = field(TIME_HEADER)?
        .parse()
        .map_err(|_| no("the time is not a number of seconds"))?;
    if time.abs_diff(now) > MAX_SKEW_S {
        return Err(no(&format!(
            "its time is {} s from this server's clock (at most {MAX_SKEW_S} s): is the \
             computer's clock right?",
            time.abs_diff(now)
        )));
    }
    let sig = unhex(field(SIGNATURE_HEADER)?).ok_or_else(|| no("the signature is not hex"))?;
    let der = CertificateDer::from(cert);
    let peer = peer_of(std::slice::from_ref(&der)).map_err(|e| no(&e.to_string()))?;
    if peer.identity.role != Role::User {
        return Err(no("the certificate is not a user's"));
    }
    let ee = webpki::EndEntityCert::try_from(&der)
        .map_err(|e| no(&format!("unreadable certificate: {e:?}")))?;
    ee.verify_for_usage(
        CERT_SIGNATURES,
        anchors,
        &[],
        UnixTime::since_unix_epoch(Duration::from_secs(now)),
        webpki::KeyUsage::client_auth(),
        None,
        None,
    )
    .map_err(|e| {
        no(match e {
            webpki::Error::CertExpired { .. } => "the certificate has expired",
            webpki::Error::CertNotValidYet { .. } => "the certificate is not valid yet",
            _ => "the certificate is not one this deployment's CA issued",
        })
    })?;
    let msg = signing_input(audience, method, path, time, body);
    ee.verify_signature(webpki::aws_lc_rs::ECDSA_P384_SHA384, &msg, &sig)
        .map_err(|_| no("the signature does not verify"))?;
    Ok(peer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pki::{Ca, Identity};
    use p384::{ecdsa::SigningKey, pkcs8::DecodePrivateKey};

    fn headers(cert: &[u8], key: &[u8], time: u64) -> HeaderMap {
        let key = SigningKey::from_pkcs8_der(key).unwrap();
        let sig = crypt3d_viewer::signing::sign(&key, "public", "GET", "/v1/volumes", time, b"");
        let mut h = HeaderMap::new();
        let hex = crypt3d_viewer::signing::hex(cert);
        h.insert(CERT_HEADER, hex.parse().unwrap());
        h.insert(TIME_HEADER, time.to_string().parse().unwrap());
        h.insert(SIGNATURE_HEADER, sig.parse().unwrap());
        h
    }

    fn refusal(r: Result<Peer, Refusal>) -> (u16, String) {
        let r = r.unwrap_err();
        (r.status().as_u16(), r.reason().to_string())
    }

    /// A signed request's certificate must come from the deployment's CA
    /// and be valid at the request's time: a stranger's self-signed
    /// `user:NAME` certificate gets one answer whatever NAME (no user
    /// enumeration), and an expired one is refused though its signature
    /// verifies.
    #[test]
    fn signed_requests_need_a_current_certificate_of_the_deployments_ca() {
        let dir = tempfile::tempdir().unwrap();
        let ca = Ca::open_or_create(dir.path()).unwrap();
        let bob = ca.issue(&Identity::new(Role::User, "bob"), &[]).unwrap();
        let anchors = {
            let c = ca.issue(&Identity::new(Role::User, "x"), &[]).unwrap();
            c.trust_anchors().unwrap()
        };
        let at = |h: &HeaderMap, now: u64| {
            verify_at(h, ("public", "GET", "/v1/volumes"), b"", &anchors, now)
        };
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_secs();
        let (cert, key) = (bob.cert_der().unwrap(), bob.key_pkcs8_der().unwrap());
        let peer = at(&headers(&cert, &key, now), now).unwrap();
        assert_eq!(peer.identity, Identity::new(Role::User, "bob"));
        // Ten years on, the certificate (valid for five) has expired: the
        // request is refused though it is signed at that time.
        let later = now + 10 * 365 * 86_400;
        let (status, why) = refusal(at(&headers(&cert, &key, later), later));
        assert_eq!(status, 401);
        assert!(why.contains("expired"), "{why}");
        // Self-signed certificates naming an enrolled user and a stranger:
        // the same refusal.
        let forged = |name: &str| {
            let kp = rcgen::KeyPair::generate_for(&rcgen::PKCS_ECDSA_P384_SHA384).unwrap();
            let mut p = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
            p.distinguished_name
                .push(rcgen::DnType::CommonName, format!("user:{name}"));
            p.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ClientAuth];
            let c = p.self_signed(&kp).unwrap();
            refusal(at(&headers(c.der(), &kp.serialize_der(), now), now))
        };
        let (a, b) = (forged("bob"), forged("nobody"));
        assert_eq!(a.0, 401);
        assert!(
            a.1.contains("not one this deployment's CA issued"),
            "{}",
            a.1
        );
        assert_eq!(a, b);
    }
}
