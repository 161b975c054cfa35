#![doc = include_str!("../README.md")]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod array;
mod dicom;
pub mod fuzzing;
mod nifti;
mod nrrd;
mod raw;

use std::path::{Path, PathBuf};

use crypt3d_render::{ScalarData, ScalarVolume};

pub use array::from_array;
pub use dicom::{read_dicom, read_dicom_noted};
pub use nifti::{nifti_from_bytes, read_nifti};
pub use nrrd::{nrrd_from_bytes, read_nrrd};
pub use raw::{RawSpec, raw_from_bytes, read_raw};

/// Most voxels accepted from an input file (a 1024³ volume).
pub const MAX_INPUT_VOXELS: u64 = 1 << 30;

/// Most bytes read from (or decompressed out of) one input file: the
/// largest accepted volume in the widest type, plus room for headers.
pub const MAX_INPUT_BYTES: u64 = MAX_INPUT_VOXELS * 4 + (1 << 20);

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Why an input volume was refused.
#[non_exhaustive]
#[derive(Debug)]
pub enum Error {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is malformed, inconsistent, unsupported or too large.
    Invalid {
        /// The file.
        path: PathBuf,
        /// Why, in one line.
        reason: String,
    },
    /// A volume handed over in memory ([`from_array`]) is inconsistent or
    /// unsupported: why, in one line.
    Array(String),
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Io { path, source } => {
                let s = source.to_string();
                let s = s
                    .find(" (os error")
                    .map_or(s.as_str(), |i| &s[..i])
                    .to_lowercase();
                write!(f, "reading {}: {s}", path.display())
            }
            Error::Invalid { path, reason } => write!(f, "{}: {reason}", path.display()),
            Error::Array(reason) => write!(f, "volume array: {reason}"),
        }
    }
}

impl std::error::Error for Error {}

/// The reason type of the readers' internals: one line, given its path by
/// the public entry points.
pub(crate) type Reason = String;

/// `return Err(format!(...))`.
macro_rules! refuse {
    ($($t:tt)*) => { return Err(format!($($t)*)) };
}
pub(crate) use refuse;

pub(crate) fn at(path: &Path) -> impl Fn(Reason) -> Error + '_ {
    move |reason| Error::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

/// Reads a whole file of at most [`MAX_INPUT_BYTES`] bytes.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let m = std::fs::metadata(path).map_err(io)?;
    if !m.is_file() {
        return Err(at(path)("not a regular file".into()));
    }
    if m.len() > MAX_INPUT_BYTES {
        return Err(at(path)(format!(
            "{} bytes exceed the input limit of {MAX_INPUT_BYTES}",
            m.len()
        )));
    }
    std::fs::read(path).map_err(io)
}

/// Decompresses gzip data, refusing more than `limit` bytes of output (a
/// small file must not expand into an allocation it did not justify).
pub(crate) fn gunzip(bytes: &[u8], limit: u64) -> std::result::Result<Vec<u8>, Reason> {
    let out = gunzip_prefix(bytes, limit.saturating_add(1))?;
    if out.len() as u64 > limit {
        refuse!("gzip data expands beyond {limit} bytes");
    }
    Ok(out)
}

/// At most the first `n` decompressed bytes of gzip data.
pub(crate) fn gunzip_prefix(bytes: &[u8], n: u64) -> std::result::Result<Vec<u8>, Reason> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes)
        .take(n)
        .read_to_end(&mut out)
        .map_err(|e| format!("gzip data is corrupt: {e}"))?;
    Ok(out)
}

/// Scalar types the pipeline reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Scalar {
    /// u8
    U8,
    /// u16
    U16,
    /// i16
    I16,
    /// f32
    F32,
}

impl Scalar {
    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            Scalar::U16 | Scalar::I16 => 2,
            Scalar::F32 => 4,
        }
    }

    /// Parses a type name (`u8`, `u16`, `i16`, `f32`).
    pub fn parse(s: &str) -> std::result::Result<Self, Reason> {
        Ok(match s {
            "u8" | "uint8" => Scalar::U8,
            "u16" | "uint16" => Scalar::U16,
            "i16" | "int16" => Scalar::I16,
            "f32" | "float32" | "float" => Scalar::F32,
            other => refuse!("unsupported voxel type {other:?}: use u8, u16, i16 or f32"),
        })
    }
}

/// Voxels of a volume of `dims`, checked against [`MAX_INPUT_VOXELS`].
pub(crate) fn voxel_count(dims: [usize; 3]) -> std::result::Result<usize, Reason> {
    if dims.contains(&0) {
        refuse!("a volume dimension is zero");
    }
    let n = (dims[0] as u64)
        .checked_mul(dims[1] as u64)
        .and_then(|v| v.checked_mul(dims[2] as u64))
        .ok_or("volume dimensions overflow")?;
    if n > MAX_INPUT_VOXELS {
        refuse!("volume of {n} voxels exceeds the limit of {MAX_INPUT_VOXELS}");
    }
    Ok(n as usize)
}

