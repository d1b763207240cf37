//! DDQN and Rainbow each learn the optimal policy of a deterministic chain with a trap
//! within a fixed budget of updates, on CPU, with fixed seeds. Everything runs on the
//! test thread (acting, replay, updates), so the run is reproducible.

use tch::{Device, Tensor};
use warpzone_common::rng::Rng;
use warpzone_learner::config::{LearnerConfig, TargetSync};
use warpzone_learner::memory::{MemoryReplay, NStepBuilder};
use warpzone_learner::toy::Chain;
use warpzone_learner::trainer::{HostBatch, Trainer};
use warpzone_policy::model::{C51Config, HeadConfig, ModelConfig, NoisyConfig};

const CHAIN: usize = 7;
const UPDATES: u64 = 1500;

fn small(preset: &str) -> LearnerConfig {
    let env = Chain::new(CHAIN);
    let mut c = LearnerConfig::preset(preset).unwrap();
    c.device = "cpu".into();
    c.threads = Some(1);
    c.seed = 5;
    let head = c.model.head.clone();
    c.model = ModelConfig::mlp(env.shape(), 2, vec![32], 1.0);
    c.model.head = HeadConfig {
        hidden: if head.dueling { 32 } else { 0 },
        ..head
    };
    c.algo.gamma = 0.9;
    c.optimizer.lr = 1e-3;
    c.replay.batch_size = 32;
    c.target = TargetSync::Hard { every: 100 };
    c
}

fn q(trainer: &Trainer, obs: &[u8]) -> Vec<f32> {
    let x = Tensor::from_slice(obs).view([1, 1, 1, obs.len() as i64]);
    Vec::<f32>::try_from(&trainer.q_values(&x).view([-1])).unwrap()
}

fn greedy(trainer: &Trainer, obs: &[u8]) -> u32 {
    let q = q(trainer, obs);
    if q[1] > q[0] { 1 } else { 0 }
}

/// Greedy policy per decision state, and the largest error of Q(s, right) against the
/// true optimal value gamma^(steps to the goal - 1).
fn judge(trainer: &Trainer, env: &Chain, gamma: f32) -> (Vec<u32>, f32) {
    let mut worst = 0.0f32;
    let policy = env
        .decision_states()
        .map(|s| {
            let want = gamma.powi((CHAIN - 2 - s) as i32);
            worst = worst.max((q(trainer, &env.obs_of(s))[1] - want).abs());
            greedy(trainer, &env.obs_of(s))
        })
        .collect();
    (policy, worst)
}

/// Trains with epsilon-greedy acting on the chain; returns the greedy policy and the
/// worst value error.
fn train(cfg: &LearnerConfig) -> (Vec<u32>, f32) {
    let mut trainer = Trainer::with_device(cfg, Device::Cpu).unwrap();
    let mut env = Chain::new(CHAIN);
    // Rainbow's priority exponent (a replay-server setting in a run configuration).
    let alpha = if cfg.replay.prioritized { 0.5 } else { 0.0 };
    let replay = MemoryReplay::new(env.shape(), 10_000, alpha, cfg.seed);
    let mut nstep = NStepBuilder::new(cfg.algo.n_step, cfg.algo.gamma);
    let mut rng = Rng(cfg.seed);
    let mut obs = env.reset();
    let mut step = 0u64;
    while trainer.updates() < UPDATES {
        let eps = (1.0 - step as f64 / 1000.0).max(0.1);
        let a = if rng.next_f64() < eps {
            rng.below(2) as u32
        } else {
            greedy(&trainer, &obs)
        };
        let s = env.step(a);
        let next = env.obs();
        nstep.push(
            &replay,
            &obs,
            a,
            s.reward,
            &next,
            s.terminated,
            s.truncated,
            0,
        );
        obs = if s.terminated || s.truncated {
            env.reset()
        } else {
            next
        };
        step += 1;
        if replay.len() < 64 {
            continue;
        }
        let b = replay.sample(cfg.replay.batch_size, cfg.replay.beta_at(trainer.updates()));
        let keys = b.keys.clone();
        let hb = HostBatch::from_sampled(&b, cfg.model.obs, 2, false).unwrap();
        let out = trainer.step(&hb.tensors).unwrap();
        if cfg.replay.prioritized {
            replay.update_priorities(&keys, &Vec::<f32>::try_from(&out.priorities).unwrap());
        }
    }
    judge(&trainer, &env, cfg.algo.gamma)
}

#[test]
fn ddqn_learns_the_chain() {
    let cfg = small("ddqn");
    assert!(cfg.algo.double && cfg.model.head.noisy.is_none());
    let (policy, value_error) = train(&cfg);
    assert_eq!(
        policy,
        vec![Chain::OPTIMAL; CHAIN - 2],
        "greedy policy per state"
    );
    assert!(
        value_error < 0.15,
        "Q(s, right) is off the optimal value by {value_error}"
    );
}

#[test]
fn rainbow_learns_the_chain() {
    let mut cfg = small("rainbow");
    cfg.model.head.noisy = Some(NoisyConfig { sigma0: 0.5 });
    cfg.model.head.distributional = Some(C51Config {
        atoms: 21,
        v_min: -0.5,
        v_max: 1.5,
    });
    cfg.replay.beta_anneal_updates = UPDATES;
    // The chain's rewards are already within the support: learn them unscaled.
    cfg.algo.reward_scale = 1.0;
    assert!(cfg.model.head.dueling && cfg.algo.n_step == 3 && cfg.replay.prioritized);
    let (policy, value_error) = train(&cfg);
    assert_eq!(
        policy,
        vec![Chain::OPTIMAL; CHAIN - 2],
        "greedy policy per state"
    );
    assert!(
        value_error < 0.15,
        "Q(s, right) is off the optimal value by {value_error}"
    );
}
