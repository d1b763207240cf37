//! [`ReplayConnector`] over the gRPC replay server (`warpzone_replay::client`). Sampler
//! threads are plain threads; each drives its own sample stream on the tokio runtime
//! through a handle, so network I/O stays on tokio and decoding on its blocking pool.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::runtime::Handle;
use warpzone_common::batch::SampledBatch;
use warpzone_replay::client::{ClientError, ReplayClient, SampleStream};

use crate::pipeline::{BatchSource, PrioritySink, ReplayConnector, SourceError};

/// How long one wait for a batch lasts before the sampler re-checks the stop flag.
const POLL: Duration = Duration::from_millis(200);

fn source_error(e: ClientError) -> SourceError {
    match e {
        ClientError::Batch(b) => SourceError::Protocol(b.to_string()),
        ClientError::Status(s)
            if s.code() == tonic::Code::FailedPrecondition
                || s.code() == tonic::Code::InvalidArgument =>
        {
            SourceError::Protocol(format!("{:?}: {}", s.code(), s.message()))
        }
        other => SourceError::Unavailable(other.to_string()),
    }
}

/// Connects the learner to a replay server at `addr`.
#[derive(Debug, Clone)]
pub struct GrpcReplay {
    /// Replay server address, as [`ReplayClient::connect`] takes it.
    pub addr: String,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Batches the server and the client each keep ready per stream.
    pub prefetch: usize,
    /// Importance-sampling exponent new sources start with; each source then follows the
    /// annealed beta.
    pub beta: f64,
    /// Tokio runtime the streams and priority updates run on.
    pub handle: Handle,
    /// Set when the learner stops; blocked samplers notice within 200 ms (`POLL`).
    pub stop: Arc<AtomicBool>,
}

impl GrpcReplay {
    /// Takes batch size, prefetch and the starting beta from `config.replay`; connects
    /// lazily, on the first batch.
    pub fn new(
        addr: &str,
        config: &crate::LearnerConfig,
        handle: Handle,
        stop: Arc<AtomicBool>,
    ) -> Self {
        Self {
            addr: addr.to_owned(),
            batch_size: config.replay.batch_size,
            prefetch: config.replay.prefetch,
            beta: config.replay.beta_start,
            handle,
            stop,
        }
    }
}

/// One sample stream.
pub struct GrpcSource {
    cfg: GrpcReplay,
    client: Option<ReplayClient>,
    stream: Option<SampleStream>,
}

impl std::fmt::Debug for GrpcSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrpcSource")
            .field("addr", &self.cfg.addr)
            .field("open", &self.stream.is_some())
            .finish()
    }
}

impl BatchSource for GrpcSource {
    fn recycle(&mut self, batch: SampledBatch) {
        if let Some(s) = &self.stream {
            s.recycle(batch);
        }
    }

    fn next_batch(&mut self) -> Result<Option<SampledBatch>, SourceError> {
        let cfg = self.cfg.clone();
        let (client, stream) = (&mut self.client, &mut self.stream);
        let r = cfg.handle.clone().block_on(async {
            loop {
                if cfg.stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                if client.is_none() {
                    *client = Some(ReplayClient::connect(&cfg.addr).await?);
                }
                if stream.is_none()
                    && let Some(c) = client.as_ref()
                {
                    *stream = Some(
                        c.sample_stream(cfg.batch_size, cfg.beta, cfg.prefetch)
                            .await?,
                    );
                }
                let Some(s) = stream.as_mut() else { continue };
                match tokio::time::timeout(POLL, s.next()).await {
                    Err(_) => continue,
                    Ok(Some(item)) => return item.map(Some),
                    Ok(None) => return Err(ClientError::Closed),
                }
            }
        });
        r.map_err(|e| {
            // Reconnect from scratch after any failure.
            self.stream = None;
            if !matches!(e, ClientError::Batch(_)) {
                self.client = None;
            }
            source_error(e)
        })
    }

    fn set_beta(&mut self, beta: f64) {
        if (beta - self.cfg.beta).abs() > 1e-9 {
            self.cfg.beta = beta;
            // The server fixes beta per stream: reopen with the new one.
            self.stream = None;
        }
    }
}

/// Priority updates over one client.
pub struct GrpcSink {
    cfg: GrpcReplay,
    client: Option<ReplayClient>,
}

impl std::fmt::Debug for GrpcSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrpcSink")
            .field("addr", &self.cfg.addr)
            .finish()
    }
}

impl PrioritySink for GrpcSink {
    fn update_priorities(&mut self, keys: &[u64], priorities: &[f32]) -> Result<(), SourceError> {
        let p: Vec<f64> = priorities.iter().map(|&x| x as f64).collect();
        let cfg = self.cfg.clone();
        let client = &mut self.client;
        let r = cfg.handle.block_on(async {
            if client.is_none() {
                *client = Some(ReplayClient::connect(&cfg.addr).await?);
            }
            match client.as_ref() {
                Some(c) => c.update_priorities(keys, &p).await.map(|_| ()),
                None => Err(ClientError::Closed),
            }
        });
        r.map_err(|e| {
            self.client = None;
            source_error(e)
        })
    }
}

impl ReplayConnector for GrpcReplay {
    fn batch_source(&self, _sampler: usize) -> Result<Box<dyn BatchSource>, SourceError> {
        Ok(Box::new(GrpcSource {
            cfg: self.clone(),
            client: None,
            stream: None,
        }))
    }
    fn priority_sink(&self) -> Result<Box<dyn PrioritySink>, SourceError> {
        Ok(Box::new(GrpcSink {
            cfg: self.clone(),
            client: None,
        }))
    }
}

/// [`crate::run`](fn@crate::run) against a replay server at `replay_addr`.
pub async fn run_with_replay(
    config: crate::LearnerConfig,
    replay_addr: &str,
    listeners: crate::Listeners,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<crate::RunSummary, crate::LearnerError> {
    let shared = crate::Shared::new();
    let connector = GrpcReplay::new(replay_addr, &config, Handle::current(), shared.stop.clone());
    crate::run_with(config, Arc::new(connector), listeners, shared, shutdown).await
}
