//! Entry point of the `key_files` fuzz target (and its regression replay):
//! arbitrary bytes read as every kind of key or state file, at 1024 bits.
//! Each read must return a value or a typed error, never panic.

use std::{collections::BTreeSet, path::Path};

use crypt3d_core::{KeyStore, MasterPublicKey, MasterSecretBundle, ParamsBundle};
use crypt3d_render::parties::AccessPolicy;

use crate::{
    PendingFile, UserKeys, WriterKeys,
    container::{Kind, decode},
};

/// Decodes `data` as each container kind (the fuzzer's first byte picks
/// nothing: every kind is tried on every input).
pub fn key_files(data: &[u8]) {
    let p = Path::new("fuzz-input");
    let _ = decode::<ParamsBundle<16, 32>>(p, Kind::Params, 1024, data);
    let _ = decode::<MasterSecretBundle<32>>(p, Kind::MasterSecret, 1024, data);
    if let Ok(k) = decode::<UserKeys<32, 34>>(p, Kind::UserKeys, 1024, data) {
        let _ = crate::check_name(k.user(), "user id");
    }
    let _ = decode::<KeyStore<34>>(p, Kind::KeyStore, 1024, data);
    let _ = decode::<crate::private::OpacityKeys<34>>(p, Kind::OpacityKeys, 1024, data);
    let _ = decode::<AccessPolicy>(p, Kind::Policy, 1024, data);
    let _ = decode::<PendingFile>(p, Kind::Pending, 1024, data);
    let _ = decode::<Vec<MasterPublicKey<32>>>(p, Kind::ColourPublicKey, 1024, data);
    let _ = decode::<WriterKeys<32>>(p, Kind::WriterKeys, 1024, data);
    let _ = decode::<BTreeSet<String>>(p, Kind::Writers, 1024, data);
    let _ = decode::<Vec<crypt3d_core::Trapdoor<16>>>(p, Kind::Trapdoors, 1024, data);
    let _ = decode::<crypt3d_core::TrapdoorBundle<16>>(p, Kind::KmaTrapdoors, 1024, data);
    let _ = decode::<crypt3d_render::SealPublicKey>(p, Kind::PublicCloudKey, 1024, data);
    let _ = decode::<crypt3d_render::SealSecretKey>(p, Kind::SealSecret, 1024, data);
    // With the container prefix forced to each kind, the body decoders see
    // every input too.
    if data.len() >= crate::container::PREFIX {
        let mut d = data.to_vec();
        d[..6].copy_from_slice(crate::container::MAGIC);
        d[9..11].copy_from_slice(&1024u16.to_le_bytes());
        // A valid checksum, so that the body decoders run.
        if d.len() >= crate::container::PREFIX + crate::container::CHECKSUM {
            let at = d.len() - crate::container::CHECKSUM;
            for code in 1..=16u8 {
                d[8] = code;
                let version = if code == Kind::UserKeys.code() {
                    Kind::UserKeys.version()
                } else {
                    crate::container::VERSION
                };
                d[6..8].copy_from_slice(&version.to_le_bytes());
                let sum = crate::container::checksum(&d[..at]);
                d[at..].copy_from_slice(&sum);
                key_files_body(&d);
            }
        }
    }
}

fn key_files_body(d: &[u8]) {
    let p = Path::new("fuzz-input");
    let _ = decode::<ParamsBundle<16, 32>>(p, Kind::Params, 1024, d);
    let _ = decode::<UserKeys<32, 34>>(p, Kind::UserKeys, 1024, d);
    let _ = decode::<KeyStore<34>>(p, Kind::KeyStore, 1024, d);
    let _ = decode::<crate::private::OpacityKeys<34>>(p, Kind::OpacityKeys, 1024, d);
    let _ = decode::<AccessPolicy>(p, Kind::Policy, 1024, d);
    let _ = decode::<PendingFile>(p, Kind::Pending, 1024, d);
    let _ = decode::<Vec<MasterPublicKey<32>>>(p, Kind::ColourPublicKey, 1024, d);
    let _ = decode::<WriterKeys<32>>(p, Kind::WriterKeys, 1024, d);
    let _ = decode::<BTreeSet<String>>(p, Kind::Writers, 1024, d);
    let _ = decode::<Vec<crypt3d_core::Trapdoor<16>>>(p, Kind::Trapdoors, 1024, d);
    let _ = decode::<crypt3d_core::TrapdoorBundle<16>>(p, Kind::KmaTrapdoors, 1024, d);
    let _ = decode::<crypt3d_render::SealPublicKey>(p, Kind::PublicCloudKey, 1024, d);
    let _ = decode::<crypt3d_render::SealSecretKey>(p, Kind::SealSecret, 1024, d);
}
