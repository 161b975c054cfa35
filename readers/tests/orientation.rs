//! Orientation from each input format: a volume stored in a scrambled
//! index order, with a header that says so, shows a marker placed at the
//! patient's left-anterior-superior where each named view must show it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crypt3d_readers::read_any;
use crypt3d_render::{
    Camera, ControlPoint, NamedView, Orientation, Projection, RenderOptions, ScalarVolume,
    TransferFunction, View, classify, render_float,
};
use dicom_core::{DataElement, PrimitiveValue, VR, dicom_value};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

/// Storage dimensions of every test volume (all different, so a transposed
/// reader fails loudly).
const DIMS: [usize; 3] = [14, 18, 22];
/// Spacing per storage axis (anisotropic).
const SPACING: [f64; 3] = [1.5, 1.0, 0.75];

/// The LPS unit direction of each storage axis, from a code like `PIR`.
fn axes(code: &str) -> [[f64; 3]; 3] {
    Orientation::from_code(code).unwrap().axes()
}

/// u8 voxels, x fastest: 250 inside a ball at the patient's
/// left-anterior-superior (normalised `(+0.45, −0.45, +0.45)`), 0 elsewhere.
fn marker_voxels(code: &str) -> Vec<u8> {
    let a = axes(code);
    let mut out = Vec::new();
    for k in 0..DIMS[2] {
        for j in 0..DIMS[1] {
            for i in 0..DIMS[0] {
                let idx = [i, j, k];
                // Normalised position along each storage axis, in [-1, 1].
                let u: Vec<f64> = (0..3)
                    .map(|s| 2.0 * idx[s] as f64 / (DIMS[s] - 1) as f64 - 1.0)
                    .collect();
                // In patient space (normalised per patient axis).
                let mut p = [0.0; 3];
                for s in 0..3 {
                    for (c, pc) in p.iter_mut().enumerate() {
                        *pc += a[s][c] * u[s];
                    }
                }
                let d2: f64 = p
                    .iter()
                    .zip([0.45, -0.45, 0.45])
                    .map(|(x, c)| (x - c) * (x - c))
                    .sum();
                out.push(if d2 < 0.35 * 0.35 { 250 } else { 0 });
            }
        }
    }
    out
}

/// Where the marker's centroid falls in each named view: (right half, top half).
fn quadrants(v: &ScalarVolume) -> Vec<(NamedView, bool, bool)> {
    let tf = TransferFunction::new(
        0.0,
        255.0,
        vec![
            ControlPoint {
                x: 0.5,
                rgba: [0.0; 4],
            },
            ControlPoint {
                x: 0.9,
                rgba: [1.0; 4],
            },
        ],
    )
    .unwrap();
    let c = classify(v, &tf, None).unwrap();
    assert!(
        c.opacity_counts().visible > 0,
        "the marker is not in the volume"
    );
    let extent = [0, 1, 2].map(|a| (c.dims[a] as f64 - 1.0) * f64::from(c.spacing[a]));
    let diag = extent.iter().map(|e| e * e).sum::<f64>().sqrt();
    NamedView::ALL
        .into_iter()
        .map(|nv| {
            let view = View {
                camera: Camera::facing(
                    nv,
                    extent,
                    0.0,
                    0.0,
                    2.0,
                    Projection::Orthographic { height: diag * 1.1 },
                ),
                width: 40,
                height: 40,
                step: 0.5,
            };
            let img = render_float(&c, &view, &RenderOptions::default()).unwrap();
            let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
            for (i, p) in img.pixels.iter().enumerate() {
                let w = f64::from(p[3]);
                sx += w * (i % 40) as f64;
                sy += w * (i / 40) as f64;
                sw += w;
            }
            assert!(sw > 0.0, "{nv:?}: the marker is not in the image");
            (nv, sx / sw > 19.5, sy / sw < 19.5)
        })
        .collect()
}

/// Where a marker at the patient's left-anterior-superior must appear.
fn expected() -> Vec<(NamedView, bool, bool)> {
    use NamedView::*;
    vec![
        (Anterior, true, true),   // the patient's left on the image's right
        (Posterior, false, true), // seen from behind: left on the left
        (Left, false, true),      // anterior on the image's left
        (Right, true, true),      // anterior on the image's right
        (Superior, false, true),  // anterior up, the patient's left on the left
        (Inferior, true, true),   // anterior up, the patient's left on the right
    ]
}

fn check(v: &ScalarVolume, code: &str) {
    assert_eq!(v.dims(), DIMS, "{code}");
    let o = v.orientation().expect("the reader found no orientation");
    assert_eq!(o.code(), code);
    for (a, s) in v.spacing().iter().zip(SPACING) {
        assert!((f64::from(*a) - s).abs() < 1e-5, "{code}: spacing");
    }
    assert_eq!(quadrants(v), expected(), "{code}");
}

