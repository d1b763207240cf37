//! The table's one error type, [`TableError`], and the request limit it names.

use crate::selector::SelectorError;

/// Largest batch one sample request may ask for.
pub const MAX_BATCH: usize = 16_384;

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
