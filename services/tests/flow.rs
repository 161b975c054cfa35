//! The whole deployment over HTTPS, in-process: KMA → both servers →
//! alice uploads → bob lists and renders → bit-exact against the integer
//! reference; then the refusals (revoked, wrong role, plain HTTP,
//! another CA, no certificate).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::{path::Path, time::Duration};

use crypt3d_core::{PrimeKind, Profile};
use crypt3d_format::Layout;
use crypt3d_protocol::{Kma, UserDir, os_rng, outsourcer, users::Enrol};
use crypt3d_render::{
    Camera, Projection, RenderOptions, View, messages::ColourPredecryption, render_integer,
};
use crypt3d_services::{
    Error,
    client::{self, Stage, UserClient, wait_ready},
    common::ServerLimits,
    pki::{Ca, Identity, Role},
    private::{self, PrivateConfig},
    public::{self, PublicConfig},
};

const H: usize = 16;
const L: usize = 32;

struct Deployment {
    _tmp: tempfile::TempDir,
    root: std::path::PathBuf,
    kma: Kma,
    public: String,
    private: String,
}

/// SQLite, and PostgreSQL when `CRYPT3D_TEST_PG` names a server (a fresh
/// database per test).
fn databases(test: &str) -> Vec<Option<String>> {
    crypt3d_services::testing::databases(&format!("crypt3d_lib_{test}"))
}

/// The KMA and both clouds' identities under `root`, as every loopback
/// deployment makes them (`crypt3d_services::deploy`).
fn made(root: &Path, rng: &mut crypt3d_protocol::Rng) -> Kma {
    let hosts = ["127.0.0.1".to_string()];
    let dep = crypt3d_services::deploy::Deployment::create(
        root,
        crypt3d_protocol::KeySize::N1024,
        (PrimeKind::Plain, Profile::Full),
        &hosts,
        rng,
    )
    .unwrap();
    Kma::open(dep.kma().dir()).unwrap()
}

fn start(rt: &tokio::runtime::Runtime, db: Option<String>) -> Deployment {
    start_opts(rt, db, true)
}

fn start_opts(rt: &tokio::runtime::Runtime, db: Option<String>, with_private: bool) -> Deployment {
    start_with(rt, db, with_private, ServerLimits::default())
}

fn start_with(
    rt: &tokio::runtime::Runtime,
    db: Option<String>,
    with_private: bool,
    limits: ServerLimits,
) -> Deployment {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let mut rng = os_rng().unwrap();
    let kma = made(&root, &mut rng);
    rt.spawn(public::run(PublicConfig {
        dir: root.join("public"),
        listen: "127.0.0.1:0".into(),
        db,
        ready_file: Some(root.join("public.url")),
        limits: limits.clone(),
        scale: None,
        metrics: None,
    }));
    let public = wait_ready(&root.join("public.url"), Duration::from_secs(20)).unwrap();
    if !with_private {
        return Deployment {
            _tmp: tmp,
            root,
            kma,
            public,
            private: String::new(),
        };
    }
    rt.spawn(private::run(PrivateConfig {
        dir: root.join("private"),
        listen: "127.0.0.1:0".into(),
        public: public.clone(),
        db: None,
        ready_file: Some(root.join("private.url")),
        limits,
        viewer: None,
        tap: None,
        scale: None,
        metrics: None,
    }));
    let private = wait_ready(&root.join("private.url"), Duration::from_secs(20)).unwrap();
    Deployment {
        _tmp: tmp,
        root,
        kma,
        public,
        private,
    }
}

