//! Hand-computed targets, projections and losses; noisy-layer statistics; model shapes;
//! presets.

use tch::{Device, Kind, Tensor, nn};
use warpzone_common::batch::ObsShape;
use warpzone_common::nstep::{StepEnd, n_step_return};
use warpzone_common::rng::Rng;
use warpzone_learner::config::{LearnerConfig, LossKind, TargetSync};
use warpzone_learner::memory::{MemoryReplay, NStepBuilder};
use warpzone_learner::targets::{
    c51_loss, c51_project, double_q_target, epsilon_greedy_target, greedy_target, td_loss,
};
use warpzone_policy::Exploration;
use warpzone_policy::model::{
    C51Config, HeadConfig, ModelConfig, NoisyConfig, NoisyLinear, QNetwork,
};

fn t(v: &[f32]) -> Tensor {
    Tensor::from_slice(v)
}

fn vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.flatten(0, -1).to_kind(Kind::Float)).unwrap()
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

/// Runs `f` holding the lock the learner takes around its own seeded initialisation, so
/// draws here from libtorch's process-global generator cannot interleave with a trainer's
/// in another test thread (two trainers built from one seed must start identical).
fn global_rng<T>(f: impl FnOnce() -> T) -> T {
    let _guard = warpzone_policy::model::INIT_LOCK
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    f()
}

#[test]
fn double_q_uses_online_argmax_and_target_value() {
    let online = t(&[1.0, 3.0, 2.0, 0.0]).view([2, 2]);
    let target = t(&[10.0, 20.0, 30.0, 40.0]).view([2, 2]);
    let r = t(&[1.0, 2.0]);
    let d = t(&[0.9, 0.0]);
    // Row 0: online picks action 1, target scores it 20: 1 + 0.9 * 20 = 19.
    // Row 1: terminal, the bootstrap vanishes: 2.
    close(
        &vec(&double_q_target(&online, &target, &r, &d)),
        &[19.0, 2.0],
    );
    // Plain DQN takes the target's own max: row 0 max 20 too, row 1 terminal.
    let online2 = t(&[5.0, 0.0, 2.0, 0.0]).view([2, 2]);
    close(
        &vec(&double_q_target(&online2, &target, &r, &d)),
        &[10.0, 2.0],
    );
    close(&vec(&greedy_target(&target, &r, &d)), &[19.0, 2.0]);
}

#[test]
fn epsilon_greedy_target_by_hand() {
    let online = t(&[1.0, 3.0, 2.0, 0.0]).view([2, 2]);
    let target = t(&[10.0, 20.0, 30.0, 40.0]).view([2, 2]);
    let r = t(&[1.0, 2.0]);
    let d = t(&[0.9, 0.5]);
    // Row 0: a* = 1, (1 - 0.1) * 20 + 0.1 * mean(10, 20) = 19.5; 1 + 0.9 * 19.5 = 18.55.
    // Row 1: a* = 0, 0.9 * 30 + 0.1 * 35 = 30.5; 2 + 0.5 * 30.5 = 17.25.
    close(
        &vec(&epsilon_greedy_target(&online, &target, &r, &d, 0.1)),
        &[18.55, 17.25],
    );
    // Epsilon 0 is the double-Q target.
    close(
        &vec(&epsilon_greedy_target(&online, &target, &r, &d, 0.0)),
        &vec(&double_q_target(&online, &target, &r, &d)),
    );
}

