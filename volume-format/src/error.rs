//! The crate's error type.

use std::fmt;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can be wrong with a volume file, its header or its use.
///
/// Variants carry what was expected and what was found, so that a one-line
/// message (`Display`) tells the user what is wrong.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// Reading or writing the file failed.
    Io(std::io::Error),
    /// The input ends before the preamble, header or a record is complete.
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        needed: u64,
        /// Bytes available.
        found: u64,
    },
    /// The first eight bytes are not the magic.
    BadMagic {
        /// The bytes found.
        found: [u8; 8],
    },
    /// The file is still being written, or its writer died before finishing.
    Incomplete,
    /// The major version is not one this reader knows.
    UnsupportedVersion {
        /// Major version in the file.
        major: u16,
        /// Minor version in the file.
        minor: u16,
        /// The major version this reader supports.
        supported: u16,
    },
    /// The declared header length exceeds the limit.
    HeaderTooLarge {
        /// Declared length.
        found: u64,
        /// The limit in force.
        limit: u64,
    },
    /// The header checksum does not match.
    HeaderChecksum {
        /// CRC-32 stored in the file.
        stored: u32,
        /// CRC-32 of the bytes read.
        computed: u32,
    },
    /// A header field has a value the format does not allow.
    InvalidField {
        /// The field.
        field: &'static str,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A version-1.0 header has bytes after its last field.
    TrailingHeaderBytes {
        /// How many.
        count: u64,
    },
    /// The volume has more voxels than the limit allows.
    TooManyVoxels {
        /// Voxels the header declares.
        voxels: u64,
        /// The limit in force.
        limit: u64,
    },
    /// The file size the header implies exceeds the limit.
    FileTooLarge {
        /// Size the header implies.
        size: u64,
        /// The limit in force.
        limit: u64,
    },
    /// The file is not exactly as long as its header says.
    LengthMismatch {
        /// Length the header implies.
        expected: u64,
        /// Actual length.
        found: u64,
    },
    /// A payload chunk's checksum does not match.
    ChunkChecksum {
        /// Chunk index.
        chunk: u64,
        /// CRC-32 stored in the file.
        stored: u32,
        /// CRC-32 of the bytes read.
        computed: u32,
    },
    /// A record handed to the writer has the wrong length.
    RecordSize {
        /// Bytes a record must have.
        expected: usize,
        /// Bytes given.
        found: usize,
    },
    /// A voxel index or coordinate is outside the volume.
    OutOfBounds {
        /// The index asked for.
        index: u64,
        /// Voxels in the volume.
        voxels: u64,
    },
    /// The writer was finished with a wrong number of records.
    VoxelCount {
        /// Records the header declares.
        expected: u64,
        /// Records written.
        written: u64,
    },
    /// The file's modulus size is not the one the caller uses.
    ModulusMismatch {
        /// Bits of n in the file.
        file_bits: u32,
        /// Bits of n the caller expects.
        expected_bits: u32,
    },
    /// The file was encrypted under other parameters than the given keys.
    KeyMismatch {
        /// Which instance ("colour" or "opacity").
        instance: &'static str,
    },
    /// The operation needs another layout or stage.
    WrongKind {
        /// What was needed.
        expected: &'static str,
        /// What the file is.
        found: &'static str,
    },
    /// A ciphertext or parameter in the file is invalid.
    Crypto {
        /// Where: a header field, or the voxel index.
        at: Location,
        /// What crypt3d-core said.
        source: crypt3d_core::Error,
    },
}

/// Where a cryptographic value sits in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// In the header.
    Header(&'static str),
    /// In the record of this voxel.
    Voxel(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Header(field) => write!(f, "header field {field}"),
            Location::Voxel(i) => write!(f, "voxel {i}"),
        }
    }
}

impl fmt::Display for Error {
    // Long by design: one arm per variant, each its one-line message.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io(e) => write!(f, "I/O error: {e}"),
            Error::Truncated {
                what,
                needed,
                found,
            } => {
                write!(f, "truncated {what}: needed {needed} bytes, found {found}")
            }
            Error::BadMagic { found } => {
                write!(f, "not an encrypted volume file (magic is {found:02x?})")
            }
            Error::Incomplete => f.write_str(
                "the file was never finished (its writer is still running or was interrupted)",
            ),
            Error::UnsupportedVersion {
                major,
                minor,
                supported,
            } => write!(
                f,
                "unsupported format version {major}.{minor} (this reader supports {supported}.x)"
            ),
            Error::HeaderTooLarge { found, limit } => {
                write!(f, "header of {found} bytes exceeds the limit of {limit}")
            }
            Error::HeaderChecksum { stored, computed } => write!(
                f,
                "header checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is corrupted"
            ),
            Error::InvalidField { field, reason } => {
                write!(f, "invalid header field {field}: {reason}")
            }
            Error::TrailingHeaderBytes { count } => {
                write!(f, "{count} unexpected bytes after the last header field")
            }
            Error::TooManyVoxels { voxels, limit } => {
                write!(f, "volume of {voxels} voxels exceeds the limit of {limit}")
            }
            Error::FileTooLarge { size, limit } => {
                write!(f, "file of {size} bytes exceeds the limit of {limit}")
            }
            Error::LengthMismatch { expected, found } => write!(
                f,
                "file is {found} bytes but its header implies {expected}: truncated or padded"
            ),
            Error::ChunkChecksum {
                chunk,
                stored,
                computed,
            } => write!(
                f,
                "checksum mismatch in payload chunk {chunk} (stored {stored:08x}, computed {computed:08x}): the file is corrupted"
            ),
            Error::RecordSize { expected, found } => {
                write!(f, "record of {found} bytes, expected {expected}")
            }
            Error::OutOfBounds { index, voxels } => {
                write!(f, "voxel {index} is outside the volume of {voxels} voxels")
            }
            Error::VoxelCount { expected, written } => {
                write!(
                    f,
                    "wrote {written} voxel records, the header declares {expected}"
                )
            }
            Error::ModulusMismatch {
                file_bits,
                expected_bits,
            } => write!(
                f,
                "file uses {file_bits}-bit keys, but {expected_bits}-bit keys were given"
            ),
            Error::KeyMismatch { instance } => write!(
                f,
                "the {instance} key belongs to other parameters than this volume: wrong key for this volume"
            ),
            Error::WrongKind { expected, found } => {
                write!(f, "needs a {expected} file, this is a {found} file")
            }
            Error::Crypto { at, source } => write!(f, "invalid ciphertext data at {at}: {source}"),
        }
    }
}

/// Wrapped errors are part of `Display` already (and reachable by matching
/// the variant), so `source` reports none: chains print each message once.
impl std::error::Error for Error {}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Io(e)
    }
}