fn view(dims: [usize; 3], spacing: [f32; 3], size: u32) -> View {
    let extent = [0, 1, 2].map(|i| (dims[i] as f64 - 1.0) * f64::from(spacing[i]));
    View {
        camera: Camera::orbit(
            extent,
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: size,
        height: size,
        step: 1.0,
    }
}

fn pack(d: &Deployment, user: &UserDir, layout: Layout, out: &Path) -> crypt3d_render::Classified {
    let outsourcer::Prepared {
        volume: v,
        metadata: meta,
        ..
    } = outsourcer::prepare(
        &outsourcer::Source::Phantom(12),
        &outsourcer::Looks::default(),
    )
    .unwrap();
    let mut rng = os_rng().unwrap();
    let _ = d;
    outsourcer::pack(
        &v,
        user,
        ("alice", outsourcer::Ingest::TwoStage),
        layout,
        &meta,
        out,
        &mut rng,
        |_, _| {},
    )
    .unwrap();
    v
}

#[test]
fn enrol_upload_render_revoke_over_https() {
    for db in databases("flow") {
        enrol_upload_render_revoke(db);
    }
}

fn enrol_upload_render_revoke(db: Option<String>) {
    // Kept whole: one scenario: each step (enrol, upload, render, grants, revoke) acts on the
    // deployment the steps before made.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let d = start(&rt, db);
    let mut rng = os_rng().unwrap();
    let (alice_dir, bob_dir) = (
        UserDir::new(&d.root.join("alice")),
        UserDir::new(&d.root.join("bob")),
    );
    for (name, dir) in [("alice", &alice_dir), ("bob", &bob_dir)] {
        rt.block_on(client::add_user(
            &d.kma,
            name,
            Enrol::New,
            dir,
            &d.public,
            Some(&d.private),
            &mut rng,
        ))
        .unwrap();
    }
    // Enrolling bob again is refused, and leaves his keys as they were.
    let again = rt.block_on(client::add_user(
        &d.kma,
        "bob",
        Enrol::New,
        &bob_dir,
        &d.public,
        Some(&d.private),
        &mut rng,
    ));
    assert!(again.is_err());
    assert!(bob_dir.has_keys());

    let alice = UserClient::new(alice_dir.dir(), &d.public, Some(&d.private)).unwrap();
    let bob = UserClient::new(bob_dir.dir(), &d.public, Some(&d.private)).unwrap();
    assert_eq!(bob.user(), "bob");

    for (layout, name, mode) in [
        (Layout::SharedE1, "shared", ColourPredecryption::PerSample),
        (
            Layout::PerVoxelE1,
            "pervoxel",
            ColourPredecryption::PerPixel,
        ),
    ] {
        let packed = d.root.join(format!("{name}.3dcv"));
        let v = pack(&d, &alice_dir, layout, &packed);
        // bob may not upload a volume that names alice as its owner.
        // A bad name is refused by name before any of the body is sent.
        for bad in ["../x", "a/b", ""] {
            let r = rt.block_on(alice.upload(bad, &packed, &[], false));
            assert!(
                matches!(
                    &r,
                    Err(Error::Protocol(crypt3d_protocol::Error::InvalidName { .. }))
                ),
                "{bad:?}: {r:?}"
            );
        }
        let r = rt.block_on(bob.upload(name, &packed, &[], false));
        assert!(
            matches!(r, Err(Error::Refused { status: 403, .. })),
            "{r:?}"
        );
        let up = rt
            .block_on(alice.upload(name, &packed, &["bob".into()], false))
            .unwrap();
        assert_eq!(up.allowed, ["alice", "bob"]);
        // A second upload of the name needs replace.
        let r = rt.block_on(alice.upload(name, &packed, &[], false));
        assert!(
            matches!(r, Err(Error::Refused { status: 409, .. })),
            "{r:?}"
        );

        // Large enough an image that the render outlasts the private
        // cloud's claim: its rays then stream to the private cloud as they
        // are made (the job is seen "streaming").
        let vw = view(v.dims, v.spacing, 24);
        let mut stages = Vec::new();
        let img = rt
            .block_on(bob.render(name, vw, mode, [0, 0, 0], |s, _, _| stages.push(s)))
            .unwrap();
        assert!(
            stages.contains(&Stage::Streaming),
            "{name}: the render never streamed: {stages:?}"
        );
        let reference = render_integer(&v, &vw, &RenderOptions::default()).unwrap();
        assert!(
            img == reference,
            "{name}: the network render is not bit-exact"
        );
    }
    let listed = rt.block_on(bob.volumes()).unwrap();
    let names: Vec<_> = listed.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["pervoxel", "shared"]);
    assert_eq!(listed[0].dims, [12, 12, 12]);

    // alice denies bob one volume: he no longer sees or renders it.
    rt.block_on(alice.policy("shared", &[], &["bob".into()]))
        .unwrap();
    assert_eq!(rt.block_on(bob.volumes()).unwrap().len(), 1);
    let r = rt.block_on(bob.render(
        "shared",
        view([12; 3], [1.0; 3], 4),
        ColourPredecryption::PerSample,
        [0; 3],
        |_, _, _| {},
    ));
    assert!(
        matches!(r, Err(Error::Refused { status: 403, .. })),
        "{r:?}"
    );
    // bob cannot change alice's policy.
    assert!(matches!(
        rt.block_on(bob.policy("pervoxel", &["carol".into()], &[])),
        Err(Error::Refused { status: 403, .. })
    ));

    // Revocation: bob's every request is refused at once.
    rt.block_on(client::revoke(
        d.kma.dir(),
        "bob",
        &d.public,
        Some(&d.private),
    ))
    .unwrap();
    let r = rt.block_on(bob.volumes());
    assert!(
        matches!(r, Err(Error::Refused { status: 403, .. })),
        "{r:?}"
    );
    let r = rt.block_on(bob.render(
        "pervoxel",
        view([12; 3], [1.0; 3], 4),
        ColourPredecryption::PerPixel,
        [0; 3],
        |_, _, _| {},
    ));
    assert!(
        matches!(r, Err(Error::Refused { status: 403, .. })),
        "{r:?}"
    );
    // alice is untouched.
    assert_eq!(rt.block_on(alice.volumes()).unwrap().len(), 2);

    // The id is not given to anyone again without saying so.
    let old_request = {
        let (req, _) = bob_dir
            .request(
                "bob",
                view([12; 3], [1.0; 3], 4),
                ColourPredecryption::PerSample,
                &mut rng,
            )
            .unwrap();
        req
    };
    let bob2_dir = UserDir::new(&d.root.join("bob2"));
    let r = rt.block_on(client::add_user(
        &d.kma,
        "bob",
        Enrol::New,
        &bob2_dir,
        &d.public,
        Some(&d.private),
        &mut rng,
    ));
    assert!(
        matches!(&r, Err(Error::Refused { status: 409, reason }) if reason.contains("--reenrol")),
        "{r:?}"
    );
    assert!(!bob2_dir.has_keys(), "a refused enrolment left keys");
    rt.block_on(client::add_user(
        &d.kma,
        "bob",
        Enrol::Again,
        &bob2_dir,
        &d.public,
        Some(&d.private),
        &mut rng,
    ))
    .unwrap();
    // The new holder inherits no grant; granted, it renders, but the old
    // holder's certificate and requests stay refused.
    let bob2 = UserClient::new(bob2_dir.dir(), &d.public, Some(&d.private)).unwrap();
    assert!(rt.block_on(bob2.volumes()).unwrap().is_empty());
    rt.block_on(alice.policy("shared", &["bob".into()], &[]))
        .unwrap();
    assert!(matches!(
        rt.block_on(bob.volumes()),
        Err(Error::Refused { status: 403, .. })
    ));
    let creds = crypt3d_services::pki::Credentials::load(bob2_dir.dir()).unwrap();
    let raw = crypt3d_services::http::Client::new(&creds, &d.public, Role::PublicCloud).unwrap();
    let r = rt.block_on(raw.call(http::Method::POST, "/v1/volumes/shared/render", old_request));
    assert!(
        matches!(&r, Err(Error::Refused { status: 403, reason }) if reason.contains("earlier enrolment")),
        "{r:?}"
    );
    let img = rt
        .block_on(bob2.render(
            "shared",
            view([12; 3], [1.0; 3], 4),
            ColourPredecryption::PerSample,
            [0; 3],
            |_, _, _| {},
        ))
        .unwrap();
    assert_eq!(img.width, 4);
    let log = std::fs::read_to_string(d.kma.dir().join("enrolments.log")).unwrap();
    assert!(log.lines().any(|l| l.contains(" reenrol bob ")), "{log}");
}

