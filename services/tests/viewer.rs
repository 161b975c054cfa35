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
use crypt3d_protocol::{Kma, UserDir, os_rng, outsourcer};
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

const H: usize = 16;
const L: usize = 32;
const W: usize = 34;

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

#[test]
fn the_page_renders_bit_exact_and_forged_requests_are_refused() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let mut rng = os_rng().unwrap();
    let kma =
        Kma::init::<H, L>(&root.join("kma"), PrimeKind::Plain, Profile::Full, &mut rng).unwrap();
    let hosts = vec!["127.0.0.1".to_string()];
    for (role, dir) in [
        (Role::PublicCloud, "public"),
        (Role::PrivateCloud, "private"),
    ] {
        client::issue_server(kma.dir(), role, &root.join(dir), &hosts, false).unwrap();
    }
    let assets = root.join("assets");
    std::fs::create_dir_all(assets.join("pkg")).unwrap();
    for f in [
        "index.html",
        "viewer.js",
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
    }));
    let private = wait_ready(&root.join("private.url"), Duration::from_secs(20)).unwrap();
    let viewer = wait_ready(&root.join("viewer.url"), Duration::from_secs(20)).unwrap();
    let (alice_dir, bob_dir) = (
        UserDir::new(&root.join("alice")),
        UserDir::new(&root.join("bob")),
    );
    for (name, dir) in [("alice", &alice_dir), ("bob", &bob_dir)] {
        rt.block_on(client::add_user::<H, L, W>(
            &kma,
            name,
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

    // The page itself, with its hardening headers.
    let resp = rt
        .block_on(c.send(Method::GET, "/", full(Vec::new()), Some(0)))
        .unwrap();
    assert_eq!(resp.status(), 200);
    let csp = resp.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(csp.contains("connect-src 'self'"), "{csp}");
    assert_eq!(
        rt.block_on(read_answer(resp)).unwrap().1,
        b"the file index.html"
    );

    let alice = UserClient::new(alice_dir.dir(), &public, None).unwrap();
    let bob = UserClient::new(bob_dir.dir(), &public, Some(&private)).unwrap();
    for (layout, name, per_pixel) in [
        (Layout::SharedE1, "shared", false),
        (Layout::PerVoxelE1, "pervoxel", true),
    ] {
        let outsourcer::Prepared {
            volume: v,
            metadata,
            ..
        } = outsourcer::prepare(
            &outsourcer::Source::Phantom(10),
            &outsourcer::Looks::default(),
        )
        .unwrap();
        let packed = root.join(format!("{name}.3dcv"));
        outsourcer::pack::<H, L, W>(
            &v,
            &alice_dir,
            ("alice", outsourcer::Ingest::TwoStage),
            layout,
            &metadata,
            &packed,
            &mut rng,
            |_, _| {},
        )
        .unwrap();
        rt.block_on(alice.upload(name, &packed, &["bob".into()], false))
            .unwrap();

        // The page lists what bob may render …
        let listed: serde_json::Value = serde_json::from_slice(
            &page_call(
                &rt,
                &c,
                &bob_key,
                "public",
                Method::GET,
                "/v1/volumes",
                Vec::new(),
                now(),
            )
            .unwrap(),
        )
        .unwrap();
        let entry = listed["volumes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .unwrap_or_else(|| panic!("{name} not listed: {listed}"))
            .clone();
        let dims: [u32; 3] = serde_json::from_value(entry["dims"].clone()).unwrap();
        let spacing: [f32; 3] = serde_json::from_value(entry["spacing"].clone()).unwrap();
        let orientation = entry["orientation"].as_str().map(String::from);
        // … asks for a view …
        let spec = ViewSpec {
            azimuth: 25.0,
            elevation: 10.0,
            width: 12,
            height: 12,
            ..ViewSpec::default()
        };
        let mut seed = [u8::from(per_pixel) + 7; 32];
        let (req, pending) = bob_key
            .request(
                &spec,
                dims,
                spacing,
                orientation.as_deref(),
                per_pixel,
                &mut seed,
            )
            .unwrap();
        assert_eq!(seed, [0; 32], "the seed is zeroized");
        let path = format!("/v1/volumes/{name}/render");
        let job: serde_json::Value = serde_json::from_slice(
            &page_call(
                &rt,
                &c,
                &bob_key,
                "public",
                Method::POST,
                &path,
                req.clone(),
                now(),
            )
            .unwrap(),
        )
        .unwrap();
        let id = job["job"].as_str().unwrap().to_string();
        // The same signed request again (a replay) makes no second job.
        let again = page_call(&rt, &c, &bob_key, "public", Method::POST, &path, req, now());
        assert!(again.is_err(), "{again:?}");
        // … follows the job …
        let mut state = String::new();
        for _ in 0..300 {
            let j: serde_json::Value = serde_json::from_slice(
                &page_call(
                    &rt,
                    &c,
                    &bob_key,
                    "public",
                    Method::GET,
                    &format!("/v1/jobs/{id}?after={state}&wait_ms=1000"),
                    Vec::new(),
                    now(),
                )
                .unwrap(),
            )
            .unwrap();
            state = j["state"].as_str().unwrap().to_string();
            if state == "finished" || state == "failed" {
                break;
            }
        }
        assert_eq!(state, "finished");
        // … fetches and decrypts.
        let image = page_call(
            &rt,
            &c,
            &bob_key,
            "private",
            Method::GET,
            &format!("/v1/images/{id}"),
            Vec::new(),
            now(),
        )
        .unwrap();
        let pixels = per_pixel.then(|| {
            page_call(
                &rt,
                &c,
                &bob_key,
                "public",
                Method::GET,
                &format!("/v1/jobs/{id}/pixels"),
                Vec::new(),
                now(),
            )
            .unwrap()
        });
        assert_eq!(pending.per_pixel(), per_pixel);
        let page_seed = *pending.seed();
        let img = bob_key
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
        let cli = rt
            .block_on(bob.render_detailed(name, view, mode, [0, 0, 0], |_, _, _| {}))
            .unwrap();
        assert!(
            img == cli.image,
            "{name}: the page's image differs from the CLI's"
        );
        // The review's H1: neither request's permutation seed is among the
        // bytes the private cloud received, though the page's request
        // passed through it (its magic is there: the tap sees requests).
        let seen = tap.bytes();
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
        let mut seed = [u8::from(per_pixel) + 9; 32];
        let (_, other) = bob_key
            .request(
                &spec,
                dims,
                spacing,
                orientation.as_deref(),
                per_pixel,
                &mut seed,
            )
            .unwrap();
        let e = bob_key
            .decrypt(other, &image, pixels.as_deref(), [0, 0, 0])
            .unwrap_err();
        assert!(e.to_string().contains("another request"), "{e}");
        // alice's key cannot decrypt bob's image.
        let mut seed = [u8::from(per_pixel) + 1; 32];
        let (_, hers) = alice_key
            .request(
                &spec,
                dims,
                spacing,
                orientation.as_deref(),
                per_pixel,
                &mut seed,
            )
            .unwrap();
        assert!(
            alice_key
                .decrypt(hers, &image, pixels.as_deref(), [0, 0, 0])
                .is_err()
        );
    }

    // Forged and misdirected signatures.
    let list = |key: &ViewerKey, audience: &str, time: u64| {
        page_call(
            &rt,
            &c,
            key,
            audience,
            Method::GET,
            "/v1/volumes",
            Vec::new(),
            time,
        )
    };
    // Signed for the private cloud, sent to the public one.
    let sig = bob_key.sign("private", "GET", "/v1/volumes", now(), b"");
    let r = send_signed(
        &rt,
        &c,
        (Method::GET, "/api/public/v1/volumes"),
        Vec::new(),
        (&hex(bob_key.cert_der()), &now().to_string(), &sig),
    );
    assert!(refused(r, 401).contains("does not verify"));
    // bob's certificate with alice's signature.
    let sig = alice_key.sign("public", "GET", "/v1/volumes", now(), b"");
    let r = send_signed(
        &rt,
        &c,
        (Method::GET, "/api/public/v1/volumes"),
        Vec::new(),
        (&hex(bob_key.cert_der()), &now().to_string(), &sig),
    );
    assert!(refused(r, 401).contains("does not verify"));
    // Stale.
    assert!(refused(list(&bob_key, "public", now() - 3600), 401).contains("clock"));
    // No signature at all.
    let r = rt.block_on(async {
        let resp = c
            .send(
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
    let (bobs, _) = bob_key
        .request(
            &ViewSpec {
                width: 4,
                height: 4,
                ..ViewSpec::default()
            },
            [10; 3],
            [1.0; 3],
            None,
            false,
            &mut seed,
        )
        .unwrap();
    let r = page_call(
        &rt,
        &c,
        &alice_key,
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
            &rt,
            &c,
            &bob_key,
            "public",
            Method::GET,
            "/v1/private/next",
            Vec::new(),
            now(),
        ),
        404,
    );

    // Revoked: every signed request of bob's is refused.
    rt.block_on(client::revoke(kma.dir(), "bob", &public, Some(&private)))
        .unwrap();
    refused(list(&bob_key, "public", now()), 403);
    refused(
        page_call(
            &rt,
            &c,
            &bob_key,
            "private",
            Method::GET,
            "/v1/jobs/00000000000000000000000000000000",
            Vec::new(),
            now(),
        ),
        403,
    );
    assert!(list(&alice_key, "public", now()).is_ok());
}
