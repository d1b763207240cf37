//! PPO end to end on the sans-IO pieces: an actor-side `ActorCriticPolicy` acts from
//! exported weights, segments go to `PpoLearner`, new weights come back, and the agent
//! learns the chain with a trap (the near, small reward at state 0 against the far goal).
//! Actors here run a version behind on purpose, so the lag correction is exercised.

use tch::Device;
use warpzone_common::rng::Rng;
use warpzone_learner::config::OptimizerConfig;
use warpzone_learner::ppo::{PpoConfig, PpoLearner, Segment};
use warpzone_learner::toy::{Chain, Cliff, ToyEnv};
use warpzone_policy::model::{HostTensor, snapshot};
use warpzone_policy::{ActorCriticPolicy, ModelConfig, Policy};

const N: usize = 6;

fn model(chain: &Chain) -> ModelConfig {
    ModelConfig::mlp(chain.shape(), 2, vec![32], 1.0).into_actor_critic(0)
}

fn ppo() -> PpoConfig {
    PpoConfig {
        segment_len: 16,
        segments_per_update: 4,
        epochs: 4,
        minibatch_size: 32,
        gamma: 0.95,
        ..PpoConfig::default()
    }
}

fn optim() -> OptimizerConfig {
    OptimizerConfig {
        lr: 3e-3,
        eps: 1e-5,
        grad_clip: Some(0.5),
        ..OptimizerConfig::default()
    }
}

/// One env's segment of `len` steps acted by `policy`.
fn rollout(
    env: &mut impl ToyEnv,
    policy: &ActorCriticPolicy,
    len: usize,
    rng: &mut Rng,
) -> Segment {
    mixed_rollout(env, policy, len, 0.0, rng)
}

/// One env's segment of `len` steps acted by the `epsilon`-mixture of `policy`.
fn mixed_rollout(
    env: &mut impl ToyEnv,
    policy: &ActorCriticPolicy,
    len: usize,
    epsilon: f64,
    rng: &mut Rng,
) -> Segment {
    let mut s = Segment::empty(policy.version());
    let mut obs = env.obs();
    for _ in 0..len {
        let step = policy.sample(&obs, 1, epsilon, rng).unwrap()[0];
        s.obs.extend_from_slice(&obs);
        let out = env.step(step.action);
        s.actions.push(step.action);
        s.log_probs.push(step.log_prob);
        s.rewards.push(out.reward);
        s.terminated.push(out.terminated);
        s.truncated.push(out.truncated);
        let next = env.obs();
        s.truncation_values.push(if out.truncated {
            policy.evaluate(&next, 1).unwrap().1[0]
        } else {
            0.0
        });
        obs = if out.terminated || out.truncated {
            env.reset()
        } else {
            next
        };
    }
    s.obs.extend_from_slice(&obs);
    s
}

/// The learner's parameters (the weights file's metadata order is not fixed, its tensors are).
fn params(learner: &PpoLearner) -> Vec<HostTensor> {
    snapshot(learner.var_store(), "").unwrap()
}

fn greedy_goes_right_everywhere(policy: &ActorCriticPolicy, chain: &Chain) -> bool {
    chain
        .decision_states()
        .all(|p| policy.greedy(&chain.obs_of(p), 1).unwrap()[0] == Chain::OPTIMAL)
}

#[test]
fn ppo_learns_the_chain_past_the_trap_with_lagged_actors() {
    let mut envs: Vec<Chain> = (0..4).map(|_| Chain::new(N)).collect();
    for e in &mut envs {
        e.reset();
    }
    let cfg = ppo();
    let mut learner =
        PpoLearner::new(&model(&envs[0]), cfg.clone(), &optim(), 11, Device::Cpu).unwrap();
    let mut version = 1;
    let mut actor =
        ActorCriticPolicy::from_safetensors(&learner.weights(version).unwrap(), None, Device::Cpu)
            .unwrap();
    // Actors get each version one update late, as a busy fleet does: from the second
    // update on, every segment was acted one version behind the learner.
    let mut in_flight = None;
    let mut rng = Rng::new(5);
    let mut learned_at = None;
    for update in 0..150 {
        let segments: Vec<Segment> = envs
            .iter_mut()
            .map(|e| rollout(e, &actor, cfg.segment_len, &mut rng))
            .collect();
        let stats = learner.update(&segments, version).unwrap();
        assert_eq!(stats.stale_segments, 0);
        assert_eq!(stats.steps, 64);
        let lag = if update == 0 { 0.0 } else { 1.0 };
        assert!((stats.policy_lag - lag).abs() < 1e-9, "{stats:?}");
        assert!(stats.entropy.is_finite() && stats.approx_kl.is_finite());
        version += 1;
        if let Some(w) = in_flight.replace(learner.weights(version).unwrap()) {
            actor.load(&w).unwrap();
        }
        if update > 10 && greedy_goes_right_everywhere(&actor, &envs[0]) {
            learned_at = Some(update);
            break;
        }
    }
    assert!(
        learned_at.is_some(),
        "ppo did not learn to walk past the trap in 150 updates"
    );
}

