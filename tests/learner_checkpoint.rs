//! Checkpoint/resume is bit-identical to an uninterrupted run; rotation keeps the last K;
//! mismatched models are refused; exported weights load in PyTorch.

use std::path::{Path, PathBuf};
use std::process::Command;

use tch::Device;
use warpzone_common::batch::ObsShape;
use warpzone_learner::checkpoint::{CheckpointData, CheckpointDir, export_weights};
use warpzone_learner::config::LearnerConfig;
use warpzone_learner::memory::SyntheticSource;
use warpzone_learner::trainer::{HostBatch, Trainer};
use warpzone_policy::QPolicy;
use warpzone_policy::model::{
    C51Config, HeadConfig, ModelConfig, ModelError, NoisyConfig, encode_weights,
};

/// Rainbow on a small MLP: noisy layers exercise the RNG, C51 the projection, Adam the
/// optimizer state.
fn cfg() -> LearnerConfig {
    let mut c = LearnerConfig::preset("rainbow").unwrap();
    c.device = "cpu".into();
    c.threads = Some(1);
    c.seed = 42;
    c.model = ModelConfig::mlp(
        ObsShape {
            stack: 2,
            height: 13,
            width: 16,
        },
        5,
        vec![64],
        1.0 / 8.0,
    );
    c.model.head = HeadConfig {
        hidden: 32,
        dueling: true,
        noisy: Some(NoisyConfig { sigma0: 0.5 }),
        distributional: Some(C51Config {
            atoms: 11,
            v_min: -2.0,
            v_max: 2.0,
        }),
        actor_critic: false,
    };
    c.target = warpzone_learner::config::TargetSync::Hard { every: 7 };
    c.replay.batch_size = 16;
    c
}

fn steps(t: &mut Trainer, src: &SyntheticSource, range: std::ops::Range<u64>) {
    for i in range {
        let hb = HostBatch::from_sampled(&src.batch(i), src.shape, src.num_actions, false).unwrap();
        t.step(&hb.tensors).unwrap();
    }
}

#[test]
fn resume_is_bit_identical_to_an_uninterrupted_run() {
    let c = cfg();
    let src = SyntheticSource::new(c.model.obs, c.model.num_actions, c.replay.batch_size, 9);
    let mut straight = Trainer::with_device(&c, Device::Cpu).unwrap();
    steps(&mut straight, &src, 0..20);

    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 2);
    let mut first = Trainer::with_device(&c, Device::Cpu).unwrap();
    steps(&mut first, &src, 0..10);
    ckpts
        .save(&CheckpointData::capture(&first, 3, 160, None).unwrap())
        .unwrap();
    drop(first);
    // A fresh process would build a differently initialised trainer: make it so.
    let mut other = c.clone();
    other.seed = 1234;
    let mut resumed = Trainer::with_device(&other, Device::Cpu).unwrap();
    let meta = ckpts.resume(&mut resumed).unwrap().expect("a checkpoint");
    assert_eq!(
        (meta.updates, meta.weights_version, meta.samples),
        (10, 3, 160)
    );
    assert_eq!(meta.config, c);
    // The config (and so the seed driving noise) comes from the checkpoint on resume.
    let mut resumed2 = Trainer::with_device(&meta.config, Device::Cpu).unwrap();
    ckpts.resume(&mut resumed2).unwrap();
    steps(&mut resumed2, &src, 10..20);

    let a = straight.checkpoint_tensors().unwrap();
    let b = resumed2.checkpoint_tensors().unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.name, y.name);
        assert!(x.data == y.data, "{} differs after resume", x.name);
    }
    assert_eq!(straight.updates(), resumed2.updates());
    assert_eq!(straight.adam_steps(), resumed2.adam_steps());
}

#[test]
fn rotation_keeps_last_k_and_refuses_other_models() {
    let c = cfg();
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 2);
    let src = SyntheticSource::new(c.model.obs, c.model.num_actions, c.replay.batch_size, 1);
    let mut t = Trainer::with_device(&c, Device::Cpu).unwrap();
    for k in 0..4 {
        steps(&mut t, &src, k..k + 1);
        ckpts
            .save(&CheckpointData::capture(&t, k, 0, None).unwrap())
            .unwrap();
    }
    ckpts
        .save_best(&CheckpointData::capture(&t, 9, 0, Some(12.5)).unwrap())
        .unwrap();
    let kept: Vec<u64> = ckpts.list().unwrap().into_iter().map(|(u, _)| u).collect();
    assert_eq!(kept, vec![3, 4]);
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
    assert!(ckpts.best_path().exists());

    let mut wrong = c.clone();
    wrong.model.num_actions = 6;
    let mut t2 = Trainer::with_device(&wrong, Device::Cpu).unwrap();
    let e = ckpts.resume(&mut t2).unwrap_err().to_string();
    assert!(e.contains("different model"), "{e}");
}

