//! HTTPS plumbing shared by both servers and the client: TLS 1.3 with
//! client certificates on every connection, the authenticated peer handed
//! to the handler with each request, bounded bodies with idle timeouts,
//! a plain-HTTP probe answered with a clear refusal, and graceful
//! shutdown.

use std::{
    convert::Infallible, future::Future, net::SocketAddr, path::Path, sync::Arc, time::Duration,
};

use bytes::Bytes;
use futures_util::TryStreamExt;
use http::{Method, StatusCode, header};
use http_body_util::{BodyExt, Full, StreamBody, combinators::UnsyncBoxBody};
use hyper::body::{Frame, Incoming};
use hyper_util::rt::{TokioIo, TokioTimer};
use rustls::{ClientConfig, ServerConfig, pki_types::ServerName};
use tokio::{
    io::AsyncWriteExt,
    net::{TcpListener, TcpStream},
    sync::{Semaphore, watch},
};
use tokio_rustls::{TlsAcceptor, TlsConnector};

use crate::{
    Error, Result,
    pki::{Credentials, Peer, peer_of},
};

/// A request or response body.
pub type Body = UnsyncBoxBody<Bytes, std::io::Error>;
/// What a handler returns.
pub type Response = hyper::Response<Body>;

/// A record of every byte a party reads from its connections, after TLS
/// (request heads and bodies it serves, answers it receives as a client):
/// what the party *receives*, for a test or an audit to search (the
/// private cloud must never receive a permutation seed: SECURITY.md). It
/// keeps everything in memory, so it is for tests and short audits only.
#[derive(Debug, Clone, Default)]
pub struct Tap(Arc<std::sync::Mutex<Vec<u8>>>);

impl Tap {
    /// An empty record.
    pub fn new() -> Self {
        Self::default()
    }

    /// Everything recorded so far, in arrival order (connections
    /// interleaved).
    pub fn bytes(&self) -> Vec<u8> {
        self.0.lock().map(|b| b.clone()).unwrap_or_default()
    }

    fn record(&self, b: &[u8]) {
        if let Ok(mut v) = self.0.lock() {
            v.extend_from_slice(b);
        }
    }
}

/// A stream whose reads are copied into a [`Tap`] (when there is one).
struct Tapped<S> {
    inner: S,
    tap: Option<Tap>,
}

impl<S: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for Tapped<S> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let r = std::pin::Pin::new(&mut self.inner).poll_read(cx, buf);
        if let (std::task::Poll::Ready(Ok(())), Some(tap)) = (&r, &self.tap) {
            tap.record(&buf.filled()[before..]);
        }
        r
    }
}

impl<S: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for Tapped<S> {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// How long a client may take to connect and finish its TLS handshake
/// (the client's side).
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a server waits for a slow client.
#[derive(Debug, Clone, Copy)]
pub struct Timeouts {
    /// For the TLS handshake and then for each request's head.
    pub handshake: Duration,
    /// For each piece of a request body.
    pub idle: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            handshake: Duration::from_secs(10),
            idle: Duration::from_secs(30),
        }
    }
}

/// A body of `bytes`.
pub fn full(bytes: impl Into<Bytes>) -> Body {
    Full::new(bytes.into())
        .map_err(|e: Infallible| match e {})
        .boxed_unsync()
}

/// A body streamed from the file at `path` (opened now).
pub async fn file_body(path: &Path) -> std::io::Result<(Body, u64)> {
    let f = tokio::fs::File::open(path).await?;
    let len = f.metadata().await?.len();
    let stream = tokio_util::io::ReaderStream::with_capacity(f, 1 << 16).map_ok(Frame::data);
    Ok((BodyExt::boxed_unsync(StreamBody::new(stream)), len))
}

