//! The deployment's PKI. The KMA is the certificate authority: `kma init`
//! (or the first enrolment over the network) makes an ECDSA P-256 CA key
//! and certificate in the KMA's directory, and every party and user is
//! issued a certificate naming its identity, `ROLE:NAME` in the subject's
//! common name, with the server names it answers to for the clouds.
//! Every connection is TLS 1.3 with both sides' certificates verified
//! against that CA and nothing else (SECURITY.md, "Network").

use std::{
    fmt,
    net::IpAddr,
    path::{Path, PathBuf},
    sync::Arc,
};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, SanType,
};
use rustls::{
    ClientConfig, RootCertStore, ServerConfig,
    crypto::CryptoProvider,
    pki_types::{CertificateDer, PrivateKeyDer, pem::PemObject},
    server::WebPkiClientVerifier,
};
use sha2::{Digest, Sha256};
use zeroize::Zeroizing;

use crate::{Error, Result};

/// What a certificate's holder is to the deployment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Role {
    /// The Key Management Authority (enrols and revokes).
    Kma,
    /// The public cloud server.
    PublicCloud,
    /// The private cloud server.
    PrivateCloud,
    /// A user: outsourcer and/or image user.
    User,
    /// A trusted writer: an outsourcer that uploads volumes written
    /// already server-encrypted (`kma add-writer`).
    Writer,
}

impl Role {
    /// The role's name in certificates and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Kma => "kma",
            Role::PublicCloud => "public",
            Role::PrivateCloud => "private",
            Role::User => "user",
            Role::Writer => "writer",
        }
    }

    /// The role in words, for messages ("the public cloud", "a user").
    pub fn words(self) -> &'static str {
        match self {
            Role::Kma => "the KMA",
            Role::PublicCloud => "the public cloud",
            Role::PrivateCloud => "the private cloud",
            Role::User => "a user",
            Role::Writer => "a trusted writer",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "kma" => Role::Kma,
            "public" => Role::PublicCloud,
            "private" => Role::PrivateCloud,
            "user" => Role::User,
            "writer" => Role::Writer,
            _ => return None,
        })
    }
}

/// An authenticated identity: a role and a name.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Identity {
    /// The role.
    pub role: Role,
    /// The name (a user id for users).
    pub name: String,
}

impl Identity {
    /// `role:name`.
    pub fn new(role: Role, name: &str) -> Self {
        Self {
            role,
            name: name.into(),
        }
    }

    fn common_name(&self) -> String {
        format!("{}:{}", self.role.as_str(), self.name)
    }

    fn from_common_name(cn: &str) -> Option<Self> {
        let (role, name) = cn.split_once(':')?;
        let role = Role::parse(role)?;
        crypt3d_protocol::check_name(name, "identity").ok()?;
        Some(Self::new(role, name))
    }
}

impl fmt::Display for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.role.as_str(), self.name)
    }
}

impl Identity {
    /// The identity in words, for messages: "the public cloud", "the
    /// KMA", "user alice" (the `Display` form, `role name`, is the audit
    /// log's).
    pub fn words(&self) -> String {
        match self.role {
            Role::User => format!("user {}", self.name),
            Role::Writer => format!("writer {}", self.name),
            r => r.words().into(),
        }
    }
}

/// The peer of a connection, as its verified certificate says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Peer {
    /// Who it is.
    pub identity: Identity,
    /// SHA-256 of its certificate (what revocation records).
    pub fingerprint: [u8; 32],
}

impl Peer {
    /// The fingerprint in hex.
    pub fn fingerprint_hex(&self) -> String {
        hex(&self.fingerprint)
    }
}

/// Lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The peer a verified certificate chain names (its leaf).
pub fn peer_of(chain: &[CertificateDer<'_>]) -> Result<Peer> {
    let leaf = chain
        .first()
        .ok_or_else(|| Error::Tls("the peer sent no certificate".into()))?;
    let (_, cert) = x509_parser::parse_x509_certificate(leaf.as_ref())
        .map_err(|e| Error::Tls(format!("unreadable peer certificate: {e}")))?;
    let cn = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|c| c.as_str().ok())
        .ok_or_else(|| Error::Tls("the peer certificate names no identity".into()))?;
    let identity = Identity::from_common_name(cn).ok_or_else(|| {
        Error::Tls(format!(
            "the peer certificate's name {cn:?} is not a 3dcrypt identity"
        ))
    })?;
    Ok(Peer {
        identity,
        fingerprint: Sha256::digest(leaf.as_ref()).into(),
    })
}

fn provider() -> Arc<CryptoProvider> {
    Arc::new(rustls::crypto::aws_lc_rs::default_provider())
}

fn read_text(path: &Path) -> Result<String> {
    // Certificates and keys are small; anything larger is not one.
    let bytes = crypt3d_protocol::fsio::read_limited(path, "PEM file", 1 << 20)?;
    String::from_utf8(bytes).map_err(|_| Error::Tls(format!("{} is not PEM text", path.display())))
}

/// The deployment's certificate authority (the KMA's).
pub struct Ca {
    cert_pem: String,
    key: KeyPair,
}

impl fmt::Debug for Ca {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Ca").finish_non_exhaustive()
    }
}

/// Years a certificate authority is valid.
const CA_YEARS: i64 = 20;
/// Years a party's or user's certificate is valid.
const LEAF_YEARS: i64 = 5;

fn validity(params: &mut CertificateParams, years: i64) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(365 * years);
}

impl Ca {
    fn paths(kma_dir: &Path) -> (PathBuf, PathBuf) {
        let d = kma_dir.join("ca");
        (d.join("ca.pem"), d.join("ca.key"))
    }

    /// The CA of the KMA at `kma_dir`, made there if it has none yet.
    pub fn open_or_create(kma_dir: &Path) -> Result<Self> {
        let (cert_path, key_path) = Self::paths(kma_dir);
        if cert_path.exists() {
            crypt3d_protocol::fsio::check_owner_only(&key_path)?;
            let key_pem = Zeroizing::new(read_text(&key_path)?);
            let key = KeyPair::from_pem(&key_pem)?;
            let cert_pem = read_text(&cert_path)?;
            return Ok(Self { cert_pem, key });
        }
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::default();
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, "3dcrypt deployment CA");
        params.distinguished_name = dn;
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        validity(&mut params, CA_YEARS);
        let cert = params.self_signed(&key)?;
        let dir = kma_dir.join("ca");
        crypt3d_protocol::fsio::ensure_private_dir(&dir)?;
        crypt3d_protocol::fsio::write_atomic(&key_path, key.serialize_pem().as_bytes())?;
        crypt3d_protocol::fsio::write_atomic(&cert_path, cert.pem().as_bytes())?;
        Ok(Self {
            cert_pem: cert.pem(),
            key,
        })
    }

    /// The CA certificate (PEM).
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// A certificate for `identity`, usable as a TLS client and (with
    /// `hosts`, the names or addresses it is reached at) as a server.
    pub fn issue(&self, identity: &Identity, hosts: &[String]) -> Result<Credentials> {
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::default();
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, identity.common_name());
        params.distinguished_name = dn;
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
        if !hosts.is_empty() {
            params
                .extended_key_usages
                .push(ExtendedKeyUsagePurpose::ServerAuth);
        }
        for h in hosts {
            params.subject_alt_names.push(match h.parse::<IpAddr>() {
                Ok(ip) => SanType::IpAddress(ip),
                Err(_) => SanType::DnsName(
                    h.clone()
                        .try_into()
                        .map_err(|_| Error::Config(format!("{h:?} is not a host name")))?,
                ),
            });
        }
        params.use_authority_key_identifier_extension = true;
        validity(&mut params, LEAF_YEARS);
        let issuer = Issuer::from_ca_cert_pem(&self.cert_pem, &self.key)?;
        let cert = params.signed_by(&key, &issuer)?;
        Ok(Credentials {
            ca_pem: self.cert_pem.clone(),
            cert_pem: cert.pem(),
            key_pem: Zeroizing::new(key.serialize_pem()),
        })
    }
}