#[test]
fn nstep_returns_and_discounts_by_hand() {
    // 1 + 0.5 * 0 + 0.25 * 2 = 1.5, bootstrap gamma^3 (the one n-step definition, shared
    // with the replay server and the actors).
    let steps = |last| {
        [
            (1.0, StepEnd::Continue),
            (0.0, StepEnd::Continue),
            (2.0, last),
        ]
    };
    let ns = n_step_return(&steps(StepEnd::Continue), 3, 0.5).unwrap();
    assert_eq!((ns.ret, ns.discount, ns.steps), (1.5, 0.125, 3));
    let ns = n_step_return(&steps(StepEnd::Terminated), 3, 0.5).unwrap();
    assert_eq!((ns.ret, ns.discount), (1.5, 0.0));
    // A 3-step target: R + gamma^3 * Q(s_3) = 1.5 + 0.125 * 8.
    let q = t(&[8.0, 4.0]).view([1, 2]);
    close(&vec(&greedy_target(&q, &t(&[1.5]), &t(&[0.125]))), &[2.5]);

    // The builder emits 2-step transitions, then flushes a terminated episode.
    let shape = ObsShape {
        stack: 1,
        height: 1,
        width: 1,
    };
    let replay = MemoryReplay::new(shape, 100, 0.0, 1);
    let mut b = NStepBuilder::new(2, 0.5);
    b.push(&replay, &[0], 0, 1.0, &[1], false, false, 0);
    assert_eq!(replay.len(), 0);
    b.push(&replay, &[1], 1, 2.0, &[2], false, false, 0);
    b.push(&replay, &[2], 0, 4.0, &[3], true, false, 0);
    assert_eq!(replay.len(), 3);
    let mut got: Vec<(u8, u8, f32, f32)> = Vec::new();
    let s = replay.sample(64, 0.0);
    for i in 0..s.len() {
        let row = (s.obs[i], s.next_obs[i], s.returns[i], s.discounts[i]);
        if !got.contains(&row) {
            got.push(row);
        }
    }
    got.sort_by_key(|r| r.0);
    // s0: 1 + 0.5 * 2 = 2, bootstraps from s2 with 0.25.
    // s1: 2 + 0.5 * 4 = 4, terminated. s2: 4, terminated.
    assert_eq!(
        got,
        vec![(0, 2, 2.0, 0.25), (1, 3, 4.0, 0.0), (2, 3, 4.0, 0.0)]
    );
}

#[test]
fn c51_projection_by_hand() {
    let c51 = C51Config {
        atoms: 3,
        v_min: -1.0,
        v_max: 1.0,
    };
    let p = t(&[0.2, 0.5, 0.3, 0.2, 0.5, 0.3]).view([2, 3]);
    // Row 0: r 0.5, d 0.5 moves atoms to 0, 0.5, 1: mass 0.2 lands on atom 1, 0.5 splits
    // between atoms 1 and 2, 0.3 stays on atom 2.
    // Row 1: terminal with r -2: everything clamps to v_min.
    let m = c51_project(&p, &t(&[0.5, -2.0]), &t(&[0.5, 0.0]), &c51);
    close(&vec(&m), &[0.0, 0.45, 0.55, 1.0, 0.0, 0.0]);
    // Mass is conserved.
    close(&vec(&m.sum_dim_intlist(1, false, Kind::Float)), &[1.0, 1.0]);
    // Identity: r 0, d 1 keeps the distribution.
    let m = c51_project(&p, &t(&[0.0, 0.0]), &t(&[1.0, 1.0]), &c51);
    close(&vec(&m), &[0.2, 0.5, 0.3, 0.2, 0.5, 0.3]);
}

#[test]
fn losses_with_importance_weights_by_hand() {
    let q = t(&[0.0, 0.0]);
    let y = t(&[0.5, 3.0]);
    let w = t(&[1.0, 0.5]);
    // Huber: 0.5 * 0.25 = 0.125 and 3 - 0.5 = 2.5; weighted mean (0.125 + 1.25) / 2.
    let h = td_loss(&q, &y, &w, LossKind::Huber);
    close(&vec(&h.loss), &[0.6875]);
    close(&vec(&h.priorities), &[0.5, 3.0]);
    // MSE (halved): 0.125 and 4.5; weighted mean (0.125 + 2.25) / 2.
    close(&vec(&td_loss(&q, &y, &w, LossKind::Mse).loss), &[1.1875]);
    // C51: KL of a perfect prediction is 0; cross-entropy is the entropy.
    let m = t(&[0.25, 0.75]).view([1, 2]);
    let out = c51_loss(&m.log(), &m, &t(&[1.0]));
    close(&vec(&out.priorities), &[0.0]);
    let h = -(0.25f32 * 0.25f32.ln() + 0.75 * 0.75f32.ln());
    close(&vec(&out.loss), &[h]);
}

