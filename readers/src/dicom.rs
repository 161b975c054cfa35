//! DICOM input (dicom-rs): one multi-frame file, or a series directory of
//! single-frame files sorted by slice position. Uncompressed transfer
//! syntaxes only; 8- or 16-bit grey images.

use std::path::Path;

use crypt3d_render::{Orientation, ScalarData, ScalarVolume};
use dicom_dictionary_std::tags;
use dicom_object::{DefaultDicomObject, open_file};
use glam::DVec3;

use crate::{MAX_INPUT_VOXELS, Reason, Result, Scalar, at, decode, refuse};

/// Uncompressed transfer syntaxes: implicit LE, explicit LE, explicit BE.
const NATIVE: [&str; 3] = [
    "1.2.840.10008.1.2",
    "1.2.840.10008.1.2.1",
    "1.2.840.10008.1.2.2",
];

struct Frames {
    rows: usize,
    cols: usize,
    frames: usize,
    spacing: [f32; 3],
    position_z: f64,
    /// ImageOrientationPatient: the row then the column direction (LPS).
    iop: Option<[f64; 6]>,
    /// ImagePositionPatient (LPS, mm).
    ipp: Option<[f64; 3]>,
    data: ScalarData,
}

fn int(
    obj: &DefaultDicomObject,
    tag: dicom_core::Tag,
    what: &str,
) -> std::result::Result<u32, Reason> {
    obj.element(tag)
        .map_err(|_| format!("DICOM file has no {what}"))?
        .to_int::<u32>()
        .map_err(|_| format!("DICOM {what} is not a number"))
}

/// An optional element's value, `None` where it is missing or unreadable.
fn opt<T>(
    obj: &DefaultDicomObject,
    tag: dicom_core::Tag,
    read: impl FnOnce(&dicom_object::mem::InMemElement) -> Option<T>,
) -> Option<T> {
    obj.element_opt(tag).ok().flatten().and_then(read)
}

fn read_frames(path: &Path) -> std::result::Result<Frames, Reason> {
    let obj = open_file(path).map_err(|e| format!("not a readable DICOM file: {e}"))?;
    let ts = obj
        .meta()
        .transfer_syntax()
        .trim_end_matches('\0')
        .to_string();
    if !NATIVE.contains(&ts.as_str()) {
        refuse!("DICOM transfer syntax {ts} is compressed; only uncompressed DICOM is supported");
    }
    let rows = int(&obj, tags::ROWS, "Rows")? as usize;
    let cols = int(&obj, tags::COLUMNS, "Columns")? as usize;
    let frames = obj
        .element_opt(tags::NUMBER_OF_FRAMES)
        .ok()
        .flatten()
        .map(|e| {
            e.to_int::<u32>()
                .map_err(|_| "DICOM NumberOfFrames is not a number".to_string())
        })
        .transpose()?
        .unwrap_or(1) as usize;
    let samples = opt(&obj, tags::SAMPLES_PER_PIXEL, |e| e.to_int::<u32>().ok()).unwrap_or(1);
    if samples != 1 {
        refuse!("DICOM image has {samples} samples per pixel; only grey images are supported");
    }
    let n = (rows as u64) * (cols as u64) * (frames as u64);
    if n == 0 || n > MAX_INPUT_VOXELS {
        refuse!("DICOM volume of {rows}x{cols}x{frames} voxels is empty or too large");
    }
    let data = pixels(&obj, n as usize, ts == NATIVE[2])?;
    let (spacing, position_z, iop, ipp) = placement(&obj);
    Ok(Frames {
        rows,
        cols,
        frames,
        spacing,
        position_z,
        iop,
        ipp,
        data,
    })
}

