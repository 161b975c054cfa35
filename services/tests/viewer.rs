//! The browser viewer's listener, driven natively as the page drives it:
//! requests signed with the viewer key file, through the private cloud's
//! viewer listener (and its relay to the public cloud), the image
//! decrypted by `crypt3d-viewer` bit-identical to the CLI client's; then
//! the refusals (bad, replayed-elsewhere, stale or foreign signatures, a
//! revoked user).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crypt3d_core::{PrimeKind, Profile};
use crypt3d_format::Layout;
use crypt3d_protocol::{Kma, UserDir, os_rng, outsourcer, users::Enrol};
use crypt3d_render::{Orientation, ViewSpec, messages::ColourPredecryption};
use crypt3d_services::{
    Error,
    client::{self, UserClient, wait_ready},
    common::ServerLimits,
    http::{Client, full, read_answer},
    pki::{Credentials, Role},
    private::{self, PrivateConfig},
    public::{self, PublicConfig},
    viewer::ViewerConfig,
};
use crypt3d_viewer::{
    ViewerKey,
    signing::{CERT_HEADER, SIGNATURE_HEADER, TIME_HEADER, hex},
};
use http::Method;

fn now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs()
}

/// Sends a request to the viewer listener with the three signature
/// headers as given.
fn send_signed(
    rt: &tokio::runtime::Runtime,
    c: &Client,
    (method, url): (Method, &str),
    body: Vec<u8>,
    (cert, time, sig): (&str, &str, &str),
) -> Result<Vec<u8>, Error> {
    let n = body.len() as u64;
    rt.block_on(async {
        let resp = c
            .send_with(
                method,
                url,
                full(body),
                Some(n),
                &[
                    (CERT_HEADER, cert),
                    (TIME_HEADER, time),
                    (SIGNATURE_HEADER, sig),
                ],
            )
            .await?;
        read_answer(resp).await.map(|(_, b)| b)
    })
}

/// A page's request: signed by `key` for `audience` at `time`, sent to
/// the viewer's `/api/AUDIENCE` + `path`.
#[allow(clippy::too_many_arguments)]
fn page_call(
    rt: &tokio::runtime::Runtime,
    c: &Client,
    key: &ViewerKey,
    audience: &str,
    method: Method,
    path: &str,
    body: Vec<u8>,
    time: u64,
) -> Result<Vec<u8>, Error> {
    let sig = key.sign(audience, method.as_str(), path, time, &body);
    let url = format!("/api/{audience}{path}");
    send_signed(
        rt,
        c,
        (method, &url),
        body,
        (&hex(key.cert_der()), &time.to_string(), &sig),
    )
}

fn refused(r: Result<Vec<u8>, Error>, status: u16) -> String {
    match r {
        Err(Error::Refused { status: s, reason }) if s == status => reason,
        other => panic!("expected a {status} refusal, got {other:?}"),
    }
}

/// One deployment: a KMA, both clouds (the private one with its viewer
/// listener and a tap on every byte it receives), alice and bob enrolled,
/// and the page's client.
struct Fixture {
    rt: tokio::runtime::Runtime,
    _tmp: tempfile::TempDir,
    root: std::path::PathBuf,
    rng: crypt3d_protocol::Rng,
    kma: Kma,
    public: String,
    private: String,
    tap: crypt3d_services::http::Tap,
    alice_dir: UserDir,
    bob_dir: UserDir,
    alice_key: ViewerKey,
    bob_key: ViewerKey,
    /// The page's connection to the viewer listener.
    c: Client,
}

