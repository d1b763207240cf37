//! Prometheus metrics of every warpzone component, on the `prometheus-client` crate: the
//! conventions each component's registry follows ([`registry`], the metric types, the
//! histogram buckets), helpers for collectors that encode a snapshot at scrape time, and
//! the `/metrics` HTTP endpoint ([`serve`]) that answers with the OpenMetrics text.
//!
//! The endpoint is hyper's HTTP/1 server with the protections a port open to a cluster
//! needs: the request head bounded in size and in time, one request per connection, each
//! connection bounded in time, the connections served at once bounded in number, a pause
//! after a failed accept, and a graceful end.

use std::convert::Infallible;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Duration;

use bytes::Bytes;
use http::{Method, Request, Response, StatusCode, header};
use http_body_util::Full;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinSet;

pub use prometheus_client;
pub use prometheus_client::collector::Collector;
pub use prometheus_client::metrics::family::Family;
pub use prometheus_client::metrics::histogram::Histogram;
pub use prometheus_client::registry::Registry;

/// A monotonically increasing integer counter (exposed with the `_total` suffix).
pub type Counter = prometheus_client::metrics::counter::Counter<u64, AtomicU64>;
/// A counter of a float quantity, seconds say (exposed with the `_total` suffix).
pub type FloatCounter = prometheus_client::metrics::counter::Counter<f64, AtomicU64>;
/// An f64 gauge.
pub type FloatGauge = prometheus_client::metrics::gauge::Gauge<f64, AtomicU64>;
/// An integer gauge (versions, counts that may go down).
pub type IntGauge = prometheus_client::metrics::gauge::Gauge<u64, AtomicU64>;

/// Content type of the answer to a scrape.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Bucket bounds, in seconds, of the latencies of one step of work (a batch inserted or
/// sampled, a forward pass, an env step, a gradient update): 50 µs to 10 s.
pub const LATENCY_BUCKETS: [f64; 17] = [
    0.000_05, 0.000_1, 0.000_25, 0.000_5, 0.001, 0.002_5, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5,
    1.0, 2.5, 5.0, 10.0,
];

/// Bucket bounds, in seconds, of long jobs (a whole evaluation): 1 s to 1 h.
pub const DURATION_BUCKETS: [f64; 12] = [
    1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1200.0, 1800.0, 3600.0,
];

/// An empty registry for `component`: every metric registered in it is exposed as
/// `warpzone_<component>_<name>`.
pub fn registry(component: &str) -> Registry {
    Registry::with_prefix(format!("warpzone_{component}"))
}

/// A histogram with [`LATENCY_BUCKETS`].
pub fn latency_histogram() -> Histogram {
    Histogram::new(LATENCY_BUCKETS)
}

/// A histogram with [`DURATION_BUCKETS`].
pub fn duration_histogram() -> Histogram {
    Histogram::new(DURATION_BUCKETS)
}

/// Runs `f` and observes its wall time, in seconds, in `histogram`.
pub fn timed<T>(histogram: &Histogram, f: impl FnOnce() -> T) -> T {
    let started = std::time::Instant::now();
    let out = f();
    histogram.observe(started.elapsed().as_secs_f64());
    out
}

/// Encodes one value of a [`Collector`]'s scrape-time snapshot: its `# HELP` and `# TYPE`
/// lines and one sample labelled with `labels` (an empty slice for none). `help` is written
/// as given (`Registry::register` appends a full stop, this does not). A counter's name
/// must not end in `_total`: the encoder appends it.
pub fn encode_value(
    encoder: &mut DescriptorEncoder<'_>,
    name: &str,
    help: &str,
    labels: &impl EncodeLabelSet,
    value: &impl EncodeMetric,
) -> Result<(), std::fmt::Error> {
    let mut metric = encoder.encode_descriptor(name, help, None, value.metric_type())?;
    let sample = metric.encode_family(labels)?;
    value.encode(sample)
}

