//! Replays the committed corpora of the readers' fuzz targets (seeds and
//! minimised regressions) through their entry points, and checks that the
//! seeds are files the readers accept.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn files(target: &str) -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    let mut out = Vec::new();
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                out.push(p);
            }
        }
    }
    out
}

fn replay(target: &str, f: fn(&[u8])) -> usize {
    let all = files(target);
    for p in &all {
        f(&std::fs::read(p).unwrap());
    }
    all.len()
}

#[test]
fn readers_corpora_replay() {
    assert!(replay("readers_nifti", crypt3d_readers::fuzzing::nifti) >= 3);
    assert!(replay("readers_nrrd", crypt3d_readers::fuzzing::nrrd) >= 3);
    assert!(replay("readers_raw", crypt3d_readers::fuzzing::raw) >= 2);
}

#[test]
fn reader_seeds_are_accepted_files() {
    for p in files("readers_nifti")
        .iter()
        .filter(|p| !p.to_string_lossy().contains("regressions"))
    {
        crypt3d_readers::nifti_from_bytes(&std::fs::read(p).unwrap()).unwrap();
    }
    for p in files("readers_nrrd")
        .iter()
        .filter(|p| !p.to_string_lossy().contains("regressions"))
    {
        crypt3d_readers::nrrd_from_bytes(&std::fs::read(p).unwrap()).unwrap();
    }
    for p in files("readers_raw")
        .iter()
        .filter(|p| !p.to_string_lossy().contains("regressions"))
    {
        let d = std::fs::read(p).unwrap();
        let split = d.iter().position(|b| *b == 0).unwrap();
        let spec: crypt3d_readers::RawSpec = serde_json::from_slice(&d[..split]).unwrap();
        crypt3d_readers::raw_from_bytes(&d[split + 1..], &spec).unwrap();
    }
}
