//! `warpzone train`: the main job on one machine. Starts a replay server, a learner, K actor
//! processes and an evaluator as child processes of this binary, talking real gRPC over
//! loopback; shows progress; on Ctrl-C, SIGTERM or the time limit stops them in order
//! (evaluator and actors, then the learner and the replay server, which checkpoint).

use crate::config::{ConfigArgs, RunConfig};
use crate::env_cmd::load_rom;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Continue a run: its resolved config, learner checkpoint and replay checkpoint.
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// Stop after this many minutes (default: the config's run.minutes; 0 runs until Ctrl-C).
    #[arg(long)]
    minutes: Option<f64>,
    /// Actor processes (default: the config's run.actors; 0 means one per core).
    #[arg(long)]
    actors: Option<usize>,
}

struct Proc {
    name: String,
    child: Child,
}

impl Proc {
    fn signal(&self, sig: i32) {
        if let Ok(pid) = i32::try_from(self.child.id()) {
            // SAFETY: kill(2) on the pid of a child we spawned and have not reaped.
            unsafe {
                libc::kill(pid, sig);
            }
        }
    }

    /// Asks the process to stop and waits up to `grace`, then kills it.
    fn stop(&mut self, grace: Duration) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        self.signal(libc::SIGTERM);
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!(process = %self.name, "did not stop in time; killing it");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `warpzone <args>` with stderr to a log file; if `wait_addr`, reads stdout until
/// the `listening on ADDR` line and returns the address.
fn spawn(
    name: &str,
    args: &[String],
    log: &Path,
    wait_addr: bool,
    rom: &Path,
) -> Result<(Proc, Option<String>)> {
    spawn_nice(name, args, log, wait_addr, rom, 0)
}

/// [`spawn`] at a lower scheduling priority (`nice` added to this process's).
fn spawn_nice(
    name: &str,
    args: &[String],
    log: &Path,
    wait_addr: bool,
    rom: &Path,
    nice: i32,
) -> Result<(Proc, Option<String>)> {
    let exe = std::env::current_exe().context("cannot find the warpzone binary")?;
    let log_file =
        std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut cmd = Command::new(exe);
    cmd.args(args)
        .env("WARPZONE_ROM", rom)
        .stdin(Stdio::null())
        .stdout(if wait_addr {
            Stdio::piped()
        } else {
            Stdio::from(log_file.try_clone()?)
        })
        .stderr(Stdio::from(log_file))
        // Own process group: a terminal's Ctrl-C reaches only `train`, which then stops
        // the children in order.
        .process_group(0);
    if nice != 0 {
        // SAFETY: the closure runs between fork and exec and only calls nice(2), which is
        // async-signal-safe; its failure (errno) is ignored: the child then runs unniced.
        unsafe {
            cmd.pre_exec(move || {
                libc::nice(nice);
                Ok(())
            });
        }
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    let mut addr = None;
    if wait_addr {
        let out = child.stdout.take().context("child stdout")?;
        let mut lines = BufReader::new(out).lines();
        for line in lines.by_ref() {
            let line = line?;
            if let Some(a) = line.split("listening on ").nth(1) {
                addr = Some(a.trim().to_owned());
                break;
            }
        }
        if addr.is_none() {
            let _ = child.wait();
            bail!(
                "{name} exited before it started serving; see {}",
                log.display()
            );
        }
        // Keep draining stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
    }
    Ok((
        Proc {
            name: name.to_owned(),
            child,
        },
        addr,
    ))
}

/// Scrapes one gauge or counter from Prometheus text.
fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut s =
        std::net::TcpStream::connect_timeout(&addr.parse().ok()?, Duration::from_secs(1)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").ok()?;
    let mut body = String::new();
    std::io::Read::read_to_string(&mut s, &mut body).ok()?;
    body.split_once("\r\n\r\n").map(|(_, b)| b.to_owned())
}

#[derive(Default)]
struct EpisodeTail {
    offsets: Vec<u64>,
    episodes: u64,
    best_x: u64,
    flags: u64,
    frames: u64,
}

impl EpisodeTail {
    /// Reads lines appended to the actors' episode logs since the last call.
    fn poll(&mut self, logs: &[PathBuf]) {
        self.offsets.resize(logs.len(), 0);
        for (p, off) in logs.iter().zip(self.offsets.iter_mut()) {
            let Ok(mut f) = std::fs::File::open(p) else {
                continue;
            };
            use std::io::{Read, Seek, SeekFrom};
            if f.seek(SeekFrom::Start(*off)).is_err() {
                continue;
            }
            let mut buf = String::new();
            if f.read_to_string(&mut buf).is_err() {
                continue;
            }
            // Only whole lines; a partial last line is read next time.
            let whole = buf.rfind('\n').map_or(0, |i| i + 1);
            *off += whole as u64;
            for line in buf[..whole].lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                self.episodes += 1;
                let x = v.get("max_x").and_then(|x| x.as_u64()).unwrap_or(0);
                self.best_x = self.best_x.max(x);
                if v.get("flag").and_then(|f| f.as_bool()) == Some(true) {
                    self.flags += 1;
                }
                self.frames += v.get("frames").and_then(|f| f.as_u64()).unwrap_or(0);
            }
        }
    }
}

/// Actor processes and learner threads for `cores` cores. The learner and the actors share
/// the machine: with a CPU learner, half the cores each (libtorch on every core would
/// starve the actors, and the replay ratio makes each wait for the other); with a GPU
/// learner, two cores for it and the replay server, the rest act.
fn split_cores(cores: usize, actors: usize, gpu: bool) -> (usize, i32) {
    let cores = cores.max(1);
    let auto = if gpu {
        cores.saturating_sub(2).max(1)
    } else {
        (cores / 2).max(1)
    };
    let actors = if actors == 0 { auto } else { actors };
    let learner = if gpu {
        2
    } else {
        cores.saturating_sub(actors).max(1)
    };
    (actors, learner as i32)
}

fn run_name(args: &ConfigArgs) -> String {
    let base = args
        .preset
        .clone()
        .or_else(|| {
            args.config
                .as_ref()
                .and_then(|p| p.file_stem())
                .map(|s| s.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| "ddqn-1-1".to_owned());
    let secs = warpzone_common::time::unix_ms() / 1000;
    format!("{base}-{secs}")
}

pub fn train(rom_arg: Option<&Path>, a: &TrainArgs) -> Result<()> {
    let resuming = a.resume.is_some();
    let (mut cfg, run_dir) = match &a.resume {
        Some(dir) => {
            let path = dir.join("config.toml");
            let c = RunConfig::read(&path).with_context(|| {
                format!(
                    "cannot resume {}: no readable config.toml there",
                    dir.display()
                )
            })?;
            (c, dir.clone())
        }
        None => {
            let c = RunConfig::load(&a.config, Some("ddqn-1-1"))?;
            let name = c.run.name.clone().unwrap_or_else(|| run_name(&a.config));
            let dir = c.run.dir.join(name);
            (c, dir)
        }
    };
    if let Some(m) = a.minutes {
        cfg.run.minutes = m;
    }
    if let Some(k) = a.actors {
        cfg.run.actors = k;
    }
    // The ROM is checked here, once, with the clear errors of `doctor`.
    let verified = warpzone_common::rom::locate(rom_arg)?;
    load_rom(Some(&verified.path))?;
    let rom_path = std::fs::canonicalize(&verified.path)?;

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let gpu = cfg.learner.device.starts_with("cuda")
        || (cfg.learner.device == "auto" && warpzone_learner::torch_info().cuda_available);
    let (actors, learner_threads) = split_cores(cores, cfg.run.actors, gpu);
    if cfg.learner.threads.is_none() {
        cfg.learner.threads = Some(learner_threads);
    }
    for d in ["logs", "checkpoints", "tensorboard", "replay", "eval"] {
        std::fs::create_dir_all(run_dir.join(d))
            .with_context(|| format!("cannot create {}", run_dir.join(d).display()))?;
    }
    let logs = run_dir.join("logs");
    let episode_logs: Vec<PathBuf> = (0..actors)
        .map(|i| logs.join(format!("episodes-actor-{i}.jsonl")))
        .collect();
    cfg.replay.checkpoint.dir = Some(run_dir.join("replay"));
    cfg.replay.checkpoint.restore = true;
    cfg.learner.checkpoint.dir = Some(run_dir.join("checkpoints"));
    cfg.learner.checkpoint.resume = resuming;
    // The evaluator keeps the best version it scored, weights and report, in eval/: the
    // learner would only know a rolling mean of recent evaluation episodes and would save
    // the weights it holds when they arrive, which are newer than the ones evaluated.
    cfg.learner.checkpoint.keep_best = !cfg.run.evaluator;
    cfg.learner.metrics.log_dir = Some(run_dir.join("tensorboard"));
    cfg.eval.curves.episodes = episode_logs.clone();
    cfg.eval.curves.tensorboard_dir = Some(run_dir.join("tensorboard"));
    cfg.eval.report_to_learner = true;
    cfg.actor.actors = actors;
    cfg.resolve()?;
    let config_path = run_dir.join("config.toml");
    cfg.save(&config_path)?;
    let c = config_path.display().to_string();

    eprintln!(
        "warpzone train: run directory {} ({} actors, stage {}, device {})",
        run_dir.display(),
        actors,
        cfg.env.stage,
        cfg.learner.device
    );
    let mut procs: Vec<Proc> = Vec::new();
    let started = (|| -> Result<(String, String, String)> {
        let (p, replay) = spawn(
            "replay-server",
            &["replay-server", "--config", &c, "--listen", "127.0.0.1:0"].map(String::from),
            &logs.join("replay-server.log"),
            true,
            &rom_path,
        )?;
        procs.push(p);
        let replay = replay.context("replay address")?;
        let metrics = {
            let l = std::net::TcpListener::bind("127.0.0.1:0")?;
            l.local_addr()?.to_string()
        };
        let mut largs: Vec<String> = [
            "learner",
            "--config",
            &c,
            "--listen",
            "127.0.0.1:0",
            "--replay-addr",
            &format!("http://{replay}"),
            "--metrics-listen",
            &metrics,
        ]
        .map(String::from)
        .to_vec();
        if resuming {
            largs.push("--resume".into());
        }
        let (p, learner) = spawn(
            "learner",
            &largs,
            &logs.join("learner.log"),
            true,
            &rom_path,
        )?;
        procs.push(p);
        let learner = learner.context("learner address")?;
        for (i, log) in episode_logs.iter().enumerate() {
            let (p, _) = spawn(
                &format!("actor-{i}"),
                &[
                    "actor".to_owned(),
                    "--config".into(),
                    c.clone(),
                    "--replay-addr".into(),
                    format!("http://{replay}"),
                    "--learner-addr".into(),
                    format!("http://{learner}"),
                    "--index".into(),
                    i.to_string(),
                    "--actors".into(),
                    actors.to_string(),
                    "--episodes-log".into(),
                    log.display().to_string(),
                ],
                &logs.join(format!("actor-{i}.log")),
                false,
                &rom_path,
            )?;
            procs.push(p);
        }
        if cfg.run.evaluator {
            // Niced: on a small machine the evaluator takes what the actors and the learner
            // leave, instead of slowing training by a third.
            let (p, _) = spawn_nice(
                "evaluator",
                &[
                    "eval".to_owned(),
                    "--config".into(),
                    c.clone(),
                    "--from".into(),
                    format!("http://{learner}"),
                    "--continuous".into(),
                    "5".into(),
                    "--out".into(),
                    run_dir.join("eval").display().to_string(),
                ],
                &logs.join("evaluator.log"),
                false,
                &rom_path,
                10,
            )?;
            procs.push(p);
        }
        Ok((replay, learner, metrics))
    })();
    let (replay, learner, metrics) = match started {
        Ok(x) => x,
        Err(e) => {
            stop_all(&mut procs);
            return Err(e);
        }
    };
    eprintln!(
        "replay server {replay}, learner {learner}; logs in {}",
        logs.display()
    );

    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [libc::SIGINT, libc::SIGTERM] {
        let s = stop.clone();
        // A second Ctrl-C still works: the flag is simply set again.
        signal_flag(sig, s)?;
    }
    let limit = (cfg.run.minutes > 0.0).then(|| Duration::from_secs_f64(cfg.run.minutes * 60.0));
    let t0 = Instant::now();
    let mut tail = EpisodeTail::default();
    let rt = crate::services::runtime()?;
    let client = rt
        .block_on(warpzone_replay::client::ReplayClient::connect(format!(
            "http://{replay}"
        )))
        .ok();
    let tty = std::io::stderr().is_terminal();
    let every = Duration::from_secs_f64(cfg.run.progress_every_s);
    let mut last_print = Instant::now();
    let mut last_inserts = 0u64;
    let mut last_t = Instant::now();
    let mut failed = None;
    let mut tb = warpzone_telemetry::EventWriter::create(&run_dir.join("tensorboard"))
        .map_err(|e| tracing::warn!(error = %e, "no tensorboard scalars from train"))
        .ok();
    let budget_steps = cfg.run.max_agent_steps;
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        if limit.is_some_and(|l| t0.elapsed() >= l) {
            break;
        }
        match check_children(&mut procs, &logs, budget_steps.is_some()) {
            Children::Running => {}
            Children::BudgetDone => {
                eprintln!(
                    "\nthe actors took their {} agent steps",
                    budget_steps.unwrap_or(0)
                );
                break;
            }
            Children::Failed(f) => {
                failed = Some(f);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
        if last_print.elapsed() < every {
            continue;
        }
        last_print = Instant::now();
        tail.poll(&episode_logs);
        let info = client.as_ref().and_then(|c| rt.block_on(c.info()).ok());
        let m = http_get(&metrics, "/metrics").unwrap_or_default();
        let (size, inserts) = info.as_ref().map_or((0, 0), |i| (i.size, i.inserts_total));
        let dt = last_t.elapsed().as_secs_f64().max(1e-9);
        let steps_per_s = inserts.saturating_sub(last_inserts) as f64 / dt;
        last_inserts = inserts;
        last_t = Instant::now();
        let ratio = info.as_ref().and_then(|i| {
            warpzone_replay::table::realised_ratio(i.samples_total, i.inserts_total, i.min_size)
        });
        if let (Some(w), Some(r)) = (tb.as_mut(), ratio) {
            // Step: transitions inserted, the run's agent steps (the x axis that compares
            // runs on different hardware).
            let _ = w.scalars(
                inserts,
                &[
                    ("replay/samples_per_insert", r),
                    ("replay/size", size as f64),
                    ("perf/agent_steps_per_s", steps_per_s),
                ],
            );
            let _ = w.flush();
        }
        let line = format!(
            "[{}] {:>6.0} steps/s {:>6.0} frames/s | ep {} best x {} flags {} | upd {:.0} loss {:.4} | replay {} spi {} | v{:.0}",
            clock(t0.elapsed(), limit),
            steps_per_s,
            steps_per_s * cfg.env.frame_skip as f64,
            tail.episodes,
            tail.best_x,
            tail.flags,
            metric(&m, "warpzone_learner_updates_total").unwrap_or(0.0),
            metric(&m, "warpzone_learner_loss").unwrap_or(f64::NAN),
            size,
            ratio.map_or_else(|| "-".to_owned(), |r| format!("{r:.2}")),
            metric(&m, "warpzone_learner_weights_version").unwrap_or(0.0),
        );
        if tty {
            eprint!("\r{line}\x1b[K");
        } else {
            eprintln!("{line}");
        }
    }
    if tty {
        eprintln!();
    }
    eprintln!("stopping: evaluator and actors, then learner and replay server (they checkpoint)");
    stop_stage(&mut procs, 0);
    // With the actors stopped and flushed, replay and the learner hold the run's totals.
    tail.poll(&episode_logs);
    let summary = RunSummary {
        ended: match (&failed, stop.load(std::sync::atomic::Ordering::SeqCst)) {
            (Some(_), _) => "failed",
            (None, true) => "signal",
            (None, false) if limit.is_some_and(|l| t0.elapsed() >= l) => "time",
            (None, false) => "agent_steps",
        },
        elapsed_s: t0.elapsed().as_secs_f64(),
        episodes: tail.episodes,
        best_x: tail.best_x,
        flags: tail.flags,
        learner_updates: metric(
            &http_get(&metrics, "/metrics").unwrap_or_default(),
            "warpzone_learner_updates_total",
        ),
        replay: client
            .as_ref()
            .and_then(|c| rt.block_on(c.info()).ok())
            .map(|i| ReplaySummary {
                inserts_total: i.inserts_total,
                samples_total: i.samples_total,
                samples_per_insert: warpzone_replay::table::realised_ratio(
                    i.samples_total,
                    i.inserts_total,
                    i.min_size,
                ),
                target_samples_per_insert: i.target_samples_per_insert,
                error_buffer: i.error_buffer,
                min_size: i.min_size,
                insert_blocked_s: i.insert_blocked_seconds,
                sample_blocked_s: i.sample_blocked_seconds,
                restored_items: i.restored_items,
            }),
    };
    if let Some(r) = &summary.replay {
        eprintln!(
            "replay: {} transitions inserted, {} sampled, samples per insert {} (target {})",
            r.inserts_total,
            r.samples_total,
            r.samples_per_insert
                .map_or_else(|| "-".to_owned(), |x| format!("{x:.3}")),
            r.target_samples_per_insert
        );
    }
    stop_stage(&mut procs, 1);
    stop_stage(&mut procs, 2);
    write_summary(&run_dir, &summary);
    eprintln!(
        "run directory {}: config.toml, logs/, checkpoints/, tensorboard/, eval/; continue with `warpzone train --resume {}`",
        run_dir.display(),
        run_dir.display()
    );
    match failed {
        Some(f) => bail!("a component stopped unexpectedly: {f}"),
        None => Ok(()),
    }
}

enum Children {
    Running,
    /// Every actor stopped on its own after its share of `run.max_agent_steps`.
    BudgetDone,
    Failed(String),
}

/// Looks at the children without blocking. Actors that exit cleanly under an agent-step
/// budget are done; any other exit fails the run.
fn check_children(procs: &mut [Proc], logs: &Path, budget: bool) -> Children {
    let mut actors = 0;
    let mut actors_done = 0;
    for p in procs.iter_mut() {
        let is_actor = p.name.starts_with("actor-");
        actors += usize::from(is_actor);
        match p.child.try_wait() {
            Ok(Some(status)) if is_actor && budget && status.success() => actors_done += 1,
            Ok(Some(status)) => {
                return Children::Failed(format!(
                    "{} exited ({status}); see {}",
                    p.name,
                    logs.join(format!("{}.log", p.name)).display()
                ));
            }
            _ => {}
        }
    }
    if actors > 0 && actors_done == actors {
        Children::BudgetDone
    } else {
        Children::Running
    }
}

fn clock(elapsed: Duration, limit: Option<Duration>) -> String {
    let fmt = |d: Duration| format!("{:02}:{:02}", d.as_secs() / 60, d.as_secs() % 60);
    match limit {
        Some(l) => {
            let frac = (elapsed.as_secs_f64() / l.as_secs_f64()).min(1.0);
            let filled = (frac * 20.0) as usize;
            format!(
                "{} {}{} {}",
                fmt(elapsed),
                "#".repeat(filled),
                "-".repeat(20 - filled),
                fmt(l)
            )
        }
        None => fmt(elapsed),
    }
}

/// What a run did, written to `summary.json` in its directory when `train` ends (read by
/// `warpzone experiment` and the tests).
#[derive(serde::Serialize)]
struct RunSummary {
    /// Why it ended: `agent_steps` (its budget), `time`, `signal` or `failed`.
    ended: &'static str,
    elapsed_s: f64,
    episodes: u64,
    best_x: u64,
    flags: u64,
    learner_updates: Option<f64>,
    replay: Option<ReplaySummary>,
}

#[derive(serde::Serialize)]
struct ReplaySummary {
    inserts_total: u64,
    samples_total: u64,
    /// Realised samples per insert past the burn-in.
    samples_per_insert: Option<f64>,
    target_samples_per_insert: f64,
    error_buffer: f64,
    min_size: u64,
    /// Seconds inserts (actors) waited on the rate limiter: the learner was behind.
    insert_blocked_s: f64,
    /// Seconds samples (the learner) waited: the actors were behind, or the burn-in.
    sample_blocked_s: f64,
    /// Transitions the replay server restored from its checkpoint at start (`--resume`).
    restored_items: u64,
}

fn write_summary(run_dir: &Path, s: &RunSummary) {
    let path = run_dir.join("summary.json");
    let text = serde_json::to_string_pretty(s).unwrap_or_default();
    if let Err(e) = std::fs::write(&path, text + "\n") {
        tracing::warn!(path = %path.display(), error = %e, "cannot write the run summary");
    }
}

/// Stops children in dependency order: consumers first, then the learner, then replay.
fn stop_all(procs: &mut [Proc]) {
    for stage in 0..3 {
        stop_stage(procs, stage);
    }
}

/// Stops one stage: 0 the actors and the evaluator, 1 the learner, 2 the replay server.
fn stop_stage(procs: &mut [Proc], stage: u8) {
    let order = |n: &str| match n {
        "replay-server" => 2,
        "learner" => 1,
        _ => 0,
    };
    for p in procs.iter().filter(|p| order(&p.name) == stage) {
        p.signal(libc::SIGTERM);
    }
    for p in procs.iter_mut().filter(|p| order(&p.name) == stage) {
        p.stop(Duration::from_secs(30));
    }
}

static STOP: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
    std::sync::OnceLock::new();

extern "C" fn on_signal(_: i32) {
    if let Some(s) = STOP.get() {
        s.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

fn signal_flag(sig: i32, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Result<()> {
    let _ = STOP.set(flag);
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    let r = unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    if r == libc::SIG_ERR {
        bail!("cannot install the handler for signal {sig}");
    }
    Ok(())
}
