#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod client;
pub mod common;
pub mod db;
mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod http;
pub mod pki;
pub mod private;
pub mod public;

pub use error::{Error, Result};
