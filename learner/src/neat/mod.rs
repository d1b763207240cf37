//! NEAT as a learner mode (`algorithm = "neat"`): the learner holds the pool and leases
//! genomes to actors, which play them and report fitnesses; no gradients, no replay.
//!
//! Layout: [`coordinator`] (the pool, leases and outcomes, sans IO), [`service`] (the gRPC
//! face), [`recorder`] (checkpoints, history, best genome, TensorBoard, charts). The
//! algorithm itself is `warpzone-neat`; the evaluation rules and genome files are
//! `warpzone_policy::neat`, shared with the actors.

pub mod coordinator;
pub mod recorder;
pub mod service;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use warpzone_neat::Pool;

use crate::config::LearnerConfig;
use crate::pipeline::{RunSummary, Shared};
use coordinator::{Coordinator, Done};
use recorder::{GenomeEnv, POOL_FILE, Recorder};

/// Why the NEAT learner stopped.
#[derive(Debug, thiserror::Error)]
pub enum NeatRunError {
    /// The pool could not be made or restored.
    #[error("neat pool: {0}")]
    Pool(#[from] warpzone_neat::NeatError),
    /// The checkpoint to resume from could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A record could not be written.
    #[error(transparent)]
    Record(#[from] recorder::RecordError),
}

/// How often the recorder thread looks at the stop flag while no generation finishes.
const POLL: Duration = Duration::from_millis(200);

/// The pool to start from: the checkpoint in `checkpoint.dir` when resuming and one is
/// there, else a fresh pool seeded by `seed`.
fn initial_pool(config: &LearnerConfig) -> Result<(Pool, bool), NeatRunError> {
    let path = config.checkpoint.dir.as_ref().map(|d| d.join(POOL_FILE));
    if let Some(path) = path.filter(|p| config.checkpoint.resume && p.exists()) {
        let json = std::fs::read_to_string(&path).map_err(|source| NeatRunError::Read {
            path: path.clone(),
            source,
        })?;
        let pool = Pool::from_json(&json)?;
        tracing::info!(path = %path.display(), generation = pool.generation(), "resuming the neat pool");
        return Ok((pool, true));
    }
    let model = &config.model;
    let pool = Pool::new(
        config.neat.evolution.clone(),
        model.obs.len(),
        model.num_actions,
        config.seed,
    )?;
    Ok((pool, false))
}

fn genome_env(config: &LearnerConfig) -> GenomeEnv {
    let n = config.model.num_actions;
    // A custom action set has no name to look up: its drawing numbers the actions.
    let labels = warpzone_env::ActionSet::named(&config.neat.action_set)
        .map(|a| a.labels())
        .ok()
        .filter(|l| l.len() == n)
        .unwrap_or_else(|| (0..n).map(|i| format!("action {i}")).collect());
    GenomeEnv {
        encoding: config.neat.encoding,
        obs: config.model.obs,
        action_set: config.neat.action_set.clone(),
        action_labels: labels,
    }
}

/// A NEAT run ready to serve: the NEAT service's routes, and the recorder's work for the
/// learner's training thread ([`NeatRun::record`]). Assembling it makes or restores the
/// pool; the learner's `run_neat` serves it.
pub struct NeatRun {
    routes: tonic::service::Routes,
    recorder: Recorder,
    done: std::sync::mpsc::Receiver<Done>,
    coordinator: Arc<Mutex<Coordinator>>,
    resumed: bool,
    start_generation: u64,
}

impl NeatRun {
    /// The pool (restored from `checkpoint.dir` when resuming), its coordinator and
    /// service, and the recorder; `shared`'s counters start at the pool's generation.
    pub fn new(config: &LearnerConfig, shared: &Shared) -> Result<NeatRun, NeatRunError> {
        let (pool, resumed) = initial_pool(config)?;
        let start_generation = pool.generation();
        if let Some(b) = pool.best() {
            shared.metrics.best_fitness.set(b.fitness);
        }
        let lease_for = Duration::from_secs_f64(config.neat.lease_s);
        let coordinator = Arc::new(Mutex::new(Coordinator::new(
            pool,
            lease_for,
            config.neat.lease_genomes,
            config.neat.generations,
            config.neat.effective_selection_games(),
        )));
        let (done_tx, done) = std::sync::mpsc::channel();
        let routes = service::NeatService::new(
            coordinator.clone(),
            lease_for,
            done_tx,
            shared.metrics.clone(),
        )
        .routes();
        let recorder = Recorder::new(
            config.checkpoint.dir.clone(),
            config.neat.out_dir.clone(),
            config.metrics.log_dir.as_deref(),
            genome_env(config),
            start_generation,
        )?;
        shared.metrics.updates.inc_by(start_generation);
        shared.metrics.weights_version.set(start_generation as f64);
        shared.metrics.generation.set(start_generation as f64);
        tracing::info!(
            generation = start_generation,
            resumed,
            population = config.neat.evolution.population,
            generations = ?config.neat.generations,
            "neat coordinator ready"
        );
        Ok(NeatRun {
            routes,
            recorder,
            done,
            coordinator,
            resumed,
            start_generation,
        })
    }

    /// Takes the service's routes (once; later calls get none).
    pub fn routes(&mut self) -> tonic::service::Routes {
        std::mem::take(&mut self.routes)
    }

    /// The training thread's work: records each finished generation until the stop flag
    /// is set, then checkpoints the generation in progress with the fitnesses reported so
    /// far.
    pub fn record(mut self, shared: &Shared) -> Result<RunSummary, NeatRunError> {
        record_generations(&mut self.recorder, self.done, &self.coordinator, shared)?;
        let c = self.coordinator.lock().unwrap_or_else(|p| p.into_inner());
        self.recorder.checkpoint(&c.pool().to_snapshot())?;
        Ok(RunSummary {
            updates: c.generation(),
            samples: shared.metrics.samples.get(),
            weights_version: c.generation(),
            resumed_from: self.resumed.then_some(self.start_generation),
        })
    }
}

/// The recorder thread: records each finished generation (and the selection) until the
/// stop flag is set, then whatever finished before the stop but was not yet recorded.
fn record_generations(
    recorder: &mut Recorder,
    done: std::sync::mpsc::Receiver<Done>,
    coordinator: &Mutex<Coordinator>,
    shared: &Shared,
) -> Result<(), NeatRunError> {
    let mut logged_finish = false;
    while !shared.stop.load(std::sync::atomic::Ordering::Relaxed) {
        match done.recv_timeout(POLL) {
            Ok(d) => record_done(recorder, d, coordinator, shared)?,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                let finished = coordinator
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .finished();
                if finished && !logged_finish {
                    tracing::info!(
                        "the generations and the selection are done; waiting for shutdown"
                    );
                    logged_finish = true;
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    // The actors stop once the run is finished, and the stop can come before this thread
    // saw the last report's result (the selection, which picks the exported genome).
    for d in done.try_iter() {
        record_done(recorder, d, coordinator, shared)?;
    }
    Ok(())
}

fn record_done(
    recorder: &mut Recorder,
    done: Done,
    coordinator: &Mutex<Coordinator>,
    shared: &Shared,
) -> Result<(), NeatRunError> {
    match done {
        Done::Selection(sel) => {
            recorder.record_selection(&sel)?;
            let chosen = sel.candidates.iter().find(|c| c.id == sel.chosen.id);
            let (mean_x, flags, games) =
                chosen.map_or((0.0, 0, 0), |c| (c.mean_max_x, c.flags, c.games));
            tracing::info!(
                candidates = sel.candidates.len(),
                chosen = sel.chosen.id,
                from_generation = sel.chosen.generation,
                mean_fitness = format!("{:.1}", sel.chosen.fitness),
                mean_max_x = format!("{mean_x:.0}"),
                flags = format!("{flags}/{games}"),
                reissued = sel.reissued,
                "selection done: the exported genome has the best mean fitness"
            );
        }
        Done::Generation(g) => {
            let frames: u64 = g.outcomes.iter().map(|(_, o)| o.frames).sum();
            recorder.record(&g)?;
            let s = &g.stats;
            tracing::info!(
                generation = s.generation,
                max_fitness = format!("{:.1}", s.max_fitness),
                mean_fitness = format!("{:.1}", s.mean_fitness),
                best = format!("{:.1}", s.best_ever_fitness),
                species = s.num_species,
                frames,
                reissued = g.reissued,
                "generation done"
            );
            let m = &shared.metrics;
            m.updates.inc();
            m.weights_version.set((s.generation + 1) as f64);
            m.generation.set((s.generation + 1) as f64);
            m.best_fitness.set(s.best_ever_fitness);
            m.species.set(s.num_species as f64);
            let c = coordinator.lock().unwrap_or_else(|p| p.into_inner());
            if c.selecting() {
                tracing::info!(
                    candidates = c.pool().hall_of_fame().len(),
                    games = c.progress().1,
                    "the generation budget is spent; replaying the hall of fame to pick the genome to export"
                );
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use coordinator::{CandidateScore, SelectionDone};
    use warpzone_common::batch::ObsShape;
    use warpzone_neat::{BestGenome, NeatConfig};

    #[test]
    fn a_selection_that_finished_before_the_stop_is_still_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let config = NeatConfig {
            population: 4,
            ..NeatConfig::default()
        };
        let pool = Pool::new(config, 6, 3, 1).unwrap();
        let genome = pool.genomes()[0].genome.clone();
        let env = GenomeEnv {
            encoding: warpzone_policy::neat::InputEncoding::Tiles,
            obs: ObsShape {
                stack: 1,
                height: 2,
                width: 3,
            },
            action_set: "custom".into(),
            action_labels: vec!["a".into(), "b".into(), "c".into()],
        };
        let mut recorder = Recorder::new(None, Some(dir.path().to_owned()), None, env, 0).unwrap();
        let coordinator = Mutex::new(Coordinator::new(
            pool,
            Duration::from_secs(1),
            4,
            Some(1),
            0,
        ));
        let shared = Shared::new();
        let (tx, rx) = std::sync::mpsc::channel();
        tx.send(Done::Selection(SelectionDone {
            generation: 1,
            candidates: vec![CandidateScore {
                id: 2,
                generation: 0,
                training_fitness: 9.0,
                games: 3,
                mean_fitness: 4.5,
                std_fitness: 1.0,
                mean_max_x: 300.0,
                flags: 1,
            }],
            chosen: BestGenome {
                id: 2,
                generation: 0,
                fitness: 4.5,
                genome,
            },
            reissued: 0,
        }))
        .unwrap();
        // The stop came first: the loop does not run, the drain records the selection.
        shared
            .stop
            .store(true, std::sync::atomic::Ordering::Relaxed);
        record_generations(&mut recorder, rx, &coordinator, &shared).unwrap();
        let best = std::fs::read(dir.path().join(recorder::BEST_FILE)).unwrap();
        let best = warpzone_policy::neat::GenomeFile::from_json(&best).unwrap();
        assert_eq!((best.genome_id, best.fitness), (2, 4.5));
        let sel: recorder::SelectionReport = serde_json::from_slice(
            &std::fs::read(dir.path().join(recorder::SELECTION_FILE)).unwrap(),
        )
        .unwrap();
        assert_eq!((sel.chosen, sel.candidates.len()), (2, 1));
    }
}