/// A body that follows a file as it is written: `flow` says how many
/// bytes of it are written so far and whether that is all (`progress`
/// reads that from the watched value); the body sends each new part as
/// it appears and ends once everything is sent. If the watch's sender is
/// dropped before it said "all", the body ends in an error, so that the
/// receiver sees a broken transfer and not a short one.
pub fn follow_body<T: Send + Sync + 'static>(
    file: tokio::fs::File,
    flow: watch::Receiver<T>,
    progress: fn(&T) -> (u64, bool),
) -> Body {
    use tokio::io::AsyncReadExt;
    struct Follow<T> {
        file: tokio::fs::File,
        flow: watch::Receiver<T>,
        sent: u64,
        ended: bool,
    }
    let start = Follow {
        file,
        flow,
        sent: 0,
        ended: false,
    };
    let stream = futures_util::stream::unfold(start, move |mut st| async move {
        if st.ended {
            return None;
        }
        loop {
            let (written, all) = progress(&st.flow.borrow_and_update());
            if st.sent < written {
                let want = (written - st.sent).min(1 << 16) as usize;
                let mut buf = vec![0u8; want];
                return match st.file.read_exact(&mut buf).await {
                    Ok(_) => {
                        st.sent += want as u64;
                        Some((Ok(Frame::data(Bytes::from(buf))), st))
                    }
                    Err(e) => {
                        st.ended = true;
                        Some((Err(e), st))
                    }
                };
            }
            if all {
                return None;
            }
            if st.flow.changed().await.is_err() {
                // The writer is gone: whole if its last word was "all".
                let (written, all) = progress(&st.flow.borrow());
                if all && st.sent < written {
                    continue;
                }
                if all {
                    return None;
                }
                st.ended = true;
                return Some((Err(std::io::Error::other("the file's writer failed")), st));
            }
        }
    });
    BodyExt::boxed_unsync(StreamBody::new(stream))
}

/// A response with `body` of content type `kind`.
pub fn bytes_response(status: StatusCode, kind: &str, body: impl Into<Bytes>) -> Response {
    let mut r = hyper::Response::new(full(body));
    *r.status_mut() = status;
    if let Ok(v) = kind.parse() {
        r.headers_mut().insert(header::CONTENT_TYPE, v);
    }
    r
}

/// A JSON response.
pub fn json(status: StatusCode, value: &impl serde::Serialize) -> Response {
    // Serialising these bodies (strings, numbers, lists) cannot fail.
    let body = serde_json::to_string(value).unwrap_or_else(|_| "{}".into());
    bytes_response(status, "application/json", body)
}

/// A refusal: an HTTP status and a one-line reason, answered as
/// `{"error": reason}`. Every handler's error is one; the library's errors
/// become one in exactly one place (`common::protocol_refusal`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    status: StatusCode,
    reason: String,
}

impl Refusal {
    /// Its status.
    pub fn status(&self) -> StatusCode {
        self.status
    }

    /// Its reason.
    pub fn reason(&self) -> &str {
        &self.reason
    }

    /// It as a response.
    pub fn response(self) -> Response {
        json(self.status, &crate::api::Refusal { error: self.reason })
    }
}

impl axum::response::IntoResponse for Refusal {
    fn into_response(self) -> axum::response::Response {
        self.response().into_response()
    }
}

/// What a handler answers: a response, or a refusal.
pub type Reply = std::result::Result<Response, Refusal>;

/// A refusal with `status` and `reason`.
pub fn refuse(status: StatusCode, reason: impl std::fmt::Display) -> Refusal {
    Refusal {
        status,
        reason: reason.to_string(),
    }
}

/// A request body as the routes receive it.
pub type RequestBody = axum::body::Body;

/// The query's `key=value` pairs, as sent (not percent-decoded: every
/// value a route reads is checked against a plain alphabet).
#[derive(Debug, Clone, Default)]
pub struct QueryPairs(pub Vec<(String, String)>);

impl QueryPairs {
    /// The pairs of `uri`'s query.
    pub fn of(uri: &http::Uri) -> Self {
        Self(
            uri.query()
                .unwrap_or("")
                .split('&')
                .filter(|s| !s.is_empty())
                .map(|kv| match kv.split_once('=') {
                    Some((k, v)) => (k.to_string(), v.to_string()),
                    None => (kv.to_string(), String::new()),
                })
                .collect(),
        )
    }
}

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for QueryPairs {
    type Rejection = Infallible;

    async fn from_request_parts(
        parts: &mut http::request::Parts,
        _: &S,
    ) -> std::result::Result<Self, Infallible> {
        Ok(Self::of(&parts.uri))
    }
}

/// The authenticated peer of a request's connection, as the routes
/// receive it ([`route`] puts it in the request's extensions).
pub type PeerOf = axum::Extension<Arc<Peer>>;