#[test]
fn strangers_and_wrong_roles_are_refused() {
    // Kept whole: one table of refusals over one deployment; each case is a few lines, and a
    // deployment per case would cost seconds each.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let d = start(&rt, None);
    let mut rng = os_rng().unwrap();
    let bob_dir = UserDir::new(&d.root.join("bob"));
    rt.block_on(client::add_user(
        &d.kma,
        "bob",
        Enrol::New,
        &bob_dir,
        &d.public,
        Some(&d.private),
        &mut rng,
    ))
    .unwrap();
    let bob_creds = crypt3d_services::pki::Credentials::load(bob_dir.dir()).unwrap();

    // A user calling the KMA's and the private cloud's endpoints.
    let c = crypt3d_services::http::Client::new(&bob_creds, &d.public, Role::PublicCloud).unwrap();
    for (m, p) in [
        (http::Method::DELETE, "/v1/admin/users/alice"),
        (http::Method::GET, "/v1/private/next"),
        (
            http::Method::GET,
            "/v1/private/partials/00000000000000000000000000000000",
        ),
    ] {
        let r = rt.block_on(c.call(m, p, Vec::new()));
        assert!(
            matches!(r, Err(Error::Refused { status: 403, .. })),
            "{p}: {r:?}"
        );
    }
    // Someone else's job ids are not probed.
    let r = rt.block_on(c.call(
        http::Method::GET,
        "/v1/jobs/00000000000000000000000000000000",
        Vec::new(),
    ));
    assert!(
        matches!(r, Err(Error::Refused { status: 404, .. })),
        "{r:?}"
    );
    // No route, or a route called with another method: the same 404,
    // naming what was asked.
    for (m, p) in [
        (http::Method::GET, "/v1/nothing"),
        (
            http::Method::PUT,
            "/v1/jobs/00000000000000000000000000000000",
        ),
    ] {
        let r = rt.block_on(c.call(m.clone(), p, Vec::new()));
        assert!(
            matches!(&r, Err(Error::Refused { status: 404, reason }) if reason.starts_with(&format!("the public cloud serves no {m} {p}; is this URL the private cloud's"))),
            "{m} {p}: {r:?}"
        );
    }
    // A user's request sent to the private cloud's URL says which cloud
    // answered and what was likely mixed up.
    let mixed =
        crypt3d_services::http::Client::new(&bob_creds, &d.private, Role::PublicCloud).unwrap();
    let r = rt.block_on(mixed.call(http::Method::GET, "/v1/volumes", Vec::new()));
    assert!(
        matches!(&r, Err(Error::Tls(m)) if m.contains("is the private cloud, not the public cloud as expected")),
        "{r:?}"
    );
    let at_private =
        crypt3d_services::http::Client::new(&bob_creds, &d.private, Role::PrivateCloud).unwrap();
    let r = rt.block_on(at_private.call(http::Method::GET, "/v1/volumes", Vec::new()));
    assert!(
        matches!(&r, Err(Error::Refused { status: 404, reason })
            if reason.starts_with("the private cloud serves no GET /v1/volumes; is this URL the public cloud's")),
        "{r:?}"
    );
    let r = rt.block_on(c.call(http::Method::GET, "/v1/jobs/..%2f", Vec::new()));
    assert!(
        matches!(r, Err(Error::Refused { status: 400, .. })),
        "{r:?}"
    );
    // A malformed render request.
    let r = rt.block_on(c.call(
        http::Method::POST,
        "/v1/volumes/x/render",
        b"garbage".to_vec(),
    ));
    assert!(
        matches!(r, Err(Error::Refused { status: 400, .. })),
        "{r:?}"
    );

    // A certificate of another CA, even for the same name, gets no
    // connection.
    let other = Ca::open_or_create(&d.root.join("other-kma")).unwrap();
    let forged = other.issue(&Identity::new(Role::Kma, "kma"), &[]).unwrap();
    let c = crypt3d_services::http::Client::new(&forged, &d.public, Role::PublicCloud).unwrap();
    let r = rt.block_on(c.call(http::Method::GET, "/health", Vec::new()));
    assert!(matches!(r, Err(Error::Network(_))), "{r:?}");

    // Plain HTTP gets a clear refusal.
    let addr = d.public.trim_start_matches("https://");
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    use std::io::{Read, Write};
    s.write_all(b"GET /health HTTP/1.1\r\nhost: x\r\n\r\n")
        .unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).unwrap();
    assert!(
        answer.starts_with("HTTP/1.1 400") && answer.contains("HTTPS only"),
        "{answer}"
    );

    // No client certificate: the handshake is refused.
    let roots = {
        let mut r = rustls::RootCertStore::empty();
        let pem = std::fs::read(d.root.join("public/tls/ca.pem")).unwrap();
        use rustls::pki_types::{CertificateDer, pem::PemObject};
        for c in CertificateDer::pem_slice_iter(&pem) {
            r.add(c.unwrap()).unwrap();
        }
        r
    };
    let cfg = rustls::ClientConfig::builder_with_provider(std::sync::Arc::new(
        rustls::crypto::aws_lc_rs::default_provider(),
    ))
    .with_protocol_versions(&[&rustls::version::TLS13])
    .unwrap()
    .with_root_certificates(roots)
    .with_no_client_auth();
    let mut conn =
        rustls::ClientConnection::new(std::sync::Arc::new(cfg), "127.0.0.1".try_into().unwrap())
            .unwrap();
    let mut tcp = std::net::TcpStream::connect(addr).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut tls = rustls::Stream::new(&mut conn, &mut tcp);
    let _ = tls.write_all(b"GET /health HTTP/1.1\r\nhost: x\r\n\r\n");
    let mut buf = Vec::new();
    let r = tls.read_to_end(&mut buf);
    assert!(
        r.is_err() || buf.is_empty(),
        "served without a client certificate: {}",
        String::from_utf8_lossy(&buf)
    );
}