/// The registry's metrics in the OpenMetrics text format, `# EOF` last.
pub fn render(registry: &Registry) -> Result<String, std::fmt::Error> {
    let mut text = String::with_capacity(4096);
    prometheus_client::encoding::text::encode(&mut text, registry)?;
    Ok(text)
}

/// How the endpoint bounds what a client may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeLimits {
    /// How long a client may take to send its request head; a client that connects and
    /// sends nothing is dropped after this.
    pub header_read_timeout: Duration,
    /// Longest a connection lives, answer included: bounds a client that sends its request
    /// and never reads the answer.
    pub connection_timeout: Duration,
    /// Largest request head read (hyper's read buffer; at least 8192, hyper's minimum); a
    /// longer one is answered 431 without reading the rest.
    pub max_head_bytes: usize,
    /// Connections served at once; more wait in the kernel's backlog until one ends, so
    /// the number of clients does not decide how many sockets and buffers the endpoint holds.
    pub max_connections: usize,
}

impl Default for ServeLimits {
    fn default() -> Self {
        ServeLimits {
            header_read_timeout: Duration::from_secs(5),
            connection_timeout: Duration::from_secs(30),
            max_head_bytes: 8192,
            // Prometheus scrapes each target over one connection at a time; a few servers
            // scraping and an operator's curl fit many times over.
            max_connections: 64,
        }
    }
}

/// Pause after a failed accept (out of file descriptors, say), instead of spinning on it.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// Serves `GET /metrics` with `registry`'s metrics until `shutdown` completes, with the
/// default [`ServeLimits`]; other paths get 404 and other methods 405.
pub async fn serve(
    listener: TcpListener,
    registry: Arc<Registry>,
    shutdown: impl Future<Output = ()>,
) {
    serve_with(listener, registry, ServeLimits::default(), shutdown).await
}

/// [`serve`] with explicit limits (tests shorten the timeouts).
///
/// One task per connection, so a slow client holds only its own socket. On shutdown it
/// stops accepting, lets the connections in progress finish their answer (an idle one is
/// closed at once) and returns once they are gone; each is bounded by
/// `limits.connection_timeout`, so this returns within that.
pub async fn serve_with(
    listener: TcpListener,
    registry: Arc<Registry>,
    limits: ServeLimits,
    shutdown: impl Future<Output = ()>,
) {
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut connections = JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        let full = connections.len() >= limits.max_connections.max(1);
        let accepted = tokio::select! {
            _ = &mut shutdown => break,
            // Reap finished connections as they end, so the set stays as small as the
            // connections open now.
            Some(_) = connections.join_next(), if !connections.is_empty() => continue,
            r = listener.accept(), if !full => r,
        };
        match accepted {
            Ok((sock, _)) => {
                connections.spawn(connection(sock, registry.clone(), limits, stop_rx.clone()));
            }
            Err(e) => {
                tracing::warn!(error = %e, "metrics endpoint cannot accept a connection");
                tokio::select! {
                    _ = &mut shutdown => break,
                    _ = tokio::time::sleep(ACCEPT_BACKOFF) => {}
                }
            }
        }
    }
    drop(listener);
    let _ = stop_tx.send(true);
    while connections.join_next().await.is_some() {}
}

/// Answers one connection: one request, then close.
async fn connection(
    sock: TcpStream,
    registry: Arc<Registry>,
    limits: ServeLimits,
    mut stop: watch::Receiver<bool>,
) {
    // Scrapes are small and rare: a connection per request keeps every connection's life
    // bounded by the deadline below (a kept-alive one would need its own idle limit).
    let service = hyper::service::service_fn(move |req| {
        let registry = registry.clone();
        async move { Ok::<_, Infallible>(answer(&req, &registry)) }
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        .max_buf_size(limits.max_head_bytes.max(8192))
        .keep_alive(false)
        .serve_connection(TokioIo::new(sock), service);
    tokio::pin!(conn);
    let deadline = tokio::time::sleep(limits.connection_timeout);
    tokio::pin!(deadline);
    let mut stopping = false;
    loop {
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    // A client's mistake or a timeout: nothing the server can fix.
                    tracing::debug!(error = %e, "metrics connection ended with an error");
                }
                return;
            }
            _ = stop.wait_for(|s| *s), if !stopping => {
                // Finishes an answer in progress; an idle connection closes at once.
                conn.as_mut().graceful_shutdown();
                stopping = true;
            }
            _ = &mut deadline => {
                tracing::debug!("metrics connection outlived its deadline; closed");
                return;
            }
        }
    }
}