/// Answers `req` from `router` as `peer`'s (the connection's verified
/// client, or the user a signed request speaks for), then logs one line:
/// who, what, the status and how long it took. A request with no peer
/// (a listener that asks for no client certificate) is refused.
pub async fn route(
    router: &axum::Router,
    peer: Option<Arc<Peer>>,
    req: http::Request<
        impl hyper::body::Body<Data = Bytes, Error: Into<axum::BoxError>> + Send + 'static,
    >,
) -> Response {
    use tower::ServiceExt as _;
    // Never reached on a listener that demands a certificate (the
    // handshake refuses a client without one first).
    let Some(peer) = peer else {
        return refuse(
            StatusCode::UNAUTHORIZED,
            "this server answers only connections with a client certificate",
        )
        .response();
    };
    let (method, path) = (req.method().clone(), req.uri().path().to_string());
    let t = std::time::Instant::now();
    let mut req = req.map(axum::body::Body::new);
    req.extensions_mut().insert(peer.clone());
    let resp = match router.clone().oneshot(req).await {
        Ok(r) => r,
        Err(e) => match e {},
    };
    tracing::info!(peer = %peer.identity, %method, %path, status = resp.status().as_u16(), ms = t.elapsed().as_millis() as u64, "request");
    resp.map(|b| BodyExt::boxed_unsync(b.map_err(std::io::Error::other)))
}

/// The answer to a signed request from the browser viewer for an endpoint
/// the viewer may not call (either cloud's viewer route table).
pub async fn viewer_cannot(method: Method, uri: http::Uri) -> Refusal {
    refuse(
        StatusCode::NOT_FOUND,
        format!("the viewer cannot call {method} {}", uri.path()),
    )
}

/// The answer to a request no route of the public cloud matches.
pub async fn no_public_endpoint(method: Method, uri: http::Uri) -> Refusal {
    no_endpoint("public", "private", &method, &uri)
}

/// The answer to a request no route of the private cloud matches.
pub async fn no_private_endpoint(method: Method, uri: http::Uri) -> Refusal {
    no_endpoint("private", "public", &method, &uri)
}

/// Names the cloud that answers, the request it cannot serve and the
/// likely mix-up: a user's request sent to the other cloud's URL.
fn no_endpoint(this: &str, other: &str, method: &Method, uri: &http::Uri) -> Refusal {
    let path = uri.path();
    let hint = if path.starts_with("/v1/") {
        format!(
            "; is this URL the {other} cloud's where the {this} cloud's was meant, or the reverse?"
        )
    } else {
        String::new()
    };
    refuse(
        StatusCode::NOT_FOUND,
        format!("the {this} cloud serves no {method} {path}{hint}"),
    )
}

/// Reads a whole body of at most `max` bytes, each frame within
/// `idle`; a refusal (413, 408, 400) otherwise.
pub async fn read_body<B: FrameSource>(
    mut body: B,
    max: u64,
    idle: Duration,
) -> std::result::Result<Vec<u8>, Refusal> {
    let mut out = Vec::new();
    while let Some(frame) = next_frame(&mut body, idle).await? {
        if let Ok(data) = frame.into_data() {
            if out.len() as u64 + data.len() as u64 > max {
                return Err(drain_then_too_large(&mut body, max, idle).await);
            }
            out.extend_from_slice(&data);
        }
    }
    Ok(out)
}

/// The most bytes of an oversized body read and dropped before the 413 is
/// sent: a client still writing its body when the server answers and
/// closes sees a broken write instead of the refusal, so the rest of a
/// moderately oversized body is taken first.
const DRAIN_LIMIT: u64 = 64 << 20;

/// Reads and drops the rest of `body` (at most [`DRAIN_LIMIT`] bytes, each
/// frame within `idle`), then gives the 413.
async fn drain_then_too_large<B: FrameSource>(body: &mut B, max: u64, idle: Duration) -> Refusal {
    drain(body, idle).await;
    too_large(max)
}

/// Reads and drops `body` (at most 64 MiB, each piece within `idle`)
/// before a refusal is sent, so that a client still writing it receives
/// the refusal.
pub async fn drain_body<B: FrameSource>(mut body: B, idle: Duration) {
    drain(&mut body, idle).await;
}

/// Reads and drops the rest of `body` (at most [`DRAIN_LIMIT`] bytes).
async fn drain<B: FrameSource>(body: &mut B, idle: Duration) {
    let mut dropped = 0u64;
    while dropped < DRAIN_LIMIT {
        match next_frame(body, idle).await {
            Ok(Some(f)) => dropped += f.data_ref().map_or(0, |d| d.len() as u64),
            _ => break,
        }
    }
}

