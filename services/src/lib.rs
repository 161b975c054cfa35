#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod client;
pub mod common;
pub mod db;
mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod http;
mod pg_tls;
pub mod pki;
pub mod private;
pub mod public;
pub mod signed;
#[doc(hidden)]
pub mod testing;
pub mod viewer;

pub use error::{Error, Result};
