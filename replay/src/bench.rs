//! End-to-end throughput benchmark: a real server on 127.0.0.1:0, `actors` concurrent
//! clients inserting frames (recorded game frames from the CLI, else synthetic Mario-like
//! ones), and one learner client sampling batches of `batch_size` with stacked observations
//! (and sending priorities back), for a fixed time; see [`run`] for which threads run what.
//!
//! Counting matches Reverb's figures in the architecture notes: an insert is one transition
//! stored, a sample one transition delivered (a batch of 256 counts 256), fully decoded into
//! uint8 stacks on the learner side.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use tokio::net::TcpListener;
use warpzone_common::batch::ObsShape;

use crate::chunk::{Chunk, ChunkError, Step};
use crate::client::ReplayClient;
use crate::config::ReplayConfig;
use crate::rate_limiter::RateLimiterConfig;
use crate::selector::SelectorKind;
use warpzone_common::rng::Rng;

/// Settings of one replay benchmark run: a server, inserting actors and a sampling learner
/// in one process.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchOptions {
    /// Concurrent inserting actor clients.
    pub actors: usize,
    /// Measured time, after warm-up.
    pub duration_s: f64,
    /// Transitions per sampled batch.
    pub batch_size: usize,
    /// Steps per inserted chunk.
    pub chunk_steps: usize,
    /// Table capacity in transitions.
    pub capacity: usize,
    /// n of the n-step returns the server builds.
    pub n_step: u32,
    /// Frames per observation stack.
    pub stack: usize,
    /// Batches kept ready for the learner.
    pub prefetch: usize,
    /// Send a priority update for every sampled batch, as a learner would.
    pub update_priorities: bool,
    /// How the server's table picks samples.
    pub selector: SelectorKind,
    /// Couple inserts and samples with this samples-per-insert ratio (a replay ratio, as a
    /// DQN learner sets); `None` runs both flat out behind Reverb's MinSize limiter, where the
    /// cheap inserts take most of a small machine's CPU.
    pub samples_per_insert: Option<f64>,
    /// Give each batch's buffers back to the stream once used, as a learner should
    /// ([`crate::client::SampleStream::recycle`]); `false` drops every batch.
    pub recycle: bool,
    /// After the measurement, under the same load, write a checkpoint (to a temporary folder)
    /// and report how long it held inserts and samples up.
    pub checkpoint_stall: bool,
    /// Frames the actors send, shared by all of them, each actor starting at its own place
    /// and walking forward as a game does. `None` (or an empty pool) sends 1,024
    /// [`synthetic_frame`]s. The CLI records game frames from the emulator here.
    #[serde(skip)]
    pub frame_pool: Option<FramePool>,
}

/// 84x84 uint8 frames for the bench's actors, and what they are ("game", "synthetic").
#[derive(Debug, Clone, PartialEq)]
pub struct FramePool {
    /// Where the frames come from: `"game"` or `"synthetic"`.
    pub kind: String,
    /// The frames, each 84 x 84 bytes, row-major.
    pub frames: Arc<Vec<Vec<u8>>>,
}

impl FramePool {
    /// `n` [`synthetic_frame`]s from one stretch of the made-up level.
    pub fn synthetic(n: usize) -> Self {
        FramePool {
            kind: "synthetic".into(),
            frames: Arc::new(
                (0..n as u64)
                    .map(|i| synthetic_frame(84, 84, i * 3, 30 + (i as usize * 7) % 40))
                    .collect(),
            ),
        }
    }
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            actors: 2,
            duration_s: 10.0,
            batch_size: 256,
            chunk_steps: 32,
            capacity: 200_000,
            n_step: 3,
            stack: 4,
            prefetch: 4,
            update_priorities: true,
            selector: SelectorKind::Prioritized,
            samples_per_insert: None,
            recycle: true,
            checkpoint_stall: true,
            frame_pool: None,
        }
    }
}

