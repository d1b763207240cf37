//! What a NEAT run leaves on disk, one finished generation at a time: the pool checkpoint
//! (`neat-pool.json`, written atomically: resume starts from it), one JSON line per
//! generation (`neat-history.jsonl`), the best genome as a genome file with a drawing of its
//! network (after the final selection, the genome it chose; `selection.json` says how each
//! candidate played), TensorBoard scalars, and the seed's figures: max and mean fitness per generation
//! (its figure 6), best fitness per species (figure 7) and the distance histogram (figure 8).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use warpzone_common::batch::ObsShape;
use warpzone_neat::{BestGenome, NodeKind, PoolSnapshot};
use warpzone_plot::{BandSeries, ChartText, NetworkSpec, Rendered};
use warpzone_policy::neat::{GENOME_FILE_VERSION, GENOME_FORMAT, GenomeFile, InputEncoding};
use warpzone_telemetry::tensorboard::EventWriter;

use super::coordinator::{CandidateScore, GenerationDone, SelectionDone};
use crate::checkpoint::write_atomic;

/// The pool checkpoint's file name in `checkpoint.dir`.
pub const POOL_FILE: &str = "neat-pool.json";
/// The per-generation history's file name in `checkpoint.dir`.
pub const HISTORY_FILE: &str = "neat-history.jsonl";
/// The best genome's file name in the output folder.
pub const BEST_FILE: &str = "best-genome.json";
/// The final selection's report in the output folder.
pub const SELECTION_FILE: &str = "selection.json";

/// What `selection.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionReport {
    /// The genome exported to `best-genome.json`.
    pub chosen: u64,
    /// The generation number the games were played under.
    pub generation: u64,
    /// Every candidate, in hall-of-fame order (fittest training game first).
    pub candidates: Vec<CandidateScore>,
}

/// Why a record could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be written.
    #[error("cannot write {path}: {source}; check the disk and the folder's permissions")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The atomic checkpoint write failed.
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// The pool did not serialise.
    #[error("cannot encode the pool: {0}")]
    Encode(#[from] warpzone_neat::NeatError),
    /// A TensorBoard event file failed.
    #[error(transparent)]
    Tensorboard(#[from] warpzone_telemetry::TensorboardError),
    /// A chart could not be drawn.
    #[error("chart: {0}")]
    Plot(#[from] warpzone_plot::PlotError),
}

/// One species' line in a generation's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeciesLine {
    /// Species id.
    pub id: u64,
    /// Members.
    pub size: usize,
    /// Best fitness.
    pub max_fitness: f64,
    /// Mean fitness.
    pub mean_fitness: f64,
}

/// One line of `neat-history.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationLine {
    /// The generation.
    pub generation: u64,
    /// Its best fitness.
    pub max_fitness: f64,
    /// Its worst fitness.
    pub min_fitness: f64,
    /// Mean fitness.
    pub mean_fitness: f64,
    /// Best fitness of the run so far.
    pub best_ever_fitness: f64,
    /// Per species.
    pub species: Vec<SpeciesLine>,
    /// Every genome's furthest x position, ids ascending (the distance histogram).
    pub max_x: Vec<u32>,
    /// Genomes that reached the flag.
    pub flags: usize,
    /// Env frames played by the generation.
    pub frames: u64,
    /// Leases that lapsed and went out again.
    pub reissued: u64,
    /// Seconds since this learner process started.
    pub elapsed_s: f64,
}

/// What the recorder knows about the genomes' env, for genome files.
#[derive(Debug, Clone)]
pub struct GenomeEnv {
    /// Input encoding.
    pub encoding: InputEncoding,
    /// Observation shape.
    pub obs: ObsShape,
    /// Action set name.
    pub action_set: String,
    /// One label per action, for the drawing.
    pub action_labels: Vec<String>,
}

/// Writes a run's NEAT records.
pub struct Recorder {
    checkpoints: Option<PathBuf>,
    out: Option<PathBuf>,
    tb: Option<EventWriter>,
    env: GenomeEnv,
    history: Vec<GenerationLine>,
    started: Instant,
}

