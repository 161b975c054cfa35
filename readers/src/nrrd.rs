//! NRRD (`.nrrd` attached, `.nhdr` detached): raw or gzip encoding, either
//! endianness, u8/u16/i16/f32.

use std::{
    collections::BTreeMap,
    path::{Component, Path},
};

use crypt3d_render::{Orientation, ScalarVolume};

use crate::{
    Reason, Result, Scalar, at, decode, gunzip, read_file, refuse, spacing_value, volume,
    voxel_count,
};

/// Longest header accepted.
const MAX_HEADER: usize = 64 << 10;

/// Decodes an NRRD file with attached data from its bytes (a detached
/// `data file` is refused: it needs [`read_nrrd`] and the header's path).
pub fn nrrd_from_bytes(bytes: &[u8]) -> std::result::Result<ScalarVolume, Reason> {
    parse(bytes, |_| {
        Err("a detached NRRD data file needs the header's path".into())
    })
}

/// Reads an NRRD file. A detached `data file` must be a relative path
/// below the header's directory (no absolute path, no `..`): an untrusted
/// header must not make the outsourcer encrypt any file it can read.
pub fn read_nrrd(path: &Path) -> Result<ScalarVolume> {
    let bytes = read_file(path)?;
    let mut detached_err = None;
    let r = parse(&bytes, |f| {
        let p = detached_path(path, f)?;
        read_file(&p).map_err(|e| {
            let s = e.to_string();
            detached_err = Some(e);
            s
        })
    });
    match (r, detached_err) {
        (Err(_), Some(e)) => Err(e),
        (r, _) => r.map_err(at(path)),
    }
}

fn detached_path(header: &Path, f: &str) -> std::result::Result<std::path::PathBuf, Reason> {
    if f.contains('%') || f.starts_with("LIST") {
        refuse!("NRRD data file lists and patterns are not supported");
    }
    let p = Path::new(f);
    if f.is_empty() || !p.components().all(|c| matches!(c, Component::Normal(_))) {
        refuse!(
            "NRRD data file {f:?} must be a relative path below the header's directory \
             (no absolute path, no '..')"
        );
    }
    let dir = header
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let joined = dir.join(p);
    // Confined by where it resolves to, not by how it is spelt: a link
    // (to a file, or a directory on the way) may not lead outside.
    let (Ok(base), Ok(resolved)) = (std::fs::canonicalize(dir), std::fs::canonicalize(&joined))
    else {
        // Missing: the read that follows says so, with the path.
        return Ok(joined);
    };
    if !resolved.starts_with(&base) {
        refuse!(
            "NRRD data file {f:?} resolves to {}, outside the header's directory {} \
             (through a symbolic link)",
            resolved.display(),
            base.display()
        );
    }
    Ok(resolved)
}

fn numbers<T: std::str::FromStr>(s: &str, what: &str) -> std::result::Result<Vec<T>, Reason> {
    s.split_whitespace()
        .map(|x| {
            x.parse()
                .map_err(|_| format!("bad NRRD {what} value {x:?}"))
        })
        .collect()
}

fn parse(
    bytes: &[u8],
    detached: impl FnOnce(&str) -> std::result::Result<Vec<u8>, Reason>,
) -> std::result::Result<ScalarVolume, Reason> {
    if !bytes.starts_with(b"NRRD000") {
        refuse!("not an NRRD file (no NRRD000x magic)");
    }
    let (fields, data_start) = header(bytes)?;
    let get = |k: &str| fields.get(k).map(String::as_str);
    let ty = match get("type").ok_or("NRRD header has no type")? {
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Scalar::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            Scalar::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Scalar::U16,
        "float" => Scalar::F32,
        other => refuse!("unsupported NRRD type {other:?}: use u8, u16, i16 or f32 volumes"),
    };
    if get("dimension") != Some("3") {
        refuse!("only 3-dimensional NRRD volumes are supported");
    }
    let sizes: Vec<usize> = numbers(get("sizes").ok_or("NRRD header has no sizes")?, "sizes")?;
    let [a, b, c] = sizes[..] else {
        refuse!("NRRD sizes must have three numbers")
    };
    let dims = [a, b, c];
    let n = voxel_count(dims)?;
    let big = match get("endian") {
        Some("big") => true,
        Some("little") => false,
        None if ty.size() == 1 => false,
        None => refuse!("NRRD header has no endian (needed for {ty:?} data)"),
        Some(o) => refuse!("unknown NRRD endian {o:?}"),
    };
    let (spacing, orientation) = geometry(&get)?;
    let data = samples(&get, &bytes[data_start..], detached, (n * ty.size()) as u64)?;
    let data = decode(&data, ty, big, n)?;
    let v = volume(dims, spacing, data)?;
    Ok(match orientation {
        Some(o) => v.with_orientation(o),
        None => v,
    })
}

