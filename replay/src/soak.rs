//! The soak benchmark (`warpzone bench soak`): a replay server under a learner-sized load
//! for minutes, first alone ("unloaded"), then beside many idle connections ("loaded").
//!
//! This module owns the load and the verdict: `actors` inserting clients (each its own
//! thread and runtime, as its own process would be, sending `envs_per_actor` env streams of
//! [`crate::bench`]'s made-up game), one sampler (batches of `batch_size` with priorities
//! sent back, as the learner does), the idle gRPC connections, the server's resident memory
//! (read from `/proc/<pid>/status` once a second) and the loss check: every transition the
//! server acknowledged must be counted in its `inserts_total`. The server itself is the
//! caller's: the CLI starts it as a child process (so its memory is its own), the tests in
//! process; [`SoakTarget`] says where it is.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use futures::{StreamExt as _, TryStreamExt as _};
use tokio::sync::watch;
use warpzone_proto::v1::InfoResponse;

use crate::bench::{FramePool, Walk};
use crate::chunk::ChunkError;
use crate::client::{ClientError, ReplayClient};

/// Frame size the soak's actors send (the replay bench's synthetic frames).
const FRAME_HW: (usize, usize) = (84, 84);
/// Idle connections opened at once.
const CONNECT_CONCURRENCY: usize = 64;
/// How long the idle connections' closing check waits for each answer.
const PROBE_TIMEOUT: Duration = Duration::from_secs(30);
/// Longer than this past the warm-up without one batch means sampling cannot start.
const FIRST_BATCH_GRACE: Duration = Duration::from_secs(60);

/// Settings of one soak run.
#[derive(Debug, Clone, PartialEq)]
pub struct SoakOptions {
    /// Concurrent inserting actor clients (one insert stream each).
    pub actors: usize,
    /// Env streams each actor sends, interleaved chunk by chunk on its one insert stream.
    pub envs_per_actor: usize,
    /// Idle gRPC connections held open during the loaded phase.
    pub idle: usize,
    /// Seconds of the unloaded (baseline) phase.
    pub baseline_s: f64,
    /// Seconds of the loaded phase.
    pub loaded_s: f64,
    /// Most seconds of warm-up before the baseline; it ends sooner once the table is full
    /// (it evicts), so both phases measure a table in its steady state.
    pub warmup_s: f64,
    /// Transitions per sampled batch.
    pub batch_size: usize,
    /// Steps per inserted chunk.
    pub chunk_steps: usize,
    /// Chunks each actor keeps unacknowledged (as [`crate::bench`]'s actors do).
    pub max_in_flight: usize,
    /// Batches kept ready for the sampler.
    pub prefetch: usize,
    /// Send a priority update for every sampled batch, as a learner would.
    pub update_priorities: bool,
    /// Seconds between progress lines (tracing, at info level).
    pub progress_every_s: f64,
    /// The loaded rates pass when at least `1 - tolerance` of the unloaded ones.
    pub tolerance: f64,
    /// Frames the actors send; `None` (or an empty pool) sends 1,024 synthetic ones.
    pub frame_pool: Option<FramePool>,
}

impl Default for SoakOptions {
    fn default() -> Self {
        SoakOptions {
            actors: 64,
            envs_per_actor: 4,
            idle: 1000,
            baseline_s: 60.0,
            loaded_s: 600.0,
            warmup_s: 60.0,
            batch_size: 256,
            chunk_steps: 32,
            max_in_flight: 8,
            prefetch: 4,
            update_priorities: true,
            progress_every_s: 10.0,
            tolerance: 0.10,
            frame_pool: None,
        }
    }
}

impl SoakOptions {
    /// Checks the counts and durations are usable.
    pub fn validate(&self) -> Result<(), SoakError> {
        let bad = |what: &str| Err(SoakError::Options(what.to_owned()));
        if self.actors == 0 || self.envs_per_actor == 0 {
            return bad("actors and envs_per_actor must be at least 1");
        }
        if self.batch_size == 0 || self.chunk_steps == 0 || self.max_in_flight == 0 {
            return bad("batch_size, chunk_steps and max_in_flight must be at least 1");
        }
        let secs = [self.baseline_s, self.loaded_s, self.warmup_s];
        if secs.iter().any(|s| !s.is_finite() || *s < 0.0) || self.baseline_s == 0.0 {
            return bad("phase seconds must be finite and >= 0, and the baseline above 0");
        }
        if !(0.0..1.0).contains(&self.tolerance) {
            return bad("tolerance must be in [0, 1), e.g. 0.1 for 10%");
        }
        Ok(())
    }
}