/// The `n` pixels, rescaled to `f32` where a rescale slope or intercept
/// other than the identity is given.
fn pixels(
    obj: &DefaultDicomObject,
    n: usize,
    big_endian: bool,
) -> std::result::Result<ScalarData, Reason> {
    let bits = int(obj, tags::BITS_ALLOCATED, "BitsAllocated")?;
    let signed = opt(obj, tags::PIXEL_REPRESENTATION, |e| e.to_int::<u32>().ok()).unwrap_or(0) == 1;
    let bytes = obj
        .element(tags::PIXEL_DATA)
        .map_err(|_| "DICOM file has no PixelData".to_string())?
        .to_bytes()
        .map_err(|_| "DICOM PixelData is encapsulated (compressed); not supported".to_string())?;
    let ty = match (bits, signed) {
        (8, false) => Scalar::U8,
        (16, false) => Scalar::U16,
        (16, true) => Scalar::I16,
        _ => refuse!(
            "unsupported DICOM pixel format: {bits} bits, {}",
            if signed { "signed" } else { "unsigned" }
        ),
    };
    let need = n * (bits as usize / 8);
    if bytes.len() < need {
        refuse!("DICOM PixelData has {} bytes, {need} needed", bytes.len());
    }
    let data = decode(&bytes[..need], ty, big_endian, n)?;
    let slope = opt(obj, tags::RESCALE_SLOPE, |e| e.to_float32().ok()).unwrap_or(1.0);
    let intercept = opt(obj, tags::RESCALE_INTERCEPT, |e| e.to_float32().ok()).unwrap_or(0.0);
    if slope != 1.0 || intercept != 0.0 {
        let v: Vec<f32> = (0..data.len())
            .map(|i| data.get(i) * slope + intercept)
            .collect();
        return Ok(ScalarData::F32(v));
    }
    Ok(data)
}

/// Where the frames lie: the voxel spacing (x, y, z), the slice's
/// position along z (for sorting a series), and the patient orientation
/// and position where given (finite).
#[allow(clippy::type_complexity)]
fn placement(obj: &DefaultDicomObject) -> ([f32; 3], f64, Option<[f64; 6]>, Option<[f64; 3]>) {
    let ps = opt(obj, tags::PIXEL_SPACING, |e| e.to_multi_float32().ok()).unwrap_or_default();
    let dz = opt(obj, tags::SPACING_BETWEEN_SLICES, |e| e.to_float32().ok())
        .or_else(|| opt(obj, tags::SLICE_THICKNESS, |e| e.to_float32().ok()))
        .unwrap_or(1.0);
    let position_z = opt(obj, tags::IMAGE_POSITION_PATIENT, |e| {
        e.to_multi_float64().ok().and_then(|v| v.get(2).copied())
    })
    .or_else(|| opt(obj, tags::INSTANCE_NUMBER, |e| e.to_int::<i64>().ok()).map(|v| v as f64))
    .unwrap_or(0.0);
    let multi = |tag| {
        opt(obj, tag, |e| e.to_multi_float64().ok()).filter(|v| v.iter().all(|x| x.is_finite()))
    };
    let iop = multi(tags::IMAGE_ORIENTATION_PATIENT).and_then(|v| <[f64; 6]>::try_from(v).ok());
    let ipp = multi(tags::IMAGE_POSITION_PATIENT).and_then(|v| <[f64; 3]>::try_from(v).ok());
    let good = |s: f32| if s.is_finite() && s > 0.0 { s } else { 1.0 };
    // PixelSpacing is (row spacing, column spacing): y then x.
    let spacing = [
        good(ps.get(1).copied().unwrap_or(1.0)),
        good(ps.first().copied().unwrap_or(1.0)),
        good(dz),
    ];
    (spacing, position_z, iop, ipp)
}

/// The row and column directions of an ImageOrientationPatient, and their
/// cross product (the slice normal), if they are usable.
fn frame(iop: [f64; 6]) -> Option<[DVec3; 3]> {
    let row = DVec3::new(iop[0], iop[1], iop[2]).try_normalize()?;
    let col = DVec3::new(iop[3], iop[4], iop[5]).try_normalize()?;
    let normal = row.cross(col).try_normalize()?;
    Some([row, col, normal])
}

