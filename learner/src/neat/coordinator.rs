//! The NEAT coordinator's state, sans IO: the pool, which actor holds which genome until
//! when, and what each scored genome did. Callers pass the time in, so lease expiry is
//! tested without clocks; the gRPC service and the recorder are thin layers around it.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use warpzone_neat::{BestGenome, GenerationStats, Genome, GenomeId, NeatError, Pool, PoolSnapshot};

/// Why a report was refused (nothing of it was recorded).
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// A result names a genome the current generation does not have.
    #[error(
        "genome {id} is not in generation {generation}: report only genomes leased for that generation"
    )]
    UnknownGenome {
        /// The id reported.
        id: GenomeId,
        /// The current generation.
        generation: u64,
    },
    /// A fitness is NaN or infinite.
    #[error("genome {id} has fitness {value}: fitnesses must be finite numbers")]
    BadFitness {
        /// The genome.
        id: GenomeId,
        /// The value sent.
        value: f64,
    },
    /// The pool refused an operation (a bug here, or a corrupt snapshot).
    #[error(transparent)]
    Pool(#[from] NeatError),
}

/// What a scored genome did in its game.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Its fitness.
    pub fitness: f64,
    /// Furthest x position.
    pub max_x: u32,
    /// Env frames played.
    pub frames: u64,
    /// Agent steps taken.
    pub steps: u64,
    /// Reached the flag.
    pub flag: bool,
}

/// One reported result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenomeReport {
    /// The genome.
    pub id: GenomeId,
    /// What it did.
    pub outcome: Outcome,
}

/// An answer to a lease request.
#[derive(Debug, Clone, PartialEq)]
pub struct Leased {
    /// The generation the genomes belong to.
    pub generation: u64,
    /// The genomes, ids ascending.
    pub genomes: Vec<(GenomeId, Genome)>,
    /// The generation budget is spent.
    pub finished: bool,
}

/// An answer to a report.
#[derive(Debug, Clone, PartialEq)]
pub struct Reported {
    /// Results recorded now.
    pub accepted: usize,
    /// Agent steps the recorded results took.
    pub accepted_steps: u64,
    /// Stale or repeated results, ignored.
    pub ignored: usize,
    /// The generation after the report (one more when this report completed one).
    pub generation: u64,
    /// The generation budget is spent.
    pub finished: bool,
    /// The generation this report completed, if it did.
    pub done: Option<GenerationDone>,
}

/// A finished generation: what the recorder logs and checkpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationDone {
    /// Its scores, per species too.
    pub stats: GenerationStats,
    /// Every genome's game, ids ascending.
    pub outcomes: Vec<(GenomeId, Outcome)>,
    /// The best genome so far, when this generation raised it.
    pub new_best: Option<BestGenome>,
    /// Leases that lapsed and were handed out again during it.
    pub reissued: u64,
    /// The next generation, unscored: the checkpoint to resume from.
    pub snapshot: PoolSnapshot,
}

#[derive(Debug, Clone)]
struct Lease {
    actor: String,
    expires: Instant,
}

/// The pool plus leases and outcomes of the current generation.
#[derive(Debug)]
pub struct Coordinator {
    pool: Pool,
    leases: BTreeMap<GenomeId, Lease>,
    outcomes: BTreeMap<GenomeId, Outcome>,
    lease_for: Duration,
    lease_cap: usize,
    generations: Option<u64>,
    reissued: u64,
    evaluations: u64,
    /// The best genome already handed to the recorder (a restored pool's was recorded
    /// before its checkpoint).
    best_recorded: Option<GenomeId>,
}

