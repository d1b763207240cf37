//! The children of `warpzone train`: each process with its role, started in dependency order,
//! watched while the run goes on, and stopped in stages (consumers, then the learner, then
//! the replay server). Also the SIGINT/SIGTERM flag that ends the watch.

use super::Plan;
use super::progress::Progress;
use anyhow::{Context, Result, bail};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What a child is to the run: it decides the child's command line, log file, priority and
/// when it is stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Role {
    Replay,
    Learner,
    Actor(usize),
    Evaluator,
}

/// The groups a run is stopped in, in this order: each stage's servers outlive their clients.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    /// The actors and the evaluator.
    Consumers,
    Learner,
    Replay,
}

impl Role {
    fn stage(self) -> Stage {
        match self {
            Role::Replay => Stage::Replay,
            Role::Learner => Stage::Learner,
            Role::Actor(_) | Role::Evaluator => Stage::Consumers,
        }
    }

    /// Servers print `listening on ADDR` on stdout once they serve; the children started
    /// after them need that address.
    fn serves(self) -> bool {
        matches!(self, Role::Replay | Role::Learner)
    }

    /// Added to this process's niceness.
    fn nice(self) -> i32 {
        match self {
            // On a small machine the evaluator takes what the actors and the learner leave,
            // instead of slowing training by a third.
            Role::Evaluator => 10,
            _ => 0,
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Replay => f.write_str("replay-server"),
            Role::Learner => f.write_str("learner"),
            Role::Actor(i) => write!(f, "actor-{i}"),
            Role::Evaluator => f.write_str("evaluator"),
        }
    }
}

struct Proc {
    role: Role,
    log: PathBuf,
    child: Child,
    /// Times this role was started again after it failed.
    restarts: u32,
}

/// Restarts of one actor after it failed, before its failure fails the run: a crash or an
/// OOM kill of one actor should not end a long run, a crash loop should.
const ACTOR_RESTARTS: u32 = 3;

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
        tracing::warn!(process = %self.role, "did not stop in time; killing it");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Where the servers listen, as the children after them and the progress lines reach them.
#[derive(Debug, Default)]
pub(super) struct Addrs {
    pub(super) replay: String,
    pub(super) learner: String,
    /// The learner's Prometheus endpoint.
    pub(super) metrics: String,
}

/// How the children stand, looked at without blocking.
enum Children {
    Running,
    /// Every actor stopped on its own after its share of `run.max_agent_steps`.
    BudgetDone,
    Failed(String),
}

/// The run's child processes, in the order they were started.
pub(super) struct Supervisor {
    procs: Vec<Proc>,
    pub(super) addrs: Addrs,
}

impl Supervisor {
    /// Starts every child of `plan`; if one cannot start, or `stop` is set meanwhile (a
    /// Ctrl-C during start-up), stops those already running.
    pub(super) fn start(plan: &Plan, rom: &Path, stop: &AtomicBool) -> Result<Self> {
        let mut sup = Supervisor {
            procs: Vec::new(),
            addrs: Addrs::default(),
        };
        match sup.start_in_order(plan, rom, stop) {
            Ok(()) => Ok(sup),
            Err(e) => {
                sup.stop(|| ());
                Err(e)
            }
        }
    }

    /// Each child's command line names the servers started before it.
    fn start_in_order(&mut self, plan: &Plan, rom: &Path, stop: &AtomicBool) -> Result<()> {
        let go_on = || {
            if stopped(stop) {
                bail!("stopped during start-up");
            }
            Ok(())
        };
        if plan.uses_replay() {
            self.addrs.replay = self
                .spawn(Role::Replay, plan, rom)?
                .context("replay address")?;
        }
        go_on()?;
        self.addrs.metrics = {
            let l = std::net::TcpListener::bind("127.0.0.1:0")?;
            l.local_addr()?.to_string()
        };
        self.addrs.learner = self
            .spawn(Role::Learner, plan, rom)?
            .context("learner address")?;
        for i in 0..plan.actors {
            go_on()?;
            self.spawn(Role::Actor(i), plan, rom)?;
        }
        go_on()?;
        if plan.uses_evaluator() {
            self.spawn(Role::Evaluator, plan, rom)?;
        }
        Ok(())
    }

