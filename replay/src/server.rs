//! The gRPC face of the table: insert/sample streams, priority updates, info, checkpoints,
//! the standard health service, protocol-version checks and message-size limits, plus the
//! periodic checkpoint and metrics tasks. All errors become a `tonic::Status` in one place:
//! `impl From<ServiceError> for Status`.

use std::collections::HashSet;
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};
use warpzone_proto::v1::replay_server::{Replay, ReplayServer};
use warpzone_proto::v1::{self};

use crate::checkpoint::{self, CheckpointError, Written};
use crate::chunk::{Chunk, ChunkError, ChunkLimits};
use crate::config::{ConfigError, ReplayConfig};
use crate::metrics::{self, Rates, ServerMetrics};
use crate::table::{LOCAL_OWNER, Table, TableError};

/// Largest message the server sends (sample batches).
const MAX_ENCODED_BYTES: usize = 256 << 20;
/// Acks an insert stream may have unread before the server stops reading its chunks.
const ACK_BUFFER: usize = 16;
/// Items copied per lock hold while checkpointing.
const SNAPSHOT_SLICE: usize = 4096;

/// Everything that can go wrong serving a request; mapped to a `Status` in one place.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// An inserted chunk failed decoding or validation.
    #[error(transparent)]
    Chunk(#[from] ChunkError),
    /// The table refused the request.
    #[error(transparent)]
    Table(#[from] TableError),
    /// Writing a requested checkpoint failed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// An insert request carries no chunk.
    #[error("insert request has no chunk; set InsertRequest.chunk")]
    MissingChunk,
    /// A checkpoint is requested but `checkpoint.dir` is not set.
    #[error("checkpoints are disabled; set checkpoint.dir in the replay config")]
    NoCheckpointDir,
    /// The server is shutting down; inserts still in flight get this.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// A blocking task or thread failed (panicked, could not start or died); carries why.
    #[error("a worker task failed: {0}")]
    Worker(String),
    /// Every sample stream the server allows is open.
    #[error(
        "all {0} sample streams are open: close one, or raise replay.max_sample_streams on the server"
    )]
    TooManySampleStreams(usize),
    /// An insert stream sends more env streams than one connection may.
    #[error(
        "this insert stream already sent {0} env streams, the most one connection may; \
         split the envs over more actors, or raise replay.max_streams_per_connection on the server"
    )]
    TooManyConnectionStreams(usize),
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Status {
        let msg = e.to_string();
        match e {
            ServiceError::Chunk(_) | ServiceError::MissingChunk => Status::invalid_argument(msg),
            ServiceError::Table(t) => match t {
                TableError::Shape { .. }
                | TableError::Inconsistent(_)
                | TableError::BatchSize(_)
                | TableError::Beta(_)
                | TableError::UpdateLength { .. }
                | TableError::BadPriority { .. } => Status::invalid_argument(msg),
                TableError::UnknownKey { .. } => Status::not_found(msg),
                TableError::OutOfOrder { .. } | TableError::UnknownStream { .. } => {
                    Status::failed_precondition(msg)
                }
                TableError::TooManyStreams { .. } => Status::resource_exhausted(msg),
                TableError::Timeout { .. } => Status::deadline_exceeded(msg),
                TableError::Cancelled => Status::cancelled(msg),
                TableError::Closed => Status::unavailable(msg),
                TableError::Internal(_) => Status::internal(msg),
            },
            ServiceError::Checkpoint(_) | ServiceError::Worker(_) => Status::internal(msg),
            ServiceError::NoCheckpointDir => Status::failed_precondition(msg),
            ServiceError::ShuttingDown => Status::unavailable(msg),
            ServiceError::TooManySampleStreams(_) | ServiceError::TooManyConnectionStreams(_) => {
                Status::resource_exhausted(msg)
            }
        }
    }
}

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The replay config is invalid.
    #[error("invalid replay config: {0}")]
    Config(#[from] ConfigError),
    /// The checkpoint to restore could not be read.
    #[error("cannot restore the replay checkpoint: {0}")]
    Restore(#[from] CheckpointError),
    /// The table refused the restored snapshot.
    #[error("cannot load the checkpoint into the table: {0}")]
    Load(#[from] TableError),
    /// The Prometheus metrics address could not be bound.
    #[error("cannot bind the metrics address {addr}: {source}")]
    MetricsBind {
        /// The address configured in `metrics_addr`.
        addr: std::net::SocketAddr,
        /// The bind error.
        source: std::io::Error,
    },
    /// The gRPC server failed to bind or serve.
    #[error("gRPC transport failed: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// TLS or token setup failed.
    #[error("transport security")]
    Security(#[from] warpzone_proto::net::NetError),
    /// A startup task (checkpoint restore) failed or panicked; carries why.
    #[error("a startup task failed: {0}")]
    Worker(String),
}

/// What a server run did, returned when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeSummary {
    /// Items restored from the checkpoint at start.
    pub restored_items: u64,
    /// Open streams restored from the checkpoint at start.
    pub restored_streams: u64,
    /// The checkpoint written at shutdown; `None` when checkpoints are disabled or it failed.
    pub final_checkpoint: Option<Written>,
}

struct Shared {
    table: Arc<Table>,
    limits: ChunkLimits,
    checkpoint_dir: Option<PathBuf>,
    /// One checkpoint at a time; the writing thread holds it until it is done, so a
    /// checkpoint whose caller went away (the periodic task aborted at shutdown) still
    /// finishes before the next one starts writing the same file.
    checkpointing: Arc<tokio::sync::Mutex<()>>,
    shutdown: watch::Receiver<bool>,
    /// One permit per open sample stream, held by its task.
    sample_streams: Arc<tokio::sync::Semaphore>,
    max_sample_streams: usize,
    max_streams_per_connection: usize,
    /// How long an insert stream may take to deliver its next chunk.
    message_timeout: Duration,
    /// The next insert stream's owner number (see `Table::insert_from`).
    next_owner: AtomicU64,
    /// Insert and sample latencies, exposed on `/metrics`.
    metrics: ServerMetrics,
}

/// Transitions one sample stream may hold in batches made ahead of the learner's reads
/// (prefetch x batch size): with the stream limit, a bound on what learners can make the
/// server hold in memory, whatever they ask for.
pub const MAX_PREFETCHED_TRANSITIONS: usize = 65_536;

/// Makes the calling thread yield the CPU to the server's other threads (Linux: a thread's
/// nice value is its own). Best effort: without it the checkpoint just competes normally.
fn lower_thread_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and setpriority only read their integer arguments.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 15);
    }
}

