//! NIfTI-1 single files (`.nii`, `.nii.gz`): the header through the
//! `nifti` crate, the voxels from `vox_offset` on, exactly.

use std::path::Path;

use crypt3d_render::{Orientation, ScalarData, ScalarVolume};

use crate::{
    MAX_INPUT_BYTES, Reason, Result, Scalar, at, decode, gunzip_prefix, read_file, refuse,
    spacing_value, volume, voxel_count,
};

/// Bytes of a NIfTI-1 header.
const HEADER: usize = 348;

/// Decodes a NIfTI-1 single file from its (decompressed) bytes.
///
/// Refused: a header the `nifti` crate rejects, the two-file `ni1` form, a
/// rank other than 3 (or 4 with one frame), a negative or zero dimension,
/// a datatype other than u8/u16/i16/f32 or one whose `bitpix` disagrees, a
/// spacing (`pixdim[1..=3]`) that is not finite and positive, a `vox_offset`
/// that is not a whole number in `[352, file length]`, a scaling that is
/// not finite, and any byte count other than exactly `vox_offset + voxels ×
/// size` (truncated or trailing data).
pub fn nifti_from_bytes(bytes: &[u8]) -> std::result::Result<ScalarVolume, Reason> {
    use nifti::{Endianness, NiftiHeader, NiftiType};
    if bytes.len() < HEADER {
        refuse!(
            "{} bytes are too few for a NIfTI-1 header ({HEADER})",
            bytes.len()
        );
    }
    let h = NiftiHeader::from_reader(&bytes[..HEADER])
        .map_err(|e| format!("not a readable NIfTI-1 header: {e}"))?;
    if &h.magic != b"n+1\0" {
        refuse!("a two-file NIfTI header (.hdr/.img); only single .nii files are supported");
    }
    let rank = usize::from(h.dim[0]);
    if !(3..=4).contains(&rank) || (rank == 4 && h.dim[4] > 1) {
        refuse!("NIfTI volume has {rank} dimensions; only 3D volumes are supported");
    }
    if h.dim[1..=3].iter().any(|d| *d == 0 || *d > i16::MAX as u16) {
        refuse!(
            "NIfTI dimensions {}x{}x{} are not all positive",
            h.dim[1] as i16,
            h.dim[2] as i16,
            h.dim[3] as i16
        );
    }
    let dims = [h.dim[1], h.dim[2], h.dim[3]].map(usize::from);
    let n = voxel_count(dims)?;
    let (ty, bits) = match h.data_type() {
        Ok(NiftiType::Uint8) => (Scalar::U8, 8),
        Ok(NiftiType::Uint16) => (Scalar::U16, 16),
        Ok(NiftiType::Int16) => (Scalar::I16, 16),
        Ok(NiftiType::Float32) => (Scalar::F32, 32),
        Ok(other) => {
            refuse!("unsupported NIfTI datatype {other:?}: use u8, u16, i16 or f32 volumes")
        }
        Err(_) => refuse!("unknown NIfTI datatype code {}", h.datatype),
    };
    if h.bitpix != bits {
        refuse!(
            "NIfTI bitpix {} disagrees with its datatype ({bits} bits)",
            h.bitpix
        );
    }
    let spacing = [
        spacing_value(h.pixdim[1], "NIfTI pixdim[1]")?,
        spacing_value(h.pixdim[2], "NIfTI pixdim[2]")?,
        spacing_value(h.pixdim[3], "NIfTI pixdim[3]")?,
    ];
    let off = h.vox_offset;
    if !off.is_finite() || off.fract() != 0.0 || off < 352.0 || off > bytes.len() as f32 {
        refuse!(
            "NIfTI vox_offset {off} is not a whole byte offset in [352, {}]",
            bytes.len()
        );
    }
    let off = off as usize;
    let need = n * ty.size();
    let have = bytes.len() - off;
    if have != need {
        refuse!(
            "NIfTI data has {have} bytes after vox_offset {off}; {}x{}x{} {ty:?} voxels need {need}{}",
            dims[0],
            dims[1],
            dims[2],
            if have > need { " (trailing bytes)" } else { "" }
        );
    }
    let big = h.endianness == Endianness::Big;
    let data = decode(&bytes[off..], ty, big, n)?;
    let (slope, inter) = (h.scl_slope, h.scl_inter);
    let data = if slope == 0.0 || (slope == 1.0 && inter == 0.0) {
        data
    } else {
        if !slope.is_finite() || !inter.is_finite() {
            refuse!("NIfTI scaling {slope}·x + {inter} is not finite");
        }
        let v: Vec<f32> = (0..data.len())
            .map(|i| data.get(i) * slope + inter)
            .collect();
        if v.iter().any(|x| !x.is_finite()) {
            refuse!("NIfTI scaling {slope}·x + {inter} overflows");
        }
        ScalarData::F32(v)
    };
    let v = volume(dims, spacing, data)?;
    Ok(match orientation(&h)? {
        Some(o) => v.with_orientation(o),
        None => v,
    })
}