fn deployment() -> Fixture {
    // Kept whole: one fixture: the deployment's parties, made in order, each from what the
    // steps before made.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let root = root.as_path();
    let mut rng = os_rng().unwrap();
    // The KMA and both clouds' identities, as every loopback deployment
    // makes them.
    let made = crypt3d_services::deploy::Deployment::create(
        root,
        crypt3d_protocol::KeySize::N1024,
        (PrimeKind::Plain, Profile::Full),
        &["127.0.0.1".to_string()],
        &mut rng,
    )
    .unwrap();
    let kma = Kma::open(made.kma().dir()).unwrap();
    let assets = root.join("assets");
    std::fs::create_dir_all(assets.join("pkg")).unwrap();
    for f in [
        "index.html",
        "viewer.js",
        "decrypt-worker.js",
        "viewer.css",
        "pkg/crypt3d_viewer.js",
        "pkg/crypt3d_viewer_bg.wasm",
    ] {
        std::fs::write(assets.join(f), format!("the file {f}")).unwrap();
    }
    // Every byte the private cloud receives, after TLS, on every
    // connection (its API, its viewer listener, its answers from the
    // public cloud).
    let tap = crypt3d_services::http::Tap::new();
    rt.spawn(public::run(PublicConfig {
        dir: root.join("public"),
        listen: "127.0.0.1:0".into(),
        db: None,
        ready_file: Some(root.join("public.url")),
        limits: ServerLimits::default(),
        scale: None,
        metrics: None,
    }));
    let public = wait_ready(&root.join("public.url"), Duration::from_secs(20)).unwrap();
    rt.spawn(private::run(PrivateConfig {
        dir: root.join("private"),
        listen: "127.0.0.1:0".into(),
        public: public.clone(),
        db: None,
        ready_file: Some(root.join("private.url")),
        limits: ServerLimits::default(),
        viewer: Some(ViewerConfig {
            listen: "127.0.0.1:0".into(),
            assets: assets.clone(),
            ready_file: Some(root.join("viewer.url")),
        }),
        tap: Some(tap.clone()),
        scale: None,
        metrics: None,
    }));
    let private = wait_ready(&root.join("private.url"), Duration::from_secs(20)).unwrap();
    let viewer = wait_ready(&root.join("viewer.url"), Duration::from_secs(20)).unwrap();
    let (alice_dir, bob_dir) = (
        UserDir::new(&root.join("alice")),
        UserDir::new(&root.join("bob")),
    );
    for (name, dir) in [("alice", &alice_dir), ("bob", &bob_dir)] {
        rt.block_on(client::add_user(
            &kma,
            name,
            Enrol::New,
            dir,
            &public,
            Some(&private),
            &mut rng,
        ))
        .unwrap();
    }
    let key_bytes = std::fs::read(bob_dir.viewer_key_path()).unwrap();
    let bob_key = ViewerKey::from_bytes(&key_bytes).unwrap();
    let alice_key =
        ViewerKey::from_bytes(&std::fs::read(alice_dir.viewer_key_path()).unwrap()).unwrap();
    assert_eq!(bob_key.user(), "bob");
    assert!(!format!("{bob_key:?}").contains("signing"));
    // The page's client has no certificate the listener asks for; bob's
    // TLS identity here only makes it trust the deployment's CA.
    let c = Client::new(
        &Credentials::load(bob_dir.dir()).unwrap(),
        &viewer,
        Role::PrivateCloud,
    )
    .unwrap();

    Fixture {
        rt,
        root: root.to_path_buf(),
        _tmp: tmp,
        rng,
        kma,
        public,
        private,
        tap,
        alice_dir,
        bob_dir,
        alice_key,
        bob_key,
        c,
    }
}

impl Fixture {
    /// A page's request signed by `key` for `audience` at `time`.
    fn page(
        &self,
        key: &ViewerKey,
        audience: &str,
        (method, path): (Method, &str),
        body: Vec<u8>,
        time: u64,
    ) -> Result<Vec<u8>, Error> {
        page_call(&self.rt, &self.c, key, audience, method, path, body, time)
    }

    fn list(&self, key: &ViewerKey, audience: &str, time: u64) -> Result<Vec<u8>, Error> {
        self.page(
            key,
            audience,
            (Method::GET, "/v1/volumes"),
            Vec::new(),
            time,
        )
    }
}

