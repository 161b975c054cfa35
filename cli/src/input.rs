//! Reading scalar volumes: the built-in phantom, NIfTI, NRRD, raw.

use std::{
    fs,
    io::Read,
    path::{Path, PathBuf},
};

use anyhow::{Context, Result, anyhow, bail};
use crypt3d_render::{ScalarData, ScalarVolume};

/// Most voxels accepted from an input file (a 1024³ volume).
pub const MAX_INPUT_VOXELS: u64 = 1 << 30;

/// Scalar types the pipeline reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
    fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            Scalar::U16 | Scalar::I16 => 2,
            Scalar::F32 => 4,
        }
    }

    /// Parses a type name (`u8`, `u16`, `i16`, `f32`).
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "u8" | "uint8" => Scalar::U8,
            "u16" | "uint16" => Scalar::U16,
            "i16" | "int16" => Scalar::I16,
            "f32" | "float32" | "float" => Scalar::F32,
            other => bail!("unsupported voxel type {other:?}: use u8, u16, i16 or f32"),
        })
    }
}

fn voxel_count(dims: [usize; 3]) -> Result<usize> {
    let n = (dims[0] as u64)
        .checked_mul(dims[1] as u64)
        .and_then(|v| v.checked_mul(dims[2] as u64))
        .ok_or_else(|| anyhow!("volume dimensions overflow"))?;
    if dims.contains(&0) {
        bail!("a volume dimension is zero");
    }
    if n > MAX_INPUT_VOXELS {
        bail!("volume of {n} voxels exceeds the limit of {MAX_INPUT_VOXELS}");
    }
    Ok(n as usize)
}

/// Decodes `count` values of `ty` from `bytes` (exactly `count·size` long).
pub fn decode(bytes: &[u8], ty: Scalar, big_endian: bool, count: usize) -> Result<ScalarData> {
    let need = count
        .checked_mul(ty.size())
        .ok_or_else(|| anyhow!("volume size overflows"))?;
    if bytes.len() != need {
        bail!(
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
                bail!("f32 volume contains NaN or infinite values");
            }
            ScalarData::F32(v)
        }
    })
}

/// Raw volume description (flags or a `.json` sidecar).
#[derive(Debug, Clone, serde::Deserialize)]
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
}

/// Reads a raw volume with an explicit description.
pub fn read_raw(path: &Path, spec: &RawSpec) -> Result<ScalarVolume> {
    let ty = Scalar::parse(&spec.ty)?;
    let big = match spec.endian.as_deref() {
        None | Some("little") => false,
        Some("big") => true,
        Some(o) => bail!("endian must be little or big, not {o:?}"),
    };
    let n = voxel_count(spec.dims)?;
    let len = fs::metadata(path)
        .with_context(|| format!("input {} not found", path.display()))?
        .len();
    let need = spec.offset + (n * ty.size()) as u64;
    if len != need {
        bail!(
            "raw file {} has {len} bytes; {} {}x{}x{} after {} header bytes needs {need}",
            path.display(),
            spec.ty,
            spec.dims[0],
            spec.dims[1],
            spec.dims[2],
            spec.offset
        );
    }
    let bytes = fs::read(path)?;
    let data = decode(&bytes[spec.offset as usize..], ty, big, n)?;
    Ok(ScalarVolume::new(
        spec.dims,
        spec.spacing.unwrap_or([1.0; 3]),
        data,
    )?)
}

