//! The component subcommands: `replay-server`, `learner`, `actor`, `eval`, and the
//! component benchmarks. Each reads its section of the run configuration, binds where it
//! is told, prints `listening on ADDR` once it serves (so `train` and scripts can find
//! ports chosen with :0), and shuts down cleanly on Ctrl-C or SIGTERM.

use crate::config::{ConfigArgs, RunConfig};
use crate::env_cmd::load_rom;
use crate::rt::{runtime, shutdown_signal};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

async fn bind(addr: &str, what: &str) -> Result<tokio::net::TcpListener> {
    let l = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen on {addr} for {what}: is the port in use?"))?;
    // Refused here, before anyone is told it listens, when it would serve without auth.
    warpzone_proto::net::check_listen(warpzone_proto::net::current(), l.local_addr()?)
        .with_context(|| format!("{what} on {addr}"))?;
    Ok(l)
}

#[derive(Args, Debug)]
pub struct ReplayArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// gRPC address to serve on.
    #[arg(
        long,
        default_value = "127.0.0.1:50051",
        env = "WARPZONE_REPLAY_LISTEN"
    )]
    listen: String,
    /// Prometheus /metrics address (default: none).
    #[arg(long, env = "WARPZONE_REPLAY_METRICS")]
    metrics_listen: Option<String>,
    /// Folder for replay checkpoints (restored at start when present).
    #[arg(long)]
    checkpoint_dir: Option<PathBuf>,
}

pub fn replay_server(a: &ReplayArgs) -> Result<()> {
    let mut cfg = RunConfig::load(&a.config, Some("smoke"))?;
    if let Some(d) = &a.checkpoint_dir {
        cfg.replay.checkpoint.dir = Some(d.clone());
    }
    runtime()?.block_on(async {
        let listener = bind(&a.listen, "the replay server").await?;
        let metrics = match &a.metrics_listen {
            Some(m) => Some(bind(m, "replay metrics (--metrics-listen)").await?),
            None => None,
        };
        let stop = shutdown_signal();
        println!("replay-server listening on {}", listener.local_addr()?);
        if let Some(m) = &metrics {
            println!(
                "replay-server metrics on http://{}/metrics",
                m.local_addr()?
            );
        }
        let s = warpzone_replay::server::serve_with(cfg.replay, listener, metrics, stop).await?;
        tracing::info!(restored = s.restored_items, "replay server stopped");
        Ok(())
    })
}

#[derive(Args, Debug)]
pub struct LearnerArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Weight service address to serve on.
    #[arg(
        long,
        default_value = "127.0.0.1:50052",
        env = "WARPZONE_LEARNER_LISTEN"
    )]
    listen: String,
    /// Replay server to sample from (the DQN family; PPO learns from the actors' rollout
    /// segments and never dials it).
    #[arg(
        long,
        default_value = "http://127.0.0.1:50051",
        env = "WARPZONE_REPLAY_ADDR"
    )]
    replay_addr: String,
    /// Prometheus /metrics address (default: none).
    #[arg(long, env = "WARPZONE_LEARNER_METRICS")]
    metrics_listen: Option<String>,
    /// Folder for checkpoints, TensorBoard events and metrics.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue from the newest checkpoint in the run directory.
    #[arg(long)]
    resume: bool,
}

pub fn learner(a: &LearnerArgs) -> Result<()> {
    let mut cfg = RunConfig::load(&a.config, Some("smoke"))?;
    if let Some(d) = &a.run_dir {
        cfg.learner.checkpoint.dir = Some(d.join("checkpoints"));
        cfg.learner.metrics.log_dir = Some(d.join("tensorboard"));
    }
    if a.resume {
        cfg.learner.checkpoint.resume = true;
    }
    runtime()?.block_on(async {
        let weights = bind(&a.listen, "the weight service").await?;
        let metrics = match &a.metrics_listen {
            Some(m) => Some(bind(m, "learner metrics (--metrics-listen)").await?),
            None => None,
        };
        let stop = shutdown_signal();
        println!("learner listening on {}", weights.local_addr()?);
        let listeners = warpzone_learner::Listeners { weights, metrics };
        let s =
            warpzone_learner::run_with_replay(cfg.learner, &a.replay_addr, listeners, stop).await?;
        tracing::info!(
            updates = s.updates,
            version = s.weights_version,
            "learner stopped"
        );
        Ok(())
    })
}

