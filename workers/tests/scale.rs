//! Both clouds' renders through the scale-out, against a real NATS
//! JetStream cluster (`CRYPT3D_TEST_NATS`, as `scripts/start-nats.sh`
//! prints it) and an object store: a directory, and S3 where
//! `CRYPT3D_TEST_S3` names a bucket (`s3://BUCKET`, the server and
//! credentials in the `AWS_*` variables; `scripts/start-s3.sh` starts one).
//! Each render, split into uneven tasks across workers, gives the single
//! process's bytes. Without a cluster these tests skip, saying so.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::{path::PathBuf, time::Duration};

use crypt3d_core::PrimeKind;
use crypt3d_format::Layout;
use crypt3d_protocol::{
    KeySize, Kma, PrivateCloudDir, PublicCloudDir, UserDir, outsourcer, public as proto_public,
};
use crypt3d_queue::{Queue, QueueConfig, Task};
use crypt3d_render::{
    Camera, Projection, TransferFunction, View, classify,
    messages::{
        ColourPredecryption, MAX_REQUEST_BYTES, Message, PartialRenderReader, RenderRequest,
    },
    parties::{AccessPolicy, CompositingSeed},
    shepp_logan,
};
use crypt3d_workers::{
    PublicJob, Scale, Store,
    worker::{self, Role, WorkerConfig, WorkerReport},
};
use rand_core::SeedableRng;

type Rng = crypt3d_protocol::Rng;
const BITS: u32 = 1024;

fn cluster() -> Option<Vec<String>> {
    match std::env::var("CRYPT3D_TEST_NATS") {
        Ok(v) if !v.is_empty() => Some(v.split(',').map(String::from).collect()),
        _ => {
            eprintln!("skipping: CRYPT3D_TEST_NATS names no NATS cluster");
            None
        }
    }
}

/// The object stores to run on: a fresh directory, and the S3 bucket if
/// one is named (under a prefix of this test's own).
fn stores(tmp: &std::path::Path, test: &str) -> Vec<(Store, Store)> {
    let mut out = vec![(
        Store::open(tmp.join("public-store").to_str().unwrap()).unwrap(),
        Store::open(tmp.join("private-store").to_str().unwrap()).unwrap(),
    )];
    match std::env::var("CRYPT3D_TEST_S3") {
        Ok(b) if !b.is_empty() => {
            let p = format!("{}/{}-{test}", b.trim_end_matches('/'), std::process::id());
            out.push((
                Store::open(&format!("{p}/public")).unwrap(),
                Store::open(&format!("{p}/private")).unwrap(),
            ));
        }
        _ => eprintln!("not on S3: CRYPT3D_TEST_S3 names no bucket"),
    }
    out
}

struct World {
    tmp: tempfile::TempDir,
    kma: Kma,
    public: PublicCloudDir,
    private: PrivateCloudDir,
}

impl World {
    fn user(&self, name: &str) -> UserDir {
        UserDir::new(&self.tmp.path().join("users").join(name))
    }
}

/// Alice's phantom (per-voxel layout) stored as "pv", bob allowed.
fn world() -> World {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let mut rng = Rng::seed_from_u64(7);
    let kma = Kma::init(
        &root.join("kma"),
        KeySize::N1024,
        PrimeKind::Plain,
        Default::default(),
        &mut rng,
    )
    .unwrap();
    let w = World {
        public: PublicCloudDir::new(&root.join("public")),
        private: PrivateCloudDir::new(&root.join("private")),
        kma,
        tmp,
    };
    for (name, seed) in [("alice", 1), ("bob", 2)] {
        w.kma
            .add_user(
                name,
                crypt3d_protocol::users::Enrol::New,
                &w.user(name),
                &w.public,
                Some(&w.private),
                &mut Rng::seed_from_u64(seed),
            )
            .unwrap();
    }
    let a = root.join("pv.3dcv");
    let v = classify(&shepp_logan(5), &TransferFunction::phantom(), None).unwrap();
    outsourcer::pack(
        &v,
        &w.user("alice"),
        ("alice", outsourcer::Ingest::TwoStage),
        Layout::PerVoxelE1,
        &[],
        &a,
        &mut Rng::seed_from_u64(3),
        |_, _| {},
    )
    .unwrap();
    w.public
        .store("pv", &a, &["bob".into()], false, |_, _| {})
        .unwrap();
    w
}