/// The server the soak loads: its gRPC address and, for its memory, its process id.
#[derive(Debug, Clone, PartialEq)]
pub struct SoakTarget {
    /// `host:port` or `http(s)://host:port`.
    pub addr: String,
    /// The server's process, whose VmRSS and VmHWM are read; `None` reports no memory.
    pub pid: Option<u32>,
}

/// What one phase measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhaseReport {
    /// Measured time, in seconds.
    pub seconds: f64,
    /// Transitions the server acknowledged per second (the acks' `items_created`).
    pub inserts_per_s: f64,
    /// Transitions delivered to the sampler per second (a batch of 256 counts 256).
    pub samples_per_s: f64,
    /// The server's resident memory at the end of the phase, in MiB.
    pub rss_end_mib: Option<f64>,
}

/// What a soak run measured, and whether it passed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SoakReport {
    /// Inserting actor clients.
    pub actors: usize,
    /// Env streams per actor.
    pub envs_per_actor: usize,
    /// Transitions per sampled batch.
    pub batch_size: usize,
    /// What the actors sent ("synthetic" or "game").
    pub frames: String,
    /// Warm-up before the baseline, in seconds.
    pub warmup_s: f64,
    /// The phase without idle connections.
    pub unloaded: PhaseReport,
    /// The phase with them.
    pub loaded: PhaseReport,
    /// Loaded over unloaded inserts/s.
    pub insert_ratio: f64,
    /// Loaded over unloaded samples/s.
    pub sample_ratio: f64,
    /// Idle connections asked for.
    pub idle_requested: usize,
    /// Idle connections that still answered at the end of the loaded phase.
    pub idle_held: usize,
    /// The server's resident memory before the load started, in MiB.
    pub rss_start_mib: Option<f64>,
    /// The server's largest resident memory seen by the once-a-second reads, in MiB.
    pub peak_rss_mib: Option<f64>,
    /// The kernel's high-water mark of the server's resident memory (VmHWM), in MiB.
    pub hwm_rss_mib: Option<f64>,
    /// Transitions the server acknowledged to the actors over the run.
    pub acked_transitions: u64,
    /// Growth of the server's `inserts_total` over the run.
    pub server_inserts: u64,
    /// Acknowledged transitions the server does not count (must be 0).
    pub lost_transitions: u64,
    /// Transitions the server evicted over the run (capacity reached; not a loss).
    pub evictions: u64,
    /// The rate tolerance the verdict used.
    pub tolerance: f64,
    /// Both loaded rates at least `1 - tolerance` of the unloaded ones.
    pub pass_rates: bool,
    /// Every idle connection held.
    pub pass_idle: bool,
    /// The server counts exactly the transitions it acknowledged.
    pub pass_no_loss: bool,
    /// All of the above.
    pub pass: bool,
}