#[derive(Args, Debug)]
pub struct ActorArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Replay server to stream to (also WARPZONE_REPLAY_ADDR).
    #[arg(long)]
    replay_addr: Option<String>,
    /// Learner weight service (also WARPZONE_LEARNER_ADDR).
    #[arg(long)]
    learner_addr: Option<String>,
    /// This actor's index i of `--actors N` (Ape-X epsilon), or `auto`: a replica that
    /// knows no index (compose `--scale`) takes its name from the host name and its index
    /// from a hash of it.
    #[arg(long, env = "WARPZONE_ACTOR_INDEX")]
    index: Option<String>,
    /// Unique name of this actor in the run (default: actor-INDEX; the host name with
    /// `--index auto`).
    #[arg(long, env = "WARPZONE_ACTOR_NAME")]
    name: Option<String>,
    /// Number of actors N.
    #[arg(long, env = "WARPZONE_ACTORS")]
    actors: Option<usize>,
    /// Append one JSON line per episode here.
    #[arg(long)]
    episodes_log: Option<PathBuf>,
    /// Prometheus /metrics address (default: none).
    #[arg(long, env = "WARPZONE_ACTOR_METRICS")]
    metrics_listen: Option<String>,
}

pub fn actor(rom: Option<&Path>, a: &ActorArgs) -> Result<()> {
    let mut cfg = RunConfig::load(&a.config, Some("smoke"))?;
    if let Some(r) = &a.replay_addr {
        cfg.actor.replay_addr = r.clone();
    }
    if let Some(l) = &a.learner_addr {
        cfg.actor.learner_addr = l.clone();
    }
    if let Some(n) = a.actors {
        cfg.actor.actors = n;
    }
    match a.index.as_deref() {
        None => {}
        Some("auto") => {
            let host = host_name()?;
            cfg.actor.actor_index = auto_index(&host, cfg.actor.actors);
            cfg.actor.name = Some(host);
        }
        Some(i) => {
            cfg.actor.actor_index = i
                .parse()
                .with_context(|| format!("--index {i:?} is neither a number nor `auto`"))?;
        }
    }
    if let Some(n) = &a.name {
        cfg.actor.name = Some(n.clone());
    }
    if let Some(p) = &a.episodes_log {
        cfg.actor.episodes_log = Some(p.clone());
    }
    cfg.actor.validate().context("invalid [actor] section")?;
    let rom = load_rom(rom)?;
    let neat = (cfg.learner.algorithm == warpzone_learner::config::Algorithm::Neat).then(|| {
        warpzone_actor::NeatActing {
            rules: cfg.learner.neat.evaluation.clone(),
            encoding: cfg.learner.neat.encoding,
        }
    });
    runtime()?.block_on(async {
        let stats = std::sync::Arc::new(warpzone_actor::ActorStats::default());
        let metrics = serve_metrics(
            a.metrics_listen.as_deref(),
            "actor",
            warpzone_actor::metrics::registry(stats.clone()),
        )
        .await?;
        let s = match neat {
            // The run's [learner] says which kind of actor this is: a NEAT learner serves
            // genomes, not weights.
            Some(acting) => {
                warpzone_actor::run_neat_actor(cfg.actor, acting, rom, stats, shutdown_signal())
                    .await?
            }
            None => {
                warpzone_actor::run_actor_with(cfg.actor, rom, stats, shutdown_signal()).await?
            }
        };
        if let Some(m) = metrics {
            m.abort();
        }
        tracing::info!(summary = ?s, "actor stopped");
        Ok(())
    })
}

/// Serves `registry` on `/metrics` at `addr` when one is given (`--metrics-listen`); the
/// caller aborts the returned task once its component has stopped.
async fn serve_metrics(
    addr: Option<&str>,
    component: &str,
    registry: warpzone_telemetry::metrics::Registry,
) -> Result<Option<tokio::task::JoinHandle<()>>> {
    let Some(addr) = addr else {
        return Ok(None);
    };
    let l = bind(addr, &format!("{component} metrics (--metrics-listen)")).await?;
    println!("{component} metrics on http://{}/metrics", l.local_addr()?);
    Ok(Some(tokio::spawn(warpzone_telemetry::metrics::serve(
        l,
        std::sync::Arc::new(registry),
        std::future::pending(),
    ))))
}

/// This machine's (or container's) host name.
fn host_name() -> Result<String> {
    let from_kernel = std::fs::read_to_string("/proc/sys/kernel/hostname").ok();
    from_kernel
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .context("--index auto needs a host name, and none is set: pass --index N --name NAME")
}