/// Reads a NIfTI-1 file (`.nii` or `.nii.gz`).
pub fn read_nifti(path: &Path) -> Result<ScalarVolume> {
    use nifti::{NiftiObject, NiftiType, NiftiVolume, ReaderOptions};
    let obj = ReaderOptions::new()
        .read_file(path)
        .map_err(|e| anyhow!("{} is not a readable NIfTI file: {e}", path.display()))?;
    let h = obj.header().clone();
    let rank = usize::from(h.dim[0]);
    if !(3..=4).contains(&rank) || (rank == 4 && h.dim[4] > 1) {
        bail!("NIfTI volume has {rank} dimensions; only 3D volumes are supported");
    }
    let dims = [
        usize::from(h.dim[1]),
        usize::from(h.dim[2]),
        usize::from(h.dim[3]),
    ];
    let n = voxel_count(dims)?;
    let spacing = [h.pixdim[1], h.pixdim[2], h.pixdim[3]]
        .map(|s| if s.is_finite() && s > 0.0 { s } else { 1.0 });
    let vol = obj.into_volume();
    let scaled = h.scl_slope != 0.0 && (h.scl_slope != 1.0 || h.scl_inter != 0.0);
    let ty = vol.data_type();
    let data = match ty {
        _ if scaled => ScalarData::F32(
            vol.into_nifti_typed_data::<f32>()
                .map_err(|e| anyhow!("NIfTI data: {e}"))?
                .into_iter()
                .map(|v| v * h.scl_slope + h.scl_inter)
                .collect(),
        ),
        NiftiType::Uint8 => ScalarData::U8(
            vol.into_nifti_typed_data()
                .map_err(|e| anyhow!("NIfTI data: {e}"))?,
        ),
        NiftiType::Uint16 => ScalarData::U16(
            vol.into_nifti_typed_data()
                .map_err(|e| anyhow!("NIfTI data: {e}"))?,
        ),
        NiftiType::Int16 => ScalarData::I16(
            vol.into_nifti_typed_data()
                .map_err(|e| anyhow!("NIfTI data: {e}"))?,
        ),
        NiftiType::Float32 => ScalarData::F32(
            vol.into_nifti_typed_data()
                .map_err(|e| anyhow!("NIfTI data: {e}"))?,
        ),
        other => bail!("unsupported NIfTI datatype {other:?}: use u8, u16, i16 or f32 volumes"),
    };
    if data.len() != n {
        bail!("NIfTI data has {} voxels, the header says {n}", data.len());
    }
    Ok(ScalarVolume::new(dims, spacing, data)?)
}

/// Reads an NRRD file: attached or detached data, raw or gzip encoding,
/// either endianness; types u8, u16, i16, f32.
pub fn read_nrrd(path: &Path) -> Result<ScalarVolume> {
    const MAX_HEADER: usize = 64 << 10;
    let bytes = fs::read(path).with_context(|| format!("input {} not found", path.display()))?;
    if !bytes.starts_with(b"NRRD000") {
        bail!("{} is not an NRRD file (no NRRD000x magic)", path.display());
    }
    // The header ends at the first empty line (or the end, for detached data).
    let mut end = None;
    let mut i = 0;
    while i < bytes.len().min(MAX_HEADER) {
        if bytes[i] == b'\n' {
            if bytes.get(i + 1) == Some(&b'\n') {
                end = Some((i + 1, i + 2));
                break;
            }
            if bytes.get(i + 1) == Some(&b'\r') && bytes.get(i + 2) == Some(&b'\n') {
                end = Some((i + 1, i + 3));
                break;
            }
        }
        i += 1;
    }
    let (hend, data_start) = match end {
        Some(e) => e,
        None if bytes.len() <= MAX_HEADER => (bytes.len(), bytes.len()),
        None => bail!("NRRD header longer than 64 KiB"),
    };
    let text =
        std::str::from_utf8(&bytes[..hend]).map_err(|_| anyhow!("NRRD header is not text"))?;
    let mut fields = std::collections::BTreeMap::new();
    for line in text.lines().skip(1) {
        let line = line.trim_end_matches('\r');
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        if let Some((k, v)) = line.split_once(": ") {
            fields.insert(k.trim().to_ascii_lowercase(), v.trim().to_string());
        } else if line.contains(":=") {
            continue; // key/value pairs: ignored
        } else {
            bail!("malformed NRRD header line {line:?}");
        }
    }
    let get = |k: &str| fields.get(k).map(String::as_str);
    let ty = match get("type").ok_or_else(|| anyhow!("NRRD header has no type"))? {
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Scalar::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            Scalar::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Scalar::U16,
        "float" => Scalar::F32,
        other => bail!("unsupported NRRD type {other:?}: use u8, u16, i16 or f32 volumes"),
    };
    if get("dimension") != Some("3") {
        bail!("only 3-dimensional NRRD volumes are supported");
    }
    let sizes: Vec<usize> = get("sizes")
        .ok_or_else(|| anyhow!("NRRD header has no sizes"))?
        .split_whitespace()
        .map(|s| s.parse().map_err(|_| anyhow!("bad NRRD size {s:?}")))
        .collect::<Result<_>>()?;
    let [a, b, c] = sizes[..] else {
        bail!("NRRD sizes must have three numbers")
    };
    let dims = [a, b, c];
    let n = voxel_count(dims)?;
    let big = match get("endian") {
        Some("big") => true,
        Some("little") | None => false,
        Some(o) => bail!("unknown NRRD endian {o:?}"),
    };
    let spacing = if let Some(s) = get("spacings") {
        let v: Vec<f32> = s
            .split_whitespace()
            .map(|x| x.parse().unwrap_or(1.0))
            .collect();
        [
            v.first().copied().unwrap_or(1.0),
            v.get(1).copied().unwrap_or(1.0),
            v.get(2).copied().unwrap_or(1.0),
        ]
    } else if let Some(d) = get("space directions") {
        let vecs: Vec<f32> = d
            .split(')')
            .filter(|s| s.contains('('))
            .map(|s| {
                let comps: Vec<f32> = s
                    .trim()
                    .trim_start_matches('(')
                    .split(',')
                    .filter_map(|x| x.trim().parse().ok())
                    .collect();
                comps.iter().map(|x| x * x).sum::<f32>().sqrt()
            })
            .collect();
        [0, 1, 2].map(|i| vecs.get(i).copied().filter(|x| *x > 0.0).unwrap_or(1.0))
    } else {
        [1.0; 3]
    };
    let spacing = spacing.map(|s| if s.is_finite() && s > 0.0 { s } else { 1.0 });
    let raw_len = n * ty.size();
    let payload: Vec<u8> = match get("data file").or_else(|| get("datafile")) {
        Some(f) => {
            let p = detached_path(path, f)?;
            fs::read(&p).with_context(|| format!("NRRD data file {} not found", p.display()))?
        }
        None => bytes[data_start..].to_vec(),
    };
    let skip: usize = get("byte skip")
        .map(|s| s.parse().unwrap_or(0))
        .unwrap_or(0);
    let data = match get("encoding") {
        Some("raw") => payload
            .get(skip..)
            .ok_or_else(|| anyhow!("NRRD byte skip beyond the data"))?
            .to_vec(),
        Some("gzip") | Some("gz") => {
            let mut out = Vec::with_capacity(raw_len);
            flate2::read::GzDecoder::new(&payload[..])
                .take(raw_len as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| anyhow!("NRRD gzip data is corrupt: {e}"))?;
            out
        }
        Some(o) => bail!("unsupported NRRD encoding {o:?}: use raw or gzip"),
        None => bail!("NRRD header has no encoding"),
    };
    let data = decode(&data, ty, big, n)?;
    Ok(ScalarVolume::new(dims, spacing, data)?)
}