/// What a benchmark run measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// Transitions inserted per second.
    pub inserts_per_s: f64,
    /// Transitions sampled (delivered decoded to the learner) per second.
    pub samples_per_s: f64,
    /// Table bytes (frames + bookkeeping) per stored transition at the end.
    pub bytes_per_transition: f64,
    /// Extrapolated table size of 1 M transitions at this density, in GB.
    pub projected_gb_per_million: f64,
    /// Raw frame bytes over compressed frame bytes, as sent by the actors.
    pub frame_compression_ratio: f64,
    /// Measured time, in seconds.
    pub duration_s: f64,
    /// Inserting actor clients.
    pub actors: usize,
    /// Transitions per sampled batch.
    pub batch_size: usize,
    /// Transitions in the table at the end.
    pub size: u64,
    /// Time inserts spent blocked on the rate limiter during the measurement, in seconds.
    pub insert_blocked_s: f64,
    /// Time samples spent blocked on the rate limiter during the measurement, in seconds.
    pub sample_blocked_s: f64,
    /// The samples-per-insert ratio the run held, if any.
    pub samples_per_insert: Option<f64>,
    /// Whether batch buffers were recycled.
    pub recycle: bool,
    /// What the actors sent: "game" (frames recorded from the emulator) or "synthetic".
    pub frames: String,
    /// With `checkpoint_stall`: see [`StallReport`].
    pub checkpoint: Option<StallReport>,
}

/// A checkpoint written under load. Gaps are the longest time between two acknowledged
/// inserts of one actor, or between two batches the learner got; the reference gaps come from
/// a second of the same load just before the checkpoint, so the difference is its stall.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StallReport {
    /// How long the checkpoint took to write, in seconds.
    pub checkpoint_s: f64,
    /// Items the checkpoint holds.
    pub items: u64,
    /// Size of the checkpoint file, in bytes.
    pub bytes: u64,
    /// The longest the checkpoint held the table locked at once (server side).
    pub max_lock_ms: f64,
    /// Longest gap between an actor's acknowledged inserts while the checkpoint ran, in ms.
    pub max_insert_gap_ms: f64,
    /// Longest gap between the learner's batches while the checkpoint ran, in ms.
    pub max_sample_gap_ms: f64,
    /// Longest gap between an actor's acknowledged inserts in the reference second, in ms.
    pub reference_max_insert_gap_ms: f64,
    /// Longest gap between the learner's batches in the reference second, in ms.
    pub reference_max_sample_gap_ms: f64,
}

/// Longest gaps seen per phase: 0 outside any window, 1 reference, 2 checkpoint.
#[derive(Debug, Default)]
struct GapProbe {
    phase: AtomicU8,
    insert_ns: [AtomicU64; 3],
}

impl GapProbe {
    fn record_insert(&self, gap: Duration) {
        let phase = self.phase.load(Ordering::Relaxed) as usize;
        self.insert_ns[phase.min(2)].fetch_max(gap.as_nanos() as u64, Ordering::Relaxed);
    }

    fn insert_ms(&self, phase: usize) -> f64 {
        self.insert_ns[phase].load(Ordering::Relaxed) as f64 / 1e6
    }
}

/// Removes the bench's checkpoint folder however the bench ends.
struct TempDir(std::path::PathBuf);

impl TempDir {
    /// A folder name in the system's temporary folder no other bench run uses.
    fn for_bench() -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        TempDir(std::env::temp_dir().join(format!(
            "warpzone-replay-bench-{}-{nanos}",
            std::process::id()
        )))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the benchmark with its parts apart, as they are deployed: the server on a runtime of
/// its own, each actor on a thread of its own (as its own process would be; Reverb's
/// inserters are processes), and the learner on another runtime.
///
/// Why not one runtime for all: the actors' per-step work (compressing 32 frames a chunk)
/// then ran on the server's worker threads, between the polls of its sockets, which no
/// server shares with its actors.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .thread_name("bench-replay-server")
        .enable_all()
        .build()
        .context("starting the server's tokio runtime")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-learner")
        .enable_all()
        .build()
        .context("starting the learner's tokio runtime")?;
    rt.block_on(run_async(opts, server_rt.handle().clone()))
}

