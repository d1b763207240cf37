//! `run.json` in each run directory: who started the run, from which build, with which
//! command line, one entry per start (the first, then each `--resume`). A run found months
//! later can then be traced to its code; `--resume` also checks a `--preset` against it.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The commit the binary was built from (the build script's `git rev-parse HEAD`;
/// "unknown" outside a git checkout, as in the container images).
pub const GIT_COMMIT: &str = env!("WARPZONE_GIT_COMMIT");

/// One start of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Start {
    /// The binary's version and commit.
    pub version: String,
    pub git_commit: String,
    /// The whole command line, program first.
    pub command_line: Vec<String>,
    /// The preset named at the first start (`--preset` or WARPZONE_PRESET), if any.
    pub preset: Option<String>,
    pub resumed: bool,
    pub started_unix_ms: u64,
}

impl Start {
    /// This process's start.
    pub fn now(preset: Option<&str>, resumed: bool) -> Self {
        Start {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            git_commit: GIT_COMMIT.to_owned(),
            command_line: std::env::args().collect(),
            preset: preset.map(str::to_owned),
            resumed,
            started_unix_ms: warpzone_common::time::unix_ms().max(0) as u64,
        }
    }
}

/// What run.json holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    pub starts: Vec<Start>,
}

impl RunRecord {
    /// The record in `dir`; empty when the run has none (runs made before run.json).
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("run.json");
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).with_context(|| {
                format!(
                    "{} is not a warpzone run record: fix or delete it",
                    path.display()
                )
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }

    /// Appends `start` and writes the record atomically.
    pub fn append(dir: &Path, start: Start) -> Result<()> {
        let mut r = Self::read(dir)?;
        r.starts.push(start);
        let path = dir.join("run.json");
        let tmp = dir.join("run.json.tmp");
        let text = serde_json::to_vec_pretty(&r).context("cannot serialise run.json")?;
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))
    }

    /// The preset the run was first started with.
    pub fn preset(&self) -> Option<&str> {
        self.starts.first().and_then(|s| s.preset.as_deref())
    }
}

/// A resumed run keeps its own config.toml: configuration flags would silently not apply,
/// so they are refused. A `--preset` (perhaps from WARPZONE_PRESET) passes only when it is
/// the one the run was started with.
pub fn check_resume_flags(
    dir: &Path,
    preset: Option<&str>,
    config: Option<&Path>,
    set: &[String],
) -> Result<()> {
    let fix = "a resumed run keeps the config.toml in its directory: drop the flag, edit that file, or start a new run";
    if let Some(c) = config {
        bail!(
            "--resume {} does not take --config {}: {fix}",
            dir.display(),
            c.display()
        );
    }
    if let Some(s) = set.first() {
        bail!("--resume {} does not take --set {s}: {fix}", dir.display());
    }
    if let Some(p) = preset {
        let record = RunRecord::read(dir)?;
        if record.preset() != Some(p) {
            let was = record.preset().map_or_else(
                || "no recorded preset".to_owned(),
                |w| format!("preset {w}"),
            );
            bail!(
                "--resume {} was started with {was}, not --preset {p} (is WARPZONE_PRESET set?): {fix}",
                dir.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_start_is_appended_with_the_build_and_the_command_line() {
        let dir = tempfile::tempdir().unwrap();
        RunRecord::append(dir.path(), Start::now(Some("smoke"), false)).unwrap();
        RunRecord::append(dir.path(), Start::now(None, true)).unwrap();
        let r = RunRecord::read(dir.path()).unwrap();
        assert_eq!(r.starts.len(), 2);
        assert_eq!(r.preset(), Some("smoke"));
        assert!(!r.starts[0].resumed && r.starts[1].resumed);
        assert!(!r.starts[0].command_line.is_empty());
        assert!(!r.starts[0].git_commit.is_empty());
    }

    #[test]
    fn resume_refuses_flags_that_would_not_apply() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        RunRecord::append(d, Start::now(Some("smoke"), false)).unwrap();
        check_resume_flags(d, None, None, &[]).unwrap();
        check_resume_flags(d, Some("smoke"), None, &[]).unwrap();
        let e = check_resume_flags(d, Some("tiles-1-1"), None, &[]).unwrap_err();
        assert!(e.to_string().contains("started with preset smoke"), "{e}");
        let e = check_resume_flags(d, None, None, &["run.minutes=3".into()]).unwrap_err();
        assert!(e.to_string().contains("--set run.minutes=3"), "{e}");
        let e = check_resume_flags(d, None, Some(Path::new("x.toml")), &[]).unwrap_err();
        assert!(e.to_string().contains("--config x.toml"), "{e}");
        // A run from before run.json: no preset can be checked, so none is accepted.
        let old = tempfile::tempdir().unwrap();
        let e = check_resume_flags(old.path(), Some("smoke"), None, &[]).unwrap_err();
        assert!(e.to_string().contains("no recorded preset"), "{e}");
    }

    #[test]
    fn a_damaged_record_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("run.json"), "{not json").unwrap();
        let e = RunRecord::read(dir.path()).unwrap_err();
        assert!(format!("{e:#}").contains("run.json"), "{e:#}");
    }
}
