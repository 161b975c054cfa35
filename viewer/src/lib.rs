//! The image user in the browser (Figure 3's Image User, as WebAssembly).
//!
//! The page loads the user's *viewer key file* (`viewer.3dk`, made at
//! enrolment: the user's id, colour user-side key, the opacity params'
//! fingerprint, the user's TLS certificate and its P-384 private key),
//! signs each request to the clouds with that key ([`signing`]), makes its
//! render requests (a fresh permutation seed and request id each), and
//! decrypts the image it gets back with the same code the CLI's `decrypt`
//! runs (`crypt3d_render::parties::ImageUser`), so the pixels are
//! bit-identical. Nothing of the key leaves the page; every secret is
//! zeroized when dropped.
//!
//! ```
//! use crypt3d_viewer::signing::signing_input;
//! // What a request's signature covers: audience, method, path and
//! // query, time and the body's SHA-256.
//! let m = signing_input("public", "GET", "/v1/volumes", 1_700_000_000, b"");
//! assert!(m.starts_with(b"3dcrypt-viewer-request-v1\n"));
//! ```
//!
//! It owns the viewer key file's bytes (KEYS.md kind 14) and the signed
//! request's message; it must not touch the network, files or storage of
//! the browser: the page's script does the fetching, this crate the
//! cryptography.

#![forbid(unsafe_code)]

pub mod error;
pub mod keyfile;
pub mod session;
pub mod signing;
#[cfg(target_arch = "wasm32")]
mod wasm;

pub use error::{Error, Result};
pub use keyfile::{ViewerKeyFile, encode_key_file};
pub use session::{Pending, ViewerKey};