/// Why a soak run failed.
#[derive(Debug, thiserror::Error)]
pub enum SoakError {
    /// The options are unusable; says which.
    #[error("invalid soak options: {0}")]
    Options(String),
    /// A frame of the pool is not 84x84; carries its length.
    #[error("soak frames must be 84x84 bytes each, got one of {0} bytes; use FramePool::synthetic")]
    FrameSize(usize),
    /// The server stores frames of another size than the actors send.
    #[error(
        "the server stores {0}x{1} frames but the soak sends 84x84; start it with 84x84 pixel \
         observations (env.observation = pixels, the default)"
    )]
    ServerShape(u32, u32),
    /// A replay call failed; says which.
    #[error("{during}: {source}")]
    Client {
        /// What the call was for.
        during: String,
        /// The client error.
        source: ClientError,
    },
    /// An idle connection could not be opened.
    #[error(
        "cannot open idle connection {index}: {source}; many connections need many file \
         descriptors on both ends: raise the open-file limit (ulimit -n) or ask for fewer"
    )]
    Idle {
        /// Which of the idle connections (0-based).
        index: usize,
        /// The client error.
        source: ClientError,
    },
    /// An actor could not build a chunk.
    #[error("building a chunk failed: {0}")]
    Chunk(#[from] ChunkError),
    /// A thread, runtime or task of the soak could not start, ended early or panicked.
    #[error("a soak worker failed: {0}")]
    Worker(String),
    /// No batch arrived: the table never reached the server's `min_size`.
    #[error(
        "no batch arrived within {0:.0} s: the table never reached the server's min_size; \
         lower sampling.min_size on the server or check the actors' inserts are accepted"
    )]
    NoSamples(f64),
    /// The open-file limit could not be read or raised.
    #[error("cannot raise the open-file limit (RLIMIT_NOFILE): {0}; raise it with ulimit -n")]
    FdLimit(std::io::Error),
}

/// Maps a client error to [`SoakError::Client`] with what the call was for.
fn during(what: impl Into<String>) -> impl FnOnce(ClientError) -> SoakError {
    let during = what.into();
    move |source| SoakError::Client { during, source }
}

/// Raises this process's soft open-file limit to its hard limit (capped at 2^20, the
/// kernel's usual `nr_open`) and returns the soft limit now in force. Child processes
/// inherit it, so a server started afterwards gets it too.
pub fn raise_open_files_limit() -> Result<u64, SoakError> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit only writes the struct it is given, which lives for the call.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return Err(SoakError::FdLimit(std::io::Error::last_os_error()));
    }
    let want = lim.rlim_max.min(1 << 20);
    if lim.rlim_cur < want {
        let raised = libc::rlimit {
            rlim_cur: want,
            rlim_max: lim.rlim_max,
        };
        // SAFETY: setrlimit only reads the struct it is given.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } != 0 {
            return Err(SoakError::FdLimit(std::io::Error::last_os_error()));
        }
        lim.rlim_cur = want;
    }
    Ok(lim.rlim_cur)
}

/// Runs the soak against `target` on a runtime of its own (the sampler, the idle
/// connections and the memory reads; each actor has its own thread and runtime).
pub fn run(target: &SoakTarget, opts: &SoakOptions) -> Result<SoakReport, SoakError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("soak")
        .enable_all()
        .build()
        .map_err(|e| SoakError::Worker(format!("cannot start the soak's runtime: {e}")))?;
    rt.block_on(run_async(target, opts))
}

/// [`run`] on the caller's runtime: warm-up, the unloaded phase, the idle connections, the
/// loaded phase, then the actors finish their streams and the loss check compares acks with
/// the server's count.
pub async fn run_async(target: &SoakTarget, opts: &SoakOptions) -> Result<SoakReport, SoakError> {
    opts.validate()?;
    let pool = opts
        .frame_pool
        .clone()
        .filter(|p| !p.frames.is_empty())
        .unwrap_or_else(|| FramePool::synthetic(1024));
    if let Some(f) = pool
        .frames
        .iter()
        .find(|f| f.len() != FRAME_HW.0 * FRAME_HW.1)
    {
        return Err(SoakError::FrameSize(f.len()));
    }
    let rss = RssProbe::start(target.pid);
    let rss_start_mib = rss.now_mib();
    let mut load = Load::start(target, opts, &pool).await?;
    let warmup_s = load.warm_up(opts).await?;
    let unloaded = load.phase("unloaded", opts.baseline_s, opts, &rss).await?;
    tracing::info!(idle = opts.idle, "soak: opening idle connections");
    let idle = open_idle(&target.addr, opts.idle).await?;
    let loaded = load.phase("loaded", opts.loaded_s, opts, &rss).await?;
    let idle_held = count_held(&idle).await;
    let end = load.stop().await?;
    drop(idle);
    let (peak_rss_mib, hwm_rss_mib) = (rss.peak_mib(), rss.hwm_mib());

    let ratio = |l: f64, u: f64| if u > 0.0 { l / u } else { 0.0 };
    let insert_ratio = ratio(loaded.inserts_per_s, unloaded.inserts_per_s);
    let sample_ratio = ratio(loaded.samples_per_s, unloaded.samples_per_s);
    let server_inserts = end.info.inserts_total - end.start_info.inserts_total;
    let pass_rates = insert_ratio >= 1.0 - opts.tolerance && sample_ratio >= 1.0 - opts.tolerance;
    let pass_idle = idle_held == opts.idle;
    let pass_no_loss = end.acked == server_inserts;
    Ok(SoakReport {
        actors: opts.actors,
        envs_per_actor: opts.envs_per_actor,
        batch_size: opts.batch_size,
        frames: pool.kind.clone(),
        warmup_s,
        unloaded,
        loaded,
        insert_ratio,
        sample_ratio,
        idle_requested: opts.idle,
        idle_held,
        rss_start_mib,
        peak_rss_mib,
        hwm_rss_mib,
        acked_transitions: end.acked,
        server_inserts,
        lost_transitions: end.acked.saturating_sub(server_inserts),
        evictions: end.info.evictions_total - end.start_info.evictions_total,
        tolerance: opts.tolerance,
        pass_rates,
        pass_idle,
        pass_no_loss,
        pass: pass_rates && pass_idle && pass_no_loss,
    })
}

