//! The final selection of a continuous evaluation: the versions it screened best are kept on
//! disk as candidates while training runs ([`Candidates`]); after training each replays
//! [`Selection::episodes`](super::config::Selection) episodes under exploration noise that
//! no screening or final evaluation draws, and the best mean is exported ([`select`]).
//!
//! Why: a screening evaluation scores a version on 20 episodes, and the best of hundreds of
//! such scores is mostly luck. The version it picks is better than most, but its score says
//! little about how good; a second, independent sample of the few best says more.
//!
//! Files, in the evaluator's report folder: `candidates/vNNNNNN.safetensors` and
//! `candidates.json` (kept up to date during training), `selection.json` and
//! `selected.safetensors` (written by the selection). Blocking code, no tokio.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use warpzone_emu::Rom;

use super::EvalError;
use super::config::EvalConfig;
use super::play::play;
use super::report::{EvalReport, MeanStd, summarise, write_file};

/// The candidates' weights, one file per version.
pub const CANDIDATES_DIR: &str = "candidates";
/// The candidates and their screening scores.
pub const CANDIDATES_FILE: &str = "candidates.json";
/// The selection's scores and choice.
pub const SELECTION_FILE: &str = "selection.json";
/// The chosen version's weights.
pub const SELECTED_FILE: &str = "selected.safetensors";

/// A version kept for the selection, with its screening score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Weights version.
    pub version: u64,
    /// Agent steps the learner had seen when it published the version.
    pub agent_steps: u64,
    /// Screening: episodes that reached the flag, in [0, 1].
    pub win_rate: f64,
    /// Screening: mean episode return.
    pub reward_mean: f64,
    /// Screening: mean furthest x position.
    pub max_x_mean: f64,
    /// Its weights, relative to the report folder.
    pub file: String,
}

impl Candidate {
    /// Flags first (the point is to clear the stage), then return; as the best version is
    /// chosen.
    fn rank(&self, other: &Candidate) -> Ordering {
        by_flags_then_return(
            (other.win_rate, other.reward_mean),
            (self.win_rate, self.reward_mean),
        )
    }
}

/// The one order of scores, (win rate, mean return), for screening and selection alike.
fn by_flags_then_return(a: (f64, f64), b: (f64, f64)) -> Ordering {
    a.partial_cmp(&b).unwrap_or(Ordering::Equal)
}

/// A version's screening score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screening {
    /// Episodes that reached the flag, in [0, 1].
    pub win_rate: f64,
    /// Mean episode return.
    pub reward_mean: f64,
    /// Mean furthest x position.
    pub max_x_mean: f64,
}

impl From<&EvalReport> for Screening {
    fn from(r: &EvalReport) -> Self {
        Screening {
            win_rate: r.win_rate,
            reward_mean: r.reward.mean,
            max_x_mean: r.max_x.mean,
        }
    }
}

/// The best-screened versions of a continuous evaluation, kept on disk as they are found,
/// so a stopped or crashed evaluator leaves them behind and a restarted one goes on with
/// them.
pub struct Candidates {
    out: PathBuf,
    keep: usize,
    list: Vec<Candidate>,
}

impl Candidates {
    /// The candidates in `out` so far (none when there is no `candidates.json`).
    pub fn open(out: &Path, keep: usize) -> Result<Self, EvalError> {
        Ok(Candidates {
            out: out.to_owned(),
            keep,
            list: read_candidates(out)?.unwrap_or_default(),
        })
    }