/// A synthetic Mario-like frame: flat sky, clouds, hills, brick ground, pipes and blocks
/// scrolling with `x`, a score line of glyphs at the top and a small sprite. Large flat areas
/// with some texture, so lz4 compresses it roughly as it does real grey-scale frames.
pub fn synthetic_frame(h: usize, w: usize, x: u64, sprite_y: usize) -> Vec<u8> {
    let mut f = vec![0u8; h * w];
    let ground = h - h / 7;
    let hash = |a: usize, b: usize| {
        (a.wrapping_mul(0x9E37) ^ b.wrapping_mul(0x85EB)).wrapping_mul(0x2C1B) >> 7
    };
    for r in 0..h {
        for c in 0..w {
            let wx = (c as u64 + x) as usize;
            let v = if r < 8 {
                // Score / coins / world / time glyphs: 3x5 dots in 4-pixel cells.
                let cell = c / 4;
                let digit = hash(cell, (x / 16) as usize % 7) % 10;
                if (1..6).contains(&r)
                    && c % 4 < 3
                    && cell % 6 != 5
                    && (hash(digit, (r - 1) * 3 + c % 4) & 3) != 0
                {
                    230
                } else {
                    146
                }
            } else if r >= ground {
                // Bricks: mortar lines every 4 rows, staggered every 8 columns, some shading.
                let stagger = if ((r - ground) / 4).is_multiple_of(2) {
                    0
                } else {
                    4
                };
                if (r - ground).is_multiple_of(4) || (wx + stagger).is_multiple_of(8) {
                    40
                } else if (wx + r).is_multiple_of(5) {
                    100
                } else {
                    120
                }
            } else if wx % 96 >= 70 && wx % 96 < 80 && r >= ground - 14 {
                [20, 90, 110, 90, 90, 70, 90, 90, 60, 20][wx % 96 - 70] // pipe with highlights
            } else if wx % 64 >= 30 && wx % 64 < 38 && (ground - 30..ground - 22).contains(&r) {
                if (r + wx).is_multiple_of(7) { 30 } else { 170 } // question block
            } else if wx % 128 >= 10 && wx % 128 < 30 && (14..20).contains(&r) {
                if (wx + r).is_multiple_of(9) { 200 } else { 235 } // cloud
            } else if r + (wx % 160).abs_diff(80) / 2 > ground + 4
                && wx % 160 > 40
                && wx % 160 < 120
            {
                if hash(wx, r) % 13 == 0 { 60 } else { 84 } // hill with spots
            } else {
                146 // sky
            };
            f[r * w + c] = v;
        }
    }
    let (sy, sx) = (sprite_y.min(ground.saturating_sub(16)), w / 3);
    for r in sy..(sy + 16).min(h) {
        for c in sx..(sx + 12).min(w) {
            f[r * w + c] = [200, 60, 180, 30][hash(r - sy, c - sx) % 4];
        }
    }
    f
}

