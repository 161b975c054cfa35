//! The one error type of the services crate.

use std::fmt;

/// What went wrong, in one line.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// The protocol library refused or failed (files, keys, messages).
    Protocol(crypt3d_protocol::Error),
    /// A certificate, key or TLS configuration problem.
    Tls(String),
    /// The database failed or holds something it should not.
    Db(String),
    /// A network problem: connecting, reading or writing.
    Network(String),
    /// The server refused the request: its HTTP status and its one-line
    /// reason.
    Refused {
        /// The HTTP status.
        status: u16,
        /// The server's reason.
        reason: String,
    },
    /// The server answered something this client cannot read.
    BadResponse(String),
    /// A URL that is not `https://HOST:PORT`.
    BadUrl(String),
    /// A configuration or argument problem.
    Config(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Protocol(e) => write!(f, "{e}"),
            Error::Tls(m) => write!(f, "TLS: {m}"),
            Error::Db(m) => write!(f, "database: {m}"),
            Error::Network(m) => write!(f, "network: {m}"),
            Error::Refused { status, reason } => {
                write!(f, "the server refused the request ({status}): {reason}")
            }
            Error::BadResponse(m) => write!(f, "unreadable answer from the server: {m}"),
            Error::BadUrl(u) => write!(f, "{u:?} is not a server URL (https://HOST:PORT)"),
            Error::Config(m) => write!(f, "{m}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Protocol(e) => Some(e),
            _ => None,
        }
    }
}

impl From<crypt3d_protocol::Error> for Error {
    fn from(e: crypt3d_protocol::Error) -> Self {
        Error::Protocol(e)
    }
}

impl From<crypt3d_render::Error> for Error {
    fn from(e: crypt3d_render::Error) -> Self {
        Error::Protocol(e.into())
    }
}

impl From<rusqlite::Error> for Error {
    fn from(e: rusqlite::Error) -> Self {
        Error::Db(e.to_string())
    }
}

impl From<rustls::Error> for Error {
    fn from(e: rustls::Error) -> Self {
        Error::Tls(e.to_string())
    }
}

impl From<rcgen::Error> for Error {
    fn from(e: rcgen::Error) -> Self {
        Error::Tls(e.to_string())
    }
}

/// The crate's result.
pub type Result<T, E = Error> = std::result::Result<T, E>;