#[test]
fn revocation_refuses_an_in_flight_pre_decryption_at_once() {
    // Kept whole: one race, played step by step as the private cloud (claim, stream, revoke,
    // pre-decrypt); the steps share the job they act on.
    // No private cloud runs: the test plays it, with its certificate.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let d = start_opts(&rt, None, false);
    let mut rng = os_rng().unwrap();
    let (alice_dir, bob_dir) = (
        UserDir::new(&d.root.join("alice")),
        UserDir::new(&d.root.join("bob")),
    );
    for (name, dir) in [("alice", &alice_dir), ("bob", &bob_dir)] {
        rt.block_on(client::add_user(
            &d.kma,
            name,
            Enrol::New,
            dir,
            &d.public,
            None,
            &mut rng,
        ))
        .unwrap();
    }
    let (v, as_private, as_bob) =
        upload_and_play_private(&rt, &d, &alice_dir, &["bob".into()], &bob_dir);
    // The private cloud claims the job (the long poll waits for it).
    let id = ask_and_claim(
        &rt,
        &bob_dir,
        "bob",
        &as_bob,
        &as_private,
        view(v.dims, v.spacing, 6),
    );
    assert!(!fetch_partial(&rt, &as_private, &id).is_empty());

    let path = format!("/v1/private/pixels/{id}");
    let before = rt.block_on(as_private.call(http::Method::POST, &path, b"not pixels".to_vec()));
    assert!(
        matches!(&before, Err(Error::Refused { status: 400, .. })),
        "{before:?}"
    );
    rt.block_on(client::revoke(d.kma.dir(), "bob", &d.public, None))
        .unwrap();
    let after = rt.block_on(as_private.call(http::Method::POST, &path, b"not pixels".to_vec()));
    match &after {
        Err(Error::Refused {
            status: 409,
            reason,
        }) => assert!(reason.contains("revoked"), "{reason}"),
        other => panic!("a revoked user's pre-decryption was not refused: {other:?}"),
    }
    let partial = rt.block_on(as_private.call(
        http::Method::GET,
        &format!("/v1/private/partials/{id}"),
        Vec::new(),
    ));
    assert!(
        matches!(&partial, Err(Error::Refused { status: 409, .. })),
        "{partial:?}"
    );
    // bob himself is refused now, and alice is untouched.
    let r = rt.block_on(as_bob.call(http::Method::GET, &format!("/v1/jobs/{id}"), Vec::new()));
    assert!(
        matches!(&r, Err(Error::Refused { status: 403, .. })),
        "{r:?}"
    );
    let alice = UserClient::new(alice_dir.dir(), &d.public, None).unwrap();
    assert_eq!(rt.block_on(alice.volumes()).unwrap().len(), 1);

    // A render in progress is stopped by its user's revocation: the
    // partial render streaming to the private cloud breaks off, and the
    // job fails.
    let alice_creds = crypt3d_services::pki::Credentials::load(alice_dir.dir()).unwrap();
    let as_alice =
        crypt3d_services::http::Client::new(&alice_creds, &d.public, Role::PublicCloud).unwrap();
    let id = ask_and_claim(
        &rt,
        &alice_dir,
        "alice",
        &as_alice,
        &as_private,
        view(v.dims, v.spacing, 64),
    );
    let (_, st) = rt
        .block_on(as_alice.call_json::<serde_json::Value>(
            http::Method::GET,
            &format!("/v1/jobs/{id}"),
            Vec::new(),
        ))
        .unwrap();
    assert_eq!(st["state"], "streaming", "{st}");
    let stream = {
        let c = as_private.clone();
        let path = format!("/v1/private/partials/{id}");
        rt.spawn(async move { c.call(http::Method::GET, &path, Vec::new()).await })
    };
    std::thread::sleep(Duration::from_millis(300));
    rt.block_on(client::revoke(d.kma.dir(), "alice", &d.public, None))
        .unwrap();
    let got = rt.block_on(stream).unwrap();
    assert!(
        got.is_err(),
        "the stream of a revoked user's render completed"
    );
    // Stopped, not finished: the rays rendered fall short of the image.
    let db = crypt3d_services::db::Db::open(None, &d.root.join("public")).unwrap();
    let row = db
        .tx(|t| {
            t.query(
                "SELECT state, done, total FROM jobs WHERE id = $1",
                &[id.as_str().into()],
            )
        })
        .unwrap();
    let (state, done) = (
        row[0][0].text("state").unwrap(),
        row[0][1].int("done").unwrap(),
    );
    assert_eq!(state, "failed");
    assert!(
        done < 64 * 64,
        "the revoked render ran to its end ({done} rays)"
    );
}

