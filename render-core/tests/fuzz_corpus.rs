//! Replays the committed corpus of the `messages` fuzz target (seeds from a
//! real pipeline run and minimised regressions) through its entry point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

#[test]
fn messages_corpus() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    let mut count = 0;
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                crypt3d_render::fuzzing::messages(&std::fs::read(&p).unwrap());
                count += 1;
            }
        }
    }
    assert!(count >= 3, "only {count} corpus files");
}

/// The seeds are real messages: each decodes as its type.
#[test]
fn seeds_are_real_messages() {
    use crypt3d_render::messages::{EncryptedImage, Message, PartialRender, RenderRequest};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/messages");
    let read = |n: &str| std::fs::read(root.join(n)).unwrap();
    RenderRequest::decode(&read("seed-request"), 1 << 20).unwrap();
    PartialRender::decode(&read("seed-partial"), 1 << 20).unwrap();
    EncryptedImage::decode(&read("seed-image"), 1 << 20).unwrap();
}
