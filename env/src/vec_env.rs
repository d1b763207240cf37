//! N environments in one process, stepped in parallel on a fixed pool of threads.
//!
//! The calling thread steps envs too, next to `threads - 1` helper threads, so a step
//! never has more runnable threads than the pool has cores (the caller used to sit
//! blocked beside `threads` workers). Each thread owns a block of envs and steps it
//! first, so an env's state stays in one core's cache; a thread that runs out of its own
//! envs takes the unclaimed ones of the others from their shared counters. A thread that
//! starts late (a slow wake-up, a core taken by another process) then costs only the
//! envs the others step in its place, not a whole block everyone waits for.
//!
//! Between steps the threads poll for a while before they park, so that in a tight
//! stepping loop nobody parks at all: the KVM guests this runs on halt an idle virtual
//! CPU at once (cpuidle haltpoll with no guest polling), and waking a parked thread then
//! goes through the hypervisor, a cost per step that separate processes, which never
//! park, do not pay.
//!
//! An env's trajectory depends only on its seed and its actions, never on the thread
//! that steps it, so results are identical for any number of threads. The caller sees
//! one contiguous observation buffer; finished episodes reset automatically, and the
//! observation they ended on is kept in `final_obs` so the terminal transition stored
//! in replay is real.

use crate::EnvError;
use crate::config::EnvConfig;
use crate::pipeline::{AgentStep, EpisodeStats, MarioEnv};
use crate::ram::Info;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::SeqCst};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use warpzone_emu::Rom;

/// How long a helper polls for the next step before it parks. A step takes about 0.5 ms
/// per env and the gap between two steps in a tight loop is a few microseconds, so a
/// short poll catches the next step without a futex wake-up (tens of microseconds to
/// milliseconds on a loaded VM), while bounding what an idle pool burns when the caller
/// does other work (inference) between steps.
const HELPER_POLL: Duration = Duration::from_micros(200);
/// How long the caller polls for the envs still in flight on helpers: at most about one
/// env step each, and the caller has nothing else to do until they are done.
const CALLER_POLL: Duration = Duration::from_millis(2);

/// Polls `ready` for up to `limit`: spins briefly, then yields the core to any other
/// runnable thread between checks. True if `ready` held in time.
fn poll(ready: impl Fn() -> bool, limit: Duration) -> bool {
    for _ in 0..64 {
        if ready() {
            return true;
        }
        std::hint::spin_loop();
    }
    let start = Instant::now();
    while start.elapsed() < limit {
        if ready() {
            return true;
        }
        std::thread::yield_now();
    }
    ready()
}

/// Keeps each value on cache lines of its own: neighbouring slots are written by
/// different threads at the same time.
#[repr(align(128))]
struct Padded<T>(T);

struct Slot {
    env: MarioEnv,
    action: usize,
    /// The outcome of this step, taken by the caller.
    result: Option<Result<AgentStep, EnvError>>,
    final_obs: Option<Vec<u8>>,
    /// Set when stepping this env panicked: its state is unknown from then on.
    broken: bool,
    /// Gymnasium's next-step autoreset: an ended episode resets on the env's next step
    /// (which ignores its action) instead of at once.
    next_step: bool,
    /// In next-step mode, the episode ended in the last step: reset in this one.
    reset_due: bool,
}

impl Slot {
    fn step(&mut self) {
        if self.broken {
            self.result = Some(Err(EnvError::Thread(
                "this env panicked in an earlier step".into(),
            )));
            return;
        }
        let action = self.action;
        let env = &mut self.env;
        let (next_step, reset_due) = (self.next_step, self.reset_due);
        let run = catch_unwind(AssertUnwindSafe(
            || -> Result<(AgentStep, Option<Vec<u8>>), EnvError> {
                if reset_due {
                    env.reset()?;
                    let reset = AgentStep {
                        reward: 0.0,
                        terminated: false,
                        truncated: false,
                        info: env.info(),
                        episode: None,
                        game_steps: 0,
                    };
                    return Ok((reset, None));
                }
                let s = env.step(action)?;
                if s.done() && next_step {
                    Ok((s, None))
                } else if s.done() {
                    let last = env.obs().to_vec();
                    env.reset()?;
                    Ok((s, Some(last)))
                } else {
                    Ok((s, None))
                }
            },
        ));
        self.result = Some(match run {
            Ok(Ok((s, last))) => {
                self.final_obs = last;
                self.reset_due = next_step && !reset_due && s.done();
                Ok(s)
            }
            Ok(Err(e)) => Err(e),
            Err(_) => {
                self.broken = true;
                Err(EnvError::Thread("an env panicked while stepping".into()))
            }
        });
    }
}