/// Orientation of x (along a row), y (down a column) and z (`normal`).
fn orientation_of([row, col, normal]: [DVec3; 3]) -> std::result::Result<Orientation, Reason> {
    Orientation::from_axes([row.to_array(), col.to_array(), normal.to_array()])
        .map_err(|e| format!("DICOM ImageOrientationPatient: {e}"))
}

/// Whether a file carries the DICOM Part 10 preamble (`DICM` at byte 128).
fn is_dicom_file(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok()
        && &head[128..] == b"DICM"
}

/// Reads a multi-frame DICOM file, or a directory holding one series of
/// single-frame files (sorted by ImagePositionPatient z, else
/// InstanceNumber). In a directory, hidden files and files without the
/// DICOM preamble (a README, a thumbnail, a DICOMDIR's neighbours) are
/// skipped; a DICOM file that fails to read fails the series, naming it.
pub fn read_dicom(path: &Path) -> Result<ScalarVolume> {
    read_dicom_noted(path).map(|(v, _)| v)
}

/// [`read_dicom`], also returning notes on what was assumed or skipped (in
/// a directory, the files that are not DICOM), for the user to see.
pub fn read_dicom_noted(path: &Path) -> Result<(ScalarVolume, Vec<String>)> {
    if !path.is_dir() {
        let f = read_frames(path).map_err(at(path))?;
        let v = crate::volume([f.cols, f.rows, f.frames], f.spacing, f.data).map_err(at(path))?;
        let mut notes = Vec::new();
        let v = match f.iop.and_then(frame) {
            Some(axes) => {
                if f.frames > 1 {
                    notes.push(
                        "multi-frame DICOM: frames assumed stacked along the slice normal                          (row × column)"
                            .to_string(),
                    );
                }
                v.with_orientation(orientation_of(axes).map_err(at(path))?)
            }
            None => v,
        };
        return Ok((v, notes));
    }
    let mut slices = Vec::new();
    let mut skipped = Vec::new();
    let entries = std::fs::read_dir(path).map_err(|source| crate::Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    for e in entries {
        let p = e
            .map_err(|source| crate::Error::Io {
                path: path.to_path_buf(),
                source,
            })?
            .path();
        let hidden = p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        if hidden || !p.is_file() {
            continue;
        }
        if !is_dicom_file(&p) {
            skipped.push(
                p.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            );
            continue;
        }
        if slices.len() >= 65536 {
            return Err(at(path)("more than 65536 slices in the series".into()));
        }
        slices.push(read_frames(&p).map_err(at(&p))?);
    }
    let mut notes = Vec::new();
    if !skipped.is_empty() {
        skipped.sort();
        let shown: Vec<&str> = skipped.iter().take(5).map(String::as_str).collect();
        notes.push(format!(
            "skipped {} file{} without the DICOM preamble: {}{}",
            skipped.len(),
            if skipped.len() == 1 { "" } else { "s" },
            shown.join(", "),
            if skipped.len() > shown.len() {
                ", …"
            } else {
                ""
            }
        ));
    }
    let v = series(slices).map_err(at(path))?;
    Ok((v, notes))
}

/// Refuses slice positions (sorted, in mm along the slice normal) that a
/// volume of even spacing would misplace: two slices at one position (a
/// duplicate), or gaps that differ by more than 1% of the mean spacing
/// (0.005 mm at least, for positions written to a few decimals).
fn check_even(z: &[f64]) -> std::result::Result<(), Reason> {
    if z.len() < 2 {
        return Ok(());
    }
    let gaps: Vec<f64> = z.windows(2).map(|w| w[1] - w[0]).collect();
    let mean = (z[z.len() - 1] - z[0]) / gaps.len() as f64;
    let tolerance = (0.01 * mean).max(0.005);
    if let Some(i) = gaps.iter().position(|g| *g < tolerance.min(mean / 2.0)) {
        refuse!(
            "DICOM slices {} and {} (in position order) lie at the same position, {:.3} mm along \
             the slice normal: a duplicate slice; remove one",
            i + 1,
            i + 2,
            z[i]
        );
    }
    let (lo, hi) = gaps
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), g| {
            (a.min(*g), b.max(*g))
        });
    if hi - mean > tolerance || mean - lo > tolerance {
        let at = gaps
            .iter()
            .position(|g| (g - mean).abs() > tolerance)
            .unwrap_or(0);
        refuse!(
            "DICOM slices are unevenly spaced: gaps from {lo:.3} to {hi:.3} mm (the first off the \
             mean {mean:.3} mm between slices {} and {}); a volume needs even spacing: resample \
             the series or remove the extra slices",
            at + 1,
            at + 2
        );
    }
    Ok(())
}