#[test]
fn the_page_is_served_with_its_hardening_headers() {
    let fx = deployment();
    // The page itself, with its hardening headers.
    let resp = fx
        .rt
        .block_on(fx.c.send(Method::GET, "/", full(Vec::new()), Some(0)))
        .unwrap();
    assert_eq!(resp.status(), 200);
    let csp = resp.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(csp.contains("connect-src 'self'"), "{csp}");
    assert_eq!(
        fx.rt.block_on(read_answer(resp)).unwrap().1,
        b"the file index.html"
    );
}

/// Anything but the page's files (by GET) and the signed API under
/// `/api/private/` or `/api/public/` is one 404 naming the page, hardened
/// like every answer.
#[test]
fn unknown_pages_methods_and_audiences_get_one_hardened_404() {
    let fx = deployment();
    for (method, path) in [
        (Method::GET, "/nosuch.html"),
        (Method::POST, "/"),
        (Method::DELETE, "/viewer.js"),
        (Method::GET, "/api/kma/v1/volumes"),
        (Method::GET, "/api/public"),
    ] {
        let resp = fx
            .rt
            .block_on(fx.c.send(method.clone(), path, full(Vec::new()), Some(0)))
            .unwrap();
        assert_eq!(resp.status(), 404, "{method} {path}");
        assert_eq!(resp.headers()["x-frame-options"], "DENY", "{method} {path}");
        let refusal = fx.rt.block_on(read_answer(resp)).unwrap_err().to_string();
        assert!(refusal.contains("no page"), "{method} {path}: {refusal}");
    }
}

/// alice packs the phantom in `layout` and uploads it as `name` for bob.
fn upload_phantom(fx: &mut Fixture, layout: Layout, name: &str) {
    let alice = UserClient::new(fx.alice_dir.dir(), &fx.public, None).unwrap();
    let outsourcer::Prepared {
        volume: v,
        metadata,
        ..
    } = outsourcer::prepare(
        &outsourcer::Source::Phantom(10),
        &outsourcer::Looks::default(),
    )
    .unwrap();
    let packed = fx.root.join(format!("{name}.3dcv"));
    outsourcer::pack(
        &v,
        &fx.alice_dir,
        ("alice", outsourcer::Ingest::TwoStage),
        layout,
        &metadata,
        &packed,
        &mut fx.rng,
        |_, _| {},
    )
    .unwrap();
    fx.rt
        .block_on(alice.upload(name, &packed, &["bob".into()], false))
        .unwrap();
}

