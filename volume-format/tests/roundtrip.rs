//! Write-then-read round trips, typed access, streaming re-encryption.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{keys, voxel_value, write_volume};
use crypt3d_core::Packing;
use crypt3d_format::{Header, Layout, Limits, Stage, VolumeView, VoxelCiphertexts, transform};

fn decrypt_all(view: &VolumeView<'_>) -> Vec<([u64; 3], u64)> {
    let k = keys();
    let pb = view.header().params_bundle::<16, 32>().unwrap();
    assert_eq!(pb.colour, k.params.colour);
    let packing = Packing::new(u32::from(view.header().slot_bits)).unwrap();
    let (uc, uo) = (&k.user.colour, &k.user.opacity);
    let server = view.header().stage == Stage::ServerEncrypted;
    let mut out = Vec::new();
    let shared = match view.header().layout {
        Layout::SharedE1 => Some(view.header().shared_e1(&pb).unwrap()),
        Layout::PerVoxelE1 => None,
    };
    for i in 0..view.geometry().voxels {
        let (cc, co) = match view.voxel(&pb, i).unwrap() {
            VoxelCiphertexts::Shared { colour, opacity } => {
                let [e1c, e1o] = shared.unwrap();
                (
                    crypt3d_core::Ciphertext::new(e1c, colour),
                    crypt3d_core::Ciphertext::new(e1o, opacity),
                )
            }
            VoxelCiphertexts::PerVoxel { colour, opacity } => (colour, opacity),
        };
        let (dc, da) = if server {
            (
                pb.colour.decrypt_master(&cc, &k.master.colour).unwrap(),
                pb.opacity.decrypt_master(&co, &k.master.opacity).unwrap(),
            )
        } else {
            (
                pb.colour.decrypt(&cc, uc).unwrap(),
                pb.opacity.decrypt(&co, uo).unwrap(),
            )
        };
        out.push((packing.unpack(&dc).unwrap(), da.as_words()[0]));
    }
    out
}

#[test]
fn shared_and_per_voxel_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for shared in [true, false] {
        let path = dir.path().join(format!("v{shared}.3dcv"));
        let header = write_volume(&path, [4, 3, 2], 5, shared);
        let bytes = std::fs::read(&path).unwrap();
        let view = VolumeView::parse(&bytes, &Limits::SMALL).unwrap();
        assert_eq!(*view.header(), header);
        view.verify().unwrap();
        let g = view.geometry();
        assert_eq!(g.voxels, 24);
        assert_eq!(g.chunks, 5);
        let rb = if shared { 512 } else { 1024 };
        assert_eq!(g.record_bytes, rb);
        assert_eq!(bytes.len() as u64, g.payload_offset + 24 * rb + 5 * 4);
        assert_eq!(view.header().metadata("transfer_function"), Some("ct-bone"));
        let values = decrypt_all(&view);
        for (i, v) in values.iter().enumerate() {
            assert_eq!(*v, voxel_value(i as u64), "voxel {i}");
        }
        // Random access by coordinates agrees with the linear order.
        assert_eq!(
            view.record_at(1, 2, 1).unwrap(),
            view.record(1 + 4 * (2 + 3)).unwrap()
        );
        assert!(view.record_at(4, 0, 0).is_err());
        assert_eq!(view.records().count(), 24);
    }
}

#[test]
fn reencryption_streams_one_file_into_another() {
    let dir = tempfile::tempdir().unwrap();
    let k = keys();
    for shared in [true, false] {
        let src = dir.path().join("user.3dcv");
        let dst = dir.path().join("server.3dcv");
        write_volume(&src, [3, 3, 3], 4, shared);
        let bytes = std::fs::read(&src).unwrap();
        let view = VolumeView::parse(&bytes, &Limits::SMALL).unwrap();
        let pb = view.header().params_bundle::<16, 32>().unwrap();
        let mut header: Header = view.header().clone();
        header.stage = Stage::ServerEncrypted;
        let factors = match view.header().layout {
            Layout::SharedE1 => {
                let [e1c, e1o] = view.header().shared_e1(&pb).unwrap();
                Some((
                    pb.colour
                        .reencryption_factor(&e1c, &k.server.colour)
                        .unwrap(),
                    pb.opacity
                        .reencryption_factor(&e1o, &k.server.opacity)
                        .unwrap(),
                ))
            }
            Layout::PerVoxelE1 => None,
        };
        let rb = view.geometry().record_bytes as usize;
        transform(
            view.chunk_reader(),
            &dst,
            &header,
            |first, input, output| -> crypt3d_format::Result<()> {
                for (j, (i, o)) in input
                    .chunks_exact(rb)
                    .zip(output.chunks_exact_mut(rb))
                    .enumerate()
                {
                    let idx = first + j as u64;
                    let v = crypt3d_format::decode_record(header.layout, &pb, i, idx)?;
                    let out = match (v, &factors) {
                        (VoxelCiphertexts::Shared { colour, opacity }, Some((fc, fo))) => {
                            VoxelCiphertexts::Shared {
                                colour: fc.apply(&colour),
                                opacity: fo.apply(&opacity),
                            }
                        }
                        (VoxelCiphertexts::PerVoxel { colour, opacity }, None) => {
                            VoxelCiphertexts::PerVoxel {
                                colour: pb.colour.reencrypt(&colour, &k.server.colour).unwrap(),
                                opacity: pb.opacity.reencrypt(&opacity, &k.server.opacity).unwrap(),
                            }
                        }
                        _ => unreachable!(),
                    };
                    out.write_record(o)?;
                }
                Ok(())
            },
            |_, _| {},
        )
        .unwrap();
        let out = std::fs::read(&dst).unwrap();
        let view2 = VolumeView::parse(&out, &Limits::SMALL).unwrap();
        view2.verify().unwrap();
        assert_eq!(view2.header().stage, Stage::ServerEncrypted);
        let values = decrypt_all(&view2);
        for (i, v) in values.iter().enumerate() {
            assert_eq!(*v, voxel_value(i as u64));
        }
    }
}
