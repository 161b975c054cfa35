//! Entry point of the `requests` fuzz target (and its corpus replay):
//! arbitrary bytes sent as one HTTP/1.1 connection's worth of requests to
//! a public cloud server, as the KMA, the private cloud or an enrolled
//! user (the first byte picks which). Every request must get an answer
//! or a closed connection, never a panic or a hang.

use std::{
    path::PathBuf,
    sync::{Arc, OnceLock},
    time::Duration,
};

use hyper_util::rt::TokioIo;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::{
    common::ServerLimits,
    db::Value,
    http::Timeouts,
    pki::{Identity, Peer, Role, hex},
    public::PublicServer,
};

struct State {
    rt: tokio::runtime::Runtime,
    server: Arc<PublicServer>,
    _dir: PathBuf,
}

fn state() -> &'static State {
    static S: OnceLock<State> = OnceLock::new();
    S.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("crypt3d-fuzz-requests-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let limits = ServerLimits {
            max_upload: 1 << 20,
            timeouts: Timeouts {
                handshake: Duration::from_millis(200),
                idle: Duration::from_millis(50),
            },
            poll_wait: Duration::from_millis(10),
            ..ServerLimits::default()
        };
        // The seal key the KMA would have delivered with the identity.
        #[allow(clippy::expect_used)]
        crypt3d_protocol::public::save_seal_into(
            &dir,
            &crypt3d_render::SealSecretKey::generate(
                &mut crypt3d_protocol::os_rng().expect("randomness"),
            ),
            1024,
        )
        .expect("a fuzzing seal key");
        #[allow(clippy::expect_used)]
        let server = PublicServer::open(&dir, None, limits).expect("a fuzzing server");
        // An enrolled user (keys that do not decode: the handlers must say so).
        #[allow(clippy::expect_used)]
        server
            .db()
            .tx(|t| {
                t.exec(
                    "INSERT INTO users (name, cert, bits, keys, enrolled_at) VALUES ('alice', $1, 1024, $2, 0)",
                    &[hex(&[7; 32]).into(), Value::Blob(vec![1, 2, 3])],
                )
            })
            .expect("seeding the fuzzing server");
        #[allow(clippy::expect_used)]
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("a runtime");
        State {
            rt,
            server: Arc::new(server),
            _dir: dir,
        }
    })
}

/// Serves `data` (after its first byte) as the bytes of one connection.
pub fn public_requests(data: &[u8]) {
    let Some((&who, bytes)) = data.split_first() else {
        return;
    };
    let identity = match who % 3 {
        0 => Identity::new(Role::Kma, "kma"),
        1 => Identity::new(Role::PrivateCloud, "private-cloud"),
        _ => Identity::new(Role::User, "alice"),
    };
    let peer = Arc::new(Peer {
        identity,
        fingerprint: [7; 32],
    });
    let s = state();
    let routes = crate::public::router(s.server.clone());
    let bytes = bytes.to_vec();
    s.rt.block_on(async move {
        let (mut client, io) = tokio::io::duplex(1 << 16);
        let svc = hyper::service::service_fn(move |req| {
            let (routes, peer) = (routes.clone(), peer.clone());
            async move {
                Ok::<_, std::convert::Infallible>(
                    crate::http::route(&routes, Some(peer), req).await,
                )
            }
        });
        let conn = hyper::server::conn::http1::Builder::new()
            .timer(hyper_util::rt::TokioTimer::new())
            .header_read_timeout(Duration::from_millis(200))
            .serve_connection(TokioIo::new(io), svc);
        let serving = tokio::spawn(conn);
        let _ = client.write_all(&bytes).await;
        let _ = client.shutdown().await;
        let mut sink = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(5), client.read_to_end(&mut sink)).await;
        let _ = tokio::time::timeout(Duration::from_secs(5), serving).await;
    });
}
