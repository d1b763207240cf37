//! The NEAT actor: leases genomes from a NEAT learner, plays each on one of its envs until
//! the seed's stall rule or the episode ends, and reports the fitnesses. Its envs play
//! different genomes side by side, each starting a new genome as soon as its last is
//! scored; a batch is reported when all of its genomes are.
//!
//! Network failures are retried with the configured backoff: a lost report is not lost
//! work for the run, since the coordinator leases unreported genomes again once their
//! lease lapses.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, watch};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use warpzone_common::batch::ObsShape;
use warpzone_common::rng::Rng;
use warpzone_emu::Rom;
use warpzone_env::MarioEnv;
use warpzone_neat::Genome;
use warpzone_policy::neat::{Evaluation, EvaluationRules, InputEncoding, NeatPolicy};
use warpzone_policy::weights::WeightsClient;
use warpzone_proto::net::ClientHeaders;
use warpzone_proto::v1 as pb;

use crate::config::ActorConfig;
use crate::episode_log::EpisodeLog;
use crate::error::ActorError;
use crate::net::{self, NetError};
use crate::stats::{ActorStats, ActorSummary, EpisodeRecord};

type Client =
    pb::neat_service_client::NeatServiceClient<InterceptedService<Channel, ClientHeaders>>;

/// What a NEAT actor needs beyond its [`ActorConfig`]: the learner's evaluation rules and
/// input encoding (`[learner.neat]`, one authority for actors and learner).
#[derive(Debug, Clone)]
pub struct NeatActing {
    /// When a game ends and what it scores.
    pub rules: EvaluationRules,
    /// How observations become inputs.
    pub encoding: InputEncoding,
}

/// Genomes asked for per env: a second one per env keeps envs busy while the batch's
/// slowest game finishes.
const LEASE_PER_ENV: usize = 2;

/// Runs a NEAT actor until the learner's generation budget is spent, `config.max_steps`
/// agent steps are taken, or `shutdown` resolves.
pub async fn run_neat_actor(
    config: ActorConfig,
    acting: NeatActing,
    rom: Rom,
    stats: Arc<ActorStats>,
    shutdown: impl Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    config.validate()?;
    let start = Instant::now();
    let actor_id = config.actor_id();
    let (stop_tx, stop_rx) = watch::channel(false);
    let stop = Arc::new(AtomicBool::new(false));
    tokio::pin!(shutdown);
    let connected = tokio::select! {
        r = connect(&config, stop_rx.clone()) => Some(r?),
        _ = &mut shutdown => None,
    };
    let Some((client, weights)) = connected else {
        return Ok(ActorSummary::from_stats(actor_id, &stats, 0.0));
    };
    let (ep_tx, ep_rx) = mpsc::channel::<EpisodeRecord>(1024);
    let reporter = tokio::spawn(net::stats_task(
        config.clone(),
        weights,
        ep_rx,
        stats.clone(),
    ));
    let evaluator = Evaluator::new(&config, acting, &rom, stats.clone(), ep_tx, stop.clone())?;
    let work = lease_loop(&config, client, evaluator, stop_rx);
    tokio::pin!(work);
    let result = tokio::select! {
        r = &mut work => r,
        _ = &mut shutdown => {
            tracing::info!(actor = %actor_id, "shutting down");
            stop.store(true, Ordering::Relaxed);
            let _ = stop_tx.send(true);
            work.await
        }
    };
    let _ = tokio::time::timeout(std::time::Duration::from_secs(2), reporter).await;
    let summary = ActorSummary::from_stats(actor_id, &stats, start.elapsed().as_secs_f64());
    result?;
    tracing::info!(actor = %summary.actor_id, steps = summary.agent_steps, episodes = summary.episodes, "neat actor finished");
    Ok(summary)
}