/// An index in `0..actors` from a name: replicas spread over the Ape-X epsilons without
/// coordinating (two may share one, which only makes their exploration alike).
fn auto_index(name: &str, actors: usize) -> usize {
    (warpzone_actor::config::name_hash(name) % actors.max(1) as u64) as usize
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Evaluate a run made by `warpzone train` or `warpzone experiment run` as it was
    /// trained: its config.toml and the weights it scored best (eval/best.safetensors, else
    /// the learner's best, else the newest checkpoint).
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["from", "checkpoint", "policy", "preset", "config", "set"])]
    run: Option<PathBuf>,
    /// Fetch weights from a running learner, e.g. http://127.0.0.1:50052.
    #[arg(long, conflicts_with_all = ["checkpoint", "policy"])]
    from: Option<String>,
    /// With --from: wait for this weight version.
    #[arg(long, requires = "from")]
    version: Option<u64>,
    /// Evaluate exported weights or a learner checkpoint file.
    #[arg(long, conflicts_with = "policy")]
    checkpoint: Option<PathBuf>,
    /// `random` evaluates the random baseline.
    #[arg(long)]
    policy: Option<String>,
    /// Episodes to run.
    #[arg(long)]
    episodes: Option<usize>,
    /// Comma-separated stages, e.g. 1-1,1-2 (default: the config's env stage).
    #[arg(long)]
    stages: Option<String>,
    /// Exploration during evaluation.
    #[arg(long)]
    epsilon: Option<f64>,
    /// Baseline report (JSON) for the t-test (default: a random agent run alongside).
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// Folder for report.json, report.md, plots and GIFs (default: eval-report, or
    /// RUN_DIR/eval-report with --run).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Keep evaluating new weight versions (every Nth) until stopped.
    #[arg(long)]
    continuous: Option<u64>,
    /// Prometheus /metrics address (default: none).
    #[arg(long, env = "WARPZONE_EVAL_METRICS")]
    metrics_listen: Option<String>,
}

pub fn eval(rom: Option<&Path>, a: &EvalArgs) -> Result<()> {
    use warpzone_actor::eval::{Baseline, Continuous, PolicySource, parse_stages};
    let (mut e, default_out) = match &a.run {
        Some(run) => (crate::watch::run_eval_config(run)?, run.join("eval-report")),
        None => (
            RunConfig::load(&a.config, Some("smoke"))?.eval,
            PathBuf::from("eval-report"),
        ),
    };
    let out = a.out.clone().unwrap_or(default_out);
    e.policy = match (&a.from, &a.checkpoint, a.policy.as_deref()) {
        (Some(addr), _, _) => PolicySource::Learner {
            addr: addr.clone(),
            version: a.version,
        },
        (None, Some(p), _) => PolicySource::Checkpoint { path: p.clone() },
        (None, None, Some("random")) => PolicySource::Random,
        (None, None, Some(other)) => {
            anyhow::bail!(
                "--policy '{other}' is not known: use --policy random, --from URL or --checkpoint FILE"
            )
        }
        (None, None, None) => e.policy,
    };
    if let Some(n) = a.episodes {
        e.episodes = n;
    }
    if let Some(s) = &a.stages {
        e.stages = parse_stages(s)?;
    }
    if let Some(x) = a.epsilon {
        e.epsilon = x;
    }
    if let Some(b) = &a.baseline {
        e.baseline = Baseline::Report { path: b.clone() };
    }
    if let Some(n) = a.continuous {
        e.continuous = Some(Continuous {
            every_nth: n.max(1),
            tensorboard_dir: Some(out.join("tensorboard")),
            max_evaluations: None,
        });
    }
    e.out_dir = Some(out.clone());
    let rom = load_rom(rom)?;
    runtime()?.block_on(async {
        let metrics = warpzone_actor::eval::EvalMetrics::default();
        let server =
            serve_metrics(a.metrics_listen.as_deref(), "evaluator", metrics.registry()).await?;
        let r = warpzone_actor::eval::run_eval_with(e, rom, &metrics, shutdown_signal()).await;
        if let Some(m) = server {
            m.abort();
        }
        let r = r?;
        println!(
            "{} episodes: reward {:.1} +- {:.1}, final x {:.0}, win rate {:.2}; report in {}",
            r.episodes,
            r.reward.mean,
            r.reward.std,
            r.final_x.mean,
            r.win_rate,
            out.display()
        );
        Ok(())
    })
}