struct Shared {
    slots: Vec<Padded<Mutex<Slot>>>,
    /// Thread t's own envs are `blocks[t].0..blocks[t].1`; it steps them first, so an
    /// env's state stays in one core's cache while no thread falls behind.
    blocks: Vec<(usize, usize)>,
    /// Per block, the next env to claim in the current step (>= its end when all are).
    next: Vec<Padded<AtomicUsize>>,
    /// Envs of the current step not finished yet.
    pending: Padded<AtomicUsize>,
    /// Step counter the helpers wait on; changed only under `park`.
    round: Padded<AtomicU64>,
    shutdown: AtomicBool,
    park: Mutex<()>,
    work: Condvar,
    done: Condvar,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Panics while stepping are caught inside the lock, so poisoning carries no
    // half-updated state worth refusing.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Shared {
    /// Thread `t` steps envs of its own block, then of the others, until none is left.
    fn claim(&self, t: usize) {
        let k = self.blocks.len();
        for b in (t..k).chain(0..t) {
            let end = self.blocks[b].1;
            loop {
                let i = self.next[b].0.fetch_add(1, SeqCst);
                if i >= end {
                    break;
                }
                lock(&self.slots[i].0).step();
                if self.pending.0.fetch_sub(1, SeqCst) == 1 {
                    let _g = lock(&self.park);
                    self.done.notify_one();
                }
            }
        }
    }

    /// Opens a step: every env unclaimed.
    fn rewind(&self) {
        for (n, &(first, _)) in self.next.iter().zip(&self.blocks) {
            n.0.store(first, SeqCst);
        }
    }

    fn helper(&self, t: usize) {
        let mut seen = 0u64;
        loop {
            let ready = || self.round.0.load(SeqCst) != seen || self.shutdown.load(SeqCst);
            if !poll(ready, HELPER_POLL) {
                let mut g = lock(&self.park);
                while !ready() {
                    g = self.work.wait(g).unwrap_or_else(PoisonError::into_inner);
                }
            }
            if self.shutdown.load(SeqCst) {
                return;
            }
            seen = self.round.0.load(SeqCst);
            self.claim(t);
        }
    }

    /// Waits until every env of the current step is finished.
    fn wait_done(&self) {
        let done = || self.pending.0.load(SeqCst) == 0;
        if !poll(done, CALLER_POLL) {
            let mut g = lock(&self.park);
            while !done() {
                g = self.done.wait(g).unwrap_or_else(PoisonError::into_inner);
            }
        }
    }
}

/// Results of the last [`VecEnv::step`], one entry per env.
#[derive(Debug, Clone, Default)]
pub struct VecStep {
    /// Each env's [`AgentStep::reward`](crate::AgentStep::reward); 0 where its step failed.
    pub rewards: Vec<f32>,
    /// Each env's [`AgentStep::terminated`](crate::AgentStep::terminated).
    pub terminated: Vec<bool>,
    /// Each env's [`AgentStep::truncated`](crate::AgentStep::truncated).
    pub truncated: Vec<bool>,
    /// Each env's `info` after its step; `None` where its step failed.
    pub infos: Vec<Option<Info>>,
    /// Statistics of the episodes that ended in this step, `None` elsewhere.
    pub episodes: Vec<Option<EpisodeStats>>,
    /// For envs whose episode just ended: the observation it ended on. `obs()` already
    /// holds the first observation of the next episode.
    pub final_obs: Vec<Option<Vec<u8>>>,
}

/// A vectorised environment.
pub struct VecEnv {
    n: usize,
    obs_len: usize,
    frame_len: usize,
    actions: usize,
    obs: Vec<u8>,
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
    last: VecStep,
}

impl std::fmt::Debug for VecEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecEnv")
            .field("n", &self.n)
            .field("threads", &(self.helpers.len() + 1))
            .finish_non_exhaustive()
    }
}

