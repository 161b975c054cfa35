//! The browser viewer's listener at the private cloud (`serve private
//! --viewer-listen`): the page, its script and its WebAssembly, and the
//! viewer's API, over HTTPS with the private cloud's certificate but no
//! client certificate (a browser has none); every API request is signed
//! in the page instead ([`crate::signed`]).
//!
//! | path | what |
//! |---|---|
//! | `GET /`, `/viewer.js`, `/decrypt-worker.js`, `/viewer.css`, `/pkg/crypt3d_viewer.js`, `/pkg/crypt3d_viewer_bg.wasm` | the page (from `--viewer-assets`, read once at start) |
//! | `/api/private/v1/jobs/ID`, `/api/private/v1/images/ID` | this cloud's user endpoints, signed for `private` |
//! | `/api/public/v1/...` | the public cloud's user endpoints, signed for `public`: checked here, then passed on to `/v1/relay/v1/...` where the public cloud checks the signature again |
//!
//! Every answer forbids caching, framing, sniffing and referrers; the
//! page's content security policy lets it load only its own script and
//! WebAssembly (in the page and in its decryption workers) and talk only
//! to this origin.

use std::{path::PathBuf, sync::Arc};

use bytes::Bytes;
use crypt3d_render::messages::MAX_REQUEST_BYTES;
use http::{HeaderValue, StatusCode, header};
use http_body_util::BodyExt;
use hyper::body::Incoming;
use tokio::{sync::watch, task::JoinHandle};

use crate::{
    Error, Result, common,
    http::{self as h, Response, bytes_response, full, refuse},
    pki::Credentials,
    private::PrivateServer,
    signed,
};

/// How the private cloud serves the browser viewer.
#[derive(Debug, Clone)]
pub struct ViewerConfig {
    /// `HOST:PORT` to listen on (port 0: any free port).
    pub listen: String,
    /// The folder of the built page (`viewer/web` after
    /// `scripts/build-viewer.sh`).
    pub assets: PathBuf,
    /// Where to write the page's URL once it accepts connections.
    pub ready_file: Option<PathBuf>,
}

/// The page's files: URL path, file under the assets folder, type.
const FILES: [(&str, &str, &str); 6] = [
    ("/", "index.html", "text/html; charset=utf-8"),
    ("/viewer.js", "viewer.js", "text/javascript; charset=utf-8"),
    (
        "/decrypt-worker.js",
        "decrypt-worker.js",
        "text/javascript; charset=utf-8",
    ),
    ("/viewer.css", "viewer.css", "text/css; charset=utf-8"),
    (
        "/pkg/crypt3d_viewer.js",
        "pkg/crypt3d_viewer.js",
        "text/javascript; charset=utf-8",
    ),
    (
        "/pkg/crypt3d_viewer_bg.wasm",
        "pkg/crypt3d_viewer_bg.wasm",
        "application/wasm",
    ),
];

/// Largest page file read.
const MAX_ASSET: u64 = 32 << 20;

/// The page's content security policy: its own script and WebAssembly
/// only, requests to its own origin only, images from its canvas.
pub const CSP: &str = "default-src 'none'; script-src 'self' 'wasm-unsafe-eval'; \
    connect-src 'self'; style-src 'self'; img-src 'self' blob: data:; \
    base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

struct Assets(Vec<(&'static str, &'static str, Bytes)>);

impl Assets {
    fn load(dir: &std::path::Path) -> Result<Self> {
        let mut files = Vec::new();
        for (path, file, kind) in FILES {
            let p = dir.join(file);
            if !p.exists() {
                return Err(Error::Config(format!(
                    "the viewer's page is not built: {} is missing (scripts/build-viewer.sh \
                     builds it)",
                    p.display()
                )));
            }
            let bytes = crypt3d_protocol::fsio::read_limited(&p, "viewer page file", MAX_ASSET)?;
            files.push((path, kind, Bytes::from(bytes)));
        }
        Ok(Self(files))
    }
}

fn harden(mut r: Response) -> Response {
    let h = r.headers_mut();
    for (k, v) in [
        ("content-security-policy", CSP),
        ("x-content-type-options", "nosniff"),
        ("referrer-policy", "no-referrer"),
        ("cache-control", "no-store"),
        ("x-frame-options", "DENY"),
        ("cross-origin-opener-policy", "same-origin"),
        ("cross-origin-resource-policy", "same-origin"),
    ] {
        h.insert(k, HeaderValue::from_static(v));
    }
    r
}

