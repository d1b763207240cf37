//! Prioritised replay (filled by the replay-server issue).