fn view() -> View {
    View {
        camera: Camera::orbit(
            [4.0; 3],
            30.0,
            20.0,
            1.5,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: 4,
        height: 5,
        step: 1.0,
    }
}

fn queue_config(urls: &[String], name: &str) -> QueueConfig {
    let mut c = QueueConfig::new(urls.to_vec(), name);
    c.ack_wait = Duration::from_secs(5);
    c.max_deliver = 3;
    c.duplicate_window = Duration::from_secs(1);
    c
}

/// `n` workers of `role` (made fresh by `role()`) on the queue `q`, until
/// the returned sender is dropped or sent to.
fn workers(
    n: usize,
    q: &QueueConfig,
    store: &Store,
    role: impl Fn() -> Role,
) -> (
    tokio::sync::watch::Sender<bool>,
    Vec<tokio::task::JoinHandle<WorkerReport>>,
) {
    let (tx, rx) = tokio::sync::watch::channel(false);
    let handles = (0..n)
        .map(|_| {
            let config = WorkerConfig {
                role: role(),
                queue: q.clone(),
                store: store.clone(),
                max_piece: 1 << 30,
                max_tasks: None,
            };
            let mut rx = rx.clone();
            tokio::spawn(async move {
                worker::run(config, async move {
                    let _ = rx.wait_for(|stop| *stop).await;
                })
                .await
                .unwrap()
            })
        })
        .collect();
    (tx, handles)
}

/// Bob's request, its single-process partial render and finished image
/// (with the compositing seed drawn from `Rng::seed_from_u64(11)`).
fn single_process(
    w: &World,
    mode: ColourPredecryption,
) -> (Vec<u8>, Vec<u8>, crypt3d_protocol::private::Finished) {
    let (req, _) = w
        .user("bob")
        .request("bob", view(), mode, &mut Rng::seed_from_u64(5))
        .unwrap();
    let partial = w.tmp.path().join("bob.partial");
    w.public.render("pv", &req, &partial, |_, _| {}).unwrap();
    let done = w
        .private
        .finish(&partial, true, &mut Rng::seed_from_u64(11), |_, _| {})
        .unwrap();
    (req, std::fs::read(&partial).unwrap(), done)
}

/// Bob's job at the public cloud, as its API server describes it.
fn public_job(w: &World, req: &[u8]) -> (PublicJob, PathBuf) {
    let keys = w.public.load_keystore::<34>(BITS).unwrap();
    let volume = w.public.volume_path("pv").unwrap();
    let job = PublicJob {
        request: req.to_vec(),
        user: "bob".into(),
        bits: BITS,
        server_keys: postcard::to_allocvec(keys.get("bob").unwrap()).unwrap(),
        volume: "volumes/pv".into(),
        version: crypt3d_workers::ObjectVersion {
            size: 0,
            e_tag: None,
        },
    };
    (job, volume)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn split_renders_on_workers_give_the_single_process_bytes_on_every_store() {
    let Some(urls) = cluster() else { return };
    let w = world();
    for mode in [
        ColourPredecryption::PerSample,
        ColourPredecryption::PerPixel,
    ] {
        let (req, want_partial, want) = single_process(&w, mode);
        for (s, (pub_store, priv_store)) in stores(w.tmp.path(), &format!("{mode:?}"))
            .into_iter()
            .enumerate()
        {
            let name = format!("W{}_{s}_{mode:?}", std::process::id());
            let (pq, vq) = (
                queue_config(&urls, &format!("{name}_pub")),
                queue_config(&urls, &format!("{name}_priv")),
            );
            let mut public = Scale::connect(&pq, pub_store.clone()).await.unwrap();
            public.rays_per_task = 3;
            let (mut job, volume) = public_job(&w, &req);
            job.version = public.ensure_volume(&job.volume, &volume).await.unwrap();
            let keys = w.public.load_keystore::<34>(BITS).unwrap();
            let mut policy = AccessPolicy::new();
            policy.allow("bob");
            let seal = w.public.load_seal().unwrap();
            let decoded = RenderRequest::decode(&req, MAX_REQUEST_BYTES).unwrap();
            let head =
                proto_public::stored_head::<16, 32, 34>(&volume, &keys, &policy, &seal, &decoded)
                    .unwrap();
            let cache = w.tmp.path().join(format!("cache-{s}-{mode:?}"));
            let (stop, hs) = workers(2, &pq, &pub_store, || Role::Public {
                seal: seal.clone(),
                cache_dir: cache.join(format!("{:?}", std::thread::current().id())),
                cache_bytes: 1 << 30,
            });
            let id = hex(&decoded.request_id());
            let mut seen = Vec::new();
            let partial = public
                .render(
                    &id,
                    &job,
                    &head,
                    Vec::new(),
                    |d, t| seen.push((d, t)),
                    || false,
                )
                .await
                .unwrap();
            assert!(
                partial == want_partial,
                "the partial render differs ({mode:?}, store {s})"
            );
            assert_eq!(seen.last(), Some(&(20, 20)));
            assert_eq!(seen.len(), 7, "one report per task of 3 rays");
            // (The workers of both halves stop here.)
            stop.send(true).unwrap();
            let done: u64 = futures_join(hs).await.iter().map(|r| r.done).sum();
            assert_eq!(done, 7, "each task done once");
            // The job's objects are gone; the volume stays.
            assert!(pub_store.version("jobs/x").await.unwrap().is_none());
            assert!(pub_store.version(&job.volume).await.unwrap().is_some());

            let mut private = Scale::connect(&vq, priv_store.clone()).await.unwrap();
            private.rays_per_task = 6;
            let (stop, hs) = workers(3, &vq, &priv_store, || Role::Private);
            let share = {
                let e = w
                    .kma
                    .enrol::<16, 32, 34>("bob", &mut Rng::seed_from_u64(9))
                    .unwrap();
                postcard::to_allocvec(&e.private_cloud).unwrap()
            };
            let seed = CompositingSeed::generate(&mut Rng::seed_from_u64(11));
            let rt = tokio::runtime::Handle::current();
            let id2 = id.clone();
            let got = tokio::task::spawn_blocking(move || {
                let reader = PartialRenderReader::new(&partial[..], 1 << 20).unwrap();
                private.finish_blocking(&rt, &id2, reader, share, seed, |_, _| {}, || false)
            })
            .await
            .unwrap()
            .unwrap();
            assert!(
                got.image == want.image,
                "the image differs ({mode:?}, store {s})"
            );
            assert_eq!(got.pixels, want.pixels);
            assert_eq!(got.pixels.is_some(), mode == ColourPredecryption::PerPixel);
            stop.send(true).unwrap();
            let done: u64 = futures_join(hs).await.iter().map(|r| r.done).sum();
            assert_eq!(done, 4, "20 rays in tasks of 6");
            for q in [pq, vq] {
                Queue::connect(&q).await.unwrap().destroy().await.unwrap();
            }
            pub_store.delete_under("volumes").await.unwrap();
            assert!(pub_store.version(&job.volume).await.unwrap().is_none());
        }
    }
}

/// A task delivered again after its result was recorded (a worker that
/// died between recording and acknowledging) is acknowledged without
/// being redone, and its piece is the first one.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_duplicate_delivery_changes_nothing() {
    let Some(urls) = cluster() else { return };
    let w = world();
    let (req, want_partial, _) = single_process(&w, ColourPredecryption::PerSample);
    let (pub_store, _) = stores(w.tmp.path(), "dup").remove(0);
    let q = queue_config(&urls, &format!("W{}_dup", std::process::id()));
    let mut public = Scale::connect(&q, pub_store.clone()).await.unwrap();
    public.rays_per_task = 10;
    let (mut job, volume) = public_job(&w, &req);
    job.version = public.ensure_volume(&job.volume, &volume).await.unwrap();
    let seal = w.public.load_seal().unwrap();
    let decoded = RenderRequest::decode(&req, MAX_REQUEST_BYTES).unwrap();
    let keys = w.public.load_keystore::<34>(BITS).unwrap();
    let mut policy = AccessPolicy::new();
    policy.allow("bob");
    let head =
        proto_public::stored_head::<16, 32, 34>(&volume, &keys, &policy, &seal, &decoded).unwrap();
    let id = hex(&decoded.request_id());
    let cache = w.tmp.path().join("cache-dup");
    let (stop, hs) = workers(1, &q, &pub_store, || Role::Public {
        seal: seal.clone(),
        cache_dir: cache.clone(),
        cache_bytes: 1 << 30,
    });
    // Task 0 is queued again once the first is done (past the duplicate
    // window, as a redelivery would be).
    let queue = Queue::connect(&q).await.unwrap();
    let again = async {
        loop {
            if queue.result(&id, 0).await.unwrap().is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_millis(1200)).await;
        queue
            .publish(&Task {
                job: id.clone(),
                index: 0,
                first_slot: 0,
                slots: 10,
            })
            .await
            .unwrap();
    };
    let render = public.render(&id, &job, &head, Vec::new(), |_, _| {}, || false);
    let (partial, ()) = tokio::join!(render, again);
    assert!(partial.unwrap() == want_partial);
    // The worker takes the second delivery of task 0 as a duplicate.
    let t = std::time::Instant::now();
    while queue.queued().await.unwrap() > 0 && t.elapsed() < Duration::from_secs(20) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    stop.send(true).unwrap();
    let r = futures_join(hs).await.remove(0);
    assert_eq!((r.done, r.duplicates), (2, 1), "{r:?}");
    queue.destroy().await.unwrap();
}

async fn futures_join<T>(hs: Vec<tokio::task::JoinHandle<T>>) -> Vec<T> {
    let mut out = Vec::new();
    for h in hs {
        out.push(h.await.unwrap());
    }
    out
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}
