//! The table's one error type, [`TableError`], and the request limit it names.

use crate::selector::SelectorError;

/// Largest batch one sample request may ask for.
pub const MAX_BATCH: usize = 16_384;

/// Why a table operation (insert, sample, priority update) failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TableError {
    /// An inserted chunk's frame shape differs from the table's.
    #[error("chunk is {got_h}x{got_w} but the table stores {want_h}x{want_w} frames")]
    Shape {
        /// Frame height of the chunk, in pixels.
        got_h: u32,
        /// Frame width of the chunk, in pixels.
        got_w: u32,
        /// Frame height the table stores, in pixels.
        want_h: u32,
        /// Frame width the table stores, in pixels.
        want_w: u32,
    },
    /// An inserted chunk breaks a structural rule (no steps, per-step fields of different
    /// lengths, reset-frame or episode-end framing); carries what is wrong.
    #[error("chunk is inconsistent: {0}; build chunks with Chunk::push_step")]
    Inconsistent(&'static str),
    /// A chunk does not continue its stream where the previous one ended.
    #[error(
        "stream {stream} sent episode {episode} from step {got}, but the server expects episode \
         {want_episode} from step {want_step}; send a stream's chunks in order without gaps"
    )]
    OutOfOrder {
        /// The chunk's stream id.
        stream: u64,
        /// The chunk's episode id.
        episode: u64,
        /// The chunk's first step.
        got: u64,
        /// Episode the table expects next from the stream.
        want_episode: u64,
        /// Step the table expects next from the stream.
        want_step: u64,
    },
    /// A chunk with `first_step > 0` arrives for a stream with no open episode (it ended, or
    /// the server restarted).
    #[error(
        "stream {stream} continues episode {episode} at step {first_step}, but the server has no \
         open episode for it (it ended, or the server restarted); start a new episode at step 0"
    )]
    UnknownStream {
        /// The chunk's stream id.
        stream: u64,
        /// The chunk's episode id.
        episode: u64,
        /// The chunk's first step.
        first_step: u64,
    },
    /// A chunk would open one more episode while every open-episode slot is held by a stream
    /// whose insert stream is still connected.
    #[error(
        "all {max} open-episode slots are taken by connected actors; raise \
         replay.max_open_streams on the server or run fewer envs"
    )]
    TooManyStreams {
        /// The server's `max_open_streams`.
        max: usize,
    },
    /// A sample request asks for 0 or more than [`MAX_BATCH`] transitions; carries the size.
    #[error("batch_size {0} is out of range; ask for 1..={MAX_BATCH}")]
    BatchSize(usize),
    /// A sample request's importance-sampling exponent is negative or not finite.
    #[error("beta {0} is not a finite number >= 0")]
    Beta(f64),
    /// A priority update has a different number of keys and priorities.
    #[error("update has {keys} keys but {priorities} priorities; send one priority per key")]
    UpdateLength {
        /// Keys in the update.
        keys: usize,
        /// Priorities in the update.
        priorities: usize,
    },
    /// A priority update carries a negative or non-finite priority.
    #[error(
        "priority {value} for key {key} is not a finite number in 0..={max:e}",
        max = crate::chunk::MAX_PRIORITY
    )]
    BadPriority {
        /// Key the priority is for.
        key: u64,
        /// The priority sent.
        value: f64,
    },
    /// A priority update names a key the table never issued.
    #[error(
        "key {key} was never issued by this table (next key is {next_key}); send keys from sampled batches"
    )]
    UnknownKey {
        /// The key sent.
        key: u64,
        /// The next key the table will issue; every issued key is below it.
        next_key: u64,
    },
    /// A blocking insert or sample waited past its deadline for the rate limiter.
    #[error("waited {waited_ms} ms for the rate limiter: {reason}")]
    Timeout {
        /// How long the request waited, in milliseconds.
        waited_ms: u64,
        /// The rate limiter's explanation of why it still blocks.
        reason: String,
    },
    /// The caller cancelled a request while it waited for the rate limiter.
    #[error("the request was cancelled while waiting for the rate limiter")]
    Cancelled,
    /// The table is shutting down; waiting requests are released with this.
    #[error("the table is shutting down")]
    Closed,
    /// A table invariant is broken (a bug, e.g. the selector picked a key the table lacks).
    #[error("internal table invariant broken: {0}")]
    Internal(String),
}

impl From<SelectorError> for TableError {
    fn from(e: SelectorError) -> Self {
        TableError::Internal(e.to_string())
    }
}