/// An ended job's results are deleted once the retention has passed: the
/// image (private cloud) and the pixels (public cloud) are then refused
/// with 410, and the job reads "expired".
#[test]
fn ended_jobs_results_expire() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let limits = ServerLimits {
        retain: Duration::from_secs(1),
        ..ServerLimits::default()
    };
    let d = start_with(&rt, None, true, limits);
    let mut rng = os_rng().unwrap();
    let alice_dir = UserDir::new(&d.root.join("alice"));
    rt.block_on(client::add_user(
        &d.kma,
        "alice",
        Enrol::New,
        &alice_dir,
        &d.public,
        Some(&d.private),
        &mut rng,
    ))
    .unwrap();
    let packed = d.root.join("pv.3dcv");
    let v = pack(&d, &alice_dir, Layout::PerVoxelE1, &packed);
    let alice = UserClient::new(alice_dir.dir(), &d.public, Some(&d.private)).unwrap();
    rt.block_on(alice.upload("pv", &packed, &[], false))
        .unwrap();
    let done = rt
        .block_on(alice.render_detailed(
            "pv",
            view(v.dims, v.spacing, 4),
            ColourPredecryption::PerPixel,
            [0, 0, 0],
            |_, _, _| {},
        ))
        .unwrap();
    let creds = crypt3d_services::pki::Credentials::load(alice_dir.dir()).unwrap();
    let at_private =
        crypt3d_services::http::Client::new(&creds, &d.private, Role::PrivateCloud).unwrap();
    let at_public =
        crypt3d_services::http::Client::new(&creds, &d.public, Role::PublicCloud).unwrap();
    let image = format!("/v1/images/{}", done.job);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        match rt.block_on(at_private.call(http::Method::GET, &image, Vec::new())) {
            Err(Error::Refused { status: 410, .. }) => break,
            Ok(_) if std::time::Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(200));
            }
            other => panic!("the image did not expire: {other:?}"),
        }
    }
    let pixels = format!("/v1/jobs/{}/pixels", done.job);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        match rt.block_on(at_public.call(http::Method::GET, &pixels, Vec::new())) {
            Err(Error::Refused { status: 410, .. }) => break,
            Ok(_) if std::time::Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(200));
            }
            other => panic!("the pixels did not expire: {other:?}"),
        }
    }
    let (_, j) = rt
        .block_on(at_public.call_json::<serde_json::Value>(
            http::Method::GET,
            &format!("/v1/jobs/{}", done.job),
            Vec::new(),
        ))
        .unwrap();
    assert_eq!(j["state"], "expired", "{j}");
}

/// Alice's per-voxel volume `pv` packed and uploaded (shared with
/// `allowed`), and two clients of the public cloud: as the private cloud
/// (the test holds its certificate and plays it) and as the user whose
/// directory is `user`.
fn upload_and_play_private(
    rt: &tokio::runtime::Runtime,
    d: &Deployment,
    alice_dir: &UserDir,
    allowed: &[String],
    user: &UserDir,
) -> (
    crypt3d_render::Classified,
    crypt3d_services::http::Client,
    crypt3d_services::http::Client,
) {
    let packed = d.root.join("pv.3dcv");
    let v = pack(d, alice_dir, Layout::PerVoxelE1, &packed);
    let alice = UserClient::new(alice_dir.dir(), &d.public, None).unwrap();
    rt.block_on(alice.upload("pv", &packed, allowed, false))
        .unwrap();
    let client = |dir: &Path| {
        let creds = crypt3d_services::pki::Credentials::load(dir).unwrap();
        crypt3d_services::http::Client::new(&creds, &d.public, Role::PublicCloud).unwrap()
    };
    (v, client(&d.root.join("private")), client(user.dir()))
}

