//! How long and how much a warpzone server gives one client: the deadline of a unary request
//! ([`REQUEST_TIMEOUT`]), the time a streaming request may take to deliver its next complete
//! message ([`next_message`]), and a budget of large answers a client may leave unread
//! ([`ReplyBudget`]).
//!
//! Connections and streams per connection are bounded in the `conn` and `net` modules;
//! these bound what each stream can hold and for how long. A client that
//! sends half a message and stops would otherwise keep its decode buffer (up to the
//! service's message limit) for the life of the connection, and keepalive pings cannot tell
//! it from a slow one: the peer answers them.

use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::Bytes;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::{Status, Streaming};

/// Deadline of a unary request, from its headers to the handler's answer (decoding the
/// request included). Generous: a replay checkpoint of a full table is a unary call and
/// takes tens of seconds; the point is that a stalled request ends, not that it is fast.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(300);

/// How long a streaming request (an actor's insert or rollout stream) may take to deliver
/// its next complete message. Actors send every few hundred milliseconds; a PPO actor waits
/// for one learner update between segments (seconds).
pub const MESSAGE_TIMEOUT: Duration = Duration::from_secs(120);

/// Largest request the health service decodes: a health check is a service name.
pub const HEALTH_MAX_REQUEST_BYTES: usize = 1024;

/// Largest header block a server accepts on one request (HTTP/2's default is 16 MiB).
pub const MAX_HEADER_LIST_BYTES: u32 = 16 << 10;

/// The next message of `stream`, or DEADLINE_EXCEEDED when none completes within `within`
/// (the stream is then to be ended: what it had half sent is dropped with it).
pub async fn next_message<T>(
    stream: &mut Streaming<T>,
    within: Duration,
) -> Result<Option<T>, Status> {
    match tokio::time::timeout(within, stream.message()).await {
        Ok(r) => r,
        Err(_) => Err(Status::deadline_exceeded(format!(
            "no complete message in {} s: the stream is closed (what was half sent is \
             dropped); reconnect and send each message whole",
            within.as_secs_f64()
        ))),
    }
}

/// A bound on answers of some methods that are sent but not yet read: each takes a permit
/// until its body is sent in full or dropped (the stream reset, the connection gone), and a
/// request that finds none left is refused with RESOURCE_EXHAUSTED. For answers of
/// megabytes (model weights) a client that asks and never reads would otherwise pin one
/// encoded copy per request in the server's send buffers.
#[derive(Debug, Clone)]
pub struct ReplyBudget {
    paths: Arc<[&'static str]>,
    permits: Arc<Semaphore>,
    max: usize,
    setting: &'static str,
}

impl ReplyBudget {
    /// A budget of `permits` (of `max` in all) for the gRPC methods at `paths`
    /// (`/package.Service/Method`); `setting` names the config value that raises it.
    pub fn new(
        paths: &[&'static str],
        permits: Arc<Semaphore>,
        max: usize,
        setting: &'static str,
    ) -> Self {
        Self {
            paths: paths.into(),
            permits,
            max,
            setting,
        }
    }

    fn refusal(&self) -> http::Response<tonic::body::Body> {
        Status::resource_exhausted(format!(
            "all {} large answers this server may have unread are taken: read the answers \
             you asked for, stop some clients, or raise {}",
            self.max, self.setting
        ))
        .into_http()
    }
}

impl<S> tower_layer::Layer<S> for ReplyBudget {
    type Service = Budgeted<S>;
    fn layer(&self, inner: S) -> Budgeted<S> {
        Budgeted {
            inner,
            budget: self.clone(),
        }
    }
}

/// A service whose answers to some methods hold a [`ReplyBudget`] permit.
#[derive(Debug, Clone)]
pub struct Budgeted<S> {
    inner: S,
    budget: ReplyBudget,
}

type BoxFuture<T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send>>;

impl<S, B> tower_service::Service<http::Request<B>> for Budgeted<S>
where
    S: tower_service::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        if !self.budget.paths.contains(&req.uri().path()) {
            return Box::pin(self.inner.call(req));
        }
        let Ok(permit) = self.budget.permits.clone().try_acquire_owned() else {
            let refused = self.budget.refusal();
            return Box::pin(async move { Ok(refused) });
        };
        let fut = self.inner.call(req);
        Box::pin(async move {
            let resp = fut.await?;
            Ok(resp.map(|body| {
                tonic::body::Body::new(Held {
                    body,
                    rest: Bytes::new(),
                    _permit: permit,
                })
            }))
        })
    }
}

/// Largest piece of an answer handed to HTTP/2 at a time. HTTP/2 takes a body's next piece
/// as soon as the stream has any send window left and buffers all of it, so a whole
/// encoded message would sit in its send buffer, with the body (and its permit) gone,
/// while the client reads nothing. In pieces, the body is drained only as the client reads.
const PIECE_BYTES: usize = 64 << 10;

/// A response body with the permit it holds until it is sent or dropped.
struct Held {
    body: tonic::body::Body,
    /// What is left of the data frame being handed out in pieces.
    rest: Bytes,
    _permit: OwnedSemaphorePermit,
}

impl Held {
    fn piece(&mut self) -> http_body::Frame<Bytes> {
        let n = self.rest.len().min(PIECE_BYTES);
        http_body::Frame::data(self.rest.split_to(n))
    }
}

impl http_body::Body for Held {
    type Data = Bytes;
    type Error = <tonic::body::Body as http_body::Body>::Error;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, Self::Error>>> {
        if !self.rest.is_empty() {
            return Poll::Ready(Some(Ok(self.piece())));
        }
        match std::pin::Pin::new(&mut self.body).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => match frame.into_data() {
                Ok(data) => {
                    self.rest = data;
                    Poll::Ready(Some(Ok(self.piece())))
                }
                Err(trailers) => Poll::Ready(Some(Ok(trailers))),
            },
            other => other,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.rest.is_empty() && self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        let inner = self.body.size_hint();
        let rest = self.rest.len() as u64;
        let mut hint = http_body::SizeHint::new();
        hint.set_lower(inner.lower() + rest);
        if let Some(upper) = inner.upper() {
            hint.set_upper(upper + rest);
        }
        hint
    }
}
