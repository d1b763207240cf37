//! The NEAT coordinator's state, sans IO: the pool, which actor holds which genome until
//! when, and what each scored genome did. Callers pass the time in, so lease expiry is
//! tested without clocks; the gRPC service and the recorder are thin layers around it.
//!
//! A run with a generation budget ends with a selection: the pool's hall of fame (the
//! fittest single games of the run) is played again, `games` times each under fresh
//! noise, and the genome with the best mean is the one exported. The selection's games go
//! out through the same leases as a generation's, under the generation number the budget
//! ends at and game ids after the pool's last genome id, so actors need nothing new and
//! the draws are ones no training game made.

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
    /// These are selection games (ids name games of hall-of-fame genomes).
    pub selection: bool,
    /// The generation budget and the selection are done.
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
    /// The generation budget and the selection are done.
    pub finished: bool,
    /// What this report completed, if anything.
    pub done: Option<Done>,
}

/// Something finished that the recorder writes down.
#[derive(Debug, Clone, PartialEq)]
pub enum Done {
    /// A generation.
    Generation(Box<GenerationDone>),
    /// The final selection.
    Selection(SelectionDone),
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

/// One hall-of-fame genome's selection games.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CandidateScore {
    /// Its id in the pool.
    pub id: GenomeId,
    /// The generation it was scored in.
    pub generation: u64,
    /// The training game that put it in the hall of fame.
    pub training_fitness: f64,
    /// Games played in the selection.
    pub games: usize,
    /// Mean fitness over those games: what the selection ranks by.
    pub mean_fitness: f64,
    /// Their standard deviation (population).
    pub std_fitness: f64,
    /// Mean furthest x position.
    pub mean_max_x: f64,
    /// Games that reached the flag.
    pub flags: usize,
}

/// The finished selection.
#[derive(Debug, Clone, PartialEq)]
pub struct SelectionDone {
    /// The generation number its games were played under.
    pub generation: u64,
    /// Each candidate, in hall-of-fame order.
    pub candidates: Vec<CandidateScore>,
    /// The genome to export: the best mean fitness (ties: the earlier candidate), with
    /// that mean as its fitness.
    pub chosen: BestGenome,
    /// Leases that lapsed and were handed out again during it.
    pub reissued: u64,
}

#[derive(Debug, Clone)]
struct Lease {
    actor: String,
    expires: Instant,
}

/// The final selection in progress: game `first_id + c * games + k` is candidate `c`'s
/// `k`-th game.
#[derive(Debug)]
struct Selection {
    candidates: Vec<BestGenome>,
    games: usize,
    first_id: GenomeId,
    outcomes: BTreeMap<GenomeId, Outcome>,
}

impl Selection {
    fn candidate(&self, game: GenomeId) -> Option<&BestGenome> {
        let i = game.checked_sub(self.first_id)? / self.games as u64;
        self.candidates.get(usize::try_from(i).ok()?)
    }

    fn pending(&self) -> impl Iterator<Item = GenomeId> + '_ {
        let n = (self.candidates.len() * self.games) as u64;
        (self.first_id..self.first_id + n).filter(|id| !self.outcomes.contains_key(id))
    }

    fn is_complete(&self) -> bool {
        self.outcomes.len() == self.candidates.len() * self.games
    }

    fn scores(&self) -> Vec<CandidateScore> {
        self.candidates
            .iter()
            .enumerate()
            .map(|(c, g)| {
                let first = self.first_id + (c * self.games) as u64;
                let games: Vec<&Outcome> = (first..first + self.games as u64)
                    .filter_map(|id| self.outcomes.get(&id))
                    .collect();
                let n = games.len().max(1) as f64;
                let mean = games.iter().map(|o| o.fitness).sum::<f64>() / n;
                let var = games
                    .iter()
                    .map(|o| (o.fitness - mean).powi(2))
                    .sum::<f64>()
                    / n;
                CandidateScore {
                    id: g.id,
                    generation: g.generation,
                    training_fitness: g.fitness,
                    games: games.len(),
                    mean_fitness: mean,
                    std_fitness: var.sqrt(),
                    mean_max_x: games.iter().map(|o| f64::from(o.max_x)).sum::<f64>() / n,
                    flags: games.iter().filter(|o| o.flag).count(),
                }
            })
            .collect()
    }
}

#[derive(Debug)]
enum Phase {
    Evolving,
    Selecting(Selection),
    Done,
}

/// The pool plus leases and outcomes of the current generation, then the selection.
#[derive(Debug)]
pub struct Coordinator {
    pool: Pool,
    phase: Phase,
    leases: BTreeMap<GenomeId, Lease>,
    outcomes: BTreeMap<GenomeId, Outcome>,
    lease_for: Duration,
    lease_cap: usize,
    generations: Option<u64>,
    selection_games: usize,
    reissued: u64,
    evaluations: u64,
    /// The best genome already handed to the recorder (a restored pool's was recorded
    /// before its checkpoint).
    best_recorded: Option<GenomeId>,
}