#[test]
fn noisy_layer_statistics() {
    let vs = nn::VarStore::new(Device::Cpu);
    let (fan_in, fan_out, sigma0) = (64i64, 16i64, 0.5);
    let (l, x) = global_rng(|| {
        tch::manual_seed(3);
        let l = NoisyLinear::new(vs.root() / "noisy", fan_in, fan_out, sigma0);
        (l, Tensor::randn([5, fan_in], (Kind::Float, Device::Cpu)))
    });
    let sigma = sigma0 / (fan_in as f64).sqrt();
    // sigma starts at sigma0 / sqrt(fan_in), mu within +-1/sqrt(fan_in).
    close(&vec(&l.weight_sigma.mean(Kind::Float)), &[sigma as f32]);
    assert!(
        vec(&l.weight_mu.abs().max())
            .first()
            .copied()
            .unwrap_or(9.0)
            <= 1.0 / 8.0
    );
    // Without noise the layer is exactly the mean linear map.
    let mean_out = x.linear(&l.weight_mu, Some(&l.bias_mu));
    close(&vec(&l.forward(&x, false)), &vec(&mean_out));
    // Factorised noise: w - mu = sigma f(e_out) f(e_in) with f(e) = sign(e) sqrt|e|, so
    // E = 0 and Var = sigma^2 E|e_out| E|e_in| = sigma^2 (2 / pi); the bias noise has variance
    // sigma^2 E|e| = sigma^2 sqrt(2 / pi).
    let n = 2000;
    let (mut ws, mut bs) = (Vec::new(), Vec::new());
    let mut rng = Rng(3);
    for _ in 0..n {
        l.reset_noise(&mut rng);
        let (w, b) = l.noisy_params();
        ws.push(vec(&(w - &l.weight_mu).get(0).get(1))[0] as f64);
        bs.push(vec(&(b - &l.bias_mu).get(0))[0] as f64);
    }
    let stats = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
        (m, var.sqrt())
    };
    let (wm, wsd) = stats(&ws);
    let want_w = sigma * (2.0 / std::f64::consts::PI).sqrt();
    assert!(
        wm.abs() < 4.0 * want_w / (n as f64).sqrt(),
        "weight noise mean {wm}"
    );
    assert!(
        (wsd / want_w - 1.0).abs() < 0.1,
        "weight noise std {wsd}, want {want_w}"
    );
    let (bm, bsd) = stats(&bs);
    let want_b = sigma * (2.0 / std::f64::consts::PI).sqrt().sqrt();
    assert!(
        bm.abs() < 4.0 * want_b / (n as f64).sqrt(),
        "bias noise mean {bm}"
    );
    assert!(
        (bsd / want_b - 1.0).abs() < 0.1,
        "bias noise std {bsd}, want {want_b}"
    );
    // Same seed, same noise.
    l.reset_noise(&mut Rng(11));
    let a = vec(&l.noisy_params().0);
    l.reset_noise(&mut Rng(11));
    assert_eq!(a, vec(&l.noisy_params().0));
}

fn forward_shape(cfg: &ModelConfig, batch: i64) -> (Vec<i64>, Option<Vec<i64>>) {
    let vs = nn::VarStore::new(Device::Cpu);
    let net = global_rng(|| QNetwork::new(&vs.root(), cfg)).unwrap();
    let o = cfg.obs;
    let x = Tensor::zeros(
        [batch, o.stack as i64, o.height as i64, o.width as i64],
        (Kind::Uint8, Device::Cpu),
    );
    let out = net.forward(&x, true);
    (out.q.size(), out.log_probs.map(|l| l.size()))
}

#[test]
fn networks_and_heads_compose() {
    let nature = ModelConfig::nature(
        ObsShape {
            stack: 4,
            height: 84,
            width: 84,
        },
        7,
    );
    assert_eq!(nature.feature_dim().unwrap(), 64 * 7 * 7);
    assert_eq!(forward_shape(&nature, 3).0, vec![3, 7]);
    let seed = ModelConfig::seed_cnn(
        ObsShape {
            stack: 4,
            height: 84,
            width: 96,
        },
        14,
    );
    // 84x96 -> 20x23 -> 9x10 -> 7x8.
    assert_eq!(seed.feature_dim().unwrap(), 128 * 7 * 8);
    assert_eq!(forward_shape(&seed, 2).0, vec![2, 14]);
    let mut tiles = ModelConfig::mlp(
        ObsShape {
            stack: 2,
            height: 13,
            width: 16,
        },
        7,
        vec![256, 256],
        1.0,
    );
    assert_eq!(forward_shape(&tiles, 4).0, vec![4, 7]);
    tiles.head = HeadConfig {
        hidden: 64,
        dueling: true,
        noisy: Some(NoisyConfig { sigma0: 0.5 }),
        distributional: Some(C51Config {
            atoms: 51,
            v_min: -10.0,
            v_max: 10.0,
        }),
        actor_critic: false,
    };
    let (q, lp) = forward_shape(&tiles, 4);
    assert_eq!((q, lp), (vec![4, 7], Some(vec![4, 7, 51])));
    // C51 probabilities sum to 1 per action and Q is their mean.
    let vs = nn::VarStore::new(Device::Cpu);
    let (net, x) = global_rng(|| {
        let net = QNetwork::new(&vs.root(), &tiles).unwrap();
        (
            net,
            Tensor::randint(4, [2, 2, 13, 16], (Kind::Uint8, Device::Cpu)),
        )
    });
    let out = net.forward(&x, false);
    let p = out.log_probs.unwrap().exp();
    close(&vec(&p.sum_dim_intlist(-1, false, Kind::Float)), &[1.0; 14]);
    let z = net.support().unwrap().view([1, 1, 51]);
    close(
        &vec(&(p * z).sum_dim_intlist(-1, false, Kind::Float)),
        &vec(&out.q),
    );
    // Too small an observation for the conv stack is a config error, not a panic.
    let bad = ModelConfig::nature(
        ObsShape {
            stack: 4,
            height: 20,
            width: 20,
        },
        7,
    );
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("larger than")
    );
}

