//! The optional `episodes_log` file both kinds of actor append finished episodes to.

use std::io::Write;

use crate::error::ActorError;
use crate::stats::EpisodeRecord;

/// The optional `episodes_log` file: one JSON line per finished episode.
pub(crate) struct EpisodeLog(Option<(std::path::PathBuf, std::io::BufWriter<std::fs::File>)>);

impl EpisodeLog {
    /// Opens (appends to) `cfg.episodes_log`, or nothing when it is unset.
    pub(crate) fn open(cfg: &crate::config::ActorConfig) -> Result<Self, ActorError> {
        let Some(p) = &cfg.episodes_log else {
            return Ok(Self(None));
        };
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .map_err(|source| ActorError::EpisodeLog {
                path: p.clone(),
                source,
            })?;
        Ok(Self(Some((p.clone(), std::io::BufWriter::new(f)))))
    }

    /// Appends `rec` as a line and flushes it (the evaluator tails this file).
    pub(crate) fn write(&mut self, rec: &EpisodeRecord) -> Result<(), ActorError> {
        let Some((path, f)) = self.0.as_mut() else {
            return Ok(());
        };
        serde_json::to_writer(&mut *f, rec)
            .map_err(std::io::Error::from)
            .and_then(|_| {
                f.write_all(b"\n")?;
                f.flush()
            })
            .map_err(|source| ActorError::EpisodeLog {
                path: path.clone(),
                source,
            })
    }
}