/// A spacing value: finite and positive, or refused (never defaulted).
pub(crate) fn spacing_value(s: f32, what: &str) -> std::result::Result<f32, Reason> {
    if s.is_finite() && s > 0.0 {
        Ok(s)
    } else {
        refuse!("{what} {s} is not a positive voxel spacing")
    }
}

/// Decodes `count` values of `ty` from `bytes` (exactly `count·size` long).
pub fn decode(
    bytes: &[u8],
    ty: Scalar,
    big_endian: bool,
    count: usize,
) -> std::result::Result<ScalarData, Reason> {
    let need = count
        .checked_mul(ty.size())
        .ok_or("volume size overflows")?;
    if bytes.len() != need {
        refuse!(
            "voxel data has {} bytes, the header implies {need}",
            bytes.len()
        );
    }
    let two = |c: &[u8]| {
        if big_endian {
            [c[1], c[0]]
        } else {
            [c[0], c[1]]
        }
    };
    Ok(match ty {
        Scalar::U8 => ScalarData::U8(bytes.to_vec()),
        Scalar::U16 => ScalarData::U16(
            bytes
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes(two(c)))
                .collect(),
        ),
        Scalar::I16 => ScalarData::I16(
            bytes
                .chunks_exact(2)
                .map(|c| i16::from_le_bytes(two(c)))
                .collect(),
        ),
        Scalar::F32 => {
            let v: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|c| {
                    let a = [c[0], c[1], c[2], c[3]];
                    if big_endian {
                        f32::from_be_bytes(a)
                    } else {
                        f32::from_le_bytes(a)
                    }
                })
                .collect();
            if v.iter().any(|x| !x.is_finite()) {
                refuse!("f32 volume contains NaN or infinite values");
            }
            ScalarData::F32(v)
        }
    })
}

/// Builds the volume, naming the file on error.
pub(crate) fn volume(
    dims: [usize; 3],
    spacing: [f32; 3],
    data: ScalarData,
) -> std::result::Result<ScalarVolume, Reason> {
    ScalarVolume::new(dims, spacing, data).map_err(|e| e.to_string())
}

/// Reads any supported input by its name: `.nii`, `.nii.gz`, `.nrrd`,
/// `.nhdr`, `.dcm` or a DICOM series directory, or a raw file with a
/// `FILE.json` sidecar ([`RawSpec`]).
pub fn read_any(path: &Path) -> Result<ScalarVolume> {
    read_any_noted(path).map(|(v, _)| v)
}

/// The note [`read_any_noted`] gives for an input without patient
/// orientation.
pub const NO_ORIENTATION_NOTE: &str = "the input gives no patient orientation: assuming x → left, y → posterior, z → superior (LPS), so named views may be turned or mirrored";

/// [`read_any`], also returning one-line notes for the user: files skipped
/// in a DICOM directory, and what was assumed when the input gives no
/// patient orientation (x → left, y → posterior, z → superior).
pub fn read_any_noted(path: &Path) -> Result<(ScalarVolume, Vec<String>)> {
    let (v, mut notes) = read_any_inner(path)?;
    if v.orientation().is_none() {
        notes.push(NO_ORIENTATION_NOTE.to_string());
    }
    Ok((v, notes))
}

fn read_any_inner(path: &Path) -> Result<(ScalarVolume, Vec<String>)> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if path.is_dir() || name.ends_with(".dcm") || name.ends_with(".dicom") {
        read_dicom_noted(path)
    } else if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        Ok((read_nifti(path)?, Vec::new()))
    } else if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        Ok((read_nrrd(path)?, Vec::new()))
    } else {
        let sidecar = PathBuf::from(format!("{}.json", path.display()));
        if sidecar.exists() {
            let text = read_file(&sidecar)?;
            let spec: RawSpec = serde_json::from_slice(&text)
                .map_err(|e| at(&sidecar)(format!("malformed raw sidecar: {e}")))?;
            Ok((read_raw(path, &spec)?, Vec::new()))
        } else if !path.exists() {
            Err(Error::Io {
                path: path.to_path_buf(),
                source: std::io::ErrorKind::NotFound.into(),
            })
        } else {
            Err(at(path)(format!(
                "unsupported input: use .nii, .nii.gz, .nrrd, .nhdr, .dcm (or a DICOM series \
                 directory), or a raw file with a {} sidecar ({{\"dims\": [x, y, z], \"type\": \
                 \"u8\", \"endian\": \"little\", \"spacing\": [1, 1, 1], \"offset\": 0}})",
                sidecar.display()
            )))
        }
    }
}