#[test]
fn presets_match_their_sources() {
    for name in warpzone_learner::config::PRESETS {
        LearnerConfig::preset(name).unwrap();
    }
    let r = LearnerConfig::preset("rainbow").unwrap();
    assert!(r.algo.double && r.model.head.dueling && r.model.head.noisy.is_some());
    assert!(r.model.head.distributional.is_some() && r.algo.n_step == 3 && r.replay.prioritized);
    let b = LearnerConfig::preset("ddqn-blog").unwrap();
    assert_eq!(
        (b.algo.gamma, b.optimizer.lr, b.replay.batch_size),
        (0.9, 2.5e-4, 32)
    );
    // Seed 000 syncs every 5,000 steps learning every 2; the tutorial every 1e4 learning
    // every 3 (the ratio and burn-in live in the run presets' [sampling]).
    assert_eq!(b.target, TargetSync::Hard { every: 2_500 });
    let tut = LearnerConfig::preset("ddqn-tutorial").unwrap();
    assert_eq!(tut.target, TargetSync::Hard { every: 3_333 });
    let n = LearnerConfig::preset("dqn-neat").unwrap();
    assert_eq!(
        (n.algo.loss, n.optimizer.lr, n.model.num_actions),
        (LossKind::Huber, 1e-3, 14)
    );
    assert_eq!((n.model.obs.height, n.model.obs.width), (84, 96));
    assert!(matches!(n.exploration, Exploration::Linear { end, .. } if end == 0.15));
    assert!((n.exploration.epsilon(10_000 + 500_000, 0, 1) - 0.575).abs() < 1e-9);
    assert!(!LearnerConfig::preset("dqn").unwrap().algo.double);
    let e = LearnerConfig::preset("c52").unwrap_err().to_string();
    assert!(
        e.contains("unknown learner preset") && e.contains("rainbow"),
        "{e}"
    );
    // TOML: partial files take defaults, unknown fields are refused.
    let c = LearnerConfig::from_toml("name = \"x\"\n[algo]\ngamma = 0.95\n").unwrap();
    assert_eq!(c.algo.gamma, 0.95);
    let e = LearnerConfig::from_toml("[algo]\ngama = 0.95\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gama"), "{e}");
    let e = LearnerConfig::from_toml("device = \"tpu\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cuda:N"), "{e}");
}