fn too_large(max: u64) -> Refusal {
    refuse(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!("the request body is larger than this server's limit of {max} bytes"),
    )
}

/// A body read frame by frame: a request's (as a route receives it) or an
/// answer's (as the client receives it).
pub trait FrameSource:
    hyper::body::Body<Data = Bytes, Error: std::fmt::Display> + Unpin + Send
{
}

impl<B: hyper::body::Body<Data = Bytes, Error: std::fmt::Display> + Unpin + Send> FrameSource
    for B
{
}

async fn next_frame<B: FrameSource>(
    body: &mut B,
    idle: Duration,
) -> std::result::Result<Option<Frame<Bytes>>, Refusal> {
    match tokio::time::timeout(idle, body.frame()).await {
        Err(_) => Err(refuse(
            StatusCode::REQUEST_TIMEOUT,
            format!("the request body stalled for {} s", idle.as_secs_f64()),
        )),
        Ok(None) => Ok(None),
        Ok(Some(Err(e))) => Err(refuse(
            StatusCode::BAD_REQUEST,
            format!("the request body broke off: {e}"),
        )),
        Ok(Some(Ok(f))) => Ok(Some(f)),
    }
}

/// Hands a body of at most `max` bytes, while it arrives, to `consume`
/// on a blocking thread as a [`BodyReader`]: the body is never whole in
/// memory or on disk (a few frames are queued between the two). Returns
/// what `consume` returned and the body's length, or the refusal (413,
/// 408, 400) when the body was too large, stalled or broke off (then the
/// reader saw an error too, and `consume`'s result is dropped). When a
/// consumer stops reading early (it refused what it read), a server
/// (`drain`) reads and drops the rest of the body, up to 64 MiB, so
/// that its client receives the answer; a client just stops.
pub async fn body_to_reader<T: Send + 'static, B: FrameSource>(
    mut body: B,
    max: u64,
    idle: Duration,
    drain_rest: bool,
    consume: impl FnOnce(BodyReader) -> T + Send + 'static,
) -> std::result::Result<(T, u64), Refusal> {
    let (tx, rx) = tokio::sync::mpsc::channel::<std::io::Result<Bytes>>(8);
    let worker = tokio::task::spawn_blocking(move || {
        consume(BodyReader {
            rx,
            cur: Bytes::new(),
        })
    });
    let mut n = 0u64;
    let mut refusal = None;
    loop {
        match next_frame(&mut body, idle).await {
            Ok(Some(frame)) => {
                let Ok(data) = frame.into_data() else {
                    continue;
                };
                n += data.len() as u64;
                if n > max {
                    let _ = tx
                        .send(Err(std::io::Error::other("the body is too large")))
                        .await;
                    refusal = Some(drain_then_too_large(&mut body, max, idle).await);
                    break;
                }
                if tx.send(Ok(data)).await.is_err() {
                    // The consumer has its answer: drop the rest.
                    if drain_rest {
                        drain(&mut body, idle).await;
                    }
                    break;
                }
            }
            Ok(None) => break,
            Err(r) => {
                let _ = tx
                    .send(Err(std::io::Error::other("the request body broke off")))
                    .await;
                refusal = Some(r);
                break;
            }
        }
    }
    drop(tx);
    let out = worker.await.map_err(|e| {
        refuse(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("the server's worker failed: {e}"),
        )
    })?;
    match refusal {
        Some(r) => Err(r),
        None => Ok((out, n)),
    }
}

/// A request body as a blocking [`std::io::Read`] ([`body_to_reader`]).
#[derive(Debug)]
pub struct BodyReader {
    rx: tokio::sync::mpsc::Receiver<std::io::Result<Bytes>>,
    cur: Bytes,
}

impl std::io::Read for BodyReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        while self.cur.is_empty() {
            match self.rx.blocking_recv() {
                Some(Ok(b)) => self.cur = b,
                Some(Err(e)) => return Err(e),
                None => return Ok(0),
            }
        }
        let k = buf.len().min(self.cur.len());
        buf[..k].copy_from_slice(&self.cur[..k]);
        bytes::Buf::advance(&mut self.cur, k);
        Ok(k)
    }
}

