//! PPO's experience path from actors to the learner: the [`Segment`] both sides agree on,
//! its wire form (observations as one lz4 block), the learner's [`RolloutServer`] (decode,
//! validate, queue with backpressure) and the actors' [`RolloutClient`].
//!
//! Bounds: a segment has at most `max_steps` steps of the learner's observation shape, so
//! one message is at most `(max_steps + 1) * obs_len` bytes once decompressed, and the
//! declared size is checked before anything is allocated. The server reads a stream's next
//! segment only after the previous one is queued, and the queue is bounded, so a client
//! can make the learner hold at most one segment per stream beyond the queue.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use futures::Stream;
use prost::bytes::Bytes;
use tokio::sync::mpsc;
use tonic::service::interceptor::InterceptedService;
use tonic::{Request, Response, Status, Streaming};
use warpzone_common::batch::ObsShape;
use warpzone_proto::net::{ClientHeaders, check_request};
use warpzone_proto::v1 as pb;

/// One env's fixed-length stretch of experience, as an actor sends it.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// `len + 1` uint8 observations, back to back: one per step and, last, the observation
    /// after the final step (the bootstrap).
    pub obs: Vec<u8>,
    /// Action of each step.
    pub actions: Vec<u32>,
    /// Log-probability of each action under the actor's policy.
    pub log_probs: Vec<f32>,
    /// Reward of each step.
    pub rewards: Vec<f32>,
    /// The step ended its episode in a terminal state.
    pub terminated: Vec<bool>,
    /// The step hit the time limit.
    pub truncated: Vec<bool>,
    /// Where truncated: the actor's value of the observation the episode was cut at (the
    /// next observation is already the new episode's first).
    pub truncation_values: Vec<f32>,
    /// Weights version the actor acted with.
    pub policy_version: u64,
}

