"""The Gymnasium API: ids, spaces, the step tuple, info keys, seeding, render, states."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import warpzone

INFO_V7_KEYS = {"coins", "flag_get", "life", "score", "stage", "status", "time", "world",
                "x_pos", "y_pos"}
INFO_V9_KEYS = INFO_V7_KEYS | {
    "area", "enemy_types", "is_dead", "is_dying", "is_game_over", "is_stage_over",
    "is_world_over", "left_x_pos", "level", "player_state", "powerup_level", "status_value",
    "x_pos_max", "y_pixel", "y_viewport", "clear", "death", "game", "game_family", "lives",
    "progress", "progress_max", "rom_mode", "single_stage", "task_id", "target_stage",
    "target_world", "timeout", "world_label", "reward_components", "reward_total_unclipped",
    "reward_total_clipped"}


def test_ids_are_registered():
    ids = set(warpzone.ids())
    for i in ["SuperMarioBros-v0", "SuperMarioBros-v3", "SuperMarioBros-1-1-v0",
              "SuperMarioBros-8-4-v3", "SuperMarioBrosRandomStages-v0", "SuperMarioBros2-v0",
              "SuperMarioBros2-A-1-v0", "SuperMarioBros2-9-4-v1", "SuperMarioBros1-1-v0"]:
        assert "warpzone/" + i in ids
    assert "warpzone/SuperMarioBros-1-1-v0" in gym.registry


def test_raw_env_spaces_step_and_info():
    env = gym.make("warpzone/SuperMarioBros-1-1-v0")
    assert env.action_space == gym.spaces.Discrete(256)
    assert env.observation_space.shape == (240, 256, 3)
    obs, info = env.reset(seed=0)
    assert obs.shape == (240, 256, 3) and obs.dtype == np.uint8
    assert set(info) == INFO_V9_KEYS
    assert info["task_id"] == "SuperMarioBros-1-1-v0"
    assert (info["world"], info["stage"], info["x_pos"], info["time"]) == (1, 1, 40, 400)
    assert info["reward_components"]["progress"] == 0.0
    total = 0.0
    for _ in range(60):
        obs, r, term, trunc, info = env.step(0x80)  # right
        assert isinstance(r, float) and -15 <= r <= 15
        assert trunc is False and term is False
        total += r
    assert info["x_pos"] > 40 and total > 0
    assert info["reward_total_clipped"] == r
    assert abs(sum(info["reward_components"].values()) - info["reward_total_unclipped"]) < 1e-9
    env.close()


def test_action_sets_and_reward_kwargs():
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", reward="peer-v7")
    assert env.action_space == gym.spaces.Discrete(len(warpzone.SIMPLE_MOVEMENT)) == gym.spaces.Discrete(7)
    env.reset(seed=0)
    _, r, *_ = env.step(1)
    assert r in (0.0, 1.0, 2.0)
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions=[["right"], ["right", "A"]])
    assert env.action_space.n == 2
    assert len(warpzone.COMPLEX_MOVEMENT) == 12 and len(warpzone.RIGHT_ONLY) == 5


def test_v9_reward_pays_only_for_new_ground():
    env = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    env.reset(seed=0)
    for _ in range(40):
        env.step(1)  # right
    best = env.step(0)[4]["x_pos_max"]
    progress = []
    for a in [6] * 20 + [1] * 20:  # left, then right again
        _, _, _, _, info = env.step(a)
        progress.append(info["reward_components"]["progress"])
        if info["x_pos"] <= best:
            assert progress[-1] == 0.0
    assert info["x_pos_max"] >= best


def test_seeding_is_deterministic():
    def run(seed):
        env = gym.make("warpzone/SuperMarioBrosRandomStages-v0", actions="simple")
        obs, info = env.reset(seed=seed)
        stages = [(info["world"], info["stage"])]
        rng = np.random.default_rng(seed)
        xs = []
        for _ in range(3):
            for _ in range(50):
                obs, r, term, trunc, info = env.step(int(rng.integers(7)))
                xs.append((info["x_pos"], r))
                if term:
                    break
            obs, info = env.reset()
            stages.append((info["world"], info["stage"]))
        return stages, xs, obs
    a, b, c = run(3), run(3), run(4)
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    assert a[0] != c[0]


def test_stages_kwarg_draws_only_those():
    env = gym.make("warpzone/SuperMarioBrosRandomStages-v0", stages=["1-4", "2-4"])
    seen = set()
    for s in range(8):
        _, info = env.reset(seed=s)
        seen.add((info["world"], info["stage"]))
    assert seen <= {(1, 4), (2, 4)} and len(seen) == 2


def test_check_env_passes():
    check_env(warpzone.SuperMarioBrosEnv(target="1-1", actions="simple").unwrapped,
              skip_render_check=True)
    check_env(warpzone.SuperMarioBrosEnv(target="1-1", actions="simple", frame_skip=4, gray=True,
                                         resize=84, stack=4), skip_render_check=True)


def test_render_rgb_array():
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 256, 3) and np.array_equal(frame, obs)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3


def test_pipeline_kwargs_shapes():
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", frame_skip=4, gray=True,
                   resize=84, stack=4)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (4, 84, 84)
    obs, r, term, trunc, info = env.step(1)
    assert obs.shape == (4, 84, 84) and set(info) == INFO_V9_KEYS
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", observation="tiles",
                   frame_skip=4, stack=2)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, 13, 16)
    assert set(np.unique(obs)) <= {0, 85, 170, 255} and (obs == 255).any()
    # MarI/O's box: 13x13 around Mario, the ground below him, Mario himself not marked.
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", observation="mario-box",
                   frame_skip=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (13, 13)
    assert set(np.unique(obs)) <= {0, 85, 170} and (obs[7:, 6] == 85).any()
    # The grid with Mario's state as a 14th row: standing still, speeds read 128.
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", observation="tiles-state",
                   frame_skip=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (14, 16)
    assert (obs[13, 5], obs[13, 6], obs[13, 7]) == (128, 128, 0)
    with pytest.raises(ValueError, match="'pixels', 'tiles', 'tiles-state' or 'mario-box'"):
        gym.make("warpzone/SuperMarioBros-1-1-v0", observation="box")
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", gray=False, resize=(120, 128))
    assert env.reset(seed=0)[0].shape == (3, 120, 128)


def test_frame_skip_sums_the_v9_reward():
    one = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    four = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple", frame_skip=4,
                                      max_pool=False, gray=True)
    one.reset(seed=0)
    four.reset(seed=0)
    for _ in range(25):
        r1 = sum(one.step(1)[1] for _ in range(4))
        _, r4, _, _, info = four.step(1)
        assert abs(r1 - r4) < 1e-4
    assert one.step(0)[4]["x_pos"] >= info["x_pos"]


def test_save_and_load_state():
    env = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    env.reset(seed=0)
    for _ in range(30):
        env.step(1)
    state = env.save_state()
    assert isinstance(state, bytes)
    after = [env.step(2)[4]["x_pos"] for _ in range(40)]
    env.load_state(state)
    again = [env.step(2)[4]["x_pos"] for _ in range(40)]
    assert after == again
    other = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    other.reset()
    other.load_state(state)
    assert [other.step(2)[4]["x_pos"] for _ in range(40)] == after


def test_lost_levels(lost_levels_rom):
    env = gym.make("warpzone/SuperMarioBros2-1-1-v0", actions="simple")
    obs, info = env.reset(seed=0)
    assert (info["world"], info["stage"], info["game"]) == (1, 1, "lost_levels")
    for _ in range(60):
        obs, r, term, trunc, info = env.step(1)
    assert info["x_pos"] > 40
    env = gym.make("warpzone/SuperMarioBros2-3-2-v0", actions="simple")
    _, info = env.reset(seed=0)
    assert (info["world"], info["stage"]) == (3, 2)