/// A public cloud alone (the private cloud played by the test), with
/// alice enrolled: the deployment and alice's directory.
fn public_with_alice(rt: &tokio::runtime::Runtime) -> (Deployment, UserDir) {
    let d = start_opts(rt, None, false);
    let alice_dir = UserDir::new(&d.root.join("alice"));
    rt.block_on(client::add_user(
        &d.kma,
        "alice",
        Enrol::New,
        &alice_dir,
        &d.public,
        None,
        &mut os_rng().unwrap(),
    ))
    .unwrap();
    (d, alice_dir)
}

/// `user` asks (over `client`) for a per-pixel render of volume `pv`,
/// and the private cloud, played by `as_private`, claims the job; its id.
fn ask_and_claim(
    rt: &tokio::runtime::Runtime,
    dir: &UserDir,
    user: &str,
    client: &crypt3d_services::http::Client,
    as_private: &crypt3d_services::http::Client,
    vw: View,
) -> String {
    let (req, _) = dir
        .request(
            user,
            vw,
            ColourPredecryption::PerPixel,
            &mut os_rng().unwrap(),
        )
        .unwrap();
    let (_, j) = rt
        .block_on(client.call_json::<serde_json::Value>(
            http::Method::POST,
            "/v1/volumes/pv/render",
            req,
        ))
        .unwrap();
    let id = j["job"].as_str().unwrap().to_string();
    let (_, n) = rt
        .block_on(as_private.call_json::<serde_json::Value>(
            http::Method::GET,
            "/v1/private/next",
            Vec::new(),
        ))
        .unwrap();
    assert_eq!(n["job"].as_str(), Some(id.as_str()));
    id
}

/// The partial render of job `id`, fetched as the private cloud.
fn fetch_partial(
    rt: &tokio::runtime::Runtime,
    as_private: &crypt3d_services::http::Client,
    id: &str,
) -> Vec<u8> {
    let (status, partial) = rt
        .block_on(as_private.call(
            http::Method::GET,
            &format!("/v1/private/partials/{id}"),
            Vec::new(),
        ))
        .unwrap();
    assert_eq!(status, http::StatusCode::OK);
    partial
}

