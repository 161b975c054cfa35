#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod error;
#[doc(hidden)]
#[allow(clippy::expect_used, clippy::panic, missing_docs)]
pub mod fuzzing;
mod geometry;
mod header;
mod stream;
mod typed;
mod view;
mod writer;

pub use error::{Error, Location, Result};
pub use geometry::{Geometry, volume_file_bytes};
pub use header::{
    CRC_BYTES, HEADER_HARD_CAP, Header, Layout, MAGIC, MAJOR, MAX_CHUNK_VOXELS,
    MAX_METADATA_ENTRIES, MAX_OWNER_BYTES, MINOR, PENDING_MAGIC, PREAMBLE_BYTES, Preamble, Stage,
    parse_header, parse_preamble,
};
pub use stream::{ChunkReader, ViewChunks, VolumeStream};
pub use typed::{VoxelCiphertexts, decode_record, decode_records};
pub use view::VolumeView;
pub use writer::{BackgroundWriter, VolumeEncoder, VolumeWriter, temp_path_for, transform};

/// A resource budget for reading untrusted files, checked before anything
/// is allocated or mapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest header body accepted (bytes). Bounds every allocation of the
    /// parser; never above [`HEADER_HARD_CAP`].
    pub max_header_bytes: u32,
    /// Most voxels accepted.
    pub max_voxels: u64,
    /// Largest file accepted (bytes).
    pub max_file_bytes: u64,
}

impl Limits {
    /// Generous limits for trusted local use: 1 MiB header, 2^32 voxels
    /// (a 1625³ volume), 4 TiB files.
    pub const DEFAULT: Self = Self {
        max_header_bytes: 1 << 20,
        max_voxels: 1 << 32,
        max_file_bytes: 1 << 42,
    };

    /// Small limits for fuzzing and hostile input: 64 KiB header,
    /// 2^16 voxels, 64 MiB files.
    pub const SMALL: Self = Self {
        max_header_bytes: 1 << 16,
        max_voxels: 1 << 16,
        max_file_bytes: 1 << 26,
    };
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}
