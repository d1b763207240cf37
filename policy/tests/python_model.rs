//! warpzone's networks in PyTorch: `python/warpzone_model.py` rebuilds a network from a
//! weights file alone (its metadata's model config) and must compute what this crate
//! computes. Each case builds a network with a fixed seed, exports it with the crate's own
//! functions, runs a batch of random observations through the path actors act with, and
//! has the Python module compare its outputs with those (`--check`, within 1e-4).
//!
//! The Python side runs in the checkout's `.venv` (torch and safetensors); a missing one
//! fails the test with the command that installs it rather than skipping it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use safetensors::Dtype;
use safetensors::tensor::TensorView;
use tch::{Device, Tensor, nn};
use warpzone_common::batch::ObsShape;
use warpzone_common::rng::Rng;
use warpzone_policy::model::{
    ActorCritic, C51Config, HeadConfig, HostTensor, INIT_LOCK, META_CHECKPOINT, ModelConfig,
    NoisyConfig, QNetwork, encode_safetensors, encode_weights, online_weights_from_checkpoint,
    snapshot,
};
use warpzone_policy::{ActorCriticPolicy, ModelError, Policy, QPolicy};

const PIXELS: ObsShape = ObsShape {
    stack: 4,
    height: 84,
    width: 84,
};
/// The tiles grid (13x16) stacked 2, as the smoke and tiles-1-1 presets observe it.
const TILES: ObsShape = ObsShape {
    stack: 2,
    height: 13,
    width: 16,
};
/// The presets' input scale for uint8 observations (1/255 as f32).
const BYTE_SCALE: f32 = 0.003_921_568_6;
const WEIGHTS_VERSION: u64 = 42;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the policy crate sits in the workspace root")
        .to_path_buf()
}

/// The checkout's Python, checked once for the two modules the script needs.
fn python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| {
        let py = repo_root().join(".venv/bin/python");
        assert!(
            py.exists(),
            "{} is missing: run scripts/test.sh, which creates .venv with torch and safetensors",
            py.display()
        );
        let out = Command::new(&py)
            .args(["-c", "import torch, safetensors"])
            .output()
            .expect("run .venv/bin/python");
        assert!(
            out.status.success(),
            "{} cannot import torch and safetensors: run scripts/test.sh, which installs them\n{}",
            py.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        py
    })
}

/// A fresh scratch directory for one case.
fn scratch(case: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("python_model")
        .join(case);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the scratch directory");
    dir
}

/// Runs `python/warpzone_model.py` with `args`.
fn warpzone_model(args: &[&Path]) -> Output {
    let mut cmd = Command::new(python());
    cmd.arg(repo_root().join("python/warpzone_model.py"))
        .args(args)
        .current_dir(repo_root())
        // Keeps python/ free of __pycache__ from the test.
        .env("PYTHONDONTWRITEBYTECODE", "1");
    cmd.output().expect("run python/warpzone_model.py")
}

