//! Entry points for the fuzz targets (and their regression replays): each
//! reader on arbitrary bytes must return a volume or an error, never panic,
//! hang or allocate beyond the limits.

use crate::{RawSpec, nifti_from_bytes, nrrd_from_bytes, raw_from_bytes};

fn check(v: &crypt3d_render::ScalarVolume) {
    let d = v.dims();
    assert_eq!(d[0] * d[1] * d[2], v.data().len(), "dims and data disagree");
    assert!(v.spacing().iter().all(|s| s.is_finite() && *s > 0.0));
}

/// A NIfTI-1 file's bytes (decompressed).
pub fn nifti(data: &[u8]) {
    if let Ok(v) = nifti_from_bytes(data) {
        check(&v);
    }
}

/// An NRRD file with attached data.
pub fn nrrd(data: &[u8]) {
    if let Ok(v) = nrrd_from_bytes(data) {
        check(&v);
    }
}

/// A raw sidecar (JSON, up to the first NUL byte) and the raw file's bytes
/// after it.
pub fn raw(data: &[u8]) {
    let split = data.iter().position(|b| *b == 0).unwrap_or(data.len());
    let Ok(spec) = serde_json::from_slice::<RawSpec>(&data[..split]) else {
        return;
    };
    let body = data.get(split + 1..).unwrap_or(&[]);
    if let Ok(v) = raw_from_bytes(body, &spec) {
        check(&v);
    }
}
