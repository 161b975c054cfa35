//! The readers on handcrafted files: what each accepts, and the refusals
//! of hostile or inconsistent inputs, each named for the defect it shows.
#![allow(clippy::unwrap_used)]

use std::{fs, io::Write, path::Path};

use crypt3d_readers::{RawSpec, nifti_from_bytes, raw_from_bytes, read_any, read_nrrd};
use crypt3d_render::{ScalarData, ScalarVolume};

fn values() -> Vec<i16> {
    (0..24).map(|i| i * 100 - 1000).collect()
}

fn nrrd_header(extra: &str) -> String {
    format!(
        "NRRD0004\n# comment\ntype: short\ndimension: 3\nsizes: 2 3 4\nspacings: 0.5 1 2\n{extra}"
    )
}

fn le(v: &[i16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn check(vol: &ScalarVolume) {
    assert_eq!(vol.dims(), [2, 3, 4]);
    assert_eq!(vol.spacing(), [0.5, 1.0, 2.0]);
    assert_eq!(vol.data(), &ScalarData::I16(values()));
}

#[test]
fn nrrd_attached_raw_gzip_both_endians_and_detached() {
    let dir = tempfile::tempdir().unwrap();
    // Attached, raw, little endian.
    let p = dir.path().join("a.nrrd");
    let mut b = nrrd_header("encoding: raw\nendian: little\n\n").into_bytes();
    b.extend(le(&values()));
    fs::write(&p, &b).unwrap();
    check(&read_nrrd(&p).unwrap());
    // Attached, gzip, big endian.
    let p = dir.path().join("b.nrrd");
    let mut b = nrrd_header("encoding: gzip\nendian: big\n\n").into_bytes();
    let be: Vec<u8> = values().iter().flat_map(|x| x.to_be_bytes()).collect();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&be).unwrap();
    b.extend(gz.finish().unwrap());
    fs::write(&p, &b).unwrap();
    check(&read_nrrd(&p).unwrap());
    // Detached header with a relative data file.
    fs::write(dir.path().join("c.raw"), le(&values())).unwrap();
    let p = dir.path().join("c.nhdr");
    fs::write(
        &p,
        nrrd_header("encoding: raw\nendian: little\ndata file: c.raw\n"),
    )
    .unwrap();
    check(&read_any(&p).unwrap());
}

#[test]
fn hostile_nrrd_headers_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("h.nrrd");
    for (i, text) in [
        "NOTNRRD\n\n".to_string(),
        "NRRD0004\ntype: double\ndimension: 3\nsizes: 2 3 4\nencoding: raw\n\n".into(),
        "NRRD0004\ntype: short\ndimension: 2\nsizes: 2 3\nencoding: raw\n\n".into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 99999 99999 99999\nencoding: raw\n\n".into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nencoding: raw\n\nshort".into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 x\nencoding: raw\n\n".into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nencoding: bzip2\n\n".into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nencoding: gzip\n\nnot gzip at all"
            .into(),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nencoding: raw\ndata file: LIST\n"
            .into(),
        "NRRD0004\ngarbage line\n\n".into(),
        format!("NRRD0004\n{}", "# x\n".repeat(20000)),
    ]
    .iter()
    .enumerate()
    {
        fs::write(&p, text).unwrap();
        assert!(read_nrrd(&p).is_err(), "case {i} accepted");
    }
}

/// A minimal NIfTI-1 single file: 348-byte header, 4 extension bytes, data.
fn nifti(datatype: i16, bitpix: i16, dims: [u16; 3], data: &[u8]) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let dim = [3u16, dims[0], dims[1], dims[2], 1, 1, 1, 1];
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    let pixdim = [1.0f32, 1.5, 1.0, 3.0, 0.0, 0.0, 0.0, 0.0];
    for (i, p) in pixdim.iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes()); // scl_slope
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend_from_slice(data);
    h
}

#[test]
fn nifti_u8_and_i16_and_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.nii");
    let data: Vec<u8> = (0..24).collect();
    fs::write(&p, nifti(2, 8, [2, 3, 4], &data)).unwrap();
    let v = read_any(&p).unwrap();
    assert_eq!(v.dims(), [2, 3, 4]);
    assert_eq!(v.spacing(), [1.5, 1.0, 3.0]);
    assert_eq!(v.data(), &ScalarData::U8(data.clone()));
    // gzip-compressed .nii.gz
    let pz = dir.path().join("v.nii.gz");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&nifti(4, 16, [2, 3, 4], &le(&values())))
        .unwrap();
    fs::write(&pz, gz.finish().unwrap()).unwrap();
    assert_eq!(read_any(&pz).unwrap().data(), &ScalarData::I16(values()));
    // Unsupported datatype (float64), truncated data, garbage.
    fs::write(&p, nifti(64, 64, [2, 3, 4], &[0u8; 192])).unwrap();
    assert!(
        read_any(&p)
            .unwrap_err()
            .to_string()
            .contains("unsupported NIfTI datatype")
    );
    fs::write(&p, nifti(2, 8, [2, 3, 4], &data[..10])).unwrap();
    assert!(read_any(&p).is_err());
    fs::write(&p, b"garbage").unwrap();
    assert!(read_any(&p).is_err());
    fs::write(&p, nifti(2, 8, [60000, 60000, 60000], &data)).unwrap();
    assert!(read_any(&p).is_err());
}