fn describe(out: &Output) -> String {
    format!(
        "exit {}\n--- stdout\n{}--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// `--check FIXTURE WEIGHTS` must exit 0 after comparing something; prints the
/// differences it reports (shown with `--nocapture`).
fn assert_check_passes(case: &str, fixture: &Path, weights: &Path) {
    let out = warpzone_model(&[Path::new("--check"), fixture, weights]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("max abs difference"),
        "{case}: the python model disagrees with warpzone's\n{}",
        describe(&out)
    );
    println!("{case} ({}):\n{stdout}", weights.display());
}

/// Builds a network's parameters with libtorch's global generator at `seed`, holding the
/// lock every parameter initialisation in the crate takes, so the weights are the same
/// whichever tests run beside this one.
fn seeded<T>(seed: i64, build: impl FnOnce() -> T) -> T {
    let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
    tch::manual_seed(seed);
    build()
}

/// `batch` random observations of `shape`: any byte for frames, the four tile codes
/// (empty, solid, enemy, Mario) for the tiles grid.
fn random_obs(shape: ObsShape, batch: usize, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    (0..batch * shape.len())
        .map(|_| {
            if shape == TILES {
                [0, 85, 170, 255][rng.below(4)]
            } else {
                rng.next_u64() as u8
            }
        })
        .collect()
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn tensor_f32(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.contiguous().view([-1])).expect("a float tensor")
}

/// One tensor of a fixture: name, dtype, shape, little-endian bytes.
type Item = (&'static str, Dtype, Vec<usize>, Vec<u8>);

fn write_fixture(path: &Path, items: &[Item]) {
    let views = items.iter().map(|(name, dtype, shape, data)| {
        let view = TensorView::new(*dtype, shape.clone(), data).expect("a consistent view");
        (name.to_string(), view)
    });
    let bytes = safetensors::serialize(views, None).expect("serialise the fixture");
    std::fs::write(path, bytes).expect("write the fixture");
}

fn obs_item(shape: ObsShape, batch: usize, obs: Vec<u8>) -> Item {
    let dims = vec![batch, shape.stack, shape.height, shape.width];
    ("obs", Dtype::U8, dims, obs)
}

fn actions_item(actions: &[u32]) -> Item {
    let bytes = actions
        .iter()
        .flat_map(|&a| i64::from(a).to_le_bytes())
        .collect();
    ("actions", Dtype::I64, vec![actions.len()], bytes)
}

/// What a case leaves on disk for the Python side.
struct Files {
    dir: PathBuf,
    weights: PathBuf,
    fixture: PathBuf,
    tensors: Vec<HostTensor>,
}

/// A learner-checkpoint-shaped file: the online network as `online.*`, a target network
/// beside it, and the model config at `config.model` of the checkpoint record. Checked
/// against the crate's own reader so the shape stays the one warpzone reads.
fn write_checkpoint(files: &Files, config: &ModelConfig) -> PathBuf {
    let mut tensors = Vec::new();
    for prefix in ["online.", "target."] {
        tensors.extend(files.tensors.iter().map(|t| HostTensor {
            name: format!("{prefix}{}", t.name),
            ..t.clone()
        }));
    }
    let record = serde_json::json!({
        "updates": 1000,
        "weights_version": WEIGHTS_VERSION + 1,
        "config": { "model": config },
    });
    let meta = HashMap::from([
        (META_CHECKPOINT.to_owned(), record.to_string()),
        ("format".to_owned(), "pt".to_owned()),
    ]);
    let bytes = encode_safetensors(&tensors, meta).expect("encode the checkpoint");
    let (_, read, version) = online_weights_from_checkpoint(&bytes).expect("warpzone reads it");
    assert_eq!((&read, version), (config, WEIGHTS_VERSION + 1));
    let path = files.dir.join("checkpoint.safetensors");
    std::fs::write(&path, bytes).expect("write the checkpoint");
    path
}

/// Exports a Q-network of `config` and records what an actor computes on a random batch:
/// `QPolicy::act` (noisy layers at their mean weights, the greedy path evaluators and
/// noise-free actors take), the greedy actions, and for C51 the log-probabilities.
fn q_case(case: &str, config: &ModelConfig, batch: usize, seed: u64) -> Files {
    let dir = scratch(case);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = seeded(seed as i64, || QNetwork::new(&vs.root(), config)).expect("build the net");
    let tensors = snapshot(&vs, "").expect("snapshot");
    let bytes = encode_weights(&tensors, config, WEIGHTS_VERSION).expect("export");
    let weights = dir.join("weights.safetensors");
    std::fs::write(&weights, &bytes).expect("write the weights");

    // The actors' path: the exported bytes, loaded the way actors load them.
    let policy = QPolicy::from_safetensors(&bytes, Some(config), Device::Cpu).expect("load");
    let obs = random_obs(config.obs, batch, seed ^ 0x0b5);
    let q = policy.act(&obs, batch).expect("act");
    let actions = policy.greedy(&obs, batch).expect("greedy");
    let a = config.num_actions;
    assert_eq!(q.len(), batch * a);

    let mut items = vec![
        ("q", Dtype::F32, vec![batch, a], f32_bytes(&q)),
        actions_item(&actions),
    ];
    if let Some(c51) = config.head.distributional {
        let s = config.obs;
        let x = Tensor::from_slice(&obs).view([
            batch as i64,
            s.stack as i64,
            s.height as i64,
            s.width as i64,
        ]);
        let out = tch::no_grad(|| net.forward(&x, false));
        let lp = tensor_f32(&out.log_probs.expect("a C51 head gives log-probabilities"));
        // The network behind the policy is the one exported: same Q-values.
        let direct = tensor_f32(&out.q);
        assert!(q.iter().zip(&direct).all(|(p, d)| (p - d).abs() < 1e-6));
        items.push((
            "log_probs",
            Dtype::F32,
            vec![batch, a, c51.atoms],
            f32_bytes(&lp),
        ));
    }
    items.push(obs_item(config.obs, batch, obs));
    let fixture = dir.join("fixture.safetensors");
    write_fixture(&fixture, &items);
    Files {
        dir,
        weights,
        fixture,
        tensors,
    }
}

/// Exports an actor-critic of `config` and records `ActorCriticPolicy::evaluate` (the
/// logits actors sample from and the values they report) and the greedy actions.
fn actor_critic_case(case: &str, config: &ModelConfig, batch: usize, seed: u64) -> Files {
    let dir = scratch(case);
    let vs = nn::VarStore::new(Device::Cpu);
    seeded(seed as i64, || ActorCritic::new(&vs.root(), config)).expect("build the net");
    let tensors = snapshot(&vs, "").expect("snapshot");
    let bytes = encode_weights(&tensors, config, WEIGHTS_VERSION).expect("export");
    let weights = dir.join("weights.safetensors");
    std::fs::write(&weights, &bytes).expect("write the weights");

    let policy =
        ActorCriticPolicy::from_safetensors(&bytes, Some(config), Device::Cpu).expect("load");
    let obs = random_obs(config.obs, batch, seed ^ 0x0b5);
    let (logits, values) = policy.evaluate(&obs, batch).expect("evaluate");
    let actions = policy.greedy(&obs, batch).expect("greedy");
    let a = config.num_actions;
    assert_eq!((logits.len(), values.len()), (batch * a, batch));

    let items = vec![
        ("logits", Dtype::F32, vec![batch, a], f32_bytes(&logits)),
        ("value", Dtype::F32, vec![batch], f32_bytes(&values)),
        actions_item(&actions),
        obs_item(config.obs, batch, obs),
    ];
    let fixture = dir.join("fixture.safetensors");
    write_fixture(&fixture, &items);
    Files {
        dir,
        weights,
        fixture,
        tensors,
    }
}

/// The smoke preset's network: an MLP of 64 and 64 on the tiles grid, plain head.
fn smoke_mlp() -> ModelConfig {
    ModelConfig::mlp(TILES, 5, vec![64, 64], BYTE_SCALE)
}

fn with_head(mut config: ModelConfig, head: HeadConfig) -> ModelConfig {
    config.head = head;
    config
}

fn head(hidden: usize) -> HeadConfig {
    HeadConfig {
        hidden,
        dueling: false,
        noisy: None,
        distributional: None,
        actor_critic: false,
    }
}

#[test]
fn nature_cnn_on_pixels() {
    let config = ModelConfig::nature(PIXELS, 7);
    let f = q_case("nature", &config, 4, 1);
    assert_check_passes("nature cnn", &f.fixture, &f.weights);
}

#[test]
fn small_mlp_on_tiles_and_its_checkpoint() {
    let config = smoke_mlp();
    let f = q_case("mlp", &config, 8, 2);
    assert_check_passes("smoke mlp", &f.fixture, &f.weights);
    let ckpt = write_checkpoint(&f, &config);
    assert_check_passes("smoke mlp, checkpoint", &f.fixture, &ckpt);
}

#[test]
fn dueling_head() {
    let config = with_head(
        ModelConfig::mlp(TILES, 7, vec![256, 256], BYTE_SCALE),
        HeadConfig {
            dueling: true,
            ..head(0)
        },
    );
    let f = q_case("dueling", &config, 8, 3);
    assert_check_passes("dueling", &f.fixture, &f.weights);
}

#[test]
fn c51_distributional_head() {
    let config = with_head(
        smoke_mlp(),
        HeadConfig {
            distributional: Some(C51Config {
                atoms: 51,
                v_min: -10.0,
                v_max: 10.0,
            }),
            ..head(32)
        },
    );
    let f = q_case("c51", &config, 8, 4);
    assert_check_passes("c51", &f.fixture, &f.weights);
}

#[test]
fn noisy_head() {
    let config = with_head(
        smoke_mlp(),
        HeadConfig {
            noisy: Some(NoisyConfig { sigma0: 0.5 }),
            ..head(64)
        },
    );
    let f = q_case("noisy", &config, 8, 5);
    assert_check_passes("noisy", &f.fixture, &f.weights);
}

#[test]
fn rainbow_head_on_the_nature_cnn() {
    // The rainbow preset's network: dueling, noisy and C51 together on 512 hidden units.
    let config = with_head(
        ModelConfig::nature(PIXELS, 7),
        HeadConfig {
            dueling: true,
            noisy: Some(NoisyConfig { sigma0: 0.5 }),
            distributional: Some(C51Config {
                atoms: 51,
                v_min: -5.0,
                v_max: 25.0,
            }),
            ..head(512)
        },
    );
    let f = q_case("rainbow", &config, 4, 6);
    assert_check_passes("rainbow", &f.fixture, &f.weights);
}

#[test]
fn ppo_actor_critic_on_pixels() {
    // ppo-1-1's network: the Nature CNN with a shared 512-unit layer.
    let config = ModelConfig::nature(PIXELS, 7).into_actor_critic(512);
    let f = actor_critic_case("ppo", &config, 4, 7);
    assert_check_passes("ppo actor-critic", &f.fixture, &f.weights);
}

#[test]
fn ppo_actor_critic_on_tiles_and_its_checkpoint() {
    // ppo-tiles-1-1's network: no shared layer, the logits and value on the MLP's features.
    let config = ModelConfig::mlp(TILES, 5, vec![256, 256], BYTE_SCALE).into_actor_critic(0);
    let f = actor_critic_case("ppo-tiles", &config, 8, 8);
    assert_check_passes("ppo tiles actor-critic", &f.fixture, &f.weights);
    let ckpt = write_checkpoint(&f, &config);
    assert_check_passes("ppo tiles actor-critic, checkpoint", &f.fixture, &ckpt);
}

#[test]
fn a_renamed_tensor_is_refused_by_name() {
    let config = smoke_mlp();
    let f = q_case("renamed", &config, 2, 9);
    let tensors: Vec<HostTensor> = f
        .tensors
        .iter()
        .map(|t| HostTensor {
            name: t.name.replace("head.adv_out.bias", "head.adv_out.b"),
            ..t.clone()
        })
        .collect();
    let bytes = encode_weights(&tensors, &config, WEIGHTS_VERSION).expect("export");
    // warpzone itself refuses the file, and so must the Python side.
    let err = QPolicy::from_safetensors(&bytes, None, Device::Cpu).expect_err("refused");
    assert!(
        matches!(&err, ModelError::MissingTensor { name } if name == "head.adv_out.bias"),
        "{err}"
    );
    let renamed = f.dir.join("renamed.safetensors");
    std::fs::write(&renamed, bytes).expect("write the weights");
    let out = warpzone_model(&[Path::new("--check"), &f.fixture, &renamed]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("lack tensor 'head.adv_out.bias'")
            && stderr.contains("'head.adv_out.b'"),
        "a renamed tensor must fail naming it\n{}",
        describe(&out)
    );
}

#[test]
fn a_safetensors_file_without_warpzone_metadata_is_refused() {
    let f = q_case("not-weights", &smoke_mlp(), 2, 10);
    // The fixture is a safetensors file, but carries no model config.
    let out = warpzone_model(&[f.fixture.as_path()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("not warpzone weights"),
        "a file without warpzone metadata must be refused\n{}",
        describe(&out)
    );
    // The real weights describe themselves instead.
    let out = warpzone_model(&[f.weights.as_path()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && stdout.contains("weights version 42")
            && stdout.contains("parameters: "),
        "{}",
        describe(&out)
    );
}
