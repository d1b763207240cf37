//! What the table's lock guards ([`State`]): the items, their frames, FIFO order, the
//! selector and rate limiter, the open streams with their recent chunk records, and the
//! counters; plus the item bookkeeping every path shares (byte accounting, removal, FIFO
//! eviction). Turning chunks into items is `assembly`'s, copying and reloading all of it
//! `snapshot`'s; both build on the types here, which use neither.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use warpzone_common::batch::ObsShape;
use warpzone_common::nstep::StepEnd;
use warpzone_common::rng::Rng;

use crate::frames::FrameStore;
use crate::ids::IdMap;
use crate::rate_limiter::RateLimiter;
use crate::selector::{Selector, SelectorKind};

/// Bookkeeping bytes charged per item besides its frame ids: the item itself, its entries in
/// the item map, FIFO order and selector (map entry, slot, sum-tree leaf and parent).
pub(super) const ITEM_OVERHEAD_BYTES: usize = std::mem::size_of::<Item>() + 112;

/// Chunks remembered per stream to recognise resends: above the chunks an actor keeps
/// unacknowledged, which are the ones it may send again after a broken connection. Kept in
/// checkpoints, so a restored server recognises resends too.
pub const RECENT_CHUNKS: usize = 64;

/// Owner of chunks inserted in-process ([`Table::insert`](super::Table::insert)): a caller
/// that never detaches. Insert streams of the server are numbered from 1.
pub const LOCAL_OWNER: u64 = 0;

#[derive(Debug, Clone)]
pub(super) struct Item {
    /// Frame ids of positions t+1-stack ..= t+m: obs is the first `stack`, next obs the last.
    pub(super) frames: Box<[u64]>,
    pub(super) action: u32,
    pub(super) ret: f32,
    pub(super) discount: f32,
    pub(super) policy_version: u64,
    pub(super) priority: f64,
    pub(super) times_sampled: u32,
}

/// An open episode of one env stream.
#[derive(Debug)]
pub(super) struct Stream {
    pub(super) episode_id: u64,
    pub(super) next_step: u64,
    /// Frame ids of positions `window_base..`; position 0 is the reset frame, position p+1
    /// the frame after step p. Each id here holds one reference.
    pub(super) window: VecDeque<u64>,
    pub(super) window_base: u64,
    pub(super) pending: VecDeque<SnapshotPending>,
}

/// A chunk a stream had stored, kept to recognise an exact resend of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkRecord {
    /// The chunk's episode id.
    pub episode_id: u64,
    /// The chunk's first step.
    pub first_step: u64,
    /// Steps the chunk carried.
    pub steps: u64,
    /// [`Chunk::fingerprint`](crate::chunk::Chunk::fingerprint) of the chunk.
    pub fingerprint: u32,
}

/// A step an open stream holds back for its n-step return (in the table and in snapshots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapshotPending {
    /// The step's index in its episode.
    pub t: u64,
    /// Action index taken at the step.
    pub action: u32,
    /// Reward received for the step.
    pub reward: f32,
    /// Whether and how the episode ended at the step.
    pub end: StepEnd,
    /// Policy version the action was taken with.
    pub policy_version: u64,
    /// The actor's initial priority for the transition starting at the step, if any.
    pub priority: Option<f32>,
}

/// Which insert stream sent a stream id's last chunk, and since when no insert stream has
/// been sending it (see [`Table::detach`](super::Table::detach)).
#[derive(Debug, Clone, Copy)]
pub(super) struct Attachment {
    pub(super) owner: u64,
    pub(super) detached_at: Option<Instant>,
}

#[derive(Debug, Default)]
pub(super) struct Stats {
    pub(super) inserts_total: u64,
    pub(super) samples_total: u64,
    pub(super) evictions_total: u64,
    pub(super) abandoned_steps: u64,
    pub(super) expired_streams: u64,
    pub(super) sample_longest_hold: u64,
    pub(super) duplicate_chunks: u64,
    pub(super) insert_blocked: Duration,
    pub(super) sample_blocked: Duration,
    pub(super) restored_items: u64,
    pub(super) restored_streams: u64,
    pub(super) checkpoints_total: u64,
    pub(super) inserts_waiting: u64,
    pub(super) samples_waiting: u64,
}

#[derive(Debug)]
pub(super) struct State {
    pub(super) items: IdMap<Item>,
    /// Keys in insertion order, possibly holding keys already removed (skipped lazily).
    pub(super) order: VecDeque<u64>,
    pub(super) selector: Selector,
    pub(super) limiter: RateLimiter,
    pub(super) frames: FrameStore,
    pub(super) streams: HashMap<u64, Stream>,
    /// The last [`RECENT_CHUNKS`] chunks stored per stream, open episode or not.
    pub(super) recent: HashMap<u64, VecDeque<ChunkRecord>>,
    /// Who sends each stream id in `streams` or `recent`, and whether anyone still does.
    pub(super) attached: HashMap<u64, Attachment>,
    pub(super) next_key: u64,
    pub(super) rng: Rng,
    pub(super) max_priority: f64,
    pub(super) priority_sum: f64,
    pub(super) item_bytes: usize,
    pub(super) stats: Stats,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Settings {
    pub(super) capacity: usize,
    pub(super) byte_budget: u64,
    pub(super) shape: ObsShape,
    pub(super) n_step: usize,
    pub(super) gamma: f64,
    pub(super) max_times_sampled: u32,
    pub(super) selector: SelectorKind,
    pub(super) max_open_streams: usize,
}

impl State {
    pub(super) fn bytes(&self) -> usize {
        self.frames.bytes() + self.item_bytes
    }

    pub(super) fn remove_item(&mut self, key: u64) {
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
    pub(super) fn evict(&mut self, cfg: &Settings) {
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
