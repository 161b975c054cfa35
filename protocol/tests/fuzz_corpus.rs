//! Replays the committed corpus of the `key_files` fuzz target and checks
//! that its seeds are key files of this build's container version. The
//! seeds come from a throwaway 1024-bit demo deployment.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use crypt3d_protocol::container::{Kind, check_prefix};

#[test]
fn key_files_corpus_replays_and_seeds_are_current_containers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/key_files");
    let mut count = 0;
    for sub in [root.clone(), root.join("regressions")] {
        let Ok(entries) = std::fs::read_dir(&sub) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_file() {
                crypt3d_protocol::fuzzing::key_files(&std::fs::read(&p).unwrap());
                count += 1;
            }
        }
    }
    assert!(count >= 8, "only {count} corpus files");
    let seeds = [
        ("seed-params", Kind::Params),
        ("seed-master", Kind::MasterSecret),
        ("seed-user-keys", Kind::UserKeys),
        ("seed-keystore", Kind::KeyStore),
        ("seed-opacity-keys", Kind::OpacityKeys),
        ("seed-policy", Kind::Policy),
        ("seed-pending", Kind::Pending),
        ("seed-colour-public", Kind::ColourPublicKey),
        ("seed-writer-keys", Kind::WriterKeys),
        ("seed-writers", Kind::Writers),
        ("seed-public-cloud-key", Kind::PublicCloudKey),
        ("seed-seal-secret", Kind::SealSecret),
    ];
    for (name, kind) in seeds {
        let p = root.join(name);
        check_prefix(&p, kind, &std::fs::read(&p).unwrap()).unwrap();
    }
    // The user-key seed decodes fully, user and keys checked.
    let p = root.join("seed-user-keys");
    let k: crypt3d_protocol::UserKeys<32, 34> =
        crypt3d_protocol::container::decode(&p, Kind::UserKeys, 1024, &std::fs::read(&p).unwrap())
            .unwrap();
    assert_eq!(k.user(), "bob");
}
