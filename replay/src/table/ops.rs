//! The table core: [`Table`], its lock and condvars, the rate limiter's waits, and the
//! operations callers use: insert (with the lock-free fast path), sample, priority updates
//! and info. What the lock guards is `state`'s; how a stored chunk becomes items is
//! `assembly`'s.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use warpzone_common::batch::ObsShape;
use warpzone_common::rng::Rng;

use super::error::{MAX_BATCH, TableError};
use super::info::{InsertAck, TableInfo, UpdateOutcome};
use super::state::{LOCAL_OWNER, Settings, State, Stats};
use crate::batch::CompressedBatch;
use crate::chunk::Chunk;
use crate::config::ReplayConfig;
use crate::frames::FrameStore;
use crate::ids::IdMap;
use crate::rate_limiter::RateLimiter;
use crate::selector::{Selector, SelectorKind};

/// The replay table: items, their frames, the selector and the rate limiter behind one
/// lock, with condition variables for inserts and samples that wait on the limiter.
#[derive(Debug)]
pub struct Table {
    pub(super) settings: Settings,
    state: Mutex<State>,
    insert_cv: Condvar,
    sample_cv: Condvar,
    closed: AtomicBool,
    /// Packed frame bytes per transition of the last sampled batch: sizes the next batch's
    /// buffer so it is allocated once.
    packed_per_transition: AtomicUsize,
}

/// Transitions one sample takes per hold of the table lock. A batch of `MAX_BATCH` copies
/// tens of megabytes of frames; held for all of it, the lock would stall every insert and
/// every other learner for that long. Each transition is picked and copied whole under the
/// lock, so a batch is still made of consistent items.
const SAMPLE_SLICE: usize = 1024;

enum Waiter {
    Insert,
    Sample,
}

impl Table {
    /// An empty table with `config`'s settings (the config is assumed validated).
    pub fn new(config: &ReplayConfig) -> Self {
        let settings = Settings {
            capacity: config.capacity,
            byte_budget: config.byte_budget,
            shape: config.obs,
            n_step: config.n_step.max(1) as usize,
            gamma: config.gamma,
            max_times_sampled: config.max_times_sampled,
            selector: config.selector,
            max_open_streams: config.max_open_streams,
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
            attached: HashMap::new(),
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

    /// Shape of the stacked observations the table stores.
    pub fn shape(&self) -> ObsShape {
        self.settings.shape
    }

    /// How samples pick items.
    pub fn selector_kind(&self) -> SelectorKind {
        self.settings.selector
    }

    /// n of the n-step returns (at least 1) and their discount.
    pub fn n_step_gamma(&self) -> (usize, f64) {
        (self.settings.n_step, self.settings.gamma)
    }

    pub(super) fn lock(&self) -> MutexGuard<'_, State> {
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

    /// Whether [`Table::close`] was called.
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
    /// An exact resend of a chunk the stream stored among its last
    /// [`RECENT_CHUNKS`](crate::table::RECENT_CHUNKS) (same stream, episode, steps and
    /// content) is acknowledged again without storing anything and without waiting on the rate
    /// limiter, so an actor may resend what was in flight when a connection broke.
    pub fn insert(&self, chunk: Chunk, cancel: &AtomicBool) -> Result<InsertAck, TableError> {
        self.insert_from(chunk, LOCAL_OWNER, cancel)
    }

    /// [`Table::insert`] of a chunk that insert stream `owner` sent, so that the stream's
    /// open episode is detached when `owner` ends ([`Table::detach`]).
    pub fn insert_from(
        &self,
        chunk: Chunk,
        owner: u64,
        cancel: &AtomicBool,
    ) -> Result<InsertAck, TableError> {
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
        self.store(g, chunk, fingerprint, owner)
    }

    /// [`Table::insert`] if it needs no waiting: with the lock free and the rate limiter
    /// letting inserts through, stores the chunk; otherwise hands it back untouched
    /// (`Ok(Err(chunk))`) for a blocking [`Table::insert`].
    ///
    /// The server calls this on its async threads first: most inserts then skip the handoff
    /// to a blocking thread and back, two context switches per chunk.
    pub fn try_insert(&self, chunk: Chunk) -> Result<Result<InsertAck, Chunk>, TableError> {
        self.try_insert_from(chunk, LOCAL_OWNER)
    }

    /// [`Table::try_insert`] of a chunk that insert stream `owner` sent (see
    /// [`Table::insert_from`]).
    pub fn try_insert_from(
        &self,
        chunk: Chunk,
        owner: u64,
    ) -> Result<Result<InsertAck, Chunk>, TableError> {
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
        self.store(g, chunk, fingerprint, owner).map(Ok)
    }

    /// Stores an admitted chunk, then wakes samplers if it made items.
    fn store(
        &self,
        mut g: MutexGuard<'_, State>,
        chunk: Chunk,
        fingerprint: u32,
        owner: u64,
    ) -> Result<InsertAck, TableError> {
        let ack = g.apply_chunk(chunk, fingerprint, owner, &self.settings)?;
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
        let mut in_hold = 0u64;
        for i in 0..batch_size {
            if i > 0 && i % SAMPLE_SLICE == 0 {
                // Let waiting inserts and other samplers in between slices of a big batch.
                g.stats.sample_longest_hold = g.stats.sample_longest_hold.max(in_hold);
                in_hold = 0;
                drop(g);
                // std's mutex lets the thread that released it take it straight back;
                // yielding first gives a waiting insert its turn.
                std::thread::yield_now();
                g = self.lock();
            }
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
            in_hold += 1;
            if done {
                s.remove_item(pick.key);
            }
        }
        g.stats.sample_longest_hold = g.stats.sample_longest_hold.max(in_hold);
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
            if !(value.is_finite() && (0.0..=crate::chunk::MAX_PRIORITY).contains(&value)) {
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

    /// The table's counters and gauges right now.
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
            expired_streams: g.stats.expired_streams,
            sample_longest_hold: g.stats.sample_longest_hold,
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

    /// Marks the stream ids insert stream `owner` sent as detached at `now`: that insert
    /// stream ended. Their open episodes wait for the actor to reconnect and continue them
    /// until [`Table::expire_detached`] drops them; an id another insert stream has sent
    /// since is left alone.
    pub fn detach(&self, owner: u64, streams: &[u64], now: Instant) {
        self.lock().detach(owner, streams, now);
    }

    /// Expires every stream id detached at or before `before`: its open episode is
    /// abandoned (frames released, pending steps counted in `abandoned_steps`) and its chunk
    /// records dropped. Stored items are not touched. Returns the open episodes expired.
    pub fn expire_detached(&self, before: Instant) -> u64 {
        self.lock().expire_detached(before)
    }

    /// Counts one checkpoint written (for [`TableInfo::checkpoints_total`]).
    pub fn note_checkpoint(&self) {
        self.lock().stats.checkpoints_total += 1;
    }
}