#[test]
fn weights_refuse_shape_and_config_mismatches() {
    let c = cfg();
    let t = Trainer::with_device(&c, Device::Cpu).unwrap();
    let tensors = t.export_online().unwrap();
    let bytes = encode_weights(&tensors, &c.model, 4).unwrap();
    let p = QPolicy::from_safetensors(&bytes, Some(&c.model), Device::Cpu).unwrap();
    assert_eq!(p.version(), 4);
    let obs = vec![3u8; 2 * c.model.obs.len()];
    let q = p.act(&obs, 2).unwrap();
    assert_eq!(q.len(), 2 * 5);
    let x = tch::Tensor::from_slice(&obs).view([2, 2, 13, 16]);
    let want = Vec::<f32>::try_from(&t.q_values(&x).view([-1])).unwrap();
    assert_eq!(q, want);
    assert!(matches!(
        p.act(&obs[1..], 2),
        Err(ModelError::BadObs { .. })
    ));

    let mut other = c.model.clone();
    other.num_actions = 7;
    let e = QPolicy::from_safetensors(&bytes, Some(&other), Device::Cpu).unwrap_err();
    assert!(matches!(e, ModelError::ConfigMismatch { .. }), "{e}");
    // Weights whose metadata lies about the shape: refused tensor by tensor.
    let lying = encode_weights(&tensors, &other, 4).unwrap();
    let e = QPolicy::from_safetensors(&lying, None, Device::Cpu).unwrap_err();
    assert!(matches!(e, ModelError::ShapeMismatch { .. }), "{e}");
    assert!(e.to_string().contains("head.adv_out"), "{e}");
    assert!(QPolicy::from_safetensors(b"garbage", None, Device::Cpu).is_err());
}

