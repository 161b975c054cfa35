//! Raw volumes described by a sidecar.

use std::path::Path;

use crypt3d_render::{Orientation, ScalarVolume};

use crate::{
    Reason, Result, Scalar, at, decode, read_file, refuse, spacing_value, volume, voxel_count,
};

/// Raw volume description (a `.json` sidecar).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSpec {
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Voxel type name.
    #[serde(rename = "type")]
    pub ty: String,
    /// `little` (default) or `big`.
    #[serde(default)]
    pub endian: Option<String>,
    /// Voxel spacing (default 1 1 1).
    #[serde(default)]
    pub spacing: Option<[f32; 3]>,
    /// Bytes to skip before the data (a header).
    #[serde(default)]
    pub offset: u64,
    /// Patient directions of the index axes as a three-letter code, e.g.
    /// `"LPS"` or `"RAS"` (x towards the first letter's side, and so on).
    /// Default: none given (LPS assumed, with a note).
    #[serde(default)]
    pub orientation: Option<String>,
}

/// Decodes a raw volume from the file's bytes: exactly `offset` header
/// bytes then the voxels, nothing after.
pub fn raw_from_bytes(bytes: &[u8], spec: &RawSpec) -> std::result::Result<ScalarVolume, Reason> {
    let ty = Scalar::parse(&spec.ty)?;
    let big = match spec.endian.as_deref() {
        None | Some("little") => false,
        Some("big") => true,
        Some(o) => refuse!("endian must be little or big, not {o:?}"),
    };
    let n = voxel_count(spec.dims)?;
    let need = (n as u64)
        .checked_mul(ty.size() as u64)
        .and_then(|b| b.checked_add(spec.offset))
        .ok_or("offset and voxel data overflow")?;
    if bytes.len() as u64 != need {
        refuse!(
            "raw file has {} bytes; {} {}x{}x{} after {} header bytes needs {need}",
            bytes.len(),
            spec.ty,
            spec.dims[0],
            spec.dims[1],
            spec.dims[2],
            spec.offset
        );
    }
    // need ≤ bytes.len(), so offset fits usize.
    let data = decode(&bytes[spec.offset as usize..], ty, big, n)?;
    let spacing = match spec.spacing {
        Some(s) => [
            spacing_value(s[0], "spacing")?,
            spacing_value(s[1], "spacing")?,
            spacing_value(s[2], "spacing")?,
        ],
        None => [1.0; 3],
    };
    let v = volume(spec.dims, spacing, data)?;
    Ok(match &spec.orientation {
        Some(code) => v.with_orientation(
            Orientation::from_code(code).map_err(|e| format!("raw sidecar orientation: {e}"))?,
        ),
        None => v,
    })
}

/// Reads a raw volume with an explicit description.
pub fn read_raw(path: &Path, spec: &RawSpec) -> Result<ScalarVolume> {
    let bytes = read_file(path)?;
    raw_from_bytes(&bytes, spec).map_err(at(path))
}