/// A party's or user's TLS identity: the CA certificate it trusts, its own
/// certificate and its private key (owner-only on disk; redacted in
/// `Debug`).
#[derive(Clone)]
pub struct Credentials {
    ca_pem: String,
    cert_pem: String,
    key_pem: Zeroizing<String>,
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Credentials")
            .field("identity", &self.identity().ok())
            .finish_non_exhaustive()
    }
}

impl Credentials {
    /// The folder of a party's or user's directory that holds them.
    pub fn dir_of(party_dir: &Path) -> PathBuf {
        party_dir.join("tls")
    }

    /// Whether `party_dir` holds credentials.
    pub fn exist(party_dir: &Path) -> bool {
        Self::dir_of(party_dir).join("cert.pem").exists()
    }

    /// Writes them into `party_dir/tls/` (`ca.pem`, `cert.pem`,
    /// `key.pem`), each atomically and owner-only.
    pub fn save(&self, party_dir: &Path) -> Result<()> {
        let d = Self::dir_of(party_dir);
        crypt3d_protocol::fsio::ensure_private_dir(party_dir)?;
        crypt3d_protocol::fsio::ensure_private_dir(&d)?;
        crypt3d_protocol::fsio::write_atomic(&d.join("key.pem"), self.key_pem.as_bytes())?;
        crypt3d_protocol::fsio::write_atomic(&d.join("cert.pem"), self.cert_pem.as_bytes())?;
        crypt3d_protocol::fsio::write_atomic(&d.join("ca.pem"), self.ca_pem.as_bytes())?;
        Ok(())
    }

    /// Reads them from `party_dir/tls/` (the key must be owner-only).
    pub fn load(party_dir: &Path) -> Result<Self> {
        let d = Self::dir_of(party_dir);
        let key_path = d.join("key.pem");
        if !key_path.exists() {
            return Err(Error::Config(format!(
                "{} holds no TLS identity (tls/key.pem): the KMA issues one \
                 (kma add-user, kma server)",
                party_dir.display()
            )));
        }
        crypt3d_protocol::fsio::check_owner_only(&key_path)?;
        let c = Self {
            key_pem: Zeroizing::new(read_text(&key_path)?),
            cert_pem: read_text(&d.join("cert.pem"))?,
            ca_pem: read_text(&d.join("ca.pem"))?,
        };
        c.identity()?;
        Ok(c)
    }