/// Trains PPO on the cliff with actors and learner at `epsilon`; returns the greedy action
/// at the start and whether the greedy policy crosses the whole ledge.
fn cliff_choice(epsilon: f64) -> (u32, bool) {
    let mut envs: Vec<Cliff> = (0..4).map(|_| Cliff::new(4)).collect();
    for e in &mut envs {
        e.reset();
    }
    let cfg = PpoConfig {
        epsilon,
        gamma: 0.99,
        ..ppo()
    };
    let model = ModelConfig::mlp(envs[0].shape(), 2, vec![32], 1.0).into_actor_critic(0);
    let mut learner = PpoLearner::new(&model, cfg.clone(), &optim(), 3, Device::Cpu).unwrap();
    let mut rng = Rng::new(9);
    for version in 1..=200 {
        let actor = ActorCriticPolicy::from_safetensors(
            &learner.weights(version).unwrap(),
            None,
            Device::Cpu,
        )
        .unwrap();
        let segments: Vec<Segment> = envs
            .iter_mut()
            .map(|e| mixed_rollout(e, &actor, cfg.segment_len, epsilon, &mut rng))
            .collect();
        learner.update(&segments, version).unwrap();
    }
    let policy =
        ActorCriticPolicy::from_safetensors(&learner.weights(999).unwrap(), None, Device::Cpu)
            .unwrap();
    let cliff = &envs[0];
    let greedy = |p: usize| policy.greedy(&cliff.obs_of(p), 1).unwrap()[0];
    (
        greedy(0),
        (1..=cliff.ledge).all(|p| greedy(p) == Cliff::RISKY),
    )
}

#[test]
fn ppo_of_the_epsilon_mixture_learns_what_is_best_under_random_actions() {
    // Its own actions only: the ledge's 1 beats the safe exit's 0.6.
    let (start, crosses) = cliff_choice(0.0);
    assert_eq!((start, crosses), (Cliff::RISKY, true), "plain ppo");
    // A fifth of the actions random: the ledge is crossed 0.9^4 = 66% of the time, worth
    // about 0.3, so the safe exit is best, and only a learner that optimises the mixture
    // (ratios and V-trace on its probabilities) sees it.
    let (start, _) = cliff_choice(0.2);
    assert_eq!(start, Cliff::SAFE, "ppo of the 0.2-mixture");
}

#[test]
fn stale_segments_are_dropped_and_counted() {
    let mut env = Chain::new(N);
    env.reset();
    let cfg = PpoConfig {
        max_lag: 2,
        ..ppo()
    };
    let mut learner = PpoLearner::new(&model(&env), cfg.clone(), &optim(), 3, Device::Cpu).unwrap();
    let actor =
        ActorCriticPolicy::from_safetensors(&learner.weights(10).unwrap(), None, Device::Cpu)
            .unwrap();
    let mut rng = Rng::new(1);
    let fresh = rollout(&mut env, &actor, cfg.segment_len, &mut rng);
    let mut old = fresh.clone();
    old.policy_version = 7;
    let before = params(&learner);
    // Version 13: the segment of version 10 is 3 behind (dropped), like the one of 7.
    let stats = learner.update(&[fresh.clone(), old.clone()], 13).unwrap();
    assert_eq!(
        (stats.stale_segments, stats.steps, stats.gradient_steps),
        (2, 0, 0)
    );
    assert_eq!(
        params(&learner),
        before,
        "a stale-only batch changed the weights"
    );
    let stats = learner.update(&[fresh, old], 12).unwrap();
    assert_eq!((stats.stale_segments, stats.steps), (1, cfg.segment_len));
    assert!(stats.gradient_steps > 0);
}

/// A change that makes a good segment invalid.
type Damage = Box<dyn Fn(&mut Segment)>;

#[test]
fn malformed_segments_are_refused_with_the_field_named() {
    let mut env = Chain::new(N);
    env.reset();
    let cfg = ppo();
    let mut learner = PpoLearner::new(&model(&env), cfg.clone(), &optim(), 3, Device::Cpu).unwrap();
    let actor =
        ActorCriticPolicy::from_safetensors(&learner.weights(1).unwrap(), None, Device::Cpu)
            .unwrap();
    let good = rollout(&mut env, &actor, 8, &mut Rng::new(2));
    let cases: Vec<(Damage, &str)> = vec![
        (
            Box::new(|s| {
                s.rewards.pop();
            }),
            "rewards",
        ),
        (Box::new(|s| s.actions[0] = 9), "action 9"),
        (
            Box::new(|s| {
                s.obs.pop();
            }),
            "obs has",
        ),
        (Box::new(|s| s.rewards[1] = f32::INFINITY), "not finite"),
        (Box::new(|s| s.log_probs[0] = 0.5), "above 0"),
    ];
    for (damage, want) in cases {
        let mut s = good.clone();
        damage(&mut s);
        let e = learner.update(&[s], 1).unwrap_err().to_string();
        assert!(e.contains(want), "{want}: {e}");
    }
}