fn series(mut slices: Vec<Frames>) -> std::result::Result<ScalarVolume, Reason> {
    if slices.is_empty() {
        refuse!("the directory holds no DICOM files");
    }
    // With one orientation and positions throughout, slices are ordered
    // by their position along the slice normal (and the spacing measured
    // there); otherwise by position z, else InstanceNumber.
    let axes = slices[0].iop.and_then(frame).filter(|_| {
        slices
            .iter()
            .all(|s| s.iop == slices[0].iop && s.ipp.is_some())
    });
    if let Some([_, _, normal]) = axes {
        for s in &mut slices {
            if let Some(p) = s.ipp {
                s.position_z = DVec3::from(p).dot(normal);
            }
        }
    }
    slices.sort_by(|a, b| a.position_z.total_cmp(&b.position_z));
    if slices.iter().all(|s| s.ipp.is_some()) {
        check_even(&slices.iter().map(|s| s.position_z).collect::<Vec<_>>())?;
    }
    let (rows, cols) = (slices[0].rows, slices[0].cols);
    if slices
        .iter()
        .any(|s| s.rows != rows || s.cols != cols || s.frames != 1)
    {
        refuse!("the series' slices differ in size or are multi-frame");
    }
    let dz = if slices.len() > 1 {
        let d = (slices[slices.len() - 1].position_z - slices[0].position_z)
            / (slices.len() - 1) as f64;
        if d.is_finite() && d > 0.0 {
            d as f32
        } else {
            slices[0].spacing[2]
        }
    } else {
        slices[0].spacing[2]
    };
    let spacing = [slices[0].spacing[0], slices[0].spacing[1], dz];
    let n = rows * cols * slices.len();
    if n as u64 > MAX_INPUT_VOXELS {
        refuse!("DICOM series of {n} voxels exceeds the limit of {MAX_INPUT_VOXELS}");
    }
    let mut all: Vec<f32> = Vec::with_capacity(n);
    let same_type_u8 = slices.iter().all(|s| matches!(s.data, ScalarData::U8(_)));
    for s in &slices {
        all.extend((0..s.data.len()).map(|i| s.data.get(i)));
    }
    let data = if same_type_u8 {
        ScalarData::U8(all.iter().map(|v| *v as u8).collect())
    } else {
        ScalarData::F32(all)
    };
    let v = crate::volume([cols, rows, slices.len()], spacing, data)?;
    Ok(match axes {
        Some(a) => v.with_orientation(orientation_of(a)?),
        None => v,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use dicom_core::{DataElement, PrimitiveValue, VR, dicom_value};
    use dicom_dictionary_std::uids;
    use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

    use super::*;

    fn write(path: &Path, rows: u16, cols: u16, frames: u32, z: f64, pixels: &[u16], ts: &str) {
        let mut obj = InMemDicomObject::new_empty();
        obj.put(DataElement::new(
            tags::ROWS,
            VR::US,
            PrimitiveValue::from(rows),
        ));
        obj.put(DataElement::new(
            tags::COLUMNS,
            VR::US,
            PrimitiveValue::from(cols),
        ));
        obj.put(DataElement::new(
            tags::NUMBER_OF_FRAMES,
            VR::IS,
            PrimitiveValue::from(frames.to_string()),
        ));
        obj.put(DataElement::new(
            tags::SAMPLES_PER_PIXEL,
            VR::US,
            PrimitiveValue::from(1u16),
        ));
        obj.put(DataElement::new(
            tags::BITS_ALLOCATED,
            VR::US,
            PrimitiveValue::from(16u16),
        ));
        obj.put(DataElement::new(
            tags::BITS_STORED,
            VR::US,
            PrimitiveValue::from(16u16),
        ));
        obj.put(DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(0u16),
        ));
        obj.put(DataElement::new(
            tags::PIXEL_SPACING,
            VR::DS,
            dicom_value!(Strs, ["0.5", "0.75"]),
        ));
        obj.put(DataElement::new(
            tags::SLICE_THICKNESS,
            VR::DS,
            PrimitiveValue::from("2"),
        ));
        obj.put(DataElement::new(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            dicom_value!(Strs, ["0".to_string(), "0".to_string(), z.to_string()]),
        ));
        obj.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::U16(pixels.iter().copied().collect()),
        ));
        let file = obj
            .with_meta(
                FileMetaTableBuilder::new()
                    .transfer_syntax(ts)
                    .media_storage_sop_class_uid("1.2.840.10008.5.1.4.1.1.4")
                    .media_storage_sop_instance_uid(format!("1.2.3.{}", (z * 10.0) as i64 + 1000)),
            )
            .unwrap();
        file.write_to_file(path).unwrap();
    }

    #[test]
    fn multi_frame_file_and_series_directory() {
        let dir = tempfile::tempdir().unwrap();
        let px: Vec<u16> = (0..24).map(|i| i * 1000).collect();
        let p = dir.path().join("mf.dcm");
        write(&p, 3, 2, 4, 0.0, &px, uids::EXPLICIT_VR_LITTLE_ENDIAN);
        let v = read_dicom(&p).unwrap();
        assert_eq!(v.dims(), [2, 3, 4]);
        assert_eq!(v.spacing(), [0.75, 0.5, 2.0]);
        assert_eq!(v.data(), &ScalarData::U16(px.clone()));
        // A series of single frames written out of order, sorted by z.
        let sd = dir.path().join("series");
        std::fs::create_dir(&sd).unwrap();
        for (k, z) in [(2usize, 10.0), (0, 4.0), (1, 7.0)] {
            write(
                &sd.join(format!("s{k}.dcm")),
                3,
                2,
                1,
                z,
                &px[k * 6..k * 6 + 6],
                uids::IMPLICIT_VR_LITTLE_ENDIAN,
            );
        }
        // One stray file (and a hidden one) in the folder does not fail the series.
        std::fs::write(sd.join("README.txt"), b"scanned on Tuesday").unwrap();
        std::fs::write(sd.join(".DS_Store"), [0u8; 200]).unwrap();
        let v = crate::read_any(&sd).unwrap();
        assert_eq!(v.dims(), [2, 3, 3]);
        assert_eq!(v.spacing()[2], 3.0);
        let want: Vec<f32> = px[..18].iter().map(|x| f32::from(*x)).collect();
        assert_eq!(v.data(), &ScalarData::F32(want));
        // Garbage and missing pixel data are errors.
        std::fs::write(dir.path().join("bad.dcm"), b"DICM? no").unwrap();
        assert!(read_dicom(&dir.path().join("bad.dcm")).is_err());
        write(&p, 3, 2, 9, 0.0, &px, uids::EXPLICIT_VR_LITTLE_ENDIAN);
        assert!(
            read_dicom(&p)
                .unwrap_err()
                .to_string()
                .contains("PixelData has")
        );
    }
}