/// The index axes' directions from the header: the sform when
/// `sform_code > 0`, else the qform (quaternion and `qfac`) when
/// `qform_code > 0`, else none (NIfTI "method 1": no orientation).
fn orientation(h: &nifti::NiftiHeader) -> std::result::Result<Option<Orientation>, Reason> {
    if h.sform_code > 0 {
        return orientation_from_sform([h.srow_x, h.srow_y, h.srow_z])
            .map(Some)
            .map_err(|e| format!("NIfTI sform: {e}"));
    }
    let cols: [[f64; 3]; 3] = if h.qform_code > 0 {
        let (b, c, d) = (
            f64::from(h.quatern_b),
            f64::from(h.quatern_c),
            f64::from(h.quatern_d),
        );
        if !(b.is_finite() && c.is_finite() && d.is_finite()) {
            refuse!("NIfTI qform quaternion is not finite");
        }
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let r = [
            [
                a * a + b * b - c * c - d * d,
                2.0 * (b * c - a * d),
                2.0 * (b * d + a * c),
            ],
            [
                2.0 * (b * c + a * d),
                a * a + c * c - b * b - d * d,
                2.0 * (c * d - a * b),
            ],
            [
                2.0 * (b * d - a * c),
                2.0 * (c * d + a * b),
                a * a + d * d - c * c - b * b,
            ],
        ];
        [0, 1, 2].map(|j| {
            let k = if j == 2 { qfac } else { 1.0 };
            [r[0][j] * k, r[1][j] * k, r[2][j] * k]
        })
    } else {
        return Ok(None);
    };
    Orientation::from_axes(cols.map(ras_to_lps))
        .map(Some)
        .map_err(|e| format!("NIfTI qform: {e}"))
}

/// NIfTI space is RAS; patient space here is LPS, so x and y change sign.
fn ras_to_lps(c: [f64; 3]) -> [f64; 3] {
    [-c[0], -c[1], c[2]]
}

/// The index axes' directions from the three rows of a NIfTI sform (RAS
/// millimetres per voxel, as a header stores them): its first three
/// columns, converted to LPS.
pub(crate) fn orientation_from_sform(
    rows: [[f32; 4]; 3],
) -> std::result::Result<Orientation, Reason> {
    let r = rows.map(|row| row.map(f64::from));
    let cols = [0, 1, 2].map(|j| [r[0][j], r[1][j], r[2][j]]);
    Orientation::from_axes(cols.map(ras_to_lps)).map_err(|e| e.to_string())
}

/// Reads a NIfTI-1 file (`.nii` or `.nii.gz`).
///
/// A `.nii.gz` is decompressed no further than its header says the file
/// is (`vox_offset` plus the voxels' bytes, and one byte more to see any
/// trailing data): a small file that would expand past what its header
/// justifies is refused after that much, never inflated whole.
pub fn read_nifti(path: &Path) -> Result<ScalarVolume> {
    let bytes = read_file(path)?;
    let gz = bytes.starts_with(&[0x1f, 0x8b]);
    let bytes = if gz {
        let head = gunzip_prefix(&bytes, HEADER as u64).map_err(at(path))?;
        let limit = match expected_len(&head) {
            // Unreadable: the header's own checks below say why.
            None => HEADER as u64,
            Some(n) if n > MAX_INPUT_BYTES => {
                return Err(at(path)(format!(
                    "the NIfTI header describes a file of {n} bytes, more than the \
                     {MAX_INPUT_BYTES} bytes this reader takes"
                )));
            }
            Some(n) => n + 1,
        };
        gunzip_prefix(&bytes, limit).map_err(at(path))?
    } else {
        bytes
    };
    nifti_from_bytes(&bytes).map_err(at(path))
}

/// The length of the whole file a NIfTI-1 header describes
/// (`vox_offset + voxels × bitpix/8`), where the header is readable; the
/// full checks are [`nifti_from_bytes`]'s.
fn expected_len(head: &[u8]) -> Option<u64> {
    let h = nifti::NiftiHeader::from_reader(head.get(..HEADER)?).ok()?;
    let voxels = h.dim[1..=3]
        .iter()
        .try_fold(1u64, |acc, d| acc.checked_mul(u64::from(*d)))?;
    let bytes = voxels.checked_mul(u64::try_from(h.bitpix).ok()? / 8)?;
    let off = h.vox_offset;
    if !off.is_finite() || !(0.0..=1e12).contains(&off) {
        return None;
    }
    bytes.checked_add(off as u64)
}