fn python_with_torch() -> Option<PathBuf> {
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let candidates = [venv, PathBuf::from("python3")];
    candidates.into_iter().find(|py| {
        Command::new(py)
            .args(["-c", "import torch"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

/// The documented snippet is `from safetensors.torch import load_file;
/// net.load_state_dict(load_file("weights.safetensors"))`; without the safetensors
/// package this parses the format (8-byte header length, JSON header, raw data) and
/// builds tensors with torch alone.
const LOADER: &str = r#"
import json, struct, sys, torch
path = sys.argv[1]
try:
    from safetensors.torch import load_file
    sd = load_file(path)
except ImportError:
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8:8 + n])
    base = 8 + n
    sd = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", info
        a, b = info["data_offsets"]
        sd[name] = torch.frombuffer(bytearray(raw[base + a:base + b]), dtype=torch.float32).reshape(info["shape"])
print(json.dumps({k: [list(v.shape), float(v.double().sum())] for k, v in sd.items()}))
"#;

fn sums(path: &Path) -> Option<serde_json::Value> {
    let Some(py) = python_with_torch() else {
        eprintln!(
            "skipping the pytorch load check: no python with torch (.venv/bin/python or python3)"
        );
        return None;
    };
    let out = Command::new(py)
        .arg("-c")
        .arg(LOADER)
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn exported_weights_load_in_pytorch() {
    let mut c = LearnerConfig::preset("dqn-neat").unwrap();
    c.device = "cpu".into();
    let t = Trainer::with_device(&c, Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("weights.safetensors");
    export_weights(&t, 1, &path).unwrap();
    let Some(got) = sums(&path) else { return };
    let got = got.as_object().unwrap();
    let tensors = t.export_online().unwrap();
    assert_eq!(got.len(), tensors.len());
    for h in &tensors {
        let (shape, sum) = (&got[&h.name][0], got[&h.name][1].as_f64().unwrap());
        let want_shape: Vec<u64> = h.shape.iter().map(|&d| d as u64).collect();
        assert_eq!(
            shape
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect::<Vec<_>>(),
            want_shape,
            "{}",
            h.name
        );
        let want: f64 = h
            .data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .sum();
        assert!(
            (sum - want).abs() < 1e-6 * (1.0 + want.abs()),
            "{}: {sum} vs {want}",
            h.name
        );
    }
    assert!(got.contains_key("torso.conv2.weight") && got.contains_key("head.adv_out.weight"));
}

/// Checkpoints after updates 1, 2 and 3 of one trainer, in `dir`.
fn three_checkpoints(dir: &Path) -> (LearnerConfig, CheckpointDir) {
    let c = cfg();
    let ckpts = CheckpointDir::new(dir, 3);
    let src = SyntheticSource::new(c.model.obs, c.model.num_actions, c.replay.batch_size, 2);
    let mut t = Trainer::with_device(&c, Device::Cpu).unwrap();
    for k in 0..3 {
        steps(&mut t, &src, k..k + 1);
        ckpts
            .save(&CheckpointData::capture(&t, k, 0, None).unwrap())
            .unwrap();
    }
    (c, ckpts)
}

#[test]
fn a_damaged_newest_checkpoint_falls_back_to_the_one_before() {
    let dir = tempfile::tempdir().unwrap();
    let (c, ckpts) = three_checkpoints(dir.path());
    let newest = ckpts.latest().unwrap().unwrap();
    // One flipped bit in the last tensor's data (the end of the file).
    let mut bytes = std::fs::read(&newest).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x10;
    std::fs::write(&newest, &bytes).unwrap();
    let mut t = Trainer::with_device(&c, Device::Cpu).unwrap();
    let e = warpzone_learner::checkpoint::restore(&mut t, &bytes, &newest)
        .unwrap_err()
        .to_string();
    assert!(e.contains("damaged") && e.contains("crc32c"), "{e}");
    let meta = ckpts.resume(&mut t).unwrap().expect("an older checkpoint");
    assert_eq!(meta.updates, 2, "resumed from the wrong checkpoint");
    assert_eq!(t.updates(), 2);

    // A truncated file, and one that is not a checkpoint at all, are skipped the same way.
    std::fs::write(&newest, &bytes[..n / 2]).unwrap();
    let (_, second) = &ckpts.list().unwrap()[1];
    std::fs::write(second, b"not a checkpoint").unwrap();
    let meta = ckpts
        .resume(&mut t)
        .unwrap()
        .expect("the oldest checkpoint");
    assert_eq!(meta.updates, 1);
    // With none left that loads, the newest one's error is returned (not a panic).
    let (_, oldest) = &ckpts.list().unwrap()[0];
    std::fs::write(oldest, b"").unwrap();
    assert!(ckpts.resume(&mut t).is_err());
}

#[test]
fn adam_moments_of_the_wrong_dtype_or_shape_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (c, ckpts) = three_checkpoints(dir.path());
    let newest = ckpts.latest().unwrap().unwrap();
    let bytes = std::fs::read(&newest).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = md.metadata().clone().unwrap();
    // Without its CRC the file is read unchecked, as one from before CRCs existed.
    meta.remove(warpzone_learner::checkpoint::META_CRC);
    let moment = st
        .names()
        .into_iter()
        .find(|n| n.starts_with("adam.m."))
        .unwrap()
        .to_string();
    for (dtype, shrink) in [
        (safetensors::Dtype::U8, false),
        (safetensors::Dtype::F32, true),
    ] {
        let shape = if shrink {
            vec![1]
        } else {
            st.tensor(&moment).unwrap().shape().to_vec()
        };
        let data = vec![0u8; shape.iter().product::<usize>() * dtype.bitsize() / 8];
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = st
            .tensors()
            .into_iter()
            .map(|(name, v)| {
                if name == moment {
                    let forged =
                        safetensors::tensor::TensorView::new(dtype, shape.clone(), &data).unwrap();
                    (name, forged)
                } else {
                    (name, v)
                }
            })
            .collect();
        let forged = safetensors::serialize(views, Some(meta.clone())).unwrap();
        let mut t = Trainer::with_device(&c, Device::Cpu).unwrap();
        let e = warpzone_learner::checkpoint::restore(&mut t, &forged, &newest)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&moment) && e.contains("needs f32"),
            "{dtype:?}: {e}"
        );
    }
}

#[test]
fn a_resumed_schedule_keeps_the_best_score_it_had() {
    use warpzone_learner::checkpoint::CheckpointSchedule;
    use warpzone_policy::weights::EvalSummary;
    let c = cfg();
    let dir = tempfile::tempdir().unwrap();
    let ckpts = CheckpointDir::new(dir.path(), 2);
    let t = Trainer::with_device(&c, Device::Cpu).unwrap();
    ckpts
        .save_best(&CheckpointData::capture(&t, 4, 0, Some(12.5)).unwrap())
        .unwrap();
    assert_eq!(ckpts.best_eval_return(), Some(12.5));
    let ck = warpzone_learner::config::CheckpointConfig {
        every_updates: None,
        every_seconds: None,
        ..Default::default()
    };
    let worse = EvalSummary {
        mean: 10.0,
        count: 5,
    };
    let mut resumed = CheckpointSchedule::new(Some(&ckpts), true);
    assert_eq!(resumed.due(&ck, 1, &worse).best, None);
    let better = EvalSummary {
        mean: 13.0,
        count: 10,
    };
    assert_eq!(resumed.due(&ck, 2, &better).best, Some(13.0));
    // A fresh run in the same folder starts from no best at all.
    let mut fresh = CheckpointSchedule::new(Some(&ckpts), false);
    assert_eq!(fresh.due(&ck, 1, &worse).best, Some(10.0));
}