/// Serves HTTPS on `listener` until `shutdown` turns true, then lets the
/// requests in flight finish (up to `grace`). Every request reaches
/// `handler` with its connection's verified peer (`None` only on a
/// listener whose TLS configuration asks for no client certificate, the
/// browser viewer's).
///
/// At most `max_connections` connections are served at once: the next one
/// gets `503 Service Unavailable` with a one-line reason (after its TLS
/// handshake, so that the client can read it), and beyond a few such
/// refusals at once, further connections are closed unanswered.
#[allow(clippy::too_many_arguments)]
pub async fn serve<H, F>(
    listener: TcpListener,
    tls: Arc<ServerConfig>,
    handler: H,
    shutdown: watch::Receiver<bool>,
    grace: Duration,
    timeouts: Timeouts,
    max_connections: usize,
) where
    H: Fn(Option<Arc<Peer>>, hyper::Request<Incoming>) -> F + Clone + Send + Sync + 'static,
    F: Future<Output = Response> + Send + 'static,
{
    serve_tapped(
        listener,
        tls,
        handler,
        shutdown,
        grace,
        timeouts,
        max_connections,
        None,
    )
    .await;
}

/// Connections answered `503` at once when the cap is reached; more are
/// closed unanswered (a refusal costs a handshake).
const REFUSING_AT_ONCE: usize = 16;

/// Answers one request on a connection over the cap with `503`, then
/// closes it.
async fn refuse_busy(
    acceptor: TlsAcceptor,
    tcp: TcpStream,
    addr: SocketAddr,
    timeouts: Timeouts,
    max_connections: usize,
) {
    let Some((tls, _)) = handshake(&acceptor, tcp, addr, timeouts.handshake).await else {
        return;
    };
    let svc = hyper::service::service_fn(move |_req| async move {
        Ok::<_, Infallible>(
            refuse(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "the server is serving its maximum of {max_connections} connections; \
                 try again shortly"
                ),
            )
            .response(),
        )
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(timeouts.handshake)
        .keep_alive(false)
        .serve_connection(TokioIo::new(tls), svc);
    let _ = tokio::time::timeout(timeouts.idle, conn).await;
}

/// [`serve`], every byte read from its connections after TLS copied into
/// `tap` (when given).
#[allow(clippy::too_many_arguments)]
pub async fn serve_tapped<H, F>(
    listener: TcpListener,
    tls: Arc<ServerConfig>,
    handler: H,
    mut shutdown: watch::Receiver<bool>,
    grace: Duration,
    timeouts: Timeouts,
    max_connections: usize,
    tap: Option<Tap>,
) where
    H: Fn(Option<Arc<Peer>>, hyper::Request<Incoming>) -> F + Clone + Send + Sync + 'static,
    F: Future<Output = Response> + Send + 'static,
{
    let acceptor = TlsAcceptor::from(tls);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let serving = Arc::new(Semaphore::new(max_connections.max(1)));
    let refusing = Arc::new(Semaphore::new(REFUSING_AT_ONCE));
    loop {
        let (tcp, addr) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = shutdown.changed() => break,
        };
        let acceptor = acceptor.clone();
        let Ok(permit) = serving.clone().try_acquire_owned() else {
            tracing::warn!(%addr, max_connections, "connection refused: too many connections");
            if let Ok(slot) = refusing.clone().try_acquire_owned() {
                tokio::spawn(async move {
                    refuse_busy(acceptor, tcp, addr, timeouts, max_connections).await;
                    drop(slot);
                });
            }
            continue;
        };
        let handler = handler.clone();
        let watcher = graceful.watcher();
        let tap = tap.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let Some((tls, peer)) = handshake(&acceptor, tcp, addr, timeouts.handshake).await
            else {
                return;
            };
            let peer = peer.map(Arc::new);
            let svc = hyper::service::service_fn(move |req| {
                let (handler, peer) = (handler.clone(), peer.clone());
                async move { Ok::<_, Infallible>(handler(peer, req).await) }
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(timeouts.handshake)
                .serve_connection(TokioIo::new(Tapped { inner: tls, tap }), svc);
            if let Err(e) = watcher.watch(conn).await {
                tracing::debug!(%addr, error = %e, "connection ended with an error");
            }
        });
    }
    drop(listener);
    tokio::select! {
        _ = graceful.shutdown() => {}
        _ = tokio::time::sleep(grace) => {
            tracing::warn!("requests still running after the grace period were cut");
        }
    }
}