fn answer(req: &Request<Incoming>, registry: &Registry) -> Response<Full<Bytes>> {
    if req.uri().path() != "/metrics" {
        return plain(StatusCode::NOT_FOUND, "only GET /metrics is served here\n");
    }
    if req.method() != Method::GET {
        let mut r = plain(
            StatusCode::METHOD_NOT_ALLOWED,
            "/metrics answers GET only\n",
        );
        r.headers_mut()
            .insert(header::ALLOW, header::HeaderValue::from_static("GET"));
        return r;
    }
    match render(registry) {
        Ok(text) => {
            let mut r = Response::new(Full::new(Bytes::from(text)));
            r.headers_mut().insert(
                header::CONTENT_TYPE,
                header::HeaderValue::from_static(CONTENT_TYPE),
            );
            r
        }
        Err(_) => {
            // Only a collector can fail to encode; the scrape says so instead of sending
            // half an exposition.
            tracing::warn!("encoding the metrics failed");
            plain(
                StatusCode::INTERNAL_SERVER_ERROR,
                "encoding the metrics failed; see the server's log\n",
            )
        }
    }
}

fn plain(status: StatusCode, text: &'static str) -> Response<Full<Bytes>> {
    let mut r = Response::new(Full::new(Bytes::from_static(text.as_bytes())));
    *r.status_mut() = status;
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static("text/plain; charset=utf-8"),
    );
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// Generous bound on any one exchange: far beyond what a loopback answer takes.
    const OUTER: Duration = Duration::from_secs(20);

    struct Endpoint {
        addr: std::net::SocketAddr,
        stop: Option<tokio::sync::oneshot::Sender<()>>,
        task: tokio::task::JoinHandle<()>,
    }

    impl Endpoint {
        async fn start(registry: Registry, limits: ServeLimits) -> Endpoint {
            let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
            let addr = l.local_addr().unwrap();
            let (tx, rx) = tokio::sync::oneshot::channel::<()>();
            let task = tokio::spawn(serve_with(l, Arc::new(registry), limits, async {
                let _ = rx.await;
            }));
            Endpoint {
                addr,
                stop: Some(tx),
                task,
            }
        }

        /// Sends `request` as is and reads the answer until the server closes.
        async fn exchange(&self, request: &[u8]) -> String {
            let mut sock = TcpStream::connect(self.addr).await.unwrap();
            sock.write_all(request).await.unwrap();
            read_to_eof(&mut sock).await
        }

        async fn stop(mut self) {
            let _ = self.stop.take().map(|s| s.send(()));
            tokio::time::timeout(OUTER, self.task)
                .await
                .expect("the endpoint stops")
                .unwrap();
        }
    }

    async fn read_to_eof(sock: &mut TcpStream) -> String {
        let mut out = Vec::new();
        // A reset (the server closing with unread input) ends the answer as EOF does.
        let _ = tokio::time::timeout(OUTER, sock.read_to_end(&mut out))
            .await
            .expect("the server closes the connection");
        String::from_utf8_lossy(&out).into_owned()
    }

    fn sample_registry() -> (Registry, Counter, FloatGauge, Histogram) {
        let mut r = registry("test");
        let c = Counter::default();
        let g = FloatGauge::default();
        let h = latency_histogram();
        r.register("things", "Things counted", c.clone());
        r.register("level", "A level", g.clone());
        r.register("work_seconds", "Time one piece of work took", h.clone());
        (r, c, g, h)
    }

    #[tokio::test]
    async fn a_scrape_returns_the_metrics_and_eof() {
        let (r, c, g, h) = sample_registry();
        let e = Endpoint::start(r, ServeLimits::default()).await;
        c.inc_by(3);
        g.set(2.5);
        h.observe(0.003);
        let text = e
            .exchange(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
            .await;
        assert!(text.starts_with("HTTP/1.1 200"), "{text}");
        assert!(
            text.to_ascii_lowercase()
                .contains(&format!("content-type: {CONTENT_TYPE}")),
            "{text}"
        );
        assert!(
            text.contains("# HELP warpzone_test_things Things counted.\n"),
            "{text}"
        );
        assert!(text.contains("\nwarpzone_test_things_total 3\n"), "{text}");
        assert!(text.contains("\nwarpzone_test_level 2.5\n"), "{text}");
        assert!(
            text.contains("\nwarpzone_test_work_seconds_count 1\n"),
            "{text}"
        );
        assert!(
            text.contains("\nwarpzone_test_work_seconds_bucket{le=\"0.005\"} 1\n"),
            "{text}"
        );
        assert!(
            text.contains("\nwarpzone_test_work_seconds_bucket{le=\"0.0025\"} 0\n"),
            "{text}"
        );
        assert!(text.ends_with("# EOF\n"), "{text}");
        // HTTP/1.0 (what `warpzone train` sends) gets the same answer, then the close.
        let text = e.exchange(b"GET /metrics?x=1 HTTP/1.0\r\n\r\n").await;
        assert!(
            text.starts_with("HTTP/1.0 200") || text.starts_with("HTTP/1.1 200"),
            "{text}"
        );
        assert!(text.contains("warpzone_test_things_total 3\n"), "{text}");
        e.stop().await;
    }

    #[tokio::test]
    async fn other_paths_get_404_and_other_methods_405() {
        let (r, ..) = sample_registry();
        let e = Endpoint::start(r, ServeLimits::default()).await;
        let text = e.exchange(b"GET /other HTTP/1.1\r\nhost: x\r\n\r\n").await;
        assert!(text.starts_with("HTTP/1.1 404"), "{text}");
        assert!(text.contains("only GET /metrics is served here"), "{text}");
        assert!(!text.contains("warpzone_test"), "{text}");
        let text = e
            .exchange(b"POST /metrics HTTP/1.1\r\nhost: x\r\ncontent-length: 0\r\n\r\n")
            .await;
        assert!(text.starts_with("HTTP/1.1 405"), "{text}");
        assert!(text.to_ascii_lowercase().contains("allow: get"), "{text}");
        e.stop().await;
    }

    #[tokio::test]
    async fn a_client_that_sends_nothing_is_dropped_after_the_header_timeout() {
        let (r, ..) = sample_registry();
        let limits = ServeLimits {
            header_read_timeout: Duration::from_millis(200),
            ..ServeLimits::default()
        };
        let e = Endpoint::start(r, limits).await;
        let started = std::time::Instant::now();
        let mut sock = TcpStream::connect(e.addr).await.unwrap();
        let text = read_to_eof(&mut sock).await;
        // Closed by the header timeout, far sooner than the connection deadline (30 s).
        assert!(
            started.elapsed() < limits.connection_timeout,
            "{:?}",
            started.elapsed()
        );
        assert!(!text.contains("200 OK"), "{text}");
        // The endpoint still answers others.
        let text = e
            .exchange(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
            .await;
        assert!(text.starts_with("HTTP/1.1 200"), "{text}");
        e.stop().await;
    }

    #[tokio::test]
    async fn connections_past_the_limit_wait_until_one_ends() {
        let (r, ..) = sample_registry();
        let limits = ServeLimits {
            max_connections: 1,
            ..ServeLimits::default()
        };
        let e = Endpoint::start(r, limits).await;
        // Takes the only slot (the kernel hands connections to accept in order): connected,
        // nothing sent, so it holds it until the 5 s header timeout.
        let idle = TcpStream::connect(e.addr).await.unwrap();
        let mut waiting = TcpStream::connect(e.addr).await.unwrap();
        waiting
            .write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
            .await
            .unwrap();
        let mut byte = [0u8; 1];
        let early = tokio::time::timeout(Duration::from_millis(300), waiting.read(&mut byte)).await;
        assert!(
            early.is_err(),
            "answered past the connection limit: {early:?}"
        );
        // The slot comes back when the first connection ends; the waiting one is served.
        drop(idle);
        let text = read_to_eof(&mut waiting).await;
        assert!(text.starts_with("HTTP/1.1 200"), "{text}");
        e.stop().await;
    }

    #[tokio::test]
    async fn an_oversized_head_is_refused() {
        let (r, ..) = sample_registry();
        let e = Endpoint::start(r, ServeLimits::default()).await;
        let mut req = b"GET /metrics HTTP/1.1\r\nhost: x\r\nx-padding: ".to_vec();
        req.extend(std::iter::repeat_n(b'a', 64 * 1024));
        req.extend_from_slice(b"\r\n\r\n");
        let mut sock = TcpStream::connect(e.addr).await.unwrap();
        // The server may close before taking all of it: a failed write is part of a refusal.
        let _ = sock.write_all(&req).await;
        let text = read_to_eof(&mut sock).await;
        assert!(!text.contains("warpzone_test"), "{text}");
        assert!(
            text.is_empty() || text.starts_with("HTTP/1.1 431"),
            "{text}"
        );
        e.stop().await;
    }

    #[tokio::test]
    async fn shutdown_closes_idle_connections_and_returns() {
        let (r, ..) = sample_registry();
        let e = Endpoint::start(r, ServeLimits::default()).await;
        // Idle: connected, nothing sent (the header timeout is 5 s, the deadline 30 s).
        let mut idle = TcpStream::connect(e.addr).await.unwrap();
        // A scrape answered proves the idle connection was accepted before the stop.
        let text = e
            .exchange(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
            .await;
        assert!(text.starts_with("HTTP/1.1 200"), "{text}");
        let started = std::time::Instant::now();
        e.stop().await;
        let text = read_to_eof(&mut idle).await;
        assert!(text.is_empty(), "{text}");
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "shutdown waited for the idle client: {:?}",
            started.elapsed()
        );
    }

    #[test]
    fn collectors_encode_labelled_snapshots() {
        #[derive(Debug)]
        struct Snapshot;
        impl Collector for Snapshot {
            fn encode(&self, mut e: DescriptorEncoder<'_>) -> Result<(), std::fmt::Error> {
                let labels = [("selector", "fifo")];
                use prometheus_client::metrics::counter::ConstCounter;
                use prometheus_client::metrics::gauge::ConstGauge;
                encode_value(&mut e, "size", "Items.", &labels, &ConstGauge::new(10u64))?;
                encode_value(
                    &mut e,
                    "inserts",
                    "Inserted.",
                    &labels,
                    &ConstCounter::new(7u64),
                )
            }
        }
        let mut r = registry("replay");
        r.register_collector(Box::new(Snapshot));
        let text = render(&r).unwrap();
        assert!(
            text.contains("# TYPE warpzone_replay_size gauge\n"),
            "{text}"
        );
        assert!(
            text.contains("\nwarpzone_replay_size{selector=\"fifo\"} 10\n"),
            "{text}"
        );
        assert!(
            text.contains("\nwarpzone_replay_inserts_total{selector=\"fifo\"} 7\n"),
            "{text}"
        );
        assert!(
            text.contains("# HELP warpzone_replay_inserts Inserted.\n"),
            "{text}"
        );
    }
}