#[test]
fn the_same_seed_gives_the_same_update() {
    let mut env = Chain::new(N);
    env.reset();
    let cfg = ppo();
    let run = |env: &mut Chain| {
        let mut learner =
            PpoLearner::new(&model(env), cfg.clone(), &optim(), 21, Device::Cpu).unwrap();
        let actor =
            ActorCriticPolicy::from_safetensors(&learner.weights(1).unwrap(), None, Device::Cpu)
                .unwrap();
        let seg = rollout(env, &actor, cfg.segment_len, &mut Rng::new(4));
        learner.update(&[seg], 1).unwrap();
        params(&learner)
    };
    let a = run(&mut env.clone());
    let b = run(&mut env.clone());
    assert_eq!(a, b);
}

#[test]
fn segments_from_versions_the_learner_never_published_are_dropped_and_reported() {
    let mut env = Chain::new(N);
    env.reset();
    let cfg = ppo();
    let mut learner = PpoLearner::new(&model(&env), cfg.clone(), &optim(), 3, Device::Cpu).unwrap();
    let actor =
        ActorCriticPolicy::from_safetensors(&learner.weights(9).unwrap(), None, Device::Cpu)
            .unwrap();
    let ahead = rollout(&mut env, &actor, cfg.segment_len, &mut Rng::new(1));
    let mut current = ahead.clone();
    current.policy_version = 3;
    // A learner restarted from its checkpoint of version 3 meets an actor still on 9.
    let stats = learner.update(&[ahead, current], 3).unwrap();
    assert_eq!(stats.ahead_of, Some(9));
    assert_eq!((stats.stale_segments, stats.steps), (1, cfg.segment_len));
}

/// Segments acted by one fixed policy, stamped version 0, the same on every call.
fn fixed_segments(n: usize) -> Vec<Segment> {
    let mut env = Chain::new(N);
    env.reset();
    let learner = PpoLearner::new(&model(&env), ppo(), &optim(), 8, Device::Cpu).unwrap();
    let actor =
        ActorCriticPolicy::from_safetensors(&learner.weights(0).unwrap(), None, Device::Cpu)
            .unwrap();
    let mut rng = Rng::new(6);
    (0..n)
        .map(|_| rollout(&mut env, &actor, ppo().segment_len, &mut rng))
        .collect()
}

/// Runs the PPO training thread on `segments` until `max_updates` (counting those before a
/// resume); returns the last weights' tensors and the run's summary.
fn train_on(
    segments: &[Segment],
    max_updates: u64,
    checkpoints: Option<&std::path::Path>,
) -> (Vec<(String, Vec<u8>)>, warpzone_learner::RunSummary) {
    let env = Chain::new(N);
    let mut config = warpzone_learner::LearnerConfig::preset("ppo").unwrap();
    config.model = model(&env);
    config.ppo = PpoConfig {
        // Every segment stays usable however far the learner gets.
        max_lag: 1_000,
        ..ppo()
    };
    config.optimizer = optim();
    config.device = "cpu".into();
    config.threads = Some(1);
    config.seed = 17;
    config.max_updates = Some(max_updates);
    config.checkpoint.dir = checkpoints.map(|p| p.to_owned());
    config.checkpoint.resume = true;
    config.checkpoint.every_updates = None;
    config.checkpoint.every_seconds = None;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (tx, queue) = tokio::sync::mpsc::channel(segments.len().max(1));
    for s in segments {
        tx.try_send(s.clone()).unwrap();
    }
    let shared = warpzone_learner::Shared::new();
    let inputs = warpzone_learner::ppo::PpoInputs {
        queue,
        version: Default::default(),
        counters: Default::default(),
        runtime: rt.handle().clone(),
    };
    let summary = warpzone_learner::ppo::train_ppo(&config, &shared, inputs).unwrap();
    let snap = shared.weights.latest().unwrap();
    let st = safetensors::SafeTensors::deserialize(&snap.safetensors).unwrap();
    let mut tensors: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.data().to_vec()))
        .collect();
    tensors.sort();
    (tensors, summary)
}

#[test]
fn a_resumed_ppo_run_continues_bit_for_bit() {
    let segments = fixed_segments(16);
    let (straight, s) = train_on(&segments, 4, None);
    assert_eq!((s.updates, s.resumed_from), (4, None));

    let dir = tempfile::tempdir().unwrap();
    let (_, first) = train_on(&segments[..8], 2, Some(dir.path()));
    assert_eq!(first.updates, 2);
    assert!(dir.path().join("ckpt-000000000002.safetensors").is_file());
    let (resumed, second) = train_on(&segments[8..], 4, Some(dir.path()));
    assert_eq!(second.resumed_from, Some(2));
    assert_eq!(second.updates, 4);
    assert!(second.weights_version > first.weights_version);
    assert_eq!(
        resumed, straight,
        "the resumed run's weights differ from the uninterrupted run's"
    );
}