/// The server's counters before and after the run, and the acks the actors received.
struct LoadEnd {
    start_info: InfoResponse,
    info: InfoResponse,
    acked: u64,
}

/// The running load: actor threads and the sampler task, with the counters they share.
struct Load {
    client: ReplayClient,
    start_info: InfoResponse,
    /// Tells the actors to finish their streams.
    stop_actors: Arc<AtomicBool>,
    /// Tells the sampler to stop.
    stop_sampler: watch::Sender<bool>,
    /// Transitions acknowledged to the actors (the acks' `items_created`).
    acked: Arc<AtomicU64>,
    /// Transitions delivered to the sampler.
    sampled: Arc<AtomicU64>,
    actors: Vec<std::thread::JoinHandle<Result<(), SoakError>>>,
    sampler: Option<tokio::task::JoinHandle<Result<(), SoakError>>>,
}

impl Load {
    /// Checks the server, then starts the actors and the sampler.
    async fn start(
        target: &SoakTarget,
        opts: &SoakOptions,
        pool: &FramePool,
    ) -> Result<Self, SoakError> {
        let client = ReplayClient::connect(&target.addr)
            .await
            .map_err(during("connecting the soak's sampler"))?;
        let start_info = client
            .info()
            .await
            .map_err(during("reading the server's info"))?;
        if (start_info.height, start_info.width) != (FRAME_HW.0 as u32, FRAME_HW.1 as u32) {
            return Err(SoakError::ServerShape(start_info.height, start_info.width));
        }
        let stop_actors = Arc::new(AtomicBool::new(false));
        let acked = Arc::new(AtomicU64::new(0));
        let mut actors = Vec::with_capacity(opts.actors);
        for id in 0..opts.actors {
            let actor = SoakActor {
                id,
                addr: target.addr.clone(),
                frames: pool.frames.clone(),
                stop: stop_actors.clone(),
                acked: acked.clone(),
                envs: opts.envs_per_actor,
                chunk_steps: opts.chunk_steps,
                max_in_flight: opts.max_in_flight,
            };
            // On a failed start, those already started stop at their next chunk.
            let started = actor.spawn();
            let started = started.inspect_err(|_| stop_actors.store(true, Ordering::Relaxed));
            actors.push(started?);
        }
        let (stop_sampler, stop_rx) = watch::channel(false);
        let sampled = Arc::new(AtomicU64::new(0));
        let sampler = tokio::spawn(sample(
            client.clone(),
            opts.clone(),
            sampled.clone(),
            stop_rx,
        ));
        Ok(Load {
            client,
            start_info,
            stop_actors,
            stop_sampler,
            acked,
            sampled,
            actors,
            sampler: Some(sampler),
        })
    }