impl Recorder {
    /// A recorder writing checkpoints to `checkpoints`, the best genome and charts to `out`
    /// and scalars to a new event file in `tensorboard`; the history of a resumed run is
    /// read back (lines of generations before `resume_generation`).
    pub fn new(
        checkpoints: Option<PathBuf>,
        out: Option<PathBuf>,
        tensorboard: Option<&Path>,
        env: GenomeEnv,
        resume_generation: u64,
    ) -> Result<Recorder, RecordError> {
        for dir in checkpoints.iter().chain(out.iter()) {
            std::fs::create_dir_all(dir).map_err(|source| RecordError::Write {
                path: dir.clone(),
                source,
            })?;
        }
        let tb = tensorboard.map(EventWriter::create).transpose()?;
        let history = checkpoints
            .as_deref()
            .map(|d| read_history(&d.join(HISTORY_FILE), resume_generation))
            .unwrap_or_default();
        Ok(Recorder {
            checkpoints,
            out,
            tb,
            env,
            history,
            started: Instant::now(),
        })
    }

    /// The generations recorded, this run's and a resumed run's earlier ones.
    pub fn history(&self) -> &[GenerationLine] {
        &self.history
    }

    /// Records a finished generation: checkpoint first (resume needs it), then history,
    /// best genome, scalars and charts.
    pub fn record(&mut self, done: &GenerationDone) -> Result<(), RecordError> {
        self.checkpoint(&done.snapshot)?;
        let stats = &done.stats;
        let line = GenerationLine {
            generation: stats.generation,
            max_fitness: stats.max_fitness,
            min_fitness: done
                .outcomes
                .iter()
                .map(|(_, o)| o.fitness)
                .fold(stats.max_fitness, f64::min),
            mean_fitness: stats.mean_fitness,
            best_ever_fitness: stats.best_ever_fitness,
            species: stats
                .species
                .iter()
                .map(|s| SpeciesLine {
                    id: s.id,
                    size: s.size,
                    max_fitness: s.max_fitness,
                    mean_fitness: s.mean_fitness,
                })
                .collect(),
            max_x: done.outcomes.iter().map(|(_, o)| o.max_x).collect(),
            flags: done.outcomes.iter().filter(|(_, o)| o.flag).count(),
            frames: done.outcomes.iter().map(|(_, o)| o.frames).sum(),
            reissued: done.reissued,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        if let Some(dir) = &self.checkpoints {
            let path = dir.join(HISTORY_FILE);
            append_line(&path, &line)?;
        }
        if let Some(best) = &done.new_best {
            let title = format!(
                "best genome {} (generation {}, fitness {:.0})",
                best.id, best.generation, best.fitness
            );
            self.write_best(best, &title)?;
        }
        self.scalars(&line)?;
        self.history.push(line);
        if let Err(e) = self.charts() {
            tracing::warn!(error = %e, "cannot draw the fitness charts");
        }
        Ok(())
    }

    /// Records the final selection: its report, and its chosen genome as the best genome
    /// (replacing the best single game).
    pub fn record_selection(&mut self, done: &SelectionDone) -> Result<(), RecordError> {
        let Some(dir) = self.out_dir() else {
            return Ok(());
        };
        let report = SelectionReport {
            chosen: done.chosen.id,
            generation: done.generation,
            candidates: done.candidates.clone(),
        };
        let json = serde_json::to_vec_pretty(&report).unwrap_or_default();
        write_atomic(&dir.join(SELECTION_FILE), &json)?;
        let games = done.candidates.first().map_or(0, |c| c.games);
        self.write_best(
            &done.chosen,
            &format!(
                "best genome {} (generation {}, mean fitness {:.0} over {games} games)",
                done.chosen.id, done.chosen.generation, done.chosen.fitness
            ),
        )?;
        if let Some(tb) = self.tb.as_mut()
            && let Some(c) = done.candidates.iter().find(|c| c.id == done.chosen.id)
        {
            tb.scalars(
                done.generation,
                &[
                    ("neat/selection/mean_fitness", c.mean_fitness),
                    ("neat/selection/mean_max_x", c.mean_max_x),
                    (
                        "neat/selection/flag_rate",
                        c.flags as f64 / c.games.max(1) as f64,
                    ),
                ],
            )?;
            tb.flush()?;
        }
        Ok(())
    }

    /// Writes the pool (possibly mid-generation, with the fitnesses reported so far).
    pub fn checkpoint(&self, snapshot: &PoolSnapshot) -> Result<(), RecordError> {
        let Some(dir) = &self.checkpoints else {
            return Ok(());
        };
        let json = serde_json::to_vec(snapshot).map_err(warpzone_neat::NeatError::from)?;
        write_atomic(&dir.join(POOL_FILE), &json)?;
        Ok(())
    }

    fn out_dir(&self) -> Option<&Path> {
        self.out.as_deref().or(self.checkpoints.as_deref())
    }

    fn write_best(&self, best: &BestGenome, title: &str) -> Result<(), RecordError> {
        let Some(dir) = self.out_dir() else {
            return Ok(());
        };
        let file = GenomeFile {
            format: GENOME_FORMAT.into(),
            version: GENOME_FILE_VERSION,
            encoding: self.env.encoding,
            obs: self.env.obs,
            num_actions: best.genome.num_outputs(),
            action_set: self.env.action_set.clone(),
            generation: best.generation,
            genome_id: best.id,
            fitness: best.fitness,
            genome: best.genome.clone(),
        };
        write_atomic(&dir.join(BEST_FILE), file.to_json().as_bytes())?;
        // A drawing is for people: one that cannot be made (too many inputs to show) costs
        // a warning, not the run.
        match warpzone_plot::network_chart(title, &network_spec(&file, &self.env)) {
            Ok(drawing) => write_rendered(dir, "best-genome", &drawing),
            Err(e) => {
                tracing::warn!(error = %e, "cannot draw the best genome's network");
                Ok(())
            }
        }
    }

    fn scalars(&mut self, line: &GenerationLine) -> Result<(), RecordError> {
        let Some(tb) = self.tb.as_mut() else {
            return Ok(());
        };
        let n = line.max_x.len().max(1) as f64;
        let mean_x = line.max_x.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let best_x = line.max_x.iter().copied().max().unwrap_or(0);
        let mut values: Vec<(String, f64)> = vec![
            ("neat/max_fitness".into(), line.max_fitness),
            ("neat/mean_fitness".into(), line.mean_fitness),
            ("neat/best_ever_fitness".into(), line.best_ever_fitness),
            ("neat/species".into(), line.species.len() as f64),
            ("neat/max_x".into(), f64::from(best_x)),
            ("neat/mean_max_x".into(), mean_x),
            ("neat/flags".into(), line.flags as f64),
            ("neat/reissued_leases".into(), line.reissued as f64),
            ("neat/frames".into(), line.frames as f64),
        ];
        for s in &line.species {
            values.push((format!("neat/species_max_fitness/{}", s.id), s.max_fitness));
        }
        let refs: Vec<(&str, f64)> = values.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        tb.scalars(line.generation, &refs)?;
        tb.flush()?;
        Ok(())
    }

    fn charts(&self) -> Result<(), RecordError> {
        let Some(dir) = self.out_dir() else {
            return Ok(());
        };
        let h = &self.history;
        let fitness = vec![
            BandSeries {
                label: "mean fitness (band: min..max)".into(),
                points: h
                    .iter()
                    .map(|l| {
                        let g = l.generation as f64;
                        (g, l.mean_fitness, l.min_fitness, l.max_fitness)
                    })
                    .collect(),
            },
            BandSeries {
                label: "max fitness".into(),
                points: h
                    .iter()
                    .map(|l| {
                        let g = l.generation as f64;
                        (g, l.max_fitness, l.max_fitness, l.max_fitness)
                    })
                    .collect(),
            },
        ];
        let text = ChartText {
            title: "fitness per generation",
            x: "generation",
            y: "fitness",
        };
        write_rendered(dir, "fitness", &warpzone_plot::band_chart(&text, &fitness)?)?;
        let text = ChartText {
            title: "best fitness per species (the 8 longest-lived)",
            x: "generation",
            y: "fitness",
        };
        write_rendered(
            dir,
            "species",
            &warpzone_plot::band_chart(&text, &species_series(h, 8))?,
        )?;
        let distances: Vec<f64> = h
            .iter()
            .flat_map(|l| l.max_x.iter().map(|&x| f64::from(x)))
            .collect();
        if !distances.is_empty() {
            let text = ChartText {
                title: "furthest x of every genome evaluated",
                x: "max x position (px)",
                y: "genomes",
            };
            write_rendered(
                dir,
                "distances",
                &warpzone_plot::histogram_chart(&text, &distances, 40)?,
            )?;
        }
        Ok(())
    }
}

/// The `keep` species present in the most generations, each a line of its best fitness.
fn species_series(history: &[GenerationLine], keep: usize) -> Vec<BandSeries> {
    let mut by_species: BTreeMap<u64, Vec<(f64, f64, f64, f64)>> = BTreeMap::new();
    for l in history {
        for s in &l.species {
            let g = l.generation as f64;
            by_species.entry(s.id).or_default().push((
                g,
                s.max_fitness,
                s.max_fitness,
                s.max_fitness,
            ));
        }
    }
    let mut all: Vec<(u64, Vec<_>)> = by_species.into_iter().collect();
    all.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
    all.truncate(keep);
    all.into_iter()
        .map(|(id, points)| BandSeries {
            label: format!("species {id}"),
            points,
        })
        .collect()
}

/// The drawing's data: the genome's enabled links over the env's input grid.
pub fn network_spec(file: &GenomeFile, env: &GenomeEnv) -> NetworkSpec {
    let g = &file.genome;
    let grid = (file.obs.stack == 1).then_some((file.obs.height, file.obs.width));
    NetworkSpec {
        num_inputs: g.num_inputs(),
        grid,
        input_values: None,
        output_labels: (0..g.num_outputs())
            .map(|i| {
                env.action_labels
                    .get(i)
                    .cloned()
                    .unwrap_or_else(|| format!("action {i}"))
            })
            .collect(),
        hidden: g
            .nodes()
            .iter()
            .filter(|n| n.kind == NodeKind::Hidden)
            .map(|n| n.id)
            .collect(),
        edges: g
            .connections()
            .iter()
            .filter(|c| c.enabled)
            .map(|c| (c.in_node, c.out_node, c.weight))
            .collect(),
    }
}

fn write_rendered(dir: &Path, stem: &str, r: &Rendered) -> Result<(), RecordError> {
    write_atomic(&dir.join(format!("{stem}.png")), &r.png)?;
    write_atomic(&dir.join(format!("{stem}.svg")), r.svg.as_bytes())?;
    Ok(())
}

fn append_line(path: &Path, line: &GenerationLine) -> Result<(), RecordError> {
    let err = |source| RecordError::Write {
        path: path.to_owned(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(err)?;
    let mut text = serde_json::to_string(line).unwrap_or_default();
    text.push('\n');
    f.write_all(text.as_bytes()).map_err(err)
}

/// History lines of generations before `before`; a torn or foreign line is skipped with
/// a warning (the history only feeds charts, the pool checkpoint is what resumes).
fn read_history(path: &Path, before: u64) -> Vec<GenerationLine> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut lines = Vec::new();
    for (i, l) in text.lines().enumerate() {
        match serde_json::from_str::<GenerationLine>(l) {
            Ok(line) if line.generation < before => lines.push(line),
            Ok(_) => {}
            Err(e) => {
                tracing::warn!(path = %path.display(), line = i + 1, error = %e, "skipping an unreadable history line")
            }
        }
    }
    lines
}