/// PostgreSQL over TLS: a URL with `sslrootcert=` connects only with TLS,
/// verified against that CA (checked at the server: `pg_stat_ssl`); a
/// CA that did not sign the server's certificate is refused, and so is
/// `sslmode=require` without a CA to verify against.
#[test]
fn postgres_is_reached_over_verified_tls() {
    let dir = tempfile::tempdir().unwrap();
    let e = crypt3d_services::db::Db::open(
        Some("postgres://u@127.0.0.1:1/db?sslmode=require"),
        dir.path(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("sslrootcert"), "{e}");
    let Some(url) = databases("tls").pop().flatten() else {
        return;
    };
    if !url.contains("sslrootcert=") {
        return;
    }
    let db = crypt3d_services::db::Db::open(Some(&url), dir.path()).unwrap();
    let rows = db
        .tx(|t| {
            t.query(
                "SELECT CASE WHEN ssl THEN 'tls' ELSE 'plain' END FROM pg_stat_ssl WHERE pid = pg_backend_pid()",
                &[],
            )
        })
        .unwrap();
    assert_eq!(rows[0][0].text("ssl").unwrap(), "tls");
    // Another CA (a fresh KMA's) does not vouch for the server.
    let mut rng = os_rng().unwrap();
    let kma = Kma::init(
        &dir.path().join("kma"),
        crypt3d_protocol::KeySize::N1024,
        PrimeKind::Plain,
        Profile::Full,
        &mut rng,
    )
    .unwrap();
    Ca::open_or_create(kma.dir()).unwrap();
    let other = kma.dir().join("ca").join("ca.pem");
    let (base, _) = url.split_once("sslrootcert=").unwrap();
    let wrong = format!("{base}sslrootcert={}", other.display());
    let e = crypt3d_services::db::Db::open(Some(&wrong), dir.path()).unwrap_err();
    assert!(e.to_string().contains("connecting"), "{e}");
}

/// The review's pre-decryption oracle (H2), over loopback, against the
/// real endpoint: the private cloud (played by the test, with its
/// certificate) submits `(g, 1)` and `(g·(1 + n), 1)` as pixels of a job it
/// claimed. With a share of the old split, the ratio of the two results
/// would be `1 − x₂·n`, the user's server share modulo `n` (and with any
/// user's `x₁`, the colour master secret); with the KMA's annihilating
/// shares it is exactly 1. A second submission for the job is refused.
#[test]
fn pixel_predecryption_is_no_oracle_on_the_server_share() {
    use crypt3d_core::{
        Params,
        crypto_bigint::{NonZero, Uint},
    };
    use crypt3d_render::messages::{
        Message, PartialRender, PixelPredecryptionRequest, PredecryptedPixels, wire,
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (d, alice_dir) = public_with_alice(&rt);
    let (v, as_private, as_alice) = upload_and_play_private(&rt, &d, &alice_dir, &[], &alice_dir);
    let id = ask_and_claim(
        &rt,
        &alice_dir,
        "alice",
        &as_alice,
        &as_private,
        view(v.dims, v.spacing, 2),
    );
    let partial = PartialRender::decode(&fetch_partial(&rt, &as_private, &id), 1 << 30).unwrap();
    let colour = partial.head().params()[0].clone();
    let pc = Params::<H, L>::from_bytes(&colour).unwrap();
    let n: Uint<L> = pc.n().resize();
    let n2 = NonZero::new(n.widening_mul(&n).0).unwrap();
    let g = pc.g();
    let g1n = g.mul_mod(&n.wrapping_add(&Uint::ONE), &n2);
    let eb = Uint::<L>::BYTES;
    let mut pixels = Vec::new();
    for i in 0..(partial.head().header().width() * partial.head().header().height()) as usize {
        let e1 = if i == 1 { g1n } else { g };
        pixels.extend_from_slice(&e1.to_le_bytes());
        pixels.extend_from_slice(&Uint::<L>::ONE.to_le_bytes());
    }
    let crafted = PixelPredecryptionRequest::encode_wire(&wire::PixelPredecryptionRequest {
        header: partial.head().header().clone().into(),
        colour_params: colour,
        pixels,
    })
    .unwrap();
    let path = format!("/v1/private/pixels/{id}");
    rt.block_on(as_private.call(http::Method::POST, &path, crafted.clone()))
        .unwrap();
    // The one-shot rule: no second set of pixels for the job.
    let again = rt.block_on(as_private.call(http::Method::POST, &path, crafted));
    match &again {
        Err(Error::Refused {
            status: 409,
            reason,
        }) => {
            assert!(reason.contains("already"), "{reason}")
        }
        other => panic!("a second pre-decryption was not refused: {other:?}"),
    }
    let (_, out) = rt
        .block_on(as_alice.call(
            http::Method::GET,
            &format!("/v1/jobs/{id}/pixels"),
            Vec::new(),
        ))
        .unwrap();
    let out = PredecryptedPixels::decode(&out, 1 << 30).unwrap();
    let e2 = |j: usize| {
        let b = &out.pixels()[j * 2 * eb + eb..(j + 1) * 2 * eb];
        Uint::<L>::from_le_slice(b)
    };
    let inv = e2(0).invert_mod(&n2).unwrap();
    let ratio = e2(1).mul_mod(&inv, &n2);
    assert_eq!(
        ratio,
        Uint::ONE,
        "the ratio carries the server share modulo n: the oracle is open"
    );
}

/// Connections past the cap get a clear 503, and the cap frees with the
/// connections that held it.
#[test]
fn connections_past_the_cap_are_refused_with_a_reason() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let limits = ServerLimits {
        max_connections: 1,
        ..ServerLimits::default()
    };
    let d = start_with(&rt, None, false, limits);
    let mut rng = os_rng().unwrap();
    let bob_dir = UserDir::new(&d.root.join("bob"));
    rt.block_on(client::add_user(
        &d.kma,
        "bob",
        Enrol::New,
        &bob_dir,
        &d.public,
        None,
        &mut rng,
    ))
    .unwrap();
    let bob = UserClient::new(bob_dir.dir(), &d.public, None).unwrap();
    let addr = d
        .public
        .trim_start_matches("https://")
        .trim_end_matches('/');
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    // A connection that says nothing holds the one place (once the
    // server has let go of the previous call's connection, which it does
    // a moment after the call returns; until then the idle one is the
    // refused one, and the call is served).
    let reason = loop {
        assert!(std::time::Instant::now() < deadline, "never refused");
        let idle = std::net::TcpStream::connect(addr).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        match rt.block_on(bob.volumes()) {
            Err(Error::Refused {
                status: 503,
                reason,
            }) => break reason,
            Ok(v) => assert!(v.is_empty()),
            Err(e) => panic!("{e}"),
        }
        drop(idle);
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        reason.contains("maximum of 1 connections") && !reason.contains('\n'),
        "{reason}"
    );
    // Once the idle connection is gone, the place is free again.
    loop {
        match rt.block_on(bob.volumes()) {
            Ok(v) => {
                assert!(v.is_empty());
                break;
            }
            Err(Error::Refused { status: 503, .. }) if std::time::Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("{e}"),
        }
    }
}

/// Roles are checked both ways: a client pins the role of the server it
/// expects, so the private cloud answering at the public cloud's address
/// (with its own, valid certificate for that host) gets no request — the
/// KMA's enrolment, which sends server shares, stops at the handshake.
#[test]
fn clients_refuse_a_server_of_another_role() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let d = start(&rt, None);
    let mut rng = os_rng().unwrap();
    let eve_dir = UserDir::new(&d.root.join("eve"));
    let err = rt
        .block_on(client::add_user(
            &d.kma,
            "eve",
            Enrol::New,
            &eve_dir,
            &d.private,
            None,
            &mut rng,
        ))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("is the private cloud, not the public cloud as expected"),
        "{err}"
    );
    assert!(!eve_dir.has_keys());
    // And the other way: the public cloud where the private one should be.
    let err = rt
        .block_on(client::add_user(
            &d.kma,
            "eve",
            Enrol::New,
            &eve_dir,
            &d.public,
            Some(&d.public),
            &mut rng,
        ))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("is the public cloud, not the private cloud as expected"),
        "{err}"
    );
    assert!(!eve_dir.has_keys());
}

