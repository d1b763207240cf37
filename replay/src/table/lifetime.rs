//! How long a stream id's state lives: which insert stream (an RPC, one per actor
//! connection) sends each stream id, what happens when that insert stream ends, and the caps
//! that bound what any number of clients can make the table hold for open episodes.
//!
//! An open episode holds its last frames and pending steps, and those frames count toward
//! the byte budget like every other; nothing evicts them. So open episodes are capped
//! ([`Settings::max_open_streams`], sized by the config against the budget), and an
//! episode whose insert stream ended is *detached*: kept for a while, since an actor whose
//! connection broke reconnects and continues it, then expired by
//! [`Table::expire_detached`](super::Table::expire_detached) (the server calls it
//! periodically). When every slot is taken,
//! the longest-detached episode makes room for a new one; if none is detached, the new one
//! is refused ([`TableError::TooManyStreams`]). The chunk records that recognise resends
//! are kept per stream id too, and pruned (finished episodes first, the longest detached
//! first) beyond twice the cap. Items already stored are never touched by any of this.
//!
//! Time comes from the caller (`now`, `before`), so all of it is testable without waiting.

use std::time::Instant;

use super::error::TableError;
use super::state::{Attachment, Settings, State};

impl State {
    /// Makes room for a stream id to open an episode: free when it has one open already or
    /// a slot is free; otherwise the longest-detached open episode is expired.
    pub(super) fn admit_stream(&mut self, sid: u64, cfg: &Settings) -> Result<(), TableError> {
        if self.streams.contains_key(&sid) || self.streams.len() < cfg.max_open_streams {
            return Ok(());
        }
        let victim = self
            .streams
            .keys()
            .filter_map(|id| {
                let since = self.attached.get(id)?.detached_at?;
                Some((since, *id))
            })
            .min();
        match victim {
            Some((_, id)) => {
                self.expire(id);
                Ok(())
            }
            None => Err(TableError::TooManyStreams {
                max: cfg.max_open_streams,
            }),
        }
    }

    /// Records that `owner` sent the stream id's latest chunk.
    pub(super) fn attach(&mut self, sid: u64, owner: u64) {
        self.attached.insert(
            sid,
            Attachment {
                owner,
                detached_at: None,
            },
        );
    }

    /// Drops chunk records of stream ids without an open episode once more than twice the
    /// open-stream cap are known: detached ones first, the longest detached first.
    pub(super) fn prune_records(&mut self, cfg: &Settings) {
        let cap = cfg.max_open_streams.saturating_mul(2);
        if self.recent.len() <= cap {
            return;
        }
        // Prune to 1.5x the cap, so the scan below runs once per many chunks, not per chunk.
        let target = cfg.max_open_streams.saturating_mul(3) / 2;
        let mut closed: Vec<(bool, Option<Instant>, u64)> = self
            .recent
            .keys()
            .filter(|id| !self.streams.contains_key(id))
            .map(|&id| {
                let since = self.attached.get(&id).and_then(|a| a.detached_at);
                (since.is_none(), since, id)
            })
            .collect();
        closed.sort_unstable();
        let excess = self.recent.len().saturating_sub(target);
        for &(_, _, id) in closed.iter().take(excess) {
            self.recent.remove(&id);
            self.attached.remove(&id);
        }
    }

    /// Forgets everything about a stream id: its open episode (its pending steps counted as
    /// abandoned, its frames released) and its chunk records.
    fn expire(&mut self, sid: u64) {
        if let Some(stream) = self.streams.remove(&sid) {
            self.abandon(stream);
            self.stats.expired_streams += 1;
        }
        self.recent.remove(&sid);
        self.attached.remove(&sid);
    }
}

impl State {
    /// Marks the stream ids `owner` sent as detached at `now`; an id another insert stream
    /// has sent since (the actor reconnected) is left alone.
    pub(super) fn detach(&mut self, owner: u64, streams: &[u64], now: Instant) {
        for sid in streams {
            if let Some(a) = self.attached.get_mut(sid)
                && a.owner == owner
                && a.detached_at.is_none()
            {
                a.detached_at = Some(now);
            }
        }
    }

    /// Expires every stream id detached at or before `before`; returns how many open
    /// episodes that abandoned.
    pub(super) fn expire_detached(&mut self, before: Instant) -> u64 {
        let stale: Vec<u64> = self
            .attached
            .iter()
            .filter(|(_, a)| a.detached_at.is_some_and(|t| t <= before))
            .map(|(&id, _)| id)
            .collect();
        let open_before = self.stats.expired_streams;
        for id in stale {
            self.expire(id);
        }
        self.stats.expired_streams - open_before
    }
}
