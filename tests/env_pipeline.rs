//! The agent-facing env on the real ROM: observation layout, terminal transitions,
//! truncation kept apart from termination, tiles, random stages, determinism.

use warpzone_env::config::{ActionSpec, GameMode, ObsKind, RewardKind};
use warpzone_env::{EnvConfig, MarioEnv, Stage, VecEnv};

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

const RIGHT: usize = 1; // SIMPLE_MOVEMENT[1] = right
const NOOP: usize = 0;

#[test]
fn reset_fills_the_stack_and_steps_shift_it() {
    let mut env = MarioEnv::new(&rom(), EnvConfig::default()).unwrap();
    let n = 84 * 84;
    assert_eq!(env.obs().len(), 4 * n);
    let first = env.obs()[..n].to_vec();
    assert!(env.obs().chunks(n).all(|c| c == first.as_slice()));
    // Distinct grey levels: a real picture, not a blank buffer.
    let mut levels = first.clone();
    levels.sort_unstable();
    levels.dedup();
    assert!(
        levels.len() >= 4,
        "reset frame has {} grey levels",
        levels.len()
    );
    let before = env.obs().to_vec();
    for _ in 0..10 {
        env.step(RIGHT).unwrap();
    }
    let before_last = env.obs().to_vec();
    env.step(RIGHT).unwrap();
    assert_eq!(
        &env.obs()[..3 * n],
        &before_last[n..],
        "stack must shift by one frame"
    );
    assert_ne!(env.obs(), before.as_slice());
    assert!(env.info().x_pos > 40, "running right must move Mario");
}

#[test]
fn running_into_the_first_goomba_terminates_with_the_real_last_frame() {
    let cfg = EnvConfig::default();
    let mut venv = VecEnv::new(&rom(), &cfg, 2, 2).unwrap();
    let fresh = venv.obs()[..venv.obs_len()].to_vec();
    let mut ended = None;
    for _ in 0..2000 {
        let s = venv.step(&[RIGHT, NOOP]).unwrap();
        if let Some(e) = s.episodes[0] {
            ended = Some((
                e,
                s.final_obs[0].clone(),
                s.terminated[0],
                s.truncated[0],
                s.rewards[0],
            ));
            break;
        }
    }
    let (ep, final_obs, terminated, truncated, reward) =
        ended.expect("holding right never ended the episode");
    assert!(terminated && !truncated);
    assert!(!ep.flag && ep.max_x > 100, "{ep:?}");
    assert!(
        reward <= -10.0,
        "death step reward {reward} lacks the death penalty"
    );
    let final_obs = final_obs.expect("final observation kept");
    assert_ne!(
        final_obs, fresh,
        "terminal observation must be the last frame, not a reset frame"
    );
    // After auto-reset env 0 shows the start of the stage again.
    assert_eq!(&venv.obs()[..venv.obs_len()], fresh.as_slice());
}

#[test]
fn time_limit_and_stuck_truncate_without_terminating() {
    let cfg = EnvConfig {
        max_episode_steps: 5,
        ..EnvConfig::default()
    };
    let mut env = MarioEnv::new(&rom(), cfg).unwrap();
    for i in 0..5 {
        let s = env.step(RIGHT).unwrap();
        assert_eq!(s.truncated, i == 4);
        assert!(!s.terminated);
    }
    assert!(
        env.step(RIGHT).is_err(),
        "stepping a finished episode must be refused"
    );
    let cfg = EnvConfig {
        stuck_steps: 20,
        ..EnvConfig::default()
    };
    let mut env = MarioEnv::new(&rom(), cfg).unwrap();
    let mut steps = 0;
    loop {
        steps += 1;
        let s = env.step(NOOP).unwrap();
        if s.done() {
            assert!(s.truncated && !s.terminated);
            let e = s.episode.unwrap();
            assert!(e.truncated && !e.terminated);
            break;
        }
    }
    assert_eq!(steps, 20);
}

#[test]
fn tiles_show_ground_and_mario_at_the_start_of_1_1() {
    let cfg = EnvConfig {
        observation: ObsKind::Tiles,
        stack: 1,
        ..EnvConfig::default()
    };
    let env = MarioEnv::new(&rom(), cfg).unwrap();
    let g = env.obs();
    assert_eq!(g.len(), 13 * 16);
    assert!(
        (0..16).all(|c| g[12 * 16 + c] == warpzone_env::tiles::SOLID),
        "ground row"
    );
    assert_eq!(
        g.iter()
            .filter(|&&v| v == warpzone_env::tiles::MARIO)
            .count(),
        1
    );
    // Sky above the ground at Mario's start: rows 0..10 of the first screen columns.
    assert!((0..10).all(|r| g[r * 16] == warpzone_env::tiles::EMPTY));
}

