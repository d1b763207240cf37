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
//!
//! The parts, each using only those above it (nothing here points back up):
//! - `error`: [`TableError`] and [`MAX_BATCH`];
//! - `info`: what operations report ([`InsertAck`], [`UpdateOutcome`], [`TableInfo`]);
//! - `state`: what the lock guards, and the item bookkeeping and FIFO eviction;
//! - `assembly`: chunks into open streams, streams into n-step items, resends recognised;
//! - `lifetime`: which insert stream sends each stream id, detaching and expiring them,
//!   and the caps on open episodes and chunk records;
//! - `ops`: [`Table`] itself: the lock, the rate limiter's waits, insert, sample, update,
//!   info;
//! - `snapshot`: [`Snapshot`] and its parts, [`Table::snapshot`] and [`Table::restore`].

mod assembly;
mod error;
mod info;
mod lifetime;
mod ops;
mod snapshot;
mod state;

pub use error::{MAX_BATCH, TableError};
pub use info::{InsertAck, TableInfo, UpdateOutcome, realised_ratio};
pub use ops::Table;
pub use snapshot::{RestoreReport, Snapshot, SnapshotItem, SnapshotRecent, SnapshotStream};
pub use state::{ChunkRecord, LOCAL_OWNER, RECENT_CHUNKS, SnapshotPending};