#[test]
fn raw_with_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.raw");
    let mut bytes = vec![9u8; 62];
    let be: Vec<u8> = values().iter().flat_map(|x| x.to_be_bytes()).collect();
    bytes.extend(&be);
    fs::write(&p, &bytes).unwrap();
    fs::write(
        dir.path().join("v.raw.json"),
        r#"{"dims": [2, 3, 4], "type": "i16", "endian": "big", "spacing": [0.5, 1, 2], "offset": 62}"#,
    )
    .unwrap();
    check(&read_any(&p).unwrap());
    fs::write(
        dir.path().join("v.raw.json"),
        r#"{"dims": [2, 3, 5], "type": "i16"}"#,
    )
    .unwrap();
    assert!(read_any(&p).unwrap_err().to_string().contains("needs"));
    fs::write(
        dir.path().join("v.raw.json"),
        r#"{"dims": [2, 3, 4], "type": "f64"}"#,
    )
    .unwrap();
    assert!(
        read_any(&p)
            .unwrap_err()
            .to_string()
            .contains("unsupported voxel type")
    );
    fs::remove_file(dir.path().join("v.raw.json")).unwrap();
    assert!(
        read_any(&p)
            .unwrap_err()
            .to_string()
            .contains("unsupported input")
    );
}

/// The real MRI volumes (Debian packages), when `scripts/fetch-data.sh` has fetched
/// them; skipped with a message otherwise.
#[test]
fn real_mri_volumes_if_present() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
    let cases: [(&str, [usize; 3]); 3] = [
        ("mricron/ch2.nii.gz", [181, 217, 181]),
        ("mricron/ch2bet.nii.gz", [181, 217, 181]),
        ("brainsmall.den", [128, 128, 84]),
    ];
    for (rel, dims) in cases {
        let p = root.join(rel);
        if !p.exists() {
            eprintln!("skipping {rel}: not present (run scripts/fetch-data.sh)");
            continue;
        }
        let v = read_any(&p).unwrap();
        assert_eq!(v.dims(), dims, "{rel}");
        let (lo, hi) = v.value_range();
        assert!(hi > lo, "{rel} is not constant");
    }
}

#[test]
fn raw_sidecar_offset_overflow_is_an_error_not_a_panic() {
    let spec = RawSpec {
        dims: [2, 2, 2],
        ty: "u16".into(),
        endian: None,
        spacing: None,
        offset: u64::MAX - 3,
        orientation: None,
    };
    let err = raw_from_bytes(&[0u8; 16], &spec).unwrap_err();
    assert!(err.contains("overflow"), "{err}");
    let bad_spacing = RawSpec {
        offset: 0,
        spacing: Some([1.0, f32::NAN, 1.0]),
        ..spec
    };
    assert!(
        raw_from_bytes(&[0u8; 16], &bad_spacing)
            .unwrap_err()
            .contains("spacing")
    );
}

#[test]
fn nifti_data_is_read_from_vox_offset() {
    // 352-byte header, 48 bytes of extension, data at 400.
    let data: Vec<u8> = (0..24).collect();
    let mut f = nifti(2, 8, [2, 3, 4], &[0u8; 48]);
    f[108..112].copy_from_slice(&400f32.to_le_bytes());
    f.extend_from_slice(&data);
    let v = nifti_from_bytes(&f).unwrap();
    assert_eq!(v.data(), &ScalarData::U8(data));
    // A vox_offset inside the header, past the end, or fractional is refused.
    for off in [100f32, 10_000.0, 352.5, f32::NAN] {
        f[108..112].copy_from_slice(&off.to_le_bytes());
        let err = nifti_from_bytes(&f).unwrap_err();
        assert!(err.contains("vox_offset"), "{off}: {err}");
    }
}

#[test]
fn nifti_trailing_bytes_and_bad_pixdim_are_refused() {
    let data: Vec<u8> = (0..24).collect();
    let mut f = nifti(2, 8, [2, 3, 4], &data);
    f.push(0);
    assert!(nifti_from_bytes(&f).unwrap_err().contains("trailing"));
    for bad in [f32::NAN, -1.5, 0.0, f32::INFINITY] {
        let mut f = nifti(2, 8, [2, 3, 4], &data);
        f[80..84].copy_from_slice(&bad.to_le_bytes()); // pixdim[1]
        let err = nifti_from_bytes(&f).unwrap_err();
        assert!(err.contains("pixdim[1]"), "{bad}: {err}");
    }
    // bitpix disagreeing with the datatype.
    let mut f = nifti(2, 8, [2, 3, 4], &data);
    f[72..74].copy_from_slice(&16i16.to_le_bytes());
    assert!(nifti_from_bytes(&f).unwrap_err().contains("bitpix"));
}