/// The reference forward of the Nature CNN exactly as the PyTorch module in the docs writes
/// it: scale the frames, then conv/ReLU x3, flatten, fc/ReLU, out. The network applies
/// the scale through its first layer's weights and converts to channels-last on the CPU;
/// neither may change the function.
#[test]
fn conv_forward_matches_the_plain_reference() {
    let cfg = ModelConfig::nature(
        ObsShape {
            stack: 4,
            height: 84,
            width: 84,
        },
        7,
    );
    let vs = nn::VarStore::new(Device::Cpu);
    let (net, obs) = global_rng(|| {
        let net = QNetwork::new(&vs.root(), &cfg).unwrap();
        (
            net,
            Tensor::randint(256, [3, 4, 84, 84], (Kind::Uint8, Device::Cpu)),
        )
    });
    let vars = vs.variables();
    let var = |n: &str| vars.get(n).unwrap_or_else(|| panic!("no variable {n}"));
    let mut x = obs.to_kind(Kind::Float) / 255.0;
    for (i, stride) in [4, 2, 1].into_iter().enumerate() {
        let w = var(&format!("torso.conv{i}.weight"));
        let b = var(&format!("torso.conv{i}.bias"));
        x = x.conv2d(w, Some(b), [stride; 2], [0; 2], [1; 2], 1).relu();
    }
    let h = x
        .flatten(1, -1)
        .linear(
            var("head.adv_hidden.weight"),
            Some(var("head.adv_hidden.bias")),
        )
        .relu();
    let want = h.linear(var("head.adv_out.weight"), Some(var("head.adv_out.bias")));
    let got = tch::no_grad(|| net.forward(&obs, false).q);
    assert_eq!(got.size(), vec![3, 7]);
    let scale = f64::max(want.abs().max().double_value(&[]), 1e-3);
    let err = (&got - &want).abs().max().double_value(&[]);
    assert!(
        err <= 1e-4 * scale,
        "max error {err} against |q| up to {scale}"
    );
    // The shared-input path the trainer uses gives the same values.
    let again = tch::no_grad(|| net.forward_input(&net.input(&obs), false).q);
    assert_eq!(vec(&again), vec(&got));
}

/// Adam against PyTorch's update rule computed by hand in f64, over steps where the
/// bias corrections and eps matter; a parameter the loss does not use stays put.
#[test]
fn adam_follows_the_pytorch_update_rule() {
    use warpzone_learner::config::OptimizerConfig;
    use warpzone_learner::optim::Adam;
    let vs = nn::VarStore::new(Device::Cpu);
    let w = vs.root().var("w", &[3], nn::Init::Const(0.5));
    let unused = vs.root().var("unused", &[2], nn::Init::Const(1.0));
    // The rate falls linearly from 0.1 to 0.05 over two updates, then stays.
    let cfg = OptimizerConfig {
        lr: 0.1,
        beta1: 0.9,
        beta2: 0.99,
        eps: 1e-2,
        grad_clip: None,
        lr_end: Some(0.05),
        decay_updates: 2,
    };
    let lrs = [0.075, 0.05, 0.05];
    let mut adam = Adam::new(&vs, &cfg);
    let grads_by_step = [[1.0f64, -2.0, 0.01], [0.5, 1.0, -0.02], [-3.0, 0.0, 0.03]];
    let (mut p, mut m, mut v) = ([0.5f64; 3], [0.0f64; 3], [0.0f64; 3]);
    for (k, g) in grads_by_step.iter().enumerate() {
        let c = Tensor::from_slice(&g.map(|x| x as f32));
        let loss = (&w * c).sum(Kind::Float);
        let grads = adam.gradients(&loss).unwrap();
        adam.step(&grads).unwrap();
        let t = (k + 1) as i32;
        let (bc1, bc2) = (1.0 - 0.9f64.powi(t), 1.0 - 0.99f64.powi(t));
        for i in 0..3 {
            m[i] = 0.9 * m[i] + 0.1 * g[i];
            v[i] = 0.99 * v[i] + 0.01 * g[i] * g[i];
            p[i] -= lrs[k] / bc1 * m[i] / (v[i].sqrt() / bc2.sqrt() + 1e-2);
        }
        let got = vec(&w);
        for i in 0..3 {
            let err = (got[i] as f64 - p[i]).abs();
            assert!(err < 1e-6, "step {t}: {got:?} vs {p:?}");
        }
    }
    assert_eq!(adam.step_count(), 3);
    assert_eq!(vec(&unused), vec![1.0, 1.0]);
}

#[test]
fn learning_rate_decay_is_linear_then_flat_and_validated() {
    use warpzone_learner::config::OptimizerConfig;
    let o = OptimizerConfig {
        lr: 1e-3,
        lr_end: Some(1e-4),
        decay_updates: 100,
        ..Default::default()
    };
    assert_eq!(o.lr_at(0), 1e-3);
    assert!((o.lr_at(50) - 5.5e-4).abs() < 1e-12);
    assert_eq!(o.lr_at(100), 1e-4);
    assert_eq!(o.lr_at(10_000), 1e-4);
    assert_eq!(OptimizerConfig::default().lr_at(10_000), 1e-4);
    let mut c = LearnerConfig::preset("ddqn").unwrap();
    c.optimizer.lr_end = Some(1e-5);
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optimizer.decay_updates"), "{e}");
    c.optimizer.decay_updates = 10;
    c.optimizer.lr_end = Some(-1.0);
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optimizer.lr_end"), "{e}");
}