    /// Keeps `version` if it is among the best `keep` screened so far (ties go to the
    /// earlier version); writes its weights before the list names them.
    pub fn offer(
        &mut self,
        version: u64,
        agent_steps: u64,
        weights: &[u8],
        r: Screening,
    ) -> Result<(), EvalError> {
        if self.keep == 0 || self.list.iter().any(|c| c.version == version) {
            return Ok(());
        }
        let c = Candidate {
            version,
            agent_steps,
            win_rate: r.win_rate,
            reward_mean: r.reward_mean,
            max_x_mean: r.max_x_mean,
            file: format!("{CANDIDATES_DIR}/v{version:06}.safetensors"),
        };
        let at = self
            .list
            .partition_point(|o| o.rank(&c) != Ordering::Greater);
        if at >= self.keep {
            return Ok(());
        }
        let dir = self.out.join(CANDIDATES_DIR);
        std::fs::create_dir_all(&dir).map_err(|source| EvalError::Write {
            path: dir.clone(),
            source,
        })?;
        write_atomic(&self.out.join(&c.file), weights)?;
        self.list.insert(at, c);
        let evicted: Vec<Candidate> = self.list.drain(self.keep.min(self.list.len())..).collect();
        write_atomic(
            &self.out.join(CANDIDATES_FILE),
            &serde_json::to_vec_pretty(&self.list).unwrap_or_default(),
        )?;
        for e in evicted {
            // A leftover file is harmless: only the list names candidates.
            let _ = std::fs::remove_file(self.out.join(e.file));
        }
        Ok(())
    }

    /// The versions kept, best first.
    pub fn versions(&self) -> Vec<u64> {
        self.list.iter().map(|c| c.version).collect()
    }
}

fn read_candidates(out: &Path) -> Result<Option<Vec<Candidate>>, EvalError> {
    let path = out.join(CANDIDATES_FILE);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(EvalError::Read { path, source }),
    };
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| EvalError::BadCheckpoint {
            path,
            problem: format!(
                "not a candidates list ({e}); delete it to start the selection's candidates afresh"
            ),
        })
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    let tmp = path.with_extension("tmp");
    write_file(&tmp, bytes)?;
    std::fs::rename(&tmp, path).map_err(|source| EvalError::Write {
        path: path.to_owned(),
        source,
    })
}

/// One candidate's selection games.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scored {
    /// The candidate and its screening score.
    pub candidate: Candidate,
    /// Selection episodes that reached the flag.
    pub flags: usize,
    /// `flags / episodes`.
    pub win_rate: f64,
    /// Selection episodes' return.
    pub reward: MeanStd,
    /// Selection episodes' furthest x position.
    pub max_x: MeanStd,
}

/// What the selection played and chose (`selection.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionReport {
    /// Episodes each candidate played.
    pub episodes: usize,
    /// Exploration during the selection episodes.
    pub epsilon: f64,
    /// Seed of their exploration draws (the same for every candidate).
    pub seed: u64,
    /// The chosen version, exported as `selected.safetensors`.
    pub chosen: u64,
    /// Every candidate, in screening order.
    pub candidates: Vec<Scored>,
}

