#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod error;
pub mod db;
pub mod common;
pub mod http;
pub mod pki;
pub mod public;

pub use error::{Error, Result};
