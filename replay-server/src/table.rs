//! The replay table: items keyed by monotonically increasing u64 keys, their frames, the
//! selector, FIFO eviction, the rate limiter and the per-stream assembly of n-step
//! transitions. Plain threads-and-locks code (no async): callers that must not block run it
//! on a blocking thread.
//!
//! Where n-step is computed: here, on the server. Actors send per-step rewards and flags;
//! each stream keeps its last steps pending until the `n` following steps or the episode's
//! end have arrived, then [`warpzone_common::nstep::n_step_return`] turns them into one
//! transition (return, discount = gamma^m or 0 on termination, obs at t, next obs at t+m).
//! A transition never spans two episodes, and stacks of an episode's first steps are padded
//! with its reset frame. Steps still pending when a stream starts a new episode without
//! ending the old one are dropped (counted as `abandoned_steps`).
//!
//! Open streams are part of a [`Snapshot`]: each stream's episode id, next step, frame
//! window and pending steps, and every stream's last [`RECENT_CHUNKS`] chunk records (what
//! recognises a resend). A server restored from a checkpoint therefore continues an actor's
//! open episodes where the acknowledged chunks left them, and acknowledges a resend of a
//! chunk it had stored before the restart as a duplicate: nothing acknowledged is lost, and
//! nothing is stored twice, across a graceful restart.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use bytes::Bytes;
use warpzone_common::batch::ObsShape;
use warpzone_common::nstep::{StepEnd, n_step_return};

use crate::batch::CompressedBatch;
use crate::chunk::Chunk;
use crate::config::ReplayConfig;
use crate::frames::FrameStore;
use crate::ids::IdMap;
use crate::rate_limiter::{RateLimiter, RateLimiterConfig, RateLimiterCounts};
use crate::selector::{Selector, SelectorError, SelectorKind};
use warpzone_common::rng::Rng;

/// Largest batch one sample request may ask for.
pub const MAX_BATCH: usize = 16_384;

/// Bookkeeping bytes charged per item besides its frame ids: the item itself, its entries in
/// the item map, FIFO order and selector (map entry, slot, sum-tree leaf and parent).
const ITEM_OVERHEAD_BYTES: usize = std::mem::size_of::<Item>() + 112;

/// Chunks remembered per stream to recognise resends: above the chunks an actor keeps
/// unacknowledged, which are the ones it may send again after a broken connection. Kept in
/// checkpoints, so a restored server recognises resends too.
pub const RECENT_CHUNKS: usize = 64;

/// How long a snapshot holds the table's lock at once before letting inserts and samples in.
const SNAPSHOT_HOLD: Duration = Duration::from_millis(2);

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TableError {
    #[error("chunk is {got_h}x{got_w} but the table stores {want_h}x{want_w} frames")]
    Shape {
        got_h: u32,
        got_w: u32,
        want_h: u32,
        want_w: u32,
    },
    #[error("chunk is inconsistent: {0}; build chunks with Chunk::push_step")]
    Inconsistent(&'static str),
    #[error(
        "stream {stream} sent episode {episode} from step {got}, but the server expects episode \
         {want_episode} from step {want_step}; send a stream's chunks in order without gaps"
    )]
    OutOfOrder {
        stream: u64,
        episode: u64,
        got: u64,
        want_episode: u64,
        want_step: u64,
    },
    #[error(
        "stream {stream} continues episode {episode} at step {first_step}, but the server has no \
         open episode for it (it ended, or the server restarted); start a new episode at step 0"
    )]
    UnknownStream {
        stream: u64,
        episode: u64,
        first_step: u64,
    },
    #[error("batch_size {0} is out of range; ask for 1..={MAX_BATCH}")]
    BatchSize(usize),
    #[error("beta {0} is not a finite number >= 0")]
    Beta(f64),
    #[error("update has {keys} keys but {priorities} priorities; send one priority per key")]
    UpdateLength { keys: usize, priorities: usize },
    #[error("priority {value} for key {key} is not a finite number >= 0")]
    BadPriority { key: u64, value: f64 },
    #[error(
        "key {key} was never issued by this table (next key is {next_key}); send keys from sampled batches"
    )]
    UnknownKey { key: u64, next_key: u64 },
    #[error("waited {waited_ms} ms for the rate limiter: {reason}")]
    Timeout { waited_ms: u64, reason: String },
    #[error("the request was cancelled while waiting for the rate limiter")]
    Cancelled,
    #[error("the table is shutting down")]
    Closed,
    #[error("internal table invariant broken: {0}")]
    Internal(String),
}

impl From<SelectorError> for TableError {
    fn from(e: SelectorError) -> Self {
        TableError::Internal(e.to_string())
    }
}

#[derive(Debug, Clone)]
struct Item {
    /// Frame ids of positions t+1-stack ..= t+m: obs is the first `stack`, next obs the last.
    frames: Box<[u64]>,
    action: u32,
    ret: f32,
    discount: f32,
    policy_version: u64,
    priority: f64,
    times_sampled: u32,
}

/// An open episode of one env stream.
#[derive(Debug)]
struct Stream {
    episode_id: u64,
    next_step: u64,
    /// Frame ids of positions `window_base..`; position 0 is the reset frame, position p+1
    /// the frame after step p. Each id here holds one reference.
    window: VecDeque<u64>,
    window_base: u64,
    pending: VecDeque<SnapshotPending>,
}

/// A chunk a stream had stored, kept to recognise an exact resend of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkRecord {
    pub episode_id: u64,
    pub first_step: u64,
    pub steps: u64,
    /// [`Chunk::fingerprint`] of the chunk.
    pub fingerprint: u32,
}

/// What the table accepted from one chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InsertAck {
    pub stream_id: u64,
    pub episode_id: u64,
    /// Every step of the episode below this index is stored.
    pub next_step: u64,
    pub items_created: u64,
    /// The chunk was an exact resend of one already stored: acknowledged, not stored again.
    pub duplicate: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateOutcome {
    pub updated: u64,
    /// Keys issued once but removed since (evicted, sampled out): normal for late updates.
    pub skipped_removed: u64,
}

