//! Snapshot and restore: [`Snapshot`] and its parts, what [`Table::snapshot`] copies out of a
//! live table (a few milliseconds of lock at a time, consistent with its open streams) and
//! how [`Table::restore`] loads one into an empty table, checking what it takes in. The
//! file format is `checkpoint`'s.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use bytes::Bytes;
use warpzone_common::batch::ObsShape;

use super::error::TableError;
use super::ops::Table;
use super::state::{
    Attachment, ChunkRecord, ITEM_OVERHEAD_BYTES, Item, LOCAL_OWNER, RECENT_CHUNKS, Settings,
    SnapshotPending, State, Stream,
};
use crate::rate_limiter::RateLimiterCounts;

/// How long a snapshot holds the table's lock at once before letting inserts and samples in.
const SNAPSHOT_HOLD: Duration = Duration::from_millis(2);

/// A table's contents, collected for a checkpoint or read back from one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// Shape of a stacked observation; `None` for a snapshot of a table that never stored one.
    pub shape: Option<ObsShape>,
    /// The key the table issues next.
    pub next_key: u64,
    /// The rate limiter's counters.
    pub counts: RateLimiterCounts,
    /// Largest priority seen, the default for items inserted without one.
    pub max_priority: f64,
    /// Every frame an item or an open stream's window refers to.
    pub frames: Vec<(u64, Bytes)>,
    /// Every stored item.
    pub items: Vec<SnapshotItem>,
    /// Open episodes, by stream id.
    pub streams: Vec<SnapshotStream>,
    /// The chunks each stream stored last (open episode or not), to recognise resends.
    pub recent: Vec<SnapshotRecent>,
}

/// An open episode of one stream, as a snapshot holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotStream {
    /// The stream's id.
    pub stream_id: u64,
    /// The open episode's id.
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

/// The last chunks one stream stored, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotRecent {
    /// The stream's id.
    pub stream_id: u64,
    /// The stream's last chunks (at most `RECENT_CHUNKS`), oldest first.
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
            let max = crate::chunk::MAX_PRIORITY;
            if !(p.reward.is_finite() && p.reward.abs() <= crate::chunk::MAX_ABS_REWARD)
                || p.priority
                    .is_some_and(|v| !(v.is_finite() && v >= 0.0 && f64::from(v) <= max))
            {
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

/// One stored item (an n-step transition), as a snapshot holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotItem {
    /// The item's key.
    pub key: u64,
    /// Frame ids of positions `t + 1 - stack ..= t + m`: obs is the first `stack`, next obs the
    /// last `stack`.
    pub frames: Vec<u64>,
    /// Action index taken at step `t`.
    pub action: u32,
    /// n-step discounted return.
    pub ret: f32,
    /// gamma^m for bootstrapping from next obs; 0 when the episode terminated.
    pub discount: f32,
    /// Policy version the action was taken with.
    pub policy_version: u64,
    /// Current priority (before the selector's exponent).
    pub priority: f64,
    /// How often the item has been sampled.
    pub times_sampled: u32,
}

/// What restoring a snapshot put back into the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestoreReport {
    /// Items restored (after eviction down to capacity and byte budget).
    pub items: u64,
    /// Frames the snapshot carried.
    pub frames: u64,
    /// Frames left out because they do not decode to one frame of the table's shape.
    pub bad_frames: u64,
    /// Items dropped because they referenced frames the snapshot lacks or did not fit.
    pub skipped: u64,
    /// Open streams restored: their next chunks continue them.
    pub streams: u64,
    /// Streams dropped because they were inconsistent or referenced frames the snapshot
    /// lacks (their continuations are then refused as unknown, so actors restart them).
    pub skipped_streams: u64,
}