impl Shared {
    /// Writes a checkpoint; returns it, its duration and the longest the table was locked.
    async fn checkpoint(&self) -> Result<(Written, Duration, Duration), ServiceError> {
        let dir = self
            .checkpoint_dir
            .clone()
            .ok_or(ServiceError::NoCheckpointDir)?;
        let one = self.checkpointing.clone().lock_owned().await;
        let table = self.table.clone();
        let start = Instant::now();
        // Its own thread, writing at a lower CPU priority: checksumming and writing hundreds
        // of MB must not take cores from inserts and samples (measured on 2 cores: 160 ms gaps
        // in both at normal priority, against ~25 ms without a checkpoint).
        let (tx, rx) = tokio::sync::oneshot::channel();
        std::thread::Builder::new()
            .name("replay-checkpoint".into())
            .spawn(move || {
                let _one = one;
                let r = (|| {
                    // Collecting takes the table lock in short slices, so it runs at normal
                    // priority: a deprioritised thread preempted while holding the lock
                    // stalls every insert and sample (seen: 296 ms holds on a busy machine).
                    let (snap, locked) = table.snapshot_timed(SNAPSHOT_SLICE);
                    lower_thread_priority();
                    let w = checkpoint::write(&dir, &snap)?;
                    table.note_checkpoint();
                    Ok::<_, CheckpointError>((w, locked))
                })();
                let _ = tx.send(r);
            })
            .map_err(|e| {
                ServiceError::Worker(format!("cannot start the checkpoint thread: {e}"))
            })?;
        let (written, locked) = rx
            .await
            .map_err(|_| ServiceError::Worker("the checkpoint thread died".into()))??;
        let took = start.elapsed();
        tracing::info!(items = written.items, streams = written.streams, bytes = written.bytes, secs = took.as_secs_f64(), max_lock_ms = locked.as_secs_f64() * 1e3, path = %written.path.display(), "replay checkpoint written");
        Ok((written, took, locked))
    }
}

/// The gRPC replay service: a handle to the shared table, checkpointing and metrics.
#[derive(Clone)]
pub struct ReplayService {
    shared: Arc<Shared>,
}

#[tonic::async_trait]
impl Replay for ReplayService {
    type InsertStream = ReceiverStream<Result<v1::InsertResponse, Status>>;
    type SampleStream = ReceiverStream<Result<v1::SampleResponse, Status>>;

