//! A volume handed over in memory (a numpy array and its affine, say):
//! the voxel values, x fastest, and the voxel-to-world affine of a NIfTI
//! image, read as [`crate::read_nifti`] reads a file's sform.

use crypt3d_render::{ScalarData, ScalarVolume};

use crate::{Error, Result, nifti};

/// A volume of `dims` (x fastest) from its values and, optionally, the
/// 4×4 voxel-to-world affine of a NIfTI image (RAS millimetres, as
/// nibabel's `img.affine`).
///
/// With an affine, the spacing is the length of each of its first three
/// columns and the orientation their directions, converted from RAS to
/// LPS. The affine is taken at the precision a NIfTI header stores
/// (`f32`), so an image in memory and the file it is saved to give the
/// same volume. Without one, the spacing is 1 along every axis and the
/// volume has no orientation.
///
/// Refused: a dimension that is zero or a voxel count other than the
/// values' or above [`crate::MAX_INPUT_VOXELS`], an f32 value that is not
/// finite, an affine entry that is not finite (or beyond `f32`), a last
/// row other than `0 0 0 1`, a column of zero length, and axes more than
/// about 0.6° from orthogonal.
pub fn from_array(
    dims: [usize; 3],
    data: ScalarData,
    affine: Option<&[[f64; 4]; 4]>,
) -> Result<ScalarVolume> {
    // The input limit here; the count against the values in
    // `ScalarVolume::new` (through `crate::volume`).
    crate::voxel_count(dims).map_err(Error::Array)?;
    if let ScalarData::F32(v) = &data
        && v.iter().any(|x| !x.is_finite())
    {
        return Err(Error::Array(
            "the values contain NaN or infinite ones".into(),
        ));
    }
    let Some(a) = affine else {
        return crate::volume(dims, [1.0; 3], data).map_err(Error::Array);
    };
    if a[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::Array(format!(
            "the affine's last row is {:?}, not [0, 0, 0, 1]",
            a[3]
        )));
    }
    let mut rows = [[0f32; 4]; 3];
    for (r, row) in rows.iter_mut().zip(a) {
        for (x, v) in r.iter_mut().zip(row) {
            // `as` saturates to infinity beyond f32's range: refused below.
            *x = *v as f32;
            if !x.is_finite() {
                return Err(Error::Array(format!(
                    "the affine holds {v}, not a finite 32-bit value"
                )));
            }
        }
    }
    let mut spacing = [0f32; 3];
    for (j, s) in spacing.iter_mut().enumerate() {
        let len = (0..3).map(|i| a[i][j] * a[i][j]).sum::<f64>().sqrt();
        *s = len as f32;
        if !(s.is_finite() && *s > 0.0) {
            return Err(Error::Array(format!(
                "the affine's column {j} has length {len}: every index axis needs a positive spacing"
            )));
        }
    }
    let v = crate::volume(dims, spacing, data).map_err(Error::Array)?;
    let o =
        nifti::orientation_from_sform(rows).map_err(|e| Error::Array(format!("affine: {e}")))?;
    Ok(v.with_orientation(o))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn affine(d: [f64; 3]) -> [[f64; 4]; 4] {
        [
            [d[0], 0.0, 0.0, 10.0],
            [0.0, d[1], 0.0, -4.0],
            [0.0, 0.0, d[2], 2.5],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[test]
    fn spacing_and_orientation_come_from_the_affine() {
        let v = from_array(
            [2, 3, 4],
            ScalarData::U8(vec![7; 24]),
            Some(&affine([-1.5, 2.0, 3.0])),
        )
        .unwrap();
        assert_eq!(v.dims(), [2, 3, 4]);
        assert_eq!(v.spacing(), [1.5, 2.0, 3.0]);
        // RAS x negative is LPS x positive; RAS y positive is LPS y negative.
        assert_eq!(
            v.orientation().unwrap().axes(),
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
        );
        let plain = from_array([2, 1, 1], ScalarData::I16(vec![-1, 1]), None).unwrap();
        assert_eq!(plain.spacing(), [1.0; 3]);
        assert!(plain.orientation().is_none());
    }

    #[test]
    fn bad_arrays_and_affines_are_refused_with_a_reason() {
        let refused = |dims, data, a: Option<[[f64; 4]; 4]>| {
            from_array(dims, data, a.as_ref()).unwrap_err().to_string()
        };
        let e = refused([2, 2, 2], ScalarData::U8(vec![0; 7]), None);
        assert!(e.contains("needs 8 values, found 7"), "{e}");
        let e = refused([0, 2, 2], ScalarData::U8(vec![]), None);
        assert!(e.starts_with("volume array: "), "{e}");
        let e = refused([1, 1, 1], ScalarData::F32(vec![f32::NAN]), None);
        assert!(e.contains("NaN"), "{e}");
        let mut a = affine([1.0; 3]);
        a[3] = [0.0, 0.0, 1.0, 1.0];
        let e = refused([1, 1, 1], ScalarData::U8(vec![0]), Some(a));
        assert!(e.contains("last row"), "{e}");
        let e = refused(
            [1, 1, 1],
            ScalarData::U8(vec![0]),
            Some(affine([1.0, 0.0, 1.0])),
        );
        assert!(e.contains("column 1 has length 0"), "{e}");
        let e = refused(
            [1, 1, 1],
            ScalarData::U8(vec![0]),
            Some(affine([1e300, 1.0, 1.0])),
        );
        assert!(e.contains("not a finite 32-bit value"), "{e}");
        let mut sheared = affine([1.0; 3]);
        sheared[0][1] = 0.5;
        let e = refused([1, 1, 1], ScalarData::U8(vec![0]), Some(sheared));
        assert!(e.contains("not orthogonal"), "{e}");
    }
}