fn detached_path(header: &Path, f: &str) -> Result<PathBuf> {
    if f.contains('%') || f.starts_with("LIST") {
        bail!("NRRD data file lists and patterns are not supported");
    }
    let p = Path::new(f);
    Ok(if p.is_absolute() {
        p.to_path_buf()
    } else {
        header.parent().unwrap_or(Path::new(".")).join(p)
    })
}

/// Reads any supported input by its extension: `.nii`, `.nii.gz`, `.nrrd`,
/// `.nhdr`, `.dcm` or a DICOM series directory, or a raw file with a `FILE.json` sidecar (`RawSpec`).
pub fn read_any(path: &Path) -> Result<ScalarVolume> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if path.is_dir() || name.ends_with(".dcm") || name.ends_with(".dicom") {
        crate::dicom::read_dicom(path)
    } else if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        read_nifti(path)
    } else if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        read_nrrd(path)
    } else {
        let sidecar = PathBuf::from(format!("{}.json", path.display()));
        if sidecar.exists() {
            let text = fs::read_to_string(&sidecar)?;
            let spec: RawSpec = serde_json::from_str(&text)
                .with_context(|| format!("raw sidecar {} is malformed", sidecar.display()))?;
            read_raw(path, &spec)
        } else {
            bail!(
                "unsupported input {}: use .nii, .nii.gz, .nrrd, .nhdr, .dcm (or a DICOM series directory), \
                 or a raw file with a {} sidecar \
                 ({{\"dims\": [x, y, z], \"type\": \"u8\", \"endian\": \"little\", \"spacing\": [1, 1, 1], \"offset\": 0}})",
                path.display(),
                sidecar.display()
            )
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::io::Write;

    use super::*;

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
            "NRRD0004\ntype: short\ndimension: 3\nsizes: 99999 99999 99999\nencoding: raw\n\n"
                .into(),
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

    /// The real volumes of SPEC §6, when `scripts/fetch-data.sh` has fetched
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
}