/// The header's fields (lower-case names; comments and `key:=value` pairs
/// skipped; a field given twice refused), and where the data starts. The
/// header ends at the first empty line (or the end, for detached data).
fn header(bytes: &[u8]) -> std::result::Result<(BTreeMap<String, String>, usize), Reason> {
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
        None => refuse!("NRRD header longer than 64 KiB"),
    };
    let text = std::str::from_utf8(&bytes[..hend]).map_err(|_| "NRRD header is not text")?;
    let mut fields = BTreeMap::new();
    for line in text.lines().skip(1) {
        let line = line.trim_end_matches('\r');
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        if let Some((k, v)) = line.split_once(": ") {
            let k = k.trim().to_ascii_lowercase();
            if fields.insert(k.clone(), v.trim().to_string()).is_some() {
                refuse!("NRRD field {k:?} is given twice");
            }
        } else if line.contains(":=") {
            continue; // key/value pairs: ignored
        } else {
            refuse!(
                "malformed NRRD header line {:?}",
                line.chars().take(80).collect::<String>()
            );
        }
    }
    Ok((fields, data_start))
}

/// The voxel spacing (`spacings`, else the lengths of the `space
/// directions`, else 1) and, where the directions and their `space` are
/// known, the orientation in LPS.
fn geometry<'f>(
    get: &impl Fn(&str) -> Option<&'f str>,
) -> std::result::Result<([f32; 3], Option<Orientation>), Reason> {
    let directions = get("space directions").map(space_directions).transpose()?;
    let spacing = if let Some(s) = get("spacings") {
        let v: Vec<f32> = numbers(s, "spacings")?;
        let [x, y, z] = v[..] else {
            refuse!("NRRD spacings must have three numbers")
        };
        [
            spacing_value(x, "NRRD spacing")?,
            spacing_value(y, "NRRD spacing")?,
            spacing_value(z, "NRRD spacing")?,
        ]
    } else if let Some(d) = &directions {
        let mut out = [0f32; 3];
        for (o, v) in out.iter_mut().zip(d) {
            let len = v.iter().map(|x| x * x).sum::<f64>().sqrt() as f32;
            *o = spacing_value(len, "NRRD space direction length")?;
        }
        out
    } else {
        [1.0; 3]
    };
    // The space the directions are in, as signs that take it to LPS.
    let to_lps = match get("space").map(str::to_ascii_lowercase).as_deref() {
        Some("left-posterior-superior" | "lps") => Some([1.0, 1.0, 1.0]),
        Some("right-anterior-superior" | "ras") => Some([-1.0, -1.0, 1.0]),
        Some("left-anterior-superior" | "las") => Some([1.0, -1.0, 1.0]),
        _ => None,
    };
    let orientation = match (directions, to_lps) {
        (Some(d), Some(sign)) => Some(
            Orientation::from_axes(d.map(|v| [v[0] * sign[0], v[1] * sign[1], v[2] * sign[2]]))
                .map_err(|e| format!("NRRD space directions: {e}"))?,
        ),
        _ => None,
    };
    Ok((spacing, orientation))
}

/// The sample bytes: from the data file the header names (`detached`) or
/// `inline` (what follows the header), past the byte skip, decompressed
/// (to at most `raw_len` bytes past the skip) where gzipped.
fn samples<'f>(
    get: &impl Fn(&str) -> Option<&'f str>,
    inline: &[u8],
    detached: impl FnOnce(&str) -> std::result::Result<Vec<u8>, Reason>,
    raw_len: u64,
) -> std::result::Result<Vec<u8>, Reason> {
    if let Some(l) = get("line skip").filter(|l| *l != "0") {
        refuse!("NRRD line skip {l:?} is not supported");
    }
    let skip: usize = match get("byte skip") {
        None => 0,
        Some(s) => s.parse().map_err(|_| {
            format!("NRRD byte skip {s:?} is not a byte count (-1 is not supported)")
        })?,
    };
    let payload: Vec<u8> = match get("data file").or_else(|| get("datafile")) {
        Some(f) => detached(f)?,
        None => inline.to_vec(),
    };
    Ok(match get("encoding") {
        Some("raw") => payload
            .get(skip..)
            .ok_or("NRRD byte skip beyond the data")?
            .to_vec(),
        Some("gzip") | Some("gz") => {
            // The byte skip counts decompressed bytes.
            let limit = raw_len.saturating_add(skip as u64);
            let all = gunzip(&payload, limit).map_err(|e| format!("NRRD {e}"))?;
            all.get(skip..)
                .ok_or("NRRD byte skip beyond the data")?
                .to_vec()
        }
        Some(o) => refuse!("unsupported NRRD encoding {o:?}: use raw or gzip"),
        None => refuse!("NRRD header has no encoding"),
    })
}

/// The three vectors of a `space directions` field, `(a,b,c) (d,e,f) (g,h,i)`.
fn space_directions(d: &str) -> std::result::Result<[[f64; 3]; 3], Reason> {
    let mut out = Vec::new();
    for part in d.split(')').map(str::trim).filter(|s| !s.is_empty()) {
        let inner = part
            .strip_prefix('(')
            .ok_or_else(|| format!("bad NRRD space direction {part:?}"))?;
        let comps: Vec<f64> = inner
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("bad NRRD space direction component {x:?}"))
            })
            .collect::<std::result::Result<_, Reason>>()?;
        let [a, b, c] = comps[..] else {
            refuse!("NRRD space direction {part:?}) does not have three components")
        };
        out.push([a, b, c]);
    }
    let [x, y, z] = out[..] else {
        refuse!("NRRD space directions must have three vectors")
    };
    Ok([x, y, z])
}