/// Builds envs `first..end` (env i with seed `cfg.seed + i`).
fn build(rom: &Rom, cfg: &EnvConfig, first: usize, end: usize) -> Result<Vec<Slot>, EnvError> {
    (first..end)
        .map(|i| {
            let c = EnvConfig {
                seed: cfg.seed.wrapping_add(i as u64),
                ..cfg.clone()
            };
            Ok(Slot {
                env: MarioEnv::new(rom, c)?,
                action: 0,
                result: None,
                final_obs: None,
                broken: false,
                next_step: false,
                reset_due: false,
            })
        })
        .collect()
}

impl VecEnv {
    /// Builds `n` envs (env i gets seed `cfg.seed + i`) stepped by `threads` threads: the
    /// caller of [`VecEnv::step`] and `threads - 1` helpers.
    pub fn new(rom: &Rom, cfg: &EnvConfig, n: usize, threads: usize) -> Result<Self, EnvError> {
        cfg.validate()?;
        if n == 0 {
            return Err(EnvError::Config(
                "a vectorised env needs at least one env".into(),
            ));
        }
        let threads = threads.clamp(1, n);
        let obs_len = cfg.obs_len();
        let actions = cfg.actions.build()?.len();
        // Building runs the start-screen skip of every env; spread it over the threads.
        let blocks: Vec<(usize, usize)> = (0..threads)
            .scan(0, |first, t| {
                let count = n / threads + usize::from(t < n % threads);
                let b = (*first, *first + count);
                *first += count;
                Some(b)
            })
            .collect();
        let built: Vec<Result<Vec<Slot>, EnvError>> =
            std::thread::scope(|s| {
                let handles: Vec<_> = blocks[1..]
                    .iter()
                    .map(|&(first, end)| s.spawn(move || build(rom, cfg, first, end)))
                    .collect();
                let mut out = vec![build(rom, cfg, blocks[0].0, blocks[0].1)];
                for h in handles {
                    out.push(h.join().unwrap_or_else(|_| {
                        Err(EnvError::Thread("building an env panicked".into()))
                    }));
                }
                out
            });
        let mut slots = Vec::with_capacity(n);
        for b in built {
            slots.extend(b?.into_iter().map(|s| Padded(Mutex::new(s))));
        }
        let mut obs = vec![0u8; n * obs_len];
        for (o, s) in obs.chunks_exact_mut(obs_len).zip(&slots) {
            o.copy_from_slice(lock(&s.0).env.obs());
        }
        let shared = Arc::new(Shared {
            slots,
            next: blocks
                .iter()
                .map(|&(_, end)| Padded(AtomicUsize::new(end)))
                .collect(),
            blocks,
            pending: Padded(AtomicUsize::new(0)),
            round: Padded(AtomicU64::new(0)),
            shutdown: AtomicBool::new(false),
            park: Mutex::new(()),
            work: Condvar::new(),
            done: Condvar::new(),
        });
        let mut venv = Self {
            n,
            obs_len,
            frame_len: cfg.frame_len(),
            actions,
            obs,
            shared,
            helpers: Vec::with_capacity(threads - 1),
            last: VecStep::default(),
        };
        for t in 1..threads {
            let shared = Arc::clone(&venv.shared);
            let h = std::thread::Builder::new()
                .name(format!("env-{t}"))
                .spawn(move || shared.helper(t))
                .map_err(|e| EnvError::Thread(format!("cannot start env thread: {e}")))?;
            // Dropping `venv` on a later error stops the helpers started so far.
            venv.helpers.push(h);
        }
        Ok(venv)
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.n
    }
    /// Whether there are no envs (never true: `new` refuses 0).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    /// Threads that step envs, the caller included.
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }
    /// Number of actions in every env's action set.
    pub fn action_count(&self) -> usize {
        self.actions
    }
    /// Bytes of one env's stacked observation.
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }
    /// Bytes of one processed frame (`obs_len() / stack`).
    pub fn frame_len(&self) -> usize {
        self.frame_len
    }
    /// All envs' stacked observations, env-major, `len() * obs_len()` bytes.
    pub fn obs(&self) -> &[u8] {
        &self.obs
    }
    /// Env i's newest frame.
    pub fn latest_frame(&self, i: usize) -> &[u8] {
        let end = (i + 1) * self.obs_len;
        &self.obs[end - self.frame_len..end]
    }
    /// The results of the last [`VecEnv::step`] (empty before the first).
    pub fn last_step(&self) -> &VecStep {
        &self.last
    }

    /// Chooses Gymnasium's next-step autoreset (`true`): the step that ends an episode
    /// leaves its final observation in `obs()`, and the env's next step resets it instead
    /// of stepping (reward 0, not done, action ignored). The default (`false`) resets at
    /// once and keeps the final observation in [`VecStep::final_obs`].
    pub fn set_next_step_autoreset(&mut self, on: bool) {
        for s in &self.shared.slots {
            let mut s = lock(&s.0);
            s.next_step = on;
            s.reset_due = false;
        }
    }

    /// Envs whose next step is the reset of next-step autoreset (see
    /// [`VecEnv::set_next_step_autoreset`]).
    pub fn reset_due(&self) -> Vec<bool> {
        self.shared
            .slots
            .iter()
            .map(|s| lock(&s.0).reset_due)
            .collect()
    }

    /// Calls `f` with env `i` (for reading its state between steps); `None` if out of range.
    pub fn with_env<T>(&self, i: usize, f: impl FnOnce(&MarioEnv) -> T) -> Option<T> {
        self.shared.slots.get(i).map(|s| f(&lock(&s.0).env))
    }

    /// Resets every env (on the calling thread); with `seed`, env i's random-stage draws
    /// are reseeded with `seed + i` first. `obs()` then holds the first observations.
    pub fn reset_all(&mut self, seed: Option<u64>) -> Result<&[u8], EnvError> {
        for (i, (o, s)) in self
            .obs
            .chunks_exact_mut(self.obs_len)
            .zip(&self.shared.slots)
            .enumerate()
        {
            let mut s = lock(&s.0);
            if s.broken {
                return Err(EnvError::Thread(format!(
                    "env {i} panicked in an earlier step"
                )));
            }
            if let Some(seed) = seed {
                s.env.reseed(seed.wrapping_add(i as u64));
            }
            s.env.reset()?;
            s.reset_due = false;
            s.final_obs = None;
            o.copy_from_slice(s.env.obs());
        }
        Ok(&self.obs)
    }

    /// Steps every env with its action; finished episodes reset automatically.
    pub fn step(&mut self, actions: &[usize]) -> Result<&VecStep, EnvError> {
        if actions.len() != self.n {
            return Err(EnvError::Config(format!(
                "got {} actions for {} envs",
                actions.len(),
                self.n
            )));
        }
        let sh = &*self.shared;
        // Every thread is between steps here: nothing is claimed or pending.
        for (s, &a) in sh.slots.iter().zip(actions) {
            lock(&s.0).action = a;
        }
        sh.pending.0.store(self.n, SeqCst);
        sh.rewind();
        if !self.helpers.is_empty() {
            {
                let _g = lock(&sh.park);
                sh.round.0.fetch_add(1, SeqCst);
            }
            sh.work.notify_all();
        }
        sh.claim(0);
        sh.wait_done();

        let last = &mut self.last;
        last.rewards.clear();
        last.terminated.clear();
        last.truncated.clear();
        last.infos.clear();
        last.episodes.clear();
        last.final_obs.clear();
        let mut first_err = None;
        for (o, s) in self.obs.chunks_exact_mut(self.obs_len).zip(&sh.slots) {
            let mut s = lock(&s.0);
            o.copy_from_slice(s.env.obs());
            let r = s
                .result
                .take()
                .unwrap_or_else(|| Err(EnvError::Thread("an env was not stepped".into())));
            match r {
                Ok(st) => {
                    last.rewards.push(st.reward);
                    last.terminated.push(st.terminated);
                    last.truncated.push(st.truncated);
                    last.infos.push(Some(st.info));
                    last.episodes.push(st.episode);
                    last.final_obs.push(s.final_obs.take());
                }
                Err(e) => {
                    first_err.get_or_insert(e);
                    last.rewards.push(0.0);
                    last.terminated.push(false);
                    last.truncated.push(false);
                    last.infos.push(None);
                    last.episodes.push(None);
                    last.final_obs.push(None);
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(&self.last),
        }
    }
}

impl Drop for VecEnv {
    fn drop(&mut self) {
        {
            let _g = lock(&self.shared.park);
            self.shared.shutdown.store(true, SeqCst);
        }
        self.shared.work.notify_all();
        for h in self.helpers.drain(..) {
            let _ = h.join();
        }
    }
}