/// Samples per insert counted from the end of the burn-in, when the rate limiter starts
/// holding the ratio: the figure to compare with `samples_per_insert`.
pub fn realised_ratio(samples: u64, inserts: u64, min_size: u64) -> Option<f64> {
    let counted = inserts.saturating_sub(min_size);
    (counted > 0).then(|| samples as f64 / counted as f64)
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct TableInfo {
    pub size: u64,
    pub capacity: u64,
    pub bytes: u64,
    pub byte_budget: u64,
    pub frames: u64,
    pub inserts_total: u64,
    pub samples_total: u64,
    pub evictions_total: u64,
    pub abandoned_steps: u64,
    /// Exact resends of stored chunks, acknowledged without storing them again.
    pub duplicate_chunks: u64,
    pub next_key: u64,
    pub open_streams: u64,
    pub insert_blocked: Duration,
    pub sample_blocked: Duration,
    pub restored_items: u64,
    /// Open streams restored from the checkpoint at start.
    pub restored_streams: u64,
    pub priority_max: f64,
    pub priority_mean: f64,
    pub checkpoints_total: u64,
    /// Insert calls waiting on the rate limiter right now.
    pub inserts_waiting: u64,
    /// Sample calls waiting on the rate limiter right now.
    pub samples_waiting: u64,
    /// The rate limiter's settings.
    pub rate_limiter: RateLimiterConfig,
}

impl TableInfo {
    /// Samples per insert since sampling could start (inserts beyond the burn-in); `None`
    /// before then.
    pub fn realised_samples_per_insert(&self) -> Option<f64> {
        realised_ratio(
            self.samples_total,
            self.inserts_total,
            self.rate_limiter.min_size,
        )
    }

    pub fn bytes_per_transition(&self) -> f64 {
        if self.size == 0 {
            0.0
        } else {
            self.bytes as f64 / self.size as f64
        }
    }
}

/// A table's contents, collected for a checkpoint or read back from one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    pub shape: Option<ObsShape>,
    pub next_key: u64,
    pub counts: RateLimiterCounts,
    pub max_priority: f64,
    /// Every frame an item or an open stream's window refers to.
    pub frames: Vec<(u64, Bytes)>,
    pub items: Vec<SnapshotItem>,
    /// Open episodes, by stream id.
    pub streams: Vec<SnapshotStream>,
    /// The chunks each stream stored last (open episode or not), to recognise resends.
    pub recent: Vec<SnapshotRecent>,
}

/// An open episode of one stream, as a snapshot holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotStream {
    pub stream_id: u64,
    pub episode_id: u64,
    /// The step the stream's next chunk must start at.
    pub next_step: u64,
    /// Position of `window[0]`; position 0 is the reset frame, position p+1 the frame after
    /// step p.
    pub window_base: u64,
    /// Frame ids of positions `window_base..=next_step`; each holds one frame reference.
    pub window: Vec<u64>,
    /// Steps whose n-step return is not determined yet, oldest first, ending at
    /// `next_step - 1`.
    pub pending: Vec<SnapshotPending>,
}

/// A step an open stream holds back for its n-step return (in the table and in snapshots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapshotPending {
    pub t: u64,
    pub action: u32,
    pub reward: f32,
    pub end: StepEnd,
    pub policy_version: u64,
    pub priority: Option<f32>,
}

/// The last chunks one stream stored, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotRecent {
    pub stream_id: u64,
    pub chunks: Vec<ChunkRecord>,
}