impl Table {
    /// Collects the table's items and their frames, holding the lock for at most `slice`
    /// items or about `SNAPSHOT_HOLD` (2 ms) at a time so inserts and samples go on in between.
    /// Items are those with keys below the next key at the start; ones removed meanwhile are
    /// left out.
    ///
    /// Open streams, their window frames and the recent chunk records are copied at that same
    /// start, under the one lock hold that reads the next key (per stream a few ids, `Bytes`
    /// handles and up to [`RECENT_CHUNKS`] records). That makes the snapshot consistent: a step
    /// pending in a stream at the start became, if at all, an item with a key at or above the
    /// snapshot's next key, which is left out, so after a restore every acknowledged step is
    /// either an item or pending again, never both and never neither.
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
        // A frame that would not decompress to one frame of the table's shape is left out,
        // and so is every item and stream that needs it: served, it would fail the
        // learner's batch decoding.
        let frame_len = self.settings.shape.height * self.settings.shape.width;
        let mut bad_frames = 0u64;
        for (id, data) in snap.frames {
            if crate::frames::validate(&data, frame_len).is_ok() {
                s.frames.insert_with_id(id, data);
            } else {
                bad_frames += 1;
            }
        }
        if bad_frames > 0 {
            tracing::warn!(
                bad_frames,
                "checkpoint frames do not decode to {frame_len} bytes; left out with what uses them"
            );
        }
        let (restored, skipped, max_key) = s.restore_items(snap.items, &self.settings);
        let (streams, skipped_streams) = s.restore_streams(snap.streams, &self.settings);
        s.restore_recent(snap.recent);
        // No insert stream sends them yet: each waits for its actor like after a broken
        // connection, and expires if none comes back.
        let now = Instant::now();
        let ids: Vec<u64> = s.streams.keys().chain(s.recent.keys()).copied().collect();
        for id in ids {
            s.attached.insert(
                id,
                Attachment {
                    owner: LOCAL_OWNER,
                    detached_at: Some(now),
                },
            );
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
            bad_frames,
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

    /// Loads the well-formed items, each referencing its frames (already loaded), oldest
    /// first; returns how many were restored and skipped, and the largest key restored.
    fn restore_items(
        &mut self,
        mut items: Vec<SnapshotItem>,
        cfg: &Settings,
    ) -> (u64, u64, Option<u64>) {
        items.sort_unstable_by_key(|i| i.key);
        items.dedup_by_key(|i| i.key);
        let mut restored = 0u64;
        let mut skipped = 0u64;
        let stack = cfg.shape.stack;
        let mut max_key = None;
        for it in items {
            let well_formed = it.frames.len() > stack
                && it.frames.len() <= stack + cfg.n_step.max(64)
                && it.frames.iter().all(|&id| self.frames.contains(id))
                && it.priority.is_finite()
                && (0.0..=crate::chunk::MAX_PRIORITY).contains(&it.priority)
                && it.ret.is_finite()
                && it.discount.is_finite();
            if !well_formed || self.selector.insert(it.key, it.priority).is_err() {
                skipped += 1;
                continue;
            }
            for &id in &it.frames {
                self.frames.retain(id);
            }
            self.item_bytes += ITEM_OVERHEAD_BYTES + 8 * it.frames.len();
            self.priority_sum += it.priority;
            self.order.push_back(it.key);
            max_key = Some(it.key);
            self.items.insert(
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
        (restored, skipped, max_key)
    }

    /// Reopens the consistent streams whose frames are all loaded, each window id holding one
    /// frame reference, up to the open-stream cap; returns how many were restored and
    /// skipped.
    fn restore_streams(&mut self, snap: Vec<SnapshotStream>, cfg: &Settings) -> (u64, u64) {
        let mut streams = 0u64;
        let mut skipped_streams = 0u64;
        for st in snap {
            let ok = self.streams.len() < cfg.max_open_streams
                && st.check(cfg.shape.stack).is_ok()
                && !self.streams.contains_key(&st.stream_id)
                && st.window.iter().all(|&id| self.frames.contains(id));
            if !ok {
                tracing::warn!(
                    stream = st.stream_id,
                    "checkpoint stream is inconsistent or over replay.max_open_streams; not restored"
                );
                skipped_streams += 1;
                continue;
            }
            for &id in &st.window {
                self.frames.retain(id);
            }
            self.streams.insert(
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
        (streams, skipped_streams)
    }

    /// Keeps each stream's last [`RECENT_CHUNKS`] non-empty chunk records.
    fn restore_recent(&mut self, recent: Vec<SnapshotRecent>) {
        for r in recent {
            let keep = r.chunks.len().saturating_sub(RECENT_CHUNKS);
            let records: VecDeque<ChunkRecord> = r
                .chunks
                .into_iter()
                .skip(keep)
                .filter(|c| c.steps > 0)
                .collect();
            if !records.is_empty() {
                self.recent.insert(r.stream_id, records);
            }
        }
    }
}