#[test]
fn grad_clip_scales_to_the_max_norm() {
    use warpzone_learner::config::OptimizerConfig;
    use warpzone_learner::optim::Adam;
    let vs = nn::VarStore::new(Device::Cpu);
    let a = vs.root().var("a", &[2], nn::Init::Const(0.0));
    let b = vs.root().var("b", &[1], nn::Init::Const(0.0));
    let adam = Adam::new(&vs, &OptimizerConfig::default());
    // Gradients (3, 4) and (12): global norm 13.
    let loss = || (&a * t(&[3.0, 4.0])).sum(Kind::Float) + (&b * 12.0).sum(Kind::Float);
    let mut grads = adam.gradients(&loss()).unwrap();
    let norm = adam.clip_grad_norm(&mut grads, 1.3).unwrap();
    assert!((norm.double_value(&[]) - 13.0).abs() < 1e-5);
    close(&vec(&grads[0]), &[0.3, 0.4]);
    close(&vec(&grads[1]), &[1.2]);
    // Under the limit nothing changes.
    let mut grads = adam.gradients(&loss()).unwrap();
    let norm = adam.clip_grad_norm(&mut grads, 100.0).unwrap();
    assert!((norm.double_value(&[]) - 13.0).abs() < 1e-5);
    close(&vec(&grads[0]), &[3.0, 4.0]);
    close(&vec(&grads[1]), &[12.0]);
}

fn tiny_batch(returns: &[f32], weights: &[f32]) -> warpzone_learner::trainer::TensorBatch {
    let n = returns.len() as i64;
    let obs = Tensor::arange(n * 4, (Kind::Uint8, Device::Cpu)).view([n, 1, 2, 2]);
    warpzone_learner::trainer::TensorBatch {
        next_obs: obs.flip([0]),
        obs,
        actions: Tensor::zeros([n], (Kind::Int64, Device::Cpu)),
        returns: t(returns),
        discounts: Tensor::full([n], 0.5, (Kind::Float, Device::Cpu)),
        weights: t(weights),
    }
}

fn tiny_trainer(prioritized: bool, reward_scale: f32) -> warpzone_learner::trainer::Trainer {
    let mut c = LearnerConfig::preset("ddqn").unwrap();
    c.model = ModelConfig {
        obs: ObsShape {
            stack: 1,
            height: 2,
            width: 2,
        },
        num_actions: 2,
        torso: warpzone_policy::model::Torso::Mlp {
            hidden: vec![8],
            input_scale: 1.0 / 255.0,
        },
        head: HeadConfig {
            hidden: 0,
            dueling: false,
            noisy: None,
            distributional: None,
            actor_critic: false,
        },
    };
    c.replay.prioritized = prioritized;
    c.algo.reward_scale = reward_scale;
    c.seed = 11;
    warpzone_learner::trainer::Trainer::with_device(&c, Device::Cpu).unwrap()
}

#[test]
fn a_uniform_learner_ignores_importance_weights_a_prioritised_one_uses_them() {
    let returns = [1.0, -2.0, 3.0];
    let skewed = [1.0, 0.0, 0.25];
    let loss = |prioritized: bool, w: &[f32]| {
        let mut tr = tiny_trainer(prioritized, 1.0);
        tr.step(&tiny_batch(&returns, w))
            .unwrap()
            .loss
            .double_value(&[])
    };
    let ones = [1.0; 3];
    assert!((loss(false, &skewed) - loss(false, &ones)).abs() < 1e-9);
    assert!((loss(true, &skewed) - loss(true, &ones)).abs() > 1e-4);
}

#[test]
fn reward_scale_scales_the_returns_the_learner_sees() {
    let returns = [4.0, -8.0, 12.0];
    let halved: Vec<f32> = returns.iter().map(|r| r * 0.5).collect();
    let mut scaled = tiny_trainer(false, 0.5);
    let mut plain = tiny_trainer(false, 1.0);
    for _ in 0..3 {
        let a = scaled.step(&tiny_batch(&returns, &[1.0; 3])).unwrap();
        let b = plain.step(&tiny_batch(&halved, &[1.0; 3])).unwrap();
        close(&vec(&a.loss), &vec(&b.loss));
        close(&vec(&a.priorities), &vec(&b.priorities));
    }
}
