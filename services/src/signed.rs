//! Requests signed in the browser viewer's page (`crypt3d_viewer::signing`):
//! the page holds the user's enrolled certificate and its key but cannot
//! present them in a TLS handshake, so each request carries the
//! certificate, a time and an ECDSA P-384 signature over
//! [`signing_input`]. A cloud accepts such a request as the user's when
//! the signature verifies under the certificate's key, the time is within
//! [`MAX_SKEW_S`] of its clock, and the certificate is the very one the
//! KMA enrolled for that user ([`crate::common::require_user`] compares its
//! fingerprint); a revoked user's certificate is enrolled nowhere.

use std::time::{SystemTime, UNIX_EPOCH};

use crypt3d_viewer::signing::{
    CERT_HEADER, MAX_SKEW_S, SIGNATURE_HEADER, TIME_HEADER, signing_input, unhex,
};
use http::{HeaderMap, StatusCode};
use rustls::pki_types::CertificateDer;

use crate::{
    http::{Response, refuse},
    pki::{Peer, Role, peer_of},
};

/// The headers a signed request carries, to pass on unchanged.
pub const HEADERS: [&str; 3] = [CERT_HEADER, TIME_HEADER, SIGNATURE_HEADER];

/// Largest certificate accepted in a header (the deployment's are near
/// 500 bytes).
const MAX_CERT: usize = 8 << 10;

/// The user a signed request comes from, for `audience` (`public` or
/// `private`), or the refusal to send back (401 with the reason).
pub fn verify(
    headers: &HeaderMap,
    audience: &str,
    method: &str,
    path: &str,
    body: &[u8],
) -> Result<Peer, Response> {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    verify_at(headers, audience, method, path, body, now)
}

/// [`verify`] at Unix time `now`.
pub fn verify_at(
    headers: &HeaderMap,
    audience: &str,
    method: &str,
    path: &str,
    body: &[u8],
    now: u64,
) -> Result<Peer, Response> {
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
    let msg = signing_input(audience, method, path, time, body);
    ee.verify_signature(webpki::aws_lc_rs::ECDSA_P384_SHA384, &msg, &sig)
        .map_err(|_| no("the signature does not verify"))?;
    Ok(peer)
}