    /// Waits for the first batch, then until the table evicts (it is full) or the warm-up
    /// time is up; returns how long that took.
    async fn warm_up(&mut self, opts: &SoakOptions) -> Result<f64, SoakError> {
        let start = Instant::now();
        let most = Duration::from_secs_f64(opts.warmup_s);
        loop {
            tokio::time::sleep(Duration::from_millis(250)).await;
            self.check_alive().await?;
            let sampling = self.sampled.load(Ordering::Relaxed) > 0;
            if !sampling && start.elapsed() > most + FIRST_BATCH_GRACE {
                return Err(SoakError::NoSamples(start.elapsed().as_secs_f64()));
            }
            let info = self
                .client
                .info()
                .await
                .map_err(during("reading the server's info"))?;
            let full = info.evictions_total > self.start_info.evictions_total;
            if sampling && (full || start.elapsed() >= most) {
                let took = start.elapsed().as_secs_f64();
                tracing::info!(took_s = took, table_full = full, "soak: warmed up");
                return Ok(took);
            }
        }
    }

    /// Measures the load for `seconds`, logging progress on the way.
    async fn phase(
        &mut self,
        name: &str,
        seconds: f64,
        opts: &SoakOptions,
        rss: &RssProbe,
    ) -> Result<PhaseReport, SoakError> {
        let counts = |l: &Load| {
            (
                l.acked.load(Ordering::Relaxed),
                l.sampled.load(Ordering::Relaxed),
            )
        };
        let length = Duration::from_secs_f64(seconds);
        let every = Duration::from_secs_f64(opts.progress_every_s.max(0.1));
        let start = Instant::now();
        let first = counts(self);
        let (mut last_t, mut last) = (start, first);
        while start.elapsed() < length {
            let left = length.saturating_sub(start.elapsed());
            tokio::time::sleep(left.min(Duration::from_secs(1))).await;
            self.check_alive().await?;
            if last_t.elapsed() >= every {
                let now = counts(self);
                let dt = last_t.elapsed().as_secs_f64();
                tracing::info!(
                    "soak: {name} {:.0}/{seconds:.0} s: {:.0} inserts/s, {:.0} samples/s, server rss {} MiB",
                    start.elapsed().as_secs_f64(),
                    (now.0 - last.0) as f64 / dt,
                    (now.1 - last.1) as f64 / dt,
                    rss.now_mib().map_or("?".into(), |m| format!("{m:.0}")),
                );
                (last_t, last) = (Instant::now(), now);
            }
        }
        let elapsed = start.elapsed().as_secs_f64();
        let end = counts(self);
        let report = PhaseReport {
            seconds: elapsed,
            inserts_per_s: (end.0 - first.0) as f64 / elapsed,
            samples_per_s: (end.1 - first.1) as f64 / elapsed,
            rss_end_mib: rss.now_mib(),
        };
        tracing::info!(
            "soak: {name} phase done: {:.0} inserts/s, {:.0} samples/s",
            report.inserts_per_s,
            report.samples_per_s
        );
        Ok(report)
    }

    /// Fails with the worker's own error when an actor or the sampler ended before the
    /// soak told it to.
    async fn check_alive(&mut self) -> Result<(), SoakError> {
        if let Some(i) = self.actors.iter().position(|a| a.is_finished()) {
            join_actor(self.actors.swap_remove(i)).await?;
            return Err(SoakError::Worker("an actor ended its stream early".into()));
        }
        if self.sampler.as_ref().is_some_and(|s| s.is_finished())
            && let Some(s) = self.sampler.take()
        {
            join_sampler(s).await?;
            return Err(SoakError::Worker("the sampler ended early".into()));
        }
        Ok(())
    }

    /// Has every actor finish its stream (so every ack is in), then stops the sampler and
    /// reads the server's counters. The sampler keeps going meanwhile, so actors that a
    /// samples-per-insert limiter holds back are released.
    async fn stop(mut self) -> Result<LoadEnd, SoakError> {
        self.stop_actors.store(true, Ordering::Relaxed);
        for a in std::mem::take(&mut self.actors) {
            join_actor(a).await?;
        }
        let _ = self.stop_sampler.send(true);
        if let Some(s) = self.sampler.take() {
            join_sampler(s).await?;
        }
        let info = self
            .client
            .info()
            .await
            .map_err(during("reading the server's counters at the end"))?;
        Ok(LoadEnd {
            start_info: std::mem::take(&mut self.start_info),
            info,
            acked: self.acked.load(Ordering::Relaxed),
        })
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        // A soak that fails half-way must not leave actors inserting behind it.
        self.stop_actors.store(true, Ordering::Relaxed);
        let _ = self.stop_sampler.send(true);
    }
}

