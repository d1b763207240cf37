//! Stream assembly: how a chunk joins its env stream's open episode and how the stream's
//! pending steps become items once their n-step returns are determined (see the `table`
//! docs for where n-step is computed and why), and recognising exact resends of recently
//! stored chunks. The per-stream state itself ([`Stream`], [`ChunkRecord`]) is declared in
//! `state`, since the table's [`State`] holds it.

use std::collections::VecDeque;

use warpzone_common::nstep::{StepEnd, n_step_return};

use super::error::TableError;
use super::info::InsertAck;
use super::state::{
    ChunkRecord, ITEM_OVERHEAD_BYTES, Item, RECENT_CHUNKS, Settings, SnapshotPending, State, Stream,
};
use crate::chunk::Chunk;

impl State {
    /// The ack of an exact resend of a recently stored chunk, counted; `None` for any other
    /// chunk (one claiming stored steps with other content goes on to the ordering checks).
    pub(super) fn duplicate(&mut self, chunk: &Chunk, fingerprint: u32) -> Option<InsertAck> {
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

    /// Stores a chunk `owner` sent into its stream (see `lifetime` for what `owner` is for).
    pub(super) fn apply_chunk(
        &mut self,
        chunk: Chunk,
        fingerprint: u32,
        owner: u64,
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
            self.start_episode(&chunk, cfg)?
        } else {
            self.continue_episode(&chunk)?
        };
        self.append_steps(&mut stream, &chunk);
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
        self.attach(sid, owner);
        if chunk.ends_episode() {
            for id in stream.window.drain(..) {
                self.frames.release(id);
            }
        } else {
            self.streams.insert(sid, stream);
        }
        self.prune_records(cfg);
        self.evict(cfg);
        Ok(ack)
    }

    /// The new stream a chunk at step 0 opens, its reset frame stored; an episode the stream
    /// still had open is abandoned. Refused when every open-episode slot is taken.
    fn start_episode(&mut self, chunk: &Chunk, cfg: &Settings) -> Result<Stream, TableError> {
        let reset = chunk.reset_frame.clone().ok_or(TableError::Inconsistent(
            "first_step 0 without a reset frame",
        ))?;
        self.admit_stream(chunk.stream_id, cfg)?;
        if let Some(old) = self.streams.remove(&chunk.stream_id) {
            self.abandon(old);
        }
        // A restarted episode id makes the records of its earlier start stale.
        if let Some(r) = self.recent.get_mut(&chunk.stream_id) {
            r.retain(|c| c.episode_id != chunk.episode_id);
        }
        let id = self.frames.push(reset);
        Ok(Stream {
            episode_id: chunk.episode_id,
            next_step: 0,
            window: VecDeque::from([id]),
            window_base: 0,
            pending: VecDeque::new(),
        })
    }

    /// The open stream a later chunk continues, taken out of the table; refused (and the
    /// stream left as it was) unless the chunk starts exactly where the stream is.
    fn continue_episode(&mut self, chunk: &Chunk) -> Result<Stream, TableError> {
        let sid = chunk.stream_id;
        match self.streams.remove(&sid) {
            Some(s) if s.episode_id == chunk.episode_id && s.next_step == chunk.first_step => Ok(s),
            Some(s) => {
                let e = TableError::OutOfOrder {
                    stream: sid,
                    episode: chunk.episode_id,
                    got: chunk.first_step,
                    want_episode: s.episode_id,
                    want_step: s.next_step,
                };
                self.streams.insert(sid, s);
                Err(e)
            }
            None => Err(TableError::UnknownStream {
                stream: sid,
                episode: chunk.episode_id,
                first_step: chunk.first_step,
            }),
        }
    }

    /// Stores the chunk's frames into the stream's window and holds its steps back as
    /// pending.
    fn append_steps(&mut self, stream: &mut Stream, chunk: &Chunk) {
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
            let ids = stack_ids(stream, t, stack, ns.steps);
            if ids.len() != stack as usize + ns.steps {
                self.stats.abandoned_steps += 1;
                continue;
            }
            self.push_item(front, ns.ret as f32, ns.discount as f32, ids);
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

    /// Stores one transition of `step` as a new item with the next key, its frames
    /// referenced; a step sent without a priority gets the largest seen so far.
    fn push_item(&mut self, step: SnapshotPending, ret: f32, discount: f32, ids: Vec<u64>) {
        for &id in &ids {
            self.frames.retain(id);
        }
        let priority = step.priority.map_or(self.max_priority, f64::from);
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
                action: step.action,
                ret,
                discount,
                policy_version: step.policy_version,
                priority,
                times_sampled: 0,
            },
        );
        self.order.push_back(key);
        self.limiter.on_insert();
        self.stats.inserts_total += 1;
    }

    pub(super) fn abandon(&mut self, old: Stream) {
        self.stats.abandoned_steps += old.pending.len() as u64;
        for id in old.window {
            self.frames.release(id);
        }
    }
}

/// Frame ids of positions `t + 1 - stack ..= t + steps` from the stream's window (obs at t,
/// next obs at t + steps); shorter if the window misses a position.
fn stack_ids(stream: &Stream, t: u64, stack: u64, steps: usize) -> Vec<u64> {
    let mut ids = Vec::with_capacity(stack as usize + steps);
    for k in 0..stack + steps as u64 {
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
    ids
}
