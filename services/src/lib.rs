#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod api;
pub mod catalogue;
pub mod client;
pub mod common;
pub mod db;
pub mod deploy;
mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod http;
pub mod metrics;
mod pg_tls;
pub mod pki;
pub mod private;
pub mod public;
pub mod signed;
#[doc(hidden)]
pub mod testing;
pub mod viewer;

pub use error::{Error, Result};