impl Coordinator {
    /// Coordinates `pool` (fresh or restored) until `generations` generations are done
    /// (counted from the pool's first generation, so a resumed run keeps its budget), then
    /// plays each hall-of-fame genome `selection_games` times (0: no selection; the
    /// exported genome stays the best single game). A restored pool whose budget is spent
    /// starts at the selection: its games are the same ones, so it picks the same genome.
    pub fn new(
        pool: Pool,
        lease_for: Duration,
        lease_cap: usize,
        generations: Option<u64>,
        selection_games: usize,
    ) -> Coordinator {
        let mut c = Coordinator {
            best_recorded: pool.best().map(|b| b.id),
            pool,
            phase: Phase::Evolving,
            leases: BTreeMap::new(),
            outcomes: BTreeMap::new(),
            lease_for,
            lease_cap: lease_cap.max(1),
            generations,
            selection_games,
            reissued: 0,
            evaluations: 0,
        };
        if c.budget_spent() {
            c.phase = c.selection_or_done();
        }
        c
    }

    fn budget_spent(&self) -> bool {
        self.generations
            .is_some_and(|g| self.pool.generation() >= g)
    }

    fn selection_or_done(&self) -> Phase {
        let candidates = self.pool.hall_of_fame().to_vec();
        if self.selection_games == 0 || candidates.is_empty() {
            return Phase::Done;
        }
        Phase::Selecting(Selection {
            candidates,
            games: self.selection_games,
            first_id: self.pool.next_genome_id(),
            outcomes: BTreeMap::new(),
        })
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// The current generation.
    pub fn generation(&self) -> u64 {
        self.pool.generation()
    }

    /// Genome evaluations recorded since this coordinator started (selection games too).
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// Whether the generation budget and the selection are done.
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Done)
    }

    /// Whether the final selection is being played.
    pub fn selecting(&self) -> bool {
        matches!(self.phase, Phase::Selecting(_))
    }

    /// Games of the current generation (or the selection) scored so far, and its size.
    pub fn progress(&self) -> (usize, usize) {
        match &self.phase {
            Phase::Selecting(s) => (s.outcomes.len(), s.candidates.len() * s.games),
            _ => {
                let total = self.pool.genomes().len();
                (total - self.pool.pending().count(), total)
            }
        }
    }

    /// Up to `max` (and the lease cap) unscored genomes no live lease holds, leased to
    /// `actor` until `now + lease_for`. Genomes whose lease lapsed go out again.
    pub fn lease(&mut self, actor: &str, max: usize, now: Instant) -> Leased {
        let generation = self.pool.generation();
        let want = max.min(self.lease_cap);
        let unleased = |id: &GenomeId| self.leases.get(id).is_none_or(|l| l.expires <= now);
        let free: Vec<GenomeId> = match &self.phase {
            Phase::Done => Vec::new(),
            Phase::Evolving => self.pool.pending().filter(unleased).take(want).collect(),
            Phase::Selecting(s) => s.pending().filter(unleased).take(want).collect(),
        };
        let mut genomes = Vec::with_capacity(free.len());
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
            let genome = match &self.phase {
                Phase::Selecting(s) => s.candidate(id).map(|c| &c.genome),
                _ => self.pool.genome(id).map(|m| &m.genome),
            };
            if let Some(g) = genome {
                genomes.push((id, g.clone()));
            }
        }
        Leased {
            generation,
            genomes,
            selection: self.selecting(),
            finished: self.finished(),
        }
    }

    /// Records results for `generation`. Results for another generation, for genomes
    /// already scored, and any after the run finished are ignored; a result naming a
    /// genome the generation (or the selection) lacks, or a non-finite fitness, refuses the
    /// whole report. Completing the generation breeds the next one; completing the last
    /// starts the selection, and completing the selection finishes the run.
    pub fn report(
        &mut self,
        generation: u64,
        results: &[GenomeReport],
    ) -> Result<Reported, CoordinatorError> {
        let current = self.pool.generation();
        let mut ignored = 0;
        let mut fresh = Vec::new();
        for r in results {
            if generation != current || self.finished() {
                ignored += 1;
                continue;
            }
            let scored = match &self.phase {
                Phase::Selecting(s) => s.candidate(r.id).map(|_| s.outcomes.contains_key(&r.id)),
                _ => self.pool.genome(r.id).map(|m| m.fitness.is_some()),
            };
            let Some(scored) = scored else {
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
            if scored || fresh.iter().any(|f: &&GenomeReport| f.id == r.id) {
                ignored += 1;
                continue;
            }
            fresh.push(r);
        }
        for r in &fresh {
            match &mut self.phase {
                Phase::Selecting(s) => {
                    s.outcomes.insert(r.id, r.outcome);
                }
                _ => {
                    self.pool.set_fitness(r.id, r.outcome.fitness)?;
                    self.outcomes.insert(r.id, r.outcome);
                }
            }
            self.leases.remove(&r.id);
        }
        self.evaluations += fresh.len() as u64;
        let done = if fresh.is_empty() {
            None
        } else {
            match &self.phase {
                Phase::Evolving if self.pool.is_generation_complete() => {
                    Some(Done::Generation(Box::new(self.advance()?)))
                }
                Phase::Selecting(s) if s.is_complete() => self.select().map(Done::Selection),
                _ => None,
            }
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
        if self.budget_spent() {
            self.phase = self.selection_or_done();
        }
        Ok(GenerationDone {
            stats,
            outcomes: std::mem::take(&mut self.outcomes).into_iter().collect(),
            new_best,
            reissued: std::mem::take(&mut self.reissued),
            snapshot: self.pool.to_snapshot(),
        })
    }

    /// Ends the selection: ranks the candidates by mean fitness (`None`, changing
    /// nothing, when no selection is being played).
    fn select(&mut self) -> Option<SelectionDone> {
        let phase = std::mem::replace(&mut self.phase, Phase::Done);
        let Phase::Selecting(s) = phase else {
            self.phase = phase;
            return None;
        };
        let candidates = s.scores();
        // The first of the best means: `max_by` would keep the last of equals.
        let mut at = 0;
        for (i, c) in candidates.iter().enumerate() {
            if c.mean_fitness > candidates[at].mean_fitness {
                at = i;
            }
        }
        let mut chosen = s.candidates[at].clone();
        chosen.fitness = candidates[at].mean_fitness;
        self.leases.clear();
        Some(SelectionDone {
            generation: self.pool.generation(),
            candidates,
            chosen,
            reissued: std::mem::take(&mut self.reissued),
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
        Coordinator::new(pool, Duration::from_secs(10), 4, generations, 0)
    }

    /// The generation a report completed.
    fn generation_done(done: Option<Done>) -> GenerationDone {
        match done {
            Some(Done::Generation(g)) => *g,
            other => panic!("expected a finished generation, got {other:?}"),
        }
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
        let done = generation_done(rep.done);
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
        let done = generation_done(c.report(0, &r).unwrap().done);
        // Half of generation 1 scored, then the coordinator stops and restarts.
        let l = c.lease("a", 2, t);
        c.report(1, &[result(l.genomes[0].0, 3.0)]).unwrap();
        let snap = c.pool().to_snapshot();
        assert_eq!(snap.generation, done.snapshot.generation);
        let pool = Pool::from_snapshot(snap).unwrap();
        let mut back = Coordinator::new(pool, Duration::from_secs(10), 4, Some(3), 0);
        assert_eq!((back.generation(), back.progress()), (1, (1, 4)));
        let again = back.lease("b", 4, t);
        assert_eq!(
            again.genomes.len(),
            3,
            "the scored genome is not evaluated again"
        );
    }

    /// Scores a whole generation by `fitness(id)`.
    fn score_generation(c: &mut Coordinator, fitness: impl Fn(GenomeId) -> f64) -> Reported {
        let g = c.generation();
        let l = c.lease("a", 1000, Instant::now());
        assert!(!l.selection);
        let r: Vec<GenomeReport> = l
            .genomes
            .iter()
            .map(|(id, _)| result(*id, fitness(*id)))
            .collect();
        c.report(g, &r).unwrap()
    }

    #[test]
    fn the_selection_replays_the_hall_of_fame_and_exports_the_best_mean() {
        let config = NeatConfig {
            population: 6,
            hall_of_fame: 3,
            ..NeatConfig::default()
        };
        let pool = Pool::new(config, 6, 3, 11).unwrap();
        let mut c = Coordinator::new(pool, Duration::from_secs(10), 100, Some(2), 4);
        score_generation(&mut c, |id| id as f64);
        let rep = score_generation(&mut c, |id| 100.0 - id as f64);
        generation_done(rep.done);
        assert!(
            !rep.finished && c.selecting(),
            "the budget is spent, the selection starts"
        );
        let hall = c.pool().hall_of_fame().to_vec();
        assert_eq!(hall.len(), 3);
        let first_game = c.pool().next_genome_id();
        assert_eq!(c.progress(), (0, 12));

        let t = Instant::now();
        let lost = c.lease("lost", 5, t);
        assert!(lost.selection && !lost.finished);
        assert_eq!(
            lost.generation, 2,
            "selection games report under the budget's generation"
        );
        let ids: Vec<GenomeId> = lost.genomes.iter().map(|g| g.0).collect();
        assert_eq!(ids, (first_game..first_game + 5).collect::<Vec<_>>());
        // Games 0-3 are candidate 0's, game 4 is candidate 1's first.
        assert!(lost.genomes[..4].iter().all(|g| g.1 == hall[0].genome));
        assert_eq!(lost.genomes[4].1, hall[1].genome);

        // The hall's best single game (candidate 0) plays worst on average; candidate 2
        // best, with one flag among its games.
        let candidate = |genome: &Genome| hall.iter().position(|h| &h.genome == genome).unwrap();
        let game = |id: GenomeId, genome: &Genome| {
            let k = (id - first_game) % 4;
            let mut r = result(id, [10.0, 50.0, 80.0][candidate(genome)] + k as f64);
            r.outcome.flag = candidate(genome) == 2 && k == 3;
            r.outcome.max_x = 100 * (candidate(genome) as u32 + 1);
            r
        };
        let e = c.report(2, &[result(first_game + 12, 1.0)]).unwrap_err();
        assert!(e.to_string().contains("is not in generation 2"), "{e}");
        // The lost actor's games go out again once its lease lapses.
        let rest = c.lease("b", 100, t);
        assert_eq!(rest.genomes.len(), 7);
        let r: Vec<GenomeReport> = rest.genomes.iter().map(|(id, g)| game(*id, g)).collect();
        assert!(c.report(2, &r).unwrap().done.is_none());
        assert!(
            c.lease("b", 100, t + Duration::from_secs(1))
                .genomes
                .is_empty()
        );
        let again = c.lease("b", 100, t + Duration::from_secs(11));
        assert_eq!(again.genomes, lost.genomes);
        let r: Vec<GenomeReport> = again.genomes.iter().map(|(id, g)| game(*id, g)).collect();
        let rep = c.report(2, &r).unwrap();
        let Some(Done::Selection(sel)) = rep.done else {
            panic!("the selection is complete: {:?}", rep.done);
        };
        assert!(rep.finished && c.finished());
        assert_eq!(sel.reissued, 5);
        assert_eq!(sel.candidates.len(), 3);
        let means: Vec<f64> = sel.candidates.iter().map(|s| s.mean_fitness).collect();
        assert_eq!(means, vec![11.5, 51.5, 81.5]);
        let s2 = &sel.candidates[2];
        assert_eq!((s2.games, s2.flags, s2.mean_max_x), (4, 1, 300.0));
        assert!((s2.std_fitness - 1.25f64.sqrt()).abs() < 1e-12);
        assert_eq!(s2.training_fitness, hall[2].fitness);
        assert_eq!(
            (sel.chosen.id, sel.chosen.genome.clone()),
            (hall[2].id, hall[2].genome.clone())
        );
        assert_eq!(sel.chosen.fitness, 81.5, "exported with its mean");
        // After the selection: nothing to lease, late results ignored.
        let after = c.lease("b", 100, t);
        assert!(after.finished && after.genomes.is_empty());
        assert_eq!(c.report(2, &r).unwrap().ignored, r.len());
        assert_eq!(c.evaluations(), 12 + 12);
    }

    #[test]
    fn a_restored_pool_past_its_budget_replays_the_same_selection_and_ties_keep_the_first() {
        let config = NeatConfig {
            population: 4,
            hall_of_fame: 2,
            ..NeatConfig::default()
        };
        let mut c = Coordinator::new(
            Pool::new(config, 6, 3, 5).unwrap(),
            Duration::from_secs(10),
            100,
            Some(1),
            2,
        );
        score_generation(&mut c, |id| id as f64);
        let leased = c.lease("a", 100, Instant::now());
        let back_pool = Pool::from_snapshot(c.pool().to_snapshot()).unwrap();
        let mut back = Coordinator::new(back_pool, Duration::from_secs(10), 100, Some(1), 2);
        assert!(back.selecting());
        let again = back.lease("b", 100, Instant::now());
        assert_eq!(again, leased, "the same games, the same ids");
        let r: Vec<GenomeReport> = again
            .genomes
            .iter()
            .map(|(id, _)| result(*id, 7.0))
            .collect();
        let Some(Done::Selection(sel)) = back.report(1, &r).unwrap().done else {
            panic!("complete");
        };
        assert_eq!(
            sel.chosen.id,
            back.pool().hall_of_fame()[0].id,
            "equal means keep the first"
        );
        // No selection games, or no noise to average: the run ends with the budget.
        let none = Coordinator::new(
            Pool::from_snapshot(c.pool().to_snapshot()).unwrap(),
            Duration::from_secs(10),
            100,
            Some(1),
            0,
        );
        assert!(none.finished());
    }
}
