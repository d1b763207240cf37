//! NEAT on loopback with real gRPC: a learner in NEAT mode and an actor playing the real
//! game. A client that leases genomes and vanishes (an actor killed mid-generation) costs
//! no evaluation: its genomes go out again when the lease lapses and the generation
//! completes. Bad reports are refused with the reason. The run leaves its pool checkpoint,
//! history, best genome (which plays as a policy), charts and TensorBoard scalars; a
//! restarted learner resumes at the generation it checkpointed.

use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use tokio::net::TcpListener;
use tokio::sync::watch;
use warpzone_actor::{ActorConfig, ActorStats, Backoff, NeatActing};
use warpzone_common::batch::ObsShape;
use warpzone_env::EnvConfig;
use warpzone_env::config::{ActionSpec, ObsKind};
use warpzone_learner::LearnerConfig;
use warpzone_learner::neat::recorder::{
    GenerationLine, HISTORY_FILE, POOL_FILE, SELECTION_FILE, SelectionReport,
};
use warpzone_policy::neat::{GenomeFile, InputEncoding, NeatPolicy};
use warpzone_policy::{ModelConfig, Policy};
use warpzone_proto::net::ClientHeaders;
use warpzone_proto::v1 as pb;

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

const POPULATION: usize = 12;
const LIMIT: Duration = Duration::from_secs(120);

fn env() -> EnvConfig {
    EnvConfig {
        observation: ObsKind::Tiles,
        stack: 1,
        actions: ActionSpec::Named("neat-14".into()),
        // Bounds a genome that runs right for a long time; the stall rule ends the rest.
        max_episode_steps: 150,
        ..EnvConfig::default()
    }
}

fn learner_cfg(dir: &Path, generations: u64, resume: bool) -> LearnerConfig {
    let mut c = LearnerConfig::preset("neat").expect("preset");
    c.model = ModelConfig::mlp(
        ObsShape {
            stack: 1,
            height: 13,
            width: 16,
        },
        14,
        Vec::new(),
        1.0,
    );
    c.neat.evolution.population = POPULATION;
    c.neat.generations = Some(generations);
    c.neat.lease_s = 1.0;
    c.neat.lease_genomes = 8;
    c.neat.out_dir = Some(dir.join("neat"));
    c.checkpoint.dir = Some(dir.join("checkpoints"));
    c.checkpoint.resume = resume;
    c.metrics.log_dir = Some(dir.join(if resume { "tb2" } else { "tb" }));
    c.seed = 7;
    c
}

fn actor_cfg(learner: SocketAddr) -> ActorConfig {
    ActorConfig {
        num_envs: 3,
        learner_addr: learner.to_string(),
        replay_addr: "127.0.0.1:9".into(),
        backoff: Backoff {
            initial_ms: 20,
            max_ms: 200,
            max_attempts: None,
        },
        env: env(),
        ..ActorConfig::default()
    }
}

fn acting() -> NeatActing {
    NeatActing {
        rules: Default::default(),
        encoding: InputEncoding::Tiles,
    }
}

fn stop_future(rx: &watch::Receiver<bool>) -> impl Future<Output = ()> + Send + 'static {
    let mut rx = rx.clone();
    async move {
        let _ = rx.wait_for(|s| *s).await;
    }
}