    /// Starts `role` with its log in the run's logs/; returns a server's address.
    fn spawn(&mut self, role: Role, plan: &Plan, rom: &Path) -> Result<Option<String>> {
        let log = plan.logs.join(format!("{role}.log"));
        let args = plan.command(role, &self.addrs);
        let (child, addr) = spawn(role, &args, &log, rom, false)?;
        self.procs.push(Proc {
            role,
            log,
            child,
            restarts: 0,
        });
        Ok(addr)
    }

    /// The progress loop: until a signal, the time limit, the agent-step budget or a child
    /// that exits. Returns what went wrong when a child failed.
    pub(super) fn watch(
        &mut self,
        stop: &AtomicBool,
        progress: &mut Progress,
        plan: &Plan,
        rom: &Path,
    ) -> Option<String> {
        let budget_steps = plan.cfg.run.max_agent_steps;
        while !stop.load(Ordering::SeqCst) {
            if progress.clock.timed_out() {
                break;
            }
            match self.check(plan.has_budget(), plan, rom, progress) {
                Children::Running => {}
                Children::BudgetDone => {
                    progress.println(&match budget_steps {
                        Some(n) => format!("the actors took their {n} agent steps"),
                        None => "the actors are done: the generations and the final selection are played".to_owned(),
                    });
                    break;
                }
                Children::Failed(f) => return Some(f),
            }
            std::thread::sleep(Duration::from_millis(200));
            progress.tick();
        }
        None
    }