#[test]
fn the_state_row_follows_mario_running_and_jumping_on_the_real_rom() {
    use warpzone_env::tiles::{COLS, ROWS};
    let cfg = |observation| EnvConfig {
        observation,
        stack: 1,
        actions: ActionSpec::Named("right-only".into()),
        ..EnvConfig::default()
    };
    let mut with_state = MarioEnv::new(&rom(), cfg(ObsKind::TilesState)).unwrap();
    let mut grid_only = MarioEnv::new(&rom(), cfg(ObsKind::Tiles)).unwrap();
    let state = |env: &MarioEnv| env.obs()[ROWS * COLS..].to_vec();
    assert_eq!(with_state.obs().len(), (ROWS + 1) * COLS);
    let s = state(&with_state);
    assert_eq!(
        (s[5], s[6], s[7]),
        (128, 128, 0),
        "standing still on the ground"
    );
    // Right + B (right-only's 3): running speed passes walking's 24.
    for _ in 0..25 {
        with_state.step(3).unwrap();
        grid_only.step(3).unwrap();
        assert_eq!(
            &with_state.obs()[..ROWS * COLS],
            grid_only.obs(),
            "the first 13 rows are the tiles grid"
        );
    }
    let s = state(&with_state);
    assert!(s[5] > 128 + 2 * 24, "running speed cell {}", s[5]);
    assert_eq!(s[7], 0, "still on the ground");
    let x0 = s[0];
    // Right + A + B: in the air and rising, then falling.
    with_state.step(4).unwrap();
    let s = state(&with_state);
    assert_eq!(s[7], 64, "jumping");
    assert!(s[6] < 128, "rising: vertical speed cell {}", s[6]);
    let mut fell = false;
    for _ in 0..20 {
        with_state.step(1).unwrap();
        fell |= state(&with_state)[6] > 128;
    }
    assert!(fell, "a released jump falls");
    let s = state(&with_state);
    assert_eq!(
        u32::from(s[2]),
        with_state.info().x_pos % 16 * 16,
        "where he is in his metatile column"
    );
    assert_ne!(s[0], x0, "his screen x follows him");
}

#[test]
fn holding_a_does_not_jump_again_and_the_state_row_says_it_is_held() {
    use warpzone_env::tiles::{COLS, ROWS};
    let mut env = MarioEnv::new(
        &rom(),
        EnvConfig {
            observation: ObsKind::TilesState,
            stack: 1,
            actions: ActionSpec::Named("right-only".into()),
            ..EnvConfig::default()
        },
    )
    .unwrap();
    // right-only: 1 right, 2 right + A.
    let float_and_held = |env: &MarioEnv| {
        let s = &env.obs()[ROWS * COLS..];
        (s[7], s[8])
    };
    assert_eq!(float_and_held(&env).1, 0, "nothing held at the start");
    env.step(2).unwrap();
    assert_eq!(
        float_and_held(&env),
        (64, 255),
        "a fresh press jumps; A is held"
    );
    // Keep A held until he is back on the ground.
    let mut landed = false;
    for _ in 0..40 {
        env.step(2).unwrap();
        if float_and_held(&env).0 == 0 {
            landed = true;
            break;
        }
    }
    assert!(landed, "a held jump lands");
    // Still holding A on the ground: no new jump, and the row says why.
    for _ in 0..5 {
        env.step(2).unwrap();
        assert_eq!(float_and_held(&env), (0, 255), "held A does not jump again");
    }
    env.step(1).unwrap();
    assert_eq!(float_and_held(&env), (0, 0), "released");
    env.step(2).unwrap();
    assert_eq!(float_and_held(&env).0, 64, "pressed again, he jumps");
}

#[test]
fn the_a_held_row_sits_on_top_of_an_unchanged_pixel_frame() {
    let plain_cfg = EnvConfig {
        crop_rows: [32, 0],
        width: 64,
        height: 52,
        stack: 1,
        actions: ActionSpec::Named("right-only".into()),
        ..EnvConfig::default()
    };
    let held_cfg = EnvConfig {
        a_held_row: true,
        ..plain_cfg.clone()
    };
    let mut plain = MarioEnv::new(&rom(), plain_cfg).unwrap();
    let mut held = MarioEnv::new(&rom(), held_cfg).unwrap();
    assert_eq!(held.obs().len(), 53 * 64);
    let row = |env: &MarioEnv| {
        let r = &env.obs()[..64];
        assert!(
            r.iter().all(|&v| v == r[0]),
            "one value across the row: {r:?}"
        );
        r[0]
    };
    // right-only: 1 right, 2 right + A.
    assert_eq!(row(&held), 0, "nothing held at the start");
    for (action, want) in [(2, 255), (2, 255), (1, 0), (1, 0), (2, 255)] {
        plain.step(action).unwrap();
        held.step(action).unwrap();
        assert_eq!(row(&held), want, "after action {action}");
        assert!(
            held.obs()[64..] == *plain.obs(),
            "the image under the row is the plain frame"
        );
    }
}

