//! The vectorised env: results independent of the number of threads stepping it,
//! auto-reset with the real terminal observation, errors instead of panics.

use warpzone_env::config::GameMode;
use warpzone_env::{EnvConfig, EnvError, MarioEnv, VecEnv};

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

const RIGHT: usize = 1; // SIMPLE_MOVEMENT[1] = right

/// Random stages (so that env seeds matter), a short time limit (truncations) and runs
/// to the right into the first enemies (terminations).
fn config() -> EnvConfig {
    EnvConfig {
        mode: GameMode::RandomStages,
        stages: vec!["1-1".parse().unwrap(), "1-2".parse().unwrap()],
        max_episode_steps: 90,
        seed: 11,
        ..EnvConfig::default()
    }
}

/// Env i's action at step t: env 0 holds right, the others mostly do, with some noise.
fn action(i: usize, t: usize, actions: usize) -> usize {
    if i == 0 {
        return RIGHT;
    }
    let mut z = (i as u64) << 32 | t as u64;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    if z.is_multiple_of(4) {
        (z >> 8) as usize % actions
    } else {
        RIGHT
    }
}

#[derive(Debug, PartialEq)]
struct Record {
    obs: Vec<u8>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    infos: Vec<Option<warpzone_env::Info>>,
    episodes: Vec<Option<warpzone_env::EpisodeStats>>,
    final_obs: Vec<Option<Vec<u8>>>,
}

fn play(n: usize, threads: usize, steps: usize) -> Vec<Record> {
    let mut venv = VecEnv::new(&rom(), &config(), n, threads).unwrap();
    assert_eq!(venv.threads(), threads.min(n));
    let mut out = vec![];
    let mut a = vec![0; n];
    for t in 0..steps {
        for (i, x) in a.iter_mut().enumerate() {
            *x = action(i, t, venv.action_count());
        }
        let s = venv.step(&a).unwrap().clone();
        out.push(Record {
            obs: venv.obs().to_vec(),
            rewards: s.rewards,
            terminated: s.terminated,
            truncated: s.truncated,
            infos: s.infos,
            episodes: s.episodes,
            final_obs: s.final_obs,
        });
    }
    out
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let (n, steps) = (4, 200);
    let one = play(n, 1, steps);
    let ends = |pick: fn(&Record) -> &Vec<bool>| -> usize {
        one.iter()
            .map(|r| pick(r).iter().filter(|&&b| b).count())
            .sum()
    };
    // The run must cross both kinds of episode end, or it proves nothing about resets.
    assert!(ends(|r| &r.terminated) >= 1, "no episode terminated");
    assert!(ends(|r| &r.truncated) >= 2, "no episode was truncated");
    for threads in [2, 3, 4] {
        let many = play(n, threads, steps);
        for (t, (a, b)) in one.iter().zip(&many).enumerate() {
            assert!(a == b, "step {t}: 1 thread and {threads} threads disagree");
        }
    }
}

#[test]
fn each_env_matches_a_lone_env_with_its_seed_including_final_obs() {
    let (n, steps) = (3, 200);
    let rec = play(n, 2, steps);
    let cfg = config();
    for i in 0..n {
        let mut env = MarioEnv::new(
            &rom(),
            EnvConfig {
                seed: cfg.seed + i as u64,
                ..cfg.clone()
            },
        )
        .unwrap();
        let len = env.obs().len();
        let mut ended = 0;
        for (t, r) in rec.iter().enumerate() {
            let s = env.step(action(i, t, env.actions().len())).unwrap();
            assert_eq!(r.rewards[i], s.reward, "env {i} step {t}");
            assert_eq!(r.episodes[i], s.episode, "env {i} step {t}");
            if s.done() {
                ended += 1;
                assert_eq!(
                    r.final_obs[i].as_deref(),
                    Some(env.obs()),
                    "env {i} step {t}: final_obs is not the observation the episode ended on"
                );
                env.reset().unwrap();
            } else {
                assert!(r.final_obs[i].is_none(), "env {i} step {t}");
            }
            assert_eq!(
                &r.obs[i * len..(i + 1) * len],
                env.obs(),
                "env {i} step {t}"
            );
        }
        assert!(ended >= 2, "env {i} never finished an episode");
    }
}

#[test]
fn bad_input_is_an_error() {
    assert!(matches!(
        VecEnv::new(&rom(), &EnvConfig::default(), 0, 2),
        Err(EnvError::Config(_))
    ));
    let mut venv = VecEnv::new(&rom(), &EnvConfig::default(), 3, 2).unwrap();
    assert!(matches!(venv.step(&[0, 0]), Err(EnvError::Config(_))));
    assert!(matches!(
        venv.step(&[0, 99, 0]),
        Err(EnvError::ActionOutOfRange { index: 99, .. })
    ));
    // The envs whose actions were valid stepped; the vector stays usable.
    let s = venv.step(&[RIGHT, RIGHT, RIGHT]).unwrap();
    assert_eq!(s.rewards.len(), 3);
}
