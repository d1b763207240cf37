"""Bad input raises Python exceptions with messages that say how to fix it."""
import gymnasium as gym
import numpy as np
import pytest

import warpzone


def env():
    e = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action", [7, -1, 1000, 2**70, 1.5, "right", None, [1]])
def test_wrong_action(action):
    with pytest.raises(ValueError, match=r"pass an integer in 0\.\.7"):
        env().step(action)


def test_numpy_actions_are_accepted():
    e = env()
    e.step(np.int64(1))
    e.step(np.array(2))


def test_wrong_rom(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        warpzone.SuperMarioBrosEnv(rom=str(tmp_path / "missing.nes"))
    bad = tmp_path / "bad.nes"
    bad.write_bytes(b"not a rom" * 100)
    with pytest.raises(ValueError, match="not a usable .nes rom"):
        warpzone.SuperMarioBrosEnv(rom=str(bad))
    with pytest.raises(ValueError, match="not a usable .nes rom"):
        warpzone.make_vec(num_envs=1, rom=str(bad))


def test_closed_env():
    e = env()
    e.close()
    with pytest.raises(RuntimeError, match="closed"):
        e.step(0)
    with pytest.raises(RuntimeError, match="closed"):
        e.reset()
    v = warpzone.make_vec(num_envs=1)
    v.close()
    with pytest.raises(RuntimeError, match="closed"):
        v.step([0])


def test_step_after_done_and_before_reset():
    e = warpzone.SuperMarioBrosEnv(target="1-1", actions="simple")
    with pytest.raises(RuntimeError, match="reset"):
        e.step(0)


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(reward="peer-v8"), "unknown reward"),
    (dict(actions="jumpy"), "unknown action set"),
    (dict(actions=[["right", "Z"]]), "unknown button"),
    (dict(actions=[]), "actions is empty"),
    (dict(target="9-1"), "does not exist"),
    (dict(target="one-one"), "not W-S"),
    (dict(stack=0, frame_skip=4), "stack must be"),
    (dict(frame_skip=0), "frame_skip"),
    (dict(resize=(300, 300)), "width x height"),
    (dict(observation="ram"), "observation"),
    (dict(render_mode="human"), "render_mode"),
    (dict(rom_mode="shiny"), "rom_mode"),
])
def test_bad_kwargs(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        warpzone.SuperMarioBrosEnv(**kwargs)


def test_unknown_kwarg_is_a_type_error():
    with pytest.raises(TypeError):
        gym.make("warpzone/SuperMarioBros-1-1-v0", framskip=4)
    with pytest.raises(TypeError, match="unknown options"):
        warpzone.make_vec(num_envs=1, framskip=4)


def test_bad_saved_state():
    e = env()
    with pytest.raises(ValueError, match="save_state"):
        e.load_state(b"")
    with pytest.raises(ValueError, match="save_state"):
        e.load_state(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match="bytes"):
        e.load_state("text")


def test_vector_bad_actions():
    v = warpzone.make_vec(num_envs=2)
    v.reset(seed=0)
    with pytest.raises(ValueError, match="2 envs"):
        v.step([0, 1, 2])
    with pytest.raises(ValueError, match="out of range"):
        v.step([0, 99])
    with pytest.raises(ValueError, match="at least 1"):
        warpzone.make_vec(num_envs=0)