async fn join_actor(a: std::thread::JoinHandle<Result<(), SoakError>>) -> Result<(), SoakError> {
    tokio::task::spawn_blocking(move || a.join())
        .await
        .map_err(|e| SoakError::Worker(format!("joining an actor thread: {e}")))?
        .map_err(|_| SoakError::Worker("an actor thread panicked".into()))?
}

async fn join_sampler(s: tokio::task::JoinHandle<Result<(), SoakError>>) -> Result<(), SoakError> {
    s.await
        .map_err(|e| SoakError::Worker(format!("the sampler task failed: {e}")))?
}

/// The learner's part: one sample stream, each batch touched, its priorities sent back
/// (when asked) and its buffers recycled, until `stop`.
async fn sample(
    client: ReplayClient,
    opts: SoakOptions,
    sampled: Arc<AtomicU64>,
    mut stop: watch::Receiver<bool>,
) -> Result<(), SoakError> {
    let mut batches = client
        .sample_stream(opts.batch_size, 0.4, opts.prefetch)
        .await
        .map_err(during("opening the sample stream"))?;
    let mut rng = warpzone_common::rng::Rng::new(99);
    let mut checksum = 0u64;
    loop {
        let batch = tokio::select! {
            b = batches.next() => b,
            _ = stop.wait_for(|s| *s) => break,
        };
        let b = batch
            .ok_or_else(|| SoakError::Worker("the server ended the sample stream".into()))?
            .map_err(during("sampling"))?;
        // Touch the data so decoding cannot be skipped.
        checksum = checksum.wrapping_add(u64::from(b.obs[b.obs.len() / 2]));
        if opts.update_priorities {
            let p: Vec<f64> = b.keys.iter().map(|_| 0.1 + rng.next_f64()).collect();
            client
                .update_priorities(&b.keys, &p)
                .await
                .map_err(during("updating priorities"))?;
        }
        sampled.fetch_add(b.len() as u64, Ordering::Relaxed);
        batches.recycle(b);
    }
    tracing::debug!(checksum, "soak sampler done");
    Ok(())
}

/// One inserting actor: `envs` walks through the frame pool, their chunks interleaved on one
/// insert stream, until `stop`; then it finishes the stream so every ack is counted.
struct SoakActor {
    id: usize,
    addr: String,
    frames: Arc<Vec<Vec<u8>>>,
    stop: Arc<AtomicBool>,
    acked: Arc<AtomicU64>,
    envs: usize,
    chunk_steps: usize,
    max_in_flight: usize,
}

impl SoakActor {
    fn spawn(self) -> Result<std::thread::JoinHandle<Result<(), SoakError>>, SoakError> {
        std::thread::Builder::new()
            .name(format!("soak-actor-{}", self.id))
            .spawn(move || {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .map_err(|e| SoakError::Worker(format!("cannot start an actor runtime: {e}")))?
                    .block_on(self.run())
            })
            .map_err(|e| SoakError::Worker(format!("cannot start an actor thread: {e}")))
    }

    async fn run(self) -> Result<(), SoakError> {
        let me = format!("actor {}", self.id);
        let client = ReplayClient::connect(&self.addr)
            .await
            .map_err(during(format!("{me} connecting")))?;
        let mut ins = client
            .insert_stream(self.max_in_flight)
            .await
            .map_err(during(format!("{me} opening its insert stream")))?;
        // Env stream ids are unique over the run: actor-major, env-minor.
        let n = self.frames.len();
        let mut walks: Vec<Walk> = (0..self.envs)
            .map(|e| {
                let stream = (self.id * self.envs + e) as u64;
                let base = (stream as usize * 7919) % n;
                Walk::new(stream, stream + 1, self.frames.clone(), base)
            })
            .collect();
        let count = |acks: Vec<crate::table::InsertAck>| {
            let items: u64 = acks.iter().map(|a| a.items_created).sum();
            self.acked.fetch_add(items, Ordering::Relaxed);
        };
        'run: loop {
            for w in &mut walks {
                if self.stop.load(Ordering::Relaxed) {
                    break 'run;
                }
                let (chunk, _raw) = w.next_chunk(self.chunk_steps)?;
                ins.send(chunk)
                    .await
                    .map_err(during(format!("{me} inserting")))?;
                // A send returns once enough earlier chunks are acknowledged; count those.
                count(ins.take_acks());
            }
        }
        let rest = ins
            .finish()
            .await
            .map_err(during(format!("{me} finishing its insert stream")))?;
        count(rest);
        Ok(())
    }
}

