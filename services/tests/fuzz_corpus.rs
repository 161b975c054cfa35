//! Replays the committed corpus of the `requests` fuzz target (seeds and
//! minimised regressions) through its entry point.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::Path;

#[test]
fn requests_corpus_replays() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/requests");
    let mut count = 0;
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                crypt3d_services::fuzzing::public_requests(&std::fs::read(&p).unwrap());
                count += 1;
            }
        }
    }
    assert!(count >= 6, "only {count} corpus files");
}