/// The TLS handshake, with a clear answer to a client speaking plain
/// HTTP. `None` when the connection is not to be served.
async fn handshake(
    acceptor: &TlsAcceptor,
    mut tcp: TcpStream,
    addr: SocketAddr,
    timeout: Duration,
) -> Option<(tokio_rustls::server::TlsStream<TcpStream>, Option<Peer>)> {
    let mut first = [0u8; 1];
    match tokio::time::timeout(timeout, tcp.peek(&mut first)).await {
        Ok(Ok(1)) => {}
        _ => return None,
    }
    // A TLS connection starts with a handshake record (22); anything else
    // is most likely plain HTTP.
    if first[0] != 22 {
        tracing::info!(%addr, "refused a plain-HTTP connection");
        let body =
            "{\"error\":\"this server speaks HTTPS only (TLS 1.3 with a client certificate)\"}";
        let msg = format!(
            "HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
        let _ = tcp.write_all(msg.as_bytes()).await;
        let _ = tcp.shutdown().await;
        return None;
    }
    let tls = match tokio::time::timeout(timeout, acceptor.accept(tcp)).await {
        Ok(Ok(t)) => t,
        Ok(Err(e)) => {
            tracing::info!(%addr, error = %e, "TLS handshake refused");
            return None;
        }
        Err(_) => {
            tracing::info!(%addr, "TLS handshake timed out");
            return None;
        }
    };
    let Some(chain) = tls.get_ref().1.peer_certificates().map(<[_]>::to_vec) else {
        // Only where the configuration asked for none.
        return Some((tls, None));
    };
    match peer_of(&chain) {
        Ok(p) => Some((tls, Some(p))),
        Err(e) => {
            tracing::info!(%addr, error = %e, "peer certificate refused");
            None
        }
    }
}

/// A server's address: `https://HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Url {
    host: String,
    port: u16,
}

impl Url {
    /// Parses `https://HOST:PORT` (a trailing `/` allowed).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = || Error::BadUrl(s.into());
        let rest = s.strip_prefix("https://").ok_or_else(bad)?;
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        let (host, port) = rest.rsplit_once(':').ok_or_else(bad)?;
        let port = port.parse().map_err(|_| bad())?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains('/') {
            return Err(bad());
        }
        Ok(Self {
            host: host.into(),
            port,
        })
    }
}

impl std::fmt::Display for Url {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.host.contains(':') {
            write!(f, "https://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "https://{}:{}", self.host, self.port)
        }
    }
}

/// An HTTPS client with this party's certificate, trusting the
/// deployment's CA only. Each call is one connection.
#[derive(Clone)]
pub struct Client {
    url: Url,
    tls: Arc<ClientConfig>,
    name: ServerName<'static>,
    role: crate::pki::Role,
    tap: Option<Tap>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client").field("url", &self.url).finish()
    }
}

/// The most bytes a client reads of an answer held in memory.
pub const MAX_ANSWER: u64 = 1 << 30;

impl Client {
    /// A client of the server at `url`, which must present a certificate
    /// of the deployment's CA for its host name **and** of `role`: a
    /// server of another role answering at that address (the private
    /// cloud at the public cloud's, say) is refused before any request
    /// is sent.
    pub fn new(creds: &Credentials, url: &str, role: crate::pki::Role) -> Result<Self> {
        let url = Url::parse(url)?;
        let name =
            ServerName::try_from(url.host.clone()).map_err(|_| Error::BadUrl(url.to_string()))?;
        Ok(Self {
            tls: creds.client_config()?,
            url,
            name,
            role,
            tap: None,
        })
    }

    /// The same client, every byte of the answers it reads (after TLS)
    /// copied into `tap`.
    pub fn with_tap(mut self, tap: Option<Tap>) -> Self {
        self.tap = tap;
        self
    }

    /// The server's URL.
    pub fn url(&self) -> &Url {
        &self.url
    }

    /// Sends one request; returns the response whatever its status.
    pub async fn send(
        &self,
        method: Method,
        path: &str,
        body: Body,
        length: Option<u64>,
    ) -> Result<hyper::Response<Incoming>> {
        self.send_with(method, path, body, length, &[]).await
    }