/// Polls `cond` until it holds or `limit` passes (waiting on a condition, not a sleep).
async fn wait_for(what: &str, mut cond: impl FnMut() -> bool) -> Result<()> {
    let start = Instant::now();
    while !cond() {
        if start.elapsed() > LIMIT {
            bail!("timed out after {LIMIT:?} waiting for {what}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

type Raw = pb::neat_service_client::NeatServiceClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, ClientHeaders>,
>;

async fn raw_client(addr: SocketAddr) -> Result<Raw> {
    let channel = warpzone_proto::net::endpoint(&addr.to_string())?
        .connect()
        .await?;
    Ok(pb::neat_service_client::NeatServiceClient::with_interceptor(channel, ClientHeaders))
}

fn history(dir: &Path) -> Result<Vec<GenerationLine>> {
    let text = std::fs::read_to_string(dir.join("checkpoints").join(HISTORY_FILE))?;
    Ok(text
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()?)
}

struct Learner {
    addr: SocketAddr,
    shared: warpzone_learner::Shared,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<
        Result<warpzone_learner::RunSummary, warpzone_learner::LearnerError>,
    >,
}

async fn start_learner(cfg: LearnerConfig) -> Result<Learner> {
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let shared = warpzone_learner::Shared::new();
    let (stop, rx) = watch::channel(false);
    let task = tokio::spawn(warpzone_learner::run_neat(
        cfg,
        warpzone_learner::Listeners {
            weights: listener,
            metrics: None,
        },
        shared.clone(),
        stop_future(&rx),
    ));
    Ok(Learner {
        addr,
        shared,
        stop,
        task,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn neat_learner_and_actor_on_loopback_survive_a_lost_lease_and_resume() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let rom = rom();
    let learner = start_learner(learner_cfg(dir.path(), 3, false)).await?;
    let mut raw = raw_client(learner.addr).await?;

    // Bad requests are refused with what is wrong; the service keeps serving.
    let e = raw
        .lease_genomes(pb::LeaseGenomesRequest {
            actor_id: "lost".into(),
            max_genomes: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("max_genomes is 0"), "{e}");
    // An actor that leases four genomes and dies without reporting.
    let lost = raw
        .lease_genomes(pb::LeaseGenomesRequest {
            actor_id: "lost".into(),
            max_genomes: 4,
        })
        .await?
        .into_inner();
    assert_eq!((lost.generation, lost.genomes.len()), (0, 4));
    assert_eq!(lost.lease_ms, 1000);
    let bad = |genome_id: u64, fitness: f64| pb::ReportFitnessRequest {
        actor_id: "lost".into(),
        generation: 0,
        results: vec![pb::GenomeResult {
            genome_id,
            fitness,
            ..Default::default()
        }],
    };
    let e = raw.report_fitness(bad(999, 1.0)).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(
        e.message().contains("genome 999 is not in generation 0"),
        "{e}"
    );
    let e = raw
        .report_fitness(bad(lost.genomes[0].genome_id, f64::NAN))
        .await
        .unwrap_err();
    assert!(e.message().contains("must be finite"), "{e}");

    // The real actor scores the rest, then the lost actor's four once its lease lapses.
    let stats = Arc::new(ActorStats::default());
    let (actor_stop_tx, actor_stop_rx) = watch::channel(false);
    let actor = tokio::spawn(warpzone_actor::run_neat_actor(
        actor_cfg(learner.addr),
        acting(),
        rom.clone(),
        stats.clone(),
        stop_future(&actor_stop_rx),
    ));
    // The actor stops by itself once the generation budget is spent.
    let summary = tokio::time::timeout(LIMIT, actor).await???;
    assert!(
        summary.agent_steps > 0 && summary.episodes >= 3 * POPULATION as u64,
        "{summary:?}"
    );
    let _ = actor_stop_tx.send(true);
    wait_for("three generations recorded", || {
        learner.shared.metrics.updates.get() >= 3
    })
    .await?;
    // The status RPC reports generations, not updates and losses.
    let status = warpzone_learner::status::StatusClient::connect(&learner.addr.to_string())
        .await?
        .status()
        .await?;
    assert_eq!(status.algorithm, "neat");
    assert!(status.generation >= 3 && status.species >= 1, "{status:?}");
    assert!(
        status.best_fitness.is_finite() && status.samples > 0,
        "{status:?}"
    );
    assert!(status.loss.is_nan(), "{status:?}");
    let h = history(dir.path())?;
    assert_eq!(
        h.iter().map(|l| l.generation).collect::<Vec<_>>(),
        [0, 1, 2]
    );
    assert!(
        h[0].reissued >= 4,
        "the lost lease went out again: {:?}",
        h[0].reissued
    );
    assert!(h.iter().all(|l| l.max_x.len() == POPULATION));
    // A late report from the lost actor is stale and ignored.
    let late = raw
        .report_fitness(pb::ReportFitnessRequest {
            actor_id: "lost".into(),
            generation: 0,
            results: vec![pb::GenomeResult {
                genome_id: lost.genomes[1].genome_id,
                fitness: 3.0,
                ..Default::default()
            }],
        })
        .await?
        .into_inner();
    assert_eq!((late.accepted, late.ignored, late.finished), (0, 1, true));
    let _ = learner.stop.send(true);
    let s = tokio::time::timeout(LIMIT, learner.task).await???;
    assert_eq!((s.updates, s.resumed_from), (3, None));

    // What the run left: checkpoint, best genome (a policy that plays), charts, scalars.
    let neat = dir.path().join("neat");
    for f in [
        "best-genome.png",
        "best-genome.svg",
        "fitness.png",
        "species.svg",
        "distances.png",
    ] {
        assert!(neat.join(f).is_file(), "{f} missing");
    }
    let best = GenomeFile::from_json(&std::fs::read(neat.join("best-genome.json"))?)?;
    let best_fitness = h.iter().map(|l| l.max_fitness).fold(f64::MIN, f64::max);
    assert_eq!(best.fitness, best_fitness);
    let policy = NeatPolicy::from_file(&best)?;
    assert_eq!(policy.num_actions(), 14);
    assert_eq!(policy.greedy(&[0u8; 208], 1)?.len(), 1);
    let tb = std::fs::read_dir(dir.path().join("tb"))?
        .next()
        .expect("event file")?
        .path();
    let tags: Vec<String> = warpzone_telemetry::read_events(&tb)?
        .iter()
        .flat_map(|e| {
            e.summary
                .iter()
                .flat_map(|s| s.value.iter().map(|v| v.tag.clone()))
        })
        .collect();
    for t in [
        "neat/max_fitness",
        "neat/mean_fitness",
        "neat/species",
        "neat/max_x",
    ] {
        assert!(tags.iter().any(|x| x == t), "{t} not in {tags:?}");
    }
    assert!(dir.path().join("checkpoints").join(POOL_FILE).is_file());

    // A restarted learner resumes at generation 3 and evolves the fourth.
    let learner = start_learner(learner_cfg(dir.path(), 4, true)).await?;
    // The learner loads its pool before it serves: a status answer comes after the load.
    let status = warpzone_learner::status::StatusClient::connect(&learner.addr.to_string())
        .await?
        .status()
        .await?;
    assert_eq!(status.generation, 3, "{status:?}");
    assert_eq!(learner.shared.metrics.updates.get(), 3);
    let stats = Arc::new(ActorStats::default());
    let (_keep, actor_stop) = watch::channel(false);
    let actor = tokio::spawn(warpzone_actor::run_neat_actor(
        actor_cfg(learner.addr),
        acting(),
        rom.clone(),
        stats,
        stop_future(&actor_stop),
    ));
    tokio::time::timeout(LIMIT, actor).await???;
    wait_for("the fourth generation recorded", || {
        learner.shared.metrics.updates.get() >= 4
    })
    .await?;
    let _ = learner.stop.send(true);
    let s = tokio::time::timeout(LIMIT, learner.task).await???;
    assert_eq!((s.updates, s.resumed_from), (4, Some(3)));
    let h = history(dir.path())?;
    assert_eq!(
        h.iter().map(|l| l.generation).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    Ok(())
}

/// Training under exploration noise: a genome's game depends on its generation and id, not
/// on which actor or env slot plays it (a re-leased genome scores the same), and the noise
/// does change the games.
#[test]
fn noisy_scores_follow_the_genome_not_the_actor() -> Result<()> {
    let rom = rom();
    let pool = warpzone_neat::Pool::new(
        warpzone_neat::NeatConfig {
            population: POPULATION,
            ..Default::default()
        },
        13 * 16,
        14,
        11,
    )?;
    let genomes: Vec<(u64, warpzone_neat::Genome)> = pool
        .genomes()
        .iter()
        .map(|m| (m.id, m.genome.clone()))
        .collect();
    let score = |epsilon: f64, num_envs: usize, order_reversed: bool| {
        let mut acting = acting();
        acting.rules.epsilon = epsilon;
        let mut cfg = actor_cfg("127.0.0.1:9".parse().expect("addr"));
        cfg.num_envs = num_envs;
        let mut g = genomes.clone();
        if order_reversed {
            g.reverse();
        }
        warpzone_actor::neat::score_genomes(&cfg, acting, &rom, g)
    };
    let noisy = score(0.3, 3, false)?;
    assert_eq!(noisy.len(), POPULATION);
    assert_eq!(
        noisy,
        score(0.3, 1, true)?,
        "the same genomes on other env slots"
    );
    let quiet = score(0.0, 3, false)?;
    assert_ne!(noisy, quiet, "epsilon 0.3 played the genomes' own games");
    Ok(())
}

/// A noisy run ends with the selection: the actor plays the hall of fame's games after the
/// last generation, then stops; the exported genome is the candidate with the best mean
/// fitness, saved with that mean, and `selection.json` shows every candidate's games.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_noisy_run_ends_by_exporting_the_hall_of_fame_genome_with_the_best_mean() -> Result<()> {
    const HALL: usize = 3;
    const GAMES: usize = 4;
    let dir = tempfile::tempdir()?;
    let mut cfg = learner_cfg(dir.path(), 2, false);
    cfg.neat.evaluation.epsilon = 0.2;
    cfg.neat.evolution.hall_of_fame = HALL;
    cfg.neat.selection_games = GAMES;
    let rules = cfg.neat.evaluation.clone();
    let learner = start_learner(cfg).await?;
    let stats = Arc::new(ActorStats::default());
    let (_keep, actor_stop) = watch::channel(false);
    let mut acting = acting();
    acting.rules = rules;
    let actor = tokio::spawn(warpzone_actor::run_neat_actor(
        actor_cfg(learner.addr),
        acting,
        rom(),
        stats,
        stop_future(&actor_stop),
    ));
    // The actor stops by itself once the selection is played.
    let summary = tokio::time::timeout(LIMIT, actor).await???;
    assert!(
        summary.episodes >= (2 * POPULATION + HALL * GAMES) as u64,
        "{summary:?}"
    );
    let neat = dir.path().join("neat");
    wait_for("the selection recorded", || {
        neat.join(SELECTION_FILE).is_file()
    })
    .await?;
    let _ = learner.stop.send(true);
    tokio::time::timeout(LIMIT, learner.task).await???;

    let sel: SelectionReport = serde_json::from_slice(&std::fs::read(neat.join(SELECTION_FILE))?)?;
    assert_eq!(sel.generation, 2);
    assert_eq!(sel.candidates.len(), HALL);
    assert!(sel.candidates.iter().all(|c| c.games == GAMES), "{sel:?}");
    let h = history(dir.path())?;
    let best_game = h.iter().map(|l| l.max_fitness).fold(f64::MIN, f64::max);
    assert_eq!(
        sel.candidates[0].training_fitness, best_game,
        "fittest game first"
    );
    let best_mean = sel
        .candidates
        .iter()
        .map(|c| c.mean_fitness)
        .fold(f64::MIN, f64::max);
    let chosen = sel
        .candidates
        .iter()
        .find(|c| c.id == sel.chosen)
        .expect("chosen is a candidate");
    assert_eq!(chosen.mean_fitness, best_mean);
    let file = GenomeFile::from_json(&std::fs::read(neat.join("best-genome.json"))?)?;
    assert_eq!(
        (file.genome_id, file.generation, file.fitness),
        (chosen.id, chosen.generation, best_mean)
    );
    // The noise made the candidates' games differ (else there is nothing to select on).
    assert!(
        sel.candidates.iter().any(|c| c.std_fitness > 0.0),
        "{sel:?}"
    );
    Ok(())
}