    async fn insert(
        &self,
        request: Request<Streaming<v1::InsertRequest>>,
    ) -> Result<Response<Self::InsertStream>, Status> {
        let inbound = request.into_inner();
        // Bounded: if the actor stops reading acks, this task stops reading chunks, HTTP/2
        // flow control fills up and the actor's sends wait.
        let (tx, rx) = mpsc::channel(ACK_BUFFER);
        let shared = self.shared.clone();
        let owner = shared.next_owner.fetch_add(1, Ordering::Relaxed);
        tokio::spawn(async move {
            let sent = serve_insert_stream(&shared, inbound, tx, owner).await;
            // Whatever ended it, its open episodes now wait for their actor to reconnect.
            shared.table.detach(owner, &sent, Instant::now());
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn sample(
        &self,
        request: Request<v1::SampleRequest>,
    ) -> Result<Response<Self::SampleStream>, Status> {
        let r = request.into_inner();
        let batch_size = r.batch_size as usize;
        if batch_size == 0 || batch_size > crate::table::MAX_BATCH {
            return Err(ServiceError::from(TableError::BatchSize(batch_size)).into());
        }
        if !r.beta.is_finite() || r.beta < 0.0 {
            return Err(ServiceError::from(TableError::Beta(r.beta)).into());
        }
        let asked = if r.prefetch == 0 {
            2
        } else {
            r.prefetch.min(64) as usize
        };
        let prefetch = asked.min((MAX_PREFETCHED_TRANSITIONS / batch_size).max(1));
        let stream_permit = self
            .shared
            .sample_streams
            .clone()
            .try_acquire_owned()
            .map_err(|_| ServiceError::TooManySampleStreams(self.shared.max_sample_streams))?;
        let timeout = (r.timeout_ms > 0).then(|| Duration::from_millis(u64::from(r.timeout_ms)));
        let (tx, rx) = mpsc::channel(prefetch);
        let shared = self.shared.clone();
        let beta = r.beta;
        tokio::spawn(async move {
            // Held until the stream ends, whichever way.
            let _stream_permit = stream_permit;
            let cancel = Arc::new(AtomicBool::new(false));
            loop {
                // Only start a batch when there is room for it: at most `prefetch` wait.
                let Ok(permit) = tx.reserve().await else {
                    break;
                };
                let table = shared.table.clone();
                let c = cancel.clone();
                let started = Instant::now();
                let mut job = tokio::task::spawn_blocking(move || {
                    table.sample(batch_size, beta, timeout, &c)
                });
                let result = tokio::select! {
                    r = &mut job => r,
                    _ = tx.closed() => {
                        // The learner hung up while we waited on the rate limiter.
                        cancel.store(true, std::sync::atomic::Ordering::Relaxed);
                        let _ = job.await;
                        break;
                    }
                };
                match result {
                    Ok(Ok(batch)) => {
                        shared
                            .metrics
                            .sample_seconds
                            .observe(started.elapsed().as_secs_f64());
                        permit.send(Ok(batch.into_proto()))
                    }
                    Ok(Err(e)) => {
                        permit.send(Err(ServiceError::from(e).into()));
                        break;
                    }
                    Err(e) => {
                        permit.send(Err(ServiceError::Worker(e.to_string()).into()));
                        break;
                    }
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn update_priorities(
        &self,
        request: Request<v1::UpdatePrioritiesRequest>,
    ) -> Result<Response<v1::UpdatePrioritiesResponse>, Status> {
        let r = request.into_inner();
        let out = self
            .shared
            .table
            .update_priorities(&r.keys, &r.priorities)
            .map_err(ServiceError::from)?;
        Ok(Response::new(v1::UpdatePrioritiesResponse {
            updated: out.updated,
            skipped_removed: out.skipped_removed,
        }))
    }

    async fn info(
        &self,
        _request: Request<v1::InfoRequest>,
    ) -> Result<Response<v1::InfoResponse>, Status> {
        let t = &self.shared.table;
        let i = t.info();
        let shape = t.shape();
        let (n_step, gamma) = t.n_step_gamma();
        Ok(Response::new(v1::InfoResponse {
            size: i.size,
            capacity: i.capacity,
            bytes: i.bytes,
            byte_budget: i.byte_budget,
            bytes_per_transition: i.bytes_per_transition(),
            inserts_total: i.inserts_total,
            samples_total: i.samples_total,
            evictions_total: i.evictions_total,
            next_key: i.next_key,
            open_streams: i.open_streams,
            insert_blocked_seconds: i.insert_blocked.as_secs_f64(),
            sample_blocked_seconds: i.sample_blocked.as_secs_f64(),
            restored_items: i.restored_items,
            restored_streams: i.restored_streams,
            abandoned_steps: i.abandoned_steps,
            priority_max: i.priority_max,
            priority_mean: i.priority_mean,
            selector: t.selector_kind().name().to_string(),
            n_step: n_step as u32,
            gamma,
            stack: shape.stack as u32,
            height: shape.height as u32,
            width: shape.width as u32,
            checkpoints_total: i.checkpoints_total,
            protocol_version: warpzone_proto::PROTOCOL_VERSION,
            inserts_waiting: i.inserts_waiting,
            samples_waiting: i.samples_waiting,
            duplicate_chunks: i.duplicate_chunks,
            target_samples_per_insert: i.rate_limiter.samples_per_insert.unwrap_or(0.0),
            min_size: i.rate_limiter.min_size,
            error_buffer: i.rate_limiter.error_buffer,
        }))
    }

    async fn checkpoint(
        &self,
        _request: Request<v1::CheckpointRequest>,
    ) -> Result<Response<v1::CheckpointResponse>, Status> {
        let (w, took, locked) = self.shared.checkpoint().await?;
        Ok(Response::new(v1::CheckpointResponse {
            path: w.path.display().to_string(),
            items: w.items,
            frames: w.frames,
            bytes: w.bytes,
            seconds: took.as_secs_f64(),
            max_lock_seconds: locked.as_secs_f64(),
        }))
    }
}

/// Serves the replay service on `listener` until `shutdown` resolves, with `/metrics` on
/// `config.metrics_addr` when set.
pub async fn serve(
    config: ReplayConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ServeSummary, ServerError> {
    let metrics = match config.metrics_addr {
        Some(addr) => Some(
            TcpListener::bind(addr)
                .await
                .map_err(|source| ServerError::MetricsBind { addr, source })?,
        ),
        None => None,
    };
    serve_with(config, listener, metrics, shutdown).await
}

/// [`serve`] with the metrics listener passed in (tests bind it to port 0).
pub async fn serve_with(
    config: ReplayConfig,
    listener: TcpListener,
    metrics_listener: Option<TcpListener>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ServeSummary, ServerError> {
    config.validate()?;
    // Refused before anything else when it would serve a reachable address without auth.
    let builder = warpzone_proto::net::server_builder(
        listener
            .local_addr()
            .map_err(warpzone_proto::net::NetError::Listen)?,
    )?;
    let table = Arc::new(Table::new(&config));
    let (restored_items, restored_streams) = restore_checkpoint(&config, &table).await?;

    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let shared = Arc::new(Shared {
        table: table.clone(),
        limits: ChunkLimits {
            height: config.obs.height as u32,
            width: config.obs.width as u32,
            max_steps: config.max_chunk_steps,
            num_actions: config.num_actions,
        },
        checkpoint_dir: config.checkpoint.dir.clone(),
        checkpointing: Arc::new(tokio::sync::Mutex::new(())),
        shutdown: shutdown_rx.clone(),
        sample_streams: Arc::new(tokio::sync::Semaphore::new(config.max_sample_streams)),
        max_sample_streams: config.max_sample_streams,
        max_streams_per_connection: config.max_streams_per_connection,
        message_timeout: Duration::from_secs(config.message_timeout_s),
        next_owner: AtomicU64::new(LOCAL_OWNER + 1),
        metrics: ServerMetrics::default(),
    });

    let background = spawn_background(&config, &shared, metrics_listener, &shutdown_rx);

    let (reporter, health) = tonic_health::server::health_reporter();
    let health = health.max_decoding_message_size(warpzone_proto::limits::HEALTH_MAX_REQUEST_BYTES);
    reporter.set_serving::<ReplayServer<ReplayService>>().await;
    let service = ReplayServer::new(ReplayService {
        shared: shared.clone(),
    })
    .max_decoding_message_size(config.max_message_bytes)
    .max_encoding_message_size(MAX_ENCODED_BYTES);
    let service = tonic::service::interceptor::InterceptedService::new(
        service,
        warpzone_proto::net::check_request,
    );

    let stop_table = table.clone();
    let signal = async move {
        shutdown.await;
        tracing::info!("replay server shutting down");
        // Wake rate-limiter waiters and end open streams so graceful shutdown can finish.
        let _ = shutdown_tx.send(true);
        stop_table.close();
        reporter
            .set_not_serving::<ReplayServer<ReplayService>>()
            .await;
    };
    let result = builder
        .tcp_nodelay(true)
        .timeout(Duration::from_secs(config.request_timeout_s))
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(16 << 20))
        .add_service(health)
        .add_service(service)
        .serve_with_incoming_shutdown(
            warpzone_proto::conn::incoming(listener, warpzone_proto::conn::MAX_CONNECTIONS),
            signal,
        )
        .await;
    for task in background {
        task.abort();
    }
    result?;

    // Nothing can be acknowledged after this snapshot: `close` ran before the server stopped,
    // and an insert that takes the table lock after it finds the table closed (`wait` checks
    // under the lock), so no chunk is stored any more; one stored before it is in the
    // snapshot, whether or not its ack got out. Only exact resends of stored chunks are still
    // acknowledged, as duplicates, and they store nothing.
    let final_checkpoint = if config.checkpoint.dir.is_some() {
        match shared.checkpoint().await {
            Ok((w, _, _)) => Some(w),
            Err(e) => {
                tracing::error!(error = %e, "final replay checkpoint failed");
                None
            }
        }
    } else {
        None
    };
    Ok(ServeSummary {
        restored_items,
        restored_streams,
        final_checkpoint,
    })
}

/// Loads the checkpoint into the new table when the config asks for one; returns the items
/// and open streams restored.
async fn restore_checkpoint(
    config: &ReplayConfig,
    table: &Arc<Table>,
) -> Result<(u64, u64), ServerError> {
    let mut restored_items = 0;
    let mut restored_streams = 0;
    if let (Some(dir), true) = (config.checkpoint.dir.clone(), config.checkpoint.restore) {
        let t = table.clone();
        let report = tokio::task::spawn_blocking(move || -> Result<_, ServerError> {
            match checkpoint::read(&dir)? {
                Some(snap) => Ok(Some(t.restore(snap)?)),
                None => Ok(None),
            }
        })
        .await
        .map_err(|e| ServerError::Worker(e.to_string()))??;
        if let Some(r) = report {
            restored_items = r.items;
            restored_streams = r.streams;
            tracing::info!(
                items = r.items,
                frames = r.frames,
                skipped = r.skipped,
                streams = r.streams,
                skipped_streams = r.skipped_streams,
                "restored replay checkpoint"
            );
        }
    }
    Ok((restored_items, restored_streams))
}

/// Stores one insert stream's chunks in order and acks each, until the stream ends, a chunk
/// is refused or the server shuts down; returns the env stream ids it sent.
async fn serve_insert_stream(
    shared: &Shared,
    mut inbound: Streaming<v1::InsertRequest>,
    tx: mpsc::Sender<Result<v1::InsertResponse, Status>>,
    owner: u64,
) -> Vec<u64> {
    let mut shutdown = shared.shutdown.clone();
    let never = Arc::new(AtomicBool::new(false));
    let mut sent: HashSet<u64> = HashSet::new();
    loop {
        let msg = tokio::select! {
            m = warpzone_proto::limits::next_message(&mut inbound, shared.message_timeout) => m,
            _ = stopped(&mut shutdown) => {
                let _ = tx.send(Err(ServiceError::ShuttingDown.into())).await;
                break;
            }
        };
        let req = match msg {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(status) => {
                tracing::debug!(%status, "insert stream ended with an error");
                let _ = tx.send(Err(status)).await;
                break;
            }
        };
        // Decoding and checking a chunk takes microseconds: here, on the async thread, and
        // so does storing it unless it has to wait for the lock or the rate limiter, which a
        // blocking thread does. Timed per chunk (two clock reads, ~50 ns), never per item.
        let started = Instant::now();
        let table = shared.table.clone();
        let max = shared.max_streams_per_connection;
        let fast = req
            .chunk
            .ok_or(ServiceError::MissingChunk)
            .and_then(|proto| Ok(Chunk::from_proto(proto, &shared.limits)?))
            .and_then(|chunk| {
                if sent.len() >= max && !sent.contains(&chunk.stream_id) {
                    return Err(ServiceError::TooManyConnectionStreams(max));
                }
                sent.insert(chunk.stream_id);
                Ok(table.try_insert_from(chunk, owner)?)
            });
        let result = match fast {
            Ok(Ok(ack)) => Ok(ack),
            Err(e) => Err(e),
            Ok(Err(chunk)) => {
                let cancel = never.clone();
                tokio::task::spawn_blocking(move || table.insert_from(chunk, owner, &cancel))
                    .await
                    .map_err(|e| ServiceError::Worker(e.to_string()))
                    .and_then(|r| Ok(r?))
            }
        };
        match result {
            Ok(ack) => {
                shared
                    .metrics
                    .insert_seconds
                    .observe(started.elapsed().as_secs_f64());
                let resp = v1::InsertResponse {
                    stream_id: ack.stream_id,
                    episode_id: ack.episode_id,
                    next_step: ack.next_step,
                    items_created: ack.items_created,
                    duplicate: ack.duplicate,
                };
                if tx.send(Ok(resp)).await.is_err() {
                    break;
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "insert refused");
                let _ = tx.send(Err(e.into())).await;
                break;
            }
        }
    }
    sent.into_iter().collect()
}

/// Starts the tasks beside the service: the rates ticker, `/metrics` on its listener if any,
/// and periodic checkpoints if configured. The caller aborts them once the server stopped.
fn spawn_background(
    config: &ReplayConfig,
    shared: &Arc<Shared>,
    metrics_listener: Option<TcpListener>,
    shutdown_rx: &watch::Receiver<bool>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let table = &shared.table;
    let rates = Arc::new(Mutex::new(Rates::default()));
    let mut background = Vec::new();
    background.push(tokio::spawn(track_rates(
        table.clone(),
        rates.clone(),
        shutdown_rx.clone(),
    )));
    if let Some(l) = metrics_listener {
        let registry = metrics::registry(table.clone(), rates.clone(), &shared.metrics);
        // Aborted with the other background tasks once the server has stopped.
        background.push(tokio::spawn(warpzone_telemetry::metrics::serve(
            l,
            Arc::new(registry),
            std::future::pending(),
        )));
    }
    background.push(tokio::spawn(expire_detached_periodically(
        table.clone(),
        Duration::from_secs(config.detached_stream_ttl_s),
        shutdown_rx.clone(),
    )));
    if config.checkpoint.period_s > 0 && config.checkpoint.dir.is_some() {
        background.push(tokio::spawn(checkpoint_periodically(
            shared.clone(),
            Duration::from_secs(config.checkpoint.period_s),
            shutdown_rx.clone(),
        )));
    }
    background
}

/// Writes a checkpoint every `period` (the first one `period` after the start) until
/// shutdown; a failed one is logged and the next one tried on time.
async fn checkpoint_periodically(
    shared: Arc<Shared>,
    period: Duration,
    mut stop: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if let Err(e) = shared.checkpoint().await {
                    tracing::error!(error = %e, "periodic replay checkpoint failed");
                }
            }
            _ = stopped(&mut stop) => break,
        }
    }
}

/// Drops open episodes detached longer than `ttl`, checking a few times per `ttl` (at most
/// every 30 s), so an abandoned episode outlives its connection by at most ~1.25 `ttl`.
async fn expire_detached_periodically(
    table: Arc<Table>,
    ttl: Duration,
    mut stop: watch::Receiver<bool>,
) {
    let every = (ttl / 4).clamp(Duration::from_millis(250), Duration::from_secs(30));
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(&mut stop) => break,
        }
        let Some(before) = Instant::now().checked_sub(ttl) else {
            continue;
        };
        let expired = table.expire_detached(before);
        if expired > 0 {
            tracing::info!(
                expired,
                ttl_s = ttl.as_secs(),
                "open episodes expired: their actors did not reconnect"
            );
        }
    }
}

async fn track_rates(table: Arc<Table>, rates: Arc<Mutex<Rates>>, mut stop: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut last = table.info();
    let mut last_t = Instant::now();
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(&mut stop) => break,
        }
        let now = table.info();
        let dt = last_t.elapsed().as_secs_f64().max(1e-9);
        last_t = Instant::now();
        let r = Rates {
            inserts_per_s: (now.inserts_total - last.inserts_total) as f64 / dt,
            samples_per_s: (now.samples_total - last.samples_total) as f64 / dt,
        };
        *rates.lock().unwrap_or_else(|e| e.into_inner()) = r;
        last = now;
    }
}

/// Resolves once shutdown has been signalled (the watch guard is dropped before returning so
/// the future stays `Send`).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}
