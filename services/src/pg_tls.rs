//! TLS for the PostgreSQL connection (rustls, TLS 1.3, the server's
//! certificate verified against a CA file and its host name), so that the
//! Key Store does not cross a network in the clear.
//!
//! A database URL asks for it with `sslrootcert=FILE` (the CA that signed
//! the PostgreSQL server's certificate); the connection then requires TLS
//! (`sslmode=require` is implied) and fails unless the server presents a
//! certificate for the URL's host signed by that CA. `sslmode=require`
//! without `sslrootcert=` is refused: an unverified TLS connection would
//! not keep a man in the middle out.

use std::{
    future::Future,
    io,
    pin::Pin,
    sync::Arc,
    task::{Context, Poll},
};

use postgres::tls::{ChannelBinding, MakeTlsConnect, TlsConnect, TlsStream};
use rustls::{ClientConfig, RootCertStore, pki_types::ServerName};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

use crate::{Error, Result};

/// What a PostgreSQL URL asks of the connection's security.
#[derive(Debug)]
pub(crate) enum PgTls {
    /// No TLS (loopback or a Unix socket only: SECURITY.md).
    Plain(String),
    /// TLS verified against the CA in the file: the URL to connect with
    /// (without the `sslrootcert=` this module reads) and the connector.
    Verified(String, MakeRustls),
}

/// Splits `sslrootcert=` off `url` and builds the connector it asks for.
pub(crate) fn for_url(url: &str) -> Result<PgTls> {
    let (base, query) = match url.split_once('?') {
        Some((b, q)) => (b, q),
        None => return plain(url),
    };
    let mut root = None;
    let mut mode = None;
    let mut rest = Vec::new();
    for kv in query.split('&').filter(|s| !s.is_empty()) {
        match kv.split_once('=') {
            Some(("sslrootcert", v)) => root = Some(v.to_string()),
            Some(("sslmode", v)) => mode = Some(v.to_string()),
            _ => rest.push(kv),
        }
    }
    let Some(root) = root else {
        return match mode.as_deref() {
            None | Some("disable") => plain(url),
            Some(m) => Err(Error::Config(format!(
                "sslmode={m} needs sslrootcert=FILE (the CA of the PostgreSQL server's \
                 certificate): an unverified TLS connection is not accepted"
            ))),
        };
    };
    if mode
        .as_deref()
        .is_some_and(|m| m != "require" && m != "verify-full")
    {
        return Err(Error::Config(format!(
            "sslrootcert= asks for a verified TLS connection, but sslmode={} says otherwise",
            mode.unwrap_or_default()
        )));
    }
    rest.push("sslmode=require");
    let url = format!("{base}?{}", rest.join("&"));
    Ok(PgTls::Verified(url, MakeRustls::new(&root)?))
}

/// A plaintext connection, allowed only where nothing crosses a network:
/// every host of `url` a Unix socket, `localhost` or a loopback address
/// (and every `hostaddr=` a loopback address).
fn plain(url: &str) -> Result<PgTls> {
    let cfg: postgres::Config = url
        .parse()
        .map_err(|e| Error::Config(format!("not a PostgreSQL URL: {e}")))?;
    let loopback = |h: &str| {
        h.eq_ignore_ascii_case("localhost")
            || h.trim_start_matches('[')
                .trim_end_matches(']')
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    };
    for h in cfg.get_hosts() {
        if let postgres::config::Host::Tcp(name) = h
            && !loopback(name)
        {
            return Err(Error::Config(format!(
                "a plaintext PostgreSQL connection to {name} would cross a network with the                  Key Store in it: add sslrootcert=FILE (verified TLS), or connect over                  loopback or a Unix socket"
            )));
        }
    }
    if let Some(ip) = cfg.get_hostaddrs().iter().find(|ip| !ip.is_loopback()) {
        return Err(Error::Config(format!(
            "a plaintext PostgreSQL connection to hostaddr={ip} would cross a network: add              sslrootcert=FILE (verified TLS), or connect over loopback or a Unix socket"
        )));
    }
    Ok(PgTls::Plain(url.to_string()))
}

/// Makes a rustls connection for each PostgreSQL connection.
#[derive(Clone)]
pub(crate) struct MakeRustls(Arc<ClientConfig>);

impl std::fmt::Debug for MakeRustls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MakeRustls")
    }
}