    /// Actors that exit cleanly under an agent-step budget are done; an actor that fails is
    /// started again, up to [`ACTOR_RESTARTS`] times; any other exit fails the run.
    fn check(&mut self, budget: bool, plan: &Plan, rom: &Path, progress: &Progress) -> Children {
        let mut actors = 0;
        let mut actors_done = 0;
        for p in self.procs.iter_mut() {
            let is_actor = matches!(p.role, Role::Actor(_));
            actors += usize::from(is_actor);
            match p.child.try_wait() {
                Ok(Some(status)) if is_actor && budget && status.success() => actors_done += 1,
                Ok(Some(status)) if is_actor && p.restarts < ACTOR_RESTARTS => {
                    p.restarts += 1;
                    progress.println(&format!(
                        "{} exited ({status}); restarting it ({} of {ACTOR_RESTARTS}); see {}",
                        p.role,
                        p.restarts,
                        p.log.display()
                    ));
                    let args = plan.command(p.role, &self.addrs);
                    match spawn(p.role, &args, &p.log, rom, true) {
                        Ok((child, _)) => p.child = child,
                        Err(e) => {
                            return Children::Failed(format!("cannot restart {}: {e:#}", p.role));
                        }
                    }
                }
                Ok(Some(status)) => {
                    return Children::Failed(format!(
                        "{} exited ({status}); see {}",
                        p.role,
                        p.log.display()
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

    /// Stops the children in dependency order. `between` runs once the actors and the
    /// evaluator have stopped (and flushed) and before the learner and the replay server
    /// stop: the one moment both hold the run's final totals.
    pub(super) fn stop<T>(&mut self, between: impl FnOnce() -> T) -> T {
        self.stop_stage(Stage::Consumers);
        let t = between();
        self.stop_stage(Stage::Learner);
        self.stop_stage(Stage::Replay);
        t
    }

    /// Signals the whole stage at once, so its members shut down in parallel, then waits.
    fn stop_stage(&mut self, stage: Stage) {
        for p in self.procs.iter().filter(|p| p.role.stage() == stage) {
            p.signal(libc::SIGTERM);
        }
        for p in self.procs.iter_mut().filter(|p| p.role.stage() == stage) {
            p.stop(Duration::from_secs(30));
        }
    }
}

/// Starts `warpzone <args>` as `role` with stderr to `log`; a server's stdout is read until
/// its `listening on ADDR` line, whose address is returned; other children's go to `log`.
/// A restarted child (`append`) adds to its log rather than replacing it.
fn spawn(
    role: Role,
    args: &[String],
    log: &Path,
    rom: &Path,
    append: bool,
) -> Result<(Child, Option<String>)> {
    let exe = crate::self_exe::warpzone_exe().context("cannot find the warpzone binary")?;
    let log_file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(log)
        .with_context(|| format!("cannot create {}", log.display()))?;
    let mut cmd = Command::new(exe);
    cmd.args(args)
        .env("WARPZONE_ROM", rom)
        .stdin(Stdio::null())
        .stdout(if role.serves() {
            Stdio::piped()
        } else {
            Stdio::from(log_file.try_clone()?)
        })
        .stderr(Stdio::from(log_file))
        // Own process group: a terminal's Ctrl-C reaches only `train`, which then stops
        // the children in order.
        .process_group(0);
    let nice = role.nice();
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs between fork and exec and only calls prctl(2), getppid(2)
    // and nice(2), which are async-signal-safe. With its own process group a child sees
    // no terminal signal, so it is told of `train`'s death instead (kill -9 included):
    // SIGTERM, the signal it stops gracefully on. A parent already gone before prctl took
    // effect is caught by the getppid check. nice's failure only leaves the child unniced.
    unsafe {
        cmd.pre_exec(move || {
            #[cfg(target_os = "linux")]
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                return Err(std::io::Error::other(
                    "warpzone train exited during start-up",
                ));
            }
            if nice != 0 {
                libc::nice(nice);
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("cannot start {role}"))?;
    let addr = if role.serves() {
        Some(listen_addr(role, &mut child, log)?)
    } else {
        None
    };
    Ok((child, addr))
}

/// Reads a server's stdout up to its `listening on ADDR` line.
fn listen_addr(role: Role, child: &mut Child, log: &Path) -> Result<String> {
    let out = child.stdout.take().context("child stdout")?;
    let mut lines = BufReader::new(out).lines();
    let mut addr = None;
    for line in lines.by_ref() {
        let line = line?;
        if let Some(a) = line.split("listening on ").nth(1) {
            addr = Some(a.trim().to_owned());
            break;
        }
    }
    let Some(addr) = addr else {
        let _ = child.wait();
        bail!(
            "{role} exited before it started serving; see {}",
            log.display()
        );
    };
    // Keep draining stdout so the child never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Ok(addr)
}

/// A flag that SIGINT and SIGTERM set (through `tokio::signal`, on a runtime of its own
/// that lives as long as the flag is watched); the watch loop ends when it is.
pub(super) struct StopSignals {
    flag: Arc<AtomicBool>,
    _rt: tokio::runtime::Runtime,
}

impl StopSignals {
    /// The flag, shared with whoever polls it.
    pub(super) fn flag(&self) -> &AtomicBool {
        &self.flag
    }
}

/// Installs the handlers now, so a Ctrl-C during start-up already counts.
pub(super) fn stop_on_signals() -> Result<StopSignals> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("train-signals")
        .enable_all()
        .build()
        .context("cannot start the signal runtime")?;
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let first = {
        let _in_rt = rt.enter();
        crate::rt::shutdown_signal()
    };
    rt.spawn(async move {
        first.await;
        set.store(true, Ordering::SeqCst);
        // A second Ctrl-C sets the flag again; the handlers stay installed.
        loop {
            crate::rt::shutdown_signal().await;
            set.store(true, Ordering::SeqCst);
        }
    });
    Ok(StopSignals { flag, _rt: rt })
}

/// Whether a signal asked the run to stop.
pub(super) fn stopped(stop: &AtomicBool) -> bool {
    stop.load(Ordering::SeqCst)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_name_their_process_and_log() {
        let names: Vec<String> = [Role::Replay, Role::Learner, Role::Actor(3), Role::Evaluator]
            .iter()
            .map(Role::to_string)
            .collect();
        assert_eq!(names, ["replay-server", "learner", "actor-3", "evaluator"]);
    }

    #[test]
    fn consumers_stop_first_then_learner_then_replay() {
        assert_eq!(Role::Actor(0).stage(), Stage::Consumers);
        assert_eq!(Role::Evaluator.stage(), Stage::Consumers);
        assert_eq!(Role::Learner.stage(), Stage::Learner);
        assert_eq!(Role::Replay.stage(), Stage::Replay);
        assert!(Role::Replay.serves() && Role::Learner.serves());
        assert!(!Role::Actor(0).serves() && !Role::Evaluator.serves());
        assert_eq!(Role::Evaluator.nice(), 10);
        assert_eq!(Role::Actor(1).nice(), 0);
    }
}
