//! Replays the committed fuzz corpora (seeds and minimised regressions under
//! `fuzz/corpus/<target>/`) through the fuzz targets' entry points, so a
//! normal `cargo test` re-checks every crash ever found.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

fn replay(target: &str, run: fn(&[u8])) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    let mut count = 0;
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                run(&std::fs::read(&p).unwrap());
                count += 1;
            }
        }
    }
    count
}

#[test]
fn header_corpus() {
    assert!(replay("header", crypt3d_format::fuzzing::header) >= 3);
}

#[test]
fn open_verify_corpus() {
    assert!(replay("open_verify", crypt3d_format::fuzzing::open_verify) >= 3);
}

#[test]
fn roundtrip_corpus() {
    assert!(replay("roundtrip", crypt3d_format::fuzzing::roundtrip) >= 3);
}