impl MakeRustls {
    fn new(ca_file: &str) -> Result<Self> {
        use rustls::pki_types::{CertificateDer, pem::PemObject};
        let pem = crypt3d_protocol::fsio::read_limited(
            std::path::Path::new(ca_file),
            "PostgreSQL CA file",
            1 << 20,
        )?;
        let mut roots = RootCertStore::empty();
        for c in CertificateDer::pem_slice_iter(&pem) {
            let c = c.map_err(|e| Error::Tls(format!("{ca_file}: not a PEM certificate: {e}")))?;
            roots
                .add(c)
                .map_err(|e| Error::Tls(format!("{ca_file}: {e}")))?;
        }
        if roots.is_empty() {
            return Err(Error::Tls(format!("{ca_file} holds no certificate")));
        }
        let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
        let cfg = ClientConfig::builder_with_provider(provider)
            .with_protocol_versions(&[&rustls::version::TLS13])
            .map_err(|e| Error::Tls(e.to_string()))?
            .with_root_certificates(roots)
            .with_no_client_auth();
        Ok(Self(Arc::new(cfg)))
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send + 'static> MakeTlsConnect<S> for MakeRustls {
    type Stream = RustlsStream<S>;
    type TlsConnect = RustlsConnect;
    type Error = io::Error;

    fn make_tls_connect(&mut self, domain: &str) -> io::Result<RustlsConnect> {
        let name = ServerName::try_from(domain.to_string())
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        Ok(RustlsConnect(self.0.clone(), name))
    }
}

/// One connection's TLS handshake, to the named server.
pub(crate) struct RustlsConnect(Arc<ClientConfig>, ServerName<'static>);

impl<S: AsyncRead + AsyncWrite + Unpin + Send + 'static> TlsConnect<S> for RustlsConnect {
    type Stream = RustlsStream<S>;
    type Error = io::Error;
    type Future = Pin<Box<dyn Future<Output = io::Result<RustlsStream<S>>> + Send>>;

    fn connect(self, stream: S) -> Self::Future {
        let RustlsConnect(cfg, name) = self;
        Box::pin(async move {
            tokio_rustls::TlsConnector::from(cfg)
                .connect(name, stream)
                .await
                .map(RustlsStream)
        })
    }
}

/// A TLS stream to the PostgreSQL server.
pub(crate) struct RustlsStream<S>(tokio_rustls::client::TlsStream<S>);

impl<S: AsyncRead + AsyncWrite + Unpin> AsyncRead for RustlsStream<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_read(cx, buf)
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin> AsyncWrite for RustlsStream<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.0).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_shutdown(cx)
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin> TlsStream for RustlsStream<S> {
    fn channel_binding(&self) -> ChannelBinding {
        // SCRAM channel binding (tls-server-end-point) is not offered; the
        // server's certificate is verified instead.
        ChannelBinding::none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_without_a_ca_are_plain_or_refused() {
        assert!(matches!(
            for_url("postgres://u@127.0.0.1/db").unwrap(),
            PgTls::Plain(_)
        ));
        assert!(matches!(
            for_url("postgres://u@127.0.0.1/db?sslmode=disable").unwrap(),
            PgTls::Plain(_)
        ));
        for local in [
            "postgres://u@localhost/db",
            "postgres://u@[::1]:5433/db",
            "postgresql://u@127.0.0.1,localhost/db",
            "postgres://u@%2Fvar%2Frun%2Fpostgresql/db",
            "postgres:///db?host=/run/postgresql",
        ] {
            assert!(
                matches!(for_url(local).unwrap(), PgTls::Plain(_)),
                "{local}"
            );
        }
        // The review's finding: a plaintext URL to another host.
        for remote in [
            "postgres://u@db.example/db",
            "postgres://u@10.0.0.5/db?sslmode=disable",
            "postgres://u@127.0.0.1,db.example/db",
            "postgres://u@localhost/db?hostaddr=10.0.0.5",
        ] {
            let e = for_url(remote).unwrap_err().to_string();
            assert!(e.contains("sslrootcert=FILE"), "{remote}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
        let e = for_url("postgres://u@127.0.0.1/db?sslmode=require").unwrap_err();
        assert!(e.to_string().contains("sslrootcert"), "{e}");
        let e = for_url("postgres://u@h/db?sslrootcert=/nonexistent/ca.pem").unwrap_err();
        assert!(e.to_string().contains("ca.pem"), "{e}");
        let e = for_url("postgres://u@h/db?sslrootcert=x.pem&sslmode=disable").unwrap_err();
        assert!(e.to_string().contains("sslmode=disable"), "{e}");
    }
}