    fn chain(&self) -> Result<Vec<CertificateDer<'static>>> {
        let certs = CertificateDer::pem_slice_iter(self.cert_pem.as_bytes())
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| Error::Tls(format!("certificate: {e}")))?;
        if certs.is_empty() {
            return Err(Error::Tls("cert.pem holds no certificate".into()));
        }
        Ok(certs)
    }

    fn key(&self) -> Result<PrivateKeyDer<'static>> {
        PrivateKeyDer::from_pem_slice(self.key_pem.as_bytes())
            .map_err(|e| Error::Tls(format!("private key: {e}")))
    }

    fn roots(&self) -> Result<RootCertStore> {
        let mut roots = RootCertStore::empty();
        for c in CertificateDer::pem_slice_iter(self.ca_pem.as_bytes()) {
            let c = c.map_err(|e| Error::Tls(format!("CA certificate: {e}")))?;
            roots.add(c)?;
        }
        if roots.is_empty() {
            return Err(Error::Tls("ca.pem holds no certificate".into()));
        }
        Ok(roots)
    }

    /// The deployment's CA certificates as trust anchors (what signed
    /// viewer requests' certificates must chain to).
    pub fn trust_anchors(&self) -> Result<Vec<rustls::pki_types::TrustAnchor<'static>>> {
        Ok(self.roots()?.roots)
    }

    /// The identity its certificate names.
    pub fn identity(&self) -> Result<Identity> {
        Ok(peer_of(&self.chain()?)?.identity)
    }

    /// Its certificate's SHA-256.
    pub fn fingerprint(&self) -> Result<[u8; 32]> {
        Ok(peer_of(&self.chain()?)?.fingerprint)
    }

    /// A TLS 1.3 server configuration that demands a client certificate
    /// from the deployment's CA.
    pub fn server_config(&self) -> Result<Arc<ServerConfig>> {
        let verifier =
            WebPkiClientVerifier::builder_with_provider(Arc::new(self.roots()?), provider())
                .build()
                .map_err(|e| Error::Tls(e.to_string()))?;
        let mut cfg = ServerConfig::builder_with_provider(provider())
            .with_protocol_versions(&[&rustls::version::TLS13])?
            .with_client_cert_verifier(verifier)
            .with_single_cert(self.chain()?, self.key()?)?;
        cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
        Ok(Arc::new(cfg))
    }

    /// A TLS 1.3 server configuration that asks for no client
    /// certificate: the browser viewer's listener, whose requests are
    /// signed instead ([`crate::signed`]).
    pub fn server_config_without_client_auth(&self) -> Result<Arc<ServerConfig>> {
        let mut cfg = ServerConfig::builder_with_provider(provider())
            .with_protocol_versions(&[&rustls::version::TLS13])?
            .with_no_client_auth()
            .with_single_cert(self.chain()?, self.key()?)?;
        cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
        Ok(Arc::new(cfg))
    }

    /// The certificate (DER).
    pub fn cert_der(&self) -> Result<Vec<u8>> {
        Ok(self
            .chain()?
            .into_iter()
            .next()
            .ok_or_else(|| Error::Tls("no certificate".into()))?
            .to_vec())
    }

    /// The private key (PKCS#8 DER, zeroized when dropped).
    pub fn key_pkcs8_der(&self) -> Result<Zeroizing<Vec<u8>>> {
        Ok(Zeroizing::new(self.key()?.secret_der().to_vec()))
    }

    /// A TLS 1.3 client configuration that trusts the deployment's CA only
    /// and presents this certificate.
    pub fn client_config(&self) -> Result<Arc<ClientConfig>> {
        let mut cfg = ClientConfig::builder_with_provider(provider())
            .with_protocol_versions(&[&rustls::version::TLS13])?
            .with_root_certificates(self.roots()?)
            .with_client_auth_cert(self.chain()?, self.key()?)?;
        cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
        Ok(Arc::new(cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issued_identity_round_trips_and_key_is_owner_only() {
        let d = tempfile::tempdir().unwrap();
        let ca = Ca::open_or_create(&d.path().join("kma")).unwrap();
        let again = Ca::open_or_create(&d.path().join("kma")).unwrap();
        assert_eq!(ca.cert_pem(), again.cert_pem());
        let c = ca
            .issue(
                &Identity::new(Role::PublicCloud, "public-cloud"),
                &["127.0.0.1".into()],
            )
            .unwrap();
        c.save(&d.path().join("pub")).unwrap();
        let back = Credentials::load(&d.path().join("pub")).unwrap();
        assert_eq!(
            back.identity().unwrap(),
            Identity::new(Role::PublicCloud, "public-cloud")
        );
        assert_eq!(back.fingerprint().unwrap(), c.fingerprint().unwrap());
        assert!(!format!("{back:?}").contains("PRIVATE"));
        back.server_config().unwrap();
        back.client_config().unwrap();
    }

    #[test]
    fn names_that_are_not_identities_are_refused() {
        assert!(Identity::from_common_name("user:bob").is_some());
        for cn in ["bob", "admin:bob", "user:", "user:../x", "user:a b"] {
            assert!(Identity::from_common_name(cn).is_none(), "{cn}");
        }
    }
}
