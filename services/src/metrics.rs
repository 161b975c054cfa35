//! A cloud's Prometheus metrics, served in the OpenMetrics text format on
//! a listener of their own (`--metrics-listen`, plain HTTP: bind it to
//! loopback or the monitoring network; it carries counts and latencies,
//! never a user's data or a volume's name), through `prometheus-client`,
//! the Prometheus project's own Rust client.
//!
//! | metric | type | what |
//! |---|---|---|
//! | `crypt3d_http_request_duration_seconds{cloud,method,route,status}` | histogram | each answered request of the mTLS API, by route template |
//! | `crypt3d_jobs{cloud,state}` | gauge | the jobs in the database, by state (read at each scrape) |
//! | `crypt3d_queue_depth{cloud}` | gauge | jobs accepted and waiting for a render slot (public cloud) |
//! | `crypt3d_samples_rendered_total{cloud}` | counter | samples of the partial renders this process completed (public cloud) |
//! | `crypt3d_images_finished_total{cloud}` | counter | encrypted images this process composited (private cloud) |

use std::{convert::Infallible, sync::Arc, time::Duration};

use hyper::{Method, StatusCode, body::Incoming};
use hyper_util::rt::{TokioIo, TokioTimer};
use prometheus_client::{
    encoding::EncodeLabelSet,
    metrics::{
        counter::Counter,
        family::Family,
        gauge::Gauge,
        histogram::{Histogram, exponential_buckets},
    },
    registry::Registry,
};
use tokio::{net::TcpListener, sync::watch};

use crate::{Result, db::Db};

/// The labels of a request's latency.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    method: String,
    route: String,
    status: u16,
}

/// The label of a job count.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StateLabels {
    state: String,
}

type Latencies = Family<RequestLabels, Histogram, fn() -> Histogram>;

fn latency_histogram() -> Histogram {
    // 1 ms to about 33 s: an API call to a long poll.
    Histogram::new(exponential_buckets(0.001, 2.0, 16))
}

/// One cloud's metrics.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    requests: Latencies,
    jobs: Family<StateLabels, Gauge>,
    queue_depth: Gauge,
    samples: Counter,
    images: Counter,
    /// Every job state of this cloud, each reported (zero when none).
    states: Vec<&'static str>,
    /// The state counted as the queue (none: no queue gauge).
    queued: Option<&'static str>,
}

impl Metrics {
    /// The metrics of `cloud` (`public` or `private`), whose jobs may be
    /// in `states`; `queued` is the state of jobs waiting for a slot.
    pub fn new(
        cloud: &'static str,
        states: Vec<&'static str>,
        queued: Option<&'static str>,
    ) -> Self {
        let mut registry = Registry::with_prefix_and_labels(
            "crypt3d",
            [(
                std::borrow::Cow::Borrowed("cloud"),
                std::borrow::Cow::Borrowed(cloud),
            )]
            .into_iter(),
        );
        let requests = Latencies::new_with_constructor(latency_histogram);
        registry.register(
            "http_request_duration_seconds",
            "Time to answer a request of the API, by route template and status",
            requests.clone(),
        );
        let jobs = Family::<StateLabels, Gauge>::default();
        registry.register("jobs", "Jobs in the database, by state", jobs.clone());
        let queue_depth = Gauge::default();
        if queued.is_some() {
            registry.register(
                "queue_depth",
                "Jobs accepted and waiting for a render slot",
                queue_depth.clone(),
            );
        }
        let samples = Counter::default();
        let images = Counter::default();
        if cloud == "public" {
            registry.register(
                "samples_rendered",
                "Samples of the partial renders this process completed",
                samples.clone(),
            );
        } else {
            registry.register(
                "images_finished",
                "Encrypted images this process composited",
                images.clone(),
            );
        }
        Self {
            registry,
            requests,
            jobs,
            queue_depth,
            samples,
            images,
            states,
            queued,
        }
    }

    /// Records one answered request.
    pub fn observe(&self, method: &Method, route: &str, status: StatusCode, took: Duration) {
        self.requests
            .get_or_create(&RequestLabels {
                method: method.as_str().to_string(),
                route: route.to_string(),
                status: status.as_u16(),
            })
            .observe(took.as_secs_f64());
    }