/// A private cloud that claims a job and never comes back: the job fails
/// when its lease runs out (the claim says how long it is), with a reason,
/// and frees its place in the user's quota; a renewed lease keeps a job.
#[test]
fn a_vanished_private_clouds_jobs_fail_when_the_lease_runs_out() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let limits = ServerLimits {
        // Long enough for a loaded machine (other tests encrypt volumes
        // beside this one) to keep renewing it every half second.
        lease: Duration::from_secs(5),
        jobs_per_user: 1,
        ..ServerLimits::default()
    };
    let d = start_with(&rt, None, false, limits);
    let mut rng = os_rng().unwrap();
    let alice_dir = UserDir::new(&d.root.join("alice"));
    rt.block_on(client::add_user(
        &d.kma,
        "alice",
        Enrol::New,
        &alice_dir,
        &d.public,
        None,
        &mut rng,
    ))
    .unwrap();
    let (v, as_private, as_alice) = upload_and_play_private(&rt, &d, &alice_dir, &[], &alice_dir);
    let vw = view(v.dims, v.spacing, 2);
    let state = |id: &str| {
        let (_, j) = rt
            .block_on(as_alice.call_json::<serde_json::Value>(
                http::Method::GET,
                &format!("/v1/jobs/{id}"),
                Vec::new(),
            ))
            .unwrap();
        j
    };
    // The second request is made first: on a loaded machine making it
    // can take seconds of the lease of the job it is to be refused beside.
    let (req, _) = alice_dir
        .request("alice", vw, ColourPredecryption::PerPixel, &mut rng)
        .unwrap();
    // Claimed, then kept alive by renewals for longer than the lease.
    let kept = ask_and_claim(&rt, &alice_dir, "alice", &as_alice, &as_private, vw);
    for _ in 0..12 {
        std::thread::sleep(Duration::from_millis(500));
        rt.block_on(as_private.call(
            http::Method::POST,
            &format!("/v1/private/lease/{kept}"),
            Vec::new(),
        ))
        .unwrap();
    }
    let j = state(&kept);
    assert_ne!(j["state"], "failed", "{j}");
    // Its place is taken: a second job is refused.
    let r = rt.block_on(as_alice.call(http::Method::POST, "/v1/volumes/pv/render", req.clone()));
    assert!(
        matches!(&r, Err(Error::Refused { status: 429, reason }) if reason.contains("retry once one has finished")),
        "{r:?}; the kept job: {}",
        state(&kept)
    );
    // The private cloud goes silent: the job fails within a few leases.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let j = loop {
        let j = state(&kept);
        if j["state"] == "failed" {
            break j;
        }
        assert!(std::time::Instant::now() < deadline, "never failed: {j}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let err = j["error"].as_str().unwrap();
    assert!(err.contains("sent no word for 5 s"), "{err}");
    // A late renewal or report is refused, and the place is free again.
    let r = rt.block_on(as_private.call(
        http::Method::POST,
        &format!("/v1/private/lease/{kept}"),
        Vec::new(),
    ));
    assert!(
        matches!(r, Err(Error::Refused { status: 409, .. })),
        "{r:?}"
    );
    rt.block_on(as_alice.call(http::Method::POST, "/v1/volumes/pv/render", req))
        .unwrap();
}

/// A render over the public cloud's sample limit (the finest step on a
/// image) is refused when it is submitted, with the count and the limit,
/// and no job is made for it; within the limit the same request renders.
#[test]
fn an_over_limit_render_is_refused_before_it_is_accepted() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (d, alice_dir) = public_with_alice(&rt);
    let mut rng = os_rng().unwrap();
    let (v, _, as_alice) = upload_and_play_private(&rt, &d, &alice_dir, &[], &alice_dir);
    let mut big = view(v.dims, v.spacing, 512);
    big.step = 0.01;
    let (req, _) = alice_dir
        .request("alice", big, ColourPredecryption::PerSample, &mut rng)
        .unwrap();
    let err = rt
        .block_on(as_alice.call_json::<serde_json::Value>(
            http::Method::POST,
            "/v1/volumes/pv/render",
            req,
        ))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("samples exceed this party's limit of 67108864"),
        "{err}"
    );
    let db = crypt3d_services::db::Db::open(None, &d.root.join("public")).unwrap();
    let jobs = db.tx(|t| t.query("SELECT id FROM jobs", &[])).unwrap();
    assert!(jobs.is_empty(), "a job was made for the refused render");
    // The same volume, a small view: accepted.
    let (req, _) = alice_dir
        .request(
            "alice",
            view(v.dims, v.spacing, 2),
            ColourPredecryption::PerSample,
            &mut rng,
        )
        .unwrap();
    let (status, _) = rt
        .block_on(as_alice.call_json::<serde_json::Value>(
            http::Method::POST,
            "/v1/volumes/pv/render",
            req,
        ))
        .unwrap();
    assert_eq!(status, http::StatusCode::ACCEPTED);
}