/// Opens `n` real gRPC connections (a TCP connection and HTTP/2 each), each making one
/// `info` call to prove it is served, then left idle but for the keepalive pings both ends
/// send, as a connected but quiet actor's would be.
async fn open_idle(addr: &str, n: usize) -> Result<Vec<ReplayClient>, SoakError> {
    futures::stream::iter(0..n)
        .map(|index| async move {
            let c = ReplayClient::connect(addr)
                .await
                .map_err(|source| SoakError::Idle { index, source })?;
            c.info()
                .await
                .map_err(|source| SoakError::Idle { index, source })?;
            Ok::<_, SoakError>(c)
        })
        .buffer_unordered(CONNECT_CONCURRENCY)
        .try_collect()
        .await
}

/// How many of the idle connections still answer (asked all at once).
async fn count_held(idle: &[ReplayClient]) -> usize {
    let asks = idle
        .iter()
        .map(|c| tokio::time::timeout(PROBE_TIMEOUT, c.info()));
    futures::future::join_all(asks)
        .await
        .into_iter()
        .filter(|r| matches!(r, Ok(Ok(_))))
        .count()
}

/// The server's resident memory: VmRSS read once a second for the peak (by a task of its
/// own), VmHWM on request.
struct RssProbe {
    pid: Option<u32>,
    peak_kib: Arc<AtomicU64>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl RssProbe {
    fn start(pid: Option<u32>) -> Self {
        let peak_kib = Arc::new(AtomicU64::new(0));
        let task = pid.map(|pid| {
            let peak = peak_kib.clone();
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_secs(1));
                loop {
                    tick.tick().await;
                    if let Some(kib) = status_kib(pid, "VmRSS") {
                        peak.fetch_max(kib, Ordering::Relaxed);
                    }
                }
            })
        });
        RssProbe {
            pid,
            peak_kib,
            task,
        }
    }

    /// VmRSS now, in MiB (also counted toward the peak).
    fn now_mib(&self) -> Option<f64> {
        let kib = status_kib(self.pid?, "VmRSS")?;
        self.peak_kib.fetch_max(kib, Ordering::Relaxed);
        Some(kib as f64 / 1024.0)
    }

    fn peak_mib(&self) -> Option<f64> {
        self.now_mib()?;
        Some(self.peak_kib.load(Ordering::Relaxed) as f64 / 1024.0)
    }

    fn hwm_mib(&self) -> Option<f64> {
        Some(status_kib(self.pid?, "VmHWM")? as f64 / 1024.0)
    }
}

impl Drop for RssProbe {
    fn drop(&mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// A `kB` field (`VmRSS`, `VmHWM`) of `/proc/<pid>/status`; `None` where there is no such
/// file (not Linux, the process is gone).
fn status_kib(pid: u32, key: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_checked_and_own_memory_is_read() {
        SoakOptions::default().validate().unwrap();
        let zero = SoakOptions {
            actors: 0,
            ..Default::default()
        };
        assert!(matches!(zero.validate(), Err(SoakError::Options(_))));
        let tol = SoakOptions {
            tolerance: 1.5,
            ..Default::default()
        };
        assert!(tol.validate().is_err());
        if cfg!(target_os = "linux") {
            let me = std::process::id();
            assert!(status_kib(me, "VmRSS").is_some_and(|k| k > 0));
            assert!(status_kib(me, "VmHWM").is_some_and(|k| k > 0));
            assert_eq!(status_kib(me, "NoSuchField"), None);
        }
    }
}