/// Why a segment was refused or the rollout stream failed.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    /// A segment does not fit the learner's model or its own fields disagree.
    #[error("bad rollout segment: {0}")]
    BadSegment(String),
    /// The client could not connect.
    #[error(
        "cannot reach the learner's rollout service at {addr}: {source}; check the learner runs with algorithm = \"ppo\" and --learner-addr"
    )]
    Connect {
        /// Address dialled.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The learner answered with an error status, or the stream broke.
    #[error("rollout stream failed: {0}")]
    Rpc(#[from] Status),
    /// The learner closed the stream (it is shutting down).
    #[error("the learner closed the rollout stream")]
    Closed,
    /// TLS or token setup failed.
    #[error("transport security")]
    Security(#[from] warpzone_proto::net::NetError),
}

impl Segment {
    /// A segment with no steps yet, to be acted with weights `policy_version`.
    pub fn empty(policy_version: u64) -> Self {
        Self {
            obs: Vec::new(),
            actions: Vec::new(),
            log_probs: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            truncation_values: Vec::new(),
            policy_version,
        }
    }

    /// Steps in the segment.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True for a segment without steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Checks the arrays agree with each other, with `obs_len` bytes per observation and
    /// with `num_actions`; the message says which field is off.
    pub fn validate(&self, obs_len: usize, num_actions: usize) -> Result<(), RolloutError> {
        let bad = |m: String| Err(RolloutError::BadSegment(m));
        let n = self.len();
        if n == 0 {
            return bad("it has no steps".into());
        }
        let per_step = [
            ("log_probs", self.log_probs.len()),
            ("rewards", self.rewards.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("truncation_values", self.truncation_values.len()),
        ];
        for (name, len) in per_step {
            if len != n {
                return bad(format!(
                    "{name} has {len} entries for {n} actions; send one per step"
                ));
            }
        }
        if self.obs.len() != (n + 1) * obs_len {
            return bad(format!(
                "obs has {} bytes, expected {} observations of {obs_len} bytes (one per step and the bootstrap)",
                self.obs.len(),
                n + 1
            ));
        }
        if let Some(a) = self.actions.iter().find(|&&a| a as usize >= num_actions) {
            return bad(format!(
                "action {a} is outside the {num_actions}-action set"
            ));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !finite(&self.rewards) || !finite(&self.log_probs) || !finite(&self.truncation_values) {
            return bad("a reward, log-probability or truncation value is not finite".into());
        }
        if self.log_probs.iter().any(|&l| l > 0.0) {
            return bad(
                "a log-probability is above 0; send log pi(a|x), not a probability or logit".into(),
            );
        }
        Ok(())
    }

    /// The wire form, observations compressed as one lz4 block.
    pub fn encode(
        &self,
        shape: ObsShape,
        actor_id: u64,
        env_id: u32,
        sequence: u64,
    ) -> pb::RolloutSegment {
        pb::RolloutSegment {
            actor_id,
            env_id,
            sequence,
            stack: shape.stack as u32,
            height: shape.height as u32,
            width: shape.width as u32,
            obs_lz4: Bytes::from(lz4_flex::block::compress(&self.obs)),
            obs_bytes: self.obs.len() as u64,
            actions: self.actions.clone(),
            log_probs: self.log_probs.clone(),
            rewards: self.rewards.clone(),
            terminated: self.terminated.clone(),
            truncated: self.truncated.clone(),
            truncation_values: self.truncation_values.clone(),
            policy_version: self.policy_version,
        }
    }

    /// Decodes and validates a received segment against the learner's observation shape,
    /// action count and longest segment. Sizes are checked before decompressing, so a
    /// message cannot make the learner allocate more than one full segment.
    pub fn decode(
        msg: pb::RolloutSegment,
        shape: ObsShape,
        num_actions: usize,
        max_steps: usize,
    ) -> Result<Self, RolloutError> {
        let bad = |m: String| Err(RolloutError::BadSegment(m));
        let got = (msg.stack as usize, msg.height as usize, msg.width as usize);
        if got != (shape.stack, shape.height, shape.width) {
            return bad(format!(
                "observations are {}x{}x{}, the learner's model takes {}x{}x{}: run the actor with the learner's preset",
                got.0, got.1, got.2, shape.stack, shape.height, shape.width
            ));
        }
        let n = msg.actions.len();
        if n == 0 || n > max_steps {
            return bad(format!(
                "it has {n} steps; send 1 to {max_steps} (the learner's learner.ppo.segment_len)"
            ));
        }
        let want = (n + 1) * shape.len();
        if msg.obs_bytes != want as u64 {
            return bad(format!(
                "obs_bytes is {}, {} observations of {} bytes are {want}",
                msg.obs_bytes,
                n + 1,
                shape.len()
            ));
        }
        let obs = lz4_flex::block::decompress(&msg.obs_lz4, want)
            .map_err(|e| RolloutError::BadSegment(format!("obs_lz4 does not decompress: {e}")))?;
        if obs.len() != want {
            return bad(format!(
                "obs_lz4 decompresses to {} bytes, obs_bytes says {want}",
                obs.len()
            ));
        }
        let s = Segment {
            obs,
            actions: msg.actions,
            log_probs: msg.log_probs,
            rewards: msg.rewards,
            terminated: msg.terminated,
            truncated: msg.truncated,
            truncation_values: msg.truncation_values,
            policy_version: msg.policy_version,
        };
        s.validate(shape.len(), num_actions)?;
        Ok(s)
    }
}

/// Counters of the rollout service, shared with the learner's metrics.
#[derive(Debug, Default)]
pub struct RolloutCounters {
    /// Segments queued for learning.
    pub accepted: AtomicU64,
    /// Segments refused as malformed.
    pub refused: AtomicU64,
    /// Steps in accepted segments.
    pub steps: AtomicU64,
}

/// The learner's end of the rollout stream: checks each segment and queues it.
#[derive(Debug, Clone)]
pub struct RolloutServer {
    queue: mpsc::Sender<Segment>,
    shape: ObsShape,
    num_actions: usize,
    max_steps: usize,
    version: Arc<AtomicU64>,
    counters: Arc<RolloutCounters>,
    closed: tokio::sync::watch::Receiver<bool>,
    /// How long a stream may take to deliver its next segment (see
    /// [`warpzone_proto::limits::next_message`]).
    message_timeout: std::time::Duration,
}

/// Ends every open rollout stream of its [`RolloutServer`] (the learner is stopping), so
/// the server's graceful shutdown need not wait for actors to hang up.
#[derive(Debug)]
pub struct RolloutCloser(tokio::sync::watch::Sender<bool>);

impl RolloutCloser {
    /// Closes the streams; new ones are refused.
    pub fn close(&self) {
        let _ = self.0.send(true);
    }
}

impl RolloutServer {
    /// A server queueing into `queue` segments of at most `max_steps` steps for a model of
    /// `shape` and `num_actions`; `version` is the learner's current weights version. The
    /// closer ends its streams.
    pub fn new(
        queue: mpsc::Sender<Segment>,
        shape: ObsShape,
        num_actions: usize,
        max_steps: usize,
        version: Arc<AtomicU64>,
        counters: Arc<RolloutCounters>,
    ) -> (Self, RolloutCloser) {
        let (tx, closed) = tokio::sync::watch::channel(false);
        let server = Self {
            queue,
            shape,
            num_actions,
            max_steps,
            version,
            counters,
            closed,
            message_timeout: warpzone_proto::limits::MESSAGE_TIMEOUT,
        };
        (server, RolloutCloser(tx))
    }

    /// The same server, ending a stream that takes longer than `within` to deliver its next
    /// segment (default [`warpzone_proto::limits::MESSAGE_TIMEOUT`]).
    #[must_use]
    pub fn with_message_timeout(mut self, within: std::time::Duration) -> Self {
        self.message_timeout = within;
        self
    }

    /// The gRPC routes to mount next to the weight service (token and protocol checked).
    pub fn routes(self) -> tonic::service::Routes {
        let svc = pb::rollout_service_server::RolloutServiceServer::new(self)
            .max_decoding_message_size(crate::weights::MAX_MESSAGE_BYTES);
        tonic::service::Routes::new(InterceptedService::new(svc, check_request))
    }

    fn answer(&self, req: pb::SegmentRequest) -> (Option<Segment>, pb::SegmentAck) {
        let Some(msg) = req.segment else {
            return (None, self.ack(0, Some("request has no segment".into())));
        };
        let seq = msg.sequence;
        match Segment::decode(msg, self.shape, self.num_actions, self.max_steps) {
            Ok(s) => (Some(s), self.ack(seq, None)),
            Err(e) => {
                self.counters.refused.fetch_add(1, Ordering::Relaxed);
                (None, self.ack(seq, Some(e.to_string())))
            }
        }
    }

    fn ack(&self, sequence: u64, error: Option<String>) -> pb::SegmentAck {
        pb::SegmentAck {
            sequence,
            accepted: error.is_none(),
            error: error.unwrap_or_default(),
            learner_version: self.version.load(Ordering::Relaxed),
        }
    }
}

type AckStream = Pin<Box<dyn Stream<Item = Result<pb::SegmentAck, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl pb::rollout_service_server::RolloutService for RolloutServer {
    type StreamSegmentsStream = AckStream;

    async fn stream_segments(
        &self,
        req: Request<Streaming<pb::SegmentRequest>>,
    ) -> Result<Response<AckStream>, Status> {
        let mut inbound = req.into_inner();
        let this = self.clone();
        // One ack in flight per stream: the next segment is read only once this one is
        // queued (or refused) and its ack taken by the transport.
        let (ack_tx, ack_rx) = mpsc::channel(1);
        let mut closed = self.closed.clone();
        tokio::spawn(async move {
            loop {
                let next = tokio::select! {
                    m = warpzone_proto::limits::next_message(&mut inbound, this.message_timeout) => Some(m),
                    _ = closed.wait_for(|c| *c) => None,
                };
                let Some(msg) = next else {
                    let _ = ack_tx
                        .send(Err(Status::unavailable(
                            "the learner is shutting down: reconnect to the next one",
                        )))
                        .await;
                    return;
                };
                let req = match msg {
                    Ok(Some(r)) => r,
                    Ok(None) => return,
                    Err(e) => {
                        let _ = ack_tx.send(Err(e)).await;
                        return;
                    }
                };
                let (segment, ack) = this.answer(req);
                if let Some(s) = segment {
                    let steps = s.len() as u64;
                    if this.queue.send(s).await.is_err() {
                        let _ = ack_tx
                            .send(Err(Status::unavailable(
                                "the learner is shutting down: reconnect to the next one",
                            )))
                            .await;
                        return;
                    }
                    this.counters.accepted.fetch_add(1, Ordering::Relaxed);
                    this.counters.steps.fetch_add(steps, Ordering::Relaxed);
                }
                if ack_tx.send(Ok(ack)).await.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(ack_rx),
        )))
    }
}

/// An actor's stream of segments to the learner, with a bound on unacknowledged ones.
#[derive(Debug)]
pub struct RolloutClient {
    tx: mpsc::Sender<pb::SegmentRequest>,
    acks: Streaming<pb::SegmentAck>,
    in_flight: usize,
    max_in_flight: usize,
}

/// What the learner said about one segment.
#[derive(Debug, Clone, PartialEq)]
pub struct Ack {
    /// The segment's sequence number.
    pub sequence: u64,
    /// Why it was refused, if it was.
    pub refused: Option<String>,
    /// The learner's weights version at the time.
    pub learner_version: u64,
}

impl RolloutClient {
    /// Opens a rollout stream to the learner at `addr` allowing `max_in_flight`
    /// unacknowledged segments (at least 1).
    pub async fn connect(addr: &str, max_in_flight: usize) -> Result<Self, RolloutError> {
        let endpoint = warpzone_proto::net::endpoint(addr)?;
        let channel = endpoint
            .connect()
            .await
            .map_err(|source| RolloutError::Connect {
                addr: addr.to_owned(),
                source,
            })?;
        let mut client = pb::rollout_service_client::RolloutServiceClient::with_interceptor(
            channel,
            ClientHeaders,
        )
        .max_encoding_message_size(crate::weights::MAX_MESSAGE_BYTES);
        let max_in_flight = max_in_flight.max(1);
        let (tx, rx) = mpsc::channel(max_in_flight);
        let acks = client
            .stream_segments(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(Self {
            tx,
            acks,
            in_flight: 0,
            max_in_flight,
        })
    }

    /// Sends a segment, first waiting for acks while `max_in_flight` are unanswered;
    /// returns the acks received meanwhile.
    pub async fn send(&mut self, segment: pb::RolloutSegment) -> Result<Vec<Ack>, RolloutError> {
        let mut acks = Vec::new();
        while self.in_flight >= self.max_in_flight {
            acks.push(self.next_ack().await?);
        }
        self.tx
            .send(pb::SegmentRequest {
                segment: Some(segment),
            })
            .await
            .map_err(|_| RolloutError::Closed)?;
        self.in_flight += 1;
        Ok(acks)
    }

    /// Waits for every outstanding ack.
    pub async fn flush(&mut self) -> Result<Vec<Ack>, RolloutError> {
        let mut acks = Vec::new();
        while self.in_flight > 0 {
            acks.push(self.next_ack().await?);
        }
        Ok(acks)
    }

    async fn next_ack(&mut self) -> Result<Ack, RolloutError> {
        let a = self.acks.message().await?.ok_or(RolloutError::Closed)?;
        self.in_flight = self.in_flight.saturating_sub(1);
        Ok(Ack {
            sequence: a.sequence,
            refused: (!a.accepted).then_some(a.error),
            learner_version: a.learner_version,
        })
    }
}
