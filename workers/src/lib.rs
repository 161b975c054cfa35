#![doc = include_str!("../README.md")]

mod error;
pub mod gather;
pub mod jobs;
pub mod store;
pub mod worker;

pub use error::{Error, Result};
pub use gather::{Scale, ScaleConfig};
pub use jobs::{PieceRecord, PrivateJob, PublicJob};
pub use store::{ObjectVersion, Store, VolumeCache};
pub use worker::{Role, WorkerConfig};