    /// [`Client::send`] with extra headers.
    pub async fn send_with(
        &self,
        method: Method,
        path: &str,
        body: Body,
        length: Option<u64>,
        headers: &[(&str, &str)],
    ) -> Result<hyper::Response<Incoming>> {
        let net = |e: &dyn std::fmt::Display| Error::Network(format!("{}: {e}", self.url));
        let tcp = tokio::time::timeout(
            HANDSHAKE_TIMEOUT,
            TcpStream::connect((self.url.host.as_str(), self.url.port)),
        )
        .await
        .map_err(|_| net(&"connecting timed out"))?
        .map_err(|e| net(&e))?;
        let _ = tcp.set_nodelay(true);
        let tls = tokio::time::timeout(
            HANDSHAKE_TIMEOUT,
            TlsConnector::from(self.tls.clone()).connect(self.name.clone(), tcp),
        )
        .await
        .map_err(|_| net(&"the TLS handshake timed out"))?
        .map_err(|e| net(&format!("TLS handshake: {e}")))?;
        let chain = tls.get_ref().1.peer_certificates().unwrap_or_default();
        let peer = peer_of(chain).map_err(|e| net(&e))?;
        if peer.identity.role != self.role {
            return Err(Error::Tls(format!(
                "{} is {}, not {} as expected there: check the URLs given (--public, --private)",
                self.url,
                peer.identity.words(),
                self.role.words()
            )));
        }
        let tls = Tapped {
            inner: tls,
            tap: self.tap.clone(),
        };
        let (mut sender, conn) = hyper::client::conn::http1::handshake(TokioIo::new(tls))
            .await
            .map_err(|e| net(&e))?;
        tokio::spawn(async move {
            let _ = conn.await;
        });
        let mut req = hyper::Request::builder()
            .method(method)
            .uri(path)
            .header(header::HOST, format!("{}:{}", self.url.host, self.url.port));
        if let Some(n) = length {
            req = req.header(header::CONTENT_LENGTH, n);
        }
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        let req = req
            .body(body)
            .map_err(|e| Error::Config(format!("bad request {path:?}: {e}")))?;
        sender.send_request(req).await.map_err(|e| net(&e))
    }

    /// Sends a request and reads the whole answer (at most
    /// [`MAX_ANSWER`] bytes): its status and body. A refusal (4xx, 5xx)
    /// becomes [`Error::Refused`] with the server's reason.
    pub async fn call(
        &self,
        method: Method,
        path: &str,
        body: Vec<u8>,
    ) -> Result<(StatusCode, Vec<u8>)> {
        let n = body.len() as u64;
        let resp = self.send(method, path, full(body), Some(n)).await?;
        read_answer(resp).await
    }

    /// [`Client::call`] answered in JSON of type `T` (one of
    /// [`crate::api`]'s bodies, or `serde_json::Value`).
    pub async fn call_json<T: serde::de::DeserializeOwned>(
        &self,
        method: Method,
        path: &str,
        body: Vec<u8>,
    ) -> Result<(StatusCode, T)> {
        let (status, bytes) = self.call(method, path, body).await?;
        let v = serde_json::from_slice(&bytes)
            .map_err(|e| Error::BadResponse(format!("{path}: not JSON: {e}")))?;
        Ok((status, v))
    }
}

/// The status and whole body of a response; a refusal as
/// [`Error::Refused`].
pub async fn read_answer(resp: hyper::Response<Incoming>) -> Result<(StatusCode, Vec<u8>)> {
    let status = resp.status();
    let mut body = resp.into_body();
    let mut out = Vec::new();
    while let Some(f) = body.frame().await {
        let f = f.map_err(|e| Error::Network(format!("reading the answer: {e}")))?;
        if let Ok(d) = f.into_data() {
            if out.len() as u64 + d.len() as u64 > MAX_ANSWER {
                return Err(Error::BadResponse("the answer is too large".into()));
            }
            out.extend_from_slice(&d);
        }
    }
    if status.is_client_error() || status.is_server_error() {
        let reason = serde_json::from_slice::<crate::api::Refusal>(&out)
            .map(|r| r.error)
            .unwrap_or_else(|_| String::from_utf8_lossy(&out).chars().take(200).collect());
        return Err(Error::Refused {
            status: status.as_u16(),
            reason,
        });
    }
    Ok((status, out))
}
