//! N environments in one process, stepped in parallel on a fixed pool of threads.
//!
//! Each worker thread owns a contiguous block of envs; the caller sees one contiguous
//! observation buffer. Finished episodes reset automatically, and the observation they
//! ended on is kept in `final_obs` so the terminal transition stored in replay is real.

use crate::EnvError;
use crate::config::EnvConfig;
use crate::pipeline::{AgentStep, EpisodeStats, MarioEnv};
use crate::ram::Info;
use crossbeam_channel::{Receiver, Sender, bounded};
use std::thread::JoinHandle;
use warpzone_emu::Rom;

enum Cmd {
    Step { actions: Vec<usize>, buf: Vec<u8> },
    Shutdown,
}

struct Reply {
    obs: Vec<u8>,
    steps: Vec<AgentStep>,
    final_obs: Vec<Option<Vec<u8>>>,
}

struct Worker {
    first: usize,
    count: usize,
    tx: Sender<Cmd>,
    rx: Receiver<Result<Reply, EnvError>>,
    handle: Option<JoinHandle<()>>,
}

/// Results of the last [`VecEnv::step`], one entry per env.
#[derive(Debug, Clone, Default)]
pub struct VecStep {
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub infos: Vec<Option<Info>>,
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
    workers: Vec<Worker>,
    last: VecStep,
}

impl std::fmt::Debug for VecEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecEnv")
            .field("n", &self.n)
            .field("threads", &self.workers.len())
            .finish_non_exhaustive()
    }
}

fn worker_loop(mut envs: Vec<MarioEnv>, rx: Receiver<Cmd>, tx: Sender<Result<Reply, EnvError>>) {
    while let Ok(cmd) = rx.recv() {
        let (actions, mut buf) = match cmd {
            Cmd::Step { actions, buf } => (actions, buf),
            Cmd::Shutdown => return,
        };
        let run = |envs: &mut Vec<MarioEnv>, buf: &mut Vec<u8>| -> Result<Reply, EnvError> {
            let mut steps = Vec::with_capacity(envs.len());
            let mut final_obs = Vec::with_capacity(envs.len());
            buf.clear();
            for (env, &a) in envs.iter_mut().zip(&actions) {
                let s = env.step(a)?;
                if s.done() {
                    final_obs.push(Some(env.obs().to_vec()));
                    env.reset()?;
                } else {
                    final_obs.push(None);
                }
                buf.extend_from_slice(env.obs());
                steps.push(s);
            }
            Ok(Reply {
                obs: std::mem::take(buf),
                steps,
                final_obs,
            })
        };
        let r = run(&mut envs, &mut buf);
        if tx.send(r).is_err() {
            return;
        }
    }
}

impl VecEnv {
    /// Builds `n` envs (env i gets seed `cfg.seed + i`) on `threads` worker threads.
    pub fn new(rom: &Rom, cfg: &EnvConfig, n: usize, threads: usize) -> Result<Self, EnvError> {
        cfg.validate()?;
        if n == 0 {
            return Err(EnvError::Config(
                "a vectorised env needs at least one env".into(),
            ));
        }
        let threads = threads.clamp(1, n);
        let obs_len = cfg.obs_len();
        let mut workers = Vec::with_capacity(threads);
        let mut first = 0;
        for w in 0..threads {
            let count = n / threads + usize::from(w < n % threads);
            let (cmd_tx, cmd_rx) = bounded::<Cmd>(1);
            let (rep_tx, rep_rx) = bounded::<Result<Reply, EnvError>>(1);
            let rom = rom.clone();
            let cfgs: Vec<EnvConfig> = (first..first + count)
                .map(|i| EnvConfig {
                    seed: cfg.seed.wrapping_add(i as u64),
                    ..cfg.clone()
                })
                .collect();
            let handle = std::thread::Builder::new()
                .name(format!("env-{w}"))
                .spawn(move || {
                    let mut envs = Vec::with_capacity(cfgs.len());
                    let mut obs = Vec::new();
                    for c in cfgs {
                        match MarioEnv::new(&rom, c) {
                            Ok(e) => {
                                obs.extend_from_slice(e.obs());
                                envs.push(e);
                            }
                            Err(e) => {
                                let _ = rep_tx.send(Err(e));
                                return;
                            }
                        }
                    }
                    let ready = Reply {
                        obs,
                        steps: vec![],
                        final_obs: vec![],
                    };
                    if rep_tx.send(Ok(ready)).is_err() {
                        return;
                    }
                    worker_loop(envs, cmd_rx, rep_tx);
                })
                .map_err(|e| EnvError::Config(format!("cannot start env thread: {e}")))?;
            workers.push(Worker {
                first,
                count,
                tx: cmd_tx,
                rx: rep_rx,
                handle: Some(handle),
            });
            first += count;
        }
        let mut obs = vec![0u8; n * obs_len];
        for w in &workers {
            let r = w
                .rx
                .recv()
                .map_err(|_| EnvError::Config("an env thread stopped during start-up".into()))??;
            obs[w.first * obs_len..(w.first + w.count) * obs_len].copy_from_slice(&r.obs);
        }
        let actions = cfg.actions.build()?.len();
        Ok(Self {
            n,
            obs_len,
            frame_len: cfg.frame_len(),
            actions,
            obs,
            workers,
            last: VecStep::default(),
        })
    }

    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn action_count(&self) -> usize {
        self.actions
    }
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }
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
    pub fn last_step(&self) -> &VecStep {
        &self.last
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
        for w in &self.workers {
            let cmd = Cmd::Step {
                actions: actions[w.first..w.first + w.count].to_vec(),
                buf: Vec::with_capacity(w.count * self.obs_len),
            };
            w.tx.send(cmd)
                .map_err(|_| EnvError::Config("an env thread stopped".into()))?;
        }
        let last = &mut self.last;
        last.rewards.clear();
        last.terminated.clear();
        last.truncated.clear();
        last.infos.clear();
        last.episodes.clear();
        last.final_obs.clear();
        let mut first_err = None;
        for w in &self.workers {
            let r = match w.rx.recv() {
                Ok(r) => r,
                Err(_) => Err(EnvError::Config("an env thread stopped".into())),
            };
            match r {
                Ok(rep) => {
                    self.obs[w.first * self.obs_len..(w.first + w.count) * self.obs_len]
                        .copy_from_slice(&rep.obs);
                    for (s, f) in rep.steps.iter().zip(rep.final_obs) {
                        last.rewards.push(s.reward);
                        last.terminated.push(s.terminated);
                        last.truncated.push(s.truncated);
                        last.infos.push(Some(s.info));
                        last.episodes.push(s.episode);
                        last.final_obs.push(f);
                    }
                }
                Err(e) => {
                    first_err.get_or_insert(e);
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
        for w in &self.workers {
            let _ = w.tx.send(Cmd::Shutdown);
        }
        for w in &mut self.workers {
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}