    /// Counts the samples of a completed partial render.
    pub fn rendered(&self, samples: u64) {
        self.samples.inc_by(samples);
    }

    /// Counts a composited image.
    pub fn finished(&self) {
        self.images.inc();
    }

    /// The metrics as OpenMetrics text, the job gauges read from `db` now.
    pub fn render(&self, db: &Db) -> Result<String> {
        let rows = db.tx(|t| t.query("SELECT state, COUNT(*) FROM jobs GROUP BY state", &[]))?;
        let mut counts: Vec<(String, i64)> = Vec::with_capacity(rows.len());
        for r in &rows {
            counts.push((r[0].text("state")?, r[1].int("count")?));
        }
        for s in &self.states {
            let n = counts
                .iter()
                .find(|(state, _)| state == s)
                .map_or(0, |(_, n)| *n);
            self.jobs
                .get_or_create(&StateLabels {
                    state: s.to_string(),
                })
                .set(n);
            if self.queued == Some(*s) {
                self.queue_depth.set(n);
            }
        }
        let mut out = String::new();
        prometheus_client::encoding::text::encode(&mut out, &self.registry)
            .map_err(|e| crate::Error::Config(format!("encoding the metrics: {e}")))?;
        Ok(out)
    }
}

/// The middleware of a cloud's API router that times every request
/// matched by a route, labelled by the route's template (never a path
/// with a user's or a volume's name in it).
pub(crate) async fn measure(
    axum::extract::State(m): axum::extract::State<Arc<Metrics>>,
    matched: Option<axum::extract::MatchedPath>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let method = req.method().clone();
    let t = std::time::Instant::now();
    let resp = next.run(req).await;
    let route = matched.as_ref().map_or("unmatched", |p| p.as_str());
    m.observe(&method, route, resp.status(), t.elapsed());
    resp
}

/// The content type of the OpenMetrics text format.
const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Serves `GET /metrics` (plain HTTP/1.1) on `listener` until `shutdown`
/// turns true; `render` makes the text (a database read: it runs off the
/// async threads).
pub async fn serve(
    listener: TcpListener,
    render: Arc<dyn Fn() -> Result<String> + Send + Sync>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let (tcp, addr) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!(error = %e, "metrics: accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = shutdown.changed() => break,
        };
        let render = render.clone();
        tokio::spawn(async move {
            let svc = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
                let render = render.clone();
                async move { Ok::<_, Infallible>(answer(&req, render).await) }
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(Duration::from_secs(10))
                .serve_connection(TokioIo::new(tcp), svc);
            if let Err(e) = tokio::time::timeout(Duration::from_secs(60), conn).await {
                tracing::debug!(%addr, error = %e, "metrics connection timed out");
            }
        });
    }
}

async fn answer(
    req: &hyper::Request<Incoming>,
    render: Arc<dyn Fn() -> Result<String> + Send + Sync>,
) -> hyper::Response<crate::http::Body> {
    let plain = |status: StatusCode, text: String| {
        let mut r = hyper::Response::new(crate::http::full(text.into_bytes()));
        *r.status_mut() = status;
        r.headers_mut().insert(
            hyper::header::CONTENT_TYPE,
            hyper::header::HeaderValue::from_static("text/plain; charset=utf-8"),
        );
        r
    };
    if req.uri().path() != "/metrics" {
        return plain(
            StatusCode::NOT_FOUND,
            "this listener serves GET /metrics only\n".into(),
        );
    }
    if req.method() != Method::GET {
        return plain(
            StatusCode::METHOD_NOT_ALLOWED,
            "/metrics answers GET only\n".into(),
        );
    }
    match tokio::task::spawn_blocking(move || render()).await {
        Ok(Ok(text)) => {
            let mut r = hyper::Response::new(crate::http::full(text.into_bytes()));
            r.headers_mut().insert(
                hyper::header::CONTENT_TYPE,
                hyper::header::HeaderValue::from_static(CONTENT_TYPE),
            );
            r
        }
        Ok(Err(e)) => {
            tracing::warn!(error = %e, "metrics could not be read");
            plain(
                StatusCode::SERVICE_UNAVAILABLE,
                format!("the metrics could not be read: {e}\n"),
            )
        }
        Err(_) => plain(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the metrics could not be read\n".into(),
        ),
    }
}