/// Plays the selection of the candidates in `out` and exports the best; `None` when there
/// are no candidates (no continuous evaluation finished). Candidates are played on
/// `threads` threads at once; `progress` hears of each as it finishes. Once `cancel` is set
/// no further candidate starts, and the selection ends with [`EvalError::Shutdown`],
/// exporting nothing.
pub fn select(
    cfg: &EvalConfig,
    rom: &Rom,
    out: &Path,
    threads: usize,
    cancel: &std::sync::atomic::AtomicBool,
    mut progress: impl FnMut(usize, usize, &Scored),
) -> Result<Option<SelectionReport>, EvalError> {
    let Some(list) = read_candidates(out)?.filter(|l| !l.is_empty()) else {
        return Ok(None);
    };
    let mut c = cfg.clone();
    c.episodes = cfg.selection.episodes.max(1);
    c.seed = cfg.selection_seed();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel();
    let mut scored: Vec<Option<Scored>> = vec![None; list.len()];
    std::thread::scope(|s| -> Result<(), EvalError> {
        for _ in 0..threads.clamp(1, list.len()) {
            let tx = tx.clone();
            let (c, list, next) = (&c, &list, &next);
            s.spawn(move || {
                while !cancel.load(std::sync::atomic::Ordering::SeqCst) {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(cand) = list.get(i) else { break };
                    if tx.send((i, score(c, rom, out, cand))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut done = 0;
        for (i, r) in rx {
            let r = r?;
            done += 1;
            progress(done, list.len(), &r);
            scored[i] = Some(r);
        }
        Ok(())
    })?;
    if scored.iter().any(Option::is_none) {
        return Err(EvalError::Shutdown);
    }
    let candidates: Vec<Scored> = scored.into_iter().flatten().collect();
    // Selection scores decide; on equal scores the better-screened one (listed first) wins.
    let best = candidates
        .iter()
        .enumerate()
        .max_by(|(i, a), (j, b)| {
            by_flags_then_return((a.win_rate, a.reward.mean), (b.win_rate, b.reward.mean))
                .then(j.cmp(i))
        })
        .map(|(_, s)| s.clone())
        .ok_or(EvalError::Shutdown)?;
    let weights = read(&out.join(&best.candidate.file))?;
    write_atomic(&out.join(SELECTED_FILE), &weights)?;
    let report = SelectionReport {
        episodes: c.episodes,
        epsilon: c.epsilon,
        seed: c.seed,
        chosen: best.candidate.version,
        candidates,
    };
    write_atomic(
        &out.join(SELECTION_FILE),
        &serde_json::to_vec_pretty(&report).unwrap_or_default(),
    )?;
    Ok(Some(report))
}

fn read(path: &Path) -> Result<Vec<u8>, EvalError> {
    std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_owned(),
        source,
    })
}

fn score(cfg: &EvalConfig, rom: &Rom, out: &Path, cand: &Candidate) -> Result<Scored, EvalError> {
    let weights = read(&out.join(&cand.file))?;
    let (eps, hist) = play(
        cfg,
        rom,
        Some(&weights),
        cfg.model.as_ref(),
        false,
        cfg.seed,
    )?;
    let r = summarise(String::new(), None, None, cfg, eps, hist);
    Ok(Scored {
        candidate: cand.clone(),
        flags: r.flags,
        win_rate: r.win_rate,
        reward: r.reward,
        max_x: r.max_x,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(win_rate: f64, reward_mean: f64) -> Screening {
        Screening {
            win_rate,
            reward_mean,
            max_x_mean: 0.0,
        }
    }

    #[test]
    fn keeps_the_best_screened_versions_on_disk_and_survives_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = Candidates::open(dir.path(), 3).unwrap();
        // (version, win rate, reward): ties go to the earlier version.
        for (v, w, r) in [
            (1, 0.5, 10.0),
            (2, 0.9, 5.0),
            (3, 0.5, 20.0),
            (4, 0.9, 5.0),
            (5, 0.1, 99.0),
            (6, 0.5, 20.0),
        ] {
            c.offer(v, v * 100, format!("w{v}").as_bytes(), report(w, r))
                .unwrap();
        }
        assert_eq!(c.versions(), [2, 4, 3]);
        // The same version again (a restarted evaluator re-watching) is not a second entry.
        c.offer(2, 200, b"w2", report(0.9, 5.0)).unwrap();
        assert_eq!(c.versions(), [2, 4, 3]);
        let files: Vec<String> = std::fs::read_dir(dir.path().join(CANDIDATES_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        let mut files = files;
        files.sort();
        assert_eq!(
            files,
            [
                "v000002.safetensors",
                "v000003.safetensors",
                "v000004.safetensors"
            ]
        );
        assert_eq!(
            std::fs::read(dir.path().join("candidates/v000004.safetensors")).unwrap(),
            b"w4"
        );
        // A restarted evaluator goes on with the list on disk.
        let mut again = Candidates::open(dir.path(), 3).unwrap();
        assert_eq!(again.versions(), [2, 4, 3]);
        again.offer(7, 700, b"w7", report(1.0, 1.0)).unwrap();
        assert_eq!(again.versions(), [7, 2, 4]);
        assert!(!dir.path().join("candidates/v000003.safetensors").exists());
    }

    #[test]
    fn keep_zero_writes_nothing_and_a_bad_list_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = Candidates::open(dir.path(), 0).unwrap();
        c.offer(1, 1, b"w", report(1.0, 1.0)).unwrap();
        assert!(!dir.path().join(CANDIDATES_FILE).exists());
        std::fs::write(dir.path().join(CANDIDATES_FILE), b"{not json").unwrap();
        let e = Candidates::open(dir.path(), 3).err().unwrap().to_string();
        assert!(
            e.contains("candidates.json") && e.contains("delete it"),
            "{e}"
        );
    }
}