/// The NIfTI-1 header bytes with an sform or a qform.
fn nifti(sform: Option<[[f32; 4]; 3]>, qform: Option<([f32; 3], f32)>, data: &[u8]) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let dim = [
        3u16,
        DIMS[0] as u16,
        DIMS[1] as u16,
        DIMS[2] as u16,
        1,
        1,
        1,
        1,
    ];
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes()); // uint8
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    let qfac = qform.map_or(1.0, |q| q.1);
    let pixdim = [
        qfac,
        SPACING[0] as f32,
        SPACING[1] as f32,
        SPACING[2] as f32,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (i, p) in pixdim.iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes());
    if let Some((bcd, _)) = qform {
        h[252..254].copy_from_slice(&1i16.to_le_bytes());
        for (i, q) in bcd.iter().enumerate() {
            h[256 + 4 * i..260 + 4 * i].copy_from_slice(&q.to_le_bytes());
        }
    }
    if let Some(rows) = sform {
        h[254..256].copy_from_slice(&1i16.to_le_bytes());
        for (r, row) in rows.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let o = 280 + 16 * r + 4 * c;
                h[o..o + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
    }
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend_from_slice(data);
    h
}

#[test]
fn nifti_sform_in_ras() {
    let dir = tempfile::tempdir().unwrap();
    let code = "SRA"; // x → superior, y → right, z → anterior
    let a = axes(code);
    // srow: RAS coordinates of each index axis, times its spacing.
    let mut rows = [[0f32; 4]; 3];
    for (s, axis) in a.iter().enumerate() {
        let ras = [-axis[0], -axis[1], axis[2]];
        for r in 0..3 {
            rows[r][s] = (ras[r] * SPACING[s]) as f32;
        }
    }
    let p = dir.path().join("v.nii");
    std::fs::write(&p, nifti(Some(rows), None, &marker_voxels(code))).unwrap();
    check(&read_any(&p).unwrap(), code);
}

#[test]
fn nifti_qform_rotation_with_negative_qfac() {
    let dir = tempfile::tempdir().unwrap();
    // 90° about RAS z: x → anterior, y → left; qfac −1 flips z → inferior.
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let p = dir.path().join("v.nii");
    let code = "ALI";
    std::fs::write(
        &p,
        nifti(None, Some(([0.0, 0.0, h], -1.0)), &marker_voxels(code)),
    )
    .unwrap();
    check(&read_any(&p).unwrap(), code);
}

#[test]
fn nrrd_space_directions_in_ras_and_lps() {
    let dir = tempfile::tempdir().unwrap();
    for (space, code, flip) in [
        ("right-anterior-superior", "IPR", [-1.0, -1.0, 1.0]),
        ("LPS", "RSA", [1.0, 1.0, 1.0]),
    ] {
        let a = axes(code);
        let dirs: Vec<String> = (0..3)
            .map(|s| {
                let v: Vec<String> = (0..3)
                    .map(|c| format!("{}", a[s][c] * flip[c] * SPACING[s]))
                    .collect();
                format!("({})", v.join(","))
            })
            .collect();
        let mut bytes = format!(
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: {} {} {}\nspace: {space}\n\
             space directions: {}\nencoding: raw\n\n",
            DIMS[0],
            DIMS[1],
            DIMS[2],
            dirs.join(" ")
        )
        .into_bytes();
        bytes.extend(marker_voxels(code));
        let p = dir.path().join(format!("v-{code}.nrrd"));
        std::fs::write(&p, bytes).unwrap();
        check(&read_any(&p).unwrap(), code);
    }
}

#[test]
fn raw_sidecar_orientation_code() {
    let dir = tempfile::tempdir().unwrap();
    let code = "PIR";
    let p = dir.path().join("v.raw");
    std::fs::write(&p, marker_voxels(code)).unwrap();
    std::fs::write(
        dir.path().join("v.raw.json"),
        format!(
            "{{\"dims\": [{}, {}, {}], \"type\": \"u8\", \"spacing\": [{}, {}, {}], \
             \"orientation\": \"{code}\"}}",
            DIMS[0], DIMS[1], DIMS[2], SPACING[0], SPACING[1], SPACING[2]
        ),
    )
    .unwrap();
    check(&read_any(&p).unwrap(), code);
}