async fn run_async(
    opts: &BenchOptions,
    server_rt: tokio::runtime::Handle,
) -> anyhow::Result<BenchReport> {
    let shape = ObsShape {
        stack: opts.stack,
        height: 84,
        width: 84,
    };
    let ckpt_dir = opts.checkpoint_stall.then(TempDir::for_bench);
    let config = bench_config(opts, shape, ckpt_dir.as_ref());
    let BenchServer {
        addr,
        stop: stop_tx,
        task: server,
    } = BenchServer::start(&server_rt, config)?;

    let deadline = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let probe = Arc::new(GapProbe::default());
    let pool = frame_pool(opts, shape)?;
    let mut actors = Vec::new();
    for a in 0..opts.actors {
        let frames = pool.frames.clone();
        let actor = Actor {
            id: a,
            addr: addr.clone(),
            stop: deadline.clone(),
            probe: probe.clone(),
            chunk_steps: opts.chunk_steps.max(1),
            base: a * frames.len() / opts.actors.max(1),
            frames,
        };
        actors.push(actor.spawn()?);
    }

    // Learner: wait for the table to reach min_size (the stream waits on the rate limiter),
    // take one batch as warm-up, then measure.
    let learner = ReplayClient::connect(&addr).await?;
    let mut batches = learner
        .sample_stream(opts.batch_size, 0.4, opts.prefetch)
        .await?;
    let first = batches
        .next()
        .await
        .context("sample stream ended during warm-up")??;
    anyhow::ensure!(
        first.len() == opts.batch_size,
        "warm-up batch has {} transitions",
        first.len()
    );
    let start_info = learner.info().await?;
    let start = Instant::now();
    let measure = Duration::from_secs_f64(opts.duration_s.max(0.1));
    let mut sampled = 0u64;
    let mut learn = Learner {
        rng: Rng::new(99),
        checksum: 0,
    };
    while start.elapsed() < measure {
        sampled += learn.step(&learner, &mut batches, opts).await? as u64;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let end_info = learner.info().await?;
    let checkpoint = if opts.checkpoint_stall {
        Some(checkpoint_stall(&learner, &mut batches, &mut learn, &probe, opts).await?)
    } else {
        None
    };
    deadline.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(batches);
    // Stop the server first: actors waiting on the rate limiter are released by its closing.
    let _ = stop_tx.send(());
    let (raw, packed) = join_actors(actors).await?;
    server.await.context("server task panicked")??;
    tracing::debug!(checksum = learn.checksum, "bench done");
    drop(ckpt_dir);

    let bpt = end_info.bytes_per_transition;
    Ok(BenchReport {
        inserts_per_s: (end_info.inserts_total - start_info.inserts_total) as f64 / elapsed,
        samples_per_s: sampled as f64 / elapsed,
        bytes_per_transition: bpt,
        projected_gb_per_million: bpt * 1e6 / 1e9,
        frame_compression_ratio: if packed == 0 {
            0.0
        } else {
            raw as f64 / packed as f64
        },
        duration_s: elapsed,
        actors: opts.actors,
        batch_size: opts.batch_size,
        size: end_info.size,
        insert_blocked_s: end_info.insert_blocked_seconds - start_info.insert_blocked_seconds,
        sample_blocked_s: end_info.sample_blocked_seconds - start_info.sample_blocked_seconds,
        samples_per_insert: opts.samples_per_insert,
        recycle: opts.recycle,
        frames: pool.kind.clone(),
        checkpoint,
    })
}

/// The server's config for the bench: the options' table, and a checkpoint folder (written
/// on demand only) when the checkpoint stall is measured.
fn bench_config(opts: &BenchOptions, shape: ObsShape, ckpt_dir: Option<&TempDir>) -> ReplayConfig {
    let mut config = ReplayConfig {
        capacity: opts.capacity,
        selector: opts.selector,
        n_step: opts.n_step,
        obs: shape,
        rate_limiter: RateLimiterConfig {
            min_size: 1000.min(opts.capacity as u64),
            samples_per_insert: opts.samples_per_insert,
            // Wide enough that neither side stalls on the other's bursts (chunks, batches).
            error_buffer: opts
                .samples_per_insert
                .map_or(100.0, |spi| (spi * 4096.0).max(8192.0)),
        },
        ..Default::default()
    };
    if let Some(d) = ckpt_dir {
        config.checkpoint.dir = Some(d.0.clone());
        config.checkpoint.restore = false;
        config.checkpoint.period_s = 0;
    }
    config
}

/// The bench's server, on a runtime of its own.
struct BenchServer {
    /// Where it listens: a free port of 127.0.0.1.
    addr: String,
    /// Stops it.
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl BenchServer {
    fn start(server_rt: &tokio::runtime::Handle, config: ReplayConfig) -> anyhow::Result<Self> {
        // Bound here, polled by the server's runtime (the one it is registered with).
        let listener =
            std::net::TcpListener::bind("127.0.0.1:0").context("binding the bench server")?;
        listener
            .set_nonblocking(true)
            .context("binding the bench server")?;
        let addr = listener.local_addr()?.to_string();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = server_rt.spawn(async move {
            let listener = TcpListener::from_std(listener).context("binding the bench server")?;
            crate::server::serve(config, listener, async move {
                let _ = stop_rx.await;
            })
            .await?;
            Ok::<_, anyhow::Error>(())
        });
        Ok(BenchServer {
            addr,
            stop: stop_tx,
            task: server,
        })
    }
}

/// The frames the actors send: the options' pool, else synthetic ones; each must be one
/// frame of `shape`.
fn frame_pool(opts: &BenchOptions, shape: ObsShape) -> anyhow::Result<FramePool> {
    let pool = opts
        .frame_pool
        .clone()
        .filter(|p| !p.frames.is_empty())
        .unwrap_or_else(|| FramePool::synthetic(1024));
    anyhow::ensure!(
        pool.frames.iter().all(|f| f.len() == shape.frame_len()),
        "bench frames must be {}x{} bytes each",
        shape.height,
        shape.width
    );
    Ok(pool)
}

/// Waits for every actor thread; returns the raw and compressed frame bytes they sent.
async fn join_actors(
    actors: Vec<std::thread::JoinHandle<anyhow::Result<(u64, u64)>>>,
) -> anyhow::Result<(u64, u64)> {
    let (mut raw, mut packed) = (0u64, 0u64);
    for a in actors {
        let (r, p) = tokio::task::spawn_blocking(move || a.join())
            .await
            .context("joining an actor thread")?
            .map_err(|_| anyhow::anyhow!("an actor thread panicked"))??;
        raw += r;
        packed += p;
    }
    Ok((raw, packed))
}

/// One inserting actor: episodes of random length walking forward through the shared frame
/// pool, sent in chunks of `chunk_steps` until `stop`.
struct Actor {
    id: usize,
    addr: String,
    stop: Arc<std::sync::atomic::AtomicBool>,
    probe: Arc<GapProbe>,
    frames: Arc<Vec<Vec<u8>>>,
    /// Where this actor starts its walk through the shared pool (each at its own place).
    base: usize,
    chunk_steps: usize,
}

impl Actor {
    /// Runs the actor on a thread and runtime of its own, as its own process would; the
    /// thread returns the raw and compressed frame bytes it sent.
    fn spawn(self) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<(u64, u64)>>> {
        std::thread::Builder::new()
            .name(format!("bench-actor-{}", self.id))
            .spawn(move || {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .context("starting an actor's tokio runtime")?
                    .block_on(self.run())
            })
            .context("starting an actor thread")
    }

    async fn run(self) -> anyhow::Result<(u64, u64)> {
        let Actor {
            id: a,
            addr,
            stop,
            probe,
            frames,
            base,
            chunk_steps,
        } = self;
        let client = ReplayClient::connect(&addr).await?;
        let mut ins = client.insert_stream(8).await?;
        let mut walk = Walk::new(a as u64, a as u64 + 1, frames, base);
        let (mut raw, mut packed) = (0u64, 0u64);
        let mut last_send = Instant::now();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let (chunk, chunk_raw) = walk.next_chunk(chunk_steps)?;
            raw += chunk_raw;
            packed += chunk.frames.iter().map(|b| b.len() as u64).sum::<u64>();
            if let Err(e) = ins.send(chunk).await {
                // Once the bench is over the server closes and refuses waiting inserts.
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                return Err(e.into());
            }
            // A send returns once the server acknowledged enough earlier chunks.
            let now = Instant::now();
            probe.record_insert(now - last_send);
            last_send = now;
        }
        let _ = ins.flush().await;
        Ok::<_, anyhow::Error>((raw, packed))
    }
}

/// One env stream's made-up game, chunk by chunk: episodes of random length (200-2,000
/// steps) walking forward through a shared frame pool from a place of their own, with random
/// actions and rewards; even episodes end terminated, odd ones truncated. Both the replay
/// bench's actors and the soak's (`soak.rs`) send these.
pub(crate) struct Walk {
    stream_id: u64,
    rng: Rng,
    frames: Arc<Vec<Vec<u8>>>,
    /// Where this stream starts its walk through the pool.
    base: usize,
    episode: u64,
    /// Steps of the current episode; 0 before the first one.
    len: u64,
    /// Steps of the current episode already sent.
    step: u64,
    /// Position in the level (which pool frame comes next).
    x: u64,
}

impl Walk {
    /// A walk on env stream `stream_id`, drawing from `Rng::new(seed)`.
    pub(crate) fn new(stream_id: u64, seed: u64, frames: Arc<Vec<Vec<u8>>>, base: usize) -> Self {
        Walk {
            stream_id,
            rng: Rng::new(seed),
            frames,
            base,
            episode: 0,
            len: 0,
            step: 0,
            x: 0,
        }
    }

    /// The next chunk, of at most `chunk_steps` steps (the first of an episode carries its
    /// reset frame), and the raw frame bytes it holds. Each step compresses its frame, which
    /// is an actor's real per-step cost.
    pub(crate) fn next_chunk(&mut self, chunk_steps: usize) -> Result<(Chunk, u64), ChunkError> {
        if self.step >= self.len {
            if self.len > 0 {
                self.episode += 1;
            }
            self.len = 200 + self.rng.below(1800) as u64;
            self.x = self.rng.below(10_000) as u64;
            self.step = 0;
        }
        let frames = self.frames.clone();
        let base = self.base;
        let frame = |x: u64| frames[(base + x as usize) % frames.len()].as_slice();
        let (episode, len) = (self.episode, self.len);
        let mut chunk = Chunk::new(self.stream_id, episode, self.step, 84, 84, episode);
        if self.step == 0 {
            chunk.set_reset_frame(frame(self.x))?;
        }
        let mut raw = 0u64;
        for _ in 0..chunk_steps.max(1).min((len - self.step) as usize) {
            self.x += 1 + self.rng.below(2) as u64;
            let f = frame(self.x);
            let last = self.step + 1 == len;
            chunk.push_step(Step {
                action: self.rng.below(7) as u32,
                reward: (self.rng.next_f64() * 2.0 - 0.5) as f32,
                next_frame: f,
                terminated: last && episode.is_multiple_of(2),
                truncated: last && episode % 2 == 1,
                priority: None,
            })?;
            self.step += 1;
            raw += f.len() as u64;
        }
        Ok((chunk, raw))
    }
}

/// The learner's side of the bench: takes, touches and (optionally) recycles batches and
/// sends priorities back.
struct Learner {
    rng: Rng,
    checksum: u64,
}

impl Learner {
    /// One batch; returns its transitions.
    async fn step(
        &mut self,
        client: &ReplayClient,
        batches: &mut crate::client::SampleStream,
        opts: &BenchOptions,
    ) -> anyhow::Result<usize> {
        let b = batches.next().await.context("sample stream ended")??;
        let n = b.len();
        // Touch the data so decoding cannot be skipped.
        self.checksum = self
            .checksum
            .wrapping_add(u64::from(b.obs[b.obs.len() / 2]) + u64::from(b.next_obs[7]));
        if opts.update_priorities {
            let p: Vec<f64> = b.keys.iter().map(|_| 0.1 + self.rng.next_f64()).collect();
            client.update_priorities(&b.keys, &p).await?;
        }
        if opts.recycle {
            batches.recycle(b);
        }
        Ok(n)
    }
}

/// A reference second of load, then a checkpoint under the same load, recording the longest
/// gaps between inserts and between batches in each.
async fn checkpoint_stall(
    client: &ReplayClient,
    batches: &mut crate::client::SampleStream,
    learn: &mut Learner,
    probe: &GapProbe,
    opts: &BenchOptions,
) -> anyhow::Result<StallReport> {
    let mut sample_gap = [Duration::ZERO; 3];
    let mut last = Instant::now();
    probe.phase.store(1, Ordering::Relaxed);
    let reference = Instant::now();
    while reference.elapsed() < Duration::from_secs(1) {
        learn.step(client, batches, opts).await?;
        let now = Instant::now();
        sample_gap[1] = sample_gap[1].max(now - last);
        last = now;
    }
    probe.phase.store(2, Ordering::Relaxed);
    let c = client.clone();
    let job = tokio::spawn(async move { c.checkpoint().await });
    while !job.is_finished() {
        learn.step(client, batches, opts).await?;
        let now = Instant::now();
        sample_gap[2] = sample_gap[2].max(now - last);
        last = now;
    }
    probe.phase.store(0, Ordering::Relaxed);
    let written = job.await.context("checkpoint task panicked")??;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    Ok(StallReport {
        checkpoint_s: written.seconds,
        items: written.items,
        bytes: written.bytes,
        max_lock_ms: written.max_lock_seconds * 1e3,
        max_insert_gap_ms: probe.insert_ms(2),
        max_sample_gap_ms: ms(sample_gap[2]),
        reference_max_insert_gap_ms: probe.insert_ms(1),
        reference_max_sample_gap_ms: ms(sample_gap[1]),
    })
}