/// Scores `genomes` on this thread with `config`'s envs, as an actor does, with no
/// learner (the benchmark and the peer comparison); results sorted by genome id.
pub fn score_genomes(
    config: &ActorConfig,
    acting: NeatActing,
    rom: &Rom,
    genomes: Vec<(u64, Genome)>,
) -> Result<Vec<pb::GenomeResult>, ActorError> {
    config.validate()?;
    // Nobody reads these episodes: the channel is closed and they are only counted.
    let (episodes, _) = mpsc::channel(1);
    let stats = Arc::new(ActorStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    let mut evaluator = Evaluator::new(config, acting, rom, stats, episodes, stop)?;
    let mut results = evaluator.evaluate(0, genomes)?;
    results.sort_by_key(|r| r.genome_id);
    Ok(results)
}

/// The NEAT service and the stats client, retried with backoff until the learner is up.
async fn connect(
    cfg: &ActorConfig,
    mut stop: watch::Receiver<bool>,
) -> Result<(Client, WeightsClient), NetError> {
    let addr = cfg.learner_addr.as_str();
    let mut attempt = 0u32;
    loop {
        let r = async {
            let endpoint = warpzone_proto::net::endpoint(addr).map_err(|e| e.to_string())?;
            let channel = endpoint.connect().await.map_err(|e| e.to_string())?;
            let neat = pb::neat_service_client::NeatServiceClient::with_interceptor(
                channel,
                ClientHeaders,
            )
            .max_decoding_message_size(warpzone_policy::weights::MAX_MESSAGE_BYTES);
            let weights = WeightsClient::connect(addr)
                .await
                .map_err(|e| e.to_string())?;
            Ok::<_, String>((neat, weights))
        }
        .await;
        match r {
            Ok(c) => return Ok(c),
            Err(last) => {
                if !retry(cfg, &mut attempt, &last, &mut stop).await? {
                    return Err(NetError::Shutdown);
                }
            }
        }
    }
}

/// Waits before the next attempt; `Err` once `max_attempts` are spent, `Ok(false)` on stop.
async fn retry(
    cfg: &ActorConfig,
    attempt: &mut u32,
    last: &str,
    stop: &mut watch::Receiver<bool>,
) -> Result<bool, NetError> {
    let b = &cfg.backoff;
    if b.max_attempts.is_some_and(|m| *attempt + 1 >= m) {
        return Err(NetError::LearnerUnavailable {
            addr: cfg.learner_addr.clone(),
            attempts: *attempt + 1,
            last: last.to_owned(),
        });
    }
    let delay = b.delay(*attempt);
    tracing::warn!(addr = %cfg.learner_addr, attempt = *attempt + 1, retry_in_ms = delay.as_millis() as u64, error = last, "neat coordinator unavailable, retrying");
    *attempt += 1;
    Ok(tokio::select! {
        _ = tokio::time::sleep(delay) => true,
        _ = net::stopped(stop) => false,
    })
}

/// Lease, evaluate (on a blocking thread), report; until finished, stopped or out of steps.
async fn lease_loop(
    cfg: &ActorConfig,
    mut client: Client,
    mut evaluator: Evaluator,
    mut stop: watch::Receiver<bool>,
) -> Result<(), ActorError> {
    let actor_id = cfg.actor_id();
    let want = (cfg.num_envs * LEASE_PER_ENV) as u32;
    let mut attempt = 0u32;
    let mut told_selection = false;
    while !*stop.borrow() {
        if cfg
            .max_steps
            .is_some_and(|m| ActorStats::get(&evaluator.stats.agent_steps) >= m)
        {
            tracing::info!(actor = %actor_id, "agent-step budget reached");
            return Ok(());
        }
        let req = pb::LeaseGenomesRequest {
            actor_id: actor_id.clone(),
            max_genomes: want,
        };
        let reply = match client.lease_genomes(req).await {
            Ok(r) => r.into_inner(),
            Err(status) => {
                if !retry(cfg, &mut attempt, status.message(), &mut stop).await? {
                    return Ok(());
                }
                continue;
            }
        };
        attempt = 0;
        if reply.finished {
            tracing::info!(actor = %actor_id, generation = reply.generation, "the learner's generations and selection are done");
            return Ok(());
        }
        if reply.selection && !told_selection {
            tracing::info!(actor = %actor_id, "playing the final selection's games");
            told_selection = true;
        }
        let genomes = parse_genomes(&reply.genomes);
        if genomes.is_empty() {
            continue;
        }
        let generation = reply.generation;
        // A NEAT actor's "weights" are the generation whose genomes it plays.
        evaluator
            .stats
            .weights_version
            .store(generation, Ordering::Relaxed);
        let (back, results) = tokio::task::spawn_blocking(move || {
            let r = evaluator.evaluate(generation, genomes);
            (evaluator, r)
        })
        .await
        .map_err(|_| ActorError::Panicked)?;
        evaluator = back;
        let results = results?;
        if !results.is_empty() {
            report(cfg, &mut client, generation, results, &mut stop).await?;
        }
    }
    Ok(())
}

/// Genomes that parse; one that does not (a coordinator of another version) is skipped
/// with a warning and goes to another actor when its lease lapses.
fn parse_genomes(leased: &[pb::LeasedGenome]) -> Vec<(u64, Genome)> {
    leased
        .iter()
        .filter_map(|g| match serde_json::from_str::<Genome>(&g.genome_json) {
            Ok(genome) => Some((g.genome_id, genome)),
            Err(e) => {
                tracing::warn!(genome = g.genome_id, error = %e, "skipping a genome that does not parse");
                None
            }
        })
        .collect()
}

/// Sends results, retrying transport failures; a refusal (the coordinator found them
/// invalid) is logged and dropped, since retrying cannot fix it.
async fn report(
    cfg: &ActorConfig,
    client: &mut Client,
    generation: u64,
    results: Vec<pb::GenomeResult>,
    stop: &mut watch::Receiver<bool>,
) -> Result<(), ActorError> {
    let req = pb::ReportFitnessRequest {
        actor_id: cfg.actor_id(),
        generation,
        results,
    };
    let mut attempt = 0u32;
    loop {
        match client.report_fitness(req.clone()).await {
            Ok(r) => {
                let r = r.into_inner();
                tracing::debug!(
                    accepted = r.accepted,
                    ignored = r.ignored,
                    generation = r.generation,
                    "fitnesses reported"
                );
                return Ok(());
            }
            Err(s) if s.code() == tonic::Code::InvalidArgument => {
                tracing::warn!(error = %s.message(), "the coordinator refused a report");
                return Ok(());
            }
            Err(s) => {
                if !retry(cfg, &mut attempt, s.message(), stop).await? {
                    return Ok(());
                }
            }
        }
    }
}

/// A genome being played on one env.
struct Game {
    id: u64,
    policy: NeatPolicy,
    eval: Evaluation,
    ret: f64,
    /// The game's exploration draws (`EvaluationRules::epsilon`).
    noise: Rng,
}

/// The actor's envs and what they are playing.
struct Evaluator {
    envs: Vec<MarioEnv>,
    acting: NeatActing,
    obs: ObsShape,
    num_actions: usize,
    stats: Arc<ActorStats>,
    episodes: mpsc::Sender<EpisodeRecord>,
    log: EpisodeLog,
    stop: Arc<AtomicBool>,
    cfg: ActorConfig,
}

impl Evaluator {
    fn new(
        cfg: &ActorConfig,
        acting: NeatActing,
        rom: &Rom,
        stats: Arc<ActorStats>,
        episodes: mpsc::Sender<EpisodeRecord>,
        stop: Arc<AtomicBool>,
    ) -> Result<Evaluator, ActorError> {
        let envs = (0..cfg.num_envs)
            .map(|i| {
                let mut c = cfg.env.clone();
                c.seed = c.seed.wrapping_add(i as u64);
                MarioEnv::new(rom, c)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (height, width) = cfg.env.frame_hw();
        Ok(Evaluator {
            num_actions: envs[0].actions().len(),
            envs,
            acting,
            obs: ObsShape {
                stack: cfg.env.stack,
                height,
                width,
            },
            stats,
            episodes,
            log: EpisodeLog::open(cfg)?,
            stop,
            cfg: cfg.clone(),
        })
    }

    fn start(
        &mut self,
        env: usize,
        generation: u64,
        id: u64,
        genome: &Genome,
    ) -> Result<Game, ActorError> {
        let policy = NeatPolicy::new(genome, self.acting.encoding, self.obs, self.num_actions, id)?;
        let e = &mut self.envs[env];
        e.reset()?;
        Ok(Game {
            id,
            policy,
            eval: Evaluation::new(e.info().x_pos),
            ret: 0.0,
            noise: EvaluationRules::noise(generation, id),
        })
    }

    /// Plays every genome to its end, the envs side by side; returns the finished ones (all
    /// of them unless stopped).
    fn evaluate(
        &mut self,
        generation: u64,
        genomes: Vec<(u64, Genome)>,
    ) -> Result<Vec<pb::GenomeResult>, ActorError> {
        let mut queue = genomes.into_iter();
        let mut games: Vec<Option<Game>> = Vec::with_capacity(self.envs.len());
        for env in 0..self.envs.len() {
            let g = match queue.next() {
                Some((id, genome)) => Some(self.start(env, generation, id, &genome)?),
                None => None,
            };
            games.push(g);
        }
        let mut results = Vec::new();
        while games.iter().any(Option::is_some) && !self.stop.load(Ordering::Relaxed) {
            // One pass over the envs is this actor's batch: its genomes' forward passes and
            // its env steps are each summed over the pass and observed once.
            let (mut inference, mut env_steps) = (Duration::ZERO, Duration::ZERO);
            // An index, not an iterator: the body borrows `self` (the env, `start`) and `games`.
            #[allow(clippy::needless_range_loop)]
            for env in 0..self.envs.len() {
                let Some(game) = games[env].as_mut() else {
                    continue;
                };
                let t0 = Instant::now();
                let greedy = game.policy.act_one(self.envs[env].obs())?;
                let action = self
                    .acting
                    .rules
                    .act(&mut game.noise, greedy, self.num_actions);
                let t1 = Instant::now();
                let step = self.envs[env].step(action)?;
                inference += t1 - t0;
                env_steps += t1.elapsed();
                ActorStats::add(&self.stats.agent_steps, 1);
                game.ret += f64::from(step.reward);
                let info = step.info;
                let stalled = game.eval.step(
                    &self.acting.rules,
                    info.x_pos,
                    step.game_steps,
                    info.flag_get,
                );
                if !(stalled || step.done()) {
                    continue;
                }
                let scored = game.eval.score(&self.acting.rules);
                self.finish_episode(env, generation, game, &step);
                ActorStats::add(&self.stats.genomes_scored, 1);
                results.push(pb::GenomeResult {
                    genome_id: game.id,
                    fitness: scored.fitness,
                    max_x: scored.max_x,
                    frames: scored.frames,
                    flag: scored.flag,
                    steps: scored.steps,
                });
                games[env] = match queue.next() {
                    Some((id, genome)) => Some(self.start(env, generation, id, &genome)?),
                    None => None,
                };
            }
            let t = &self.stats.times;
            t.inference_seconds.observe(inference.as_secs_f64());
            t.env_step_seconds.observe(env_steps.as_secs_f64());
        }
        Ok(results)
    }

    fn finish_episode(
        &mut self,
        env: usize,
        generation: u64,
        game: &Game,
        step: &warpzone_env::AgentStep,
    ) {
        let scored = game.eval.score(&self.acting.rules);
        let rec = EpisodeRecord {
            actor_id: self.cfg.actor_id(),
            env,
            unix_ms: warpzone_common::time::unix_ms(),
            actor_step: ActorStats::get(&self.stats.agent_steps),
            ret: game.ret,
            length: scored.steps,
            max_x: scored.max_x,
            flag: scored.flag,
            world: step.info.world,
            stage: step.info.stage,
            frames: scored.frames,
            policy_version: generation,
            terminated: step.terminated,
            truncated: !step.terminated,
        };
        if let Err(e) = self.log.write(&rec) {
            tracing::warn!(error = %e, "cannot write the episode log");
        }
        self.stats.count_episode(&rec);
        if self.episodes.try_send(rec).is_err() {
            ActorStats::add(&self.stats.episodes_unreported, 1);
        }
    }
}
