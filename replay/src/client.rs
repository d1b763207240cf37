//! The client side: actors stream chunks through an [`InsertStream`] (bounded, acknowledged),
//! the learner pulls decoded batches from a [`SampleStream`] (prefetched) and sends
//! priorities back. Every request carries the protocol-version header.

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use warpzone_common::batch::SampledBatch;
use warpzone_proto::net::ClientHeaders;
use warpzone_proto::v1::{self, replay_client::ReplayClient as Grpc};

use crate::batch::{BatchError, CompressedBatch};
use crate::chunk::Chunk;
use crate::table::{InsertAck, UpdateOutcome};

const MAX_DECODED_BYTES: usize = 256 << 20;

/// Why a replay client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server address does not parse; carries it.
    #[error("invalid replay server address {0:?}; use host:port or http(s)://host:port")]
    Address(String),
    /// The connection to the server could not be made.
    #[error("cannot connect to the replay server at {addr}: {source}")]
    Connect {
        /// Address dialled.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The server answered with an error status.
    #[error("replay server answered {:?}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
    /// A sampled batch from the server failed to decode.
    #[error("replay server sent a bad batch: {0}")]
    Batch(#[from] BatchError),
    /// The server ended the stream without an error status, or the stream was already closed.
    #[error("the replay server closed the stream")]
    Closed,
    /// A batch-decoding task failed (panicked); carries why.
    #[error("batch decoding failed: {0}")]
    Worker(String),
}

impl ClientError {
    /// The gRPC status, when the server refused something.
    pub fn status(&self) -> Option<&tonic::Status> {
        match self {
            ClientError::Status(s) => Some(s),
            _ => None,
        }
    }
}

type Inner = Grpc<InterceptedService<Channel, ClientHeaders>>;

/// A connection to the replay server, cheap to clone; for actors (inserts) and the learner
/// (samples, priority updates).
#[derive(Debug, Clone)]
pub struct ReplayClient {
    inner: Inner,
}

impl ReplayClient {
    /// Connects to `addr` (`host:port`, `http://` or `https://`), with the process's
    /// transport security (token, TLS).
    pub async fn connect(addr: impl AsRef<str>) -> Result<Self, ClientError> {
        let addr = addr.as_ref();
        let endpoint = warpzone_proto::net::endpoint(addr).map_err(|e| match e {
            warpzone_proto::net::NetError::Tls(source) => ClientError::Connect {
                addr: addr.to_string(),
                source,
            },
            _ => ClientError::Address(addr.to_string()),
        })?;
        let channel = endpoint
            .tcp_nodelay(true)
            .initial_stream_window_size(Some(8 << 20))
            .initial_connection_window_size(Some(16 << 20))
            .connect()
            .await
            .map_err(|source| ClientError::Connect {
                addr: addr.to_string(),
                source,
            })?;
        let inner = Grpc::with_interceptor(channel, ClientHeaders)
            .max_decoding_message_size(MAX_DECODED_BYTES)
            .max_encoding_message_size(MAX_DECODED_BYTES);
        Ok(ReplayClient { inner })
    }

    /// Opens an insert stream that keeps at most `max_in_flight` chunks unacknowledged.
    pub async fn insert_stream(&self, max_in_flight: usize) -> Result<InsertStream, ClientError> {
        let max_in_flight = max_in_flight.max(1);
        let (tx, rx) = mpsc::channel(max_in_flight);
        let acks = self
            .inner
            .clone()
            .insert(ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(InsertStream {
            tx: Some(tx),
            acks,
            in_flight: 0,
            max_in_flight,
            acked: VecDeque::new(),
        })
    }

    /// Streams decoded batches of `batch_size` with importance exponent `beta`; the server and
    /// this client each keep up to `prefetch` batches ready.
    pub async fn sample_stream(
        &self,
        batch_size: usize,
        beta: f64,
        prefetch: usize,
    ) -> Result<SampleStream, ClientError> {
        self.sample_stream_with_timeout(batch_size, beta, prefetch, None)
            .await
    }

    /// [`ReplayClient::sample_stream`] where each batch may wait at most `timeout` on the rate
    /// limiter before the stream ends with DEADLINE_EXCEEDED.
    pub async fn sample_stream_with_timeout(
        &self,
        batch_size: usize,
        beta: f64,
        prefetch: usize,
        timeout: Option<std::time::Duration>,
    ) -> Result<SampleStream, ClientError> {
        let prefetch = prefetch.clamp(1, 64);
        let req = v1::SampleRequest {
            batch_size: batch_size.min(u32::MAX as usize) as u32,
            beta,
            prefetch: prefetch as u32,
            timeout_ms: timeout.map_or(0, |t| t.as_millis().clamp(1, u32::MAX as u128) as u32),
        };
        let mut inbound = self.inner.clone().sample(req).await?.into_inner();
        let (tx, rx) = mpsc::channel(prefetch);
        // Enough for the batches queued here, one being decoded and a few the caller holds.
        let recycler = BatchRecycler::new(prefetch + 4);
        let pool = recycler.clone();
        let task = tokio::spawn(async move {
            loop {
                let item = match inbound.message().await {
                    Ok(Some(msg)) => {
                        let pool = pool.clone();
                        tokio::task::spawn_blocking(move || {
                            let (obs, next_obs) = pool.take();
                            CompressedBatch::from_proto(msg).decode_reusing(obs, next_obs)
                        })
                        .await
                        .map_err(|e| ClientError::Worker(e.to_string()))
                        .and_then(|r| r.map_err(ClientError::from))
                    }
                    Ok(None) => break,
                    Err(status) => Err(ClientError::Status(status)),
                };
                let failed = item.is_err();
                if tx.send(item).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(SampleStream { rx, task, recycler })
    }

    /// Sets the priorities of sampled items, one per key; keys no longer stored are skipped.
    pub async fn update_priorities(
        &self,
        keys: &[u64],
        priorities: &[f64],
    ) -> Result<UpdateOutcome, ClientError> {
        let req = v1::UpdatePrioritiesRequest {
            keys: keys.to_vec(),
            priorities: priorities.to_vec(),
        };
        let r = self
            .inner
            .clone()
            .update_priorities(req)
            .await?
            .into_inner();
        Ok(UpdateOutcome {
            updated: r.updated,
            skipped_removed: r.skipped_removed,
        })
    }

    /// The server's table counters and settings.
    pub async fn info(&self) -> Result<v1::InfoResponse, ClientError> {
        Ok(self
            .inner
            .clone()
            .info(v1::InfoRequest {})
            .await?
            .into_inner())
    }

    /// Asks the server to write a checkpoint now; returns once it is on disk.
    pub async fn checkpoint(&self) -> Result<v1::CheckpointResponse, ClientError> {
        Ok(self
            .inner
            .clone()
            .checkpoint(v1::CheckpointRequest {})
            .await?
            .into_inner())
    }
}

/// An actor's insert stream. `send` waits while `max_in_flight` chunks are unacknowledged, so
/// a slow server slows the actor instead of queueing without bound. Acks arrive in order;
/// an acked chunk is stored on the server.
#[derive(Debug)]
pub struct InsertStream {
    tx: Option<mpsc::Sender<v1::InsertRequest>>,
    acks: Streaming<v1::InsertResponse>,
    in_flight: usize,
    max_in_flight: usize,
    acked: VecDeque<InsertAck>,
}

impl InsertStream {
    /// Sends a chunk, first waiting for acks while `max_in_flight` chunks are unacknowledged;
    /// fails with the server's status if it ended the call.
    pub async fn send(&mut self, chunk: Chunk) -> Result<(), ClientError> {
        while self.in_flight >= self.max_in_flight {
            self.recv_ack().await?;
        }
        let tx = self.tx.as_ref().ok_or(ClientError::Closed)?;
        if tx
            .send(v1::InsertRequest {
                chunk: Some(chunk.into_proto()),
            })
            .await
            .is_err()
        {
            // The server ended the call; its status says why.
            return Err(self.server_error().await);
        }
        self.in_flight += 1;
        Ok(())
    }

    async fn server_error(&mut self) -> ClientError {
        loop {
            match self.acks.message().await {
                Ok(Some(_)) => continue,
                Ok(None) => return ClientError::Closed,
                Err(s) => return ClientError::Status(s),
            }
        }
    }

    async fn recv_ack(&mut self) -> Result<(), ClientError> {
        match self.acks.message().await? {
            Some(a) => {
                self.in_flight = self.in_flight.saturating_sub(1);
                self.acked.push_back(InsertAck {
                    stream_id: a.stream_id,
                    episode_id: a.episode_id,
                    next_step: a.next_step,
                    items_created: a.items_created,
                    duplicate: a.duplicate,
                });
                Ok(())
            }
            None => Err(ClientError::Closed),
        }
    }

    /// Chunks sent but not yet acknowledged.
    pub fn in_flight(&self) -> usize {
        self.in_flight
    }

    /// Acks received so far, oldest first, removed from the stream.
    pub fn take_acks(&mut self) -> Vec<InsertAck> {
        self.acked.drain(..).collect()
    }

    /// Waits until every sent chunk is acknowledged.
    pub async fn flush(&mut self) -> Result<(), ClientError> {
        while self.in_flight > 0 {
            self.recv_ack().await?;
        }
        Ok(())
    }

    /// Flushes, closes the stream and returns the acks not yet taken.
    pub async fn finish(mut self) -> Result<Vec<InsertAck>, ClientError> {
        self.flush().await?;
        self.tx = None;
        while let Some(_extra) = self.acks.message().await? {}
        Ok(self.take_acks())
    }
}

/// Decoded batches from the server, in order. Dropping it ends the server's stream.
#[derive(Debug)]
pub struct SampleStream {
    rx: mpsc::Receiver<Result<SampledBatch, ClientError>>,
    task: JoinHandle<()>,
    recycler: BatchRecycler,
}

impl SampleStream {
    /// The next batch; `None` once the server ended the stream cleanly.
    pub async fn next(&mut self) -> Option<Result<SampledBatch, ClientError>> {
        self.rx.recv().await
    }

    /// Gives a used batch's stack buffers back for the stream's next batches (optional: a
    /// batch that is simply dropped costs fresh memory for a later one).
    pub fn recycle(&self, batch: SampledBatch) {
        self.recycler.recycle(batch);
    }
}

/// The obs and next-obs buffers of one batch.
type StackBuffers = (Vec<u8>, Vec<u8>);

/// Stack buffers of used batches, kept for the next ones. Reusing them saves the page
/// faults and kernel zeroing of ~14 MB of fresh memory per batch of 256 4x84x84 stacks,
/// which cost as much CPU as decompressing the frames.
#[derive(Debug, Clone)]
struct BatchRecycler {
    buffers: Arc<Mutex<Vec<StackBuffers>>>,
    max: usize,
}

impl BatchRecycler {
    fn new(max: usize) -> Self {
        BatchRecycler {
            buffers: Arc::new(Mutex::new(Vec::with_capacity(max))),
            max,
        }
    }

    /// Keeps `batch`'s obs and next-obs buffers, unless enough are kept already.
    pub fn recycle(&self, batch: SampledBatch) {
        let mut b = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        if b.len() < self.max {
            b.push((batch.obs, batch.next_obs));
        }
    }

    /// A kept pair of buffers, or empty ones.
    fn take(&self) -> StackBuffers {
        self.buffers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop()
            .unwrap_or_default()
    }
}

impl futures::Stream for SampleStream {
    type Item = Result<SampledBatch, ClientError>;
    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.rx.poll_recv(cx)
    }
}

impl Drop for SampleStream {
    fn drop(&mut self) {
        self.task.abort();
    }
}