fn dicom_slice(path: &Path, iop: [f64; 6], ipp: [f64; 3], pixels: &[u8], n: usize) {
    let mut obj = InMemDicomObject::new_empty();
    let us = |v: u16| PrimitiveValue::from(v);
    obj.put(DataElement::new(tags::ROWS, VR::US, us(DIMS[1] as u16)));
    obj.put(DataElement::new(tags::COLUMNS, VR::US, us(DIMS[0] as u16)));
    obj.put(DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, us(1)));
    obj.put(DataElement::new(tags::BITS_ALLOCATED, VR::US, us(8)));
    obj.put(DataElement::new(tags::BITS_STORED, VR::US, us(8)));
    obj.put(DataElement::new(tags::PIXEL_REPRESENTATION, VR::US, us(0)));
    // Row spacing (between rows: y) first, then column spacing (x).
    obj.put(DataElement::new(
        tags::PIXEL_SPACING,
        VR::DS,
        dicom_value!(Strs, [SPACING[1].to_string(), SPACING[0].to_string()]),
    ));
    obj.put(DataElement::new(
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        PrimitiveValue::Strs(iop.iter().map(|v| v.to_string()).collect()),
    ));
    obj.put(DataElement::new(
        tags::IMAGE_POSITION_PATIENT,
        VR::DS,
        PrimitiveValue::Strs(ipp.iter().map(|v| v.to_string()).collect()),
    ));
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        PrimitiveValue::U8(pixels.iter().copied().collect()),
    ));
    obj.with_meta(
        FileMetaTableBuilder::new()
            .transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN)
            .media_storage_sop_class_uid("1.2.840.10008.5.1.4.1.1.2")
            .media_storage_sop_instance_uid(format!("1.2.3.{}", 1000 + n)),
    )
    .unwrap()
    .write_to_file(path)
    .unwrap();
}

#[test]
fn dicom_series_image_orientation_and_positions() {
    let dir = tempfile::tempdir().unwrap();
    // A sagittal series: rows run posterior, columns inferior, so the
    // slice normal (row × column) points right.
    let code = "PIR";
    let a = axes(code);
    let iop = [a[0][0], a[0][1], a[0][2], a[1][0], a[1][1], a[1][2]];
    let voxels = marker_voxels(code);
    let plane = DIMS[0] * DIMS[1];
    // Written in a shuffled order, with file names that sort wrongly too.
    let mut order: Vec<usize> = (0..DIMS[2]).collect();
    order.reverse();
    order.swap(0, 7);
    for (n, k) in order.into_iter().enumerate() {
        let ipp = [0, 1, 2].map(|c| 10.0 + a[2][c] * SPACING[2] * k as f64);
        dicom_slice(
            &dir.path().join(format!("IM{n:03}")),
            iop,
            ipp,
            &voxels[k * plane..(k + 1) * plane],
            n,
        );
    }
    std::fs::write(dir.path().join("notes.txt"), b"not an image").unwrap();
    let (v, notes) = crypt3d_readers::read_any_noted(dir.path()).unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.contains("skipped 1 file") && n.contains("notes.txt")),
        "{notes:?}"
    );
    check(&v, code);
}

#[test]
fn inputs_without_orientation_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.raw");
    std::fs::write(&p, marker_voxels("LPS")).unwrap();
    std::fs::write(
        dir.path().join("v.raw.json"),
        format!(
            "{{\"dims\": [{}, {}, {}], \"type\": \"u8\", \"spacing\": [{}, {}, {}]}}",
            DIMS[0], DIMS[1], DIMS[2], SPACING[0], SPACING[1], SPACING[2]
        ),
    )
    .unwrap();
    let (v, notes) = crypt3d_readers::read_any_noted(&p).unwrap();
    assert_eq!(v.orientation(), None);
    assert!(notes.iter().any(|n| n.contains("no patient orientation")));
    // The identity it is then rendered with is the LPS storage it has.
    let v = v.with_orientation(Orientation::IDENTITY);
    assert_eq!(quadrants(&v), expected());
}

/// A series with two slices at one position, or with a missing slice
/// (uneven gaps), is refused in words; evenly spaced positions are read.
#[test]
fn dicom_duplicate_or_uneven_slice_positions_are_refused() {
    let a = axes("LPS");
    let iop = [a[0][0], a[0][1], a[0][2], a[1][0], a[1][1], a[1][2]];
    let plane = DIMS[0] * DIMS[1];
    let voxels = marker_voxels("LPS");
    let series = |zs: &[f64]| {
        let dir = tempfile::tempdir().unwrap();
        for (n, z) in zs.iter().enumerate() {
            let k = n.min(DIMS[2] - 1);
            dicom_slice(
                &dir.path().join(format!("IM{n:03}")),
                iop,
                [5.0, 5.0, *z],
                &voxels[k * plane..(k + 1) * plane],
                n,
            );
        }
        read_any(dir.path()).map(|v| v.dims())
    };
    let even: Vec<f64> = (0..DIMS[2]).map(|k| 2.5 * k as f64).collect();
    assert_eq!(series(&even).unwrap()[2], DIMS[2]);
    let mut dup = even.clone();
    dup[3] = dup[2];
    let err = series(&dup).unwrap_err().to_string();
    assert!(
        err.contains("same position") && err.contains("duplicate"),
        "{err}"
    );
    let mut gap = even.clone();
    for z in &mut gap[4..] {
        *z += 2.5;
    }
    let err = series(&gap).unwrap_err().to_string();
    assert!(err.contains("unevenly spaced"), "{err}");
}