#[derive(Args, Debug)]
pub struct BenchReplayArgs {
    /// Concurrent inserting actor clients.
    #[arg(long, default_value_t = 2)]
    actors: usize,
    /// Seconds to measure.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Transitions per sampled batch.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// What the actors send: `game` frames recorded from the emulator first (needs the ROM),
    /// or `synthetic` Mario-like frames drawn without it.
    #[arg(long, value_enum, default_value_t = BenchFrames::Game)]
    frames: BenchFrames,
    /// Also write the frames the actors send to this file (raw 84x84 uint8 frames one after
    /// another), for `scripts/bench/reverb_peer.py --frames`: both then serve the same items.
    #[arg(long, value_name = "FILE")]
    frames_out: Option<PathBuf>,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchFrames {
    Game,
    Synthetic,
}

/// Game frames the replay bench's actors send: 84x84 grey observations of a mostly
/// right-running random policy, episodes restarting as they end.
const BENCH_FRAMES: usize = 1024;

fn record_bench_frames(rom: &warpzone_emu::Rom, n: usize) -> Result<Vec<Vec<u8>>> {
    let mut env = warpzone_env::MarioEnv::new(rom, warpzone_env::EnvConfig::default())
        .context("starting the env to record bench frames")?;
    env.reset().context("resetting the env")?;
    let actions = env.actions().len() as u64;
    let mut state = 0x5EED_u64;
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let r = state >> 33;
        // Mostly run right (action 1 of every set) so frames come from across the level.
        let action = if r.is_multiple_of(3) {
            (r >> 8) % actions
        } else {
            1 % actions
        };
        let step = env.step(action as usize).context("stepping the env")?;
        out.push(env.latest_frame().to_vec());
        if step.done() {
            env.reset().context("resetting the env")?;
        }
    }
    Ok(out)
}

pub fn bench_replay(rom: Option<&Path>, a: &BenchReplayArgs) -> Result<()> {
    let pool = match a.frames {
        BenchFrames::Game => {
            let rom = load_rom(rom).context(
                "the replay bench records game frames for its actors; pass --frames synthetic to run without the ROM",
            )?;
            eprintln!("recording {BENCH_FRAMES} game frames for the actors");
            warpzone_replay::bench::FramePool {
                kind: "game".into(),
                frames: std::sync::Arc::new(record_bench_frames(&rom, BENCH_FRAMES)?),
            }
        }
        BenchFrames::Synthetic => warpzone_replay::bench::FramePool::synthetic(BENCH_FRAMES),
    };
    if let Some(path) = &a.frames_out {
        std::fs::write(path, pool.frames.concat())
            .with_context(|| format!("writing the bench frames to {}", path.display()))?;
    }
    let frame_pool = Some(pool);
    let opts = warpzone_replay::bench::BenchOptions {
        actors: a.actors,
        duration_s: a.seconds,
        batch_size: a.batch,
        frame_pool,
        ..Default::default()
    };
    let r = warpzone_replay::bench::run(&opts)?;
    print_report(&r, 28, a.json)
}