/// What the page's catalogue says of volume `name`: dimensions, spacing
/// and orientation.
fn listed(fx: &Fixture, name: &str) -> ([u32; 3], [f32; 3], Option<String>) {
    let listed: serde_json::Value =
        serde_json::from_slice(&fx.list(&fx.bob_key, "public", now()).unwrap()).unwrap();
    let entry = listed["volumes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == name)
        .unwrap_or_else(|| panic!("{name} not listed: {listed}"))
        .clone();
    (
        serde_json::from_value(entry["dims"].clone()).unwrap(),
        serde_json::from_value(entry["spacing"].clone()).unwrap(),
        entry["orientation"].as_str().map(String::from),
    )
}

/// bob's page follows job `id` by long poll until it ends; its last state.
fn follow(fx: &Fixture, id: &str) -> String {
    let mut state = String::new();
    for _ in 0..300 {
        let path = format!("/v1/jobs/{id}?after={state}&wait_ms=1000");
        let body = fx
            .page(
                &fx.bob_key,
                "public",
                (Method::GET, &path),
                Vec::new(),
                now(),
            )
            .unwrap();
        let j: serde_json::Value = serde_json::from_slice(&body).unwrap();
        state = j["state"].as_str().unwrap().to_string();
        if state == "finished" || state == "failed" {
            break;
        }
    }
    state
}

/// Through the page, as the browser drives it: bob's view of alice's
/// volume in `layout`, decrypted by the viewer's code bit for bit as the
/// CLI's client decrypts the same view; neither request's permutation
/// seed reaches the private cloud, though the page's request passes
/// through it; another request's image, and alice's key, are refused.
fn the_page_renders(layout: Layout, name: &str, per_pixel: bool) {
    // Kept whole: one scenario as the page drives it; each step uses the request, job and image
    // the steps before made.
    let mut fx = deployment();
    upload_phantom(&mut fx, layout, name);
    let bob = UserClient::new(fx.bob_dir.dir(), &fx.public, Some(&fx.private)).unwrap();
    // The page lists what bob may render, asks for a view …
    let (dims, spacing, orientation) = listed(&fx, name);
    let spec = ViewSpec {
        azimuth: 25.0,
        elevation: 10.0,
        width: 12,
        height: 12,
        ..ViewSpec::default()
    };
    let request = |key: &ViewerKey, seed: u8| {
        let mut seed = [seed; 32];
        let r = key
            .request(
                &spec,
                dims,
                spacing,
                orientation.as_deref(),
                layout.into(),
                &mut seed,
            )
            .unwrap();
        assert_eq!(seed, [0; 32], "the seed is zeroized");
        r
    };
    let (req, pending) = request(&fx.bob_key, u8::from(per_pixel) + 7);
    let path = format!("/v1/volumes/{name}/render");
    let post = |req: Vec<u8>| fx.page(&fx.bob_key, "public", (Method::POST, &path), req, now());
    let job: serde_json::Value = serde_json::from_slice(&post(req.clone()).unwrap()).unwrap();
    let id = job["job"].as_str().unwrap().to_string();
    // The same signed request again (a replay) makes no second job.
    let again = post(req);
    assert!(again.is_err(), "{again:?}");
    // … follows the job, fetches and decrypts.
    assert_eq!(follow(&fx, &id), "finished");
    let get = |audience: &str, path: String| {
        fx.page(
            &fx.bob_key,
            audience,
            (Method::GET, &path),
            Vec::new(),
            now(),
        )
        .unwrap()
    };
    let image = get("private", format!("/v1/images/{id}"));
    let pixels = per_pixel.then(|| get("public", format!("/v1/jobs/{id}/pixels")));
    assert_eq!(pending.per_pixel(), per_pixel);
    let page_seed = *pending.seed();
    let img = fx
        .bob_key
        .decrypt(pending, &image, pixels.as_deref(), [0, 0, 0])
        .unwrap();
    // The CLI's client, same view: the same pixels.
    let o = Orientation::from_text_or_identity(orientation.as_deref());
    let view = spec.view(crypt3d_render::sampling::physical_extent(dims, spacing), &o);
    let mode = if per_pixel {
        ColourPredecryption::PerPixel
    } else {
        ColourPredecryption::PerSample
    };
    let cli = fx
        .rt
        .block_on(bob.render_detailed(name, view, mode, [0, 0, 0], |_, _, _| {}))
        .unwrap();
    assert!(
        img == cli.image,
        "{name}: the page's image differs from the CLI's"
    );
    // The review's H1: neither request's permutation seed is among the
    // bytes the private cloud received, though the page's request
    // passed through it (its magic is there: the tap sees requests).
    let seen = fx.tap.bytes();
    assert!(
        seen.windows(4).any(|w| w == b"3DRQ"),
        "the tap did not see the relayed request"
    );
    for (who, s) in [("page", page_seed), ("CLI", cli.pending.seed().0)] {
        assert!(
            !seen.windows(32).any(|w| w == s),
            "{name}: the private cloud received the {who} request's seed"
        );
    }
    assert!(
        img.pixels.iter().any(|p| p[..3] != [0, 0, 0]),
        "{name}: an empty image"
    );
    // Another request's image is refused before any decryption.
    let (_, other) = request(&fx.bob_key, u8::from(per_pixel) + 9);
    let e = fx
        .bob_key
        .decrypt(other, &image, pixels.as_deref(), [0, 0, 0])
        .unwrap_err();
    assert!(e.to_string().contains("another request"), "{e}");
    // alice's key cannot decrypt bob's image.
    let (_, hers) = request(&fx.alice_key, u8::from(per_pixel) + 1);
    assert!(
        fx.alice_key
            .decrypt(hers, &image, pixels.as_deref(), [0, 0, 0])
            .is_err()
    );
}

#[test]
fn the_page_renders_a_shared_layout_view_bit_exact() {
    the_page_renders(Layout::SharedE1, "shared", false);
}

#[test]
fn the_page_renders_a_per_voxel_view_bit_exact_with_pixels_pre_decrypted() {
    the_page_renders(Layout::PerVoxelE1, "pervoxel", true);
}

#[test]
fn forged_stale_misdirected_and_foreign_signatures_are_refused() {
    // Kept whole: one table of refusals over one deployment; each case is a few lines.
    let fx = deployment();
    // Forged and misdirected signatures.
    let list = |key: &ViewerKey, audience: &str, time: u64| {
        page_call(
            &fx.rt,
            &fx.c,
            key,
            audience,
            Method::GET,
            "/v1/volumes",
            Vec::new(),
            time,
        )
    };
    // Signed for the private cloud, sent to the public one.
    let sig = fx.bob_key.sign("private", "GET", "/v1/volumes", now(), b"");
    let r = send_signed(
        &fx.rt,
        &fx.c,
        (Method::GET, "/api/public/v1/volumes"),
        Vec::new(),
        (&hex(fx.bob_key.cert_der()), &now().to_string(), &sig),
    );
    assert!(refused(r, 401).contains("does not verify"));
    // bob's certificate with alice's signature.
    let sig = fx
        .alice_key
        .sign("public", "GET", "/v1/volumes", now(), b"");
    let r = send_signed(
        &fx.rt,
        &fx.c,
        (Method::GET, "/api/public/v1/volumes"),
        Vec::new(),
        (&hex(fx.bob_key.cert_der()), &now().to_string(), &sig),
    );
    assert!(refused(r, 401).contains("does not verify"));
    // Stale.
    assert!(refused(list(&fx.bob_key, "public", now() - 3600), 401).contains("clock"));
    // No signature at all.
    let r = fx.rt.block_on(async {
        let resp =
            fx.c.send(
                Method::GET,
                "/api/public/v1/volumes",
                full(Vec::new()),
                Some(0),
            )
            .await?;
        read_answer(resp).await.map(|(_, b)| b)
    });
    assert!(refused(r, 401).contains("no x-3dcrypt-cert"));
    // alice may not ask for a render in bob's name.
    let mut seed = [3u8; 32];
    let (bobs, _) = fx
        .bob_key
        .request(
            &ViewSpec {
                width: 4,
                height: 4,
                ..ViewSpec::default()
            },
            [10; 3],
            [1.0; 3],
            None,
            Layout::SharedE1.into(),
            &mut seed,
        )
        .unwrap();
    let r = page_call(
        &fx.rt,
        &fx.c,
        &fx.alice_key,
        "public",
        Method::POST,
        "/v1/volumes/shared/render",
        bobs,
        now(),
    );
    refused(r, 403);
    // The public cloud's other endpoints are out of the viewer's reach.
    refused(
        page_call(
            &fx.rt,
            &fx.c,
            &fx.bob_key,
            "public",
            Method::GET,
            "/v1/private/next",
            Vec::new(),
            now(),
        ),
        404,
    );
}

#[test]
fn a_revoked_users_signed_requests_are_refused() {
    let fx = deployment();
    // Revoked: every signed request of bob's is refused.
    fx.rt
        .block_on(client::revoke(
            fx.kma.dir(),
            "bob",
            &fx.public,
            Some(&fx.private),
        ))
        .unwrap();
    refused(fx.list(&fx.bob_key, "public", now()), 403);
    refused(
        page_call(
            &fx.rt,
            &fx.c,
            &fx.bob_key,
            "private",
            Method::GET,
            "/v1/jobs/00000000000000000000000000000000",
            Vec::new(),
            now(),
        ),
        403,
    );
    assert!(fx.list(&fx.alice_key, "public", now()).is_ok());
}