/// Binds the viewer's listener and serves it until `shutdown`.
pub(crate) async fn start(
    server: Arc<PrivateServer>,
    creds: &Credentials,
    config: &ViewerConfig,
    shutdown: watch::Receiver<bool>,
    tap: Option<crate::http::Tap>,
) -> Result<JoinHandle<()>> {
    let assets = Arc::new(Assets::load(&config.assets)?);
    let tls = creds.server_config_without_client_auth()?;
    let (listener, url) = common::bind(&config.listen, config.ready_file.as_deref()).await?;
    tracing::info!(%url, "browser viewer serving");
    let (grace, timeouts, max_connections) = (
        server.limits().grace,
        server.limits().timeouts,
        server.limits().max_connections,
    );
    let router = router(Gateway { server, assets });
    Ok(tokio::spawn(h::serve_tapped(
        listener,
        tls,
        move |_, req: hyper::Request<Incoming>| {
            let router = router.clone();
            async move {
                use tower::ServiceExt as _;
                match router.oneshot(req.map(axum::body::Body::new)).await {
                    Ok(r) => r.map(|b| b.map_err(std::io::Error::other).boxed_unsync()),
                    Err(e) => match e {},
                }
            }
        },
        shutdown,
        grace,
        timeouts,
        max_connections,
        tap,
    )))
}

/// What the listener's handlers share.
#[derive(Clone)]
struct Gateway {
    server: Arc<PrivateServer>,
    assets: Arc<Assets>,
}

/// The listener's route table: the page's files (GET), the signed API
/// under `/api/{audience}/`, and one refusal for anything else; every
/// answer hardened.
fn router(g: Gateway) -> axum::Router {
    use axum::routing::{any, get};
    let mut r = axum::Router::new();
    for (path, kind, bytes) in g.assets.0.iter().cloned() {
        r = r.route(
            path,
            get(move || async move { bytes_response(StatusCode::OK, kind, bytes) })
                .fallback(no_page),
        );
    }
    r.route("/api/{audience}/{*rest}", any(handle))
        .fallback(no_page)
        .layer(axum::middleware::map_response(
            |r: axum::response::Response| async move {
                harden(r.map(|b| b.map_err(std::io::Error::other).boxed_unsync()))
            },
        ))
        .with_state(g)
}

async fn no_page(uri: http::Uri) -> h::Refusal {
    refuse(StatusCode::NOT_FOUND, format!("no page {}", uri.path()))
}

/// `/api/{audience}/...`: the body read (bounded), then [`api`].
async fn handle(
    axum::extract::State(g): axum::extract::State<Gateway>,
    axum::extract::Path((audience, _)): axum::extract::Path<(String, String)>,
    req: axum::extract::Request,
) -> Response {
    let audience = match audience.as_str() {
        "private" => "private",
        "public" => "public",
        _ => return no_page(req.uri().clone()).await.response(),
    };
    let prefix_len = "/api/".len() + audience.len();
    let inner = req
        .uri()
        .path_and_query()
        .map_or("", |p| p.as_str())
        .get(prefix_len..)
        .unwrap_or("")
        .to_string();
    let t = std::time::Instant::now();
    let (parts, body) = req.into_parts();
    let body = match h::read_body(
        body,
        MAX_REQUEST_BYTES as u64,
        g.server.limits().timeouts.idle,
    )
    .await
    {
        Ok(b) => b,
        Err(r) => return r.response(),
    };
    let r = api(&g.server, audience, &inner, &parts, &body).await;
    tracing::info!(audience, method = %parts.method, path = %inner, status = r.status().as_u16(), ms = t.elapsed().as_millis() as u64, "viewer request");
    r
}

async fn api(
    server: &Arc<PrivateServer>,
    audience: &str,
    inner: &str,
    parts: &http::request::Parts,
    body: &[u8],
) -> Response {
    if !inner.starts_with("/v1/") {
        return refuse(
            StatusCode::NOT_FOUND,
            format!("the viewer cannot call {inner}"),
        )
        .response();
    }
    let peer = match signed::verify(
        &parts.headers,
        (audience, parts.method.as_str(), inner),
        body,
        server.anchors(),
    ) {
        Ok(p) => p,
        Err(r) => return r.response(),
    };
    if audience == "private" {
        return server.viewer_call(peer, &parts.method, inner).await;
    }
    // A user this cloud does not serve (never enrolled, revoked) is refused
    // here, so nothing unauthenticated is passed on (this cloud's own
    // endpoints above check it themselves).
    if let Err(r) = server.serves(&peer) {
        return r.response();
    }
    let headers: Vec<(&str, &str)> = signed::HEADERS
        .iter()
        .filter_map(|k| Some((*k, parts.headers.get(*k)?.to_str().ok()?)))
        .collect();
    let sent = server
        .public()
        .send_with(
            parts.method.clone(),
            &format!("/v1/relay{inner}"),
            full(body.to_vec()),
            Some(body.len() as u64),
            &headers,
        )
        .await;
    match sent {
        Ok(resp) => {
            let (p, b) = resp.into_parts();
            let mut out = hyper::Response::new(b.map_err(std::io::Error::other).boxed_unsync());
            *out.status_mut() = p.status;
            for k in [header::CONTENT_TYPE, header::CONTENT_LENGTH] {
                if let Some(v) = p.headers.get(&k) {
                    out.headers_mut().insert(k, v.clone());
                }
            }
            out
        }
        Err(e) => refuse(
            StatusCode::BAD_GATEWAY,
            format!("the public cloud cannot be reached: {e}"),
        )
        .response(),
    }
}