impl SnapshotStream {
    /// Checks what an open stream of a table with stacks of `stack` frames always satisfies
    /// (frame references aside): a window covering positions `window_base..=next_step` and
    /// every position a pending step's stacks need, and pending steps that are consecutive,
    /// end at `next_step - 1`, do not end the episode and carry finite values. Says what is
    /// wrong otherwise.
    pub fn check(&self, stack: usize) -> Result<(), String> {
        let id = self.stream_id;
        if self.window_base > self.next_step {
            return Err(format!(
                "stream {id}'s window starts at position {} past its next step {}",
                self.window_base, self.next_step
            ));
        }
        let want = self.next_step - self.window_base + 1;
        if self.window.len() as u64 != want {
            return Err(format!(
                "stream {id}'s window has {} frames but positions {}..={} need {want}",
                self.window.len(),
                self.window_base,
                self.next_step
            ));
        }
        let n = self.pending.len() as u64;
        if n > self.next_step {
            return Err(format!(
                "stream {id} holds {n} pending steps but only {} steps were sent",
                self.next_step
            ));
        }
        for (i, p) in self.pending.iter().enumerate() {
            let t = self.next_step - n + i as u64;
            if p.t != t {
                return Err(format!(
                    "stream {id}'s pending step {i} is step {} but should be step {t}",
                    p.t
                ));
            }
            if p.end.ends_episode() {
                return Err(format!(
                    "stream {id}'s pending step {t} ends the episode of an open stream"
                ));
            }
            if !p.reward.is_finite() || p.priority.is_some_and(|v| !v.is_finite() || v < 0.0) {
                return Err(format!(
                    "stream {id}'s pending step {t} has a reward or priority that is not finite"
                ));
            }
        }
        let first = self.pending.first().map_or(self.next_step, |p| p.t);
        let need = (first + 1).saturating_sub(stack as u64);
        if self.window_base > need {
            return Err(format!(
                "stream {id}'s window starts at position {} but step {first} needs position {need}",
                self.window_base
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotItem {
    pub key: u64,
    pub frames: Vec<u64>,
    pub action: u32,
    pub ret: f32,
    pub discount: f32,
    pub policy_version: u64,
    pub priority: f64,
    pub times_sampled: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestoreReport {
    pub items: u64,
    pub frames: u64,
    /// Items dropped because they referenced frames the snapshot lacks or did not fit.
    pub skipped: u64,
    /// Open streams restored: their next chunks continue them.
    pub streams: u64,
    /// Streams dropped because they were inconsistent or referenced frames the snapshot
    /// lacks (their continuations are then refused as unknown, so actors restart them).
    pub skipped_streams: u64,
}

#[derive(Debug, Default)]
struct Stats {
    inserts_total: u64,
    samples_total: u64,
    evictions_total: u64,
    abandoned_steps: u64,
    duplicate_chunks: u64,
    insert_blocked: Duration,
    sample_blocked: Duration,
    restored_items: u64,
    restored_streams: u64,
    checkpoints_total: u64,
    inserts_waiting: u64,
    samples_waiting: u64,
}

#[derive(Debug)]
struct State {
    items: IdMap<Item>,
    /// Keys in insertion order, possibly holding keys already removed (skipped lazily).
    order: VecDeque<u64>,
    selector: Selector,
    limiter: RateLimiter,
    frames: FrameStore,
    streams: HashMap<u64, Stream>,
    /// The last [`RECENT_CHUNKS`] chunks stored per stream, open episode or not.
    recent: HashMap<u64, VecDeque<ChunkRecord>>,
    next_key: u64,
    rng: Rng,
    max_priority: f64,
    priority_sum: f64,
    item_bytes: usize,
    stats: Stats,
}

#[derive(Debug, Clone, Copy)]
struct Settings {
    capacity: usize,
    byte_budget: u64,
    shape: ObsShape,
    n_step: usize,
    gamma: f64,
    max_times_sampled: u32,
    selector: SelectorKind,
}

#[derive(Debug)]
pub struct Table {
    settings: Settings,
    state: Mutex<State>,
    insert_cv: Condvar,
    sample_cv: Condvar,
    closed: AtomicBool,
    /// Packed frame bytes per transition of the last sampled batch: sizes the next batch's
    /// buffer so it is allocated once.
    packed_per_transition: AtomicUsize,
}

enum Waiter {
    Insert,
    Sample,
}

impl Table {
    pub fn new(config: &ReplayConfig) -> Self {
        let settings = Settings {
            capacity: config.capacity,
            byte_budget: config.byte_budget,
            shape: config.obs,
            n_step: config.n_step.max(1) as usize,
            gamma: config.gamma,
            max_times_sampled: config.max_times_sampled,
            selector: config.selector,
        };
        let state = State {
            items: IdMap::default(),
            order: VecDeque::new(),
            selector: Selector::new(config.selector, config.alpha, config.capacity)
                .with_priority_epsilon(config.priority_epsilon),
            limiter: RateLimiter::new(config.rate_limiter.clone()),
            frames: FrameStore::default(),
            streams: HashMap::new(),
            recent: HashMap::new(),
            next_key: 0,
            rng: Rng::new(config.seed),
            max_priority: 1.0,
            priority_sum: 0.0,
            item_bytes: 0,
            stats: Stats::default(),
        };
        Table {
            settings,
            state: Mutex::new(state),
            insert_cv: Condvar::new(),
            sample_cv: Condvar::new(),
            closed: AtomicBool::new(false),
            packed_per_transition: AtomicUsize::new(0),
        }
    }

    /// Capacity for a batch's packed frames: the last batch's size per transition, a little
    /// over (a buffer that must grow copies everything so far).
    fn packed_hint(&self, batch_size: usize) -> usize {
        let per = self.packed_per_transition.load(Ordering::Relaxed);
        (batch_size * per).saturating_add(batch_size * per / 8)
    }

    pub fn shape(&self) -> ObsShape {
        self.settings.shape
    }

    pub fn selector_kind(&self) -> SelectorKind {
        self.settings.selector
    }

    pub fn n_step_gamma(&self) -> (usize, f64) {
        (self.settings.n_step, self.settings.gamma)
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock would be a bug; the state is still usable for
        // shutdown and checkpointing, so keep serving rather than cascade panics.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Wakes every waiter with [`TableError::Closed`]; later waits fail at once.
    pub fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
        let _g = self.lock();
        self.insert_cv.notify_all();
        self.sample_cv.notify_all();
    }

    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::SeqCst)
    }

    fn wait<'a>(
        &self,
        mut g: MutexGuard<'a, State>,
        waiter: Waiter,
        deadline: Option<Instant>,
        cancel: &AtomicBool,
    ) -> Result<MutexGuard<'a, State>, TableError> {
        let ready = |s: &State| match waiter {
            Waiter::Insert => s.limiter.can_insert(1),
            Waiter::Sample => s.limiter.can_sample(1),
        };
        if self.is_closed() {
            return Err(TableError::Closed);
        }
        if ready(&g) {
            return Ok(g);
        }
        let (cv, other) = match waiter {
            Waiter::Insert => (&self.insert_cv, &self.sample_cv),
            Waiter::Sample => (&self.sample_cv, &self.insert_cv),
        };
        // Whatever this thread did so far may be what the other side waits for.
        other.notify_all();
        let start = Instant::now();
        let mut counted = start;
        match waiter {
            Waiter::Insert => g.stats.inserts_waiting += 1,
            Waiter::Sample => g.stats.samples_waiting += 1,
        }
        let outcome = loop {
            if self.is_closed() {
                break Err(TableError::Closed);
            }
            if cancel.load(Ordering::Relaxed) {
                break Err(TableError::Cancelled);
            }
            let now = Instant::now();
            // Wake now and then to notice cancellation, which has no condvar of its own.
            let mut slice = Duration::from_millis(50);
            if let Some(d) = deadline {
                if now >= d {
                    let reason = g.limiter.explain_sample_block();
                    let reason = match waiter {
                        Waiter::Sample => reason,
                        Waiter::Insert => {
                            "inserts are ahead of samples beyond the error buffer; sample more"
                                .into()
                        }
                    };
                    break Err(TableError::Timeout {
                        waited_ms: start.elapsed().as_millis() as u64,
                        reason,
                    });
                }
                slice = slice.min(d - now);
            }
            g = cv
                .wait_timeout(g, slice)
                .unwrap_or_else(|e| e.into_inner())
                .0;
            // Account waiting as it happens, so the metric shows a wait that is still going on.
            let now = Instant::now();
            match waiter {
                Waiter::Insert => g.stats.insert_blocked += now - counted,
                Waiter::Sample => g.stats.sample_blocked += now - counted,
            }
            counted = now;
            if ready(&g) {
                break Ok(());
            }
        };
        let now = Instant::now();
        match waiter {
            Waiter::Insert => {
                g.stats.insert_blocked += now - counted;
                g.stats.inserts_waiting -= 1;
            }
            Waiter::Sample => {
                g.stats.sample_blocked += now - counted;
                g.stats.samples_waiting -= 1;
            }
        }
        outcome.map(|()| g)
    }

    /// Stores a chunk, waiting while the rate limiter holds inserts back (until `cancel` or
    /// [`Table::close`]). A chunk is let in once one insert is allowed; it may then complete
    /// up to its length in transitions, so the limiter can overshoot by one chunk.
    ///
    /// An exact resend of a chunk the stream stored among its last [`RECENT_CHUNKS`] (same
    /// stream, episode, steps and content) is acknowledged again without storing anything and
    /// without waiting on the rate limiter, so an actor may resend what was in flight when a
    /// connection broke.
    pub fn insert(&self, chunk: Chunk, cancel: &AtomicBool) -> Result<InsertAck, TableError> {
        self.check_chunk(&chunk)?;
        let fingerprint = chunk.fingerprint();
        let mut g = self.lock();
        if let Some(ack) = g.duplicate(&chunk, fingerprint) {
            return Ok(ack);
        }
        g = self.wait(g, Waiter::Insert, None, cancel)?;
        // The same chunk may have come in on another connection while this one waited.
        if let Some(ack) = g.duplicate(&chunk, fingerprint) {
            return Ok(ack);
        }
        self.store(g, chunk, fingerprint)
    }

    /// [`Table::insert`] if it needs no waiting: with the lock free and the rate limiter
    /// letting inserts through, stores the chunk; otherwise hands it back untouched
    /// (`Ok(Err(chunk))`) for a blocking [`Table::insert`].
    ///
    /// The server calls this on its async threads first: most inserts then skip the handoff
    /// to a blocking thread and back, two context switches per chunk.
    pub fn try_insert(&self, chunk: Chunk) -> Result<Result<InsertAck, Chunk>, TableError> {
        self.check_chunk(&chunk)?;
        if self.is_closed() {
            return Err(TableError::Closed);
        }
        let fingerprint = chunk.fingerprint();
        let mut g = match self.state.try_lock() {
            Ok(g) => g,
            Err(std::sync::TryLockError::Poisoned(e)) => e.into_inner(),
            Err(std::sync::TryLockError::WouldBlock) => return Ok(Err(chunk)),
        };
        if let Some(ack) = g.duplicate(&chunk, fingerprint) {
            return Ok(Ok(ack));
        }
        if !g.limiter.can_insert(1) {
            return Ok(Err(chunk));
        }
        self.store(g, chunk, fingerprint).map(Ok)
    }

    /// Stores an admitted chunk, then wakes samplers if it made items.
    fn store(
        &self,
        mut g: MutexGuard<'_, State>,
        chunk: Chunk,
        fingerprint: u32,
    ) -> Result<InsertAck, TableError> {
        let ack = g.apply_chunk(chunk, fingerprint, &self.settings)?;
        drop(g);
        if ack.items_created > 0 {
            self.sample_cv.notify_all();
        }
        Ok(ack)
    }

    fn check_chunk(&self, c: &Chunk) -> Result<(), TableError> {
        let s = self.settings.shape;
        if c.height as usize != s.height || c.width as usize != s.width {
            return Err(TableError::Shape {
                got_h: c.height,
                got_w: c.width,
                want_h: s.height as u32,
                want_w: s.width as u32,
            });
        }
        let n = c.actions.len();
        if n == 0 {
            return Err(TableError::Inconsistent("it has no steps"));
        }
        if c.frames.len() != n
            || c.rewards.len() != n
            || c.terminated.len() != n
            || c.truncated.len() != n
        {
            return Err(TableError::Inconsistent("per-step fields differ in length"));
        }
        if c.priorities.as_ref().is_some_and(|p| p.len() != n) {
            return Err(TableError::Inconsistent(
                "priorities differ in length from steps",
            ));
        }
        if c.reset_frame.is_some() != (c.first_step == 0) {
            return Err(TableError::Inconsistent(
                "a reset frame belongs exactly to first_step 0",
            ));
        }
        if c.terminated[..n - 1]
            .iter()
            .chain(&c.truncated[..n - 1])
            .any(|&e| e)
        {
            return Err(TableError::Inconsistent(
                "only the last step may end the episode",
            ));
        }
        Ok(())
    }

    /// Samples `batch_size` transitions, waiting per transition while the rate limiter holds
    /// samples back, up to `timeout` in all. Importance weights `(N * P(i))^-beta` are
    /// normalised by the batch's largest, so the largest is 1 (uniform and FIFO give 1).
    pub fn sample(
        &self,
        batch_size: usize,
        beta: f64,
        timeout: Option<Duration>,
        cancel: &AtomicBool,
    ) -> Result<CompressedBatch, TableError> {
        if batch_size == 0 || batch_size > MAX_BATCH {
            return Err(TableError::BatchSize(batch_size));
        }
        if !beta.is_finite() || beta < 0.0 {
            return Err(TableError::Beta(beta));
        }
        let deadline = timeout.map(|t| Instant::now() + t);
        let shape = self.settings.shape;
        let stack = shape.stack;
        let mut out = CompressedBatch {
            shape: Some(shape),
            ..Default::default()
        };
        out.keys.reserve(batch_size);
        out.obs_frames.reserve(batch_size * stack);
        out.next_obs_frames.reserve(batch_size * stack);
        let mut dedup: IdMap<u32> =
            crate::ids::map_with_capacity(batch_size * (stack + self.settings.n_step));
        // Distinct frames are copied out under the lock into one buffer, which then goes out
        // as a single bytes field: cheaper than a reference-counted handle per frame, whose
        // counts sit in a different cache line for every chunk the frames came from.
        let mut packed: Vec<u8> = Vec::with_capacity(self.packed_hint(batch_size));
        out.frame_ends
            .reserve(batch_size * (stack + self.settings.n_step));
        let mut raw_weights = Vec::with_capacity(batch_size);
        let prioritized = self.settings.selector == SelectorKind::Prioritized;

        let mut g = self.lock();
        for _ in 0..batch_size {
            g = self.wait(g, Waiter::Sample, deadline, cancel)?;
            let s = &mut *g;
            let pick = s.selector.sample(&mut s.rng)?;
            let n_items = s.selector.len() as f64;
            let item = s.items.get_mut(&pick.key).ok_or_else(|| {
                TableError::Internal(format!("selector picked key {} the table lacks", pick.key))
            })?;
            item.times_sampled += 1;
            let m = item.frames.len().saturating_sub(stack);
            for (pos, &id) in item.frames.iter().enumerate() {
                let idx = match dedup.get(&id) {
                    Some(&i) => i,
                    None => {
                        let data = s.frames.get(id).ok_or_else(|| {
                            TableError::Internal(format!("item {} lost frame {id}", pick.key))
                        })?;
                        let i = out.push_frame(data, &mut packed);
                        dedup.insert(id, i);
                        i
                    }
                };
                if pos < stack {
                    out.obs_frames.push(idx);
                }
                if pos >= m {
                    out.next_obs_frames.push(idx);
                }
            }
            out.keys.push(pick.key);
            out.actions.push(item.action);
            out.returns.push(item.ret);
            out.discounts.push(item.discount);
            out.policy_versions.push(item.policy_version);
            raw_weights.push(if prioritized && beta > 0.0 {
                (n_items * pick.probability).powf(-beta)
            } else {
                1.0
            });
            let done = self.settings.max_times_sampled > 0
                && item.times_sampled >= self.settings.max_times_sampled;
            s.limiter.on_sample();
            s.stats.samples_total += 1;
            if done {
                s.remove_item(pick.key);
            }
        }
        drop(g);
        self.insert_cv.notify_all();
        self.packed_per_transition
            .store(packed.len() / batch_size + 1, Ordering::Relaxed);
        out.frame_data = packed.into();
        let max = raw_weights.iter().copied().fold(0.0f64, f64::max);
        out.weights = raw_weights
            .iter()
            .map(|&w| {
                if max > 0.0 && max.is_finite() {
                    (w / max) as f32
                } else {
                    1.0
                }
            })
            .collect();
        Ok(out)
    }

    /// Sets priorities. Refuses the whole update if any priority is bad or any key was never
    /// issued; keys issued but removed since are skipped and counted.
    pub fn update_priorities(
        &self,
        keys: &[u64],
        priorities: &[f64],
    ) -> Result<UpdateOutcome, TableError> {
        if keys.len() != priorities.len() {
            return Err(TableError::UpdateLength {
                keys: keys.len(),
                priorities: priorities.len(),
            });
        }
        for (&key, &value) in keys.iter().zip(priorities) {
            if !value.is_finite() || value < 0.0 {
                return Err(TableError::BadPriority { key, value });
            }
        }
        let mut g = self.lock();
        if let Some(&key) = keys.iter().find(|&&k| k >= g.next_key) {
            return Err(TableError::UnknownKey {
                key,
                next_key: g.next_key,
            });
        }
        let s = &mut *g;
        let mut out = UpdateOutcome {
            updated: 0,
            skipped_removed: 0,
        };
        for (&key, &p) in keys.iter().zip(priorities) {
            match s.items.get_mut(&key) {
                Some(item) => {
                    s.selector.update(key, p)?;
                    s.priority_sum += p - item.priority;
                    item.priority = p;
                    if p > s.max_priority {
                        s.max_priority = p;
                    }
                    out.updated += 1;
                }
                None => out.skipped_removed += 1,
            }
        }
        Ok(out)
    }

    pub fn info(&self) -> TableInfo {
        let g = self.lock();
        let size = g.items.len() as u64;
        TableInfo {
            size,
            capacity: self.settings.capacity as u64,
            bytes: g.bytes() as u64,
            byte_budget: self.settings.byte_budget,
            frames: g.frames.len() as u64,
            inserts_total: g.stats.inserts_total,
            samples_total: g.stats.samples_total,
            evictions_total: g.stats.evictions_total,
            abandoned_steps: g.stats.abandoned_steps,
            duplicate_chunks: g.stats.duplicate_chunks,
            next_key: g.next_key,
            open_streams: g.streams.len() as u64,
            insert_blocked: g.stats.insert_blocked,
            sample_blocked: g.stats.sample_blocked,
            restored_items: g.stats.restored_items,
            restored_streams: g.stats.restored_streams,
            priority_max: g.max_priority,
            priority_mean: if size == 0 {
                0.0
            } else {
                g.priority_sum / size as f64
            },
            checkpoints_total: g.stats.checkpoints_total,
            inserts_waiting: g.stats.inserts_waiting,
            samples_waiting: g.stats.samples_waiting,
            rate_limiter: g.limiter.config().clone(),
        }
    }

    pub fn note_checkpoint(&self) {
        self.lock().stats.checkpoints_total += 1;
    }

    /// Collects the table's items and their frames, holding the lock for at most `slice`
    /// items or about [`SNAPSHOT_HOLD`] at a time so inserts and samples go on in between.
    /// Items are those with keys below the next key at the start; ones removed meanwhile are
    /// left out.
    ///
    /// Open streams, their window frames and the recent chunk records are copied at that same
    /// start, under the one lock hold that reads the next key (per stream a few ids, `Bytes`
    /// handles and up to [`RECENT_CHUNKS`] records). That makes the snapshot consistent: a step pending in a
    /// stream at the start became, if at all, an item with a key at or above the snapshot's
    /// next key, which is left out, so after a restore every acknowledged step is either an
    /// item or pending again, never both and never neither.
    pub fn snapshot(&self, slice: usize) -> Snapshot {
        self.snapshot_timed(slice).0
    }

    /// [`Table::snapshot`] and the longest it held the table's lock at once: the most a
    /// checkpoint delays an insert or a sample by.
    pub fn snapshot_timed(&self, slice: usize) -> (Snapshot, Duration) {
        let slice = slice.max(1) as u64;
        let (end_key, counts, max_priority, n_items, n_frames, open, first) = {
            let g = self.lock();
            let held = Instant::now();
            let out = (
                g.next_key,
                g.limiter.counts(),
                g.max_priority,
                g.items.len(),
                g.frames.len(),
                g.open_streams(),
                held.elapsed(),
            );
            drop(g);
            out
        };
        let mut longest = first;
        let mut snap = Snapshot {
            shape: Some(self.settings.shape),
            next_key: end_key,
            counts,
            max_priority,
            streams: open.streams,
            recent: open.recent,
            ..Default::default()
        };
        snap.streams.sort_unstable_by_key(|s| s.stream_id);
        snap.recent.sort_unstable_by_key(|r| r.stream_id);
        // Grown here rather than while holding the lock: rehashing a set of a million ids or
        // moving a vector of them takes milliseconds.
        let mut seen = crate::ids::set_with_capacity(n_frames + n_frames / 4);
        snap.frames.reserve(n_frames + n_frames / 4);
        // Window frames as they were at the start: a window may have moved on since, and the
        // frames it let go of may be gone from the store.
        for (id, data) in open.window_frames {
            if seen.insert(id) {
                snap.frames.push((id, data));
            }
        }
        snap.items.reserve(n_items + n_items / 4);
        let mut cursor = 0u64;
        // The most frames one hold can add.
        let room = slice as usize * (self.settings.shape.stack + self.settings.n_step);
        while cursor < end_key {
            if seen.capacity() - seen.len() < room {
                seen.reserve(room.max(seen.len() / 2));
            }
            snap.frames.reserve(room);
            snap.items.reserve(slice as usize);
            let g = self.lock();
            let held = Instant::now();
            cursor = cursor.max(g.order.front().copied().unwrap_or(end_key));
            let stop = cursor.saturating_add(slice).min(end_key);
            let mut key = cursor;
            while key < stop {
                if (key - cursor) % 64 == 63 && held.elapsed() >= SNAPSHOT_HOLD {
                    break;
                }
                let k = key;
                key += 1;
                let Some(item) = g.items.get(&k) else {
                    continue;
                };
                for &id in item.frames.iter() {
                    if seen.insert(id)
                        && let Some(data) = g.frames.get(id)
                    {
                        snap.frames.push((id, data.clone()));
                    }
                }
                snap.items.push(SnapshotItem {
                    key: k,
                    frames: item.frames.to_vec(),
                    action: item.action,
                    ret: item.ret,
                    discount: item.discount,
                    policy_version: item.policy_version,
                    priority: item.priority,
                    times_sampled: item.times_sampled,
                });
            }
            cursor = key;
            drop(g);
            longest = longest.max(held.elapsed());
        }
        (snap, longest)
    }

    /// Loads a snapshot into this (empty) table. Items whose frames are missing are skipped;
    /// beyond capacity or budget the oldest are evicted as usual. Open streams are restored
    /// with their windows (each window id holds one frame reference, as in a live stream) and
    /// pending steps, so their next chunks continue them. A stream that fails
    /// [`SnapshotStream::check`] or lacks a frame is skipped: its continuation is refused as
    /// unknown (so the actor restarts it), while its chunk records are kept, so a resend of a
    /// chunk whose items were restored is still acknowledged rather than stored twice.
    pub fn restore(&self, snap: Snapshot) -> Result<RestoreReport, TableError> {
        if let Some(shape) = snap.shape
            && shape != self.settings.shape
        {
            return Err(TableError::Shape {
                got_h: shape.height as u32,
                got_w: shape.width as u32,
                want_h: self.settings.shape.height as u32,
                want_w: self.settings.shape.width as u32,
            });
        }
        let mut g = self.lock();
        if !g.items.is_empty() || !g.streams.is_empty() || !g.recent.is_empty() {
            return Err(TableError::Internal("restore needs an empty table".into()));
        }
        let s = &mut *g;
        let n_frames = snap.frames.len() as u64;
        for (id, data) in snap.frames {
            s.frames.insert_with_id(id, data);
        }
        let mut items = snap.items;
        items.sort_unstable_by_key(|i| i.key);
        items.dedup_by_key(|i| i.key);
        let mut restored = 0u64;
        let mut skipped = 0u64;
        let stack = self.settings.shape.stack;
        let mut max_key = None;
        for it in items {
            let well_formed = it.frames.len() > stack
                && it.frames.len() <= stack + self.settings.n_step.max(64)
                && it.frames.iter().all(|&id| s.frames.contains(id))
                && it.priority.is_finite()
                && it.priority >= 0.0
                && it.ret.is_finite()
                && it.discount.is_finite();
            if !well_formed || s.selector.insert(it.key, it.priority).is_err() {
                skipped += 1;
                continue;
            }
            for &id in &it.frames {
                s.frames.retain(id);
            }
            s.item_bytes += ITEM_OVERHEAD_BYTES + 8 * it.frames.len();
            s.priority_sum += it.priority;
            s.order.push_back(it.key);
            max_key = Some(it.key);
            s.items.insert(
                it.key,
                Item {
                    frames: it.frames.into_boxed_slice(),
                    action: it.action,
                    ret: it.ret,
                    discount: it.discount,
                    policy_version: it.policy_version,
                    priority: it.priority,
                    times_sampled: it.times_sampled,
                },
            );
            restored += 1;
        }
        let mut streams = 0u64;
        let mut skipped_streams = 0u64;
        for st in snap.streams {
            let ok = st.check(stack).is_ok()
                && !s.streams.contains_key(&st.stream_id)
                && st.window.iter().all(|&id| s.frames.contains(id));
            if !ok {
                tracing::warn!(
                    stream = st.stream_id,
                    "checkpoint stream is inconsistent; not restored"
                );
                skipped_streams += 1;
                continue;
            }
            for &id in &st.window {
                s.frames.retain(id);
            }
            s.streams.insert(
                st.stream_id,
                Stream {
                    episode_id: st.episode_id,
                    next_step: st.next_step,
                    window: st.window.into(),
                    window_base: st.window_base,
                    pending: st.pending.into(),
                },
            );
            streams += 1;
        }
        for r in snap.recent {
            let keep = r.chunks.len().saturating_sub(RECENT_CHUNKS);
            let records: VecDeque<ChunkRecord> = r
                .chunks
                .into_iter()
                .skip(keep)
                .filter(|c| c.steps > 0)
                .collect();
            if !records.is_empty() {
                s.recent.insert(r.stream_id, records);
            }
        }
        s.frames.drop_unreferenced();
        s.next_key = snap.next_key.max(max_key.map_or(0, |k| k + 1));
        if snap.max_priority.is_finite() && snap.max_priority > 0.0 {
            s.max_priority = snap.max_priority;
        }
        let mut counts = snap.counts;
        counts.inserts = counts.inserts.max(restored);
        counts.deletes = counts.inserts - restored;
        s.limiter.restore(counts);
        let before = s.items.len();
        s.evict(&self.settings);
        let evicted = (before - s.items.len()) as u64;
        s.stats.restored_items = restored - evicted;
        s.stats.restored_streams = streams;
        Ok(RestoreReport {
            items: restored - evicted,
            frames: n_frames,
            skipped: skipped + evicted,
            streams,
            skipped_streams,
        })
    }
}

/// The stream part of a snapshot, copied in one lock hold.
struct OpenStreams {
    streams: Vec<SnapshotStream>,
    recent: Vec<SnapshotRecent>,
    /// The frames of the streams' windows.
    window_frames: Vec<(u64, Bytes)>,
}

impl State {
    fn bytes(&self) -> usize {
        self.frames.bytes() + self.item_bytes
    }

    /// Copies the open streams, their window frames and every stream's chunk records.
    fn open_streams(&self) -> OpenStreams {
        let mut window_frames = Vec::new();
        let streams = self
            .streams
            .iter()
            .map(|(&stream_id, st)| {
                for &id in &st.window {
                    if let Some(data) = self.frames.get(id) {
                        window_frames.push((id, data.clone()));
                    }
                }
                SnapshotStream {
                    stream_id,
                    episode_id: st.episode_id,
                    next_step: st.next_step,
                    window_base: st.window_base,
                    window: st.window.iter().copied().collect(),
                    pending: st.pending.iter().copied().collect(),
                }
            })
            .collect();
        let recent = self
            .recent
            .iter()
            .filter(|(_, r)| !r.is_empty())
            .map(|(&stream_id, r)| SnapshotRecent {
                stream_id,
                chunks: r.iter().copied().collect(),
            })
            .collect();
        OpenStreams {
            streams,
            recent,
            window_frames,
        }
    }

    /// The ack of an exact resend of a recently stored chunk, counted; `None` for any other
    /// chunk (one claiming stored steps with other content goes on to the ordering checks).
    fn duplicate(&mut self, chunk: &Chunk, fingerprint: u32) -> Option<InsertAck> {
        let record = ChunkRecord {
            episode_id: chunk.episode_id,
            first_step: chunk.first_step,
            steps: chunk.len() as u64,
            fingerprint,
        };
        if !self
            .recent
            .get(&chunk.stream_id)
            .is_some_and(|r| r.contains(&record))
        {
            return None;
        }
        self.stats.duplicate_chunks += 1;
        Some(InsertAck {
            stream_id: chunk.stream_id,
            episode_id: chunk.episode_id,
            next_step: chunk.end_step(),
            items_created: 0,
            duplicate: true,
        })
    }

    fn apply_chunk(
        &mut self,
        chunk: Chunk,
        fingerprint: u32,
        cfg: &Settings,
    ) -> Result<InsertAck, TableError> {
        let sid = chunk.stream_id;
        let record = ChunkRecord {
            episode_id: chunk.episode_id,
            first_step: chunk.first_step,
            steps: chunk.len() as u64,
            fingerprint,
        };
        let mut stream = if chunk.first_step == 0 {
            if let Some(old) = self.streams.remove(&sid) {
                self.abandon(old);
            }
            // A restarted episode id makes the records of its earlier start stale.
            if let Some(r) = self.recent.get_mut(&sid) {
                r.retain(|c| c.episode_id != chunk.episode_id);
            }
            let reset = chunk.reset_frame.clone().ok_or(TableError::Inconsistent(
                "first_step 0 without a reset frame",
            ))?;
            let id = self.frames.push(reset);
            Stream {
                episode_id: chunk.episode_id,
                next_step: 0,
                window: VecDeque::from([id]),
                window_base: 0,
                pending: VecDeque::new(),
            }
        } else {
            match self.streams.remove(&sid) {
                Some(s) if s.episode_id == chunk.episode_id && s.next_step == chunk.first_step => s,
                Some(s) => {
                    let e = TableError::OutOfOrder {
                        stream: sid,
                        episode: chunk.episode_id,
                        got: chunk.first_step,
                        want_episode: s.episode_id,
                        want_step: s.next_step,
                    };
                    self.streams.insert(sid, s);
                    return Err(e);
                }
                None => {
                    return Err(TableError::UnknownStream {
                        stream: sid,
                        episode: chunk.episode_id,
                        first_step: chunk.first_step,
                    });
                }
            }
        };
        for i in 0..chunk.len() {
            let id = self.frames.push(chunk.frames[i].clone());
            stream.window.push_back(id);
            stream.pending.push_back(SnapshotPending {
                t: stream.next_step,
                action: chunk.actions[i],
                reward: chunk.rewards[i],
                end: StepEnd::from_flags(chunk.terminated[i], chunk.truncated[i]),
                policy_version: chunk.policy_version,
                priority: chunk.priorities.as_ref().map(|p| p[i]),
            });
            stream.next_step += 1;
        }
        let items_created = self.emit_ready(&mut stream, cfg);
        let ack = InsertAck {
            stream_id: sid,
            episode_id: stream.episode_id,
            next_step: stream.next_step,
            items_created,
            duplicate: false,
        };
        let recent = self.recent.entry(sid).or_default();
        if recent.len() == RECENT_CHUNKS {
            recent.pop_front();
        }
        recent.push_back(record);
        if chunk.ends_episode() {
            for id in stream.window.drain(..) {
                self.frames.release(id);
            }
        } else {
            self.streams.insert(sid, stream);
        }
        self.evict(cfg);
        Ok(ack)
    }

    /// Turns every pending step whose n-step return is determined into an item.
    fn emit_ready(&mut self, stream: &mut Stream, cfg: &Settings) -> u64 {
        let stack = cfg.shape.stack as u64;
        let mut created = 0;
        let mut window: Vec<(f32, StepEnd)> = Vec::with_capacity(cfg.n_step);
        loop {
            window.clear();
            window.extend(
                stream
                    .pending
                    .iter()
                    .take(cfg.n_step)
                    .map(|p| (p.reward, p.end)),
            );
            let Some(ns) = n_step_return(&window, cfg.n_step, cfg.gamma) else {
                break;
            };
            let Some(front) = stream.pending.pop_front() else {
                break;
            };
            let t = front.t;
            let mut ids = Vec::with_capacity(stack as usize + ns.steps);
            for k in 0..stack + ns.steps as u64 {
                // Positions before the episode start pad with its reset frame (position 0).
                let pos = (t + 1 + k).saturating_sub(stack);
                let id = pos
                    .checked_sub(stream.window_base)
                    .and_then(|i| stream.window.get(i as usize))
                    .copied();
                match id {
                    Some(id) => ids.push(id),
                    None => {
                        // The window always covers these positions; if it ever did not, drop
                        // the step rather than build a wrong stack.
                        tracing::error!(
                            stream_t = t,
                            pos,
                            "frame window misses a position; step dropped"
                        );
                        break;
                    }
                }
            }
            if ids.len() != stack as usize + ns.steps {
                self.stats.abandoned_steps += 1;
                continue;
            }
            for &id in &ids {
                self.frames.retain(id);
            }
            let priority = front.priority.map_or(self.max_priority, f64::from);
            let key = self.next_key;
            self.next_key += 1;
            // Keys are fresh and priorities validated, so the selector cannot refuse.
            let _ = self.selector.insert(key, priority);
            if priority > self.max_priority {
                self.max_priority = priority;
            }
            self.priority_sum += priority;
            self.item_bytes += ITEM_OVERHEAD_BYTES + 8 * ids.len();
            self.items.insert(
                key,
                Item {
                    frames: ids.into_boxed_slice(),
                    action: front.action,
                    ret: ns.ret as f32,
                    discount: ns.discount as f32,
                    policy_version: front.policy_version,
                    priority,
                    times_sampled: 0,
                },
            );
            self.order.push_back(key);
            self.limiter.on_insert();
            self.stats.inserts_total += 1;
            created += 1;
            // The next pending step needs positions from (t + 2 - stack) on.
            let keep_from = (t + 2).saturating_sub(stack);
            while stream.window_base < keep_from {
                if let Some(id) = stream.window.pop_front() {
                    self.frames.release(id);
                }
                stream.window_base += 1;
            }
        }
        created
    }

    fn abandon(&mut self, old: Stream) {
        self.stats.abandoned_steps += old.pending.len() as u64;
        for id in old.window {
            self.frames.release(id);
        }
    }

    fn remove_item(&mut self, key: u64) {
        if let Some(item) = self.items.remove(&key) {
            for &id in item.frames.iter() {
                self.frames.release(id);
            }
            let _ = self.selector.remove(key);
            self.limiter.on_delete();
            self.priority_sum -= item.priority;
            self.item_bytes -= ITEM_OVERHEAD_BYTES + 8 * item.frames.len();
        }
        while self
            .order
            .front()
            .is_some_and(|k| !self.items.contains_key(k))
        {
            self.order.pop_front();
        }
        // Keys removed out of order (sampled out) linger in `order`; compact now and then.
        if self.order.len() > 2 * self.items.len() + 1024 {
            let items = &self.items;
            self.order.retain(|k| items.contains_key(k));
        }
    }

    /// FIFO eviction down to capacity and byte budget.
    fn evict(&mut self, cfg: &Settings) {
        while self.items.len() > cfg.capacity
            || (self.bytes() as u64 > cfg.byte_budget && !self.items.is_empty())
        {
            let Some(key) = self.order.pop_front() else {
                break;
            };
            if self.items.contains_key(&key) {
                self.remove_item(key);
                self.stats.evictions_total += 1;
            }
        }
    }
}