#[test]
fn nrrd_bad_values_are_refused_not_defaulted() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("h.nrrd");
    for (field, needle) in [
        ("spacings: 0.5 x 2\n", "spacings"),
        ("spacings: 0.5 -1 2\n", "spacing"),
        ("spacings: 0.5 1\n", "three"),
        ("byte skip: lots\n", "byte skip"),
        ("byte skip: -1\n", "byte skip"),
        (
            "space directions: (1,0,0) (0,x,0) (0,0,1)\n",
            "space direction",
        ),
        ("line skip: 2\n", "line skip"),
        ("type: short\n", "twice"),
    ] {
        let mut b = format!(
            "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nendian: little\nencoding: raw\n{field}\n"
        )
        .into_bytes();
        b.extend(le(&values()));
        fs::write(&p, &b).unwrap();
        let err = read_nrrd(&p).unwrap_err().to_string();
        assert!(err.contains(needle), "{field:?}: {err}");
    }
}

#[test]
fn nrrd_detached_data_file_must_stay_below_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let inner = dir.path().join("inner");
    fs::create_dir(&inner).unwrap();
    let secret = dir.path().join("secret.raw");
    fs::write(&secret, le(&values())).unwrap();
    let p = inner.join("h.nhdr");
    for f in [
        secret.display().to_string(),
        "../secret.raw".into(),
        "a/../../secret.raw".into(),
    ] {
        fs::write(
            &p,
            nrrd_header(&format!("encoding: raw\nendian: little\ndata file: {f}\n")),
        )
        .unwrap();
        let err = read_nrrd(&p).unwrap_err().to_string();
        assert!(err.contains("relative path below"), "{f}: {err}");
    }
    // A file below the header's directory is read.
    fs::create_dir(inner.join("data")).unwrap();
    fs::write(inner.join("data/v.raw"), le(&values())).unwrap();
    fs::write(
        &p,
        nrrd_header("encoding: raw\nendian: little\ndata file: data/v.raw\n"),
    )
    .unwrap();
    check(&read_nrrd(&p).unwrap());
    // Nor through a link: to a file outside, or a directory outside on
    // the way (the check is on the resolved path).
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&secret, inner.join("link.raw")).unwrap();
        std::os::unix::fs::symlink(dir.path(), inner.join("up")).unwrap();
        for f in ["link.raw", "up/secret.raw"] {
            fs::write(
                &p,
                nrrd_header(&format!("encoding: raw\nendian: little\ndata file: {f}\n")),
            )
            .unwrap();
            let err = read_nrrd(&p).unwrap_err().to_string();
            assert!(err.contains("outside the header's directory"), "{f}: {err}");
        }
        // A link that stays inside is followed.
        std::os::unix::fs::symlink(inner.join("data/v.raw"), inner.join("inside.raw")).unwrap();
        fs::write(
            &p,
            nrrd_header("encoding: raw\nendian: little\ndata file: inside.raw\n"),
        )
        .unwrap();
        check(&read_nrrd(&p).unwrap());
    }
}

/// A small `.nii.gz` that would expand far past what its header describes
/// is refused having decompressed only what the header justifies (one
/// byte more than the file it describes, as the refusal's count shows),
/// and a header describing more than the reader takes is refused at once.
#[test]
fn a_nii_gz_is_decompressed_no_further_than_its_header_says() {
    let dir = tempfile::tempdir().unwrap();
    let pz = dir.path().join("bomb.nii.gz");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    gz.write_all(&nifti(2, 8, [2, 3, 4], &[7u8; 24])).unwrap();
    // 64 MiB of trailing zeros, some 64 KiB compressed.
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..64 {
        gz.write_all(&zeros).unwrap();
    }
    let bytes = gz.finish().unwrap();
    assert!(bytes.len() < 1 << 20);
    fs::write(&pz, bytes).unwrap();
    let err = read_any(&pz).unwrap_err().to_string();
    assert!(
        err.contains("has 25 bytes after vox_offset 352") && err.contains("trailing"),
        "{err}"
    );
    // A header of 30000³ u16 voxels (54 TB): refused before its data.
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    gz.write_all(&nifti(512, 16, [30000, 30000, 30000], &[0u8; 64]))
        .unwrap();
    fs::write(&pz, gz.finish().unwrap()).unwrap();
    let err = read_any(&pz).unwrap_err().to_string();
    assert!(err.contains("describes a file of"), "{err}");
}
