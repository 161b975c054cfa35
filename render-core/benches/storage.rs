//! The shared-e1 layout's storage steps per voxel: the outsourcer's
//! encryption (`encrypt_volume`) and the public cloud's re-encryption
//! (`store_volume`), whole-file, on a 32³ phantom at 1024-bit n.
//!
//! `cargo bench -p crypt3d-render --bench storage`
//!
//! Throughput is in voxels: criterion's `thrpt` line gives voxels per
//! second (both stages run on every core, as `pack` and `store` do).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use crypt3d_format::{Layout, Limits, VolumeView};
use crypt3d_render::parties::store_volume;
use rand_chacha::ChaCha20Rng;
use rand_core::SeedableRng;

const H: usize = 16;
const L: usize = 32;
const W: usize = 34;

fn benches(c: &mut Criterion) {
    let side = 32;
    let v = common::phantom(side);
    let mut rng = ChaCha20Rng::seed_from_u64(7);
    let world = common::World::<H, L, W>::new(&mut rng, &["alice"]);
    let alice = &world.users[0].1;
    let mut g = c.benchmark_group(format!("n1024 shared-e1 {side}³"));
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(8));
    g.throughput(Throughput::Elements(v.voxels.len() as u64));
    g.bench_function("encrypt_volume (outsourcer, per voxel)", |b| {
        b.iter(|| common::encrypt_file(&v, &world.params, alice, Layout::SharedE1, &mut rng))
    });
    let ub = common::encrypt_file(&v, &world.params, alice, Layout::SharedE1, &mut rng);
    let uv = VolumeView::parse(&ub, &Limits::DEFAULT).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("server.3dcv");
    g.bench_function("store_volume (public cloud, per voxel)", |b| {
        b.iter(|| store_volume::<H, L, W>(&uv, &world.store, &path, |_, _| {}).unwrap())
    });
    g.finish();
}

criterion_group!(storage, benches);
criterion_main!(storage);