impl Coordinator {
    /// Coordinates `pool` (fresh or restored) until `generations` generations are done
    /// (counted from the pool's first generation, so a resumed run keeps its budget).
    pub fn new(
        pool: Pool,
        lease_for: Duration,
        lease_cap: usize,
        generations: Option<u64>,
    ) -> Coordinator {
        Coordinator {
            best_recorded: pool.best().map(|b| b.id),
            pool,
            leases: BTreeMap::new(),
            outcomes: BTreeMap::new(),
            lease_for,
            lease_cap: lease_cap.max(1),
            generations,
            reissued: 0,
            evaluations: 0,
        }
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// The current generation.
    pub fn generation(&self) -> u64 {
        self.pool.generation()
    }

    /// Genome evaluations recorded since this coordinator started.
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// Whether the generation budget is spent.
    pub fn finished(&self) -> bool {
        self.generations
            .is_some_and(|g| self.pool.generation() >= g)
    }

    /// Genomes of the current generation scored so far, and its size.
    pub fn progress(&self) -> (usize, usize) {
        let total = self.pool.genomes().len();
        (total - self.pool.pending().count(), total)
    }

    /// Up to `max` (and the lease cap) unscored genomes no live lease holds, leased to
    /// `actor` until `now + lease_for`. Genomes whose lease lapsed go out again.
    pub fn lease(&mut self, actor: &str, max: usize, now: Instant) -> Leased {
        let generation = self.pool.generation();
        if self.finished() {
            return Leased {
                generation,
                genomes: Vec::new(),
                finished: true,
            };
        }
        let want = max.min(self.lease_cap);
        let mut genomes = Vec::new();
        let free: Vec<GenomeId> = self
            .pool
            .pending()
            .filter(|id| self.leases.get(id).is_none_or(|l| l.expires <= now))
            .take(want)
            .collect();
        for id in free {
            if let Some(old) = self.leases.get(&id) {
                tracing::debug!(genome = id, from = %old.actor, to = actor, "lease lapsed; leasing the genome again");
                self.reissued += 1;
            }
            self.leases.insert(
                id,
                Lease {
                    actor: actor.to_owned(),
                    expires: now + self.lease_for,
                },
            );
            if let Some(m) = self.pool.genome(id) {
                genomes.push((id, m.genome.clone()));
            }
        }
        Leased {
            generation,
            genomes,
            finished: false,
        }
    }

    /// Records results for `generation`. Results for another generation, and for genomes
    /// already scored, are ignored; a result naming a genome the generation lacks, or a
    /// non-finite fitness, refuses the whole report. Completing the generation breeds the
    /// next one.
    pub fn report(
        &mut self,
        generation: u64,
        results: &[GenomeReport],
    ) -> Result<Reported, CoordinatorError> {
        let current = self.pool.generation();
        let mut ignored = 0;
        let mut fresh = Vec::new();
        for r in results {
            if generation != current {
                ignored += 1;
                continue;
            }
            let Some(member) = self.pool.genome(r.id) else {
                return Err(CoordinatorError::UnknownGenome {
                    id: r.id,
                    generation: current,
                });
            };
            if !r.outcome.fitness.is_finite() {
                return Err(CoordinatorError::BadFitness {
                    id: r.id,
                    value: r.outcome.fitness,
                });
            }
            if member.fitness.is_some() || fresh.iter().any(|f: &&GenomeReport| f.id == r.id) {
                ignored += 1;
                continue;
            }
            fresh.push(r);
        }
        for r in &fresh {
            self.pool.set_fitness(r.id, r.outcome.fitness)?;
            self.outcomes.insert(r.id, r.outcome);
            self.leases.remove(&r.id);
        }
        self.evaluations += fresh.len() as u64;
        let done = if !fresh.is_empty() && self.pool.is_generation_complete() {
            Some(self.advance()?)
        } else {
            None
        };
        Ok(Reported {
            accepted: fresh.len(),
            accepted_steps: fresh.iter().map(|r| r.outcome.steps).sum(),
            ignored,
            generation: self.pool.generation(),
            finished: self.finished(),
            done,
        })
    }

    fn advance(&mut self) -> Result<GenerationDone, CoordinatorError> {
        let stats = self.pool.next_generation()?;
        let new_best = self
            .pool
            .best()
            .filter(|b| Some(b.id) != self.best_recorded)
            .cloned();
        if let Some(b) = &new_best {
            self.best_recorded = Some(b.id);
        }
        self.leases.clear();
        Ok(GenerationDone {
            stats,
            outcomes: std::mem::take(&mut self.outcomes).into_iter().collect(),
            new_best,
            reissued: std::mem::take(&mut self.reissued),
            snapshot: self.pool.to_snapshot(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use warpzone_neat::NeatConfig;

    fn coordinator(population: usize, generations: Option<u64>) -> Coordinator {
        let config = NeatConfig {
            population,
            ..NeatConfig::default()
        };
        let pool = Pool::new(config, 6, 3, 11).unwrap();
        Coordinator::new(pool, Duration::from_secs(10), 4, generations)
    }

    fn result(id: GenomeId, fitness: f64) -> GenomeReport {
        GenomeReport {
            id,
            outcome: Outcome {
                fitness,
                max_x: 40 + id as u32,
                frames: 100,
                steps: 25,
                flag: false,
            },
        }
    }

    #[test]
    fn leases_hand_each_genome_out_once_until_they_lapse() {
        let mut c = coordinator(10, None);
        let t = Instant::now();
        let a = c.lease("a", 100, t);
        assert_eq!(a.genomes.len(), 4, "capped at lease_cap");
        let b = c.lease("b", 3, t);
        let ids = |l: &Leased| l.genomes.iter().map(|g| g.0).collect::<Vec<_>>();
        assert_eq!(ids(&a), vec![0, 1, 2, 3]);
        assert_eq!(ids(&b), vec![4, 5, 6]);
        // "a" dies: after its lease lapses, its genomes go to "c" (with the unleased ones).
        let c1 = c.lease("c", 4, t + Duration::from_secs(5));
        assert_eq!(ids(&c1), vec![7, 8, 9]);
        let c2 = c.lease("c", 4, t + Duration::from_secs(10));
        assert_eq!(ids(&c2), vec![0, 1, 2, 3]);
        assert_eq!(c.reissued, 4);
    }

    #[test]
    fn a_lost_actor_loses_no_evaluation_and_the_generation_completes() {
        let mut c = coordinator(6, Some(2));
        let t = Instant::now();
        let lost = c.lease("lost", 3, t);
        let alive = c.lease("alive", 3, t);
        let r: Vec<GenomeReport> = alive.genomes.iter().map(|g| result(g.0, 5.0)).collect();
        let rep = c.report(0, &r).unwrap();
        assert_eq!(
            (rep.accepted, rep.ignored, rep.done.is_none()),
            (3, 0, true)
        );
        assert_eq!(c.progress(), (3, 6));
        // Nothing left to lease until the lost actor's lease lapses.
        assert!(
            c.lease("alive", 3, t + Duration::from_secs(1))
                .genomes
                .is_empty()
        );
        let again = c.lease("alive", 3, t + Duration::from_secs(11));
        assert_eq!(again.genomes, lost.genomes);
        let r: Vec<GenomeReport> = again
            .genomes
            .iter()
            .map(|g| result(g.0, g.0 as f64))
            .collect();
        let rep = c.report(0, &r).unwrap();
        let done = rep.done.expect("the generation is complete");
        assert_eq!(done.stats.generation, 0);
        assert_eq!(done.outcomes.len(), 6);
        assert_eq!(done.reissued, 3);
        assert_eq!(done.snapshot.generation, 1);
        // The best was set by the first report of the generation, not the completing one.
        assert_eq!(done.new_best.as_ref().map(|b| b.fitness), Some(5.0));
        assert_eq!((rep.generation, rep.finished), (1, false));
        // The lost actor comes back with its old results: stale, ignored, nothing breaks.
        let late: Vec<GenomeReport> = lost.genomes.iter().map(|g| result(g.0, 1.0)).collect();
        let rep = c.report(0, &late).unwrap();
        assert_eq!((rep.accepted, rep.ignored), (0, 3));
        assert_eq!(c.evaluations(), 6);
    }

    #[test]
    fn repeated_and_bad_results_are_ignored_or_refused() {
        let mut c = coordinator(4, Some(1));
        let t = Instant::now();
        let l = c.lease("a", 4, t);
        let first = result(l.genomes[0].0, 2.0);
        assert_eq!(c.report(0, &[first, first]).unwrap().ignored, 1);
        assert_eq!(c.report(0, &[result(first.id, 9.0)]).unwrap().ignored, 1);
        let e = c
            .report(0, &[result(l.genomes[1].0, 1.0), result(99, 1.0)])
            .unwrap_err();
        assert!(
            e.to_string().contains("genome 99 is not in generation 0"),
            "{e}"
        );
        assert_eq!(c.progress(), (1, 4), "a refused report records nothing");
        let e = c
            .report(0, &[result(l.genomes[1].0, f64::NAN)])
            .unwrap_err();
        assert!(e.to_string().contains("must be finite"), "{e}");
        let rest: Vec<GenomeReport> = l.genomes[1..].iter().map(|g| result(g.0, 1.0)).collect();
        let rep = c.report(0, &rest).unwrap();
        assert!(rep.finished && rep.done.is_some());
        let after = c.lease("a", 4, t);
        assert!(after.finished && after.genomes.is_empty());
    }

    #[test]
    fn a_restored_pool_resumes_at_its_generation_with_its_scores() {
        let mut c = coordinator(4, Some(3));
        let t = Instant::now();
        let l = c.lease("a", 4, t);
        let r: Vec<GenomeReport> = l.genomes.iter().map(|g| result(g.0, 1.0)).collect();
        let done = c.report(0, &r).unwrap().done.unwrap();
        // Half of generation 1 scored, then the coordinator stops and restarts.
        let l = c.lease("a", 2, t);
        c.report(1, &[result(l.genomes[0].0, 3.0)]).unwrap();
        let snap = c.pool().to_snapshot();
        assert_eq!(snap.generation, done.snapshot.generation);
        let pool = Pool::from_snapshot(snap).unwrap();
        let mut back = Coordinator::new(pool, Duration::from_secs(10), 4, Some(3));
        assert_eq!((back.generation(), back.progress()), (1, (1, 4)));
        let again = back.lease("b", 4, t);
        assert_eq!(
            again.genomes.len(),
            3,
            "the scored genome is not evaluated again"
        );
    }
}