#[test]
fn the_mario_box_follows_mario_through_1_1() {
    use warpzone_env::tiles::{BOX_SIDE, EMPTY, SOLID};
    let cfg = EnvConfig {
        observation: ObsKind::MarioBox,
        stack: 1,
        actions: ActionSpec::Named("right-only".into()),
        ..EnvConfig::default()
    };
    let mut env = MarioEnv::new(&rom(), cfg).unwrap();
    let at = |b: &[u8], i: usize, j: usize| b[i * BOX_SIDE + j];
    let ground_row = |b: &[u8]| (0..BOX_SIDE).find(|&i| at(b, i, 6) == SOLID);
    let b = env.obs().to_vec();
    assert_eq!(b.len(), 13 * 13);
    // Standing at the start: the ground just below him, sky above.
    let standing = ground_row(&b).expect("ground below Mario");
    assert!((7..=8).contains(&standing), "ground at box row {standing}");
    assert!((0..6).all(|i| at(&b, i, 6) == EMPTY));
    // Right + A (right-only's 2): in the air the ground moves down the box.
    let mut lowest = standing;
    for _ in 0..6 {
        env.step(2).unwrap();
        if let Some(r) = ground_row(env.obs()) {
            lowest = lowest.max(r);
        }
    }
    assert!(
        lowest > standing,
        "the box follows Mario up: ground row {lowest} vs {standing}"
    );
    // Running right, the first pipe (level x 448) comes into the box ahead of Mario as
    // solid cells above the ground row.
    let mut saw_pipe = false;
    for _ in 0..60 {
        let s = env.step(1).unwrap();
        let b = env.obs();
        saw_pipe |= (7..BOX_SIDE).any(|j| (0..standing).any(|i| at(b, i, j) == SOLID));
        if s.done() {
            break;
        }
    }
    assert!(
        saw_pipe,
        "a pipe or block ahead of Mario shows up in the box"
    );
}

#[test]
fn same_actions_give_identical_observations() {
    let cfg = EnvConfig::default();
    let mut a = MarioEnv::new(&rom(), cfg.clone()).unwrap();
    let mut b = MarioEnv::new(&rom(), cfg).unwrap();
    for i in 0..300 {
        let act = (i * 7 + i / 5) % 7;
        let sa = a.step(act).unwrap();
        let sb = b.step(act).unwrap();
        assert_eq!(sa, sb);
        assert_eq!(a.obs(), b.obs());
        if sa.done() {
            a.reset().unwrap();
            b.reset().unwrap();
        }
    }
}

#[test]
fn random_stages_draw_from_the_list() {
    let cfg = EnvConfig {
        mode: GameMode::RandomStages,
        stages: vec!["1-1".parse().unwrap(), "2-1".parse().unwrap()],
        seed: 3,
        ..EnvConfig::default()
    };
    let mut env = MarioEnv::new(&rom(), cfg).unwrap();
    let mut seen = std::collections::HashSet::new();
    for _ in 0..12 {
        env.reset().unwrap();
        let i = env.info();
        assert!(i.world == 1 || i.world == 2, "{i:?}");
        assert_eq!(env.stage(), Some(Stage::new(i.world, 1).unwrap()));
        seen.insert(i.world);
    }
    assert_eq!(seen.len(), 2);
}

#[test]
fn full_game_one_life_ends_at_the_first_death() {
    let cfg = EnvConfig {
        mode: GameMode::FullGame,
        one_life: true,
        reward: RewardKind::Shaped,
        ..EnvConfig::default()
    };
    let mut env = MarioEnv::new(&rom(), cfg).unwrap();
    let lives = env.info().life;
    for _ in 0..3000 {
        let s = env.step(RIGHT).unwrap();
        if s.done() {
            assert!(s.terminated);
            assert!(s.info.life < lives, "{:?}", s.info);
            assert!(
                s.reward < -30.0,
                "shaped death penalty missing: {}",
                s.reward
            );
            return;
        }
    }
    panic!("holding right in the full game never lost a life");
}