#[derive(Args, Debug)]
pub struct BenchSoakArgs {
    /// Concurrent inserting actor clients.
    #[arg(long, default_value_t = 64)]
    actors: usize,
    /// Env streams each actor sends over its one insert stream.
    #[arg(long, default_value_t = 4)]
    envs: usize,
    /// Idle gRPC connections held open during the loaded phase.
    #[arg(long, default_value_t = 1000)]
    idle: usize,
    /// Seconds of the loaded phase (with the idle connections).
    #[arg(long, default_value_t = 600.0)]
    seconds: f64,
    /// Seconds of the unloaded phase before it, the rates' baseline.
    #[arg(long, default_value_t = 60.0)]
    baseline_seconds: f64,
    /// Most seconds of warm-up before the baseline (it ends once the table is full).
    #[arg(long, default_value_t = 60.0)]
    warmup_seconds: f64,
    /// Transitions per sampled batch.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// The server's table capacity in transitions.
    #[arg(long, default_value_t = 200_000)]
    capacity: usize,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

/// `warpzone bench soak`: starts the replay server as a child process (so its memory is
/// its own), runs [`warpzone_replay::soak`] against it, prints the report and fails when an
/// acknowledged transition was lost.
pub fn bench_soak(a: &BenchSoakArgs) -> Result<()> {
    // Both ends hold one descriptor per connection; the child inherits the raised limit.
    let limit = warpzone_replay::soak::raise_open_files_limit()?;
    let needed = (a.idle + a.actors) as u64 + 256;
    anyhow::ensure!(
        limit >= needed,
        "the open-file limit is {limit}, but {} idle connections and {} actors need about \
         {needed}: raise the hard limit (ulimit -Hn) or pass a smaller --idle",
        a.idle,
        a.actors
    );
    let server = SoakServer::spawn(a)?;
    eprintln!(
        "bench soak: replay server pid {} on {}; {} actors x {} envs and a sampler, \
         {:.0} s alone, then {:.0} s beside {} idle connections",
        server.child.id(),
        server.addr,
        a.actors,
        a.envs,
        a.baseline_seconds,
        a.seconds,
        a.idle
    );
    let opts = warpzone_replay::soak::SoakOptions {
        actors: a.actors,
        envs_per_actor: a.envs,
        idle: a.idle,
        baseline_s: a.baseline_seconds,
        loaded_s: a.seconds,
        warmup_s: a.warmup_seconds,
        batch_size: a.batch,
        ..Default::default()
    };
    let target = warpzone_replay::soak::SoakTarget {
        addr: server.addr.clone(),
        pid: Some(server.child.id()),
    };
    let r = warpzone_replay::soak::run(&target, &opts);
    server.stop()?;
    let r = r?;
    print_report(&r, 20, a.json)?;
    anyhow::ensure!(
        r.pass_no_loss,
        "the server acknowledged {} transitions but counts {} inserts: {} accepted transitions \
         were lost; see the server's log above",
        r.acked_transitions,
        r.server_inserts,
        r.lost_transitions
    );
    Ok(())
}

/// The soak's replay server: this binary's `replay-server`, a child process on a free port.
struct SoakServer {
    child: std::process::Child,
    addr: String,
}

impl SoakServer {
    /// Starts it with 4 stacked 84x84 pixel frames (the Nature DQN's observation, named
    /// here because ddqn-1-1's pixels are smaller), prioritised sampling and no ratio
    /// between inserts and samples (an error buffer nothing reaches: the MinSize limiter
    /// `bench replay` uses), and waits for its `listening on` line.
    fn spawn(a: &BenchSoakArgs) -> Result<Self> {
        use std::io::BufRead as _;
        let exe =
            crate::self_exe::warpzone_exe().context("finding this binary to run replay-server")?;
        let settings = [
            "env.observation=\"pixels\"".into(),
            "env.width=84".into(),
            "env.height=84".into(),
            "env.crop_rows=[0,0]".into(),
            "env.stack=4".into(),
            // The server's default byte budget, not the 1 GB ddqn-1-1 sets for its smaller
            // frames: the soak's table holds `capacity` items of these.
            format!(
                "replay.byte_budget={}",
                warpzone_replay::config::ReplayConfig::default().byte_budget
            ),
            format!("replay.capacity={}", a.capacity),
            format!("replay.max_open_streams={}", (a.actors * a.envs).max(1024)),
            format!("replay.max_streams_per_connection={}", a.envs.max(256)),
            "sampling.prioritized=true".into(),
            format!("sampling.min_size={}", a.capacity.min(1000)),
            "sampling.samples_per_insert=1.0".into(),
            "sampling.error_buffer=1.0e15".into(),
        ];
        let mut cmd = std::process::Command::new(exe);
        cmd.args([
            "replay-server",
            "--listen",
            "127.0.0.1:0",
            "--preset",
            "ddqn-1-1",
        ]);
        for s in &settings {
            cmd.arg("--set").arg(s);
        }
        if std::env::var_os("RUST_LOG").is_none() {
            // Its warnings and errors only: the soak's progress is what the terminal shows.
            cmd.env("RUST_LOG", "warn");
        }
        cmd.stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit());
        let mut child = cmd.spawn().context("starting the replay server")?;
        let stdout = child
            .stdout
            .take()
            .context("the replay server has no stdout")?;
        let (tx, rx) = std::sync::mpsc::channel();
        // Reads its stdout to the end, so it never blocks writing there.
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if let Some(addr) = line.strip_prefix("replay-server listening on ") {
                    let _ = tx.send(addr.trim().to_owned());
                }
            }
        });
        let mut server = SoakServer {
            child,
            addr: String::new(),
        };
        server.addr = rx
            .recv_timeout(std::time::Duration::from_secs(120))
            .map_err(|_| match server.child.try_wait() {
                Ok(Some(status)) => anyhow::anyhow!(
                    "the replay server exited ({status}) before listening; its error is above"
                ),
                _ => anyhow::anyhow!("the replay server did not report its address in 120 s"),
            })?;
        Ok(server)
    }

    /// Stops it as Ctrl-C would (SIGTERM), killing it if it is not gone within 30 s.
    fn stop(mut self) -> Result<()> {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill only sends a signal, to the child this struct owns and has not reaped.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while std::time::Instant::now() < deadline {
            if let Some(status) = self.child.try_wait()? {
                anyhow::ensure!(status.success(), "the replay server stopped with {status}");
                return Ok(());
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        anyhow::bail!("the replay server did not stop within 30 s of SIGTERM; killed it")
    }
}

impl Drop for SoakServer {
    fn drop(&mut self) {
        // However the soak ends, the server does not outlive it.
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Prints a benchmark report as aligned `key: value` lines, and as one JSON line last
/// when `json` is set (what the peer scripts and `scripts/bench/ab.py` read).
fn print_report(r: &impl serde::Serialize, width: usize, json: bool) -> Result<()> {
    let v = serde_json::to_value(r)?;
    if let Some(o) = v.as_object() {
        for (k, x) in o {
            println!("{k:>width$}: {x}");
        }
    }
    if json {
        println!("{v}");
    }
    Ok(())
}

/// What both learner benchmarks (`bench learner`, `bench ppo`) take.
#[derive(Args, Debug)]
pub struct LearnerBenchCommon {
    /// cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Seconds to measure (at least one pass runs).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// libtorch intra-op threads (default: all cores).
    #[arg(long)]
    threads: Option<i32>,
    /// Also run the PyTorch peer (scripts/bench/learner_peer.py or ppo_peer.py) with this
    /// python.
    #[arg(long)]
    peer_python: Option<PathBuf>,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
pub struct BenchLearnerArgs {
    #[command(flatten)]
    common: LearnerBenchCommon,
    /// Batch size (32 and 256 are the reported ones).
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Mixed precision on CUDA.
    #[arg(long)]
    amp: bool,
}

pub fn bench_learner(a: &BenchLearnerArgs) -> Result<()> {
    let c = &a.common;
    let opts = warpzone_learner::bench::BenchOptions {
        device: c.device.clone(),
        batch: a.batch,
        seconds: c.seconds,
        threads: c.threads,
        peer_python: c.peer_python.clone(),
        amp: a.amp,
        ..Default::default()
    };
    let r = warpzone_learner::bench::run(&opts)?;
    print_report(&r, 20, c.json)
}

#[derive(Args, Debug)]
pub struct BenchPpoArgs {
    #[command(flatten)]
    common: LearnerBenchCommon,
    /// Steps per pass (segments of 128; the ppo preset's 8 envs x 128).
    #[arg(long, default_value_t = 1024)]
    steps: usize,
    /// Steps per minibatch.
    #[arg(long, default_value_t = 256)]
    minibatch: usize,
}

pub fn bench_ppo(a: &BenchPpoArgs) -> Result<()> {
    let c = &a.common;
    let opts = warpzone_learner::bench::ppo::PpoBenchOptions {
        device: c.device.clone(),
        steps: a.steps,
        minibatch: a.minibatch,
        seconds: c.seconds,
        threads: c.threads,
        peer_python: c.peer_python.clone(),
        ..Default::default()
    };
    eprintln!(
        "bench ppo: {} s of one-epoch passes over {} steps{}",
        c.seconds,
        a.steps,
        if c.peer_python.is_some() {
            ", then the pytorch peer for as long"
        } else {
            ""
        }
    );
    let r = warpzone_learner::bench::ppo::run(&opts)?;
    print_report(&r, 20, c.json)
}

#[derive(Args, Debug)]
pub struct BenchActorArgs {
    /// Envs per actor (one batched forward for all of them).
    #[arg(long, default_value_t = 16)]
    envs: usize,
    /// Seconds to measure per model.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

pub fn bench_actor(rom: Option<&Path>, a: &BenchActorArgs) -> Result<()> {
    let rom = load_rom(rom)?;
    let opts = warpzone_actor::bench::BenchOptions {
        num_envs: a.envs,
        seconds: a.seconds,
        ..Default::default()
    };
    let r = warpzone_actor::bench::run(&opts, &rom)?;
    let json = serde_json::to_value(&r)?;
    println!("{}", serde_json::to_string_pretty(&json)?);
    if a.json {
        println!("{json}");
    }
    Ok(())
}
